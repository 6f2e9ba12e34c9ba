"""The convergence-horizon floor of the gated LPV systems: a guaranteed time to converge.

The margin ``A_k^T P + P A_k <= -2 r P`` of :mod:`policies._sdp` makes each block's
``V = y^T P y`` decay at least as ``exp(-2 r t)``. That alone bounds the time from a start
``V_0`` to a tolerance ``V_tol`` by ``ln(V_0 / V_tol) / (2 r)``: for starts in the demos' box
scaled by 2 and a tolerance of half a percent of its side, about 60 mean demo durations at the
default margin. A margin large enough to bound it by a few durations must hold everywhere, also
where the demos themselves stand still or start slowly, and costs accuracy.

The floor bounds the time instead by asking the distance ``sqrt(V)`` to fall at a constant
speed. With ``V_max`` the largest ``V`` over the starts the bound is stated for (the corners of
the demos' bounding box scaled by 2 about its centre; every orientation, ``|x| <= pi / 2``) and
``V_tol = lambda_min(P) tol^2`` (``V <= V_tol`` implies ``|y| <= tol``)::

    phi(V) = k sqrt(V)  (V >= V_s),     k V / sqrt(V_s)  (V < V_s),     V_s >= V_tol,

and each block's velocity ``u`` of the mixture of linear systems is corrected minimally::

    u' = u - max(0, y^T P u + phi(V) / 2) / |P y|^2  P y       so that    dV/dt <= -phi(V).

Guarantee. Where ``V >= V_s``, ``d sqrt(V) / dt = (dV/dt) / (2 sqrt(V)) <= -k / 2``; below
``V_s``, ``V`` decays exponentially at the rate ``k / sqrt(V_s)``. A start with ``V_0 <= V_max``
is therefore within the tolerance after at most::

    t(k) = (2 (sqrt(V_max) - sqrt(V_s)) + sqrt(V_s) ln(V_s / V_tol)) / k.

``V_s`` is ``V_tol``, unless the exponential rate below it would then be too fast for one
explicit Euler step of the demos' step ``dt`` (``k dt / sqrt(V_s)`` at most
:data:`MAX_STEP_RATE`): then ``sqrt(V_s) = k dt / MAX_STEP_RATE``. ``k`` is the smallest value
with ``t(k) <=`` the horizon ``H`` (bisection; :func:`floor_constants` raises ValueError when
the step makes no ``k`` reach ``H``). A start outside that set converges too, later.

Stability is untouched: ``u'`` only adds a component along ``-grad V`` where ``u`` descends
``V`` too slowly (``u`` already satisfies the margin), ``phi`` is continuous and
``phi(V) <= c V`` near the attractor, so ``u'`` is continuous, zero at the attractor, and ``V``
still decreases at least at the margin rate. ``q`` and ``-q`` have the same ``x = chart(q)``,
hence the same correction.

The position tolerance is :data:`POS_TOL_FRACTION` times the largest side of the demos' box and
the orientation tolerance :data:`QUAT_TOL` rad, those of :func:`policies.check_convergence`.
"""

from __future__ import annotations

import itertools
import math
import numbers

import numpy as np

__all__ = [
    "MAX_HORIZON",
    "MAX_STEP_RATE",
    "POS_TOL_FRACTION",
    "QUAT_TOL",
    "check_horizon",
    "floor_constants",
    "guaranteed_time",
]

POS_TOL_FRACTION = 0.005
QUAT_TOL = 0.01
#: Largest relative decay of ``V`` per demo step the floor may ask for below ``V_s``
#: (``k dt / sqrt(V_s)``): an explicit Euler step then still decreases ``V``.
MAX_STEP_RATE = 0.5
#: Longest ``convergence_horizon``, in mean demo durations (a longer one asks for no floor).
MAX_HORIZON = 1e6


def check_horizon(value):
    """``convergence_horizon``: None, or a number in (0, :data:`MAX_HORIZON`] (in mean demo
    durations)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(
            f"convergence_horizon: expected None or a number > 0 (mean demo durations), "
            f"got {value!r}"
        )
    if not (math.isfinite(float(value)) and 0 < float(value) <= MAX_HORIZON):
        raise ValueError(
            f"convergence_horizon: expected None or a number in (0, {MAX_HORIZON:g}] (mean "
            f"demo durations), got {value!r}"
        )
    return float(value)


def _limits(p, pos_bounds, attractor_pos, block: str, pos_shift=None) -> tuple[float, float]:
    """``(V_max, V_tol)`` of a block (``pos_shift``: the starts also shifted by ``-pos_shift``,
    the warped starts of a moved model, :mod:`policies._move`)."""
    eig = np.linalg.eigvalsh(p)
    if block == "orientation":
        return float(eig.max()) * (0.5 * math.pi) ** 2, float(eig.min()) * QUAT_TOL**2
    lo, hi = np.asarray(pos_bounds, dtype=float)
    centre, side = 0.5 * (lo + hi), hi - lo
    corners = np.array(
        [centre + np.array(s) * side for s in itertools.product((-1.0, 1.0), repeat=3)]
    )
    if pos_shift is not None:  # V is convex: its largest value on the hull is at a corner
        corners = np.concatenate([corners, corners - np.asarray(pos_shift, dtype=float)])
    e = corners - attractor_pos
    v_max = float(np.einsum("bi,ij,bj->b", e, p, e).max())
    return v_max, float(eig.min()) * (POS_TOL_FRACTION * float(side.max())) ** 2


def _time(k: float, v_s: float, v_max: float, v_tol: float) -> float:
    s = math.sqrt(v_s)
    if s >= math.sqrt(v_max):
        return math.inf
    return (2.0 * (math.sqrt(v_max) - s) + s * math.log(v_s / v_tol)) / k


def _block(v_max: float, v_tol: float, horizon_s: float, dt: float, what: str):
    """``(k, V_s)`` of one block (see the module docstring)."""

    def v_s(k):
        return max(v_tol, (k * dt / MAX_STEP_RATE) ** 2)

    def time(k):
        return _time(k, v_s(k), v_max, v_tol)

    lo = 2.0 * (math.sqrt(v_max) - math.sqrt(v_tol)) / horizon_s  # t(k) >= this / k
    if time(lo) <= horizon_s:
        return lo, v_tol
    hi = lo
    for _ in range(60):
        hi *= 2.0
        if time(hi) <= horizon_s or v_s(hi) >= v_max:
            break
    if not time(hi) <= horizon_s:
        best = min(time(lo * 2.0 ** (j / 8)) for j in range(1, 481))
        raise ValueError(
            f"convergence_horizon: {what} cannot be guaranteed to converge within "
            f"{horizon_s:.4g} s with explicit Euler steps of {dt:.4g} s (the demos' step); the "
            f"shortest horizon this step allows is about {best:.4g} s"
        )
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if time(mid) <= horizon_s:
            hi = mid
        else:
            lo = mid
    return hi, v_s(hi)


def floor_constants(
    horizon_s, *, p_pos, p_quat, pos_bounds, attractor_pos, dt, pos_shift=None
) -> np.ndarray:
    """``[k_pos, V_s_pos, k_quat, V_s_quat]`` of the floor for a horizon of ``horizon_s``
    seconds and a step of ``dt`` s (None: the floor is off, all zeros). ``p_pos`` / ``p_quat``
    None for a model without that block. ``pos_shift`` (3,): the starts are the convex hull of
    the box scaled by 2 and that box shifted by ``-pos_shift`` (a moved model's warped starts,
    :mod:`policies._move`); None: the box.

    Raises
    ------
    ValueError
        The step ``dt`` is too coarse for any floor to guarantee ``horizon_s``.
    """
    out = np.zeros(4)
    if horizon_s is None:
        return out
    for i, p, block in ((0, p_pos, "position"), (2, p_quat, "orientation")):
        if p is not None:
            v_max, v_tol = _limits(p, pos_bounds, attractor_pos, block, pos_shift)
            out[i : i + 2] = _block(v_max, v_tol, horizon_s, dt, f"the {block}")
    return out


def guaranteed_time(
    constants, *, p_pos, p_quat, pos_bounds, attractor_pos, pos_shift=None
) -> float:
    """The bound ``t(k)`` (s) the constants give, worst block (inf without a floor);
    ``pos_shift`` as in :func:`floor_constants`."""
    out = 0.0
    for i, p, block in ((0, p_pos, "position"), (2, p_quat, "orientation")):
        if p is None:
            continue
        if not constants[i] > 0:
            return math.inf
        v_max, v_tol = _limits(p, pos_bounds, attractor_pos, block, pos_shift)
        out = max(out, _time(constants[i], constants[i + 1], v_max, v_tol))
    return out
