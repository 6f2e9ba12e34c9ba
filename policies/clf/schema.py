"""The schema of the :class:`policies.CLFSE3DS` model file (:mod:`policies.clf.file` has the
layout; :mod:`se3ds_gym.model_schema` the machinery).

:func:`file_schema` declares every member (dtype, shape in ``M`` samples, ``Mw`` wide samples
and ``L`` = ``params.lyapunov.n_terms`` terms, value range, constraints: a unit attractor, an
ordered box, WSAQF matrices whose spectra the fit's parametrisation bounds, squared norms and
distances that cannot be negative) and every header field (the hyperparameters by name and
range, then the estimator's own ``check_params``; the scales by name, positive and finite; the
unit from a closed set; the frame; the parameter count; the Lyapunov objective in [-1, 1]), the
prior flow as a component checked with :meth:`policies.SE3LPVDS.file_schema`, and the rules that
relate them:

- ``scales.dt < scales.time_scale``; ``scales.w``, ``h`` and ``wide_h`` at most
  :data:`MAX_EXTENTS` extents, and ``wide_h > 0`` exactly with a wide regression;
- ``scales.extent`` is the diagonal of ``pos_bounds``; the spreads and speeds are within what
  demos in that box can give (``spread_pos`` at most the extent, ``speed_pos`` at most one extent
  per step, which bounds the far field's step by twice the extent, ``speed_quat`` at most pi
  rad per step);
- positions within :data:`MAX_EXTENTS` extents of the attractor, the targets within 1000 times
  the demos' largest speed, the samples' orientation coordinates within ``w pi / 2``;
- a moved model holds both ``move_delta`` and ``move_rotvec``, its move within 2 extents;
- the prior flow has no convergence horizon, the model's unit and frame, and its attractor is
  the goal the model was fitted for (the attractor moved back, for a moved model);
- the rates are in ``(0, MAX_STEP_DECAY / dt]`` and bound the time to converge within the
  horizon (:func:`policies.clf.fit.model_guarantee`);
- ``n_params`` is the model's count (:func:`policies.clf.fit.count_params`, with the prior
  flow's own ``n_params``, which its component's load checks).

Every failure names the member or header field and the bound it broke.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from policies.clf.fit import DataScales, count_params, level_bounds, model_guarantee
from policies.clf.guarantee import MAX_HORIZON, N_LEVELS
from policies.clf.lyapunov import FACTOR_BOUND, MAX_CONDITION, WSAQF, WSAQFParams
from policies.clf.move import GoalMove, learned_goal
from policies.clf.prior import SE3LPVDSPrior, check_flow_attractor
from policies.se3_lpvds import SE3LPVDS
from se3ds_gym.model_file import MAX_MEMBER_BYTES
from se3ds_gym.model_schema import (
    MIN_TIME_S,
    POS_UNIT,
    POSITION,
    POSITION_LIMIT,
    AnyOf,
    Bool,
    CheckedFile,
    Choice,
    Component,
    Field,
    Int,
    Member,
    Nullable,
    Ordered,
    Real,
    Record,
    Rule,
    Schema,
    Text,
    UnitNorm,
    Violation,
)

__all__ = ["FIELDS", "MAX_EXTENTS", "MEMBERS", "RULES", "SCALES", "checked_state", "file_schema"]

#: Bound on the magnitude of every position-like value relative to the attractor and of the
#: bandwidths, in extents.
MAX_EXTENTS = 1e6
#: Largest absolute entry of a WSAQF's matrices and centres (spread units).
WSAQF_LIMIT = 1e6
#: Smallest eigenvalue of a ``P0`` (the fit's have trace 3 and condition at most
#: ``MAX_CONDITION + 1``, hence eigenvalues of at least 3 / 203).
MIN_P0_EIGENVALUE = 1e-6
#: Largest eigenvalue of a ``P_l = L_l L_l^T`` with entries of ``L_l`` within +-FACTOR_BOUND
#: (at most ``|L_l|_F^2``).
MAX_P_EIGENVALUE = 3.0 * FACTOR_BOUND**2 * 3.0
#: Largest absolute velocity a file may hold (demo units / s): the largest position over the
#: shortest duration.
VELOCITY_LIMIT = POSITION_LIMIT / MIN_TIME_S
#: Most rows a member may have (each is at least 6 float64).
MAX_ROWS = MAX_MEMBER_BYTES // 48
PREFIX = "prior_"
ARRAYS = ("attractor_pos", "attractor_quat", "samples", "targets", "pos_bounds")
BLOCKS = ("pos", "quat")
_HALF_PI = 0.5 * math.pi
#: Rounding allowed on the bounds a fit reaches (pi / 2, pi, ...).
_SLACK = 1.0 + 1e-9


# ---------------------------------------------------------------------------- domains
def _label(name: str) -> str:
    return f"header field {name!r}"


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


@dataclass(frozen=True)
class _Count:
    """A count: an integer >= 0 (an integral JSON number such as ``12.0`` is one too)."""

    def describe(self) -> str:
        return "an integer >= 0"

    def check(self, value, name: str) -> int:
        integral = isinstance(value, int) or (
            isinstance(value, float) and math.isfinite(value) and value.is_integer()
        )
        if isinstance(value, bool) or not integral or value < 0:
            raise Violation(f"{_label(name)} must be {self.describe()}, got {_short(value)}")
        return int(value)


@dataclass(frozen=True)
class _Hyperparameters:
    """The header's ``params``: each hyperparameter by name and range (``record``), the
    parameter objects (``prior``, ``lyapunov``) as dicts of their own parameters; the result,
    with the objects built, must pass the estimator's ``check_params``."""

    cls: type
    record: Record

    def describe(self) -> str:
        return f"valid {self.cls.__name__} hyperparameters"

    def check(self, value, name: str) -> dict:
        params = self.record.check(value, name)
        if params["prior"] is not None:
            params["prior"] = SE3LPVDSPrior(**params["prior"])
        params["lyapunov"] = WSAQF(**params["lyapunov"])
        try:
            self.cls(**params).check_params()
        except ValueError as exc:
            raise Violation(f"{_label(name)} is not {self.describe()} ({exc})") from None
        return params


@dataclass(frozen=True)
class _Scales:
    """The header's ``scales``: a :class:`policies.clf.fit.DataScales`, each field by name."""

    record: Record

    def describe(self) -> str:
        return "the fields of a DataScales"

    def check(self, value, name: str) -> DataScales:
        return DataScales(**self.record.check(value, name))


@dataclass(frozen=True)
class _Spectrum:
    """Symmetric matrices on the last two axes (to ``1e-12 (1 + max |entry|)``) whose eigenvalues
    lie within bounds: positive, at least ``low`` and with condition number at most
    ``condition`` (``definite``), or >= ``-1e-12 max(1, largest)`` and at most ``high``."""

    definite: bool
    low: float = 0.0
    condition: float = math.inf
    high: float = math.inf

    def describe(self) -> str:
        if self.definite:
            return (
                f"positive definite with eigenvalues >= {self.low:g} and condition number at "
                f"most {self.condition:g}"
            )
        return f"positive semidefinite with eigenvalues at most {self.high:g}"

    def check(self, a: np.ndarray, name: str) -> None:
        for idx in np.ndindex(a.shape[:-2]):
            m = a[idx]
            at = "".join(f"[{i}]" for i in idx)
            if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * (1.0 + np.abs(m).max())):
                raise Violation(f"member {name!r}{at} must be a symmetric matrix")
            e = np.linalg.eigvalsh(0.5 * (m + m.T))
            if self.definite:
                ok = e.min() >= self.low and e.max() <= self.condition * 1.000001 * e.min()
            else:
                ok = e.min() >= -1e-12 * max(1.0, e.max()) and e.max() <= self.high
            if not ok:
                raise Violation(
                    f"member {name!r}{at} must be {self.describe()}, got eigenvalues "
                    f"{e.min():.4g}..{e.max():.4g}"
                )


@dataclass(frozen=True)
class _NonNegativeColumns:
    """Columns ``columns`` of a 2-D member hold values >= 0 (``what``)."""

    columns: tuple[int, ...]
    what: str

    def check(self, a: np.ndarray, name: str) -> None:
        part = a[:, list(self.columns)]
        if np.any(part < 0):
            i, j = np.argwhere(part < 0)[0]
            cols = ", ".join(map(str, self.columns))
            raise Violation(
                f"member {name!r} must hold {self.what} >= 0 in columns {cols}, got "
                f"{part[i, j]:.6g} at [{i}, {self.columns[j]}]"
            )


@dataclass(frozen=True)
class _DistanceOrNone:
    """Distances >= 0, or exactly -1 (there is none)."""

    def check(self, a: np.ndarray, name: str) -> None:
        bad = (a < 0) & (a != -1.0)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise Violation(
                f"member {name!r} must hold distances >= 0 or -1 (no sample of another demo), "
                f"got {a[i]:.6g} at [{i}]"
            )


# ---------------------------------------------------------------------------- rules
def _scales(c: CheckedFile) -> DataScales:
    return c.meta["scales"]


def _dt_within_time_scale(c: CheckedFile) -> str | None:
    s = _scales(c)
    if s.dt < s.time_scale:
        return None
    return (
        f"{c.field_label('scales.dt')} = {s.dt:.6g} s must be less than "
        f"{c.field_label('scales.time_scale')} = {s.time_scale:.6g} s (the median demo step is "
        "shorter than the mean demo duration)"
    )


def _bandwidths_in_extents(c: CheckedFile) -> str | None:
    s = _scales(c)
    for name in ("w", "h", "wide_h"):
        v = getattr(s, name)
        if v > MAX_EXTENTS * s.extent:
            return (
                f"{c.field_label('scales.' + name)} = {v:.6g} must be at most {MAX_EXTENTS:g} "
                f"extents ({c.field_label('scales.extent')} = {s.extent:.6g})"
            )
    return None


def _extent_is_the_diagonal(c: CheckedFile) -> str | None:
    s = _scales(c)
    lo, hi = c.arrays["pos_bounds"]
    ext = float(np.linalg.norm(hi - lo))
    if math.isclose(ext, s.extent, rel_tol=1e-9):
        return None
    return (
        f"{c.field_label('scales.extent')} = {s.extent:.6g} must be the diagonal of "
        f"{c.member_label('pos_bounds')} ({ext:.6g})"
    )


def _scale_limits(c: CheckedFile) -> str | None:
    """The spreads and speeds against what demos can give: every sample lies in the box
    (diagonal ``extent``) and every chart point in the ball of radius ``pi / 2``, so no step
    moves farther than those and no spread exceeds them (``speed_pos`` bounds the far field's
    step, ``dt v_far``, by twice the extent)."""
    s = _scales(c)
    extent, dt = c.field_label("scales.extent"), c.field_label("scales.dt")
    limits = {
        "spread_pos": (1e-9 * s.extent, s.extent, f"at most the extent, {extent}"),
        "speed_pos": (0.0, s.extent / s.dt, f"one extent per step, {extent} / {dt}"),
        "speed_quat": (0.0, math.pi / s.dt, f"pi rad per step, pi / {dt}"),
    }
    for name, (lo, hi, why) in limits.items():
        v = getattr(s, name)
        if not lo < v <= hi * _SLACK:
            return (
                f"{c.field_label('scales.' + name)} = {v:.4g} must be in ({lo:.4g}, {hi:.4g}] "
                f"({why})"
            )
    return None


def _has_wide(meta: dict) -> bool:
    prior = meta["params"]["prior"]
    return prior is not None and prior.wide_bandwidth is not None


def _has_prior(meta: dict) -> bool:
    return meta["params"]["prior"] is not None


def _wide_bandwidth(c: CheckedFile) -> str | None:
    wide_h = _scales(c).wide_h
    if _has_wide(c.meta) and not wide_h > 0:
        return f"{c.field_label('scales.wide_h')} = {wide_h:g} must be > 0 with a wide regression"
    if not _has_wide(c.meta) and wide_h != 0:
        return f"{c.field_label('scales.wide_h')} = {wide_h:g} must be 0 without a wide regression"
    return None


def _largest(a: np.ndarray) -> float:
    return float(np.abs(a).max(initial=0.0))


def _within_extents(c: CheckedFile) -> str | None:
    big = MAX_EXTENTS * _scales(c).extent
    a = c.arrays
    rows = [("pos_bounds", a["pos_bounds"] - a["attractor_pos"], " of member 'attractor_pos'")]
    rows += [(n, a[n], "") for n in ("samples", "wide_samples", "spacing") if n in a]
    for name, values, of in rows:
        if _largest(values) > big:
            return (
                f"{c.member_label(name)} must be within {MAX_EXTENTS:g} extents ({big:.4g})"
                f"{of}, got {_largest(values):.4g}"
            )
    return None


def _velocities(c: CheckedFile) -> str | None:
    s = _scales(c)
    speed = 1e3 * (s.speed_pos + s.w * s.speed_quat)
    rows = [("targets", speed, "1000 times the demos' largest speed")]
    if "wide_values" in c.arrays:
        rows.append(("wide_values", speed**2, "its square"))
    for name, bound, what in rows:
        if _largest(c.arrays[name]) > bound:
            return (
                f"{c.member_label(name)} must hold |values| <= {bound:.4g} ({what}, from header "
                "fields 'scales.speed_pos', 'scales.w', 'scales.speed_quat'), got "
                f"{_largest(c.arrays[name]):.4g}"
            )
    return None


def _orientation_coordinates(c: CheckedFile) -> str | None:
    s = _scales(c)
    bound = s.w * _HALF_PI * _SLACK
    worst = _largest(c.arrays["samples"][:, 3:])
    if worst <= bound:
        return None
    return (
        f"{c.member_label('samples')} must hold orientation coordinates (columns 3-5) within "
        f"w pi / 2 = {bound:.4g} ({c.field_label('scales.w')}), got {worst:.4g}"
    )


def _move(c: CheckedFile) -> str | None:
    has = [n for n in ("move_delta", "move_rotvec") if n in c.arrays]
    if len(has) == 1:
        other = ({"move_delta", "move_rotvec"} - set(has)).pop()
        return f"{c.member_label(has[0])} without member {other!r} (a moved model holds both)"
    bound = 2.0 * _scales(c).extent
    if has and _largest(c.arrays["move_delta"]) > bound:
        return (
            f"{c.member_label('move_delta')} must be within 2 extents ({bound:.4g}), got "
            f"{_largest(c.arrays['move_delta']):.4g}"
        )
    return None


def _move_of(arrays: dict) -> GoalMove | None:
    if "move_delta" not in arrays:
        return None
    return GoalMove(arrays["move_delta"], arrays["move_rotvec"])


class _Attractor(NamedTuple):
    """A flow's attractor, as :func:`policies.clf.prior.check_flow_attractor` reads it."""

    attractor_pos_: np.ndarray
    attractor_quat_: np.ndarray


def _prior_flow(c: CheckedFile) -> str | None:
    """The prior flow: not moved, no convergence horizon (the CLF correction bounds the whole
    policy's time), the model's unit and frame, and the goal the regression was fitted for."""
    prior = c.parts["prior"]
    if prior is None:
        return None
    horizon = prior.meta["params"]["convergence_horizon"]
    if horizon is not None:
        return (
            f"{prior.field_label('params')} must have convergence_horizon = null (the prior "
            f"flow has none), got {horizon!r}"
        )
    if prior.meta.get("moved", False):
        return (
            f"{prior.field_label('moved')} must be false (a CLFSE3DS moves through its own "
            "members 'move_delta', 'move_rotvec', never through its prior flow's)"
        )
    for name in ("pos_unit", "frame"):
        if prior.meta[name] != c.meta[name]:
            return (
                f"{prior.field_label(name)} = {prior.meta[name]!r} must be "
                f"{c.field_label(name)} = {c.meta[name]!r} (the prior flow is fitted on the same "
                "demos)"
            )
    goal = (c.arrays["attractor_pos"], c.arrays["attractor_quat"])
    move = _move_of(c.arrays)
    if move is not None:
        goal = learned_goal(*goal, move)
    flow = _Attractor(prior.arrays["attractor_pos"], prior.arrays["attractor_quat"])
    try:
        check_flow_attractor(flow, *goal)
    except ValueError:
        moved = ", moved back by members 'move_delta', 'move_rotvec'" if move else ""
        return (
            f"members 'prior_attractor_pos', 'prior_attractor_quat' (the prior flow's "
            f"attractor) must be the goal the model was fitted for (members 'attractor_pos', "
            f"'attractor_quat'{moved})"
        )
    return None


def _wsaqf(c: CheckedFile, b: str) -> WSAQFParams:
    return WSAQFParams(c.arrays[f"P0_{b}"], c.arrays[f"P_{b}"], c.arrays[f"mu_{b}"])


def _guarantee(c: CheckedFile):
    """The :class:`policies.clf.guarantee.Guarantee` of the file's rates (ValueError or
    OverflowError when they give none within the horizon)."""
    s = _scales(c)
    levels = level_bounds(
        s, _wsaqf(c, "pos"), _wsaqf(c, "quat"), c.arrays["pos_bounds"], c.arrays["attractor_pos"]
    )
    h = {"convergence_horizon": float(c.meta["params"]["convergence_horizon"])}
    return model_guarantee(h, s, c.arrays["rates"], levels)


def _rates_within_horizon(c: CheckedFile) -> str | None:
    try:
        _guarantee(c)
    except OverflowError:
        problem = "they bound no finite time to converge (a rate vanishes in one step)"
    except ValueError as exc:
        problem = str(exc).removeprefix("rates: ")
    else:
        return None
    return (
        f"{c.member_label('rates')} (1/s): {problem} (from header fields "
        "'params.convergence_horizon', 'scales.time_scale', 'scales.dt')"
    )


def _parameter_count(c: CheckedFile) -> str | None:
    state = checked_state(c, None)
    count = count_params(state)
    if c.parts["prior"] is not None:
        count += c.parts["prior"].meta["n_params"]
    if c.meta["n_params"] == count:
        return None
    return (
        f"{c.field_label('n_params')} = {_short(c.meta['n_params'])} must be the model's count "
        f"({count})"
    )


# ---------------------------------------------------------------------------- the schema
_AUTO_OR_POSITIVE = AnyOf(Choice(("auto",)), Real(gt=0.0))
_POSITIVE = Real(gt=0.0)
_WSAQF_VALUES = Real(ge=-WSAQF_LIMIT, le=WSAQF_LIMIT)


def _wsaqf_members(b: str) -> tuple[Member, ...]:
    return (
        Member(f"P0_{b}", (3, 3), _WSAQF_VALUES,
               (_Spectrum(True, low=MIN_P0_EIGENVALUE, condition=MAX_CONDITION + 1.0),)),
        Member(f"P_{b}", ("n_terms", 3, 3), _WSAQF_VALUES,
               (_Spectrum(False, high=MAX_P_EIGENVALUE),)),
        Member(f"mu_{b}", ("n_terms", 3), _WSAQF_VALUES),
    )  # fmt: skip


#: Every member of the file (the prior flow's are its own schema's, prefixed ``prior_``).
MEMBERS: tuple[Member, ...] = (
    Member("attractor_pos", (3,), POSITION),
    Member("attractor_quat", (4,), Real(), (UnitNorm(tol=1e-9),)),
    Member("samples", ("m", 6), POSITION),
    Member("targets", ("m", 6), Real(ge=-VELOCITY_LIMIT, le=VELOCITY_LIMIT)),
    Member("pos_bounds", (2, 3), POSITION, (Ordered(),)),
    Member("wide_samples", ("mw", 6), POSITION, when=_has_wide),
    Member("wide_values", ("mw", 8), Real(ge=-(VELOCITY_LIMIT**2), le=VELOCITY_LIMIT**2),
           (_NonNegativeColumns((6, 7), "squared norms"),), when=_has_wide),
    Member("spacing", ("m",), Real(ge=-1.0, le=4.0 * POSITION_LIMIT), (_DistanceOrNone(),),
           when=_has_wide),
    Member("rates", (N_LEVELS,), _POSITIVE),
    Member("move_delta", (3,), POSITION, optional=True),
    Member("move_rotvec", (3,), Real(ge=-math.pi * _SLACK, le=math.pi * _SLACK), optional=True),
    *(m for b in BLOCKS for m in _wsaqf_members(b)),
)  # fmt: skip

#: The header's ``scales``, :class:`policies.clf.fit.DataScales` by name.
SCALES = Record(
    (
        *(Field(n, _POSITIVE) for n in ("time_scale", "dt", "extent", "w", "h")),
        Field("wide_h", Real(ge=0.0)),
        Field("spread_pos", _POSITIVE),
        Field("spread_quat", Real(gt=1e-12, le=_HALF_PI * _SLACK)),
        Field("speed_pos", _POSITIVE),
        Field("speed_quat", _POSITIVE),
    )
)

#: The hyperparameters of the header's ``params`` but ``convergence_horizon`` (whose bound is
#: the estimator's), the parameter objects as dicts of their own parameters.
_PRIOR_PARAMS = Record(
    (
        Field("wide_bandwidth", Nullable(_AUTO_OR_POSITIVE)),
        Field("agreement_power", Real(ge=0.0)),
        Field("max_wide_samples", Int(ge=1)),
    )
)
_PARAMS = (
    Field("bandwidth", _AUTO_OR_POSITIVE),
    Field("orientation_scale", _AUTO_OR_POSITIVE),
    Field("prior", Nullable(_PRIOR_PARAMS)),
    Field("lyapunov", Record((Field("n_terms", Int(ge=0)), Field("max_iter", Int(ge=1))))),
    Field("max_samples", Int(ge=1)),
    Field("smoothing_window", Real(ge=0.0)),
    Field("align_attractor", Bool()),
    Field("certify", Bool()),
    Field("random_state", Nullable(Int(ge=0, le=2**32 - 1))),
)

#: The header fields after ``params``.
FIELDS: tuple[Field, ...] = (
    Field("scales", _Scales(SCALES)),
    Field("pos_unit", POS_UNIT),
    Field("frame", Text(pattern=".+")),
    Field("n_params", _Count()),
    Field(
        "lyapunov_objective",
        Record((Field("pos", Real(ge=-1.0, le=1.0)), Field("quat", Real(ge=-1.0, le=1.0)))),
    ),
)

#: The conditions across fields and members, in the order they are checked (each may rely on
#: the ones before).
RULES: tuple[Rule, ...] = tuple(
    Rule(f)
    for f in (
        _dt_within_time_scale, _bandwidths_in_extents, _extent_is_the_diagonal, _scale_limits,
        _wide_bandwidth, _within_extents, _velocities, _orientation_coordinates, _move,
        _prior_flow, _rates_within_horizon, _parameter_count,
    )
)  # fmt: skip


@functools.cache
def file_schema(cls) -> Schema:
    """The schema of a file of ``cls`` (:class:`policies.CLFSE3DS`): :data:`MEMBERS`, the
    hyperparameters (checked by the estimator's ``check_params`` too), :data:`FIELDS`, the
    prior flow and :data:`RULES` (module docstring)."""
    params = Record((*_PARAMS, Field("convergence_horizon", Real(gt=0.0, le=MAX_HORIZON))))
    return Schema(
        members=MEMBERS,
        fields=(Field("params", _Hyperparameters(cls, params)), *FIELDS),
        dims={
            "m": Int(ge=1, le=MAX_ROWS),
            "mw": Int(ge=1, le=MAX_ROWS),
            "n_terms": Int(ge=0, le=MAX_ROWS),
        },
        components=(Component(PREFIX, "prior", SE3LPVDS.file_schema(), when=_has_prior),),
        rules=RULES,
    )


def checked_state(c: CheckedFile, flow) -> dict:
    """The learned state of a checked file (``flow``: the prior's built SE3LPVDS, or None)."""
    a = c.arrays
    wide = "wide_samples" in a
    return {
        **{n + "_": a[n] for n in ARRAYS},
        "flow_": flow,
        "wide_samples_": a["wide_samples"] if wide else None,
        "wide_values_": a["wide_values"] if wide else None,
        "spacing_": np.where(a["spacing"] == -1.0, np.inf, a["spacing"]) if wide else None,
        "lyapunov_pos_": _wsaqf(c, "pos"),
        "lyapunov_quat_": _wsaqf(c, "quat"),
        "lyapunov_objective_": dict(c.meta["lyapunov_objective"]),
        "scales_": _scales(c),
        "selection_": None,
        "guarantee_": _guarantee(c),
        "move_": _move_of(a),
        "pos_unit_": c.meta["pos_unit"],
        "frame_": c.meta["frame"],
        "certificate_": None,
        "n_params_": c.meta["n_params"],
    }
