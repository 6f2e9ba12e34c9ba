"""Pose kinematics: angular velocity from quaternions, and the twist integrator.

Conventions (used by every policy, env and metric of the package):

- A twist is ``[v, omega]``: linear velocity ``v`` (position unit / s) and angular velocity
  ``omega`` (rad/s), both in the **world** frame unless a name says ``body``.
- World-frame ``omega`` advances an orientation by left multiplication,
  ``q(t + dt) = exp(omega dt) * q(t)``; body-frame ``omega_body = R(q)^T omega`` by right
  multiplication, ``q(t + dt) = q(t) * exp(omega_body dt)``. ``exp`` of a rotation vector is
  :func:`se3ds_gym.quaternion.quat_from_rotvec`.
"""

from __future__ import annotations

import numpy as np

from se3ds_gym.quaternion import (
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    rotvec_from_quat,
)
from se3ds_gym.validation import real_array

__all__ = [
    "angular_velocity_body",
    "angular_velocity_world",
    "integrate_pose",
    "integrate_quat_world",
]


def angular_velocity_world(q0, q1, dt):
    """Constant world-frame angular velocity (..., 3) in rad/s taking ``q0`` to ``q1`` in ``dt``.

    Parameters
    ----------
    q0, q1 : array_like, shape (..., 4)
        Orientations wxyz at the start and the end of the step.
    dt : float or array_like, shape (...)
        Time step in s (> 0).

    Returns
    -------
    ndarray, shape (..., 3)
        ``rotvec(q1 * conj(q0)) / dt``: the shorter rotation, so ``q1`` and ``-q1`` agree.
    """
    dt = real_array(dt, "dt")
    return rotvec_from_quat(quat_multiply(q1, quat_conjugate(q0))) / dt[..., None]


def angular_velocity_body(q0, q1, dt):
    """Constant body-frame angular velocity (..., 3) in rad/s taking ``q0`` to ``q1`` in ``dt``.

    ``rotvec(conj(q0) * q1) / dt``, expressed in the frame of ``q0``.
    """
    dt = real_array(dt, "dt")
    return rotvec_from_quat(quat_multiply(quat_conjugate(q0), q1)) / dt[..., None]


def integrate_quat_world(quat, ang_vel_world, dt):
    """Advance orientations (..., 4) wxyz by a world-frame angular velocity (..., 3) rad/s for
    ``dt`` s: ``exp(omega dt) * q``, renormalised."""
    dt = real_array(dt, "dt")
    dq = quat_from_rotvec(real_array(ang_vel_world, "ang_vel_world") * dt[..., None])
    out = quat_multiply(dq, quat)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def integrate_pose(pos, quat, lin_vel, ang_vel_world, dt):
    """One explicit step of the twist kinematics.

    Parameters
    ----------
    pos : array_like, shape (..., 3)
        Position (any length unit).
    quat : array_like, shape (..., 4)
        Orientation wxyz.
    lin_vel : array_like, shape (..., 3)
        Linear velocity, world frame, position unit per second.
    ang_vel_world : array_like, shape (..., 3)
        Angular velocity, world frame, rad/s.
    dt : float or array_like, shape (...)
        Time step in s.

    Returns
    -------
    pos_next : ndarray, shape (..., 3)
        ``pos + lin_vel dt``.
    quat_next : ndarray, shape (..., 4)
        ``exp(ang_vel_world dt) * quat``.
    """
    dt = real_array(dt, "dt")
    pos_next = real_array(pos, "pos") + real_array(lin_vel, "lin_vel") * dt[..., None]
    return pos_next, integrate_quat_world(quat, ang_vel_world, dt)
