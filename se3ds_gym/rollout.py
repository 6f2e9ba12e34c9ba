"""Offline (kinematic) rollout of a policy: integrate its predicted twist."""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from se3ds_gym.kinematics import integrate_pose
from se3ds_gym.quaternion import quat_multiply
from se3ds_gym.validation import check_array, check_pose_batch, check_quat_wxyz

__all__ = ["Displacement", "PosePolicy", "Rollout", "rollout"]


@runtime_checkable
class PosePolicy(Protocol):
    """Anything with ``predict(pos, quat) -> (lin_vel, ang_vel)``: world-frame twist in the
    position unit per second and rad/s, for one state ((3,), (4,)) or a batch ((B, 3), (B, 4))."""

    def predict(self, pos, quat): ...


@dataclass(frozen=True)
class Rollout:
    """Integrated trajectories.

    Attributes
    ----------
    t : ndarray, shape (n_steps,)
        Times in s from the start (``dt * arange(n_steps)``).
    pos : ndarray, shape (B, n_steps, 3)
    quat : ndarray, shape (B, n_steps, 4)
        wxyz.
    lin_vel : ndarray, shape (B, n_steps, 3)
        Predicted linear velocity at each sample (the last sample's is predicted, not applied).
    ang_vel : ndarray, shape (B, n_steps, 3)
        Predicted world-frame angular velocity, rad/s.
    """

    t: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    lin_vel: np.ndarray
    ang_vel: np.ndarray


@dataclass(frozen=True)
class Displacement:
    """An instantaneous push of the state during a rollout, one per batch member.

    Before sample ``step[b]`` is recorded and predicted, member ``b``'s state is moved to
    ``p + pos[b]``, ``quat_world[b] * q`` (a world-frame rotation). The recorded trajectory
    therefore shows the jump between samples ``step[b] - 1`` and ``step[b]``.

    Attributes
    ----------
    step : array_like of int, shape (B,)
        Sample index of the push, ``0 <= step < n_steps`` (0 displaces the start pose).
    pos : array_like, shape (B, 3)
        Position offset, world frame, unit of the positions.
    quat_world : array_like, shape (B, 4)
        Rotation offset wxyz, applied by left multiplication (world frame).
    """

    step: np.ndarray
    pos: np.ndarray
    quat_world: np.ndarray

    def checked(self, batch: int, n_steps: int) -> Displacement:
        """Validated float64/int64 copy for a batch of ``batch`` members and ``n_steps``."""
        step = np.asarray(self.step)
        if step.shape != (batch,) or not np.issubdtype(step.dtype, np.integer):
            raise ValueError(
                f"displacement.step: expected {batch} integers, got {step.dtype} {step.shape}"
            )
        if np.any(step < 0) or np.any(step >= n_steps):
            raise ValueError(
                f"displacement.step: expected values in [0, {n_steps - 1}], got "
                f"{step.min()}..{step.max()}"
            )
        pos = check_array(self.pos, "displacement.pos", (batch, 3))
        quat = check_quat_wxyz(
            check_array(self.quat_world, "displacement.quat_world", (batch, 4)),
            "displacement.quat_world",
        )
        return Displacement(step.astype(np.int64), pos, quat)


def rollout(
    policy: PosePolicy,
    pos0,
    quat0,
    *,
    dt: float,
    n_steps: int,
    displacement: Displacement | None = None,
) -> Rollout:
    """Integrate ``policy``'s twist from one or a batch of start poses.

    ``p[k+1] = p[k] + v dt``, ``q[k+1] = exp(omega dt) q[k]``
    (:func:`se3ds_gym.kinematics.integrate_pose`), with the whole batch predicted at once.

    Parameters
    ----------
    policy : PosePolicy
    pos0 : array_like, shape (3,) or (B, 3)
    quat0 : array_like, shape (4,) or (B, 4)
        wxyz.
    dt : float
        Time step in s (> 0).
    n_steps : int
        Number of samples returned, including the start (>= 1).
    displacement : Displacement, optional
        A push of each member's state at a given sample (the ``perturbed`` scenario). A single
        start pose counts as a batch of one.

    Examples
    --------
    Any object with ``predict`` rolls out, here a constant twist:

    >>> import numpy as np
    >>> from se3ds_gym import rollout, rotation_angle
    >>> class Constant:
    ...     def predict(self, pos, quat):  # 0.1 m/s along x, 0.5 rad/s about z
    ...         n = len(pos)
    ...         return np.tile([0.1, 0.0, 0.0], (n, 1)), np.tile([0.0, 0.0, 0.5], (n, 1))
    >>> r = rollout(Constant(), [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], dt=0.1, n_steps=11)
    >>> r.pos.shape, r.quat.shape  # (B, n_steps, 3), (B, n_steps, 4)
    ((1, 11, 3), (1, 11, 4))
    >>> r.pos[0, -1].round(6)  # after 1 s, m
    array([0.1, 0. , 0. ])
    >>> round(float(rotation_angle(r.quat[0, -1])), 6)  # rad
    0.5
    """
    if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps}")
    p, q, _ = check_pose_batch(pos0, quat0, pos_name="pos0", quat_name="quat0")
    b = p.shape[0]
    if displacement is not None:
        displacement = displacement.checked(b, n_steps)
    pos = np.empty((b, n_steps, 3))
    quat = np.empty((b, n_steps, 4))
    lin = np.empty((b, n_steps, 3))
    ang = np.empty((b, n_steps, 3))
    for k in range(n_steps):
        if displacement is not None:
            hit = displacement.step == k
            if np.any(hit):
                p, q = p.copy(), q.copy()
                p[hit] += displacement.pos[hit]
                q[hit] = quat_multiply(displacement.quat_world[hit], q[hit])
        pos[:, k], quat[:, k] = p, q
        v, w = policy.predict(p, q)
        lin[:, k], ang[:, k] = v, w
        if k + 1 < n_steps:
            p, q = integrate_pose(p, q, v, w, dt)
    return Rollout(dt * np.arange(n_steps), pos, quat, lin, ang)
