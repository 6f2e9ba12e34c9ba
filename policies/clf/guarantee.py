"""The time guarantee of :class:`policies.CLFSE3DS`: decay rates of ``V``, one per level of
``V``, that bound the time to converge from every start in the demos' box scaled by 2, with any
orientation.

Set and tolerances
------------------
``V(p, q) = W_p((p - p*) / s_p) + W_q(chart(q) / s_q)`` (:mod:`policies.clf.lyapunov`). The
starts are the positions of the demos' bounding box scaled by :data:`START_SCALE` about its
centre and every orientation (``|x| <= pi / 2`` in the chart). ``W_p`` is convex, so its largest
value there is at a corner of the box; ``W_q`` is bounded over the ball by
:func:`policies.clf.lyapunov.bound_over_ball`; their sum is ``V_max``. The target is within
:data:`POS_TOL_FRACTION` of the extent (the bounding box's diagonal) of ``p*`` and within
:data:`QUAT_TOL` rad of ``q*`` (the half-angle error of :func:`se3ds_gym.quat_half_angle_error`,
which is ``|x|``). ``W_b(y) >= lambda_min(P0_b) |y|^2``, so ``V <= V_tol`` with::

    V_tol = min(lambda_min(P0_p) (POS_TOL_FRACTION extent / s_p)^2,
                lambda_min(P0_q) (QUAT_TOL / s_q)^2)

puts the pose within both tolerances.

Rates by level and the time they bound
--------------------------------------
``[ln V_tol, ln V_max]`` is cut into :data:`N_LEVELS` equal intervals ("levels") of width
``D``; level ``b`` has a rate ``c_b`` (1/s), and ``c(V)`` is the rate of ``V``'s level (the first
level's below ``V_tol``, the last one's above ``V_max``). The policy makes every explicit Euler
step of the demos' time step ``dt`` satisfy ``V' <= (1 - c(V) dt) V`` (the estimator's docstring
proves it for every branch). A step from level ``b`` lowers ``ln V`` by at least
``l_b = -ln(1 - c_b dt)`` and ``V`` never rises, so at most ``ceil(D / l_b)`` steps start in
level ``b``, and from every start (``V_0 <= V_max``) the pose is within the tolerances after::

    N = sum_b ceil(D / l_b)   steps,   convergence_time_s = N dt.

Choice of the rates from the demonstrations
-------------------------------------------
A rate is a lower bound on how fast ``V`` must fall; where the demonstrations themselves make
``V`` fall more slowly (``r_i = -Vdot_i / V_i`` at their samples, with their velocities), the
policy must bend them. The rates are the ones that bend the demonstrations least while bounding
the time by the horizon ``H``::

    minimise  sum_b sum_{i in b} w_i max(0, m c_b - r_i)^2
    subject to  sum_b D / l_b <= H / dt - N_LEVELS,

with ``m`` the correction's margin (:data:`policies.clf.fit.CORRECTION_MARGIN`) and
``w_i = (V_i / |grad V_i|_M)^2`` (the squared size of the velocity change the correction would
make at sample ``i``). The problem is convex and separable: for a multiplier ``lam`` each level's
rate solves ``2 m sum_i w_i max(0, m c - r_i) = lam D / c^2`` (bisection), and ``lam`` is the
smallest that meets the budget (bisection). Every rate lies in ``[MIN_RATE, MAX_RATE] / T`` and
below ``MAX_STEP_DECAY / dt``; the exact count ``N`` is then checked against the horizon (the
rates are raised a little where rounding needs it). A level without samples gets the largest
rate.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from policies.clf.lyapunov import WSAQFParams, bound_over_ball, max_over_box

__all__ = [
    "MAX_HORIZON",
    "N_LEVELS",
    "POS_TOL_FRACTION",
    "QUAT_TOL",
    "START_SCALE",
    "Guarantee",
    "bounds",
    "choose_rates",
    "convergence_steps",
    "guarantee",
    "level_rate",
]

#: Position tolerance, as a fraction of the demos' extent (bounding-box diagonal).
POS_TOL_FRACTION = 0.01
#: Orientation tolerance, rad (half the rotation angle to ``q*``).
QUAT_TOL = 0.05
#: The starts' box: the demos' bounding box scaled by this about its centre.
START_SCALE = 2.0
#: Largest ``convergence_horizon``, in mean demo durations (a guarantee beyond it means little).
MAX_HORIZON = 100.0
#: Number of levels of ``ln V`` with a rate of their own.
N_LEVELS = 32
#: Range of the rates, in 1 / (mean demo duration).
MIN_RATE = 1e-3
MAX_RATE = 5.0
#: Largest ``c dt``: the policy's contraction per step stays gentle (see the estimator).
MAX_STEP_DECAY = 0.5


class Guarantee(NamedTuple):
    """The guaranteed decay by level of ``V`` and the time it bounds.

    Attributes
    ----------
    rates : ndarray, shape (N_LEVELS,)
        ``c_b`` (1/s): an Euler step of ``dt`` from level ``b`` gives ``V' <= (1 - c_b dt) V``.
    log_v_tol, log_v_max : float
        ``ln V_tol`` and ``ln V_max``: the levels cut ``[ln V_tol, ln V_max]`` evenly.
    n_steps : int
        Steps within which every start is within the tolerances.
    convergence_time_s : float
        ``n_steps * dt``.
    """

    rates: np.ndarray
    log_v_tol: float
    log_v_max: float
    n_steps: int
    convergence_time_s: float


def bounds(
    *, lyapunov_pos: WSAQFParams, lyapunov_quat: WSAQFParams, spread_pos, spread_quat,
    pos_bounds, attractor_pos,
) -> tuple[float, float]:  # fmt: skip
    """``(V_tol, V_max)`` of a model (module docstring)."""
    lo, hi = np.asarray(pos_bounds, dtype=float)
    centre, half = 0.5 * (lo + hi), 0.5 * START_SCALE * (hi - lo)
    p_att = np.asarray(attractor_pos, dtype=float)
    extent = float(np.linalg.norm(hi - lo))
    v_max = max_over_box(
        lyapunov_pos, (centre - half - p_att) / spread_pos, (centre + half - p_att) / spread_pos
    ) + bound_over_ball(lyapunov_quat, 0.5 * math.pi / spread_quat)
    tol_p = POS_TOL_FRACTION * extent / spread_pos
    v_tol = min(
        float(np.linalg.eigvalsh(lyapunov_pos.p0).min()) * tol_p**2,
        float(np.linalg.eigvalsh(lyapunov_quat.p0).min()) * (QUAT_TOL / spread_quat) ** 2,
    )
    # every start within the tolerances already: one e-fold of V to cover all the same
    return v_tol, max(v_max, math.e * v_tol)


def convergence_steps(rates, log_v_tol: float, log_v_max: float, dt: float) -> float:
    """The bound ``N`` of the module docstring (a whole number; ``inf`` when a rate is so small
    that ``c dt`` rounds to 0)."""
    width = (log_v_max - log_v_tol) / len(rates)
    with np.errstate(divide="ignore"):
        steps = width / -np.log1p(-np.asarray(rates, dtype=float) * dt)
    return float(np.sum(np.ceil(steps * (1.0 - 1e-12))))


def level_rate(rates, log_v_tol: float, log_v_max: float, v) -> np.ndarray:
    """``c(V)`` (B,) at values ``v`` (B,) (the rate of ``V``'s level)."""
    n = len(rates)
    width = (log_v_max - log_v_tol) / n
    with np.errstate(divide="ignore"):
        b = np.floor((np.log(np.asarray(v, dtype=float)) - log_v_tol) / width)
    return np.asarray(rates)[np.clip(np.nan_to_num(b, nan=0.0, neginf=0.0), 0, n - 1).astype(int)]


def _level_rates(b, r, w, margin, lam, width, lo, hi):
    """Each level's rate (N_LEVELS,) for the multiplier ``lam``: the root of its optimality
    condition (bisection in ``ln c``, all levels at once; ``hi`` for a level without samples)."""
    a = np.full(N_LEVELS, math.log(lo))
    z = np.full(N_LEVELS, math.log(hi))
    for _ in range(60):
        mid = 0.5 * (a + z)
        c = np.exp(mid)
        grad = 2.0 * margin * np.bincount(b, w * np.maximum(0.0, margin * c[b] - r), N_LEVELS)
        up = grad - lam * width / (c * c) > 0.0
        z = np.where(up, mid, z)
        a = np.where(up, a, mid)
    return np.exp(z)


def choose_rates(
    log_v, r, w, *, log_v_tol, log_v_max, horizon_s, dt, time_scale, margin
) -> np.ndarray:
    """The rates by level that bend the demonstrated samples least within the horizon
    (module docstring): ``log_v`` (N,) ``ln V`` at the samples, ``r`` (N,) their relative
    descent rates (1/s), ``w`` (N,) their weights, ``margin`` the correction's.

    Raises
    ------
    ValueError
        The horizon is too short for the demos' step.
    """
    lo = MIN_RATE / time_scale
    hi = min(MAX_RATE / time_scale, MAX_STEP_DECAY / dt)
    n_budget = horizon_s / dt
    fastest = convergence_steps(np.full(N_LEVELS, hi), log_v_tol, log_v_max, dt)
    if fastest > n_budget:
        raise ValueError(
            f"convergence_horizon: {horizon_s:.4g} s is shorter than the fastest guarantee "
            f"these demos allow (rates up to {hi:.4g} 1/s with steps of {dt:.4g} s): "
            f"{fastest * dt:.4g} s"
        )
    width = (log_v_max - log_v_tol) / N_LEVELS
    b = np.clip(np.floor((log_v - log_v_tol) / width), 0, N_LEVELS - 1).astype(int)
    budget = n_budget - N_LEVELS

    def rates_for(lam):
        return _level_rates(b, r, w, margin, lam, width, lo, hi)

    def steps(rates):  # the bound without its rounding up
        return float(np.sum(width / -np.log1p(-rates * dt)))

    lam_lo, lam_hi = 1e-300, 1e300
    for _ in range(200):
        lam = math.sqrt(lam_lo * lam_hi)
        if steps(rates_for(lam)) > budget:
            lam_lo = lam
        else:
            lam_hi = lam
        if lam_hi < lam_lo * (1.0 + 1e-6):
            break
    rates = rates_for(lam_hi)
    for _ in range(400):  # the rounding of the exact count: raise the rates a little
        if convergence_steps(rates, log_v_tol, log_v_max, dt) <= n_budget:
            break
        rates = np.minimum(rates * 1.01, hi)
    return rates


def guarantee(
    rates, *, log_v_tol: float, log_v_max: float, dt: float, horizon_s: float
) -> Guarantee:
    """The :class:`Guarantee` of given rates (checked: each in ``(0, MAX_STEP_DECAY / dt]`` and
    the bound within ``horizon_s``).

    Raises
    ------
    ValueError
        A rate out of range, a rate that bounds no finite time, or a bound beyond the horizon.
    """
    rates = np.asarray(rates, dtype=float)
    if rates.shape != (N_LEVELS,) or not np.all(np.isfinite(rates)):
        raise ValueError(f"rates: expected {N_LEVELS} finite rates, got {rates.shape}")
    if not np.all(rates > 0) or np.any(rates * dt > MAX_STEP_DECAY):
        raise ValueError(
            f"rates: expected rates in (0, {MAX_STEP_DECAY / dt:.4g}] 1/s, got "
            f"{rates.min():.4g}..{rates.max():.4g}"
        )
    n = convergence_steps(rates, log_v_tol, log_v_max, dt)
    if not math.isfinite(n):
        raise ValueError(
            "rates: they bound no finite time to converge (a rate so small that its step's "
            "decay rounds to 0)"
        )
    if n * dt > horizon_s * (1.0 + 1e-9):
        raise ValueError(
            f"rates: they bound the time to converge by {n * dt:.4g} s, beyond the horizon "
            f"{horizon_s:.4g} s"
        )
    return Guarantee(rates, float(log_v_tol), float(log_v_max), int(n), float(n * dt))
