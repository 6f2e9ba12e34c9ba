"""The model file of :class:`policies.CLFSE3DS` (:mod:`se3ds_gym.model_file`, kind ``CLFSE3DS``,
version 4), and the construction of a fitted model from its learned state.

Arrays: ``attractor_pos`` (3,), ``attractor_quat`` (4,), ``samples`` (M, 6), ``targets`` (M, 6),
``pos_bounds`` (2, 3), ``rates`` (N_LEVELS,) (the guarantee's rates by level of ``V``), per block
``b`` in {pos, quat} the WSAQF ``P0_b`` (3, 3), ``P_b``
(L, 3, 3), ``mu_b`` (L, 3); with a wide regression ``wide_samples`` (Mw, 6), ``wide_values``
(Mw, 8) and ``spacing`` (M,) (-1 stands for no sample of another demo, +inf); for a model
moved to a new goal (:meth:`policies.CLFSE3DS.with_attractor`) ``move_delta`` (3,) and
``move_rotvec`` (3,) (the move from the goal it was fitted for; the attractor arrays hold the
new goal); with a prior its
SE3LPVDS flow's arrays prefixed ``prior_`` (that model's own layout, checked as a stand-alone
SE3LPVDS file is).

Header meta: ``params`` (the hyperparameters, the parameter objects as dicts of their own
parameters), ``scales`` (:class:`policies.clf.fit.DataScales`, by name), ``pos_unit``, ``frame``,
``n_params``, ``lyapunov_objective`` and the prior flow's header (or null).

Nothing else is stored: the kernel's scalars are derived from the scales and the fixed
constants (:func:`policies.clf.fit.kernel_scalars`), the guarantee's levels and time are
derived again from the checked WSAQFs, scales and rates (rates whose bound exceeds the horizon
are refused), the KD-trees are built from the samples, and the
certificate is checked again on load with its own seed. Every value is checked against its
range first (the message names the field): a file edited into a model that is unstable, slow or
not finite is refused.

Versions 1-3 (the first CLFSE3DS, with positional kernel parameters and a rate guaranteed only
in the limit) are refused with a message to refit: their guarantee is not the one this version
states, and their parameters have no meaning in it.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from policies import _kdtree
from policies._persistence import ModelFileMixin  # noqa: F401 - the prior's own file layout
from policies.clf.fit import (
    DataScales,
    count_params,
    kernel_scalars,
    level_bounds,
    model_guarantee,
)
from policies.clf.guarantee import N_LEVELS
from policies.clf.kernel import Geometry, Lyapunov, Tree, WideTree
from policies.clf.lyapunov import FACTOR_BOUND, MAX_CONDITION, WSAQF, WSAQFParams
from policies.clf.prior import SE3LPVDSPrior, check_flow_attractor
from policies.se3_lpvds import SE3LPVDS
from se3ds_gym.errors import ModelFileError
from se3ds_gym.model_file import check_model_arrays, load_model_file, save_model_file
from se3ds_gym.quaternion import matrix_from_quat
from se3ds_gym.s3 import s3_tangent_basis

__all__ = ["FILE_VERSION", "from_state", "load_clf", "save_clf"]

FILE_VERSION = 4
#: The versions of the first CLFSE3DS, refused with a message to refit.
OLD_VERSIONS = (1, 2, 3)
#: Units a model file may name.
POS_UNITS = ("m", "cm", "mm")
#: Bound on the magnitude of every position-like value, in extents (samples, bounds, WSAQF
#: centres in spread units are bounded separately).
MAX_EXTENTS = 1e6
_PREFIX = "prior_"
_ARRAYS = ("attractor_pos", "attractor_quat", "samples", "targets", "pos_bounds")


def _serial_params(model) -> dict:
    params = model.get_params(deep=False)
    params["prior"] = None if model.prior is None else model.prior.get_params()
    params["lyapunov"] = model.lyapunov.get_params()
    return params


def save_clf(model, path):
    """Write the fitted model (:mod:`policies.clf.file`, version 4)."""
    arrays = {n: getattr(model, n + "_") for n in _ARRAYS}
    if model.wide_samples_ is not None:
        arrays["wide_samples"] = model.wide_samples_
        arrays["wide_values"] = model.wide_values_
        arrays["spacing"] = np.where(np.isinf(model.spacing_), -1.0, model.spacing_)
    prior_meta = None
    if model.flow_ is not None:
        arrays.update({_PREFIX + k: v for k, v in model.flow_._arrays().items()})
        prior_meta = model.flow_._meta()
    arrays["rates"] = model.guarantee_.rates
    if model.move_ is not None:
        arrays["move_delta"] = model.move_.delta
        arrays["move_rotvec"] = model.move_.rotvec
    for b in ("pos", "quat"):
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


def _rows(arrays: dict, name: str) -> int:
    """The first dimension a member declares (0 when absent or 0-d: the shape check then names
    it)."""
    a = arrays.get(name)
    return a.shape[0] if a is not None and a.ndim >= 1 else 0


class _Bad(ValueError):
    """A value out of its range; the message names it."""


def _number(meta: dict, name: str, *, lo=None, hi=None, lo_open=True, integer=False):
    if name not in meta:
        raise _Bad(f"{name}: missing")
    v = meta[name]
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
        raise _Bad(f"{name}: expected a finite number, got {v!r}")
    if integer and not float(v).is_integer():
        raise _Bad(f"{name}: expected an integer, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise _Bad(f"{name}: expected {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and v > hi:
        raise _Bad(f"{name}: expected <= {hi:g}, got {v!r}")
    return int(v) if integer else float(v)


def _check_scales(raw) -> DataScales:
    if not isinstance(raw, dict) or set(raw) != set(DataScales._fields):
        got = sorted(raw) if isinstance(raw, dict) else type(raw).__name__
        raise _Bad(f"scales: expected the fields {list(DataScales._fields)}, got {got}")
    s = {n: _number(raw, n, lo=0.0, lo_open=n != "wide_h") for n in DataScales._fields}
    s = DataScales(**{k: s[k] for k in DataScales._fields})
    if not s.dt < s.time_scale:
        raise _Bad(f"scales.dt: expected less than time_scale ({s.time_scale:g}), got {s.dt:g}")
    for name in ("w", "h", "wide_h"):
        if getattr(s, name) > MAX_EXTENTS * s.extent:
            raise _Bad(
                f"scales.{name}: expected at most {MAX_EXTENTS:g} extents, got {getattr(s, name):g}"
            )
    return s


def _check_scale_limits(s: DataScales) -> None:
    """The scales against what demos can give (after ``extent`` is checked against the bounds):
    every sample lies in the box (diagonal ``extent``) and every chart point in the ball of
    radius ``pi / 2``, so no step moves farther than those and no spread exceeds them."""
    limits = {
        "spread_pos": (1e-9 * s.extent, s.extent),
        "spread_quat": (1e-12, 0.5 * math.pi),
        "speed_pos": (0.0, s.extent / s.dt),
        "speed_quat": (0.0, math.pi / s.dt),
    }
    for name, (lo, hi) in limits.items():
        v = getattr(s, name)
        if not lo < v <= hi * (1 + 1e-9):
            raise _Bad(f"scales.{name}: expected a value in ({lo:.4g}, {hi:.4g}], got {v:.4g}")


def _check_array(name, a, *, bound=None, lo=None):
    if not np.all(np.isfinite(a)):
        raise _Bad(f"{name}: expected finite values")
    if bound is not None and np.abs(a).max(initial=0.0) > bound:
        raise _Bad(f"{name}: expected |values| <= {bound:.4g}, got {np.abs(a).max():.4g}")
    if lo is not None and a.min(initial=np.inf) < lo:
        raise _Bad(f"{name}: expected values >= {lo:g}, got {a.min():.4g}")


def _check_wsaqf(b: str, arrays: dict) -> WSAQFParams:
    p0, p, mu = (arrays[f"{k}_{b}"].astype(np.float64) for k in ("P0", "P", "mu"))
    for name, a in ((f"P0_{b}", p0), (f"P_{b}", p), (f"mu_{b}", mu)):
        _check_array(name, a, bound=1e6)
    if not np.allclose(p0, p0.T, rtol=0, atol=1e-12 * (1 + np.abs(p0).max())):
        raise _Bad(f"P0_{b}: expected a symmetric matrix")
    eig = np.linalg.eigvalsh(0.5 * (p0 + p0.T))
    if not eig.min() > 0 or eig.max() > (MAX_CONDITION + 1.0) * 1.000001 * eig.min():
        raise _Bad(
            f"P0_{b}: expected positive definite with condition number at most "
            f"{MAX_CONDITION + 1:g}, got eigenvalues {eig.min():.4g}..{eig.max():.4g}"
        )
    for ell, pl in enumerate(p):
        if not np.allclose(pl, pl.T, rtol=0, atol=1e-12 * (1 + np.abs(pl).max())):
            raise _Bad(f"P_{b}[{ell}]: expected a symmetric matrix")
        e = np.linalg.eigvalsh(0.5 * (pl + pl.T))
        limit = 3.0 * FACTOR_BOUND**2 * 3.0  # |L_l|_F^2 with entries within +-FACTOR_BOUND
        if e.min() < -1e-12 * max(1.0, e.max()) or e.max() > limit:
            raise _Bad(
                f"P_{b}[{ell}]: expected positive semidefinite with eigenvalues at most "
                f"{limit:g}, got {e.min():.4g}..{e.max():.4g}"
            )
    return WSAQFParams(p0, p, mu)


def _params(meta: dict, cls):
    raw = meta.get("params")
    if not isinstance(raw, dict):
        raise _Bad("params: expected a dict of hyperparameters")
    known = set(cls().get_params(deep=False))
    if set(raw) != known:
        raise _Bad(f"params: expected the hyperparameters {sorted(known)}, got {sorted(raw)}")
    params = dict(raw)
    prior = params["prior"]
    if prior is not None:
        if not isinstance(prior, dict) or set(prior) != set(SE3LPVDSPrior().get_params()):
            raise _Bad(f"params.prior: expected the parameters of an SE3LPVDSPrior, got {prior!r}")
        params["prior"] = SE3LPVDSPrior(**prior)
    lyap = params["lyapunov"]
    if not isinstance(lyap, dict) or set(lyap) != set(WSAQF().get_params()):
        raise _Bad(f"params.lyapunov: expected the parameters of a WSAQF, got {lyap!r}")
    params["lyapunov"] = WSAQF(**lyap)
    model = cls(**params)
    try:
        h = model.check_params()
    except ValueError as exc:
        raise _Bad(f"params.{exc}") from None
    return model, h


def load_clf(cls, path):
    """Read a model written by :func:`save_clf`, check every value, rebuild it and re-check its
    certificate (module docstring).

    Raises
    ------
    FileNotFoundError
    se3ds_gym.ModelFileError
        Not a model file, another kind or version, a value out of its range (named), or a model
        that fails its certificate.
    """
    arrays, meta, version = load_model_file(
        path, kind=cls.__name__, versions=(*OLD_VERSIONS, FILE_VERSION)
    )
    if version in OLD_VERSIONS:
        raise ModelFileError(
            f"{path}: a version {version} CLFSE3DS file (the first CLFSE3DS, whose guarantee "
            f"is not this version's); refit the model on its demos and save it again"
        )
    try:
        model, h = _params(meta, cls)
        scales = _check_scales(meta.get("scales"))
        n_terms = h["lyapunov"].n_terms
        m = _rows(arrays, "samples")
        wide = h["prior"] is not None and h["prior"]["wide_bandwidth"] is not None
        expected = {
            "attractor_pos": (3,),
            "attractor_quat": (4,),
            "samples": (m, 6),
            "targets": (m, 6),
            "pos_bounds": (2, 3),
            "rates": (N_LEVELS,),
        }
        for b in ("pos", "quat"):
            expected.update({f"P0_{b}": (3, 3), f"P_{b}": (n_terms, 3, 3), f"mu_{b}": (n_terms, 3)})
        moved = "move_delta" in arrays or "move_rotvec" in arrays
        if moved:
            expected.update(move_delta=(3,), move_rotvec=(3,))
        if wide:
            mw = _rows(arrays, "wide_samples")
            expected.update(wide_samples=(mw, 6), wide_values=(mw, 8), spacing=(m,))
        own = {k: v for k, v in arrays.items() if not k.startswith(_PREFIX)}
        check_model_arrays(path, own, expected)
        if m < 1:
            raise _Bad("samples: expected at least one sample")
        big = MAX_EXTENTS * scales.extent
        state = {n + "_": arrays[n].astype(np.float64) for n in _ARRAYS}
        _check_array("attractor_pos", state["attractor_pos_"], bound=1e12)
        q = state["attractor_quat_"]
        _check_array("attractor_quat", q)
        if abs(float(np.linalg.norm(q)) - 1.0) > 1e-9:
            raise _Bad(
                f"attractor_quat: expected a unit quaternion, got norm {np.linalg.norm(q):.6g}"
            )
        _check_array("samples", state["samples_"], bound=big)
        speed = 1e3 * (scales.speed_pos + scales.w * scales.speed_quat)
        _check_array("targets", state["targets_"], bound=speed)
        lo, hi = state["pos_bounds_"]
        _check_array("pos_bounds", state["pos_bounds_"] - state["attractor_pos_"], bound=big)
        if np.any(lo > hi):
            raise _Bad("pos_bounds: expected the lower corner below the upper one")
        ext = float(np.linalg.norm(hi - lo))
        if not math.isclose(ext, scales.extent, rel_tol=1e-9):
            raise _Bad(
                f"scales.extent: expected the diagonal of pos_bounds ({ext:.6g}), got "
                f"{scales.extent:.6g}"
            )
        _check_scale_limits(scales)
        if np.abs(state["samples_"][:, 3:]).max() > scales.w * 0.5 * math.pi * (1 + 1e-9):
            raise _Bad("samples: expected orientation coordinates within w pi / 2")
        lyap = {b: _check_wsaqf(b, arrays) for b in ("pos", "quat")}
        state["move_"] = None
        if moved:
            from policies.clf.move import GoalMove

            delta = arrays["move_delta"].astype(np.float64)
            rotvec = arrays["move_rotvec"].astype(np.float64)
            _check_array("move_delta", delta, bound=2.0 * scales.extent)
            _check_array("move_rotvec", rotvec, bound=math.pi * (1 + 1e-9))
            state["move_"] = GoalMove(delta, rotvec)
        state.update(wide_samples_=None, wide_values_=None, spacing_=None)
        if wide:
            wz, wv = (
                arrays["wide_samples"].astype(np.float64),
                arrays["wide_values"].astype(np.float64),
            )
            spacing = arrays["spacing"].astype(np.float64)
            _check_array("wide_samples", wz, bound=big)
            _check_array("wide_values", wv, bound=speed**2)
            _check_array("spacing", spacing, bound=big)
            if np.any((spacing < 0) & (spacing != -1.0)):
                raise _Bad("spacing: expected distances >= 0 or -1 (no other demo)")
            if np.any(wv[:, 6:] < 0):
                raise _Bad("wide_values: expected squared norms >= 0 in columns 6, 7")
            if not scales.wide_h > 0:
                raise _Bad("scales.wide_h: expected > 0 with a wide regression")
            state.update(
                wide_samples_=wz,
                wide_values_=wv,
                spacing_=np.where(spacing == -1.0, np.inf, spacing),
            )
        elif scales.wide_h != 0:
            raise _Bad("scales.wide_h: expected 0 without a wide regression")
        flow = None
        prior_meta = meta.get("prior")
        has_prior_arrays = len(own) != len(arrays)
        if h["prior"] is not None:
            if not isinstance(prior_meta, dict):
                raise _Bad("prior: expected the prior flow's header")
            sub = {k[len(_PREFIX) :]: v for k, v in arrays.items() if k.startswith(_PREFIX)}
            flow = SE3LPVDS._from_arrays(sub, prior_meta, path)
            if flow.convergence_horizon is not None:
                raise _Bad("prior: expected a flow without a convergence horizon")
            goal = (state["attractor_pos_"], state["attractor_quat_"])
            if state["move_"] is not None:
                from policies.clf.move import learned_goal

                goal = learned_goal(*goal, state["move_"])
            check_flow_attractor(flow, *goal)
        elif prior_meta is not None or has_prior_arrays:
            raise _Bad("prior: a prior flow's header or arrays in a model without a prior")
        unit, frame = meta.get("pos_unit"), meta.get("frame")
        if unit not in POS_UNITS:
            raise _Bad(f"pos_unit: expected one of {list(POS_UNITS)}, got {unit!r}")
        if not isinstance(frame, str) or not frame:
            raise _Bad(f"frame: expected a name, got {frame!r}")
        objective = meta.get("lyapunov_objective")
        if not isinstance(objective, dict) or set(objective) != {"pos", "quat"}:
            raise _Bad("lyapunov_objective: expected the entries pos and quat")
        for k in ("pos", "quat"):
            try:
                _number(objective, k, lo=-1.0, lo_open=False, hi=1.0)
            except _Bad as exc:
                raise _Bad(f"lyapunov_objective.{exc}") from None
        state.update(
            flow_=flow,
            lyapunov_pos_=lyap["pos"],
            lyapunov_quat_=lyap["quat"],
            lyapunov_objective_={k: float(v) for k, v in objective.items()},
            scales_=scales,
            selection_=None,
            pos_unit_=unit,
            frame_=frame,
            certificate_=None,
        )
        levels = level_bounds(
            scales, lyap["pos"], lyap["quat"], state["pos_bounds_"], state["attractor_pos_"]
        )
        rates = arrays["rates"].astype(np.float64)
        _check_array("rates", rates)
        try:
            state["guarantee_"] = model_guarantee(h, scales, rates, levels)
        except ValueError as exc:
            raise _Bad(str(exc)) from None
        n_params = _number(meta, "n_params", lo=0, lo_open=False, integer=True)
        state["n_params_"] = count_params(state)
        if n_params != state["n_params_"]:
            raise _Bad(
                f"n_params: expected {state['n_params_']} (the arrays' count), got {n_params}"
            )
        model = from_state(model, state)
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError, ArithmeticError) as exc:
        raise ModelFileError(f"{path}: invalid {cls.__name__} model file: {exc}") from None
    from policies.clf.certificate import check_clf_certificate

    report = check_clf_certificate(model)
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

        move = kernel_move(state["attractor_pos_"], q_att, state["move_"], state["samples_"])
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
