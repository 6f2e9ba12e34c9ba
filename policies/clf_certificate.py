"""The sampled stability certificate of :class:`policies.CLFSE3DS`.

:func:`check_clf_certificate` samples poses (random positions in the demos' bounding box scaled
by ``scale``, orientations uniform on S^3, the same positions with ``-q``, rotations by exactly pi
from the attractor, and the training samples displaced by a bandwidth) and checks, at each:

- ``V > 0`` (positive definiteness; ``V`` is zero only at the attractor);
- the continuous-time rate: along the commanded twist ``Vdot <= -c_min V / 2`` (``Vdot`` by a
  forward difference over ``1e-6`` of the demo step, ``c_min`` the guaranteed rate of the
  module docstring of :mod:`policies.clf_se3ds`);
- the discrete-time decrease: one explicit Euler step at ``dt_``
  (:func:`se3ds_gym.integrate_pose`) gives a strictly smaller ``V``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies._chart import quat_from_chart
from se3ds_gym.kinematics import integrate_pose
from se3ds_gym.quaternion import quat_normalize

__all__ = ["CertificateReport", "check_clf_certificate"]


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
    worst_rate : float
        Largest ``Vdot / V`` sampled (1/s; the bound is ``-min_rate / 2``).
    min_rate : float
        The guaranteed rate ``c_min`` (1/s).
    n_step_increases : int
        Sampled poses where one Euler step at ``dt_`` did not decrease ``V``.
    worst_step_ratio : float
        Largest ``V(after one step) / V`` sampled.
    """

    passed: bool
    reason: str
    n_states: int
    min_value: float
    worst_rate: float
    min_rate: float
    n_step_increases: int
    worst_step_ratio: float


def _poses(model, n_states, scale, rng):
    lo, hi = model.pos_bounds_
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * scale
    n = max(1, n_states // 4)
    pos = centre + rng.uniform(-1.0, 1.0, size=(n, 3)) * half
    quat = quat_normalize(rng.normal(size=(n, 4)))
    axis = rng.normal(size=(n // 8 + 1, 3))
    axis *= (np.pi / 2) / np.linalg.norm(axis, axis=1, keepdims=True)
    pi_pos = centre + rng.uniform(-1.0, 1.0, size=(len(axis), 3)) * half
    w = model.params_[0]
    h = model.params_[1]
    z = model.samples_[rng.integers(len(model.samples_), size=n)]
    z = z + rng.normal(size=z.shape) * h
    near_pos = z[:, :3] + model.attractor_pos_
    near_quat = quat_from_chart(model.attractor_quat_, z[:, 3:] / w)
    pos = np.concatenate([pos, pi_pos, near_pos])
    quat = np.concatenate([quat, quat_from_chart(model.attractor_quat_, axis), near_quat])
    return np.concatenate([pos, pos]), np.concatenate([quat, -quat])


def check_clf_certificate(
    model, *, n_states: int = 20000, scale: float = 2.0, random_state=0
) -> CertificateReport:
    """Check a fitted :class:`policies.CLFSE3DS` on sampled poses (see the module docstring)."""
    rng = np.random.default_rng(random_state)
    pos, quat = _poses(model, n_states, scale, rng)
    prm = model.params_
    c_min = 2.0 ** (-prm[11]) * min(prm[6], prm[7])
    v0 = model.lyapunov(pos, quat)
    lin, ang = model.predict(pos, quat)
    eps = 1e-6 * model.dt_
    v_eps = model.lyapunov(*integrate_pose(pos, quat, lin, ang, eps))
    v_dt = model.lyapunov(*integrate_pose(pos, quat, lin, ang, model.dt_))
    pos_def = v0 > 0
    rate = np.where(pos_def, (v_eps - v0) / eps / np.where(pos_def, v0, 1.0), -np.inf)
    ratio = np.where(pos_def, v_dt / np.where(pos_def, v0, 1.0), 0.0)
    n_inc = int(np.sum(v_dt >= v0))
    reason = ""
    if not np.all(pos_def):
        reason = f"V is not positive at {int(np.sum(~pos_def))} sampled poses"
    elif rate.max() > -0.5 * c_min:
        reason = (
            f"continuous-time decrease too slow: Vdot / V = {rate.max():.3g} 1/s at a sampled "
            f"pose, bound {-0.5 * c_min:.3g}"
        )
    elif n_inc:
        reason = (
            f"one Euler step of {model.dt_:g} s increases V at {n_inc} sampled poses "
            f"(worst ratio {ratio.max():.6g})"
        )
    return CertificateReport(
        passed=not reason,
        reason=reason,
        n_states=len(pos),
        min_value=float(v0.min()),
        worst_rate=float(rate.max()),
        min_rate=float(c_min),
        n_step_increases=n_inc,
        worst_step_ratio=float(ratio.max()),
    )
