"""The sampled stability certificate of :class:`policies.CLFSE3DS`.

:func:`check_clf_certificate` samples poses from its own seed (never from the model or its
file): random positions in the demos' bounding box scaled by ``scale``, orientations uniform on
S^3, rotations by exactly pi from the attractor, the training samples displaced by a bandwidth,
poses near the attractor at distances down to ``1e-6`` of the extent, and all of them again
with ``-q``. At each it checks the bounds the model states (:mod:`policies.clf.estimator`),
with ``c = c(V)`` the guaranteed rate of ``V``'s level (``guarantee_``):

- ``V > 0`` (positive definiteness; ``V`` is zero only at the attractor);
- the continuous-time rate: along the commanded twist ``Vdot <= -c V``, with ``Vdot = grad V .
  (v, xdot)``, the gradients of the WSAQFs (:func:`policies.clf.lyapunov.wsaqf_value_grad`) and
  the chart velocity ``xdot`` of the commanded angular velocity
  (:func:`policies._chart.chart_velocity_from_angular_velocity`), both in numpy, independent of
  the compiled kernel (a finite difference would drown in rounding near the attractor);
- the discrete-time decrease: one explicit Euler step at ``dt_``
  (:func:`se3ds_gym.integrate_pose`) gives ``V' <= (1 - c dt) V`` (up to ``1e-12 V`` of rounding).

The report carries the guaranteed time to converge (:mod:`policies.clf.guarantee`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies._chart import chart, chart_velocity_from_angular_velocity, quat_from_chart
from policies.clf.guarantee import level_rate
from policies.clf.lyapunov import wsaqf_value_grad
from se3ds_gym.kinematics import integrate_pose
from se3ds_gym.quaternion import quat_normalize

__all__ = ["CertificateReport", "check_clf_certificate"]

#: Seed of the certificate's samples.
SEED = 20261224
#: Rounding allowed in the one-step check, relative to ``V``.
STEP_ROUNDING = 1e-12


@dataclass(frozen=True)
class CertificateReport:
    """Result of :func:`check_clf_certificate`.

    Attributes
    ----------
    passed : bool
    reason : str
        Empty when passed, otherwise what failed (first failure, with the worst value).
    n_states : int
        Poses checked (both covers counted).
    min_value : float
        Smallest ``V`` sampled.
    min_rate : float
        The smallest guaranteed rate ``c`` of the levels (1/s).
    worst_rate : float
        Largest ``Vdot / (c(V) V)`` sampled (the bound is -1).
    n_step_increases : int
        Sampled poses where one Euler step at ``dt_`` did not decrease ``V``.
    worst_step_ratio : float
        Largest ``(V' - V) / (c(V) dt V)`` sampled (the bound is -1).
    convergence_time_s : float
        Every start in the demos' box scaled by 2, with any orientation, is within 1 % of the
        extent and 0.05 rad of the goal after this time (s), along the Euler rollout at
        ``dt_`` (:mod:`policies.clf.guarantee`).
    """

    passed: bool
    reason: str
    n_states: int
    min_value: float
    min_rate: float
    worst_rate: float
    n_step_increases: int
    worst_step_ratio: float
    convergence_time_s: float


def _poses(model, n_states, scale, rng):
    lo, hi = model.pos_bounds_
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * scale
    n = max(1, n_states // 5)
    pos = centre + rng.uniform(-1.0, 1.0, size=(n, 3)) * half
    quat = quat_normalize(rng.normal(size=(n, 4)))
    axis = rng.normal(size=(n // 8 + 1, 3))
    axis *= (np.pi / 2) / np.linalg.norm(axis, axis=1, keepdims=True)
    pi_pos = centre + rng.uniform(-1.0, 1.0, size=(len(axis), 3)) * half
    s = model.scales_
    z = model.samples_[rng.integers(len(model.samples_), size=n)]
    z = z + rng.normal(size=z.shape) * s.h
    near_pos = z[:, :3] + model.attractor_pos_
    near_quat = quat_from_chart(model.attractor_quat_, z[:, 3:] / s.w)
    # at the attractor: distances from 1e-6 to 1e-1 of the extent, orientations likewise in rad
    r = 10.0 ** rng.uniform(-6.0, -1.0, size=(n, 1))
    dirs = rng.normal(size=(n, 6))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    att_pos = model.attractor_pos_ + r * s.extent * dirs[:, :3]
    att_quat = quat_from_chart(model.attractor_quat_, r * dirs[:, 3:])
    pos = np.concatenate([pos, pi_pos, near_pos, att_pos])
    quat = np.concatenate([quat, quat_from_chart(model.attractor_quat_, axis), near_quat, att_quat])
    return np.concatenate([pos, pos]), np.concatenate([quat, -quat])


def _vdot(model, pos, quat, lin, ang, v0):
    """``grad V . (v, xdot)`` (B,) at the poses, in numpy. On the rotations by pi (``|x| = pi/2``)
    the chart has two representatives, ``x`` and ``-x``, and rounding decides which one a
    computation takes: the one whose ``V`` is the model's ``v0`` (B,) is used."""
    s = model.scales_
    x = chart(model.attractor_quat_, quat)
    vp, gp = wsaqf_value_grad((pos - model.attractor_pos_) / s.spread_pos, *model.lyapunov_pos_)
    vq, _ = wsaqf_value_grad(x / s.spread_quat, *model.lyapunov_quat_)
    vq_flip, _ = wsaqf_value_grad(-x / s.spread_quat, *model.lyapunov_quat_)
    tie = np.abs(quat @ model.attractor_quat_) < 1e-9
    flip = tie & (np.abs(vp + vq_flip - v0) < np.abs(vp + vq - v0))
    x = np.where(flip[:, None], -x, x)
    xdot = chart_velocity_from_angular_velocity(model.attractor_quat_, x, ang)
    _, gq = wsaqf_value_grad(x / s.spread_quat, *model.lyapunov_quat_)
    return np.sum(gp * lin, axis=1) / s.spread_pos + np.sum(gq * xdot, axis=1) / s.spread_quat


def check_clf_certificate(
    model, *, n_states: int = 20000, scale: float = 2.0, random_state: int = SEED
) -> CertificateReport:
    """Check a fitted :class:`policies.CLFSE3DS` on sampled poses (see the module docstring).

    ``random_state`` seeds the samples (the module's own seed by default; a model's own seed
    plays no part).
    """
    rng = np.random.default_rng(random_state)
    pos, quat = _poses(model, n_states, scale, rng)
    g = model.guarantee_
    dt = model.scales_.dt
    v0 = model.lyapunov_value(pos, quat)
    c = level_rate(g.rates, g.log_v_tol, g.log_v_max, np.where(v0 > 0, v0, 1.0))
    lin, ang = model.predict(pos, quat)
    v_dt = model.lyapunov_value(*integrate_pose(pos, quat, lin, ang, dt))
    vdot = _vdot(model, pos, quat, lin, ang, v0)
    pos_def = v0 > 0
    safe_v0 = np.where(pos_def, v0, 1.0)
    rate = np.where(pos_def, vdot / (c * safe_v0), -np.inf)
    ratio = np.where(pos_def, (v_dt - v0) / (c * dt * safe_v0), -np.inf)
    n_inc = int(np.sum(v_dt >= v0))
    n_slow = int(np.sum(v_dt > (1.0 - c * dt + STEP_ROUNDING) * v0))
    reason = ""
    if not np.all(pos_def):
        reason = f"V is not positive at {int(np.sum(~pos_def))} sampled poses"
    elif not np.all(np.isfinite(lin)) or not np.all(np.isfinite(ang)):
        reason = "the twist is not finite at some sampled poses"
    elif rate.max() > -1.0:
        reason = (
            f"continuous-time decrease too slow: Vdot / (c V) = {rate.max():.4g} at a sampled "
            f"pose, bound -1"
        )
    elif n_slow:
        reason = (
            f"one Euler step of {dt:g} s gives (V' - V) / (c dt V) above -1 at {n_slow} "
            f"sampled poses (worst {ratio.max():.6g}; {n_inc} increases)"
        )
    return CertificateReport(
        passed=not reason,
        reason=reason,
        n_states=len(pos),
        min_value=float(v0.min()),
        min_rate=float(g.rates.min()),
        worst_rate=float(rate.max()),
        n_step_increases=n_inc,
        worst_step_ratio=float(ratio.max()),
        convergence_time_s=float(g.convergence_time_s),
    )
