"""The NODE's Euclidean 6-D state of an end-effector pose, and the twist of a state velocity.

State ``x = [x_pos, x_ori]`` (both (..., 3)):

- ``x_pos = (pos - pos_mean) / pos_scale`` (per-axis normalisation, positions in the demo unit);
- ``x_ori = (u - ori_mean) / ori_std`` (per axis) with ``u = B(q_att)^T log_{q_att}(q)`` the
  coordinates (rad) of the S^3 log map at the attractor orientation in the basis
  ``B = [q_att i, q_att j, q_att k]``
  (:func:`se3ds_gym.s3.s3_tangent_basis`). ``q`` is first put on the hemisphere of ``q_att``, so
  ``q`` and ``-q`` give the same state and ``|u| <= pi / 2``.

With ``r = 2 u`` the rotation vector of ``conj(q_att) * q`` (frame of ``q_att``),
``q = q_att * exp(r)`` and ``R(q) = R(q_att) R(r)``. A state velocity ``xdot`` then gives the
world-frame twist

- ``v = pos_scale * xdot_pos`` (demo unit / s),
- ``omega = R(q_att) J_l(r) rdot`` with ``rdot = 2 ori_std xdot_ori`` (rad/s),

where ``J_l`` is the left Jacobian of SO(3), ``J_l(r) a = a + c1 r x a + c2 r x (r x a)`` with
``c1 = (1 - cos t) / t^2``, ``c2 = (t - sin t) / t^3``, ``t = |r|``.

Pure numpy functions; inputs are trusted (validated at the policy's boundary).
"""

from __future__ import annotations

import numpy as np

from se3ds_gym.quaternion import matrix_from_quat
from se3ds_gym.s3 import s3_exp, s3_log, s3_tangent_basis

__all__ = [
    "left_jacobian_apply",
    "log_coordinates",
    "pose_from_state",
    "same_hemisphere",
    "state_from_pose",
    "twist_from_state_velocity",
]


def same_hemisphere(quat, quat_att):
    """``quat`` (..., 4) with each row's sign chosen so that ``quat . quat_att >= 0``."""
    dots = quat @ quat_att
    return np.where((dots < 0.0)[..., None], -quat, quat)


def state_from_pose(pos, quat, *, pos_mean, pos_scale, quat_att, ori_mean, ori_std):
    """6-D states (..., 6) of poses.

    Parameters
    ----------
    pos : ndarray, shape (..., 3)
        Positions in the demo unit.
    quat : ndarray, shape (..., 4)
        Unit quaternions wxyz (either sign).
    pos_mean, pos_scale : ndarray, shape (3,)
        Position normalisation (demo unit).
    quat_att : ndarray, shape (4,)
        Attractor orientation wxyz.
    ori_mean, ori_std : ndarray, shape (3,)
        Normalisation of the log-map coordinates (rad).
    """
    u = log_coordinates(quat, quat_att)
    return np.concatenate([(pos - pos_mean) / pos_scale, (u - ori_mean) / ori_std], axis=-1)


def log_coordinates(quat, quat_att):
    """``u = B(q_att)^T log_{q_att}(q)`` (..., 3) in rad, ``q`` put on the hemisphere of
    ``q_att`` first."""
    return s3_log(quat_att, same_hemisphere(quat, quat_att)) @ s3_tangent_basis(quat_att)


def pose_from_state(x, *, pos_mean, pos_scale, quat_att, ori_mean, ori_std):
    """Poses of 6-D states: ``(pos (..., 3), quat (..., 4) wxyz)``, the inverse of
    :func:`state_from_pose` (up to the quaternion's sign)."""
    pos = pos_mean + pos_scale * x[..., :3]
    tangent = (ori_mean + ori_std * x[..., 3:]) @ s3_tangent_basis(quat_att).T
    return pos, s3_exp(quat_att, tangent)


def left_jacobian_apply(r, a):
    """``J_l(r) a`` (..., 3) for rotation vectors ``r`` and vectors ``a`` (both (..., 3)).

    ``J_l`` is the left Jacobian of SO(3): ``d/dt R(r(t)) = [J_l(r) rdot]_x R(r)``. Series
    expansions of the coefficients below ``|r| = 1e-4`` keep it accurate at zero.
    """
    t2 = np.sum(r * r, axis=-1, keepdims=True)
    t = np.sqrt(t2)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    c1 = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    c2 = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / ts**3)
    ra = np.cross(r, a)
    return a + c1 * ra + c2 * np.cross(r, ra)


def twist_from_state_velocity(x, xdot, *, pos_scale, quat_att, ori_mean, ori_std):
    """World-frame twist of a state velocity (see the module docstring).

    Parameters
    ----------
    x : ndarray, shape (..., 6)
        States.
    xdot : ndarray, shape (..., 6)
        State velocities (1/s).

    Returns
    -------
    lin_vel : ndarray, shape (..., 3)
        World-frame linear velocity (demo unit / s).
    ang_vel : ndarray, shape (..., 3)
        World-frame angular velocity (rad/s).
    """
    lin_vel = pos_scale * xdot[..., :3]
    r = 2.0 * (ori_mean + ori_std * x[..., 3:])
    rdot = 2.0 * ori_std * xdot[..., 3:]
    ang_vel = left_jacobian_apply(r, rdot) @ matrix_from_quat(quat_att).T
    return lin_vel, ang_vel
