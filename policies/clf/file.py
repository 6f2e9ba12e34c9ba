"""The model file of :class:`policies.CLFSE3DS` (:mod:`se3ds_gym.model_file`, kind ``CLFSE3DS``,
version 4), and the construction of a fitted model from its learned state.

Arrays: ``attractor_pos`` (3,), ``attractor_quat`` (4,), ``samples`` (M, 6), ``targets`` (M, 6),
``pos_bounds`` (2, 3), ``rates`` (N_LEVELS,) (the guarantee's rates by level of ``V``), per block
``b`` in {pos, quat} the WSAQF ``P0_b`` (3, 3), ``P_b`` (L, 3, 3), ``mu_b`` (L, 3); with a wide
regression ``wide_samples`` (Mw, 6), ``wide_values`` (Mw, 8) and ``spacing`` (M,) (-1 stands for
no sample of another demo, +inf); for a model moved to a new goal
(:meth:`policies.CLFSE3DS.with_attractor`) ``move_delta`` (3,) and ``move_rotvec`` (3,) (the
move from the goal it was fitted for; the attractor arrays hold the new goal); with a prior its
SE3LPVDS flow's arrays prefixed ``prior_`` (that model's own layout).

Header meta: ``params`` (the hyperparameters, the parameter objects as dicts of their own
parameters), ``scales`` (:class:`policies.clf.fit.DataScales`, by name), ``pos_unit``, ``frame``,
``n_params``, ``lyapunov_objective`` and the prior flow's header (or null).

Loading checks the file against its schema (:func:`policies.clf.schema.file_schema`: every
member and header field by range, the prior flow as a component, the rules that relate them)
before anything is built, builds the model from the checked values only, then refuses it unless
its twist is finite on its demos' box scaled by 100
(:func:`se3ds_gym.model_schema.check_finite_predictions`) and it passes its certificate, checked
again with its own seed: a file edited into a model that is unstable, slow or not finite is
refused. Nothing else is stored: the kernel's scalars are derived from the scales and the fixed
constants (:func:`policies.clf.fit.kernel_scalars`), the guarantee's levels and time from the
checked WSAQFs, scales and rates, the KD-trees from the samples.

Versions 1-3 (the first CLFSE3DS, with positional kernel parameters and a rate guaranteed only
in the limit) are refused with a message to refit: their guarantee is not the one this version
states, and their parameters have no meaning in it.
"""

from __future__ import annotations

import numpy as np

from policies import _kdtree
from policies.clf.fit import kernel_scalars
from policies.clf.kernel import Geometry, Lyapunov, Tree, WideTree
from policies.clf.schema import ARRAYS, BLOCKS, PREFIX, checked_state, file_schema
from policies.se3_lpvds import SE3LPVDS
from se3ds_gym.errors import ModelFileError
from se3ds_gym.model_file import load_model_file, save_model_file
from se3ds_gym.model_schema import check_finite_predictions
from se3ds_gym.quaternion import matrix_from_quat
from se3ds_gym.s3 import s3_tangent_basis

__all__ = ["FILE_VERSION", "file_schema", "from_state", "load_clf", "save_clf"]

FILE_VERSION = 4
#: The versions of the first CLFSE3DS, refused with a message to refit.
OLD_VERSIONS = (1, 2, 3)


def _serial_params(model) -> dict:
    params = model.get_params(deep=False)
    params["prior"] = None if model.prior is None else model.prior.get_params()
    params["lyapunov"] = model.lyapunov.get_params()
    return params


def save_clf(model, path):
    """Write the fitted model (:mod:`policies.clf.file`, version 4)."""
    arrays = {n: getattr(model, n + "_") for n in ARRAYS}
    if model.wide_samples_ is not None:
        arrays["wide_samples"] = model.wide_samples_
        arrays["wide_values"] = model.wide_values_
        arrays["spacing"] = np.where(np.isinf(model.spacing_), -1.0, model.spacing_)
    prior_meta = None
    if model.flow_ is not None:
        flow_arrays, prior_meta = model.flow_.file_contents()
        arrays.update({PREFIX + k: v for k, v in flow_arrays.items()})
    arrays["rates"] = model.guarantee_.rates
    if model.move_ is not None:
        arrays["move_delta"] = model.move_.delta
        arrays["move_rotvec"] = model.move_.rotvec
    for b in BLOCKS:
        par = getattr(model, f"lyapunov_{b}_")
        arrays.update({f"P0_{b}": par.p0, f"P_{b}": par.p, f"mu_{b}": par.mu})
    meta = {
        "params": _serial_params(model),
        "scales": model.scales_._asdict(),
        "pos_unit": model.pos_unit_,
        "frame": model.frame_,
        "n_params": model.n_params_,
        "lyapunov_objective": dict(model.lyapunov_objective_),
        "prior": prior_meta,
    }
    return save_model_file(
        path, kind=type(model).__name__, version=FILE_VERSION, arrays=arrays, meta=meta
    )


def _retired(cls) -> dict[int, str]:
    return {
        v: (
            f"a version {v} {cls.__name__} file (the first {cls.__name__}, whose guarantee is "
            "not this version's); refit the model on its demos and save it again"
        )
        for v in OLD_VERSIONS
    }


def load_clf(cls, path):
    """Read a model written by :func:`save_clf`: check the file against :func:`file_schema`,
    build the model from the checked values, and check that its twist is finite on its demos'
    box scaled by 100 and that it passes its certificate (module docstring).

    Raises
    ------
    FileNotFoundError
    se3ds_gym.ModelFileError
        Not a model file, another kind or version, a member or header field outside the schema
        (the message names it and the bound), a model whose twist is not finite, or one that
        fails its certificate.
    """
    schema = file_schema(cls)
    arrays, meta, _ = load_model_file(
        path,
        kind=cls.__name__,
        versions=(FILE_VERSION,),
        members=schema.member_names(),
        retired=_retired(cls),
    )
    # the WSAQFs' number of terms is a hyperparameter: the header first, then every member
    n_terms = schema.check_meta(meta, path)["params"]["lyapunov"].n_terms
    checked = schema.check(arrays, meta, path, dims={"n_terms": n_terms})
    prior = checked.parts["prior"]
    flow = None if prior is None else SE3LPVDS.from_checked(prior)
    try:
        model = from_state(cls(**checked.meta["params"]), checked_state(checked, flow))
    except (KeyError, TypeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise ModelFileError(f"{path}: inconsistent {cls.__name__} model file ({exc})") from None
    check_finite_predictions(model.predict, model.pos_bounds_, path)
    from policies.clf.certificate import check_clf_certificate

    try:
        report = check_clf_certificate(model)
    except ArithmeticError as exc:
        raise ModelFileError(
            f"{path}: the model's certificate cannot be computed ({type(exc).__name__}: {exc})"
        ) from None
    if not report.passed:
        raise ModelFileError(f"{path}: the model fails its certificate: {report.reason}")
    model.certificate_ = report
    return model


def from_state(model, state: dict):
    """Assign learned state (all at once, after every step that can fail) and build the kernel's
    named tuples."""
    q_att = state["attractor_quat_"]
    lp, lq = state["lyapunov_pos_"], state["lyapunov_quat_"]
    c = np.ascontiguousarray
    geo = Geometry(
        c(state["attractor_pos_"]), c(q_att), c(s3_tangent_basis(q_att)), c(matrix_from_quat(q_att))
    )
    lyap = Lyapunov(
        c(lp.p0), c(lp.p), c(lp.mu), c(lq.p0), c(lq.p), c(lq.mu), c(state["guarantee_"].rates)
    )
    tree = Tree(*_kdtree.build(state["samples_"], state["targets_"]))
    wide = None
    if state.get("wide_samples_") is not None:
        wide = WideTree(
            *_kdtree.build(state["wide_samples_"], state["wide_values_"]),
            c(state["spacing_"][tree.order]),
        )
    move = None
    if state.get("move_") is not None:
        from policies.clf.move import kernel_move

        move = kernel_move(
            state["attractor_pos_"], q_att, state["move_"], state["samples_"],
            state["scales_"].extent,
        )  # fmt: skip
    prior = getattr(model, "prior", None)
    scalars = kernel_scalars(
        state["scales_"],
        state["guarantee_"],
        has_prior=state["flow_"] is not None,
        agreement_power=0.0 if prior is None else float(prior.agreement_power),
    )
    for k, val in state.items():
        setattr(model, k, val)
    model._kernel = (geo, lyap, tree, wide, scalars, move)
    return model
