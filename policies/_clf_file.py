"""The model file of :class:`policies.CLFSE3DS` (:mod:`se3ds_gym.model_file`, version 3).

Arrays: ``attractor_pos`` (3,), ``attractor_quat`` (4,), ``samples`` (M, 6), ``velocities``
(M, 6), ``params`` (24,), ``pos_bounds`` (2, 3), per block ``b`` in {pos, quat} the WSAQF
``P0_b`` (3, 3), ``P_b`` (L, 3, 3), ``mu_b`` (L, 3), for a model with a prior flow the prior's
:class:`policies.SE3LPVDS` arrays prefixed ``prior_`` (its own file layout), and for the wide
prior (``prior="se3lpvds-wide"``) ``wide_samples`` (Mw, 6), ``wide_values`` (Mw, 8) and
``spacing`` (M,) (:mod:`policies._clf_wide`; -1 stands for no sample of another demo, +inf).
Header meta: the hyperparameters, the time scale and step, the unit and frame, ``n_params``,
the WSAQF objectives and the prior's header (or null). The KD-trees are derived from the samples
on load; the certificate is checked again on load.

Version 1 (no prior, ``params`` (14,): without the fade, uphill-rate and far-pull entries)
still loads: it is the model with ``prior="none"``, ``uphill_rate=0`` and ``far_pull=0``.
Versions 1 and 2 (``params`` without the correction entry and the wide prior's) load with
``correction="blockwise"``, the only correction they had, and no wide prior.
"""

from __future__ import annotations

import numpy as np

from policies import _kdtree
from policies._clf_prior import check_prior_attractor, prior_arrays, prior_from_arrays
from policies._clf_wide import PARAMS_INDEX
from se3ds_gym.errors import ModelFileError
from se3ds_gym.model_file import check_model_arrays, load_model_file, save_model_file
from se3ds_gym.quaternion import matrix_from_quat
from se3ds_gym.s3 import s3_tangent_basis

__all__ = ["FILE_VERSION", "from_state", "load_clf", "save_clf"]

FILE_VERSION = 3
#: Versions this module reads (1: before the prior flow; 2: before the joint correction and
#: the wide prior).
READ_VERSIONS = (1, 2, 3)
#: Length of ``params`` by file version.
_N_PARAMS = {1: 14, 2: 19, 3: 24}


def save_clf(model, path):
    """Write the fitted model to a versioned, code-free ``.npz`` model file
    (:mod:`se3ds_gym.model_file`, kind ``CLFSE3DS``, version 3)."""
    arrays = {n: getattr(model, n + "_") for n in _ARRAYS}
    if model.wide_samples_ is not None:
        arrays["wide_samples"] = model.wide_samples_
        arrays["wide_values"] = model.wide_values_
        arrays["spacing"] = np.where(np.isinf(model.spacing_), -1.0, model.spacing_)
    prior_meta = None
    if model.prior_ is not None:
        extra, prior_meta = prior_arrays(model.prior_)
        arrays.update(extra)
    for b in ("pos", "quat"):
        for k, a in getattr(model, f"lyapunov_{b}_").items():
            arrays[f"{k}_{b}"] = a
    meta = {
        "params": model.get_params(),
        "time_scale": model.time_scale_,
        "dt": model.dt_,
        "pos_unit": model.pos_unit_,
        "frame": model.frame_,
        "n_params": model.n_params_,
        "lyapunov_objective": dict(model.lyapunov_objective_),
        "prior": prior_meta,
    }
    return save_model_file(
        path, kind=type(model).__name__, version=FILE_VERSION, arrays=arrays, meta=meta
    )


def load_clf(cls, path):
    """Read a model written by :meth:`save` and re-check its certificate.

    Raises
    ------
    FileNotFoundError
    se3ds_gym.ModelFileError
        Not a model file, another kind or version, arrays of the wrong shape, or a model
        that fails its certificate.
    """
    arrays, meta, version = load_model_file(path, kind=cls.__name__, versions=READ_VERSIONS)
    try:
        n_terms = int(meta["params"]["n_terms"])
        n_params = _N_PARAMS[version]
        m = arrays["samples"].shape[0] if "samples" in arrays else 0
        wide = dict(meta["params"]).get("prior") == "se3lpvds-wide"
        expected = {
            "attractor_pos": (3,),
            "attractor_quat": (4,),
            "samples": (m, 6),
            "velocities": (m, 6),
            "params": (n_params,),
            "pos_bounds": (2, 3),
        }
        for b in ("pos", "quat"):
            expected.update({f"P0_{b}": (3, 3), f"P_{b}": (n_terms, 3, 3), f"mu_{b}": (n_terms, 3)})
        if wide:
            mw = arrays["wide_samples"].shape[0] if "wide_samples" in arrays else 0
            expected.update(wide_samples=(mw, 6), wide_values=(mw, 8), spacing=(m,))
        prior_meta = meta.get("prior") if version > 1 else None
        own = {k: v for k, v in arrays.items() if not k.startswith("prior_")}
        check_model_arrays(path, own, expected)
        state = {n + "_": arrays[n].astype(np.float64) for n in _ARRAYS}
        if version == 1:  # no prior: the regression is not faded
            state["params_"] = np.append(state["params_"], [0.0, 0.0, 0.0, 0.0, 0.0])
        if version < 3:  # the blockwise correction
            state["params_"] = np.append(state["params_"], 0.0)
        if version <= 2:  # no wide prior
            state["params_"] = np.append(state["params_"], [0.0, 0.0, 0.0, 0.0])
        state.update(wide_samples_=None, wide_values_=None, spacing_=None)
        if wide:
            spacing = arrays["spacing"].astype(np.float64)
            if np.any((spacing < 0) & (spacing != -1.0)):
                raise ValueError("spacing: expected distances >= 0 or -1 (no other demo)")
            if np.any(arrays["wide_values"][:, 6:] < 0):
                raise ValueError("wide_values: expected squared norms >= 0 in columns 6, 7")
            state.update(
                wide_samples_=arrays["wide_samples"].astype(np.float64),
                wide_values_=arrays["wide_values"].astype(np.float64),
                spacing_=np.where(spacing == -1.0, np.inf, spacing),
            )
        if (state["params_"][PARAMS_INDEX] > 0) != wide:
            raise ValueError("the wide prior's bandwidth does not match the prior")
        state["prior_"] = None
        if prior_meta is not None:
            state["prior_"] = prior_from_arrays(arrays, prior_meta, path)
            check_prior_attractor(
                state["prior_"], state["attractor_pos_"], state["attractor_quat_"]
            )
        elif len(own) != len(arrays):
            raise ValueError("prior arrays without a prior header")
        for b in ("pos", "quat"):
            state[f"lyapunov_{b}_"] = {
                k: arrays[f"{k}_{b}"].astype(np.float64) for k in ("P0", "P", "mu")
            }
        state.update(
            time_scale_=float(meta["time_scale"]),
            dt_=float(meta["dt"]),
            pos_unit_=str(meta["pos_unit"]),
            frame_=str(meta["frame"]),
            n_params_=int(meta["n_params"]),
            lyapunov_objective_=dict(meta["lyapunov_objective"]),
            certificate_=None,
        )
        params = dict(meta["params"])
        if version == 1:  # the hyperparameters added since, at the values version 1 used
            for name, value in _VERSION_1_PARAMS.items():
                params.setdefault(name, value)
        if version < 3:
            params.setdefault("correction", "blockwise")
        if (params.get("correction", "blockwise") == "joint") != (state["params_"][19] > 0):
            raise ValueError(f"correction {params.get('correction')!r} does not match the params")
        if (params.get("prior", "none") == "none") != (state["prior_"] is None):
            raise ValueError(f"prior {params.get('prior')!r} does not match the arrays")
        model = from_state(cls(**params), state)
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: inconsistent {cls.__name__} model file ({exc})") from None
    from policies.clf_certificate import check_clf_certificate

    report = check_clf_certificate(model, random_state=model.random_state)
    if not report.passed:
        raise ModelFileError(f"{path}: the model fails its certificate: {report.reason}")
    model.certificate_ = report
    return model


#: Hyperparameters added after version 1, at the values that reproduce a version 1 model.
_VERSION_1_PARAMS = {"prior": "none", "uphill_rate": 0.0, "far_pull": 0.0}

_ARRAYS = ("attractor_pos", "attractor_quat", "samples", "velocities", "params", "pos_bounds")


def from_state(model, state: dict):
    """Assign learned state (all at once, after every step that can fail) and build the kernel."""
    lp, lq = state["lyapunov_pos_"], state["lyapunov_quat_"]
    for blk in (lp, lq):
        if np.any(np.linalg.eigvalsh(blk["P0"]) <= 0) or any(
            np.linalg.eigvalsh(0.5 * (p + p.T)).min() < -1e-12 for p in blk["P"]
        ):
            raise ValueError("WSAQF matrices: P0 must be positive definite and every P_l PSD")
    q_att = state["attractor_quat_"]
    tree = _kdtree.build(state["samples_"], state["velocities_"])
    wide = None
    if state.get("wide_samples_") is not None:
        wide = (
            *_kdtree.build(state["wide_samples_"], state["wide_values_"]),
            np.ascontiguousarray(state["spacing_"][tree[2]]),
        )
    kernel = (
        np.ascontiguousarray(state["attractor_pos_"]),
        np.ascontiguousarray(q_att),
        np.ascontiguousarray(s3_tangent_basis(q_att)),
        np.ascontiguousarray(matrix_from_quat(q_att)),
        np.ascontiguousarray(state["params_"]),
        np.ascontiguousarray(lp["P0"]),
        np.ascontiguousarray(lp["P"]),
        np.ascontiguousarray(lp["mu"]),
        np.ascontiguousarray(lq["P0"]),
        np.ascontiguousarray(lq["P"]),
        np.ascontiguousarray(lq["mu"]),
        *tree,
    )
    for k, val in state.items():
        setattr(model, k, val)
    model._kernel = kernel
    model._wide_kernel = wide
    return model
