"""Numerical checks of a fitted policy's stability certificate and of its convergence.

- :func:`check_stability` verifies the constraint eigenvalues of every linear system and samples
  states (positions in an enlarged bounding box of the demonstrations, orientations uniform on
  SO(3), each on both covers ``q`` and ``-q``) to measure, through ``predict``, the continuous-time
  decrease of the Lyapunov functions and the decrease over one explicit Euler step.
- :func:`check_convergence` integrates the policy from random start poses and reports how many
  reach the attractor within a time budget.

Both work for :class:`policies.LPVDS`, :class:`policies.QuaternionDS`,
:class:`policies.SE3LPVDS` and :class:`policies.DecoupledSE3DS`; a block a model does not have is
reported as ``None``. The Lyapunov functions are those of the proof in :mod:`policies._chart`:
``V_p = (p - p*)^T P_p (p - p*)`` and ``V_q = x^T P_q x`` with ``x = chart(q)``. The orientation
decrease is measured independently of the kernel's forward map: the predicted angular velocity is
converted back to a chart velocity with the inverse Jacobian. For a model moved to a new goal
(``with_attractor``, :mod:`policies._move`) they are ``V o phi``, with ``phi`` the warp onto the
fitted goal: the velocity of the warped pose is the warp's Jacobian applied to the predicted
twist (numpy, independent of the kernel's inverse), and ``check_stability`` samples as many
states again in the warp's support, where the field differs from the fitted one.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from policies._chart import chart, chart_velocity_from_angular_velocity
from policies._move import support_poses
from se3ds_gym.demonstration import POS_UNITS
from se3ds_gym.kinematics import integrate_pose
from se3ds_gym.quaternion import quat_normalize

__all__ = [
    "MIN_POS_TOL_M",
    "MIN_SAMPLE_HALF_WIDTH_M",
    "BlockStability",
    "ConvergenceReport",
    "StabilityReport",
    "check_convergence",
    "check_stability",
    "random_poses",
]


#: Smallest half-width of the box positions are sampled in, per axis (m): a flat or tiny
#: demonstration box still tests states off the attractor.
MIN_SAMPLE_HALF_WIDTH_M = 1e-3
#: Smallest position tolerance of :func:`check_convergence` (m).
MIN_POS_TOL_M = 1e-4


def _length_m(model) -> float:
    """Size of the model's position unit in metres."""
    return POS_UNITS[model.pos_unit_]


def _check_number(name, value, *, integer=False):
    kind = numbers.Integral if integer else numbers.Real
    if isinstance(value, bool) or not isinstance(value, kind) or not np.isfinite(value):
        want = "an int" if integer else "a finite number"
        raise ValueError(f"{name}: expected {want} > 0, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name}: expected a number > 0, got {value!r}")


@dataclass(frozen=True)
class BlockStability:
    """Stability figures of one block (position or orientation).

    Attributes
    ----------
    max_constraint_eig : float
        Largest eigenvalue of ``A_k^T P + P A_k`` over k (1/s; negative means every system is
        strictly stable in the ``P`` metric).
    certified_rate : float
        ``r_cert`` with ``A_k^T P + P A_k <= -2 r_cert P`` for all k (1/s): ``V`` decays at least
        like ``exp(-2 r_cert t)``.
    frac_decreasing : float
        Fraction of sampled states with ``dV/dt < 0`` (states exactly at the attractor excluded).
    worst_rate : float
        Largest ``(dV/dt) / V`` over the samples (1/s); at most ``-2 r_cert`` up to rounding
        (nan when no sampled state is off the attractor: nothing was tested).
    frac_step_decreasing : float
        Fraction of sampled states where one Euler step of ``dt`` decreases ``V``.
    """

    max_constraint_eig: float
    certified_rate: float
    frac_decreasing: float
    worst_rate: float
    frac_step_decreasing: float


@dataclass(frozen=True)
class StabilityReport:
    """Result of :func:`check_stability`.

    Attributes
    ----------
    position, orientation : BlockStability or None
    n_states : int
        Number of sampled states (both covers counted).
    dt : float
        Step used for the one-step decrease, s.
    max_cover_difference : float
        Largest ``|twist(p, q) - twist(p, -q)|`` over the samples (0 up to rounding).
    passed : bool
        Every constraint eigenvalue negative, every sampled state decreasing (continuous and
        one step), and both covers giving the same twist; never True when no sampled state of
        a block is off its attractor.
    """

    position: BlockStability | None
    orientation: BlockStability | None
    n_states: int
    dt: float
    max_cover_difference: float
    passed: bool


def _parts(model):
    """(position model or None, orientation model or None) of any policy of the package."""
    if hasattr(model, "position_model_"):
        return model.position_model_, model.orientation_model_
    return (model if model._HAS_POS else None), (model if model._HAS_QUAT else None)


def _certificate(a, p):
    sym = np.swapaxes(a, 1, 2) @ p + p @ a
    max_eig = float(max(np.linalg.eigvalsh(s).max() for s in sym))
    li = np.linalg.inv(np.linalg.cholesky(p))
    rel = float(max(np.linalg.eigvalsh(li @ s @ li.T).max() for s in sym))
    return max_eig, -0.5 * rel


def random_poses(model, n: int, *, scale: float, rng: np.random.Generator):
    """Random start poses: positions uniform in the demos' bounding box scaled by ``scale`` about
    its centre (each half-width at least :data:`MIN_SAMPLE_HALF_WIDTH_M`), orientations uniform
    on SO(3) (uniform on S^3, so both covers occur).

    Returns
    -------
    pos : ndarray, shape (n, 3)
    quat : ndarray, shape (n, 4) wxyz
    """
    lo, hi = model.pos_bounds_
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * scale
    half = np.maximum(half, MIN_SAMPLE_HALF_WIDTH_M / _length_m(model))
    pos = centre + rng.uniform(-1.0, 1.0, size=(n, 3)) * half
    quat = quat_normalize(rng.normal(size=(n, 4)))
    return pos, quat


def _fitted_frame(part, pos, quat, lin, ang, p_next, q_next):
    """States, twists and next states in the frame of the fitted field: through the warp of a
    moved model (``((p_z, q_z, v_z, omega_z), (p_z', q_z'))``), unchanged otherwise."""
    warp = getattr(part, "warp_", None)
    if warp is None:
        return (pos, quat, lin, ang), (p_next, q_next)
    pz, qz = warp.apply(pos, quat)
    vz, wz = warp.forward(pos, quat, lin, ang)
    return (pz, qz, vz, wz), warp.apply(p_next, q_next)


def check_stability(
    model,
    *,
    n_states: int = 20000,
    scale: float = 2.0,
    dt: float | None = None,
    random_state: int | None = 0,
) -> StabilityReport:
    """Check the stability certificate of a fitted policy numerically.

    Parameters
    ----------
    model : fitted policy of this package
    n_states : int
        Number of random poses (each is also evaluated at ``-q``, so ``2 n_states`` states);
        for a model moved to a new goal, as many again in each warp's support.
    scale : float
        Positions are drawn uniformly in the demos' bounding box scaled by this about its centre.
    dt : float, optional
        Step for the one-step decrease (s); the demos' median step by default.
    random_state : int or None
        Seed of the sampled states.
    """
    _check_number("n_states", n_states, integer=True)
    _check_number("scale", scale)
    if dt is not None:
        _check_number("dt", dt)
    rng = np.random.default_rng(random_state)
    dt = float(model.dt_ if dt is None else dt)
    pos, quat = random_poses(model, n_states, scale=scale, rng=rng)
    pm, qm = _parts(model)
    for part in {id(m): m for m in (pm, qm) if m is not None}.values():
        warp = getattr(part, "warp_", None)
        if warp is not None:  # as many states again where the warp bends the field
            ps, qs = support_poses(warp, n_states, rng, pos, quat)
            pos, quat = np.concatenate([pos, ps]), np.concatenate([quat, qs])
    n_drawn = pos.shape[0]
    v1, w1 = model.predict(pos, quat)
    v2, w2 = model.predict(pos, -quat)
    cover = float(max(np.abs(v1 - v2).max(), np.abs(w1 - w2).max()))
    pos = np.concatenate([pos, pos])
    quat = np.concatenate([quat, -quat])
    lin = np.concatenate([v1, v2])
    ang = np.concatenate([w1, w2])
    p_next, q_next = integrate_pose(pos, quat, lin, ang, dt)
    blocks = {}
    if pm is not None:
        (pz, _, vz, _), (pz1, _) = _fitted_frame(pm, pos, quat, lin, ang, p_next, q_next)
        p_att = pm._learned_goal()[0]
        e = pz - p_att
        pmat = pm.P_pos_
        v = np.einsum("bi,ij,bj->b", e, pmat, e)
        vdot = 2.0 * np.einsum("bi,ij,bj->b", e, pmat, vz)
        e1 = pz1 - p_att
        v_next = np.einsum("bi,ij,bj->b", e1, pmat, e1)
        blocks["position"] = (pm.A_pos_, pmat, v, vdot, v_next)
    if qm is not None:
        (_, qz, _, wz), (_, qz1) = _fitted_frame(qm, pos, quat, lin, ang, p_next, q_next)
        q_att = qm._learned_goal()[1]
        x = chart(q_att, qz)
        xdot = chart_velocity_from_angular_velocity(q_att, x, wz)
        pmat = qm.P_quat_
        v = np.einsum("bi,ij,bj->b", x, pmat, x)
        vdot = 2.0 * np.einsum("bi,ij,bj->b", x, pmat, xdot)
        x1 = chart(q_att, qz1)
        v_next = np.einsum("bi,ij,bj->b", x1, pmat, x1)
        blocks["orientation"] = (qm.A_quat_, pmat, v, vdot, v_next)
    out = {}
    ok = cover <= 1e-9 * max(1.0, float(np.abs(lin).max()), float(np.abs(ang).max()))
    for name, (a, pmat, v, vdot, v_next) in blocks.items():
        max_eig, rate = _certificate(a, pmat)
        live = v > 1e-24
        frac = float(np.mean(vdot[live] < 0.0)) if np.any(live) else 1.0
        worst = float(np.max(vdot[live] / v[live])) if np.any(live) else float("nan")
        step = float(np.mean(v_next[live] < v[live])) if np.any(live) else 1.0
        out[name] = BlockStability(max_eig, rate, frac, worst, step)
        ok = ok and bool(np.any(live)) and max_eig < 0.0 and frac == 1.0 and step == 1.0
    return StabilityReport(
        position=out.get("position"),
        orientation=out.get("orientation"),
        n_states=2 * n_drawn,
        dt=dt,
        max_cover_difference=cover,
        passed=bool(ok),
    )


@dataclass(frozen=True)
class ConvergenceReport:
    """Result of :func:`check_convergence`.

    Attributes
    ----------
    n_starts : int
    frac_converged : float
        Fraction of starts that came within both tolerances within ``horizon`` s.
    max_time : float
        Largest time to converge among the converged starts, s (nan if none).
    horizon : float
        Time budget, s.
    pos_tol : float
        Position tolerance in demo units (None for a model without position), at least
        :data:`MIN_POS_TOL_M`.
    quat_tol : float
        Orientation tolerance ``arccos(|q . q*|)`` in rad (None without orientation).
    worst_final_pos_error, worst_final_quat_error : float or None
        Largest remaining errors at the end of the horizon over the starts that did not
        converge (0 when all did).
    """

    n_starts: int
    frac_converged: float
    max_time: float
    horizon: float
    pos_tol: float | None
    quat_tol: float | None
    worst_final_pos_error: float | None
    worst_final_quat_error: float | None


def check_convergence(
    model,
    *,
    n_starts: int = 1000,
    scale: float = 2.0,
    horizon_factor: float = 10.0,
    pos_tol_fraction: float = 0.005,
    quat_tol: float = 0.01,
    dt: float | None = None,
    random_state: int | None = 0,
) -> ConvergenceReport:
    """Integrate the policy from random start poses and count those reaching the attractor.

    Starts are drawn as in :func:`check_stability` (positions in the bounding box scaled by
    ``scale``, orientations uniform on SO(3), hence on both covers); the twist is integrated with
    explicit Euler steps of ``dt`` (:func:`se3ds_gym.integrate_pose`) for ``horizon_factor`` times
    the mean demo duration. A start has converged when its position is within
    ``pos_tol_fraction`` times the demos' extent (largest side of their bounding box) of ``p*``
    and its orientation within ``quat_tol`` rad of ``q*`` (only the blocks the model has count).
    The position tolerance is never below :data:`MIN_POS_TOL_M`, however small the demos.
    """
    _check_number("n_starts", n_starts, integer=True)
    for name, value in (
        ("scale", scale),
        ("horizon_factor", horizon_factor),
        ("pos_tol_fraction", pos_tol_fraction),
        ("quat_tol", quat_tol),
    ):
        _check_number(name, value)
    if dt is not None:
        _check_number("dt", dt)
    rng = np.random.default_rng(random_state)
    dt = float(model.dt_ if dt is None else dt)
    pm, qm = _parts(model)
    pos, quat = random_poses(model, n_starts, scale=scale, rng=rng)
    horizon = horizon_factor * model.time_scale_
    n_steps = int(np.ceil(horizon / dt))
    lo, hi = model.pos_bounds_
    pos_tol = None
    if pm is not None:
        pos_tol = max(pos_tol_fraction * float(np.max(hi - lo)), MIN_POS_TOL_M / _length_m(model))
    t_conv = np.full(n_starts, np.nan)

    def errors(p, q):
        ep = np.linalg.norm(p - pm.attractor_pos_, axis=1) if pm is not None else np.zeros(len(p))
        eq = (
            np.arccos(np.clip(np.abs(q @ qm.attractor_quat_), 0.0, 1.0))
            if qm is not None
            else np.zeros(len(p))
        )
        return ep, eq

    active = np.arange(n_starts)
    for step in range(n_steps + 1):
        ep, eq = errors(pos, quat)
        done = (ep <= (pos_tol if pos_tol is not None else np.inf)) & (eq <= quat_tol)
        t_conv[active[done]] = step * dt
        keep = ~done
        active, pos, quat = active[keep], pos[keep], quat[keep]
        if active.size == 0 or step == n_steps:
            break
        v, w = model.predict(pos, quat)
        pos, quat = integrate_pose(pos, quat, v, w, dt)
    ep, eq = errors(pos, quat)
    conv = ~np.isnan(t_conv)
    return ConvergenceReport(
        n_starts=n_starts,
        frac_converged=float(np.mean(conv)),
        max_time=float(np.max(t_conv[conv])) if np.any(conv) else float("nan"),
        horizon=float(horizon),
        pos_tol=pos_tol,
        quat_tol=quat_tol if qm is not None else None,
        worst_final_pos_error=(float(ep.max()) if ep.size else 0.0) if pm is not None else None,
        worst_final_quat_error=(float(eq.max()) if eq.size else 0.0) if qm is not None else None,
    )
