"""From a commanded twist to the pose goal of robosuite's absolute OSC.

robosuite's OSC in absolute mode is a pose PD law with a zero velocity target,
``F = Lambda (kp (x_goal - x) - kd xdot)``. Given a reference pose ``x_ref(t)`` integrated from
the twist ``[v, omega]`` (world frame, :func:`se3ds_gym.kinematics.integrate_pose`), the goal

    ``x_goal = x_ref(t_k + dt / 2) + (kd / kp) [v, omega]``

turns that law into ``Lambda (kp (x_ref - x) + kd (v - xdot))``, a tracking PD law with velocity
feed-forward: the hand follows a constant twist with no steady-state lag (the ``dt / 2`` term
accounts for the goal being held constant over the control period). ``kd / kp = 2 / sqrt(kp)``
for robosuite's critically damped gains.

The reference is kept within ``max_pos_error_m`` / ``max_rot_error_rad`` of the measured pose
(anti-windup): when the hand is blocked (contact) or pushed away (an external wrench), the
reference is dragged along instead of running away, so the restoring force stays bounded.

This runs once per control step, so single-pose quaternion operations use MuJoCo's C helpers
(``mju_*``, w x y z like the rest of the package) rather than the vectorised numpy functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from se3ds_gym.kinematics import integrate_pose

__all__ = ["ReferenceTracker", "quat_rotvec_world"]


def quat_rotvec_world(q_to, q_from) -> np.ndarray:
    """Rotation vector (3,) rad, world frame, of the shortest rotation taking ``q_from`` to
    ``q_to`` (both (4,) wxyz): ``log(q_to * conj(q_from))``."""
    conj = np.empty(4)
    dq = np.empty(4)
    out = np.empty(3)
    mujoco.mju_negQuat(conj, q_from)
    mujoco.mju_mulQuat(dq, q_to, conj)
    mujoco.mju_quat2Vel(out, dq, 1.0)
    return out


def _advance_world(q, rotvec) -> np.ndarray:
    """``exp(rotvec) * q`` for one quaternion (4,) wxyz and a world-frame rotation vector."""
    angle = math.sqrt(float(rotvec @ rotvec))
    dq = np.array([1.0, 0.0, 0.0, 0.0])
    if angle > 0.0:
        mujoco.mju_axisAngle2Quat(dq, rotvec / angle, angle)
    out = np.empty(4)
    mujoco.mju_mulQuat(out, dq, q)
    return out


@dataclass
class ReferenceTracker:
    """Reference pose integrated from the twist, and the OSC goal that tracks it.

    Parameters
    ----------
    dt : float
        Control period in s.
    lead_s : float
        Velocity feed-forward time ``kd / kp`` of the OSC, in s.
    max_pos_error_m : float
        Largest distance (m) the reference may lead the measured position.
    max_rot_error_rad : float
        Largest rotation angle (rad) the reference may lead the measured orientation.

    Attributes
    ----------
    pos_ref : ndarray, shape (3,)
        Reference position (m, world frame) at the end of the last control step.
    quat_ref : ndarray, shape (4,)
        Reference orientation, wxyz, world frame.
    clamped : bool
        Whether the last :meth:`step` had to pull the reference back (anti-windup).
    """

    dt: float
    lead_s: float
    max_pos_error_m: float
    max_rot_error_rad: float
    pos_ref: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quat_ref: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    clamped: bool = False

    def reset(self, pos, quat_wxyz) -> None:
        """Start the reference at a pose (m, wxyz), normally the measured one."""
        self.pos_ref = np.array(pos, dtype=np.float64)
        self.quat_ref = np.array(quat_wxyz, dtype=np.float64)
        self.clamped = False

    def step(self, lin_vel, ang_vel, pos, quat_wxyz):
        """Advance the reference by one control period and return the OSC goal.

        Parameters
        ----------
        lin_vel : ndarray, shape (3,)
            Linear velocity, m/s, world frame.
        ang_vel : ndarray, shape (3,)
            Angular velocity, rad/s, world frame.
        pos : ndarray, shape (3,)
            Measured end-effector position (m) at the start of the step.
        quat_wxyz : ndarray, shape (4,)
            Measured end-effector orientation at the start of the step.

        Returns
        -------
        goal_pos : ndarray, shape (3,)
            OSC goal position, m, world frame.
        goal_quat : ndarray, shape (4,)
            OSC goal orientation, wxyz, world frame.
        """
        p, q = integrate_pose(self.pos_ref, self.quat_ref, lin_vel, ang_vel, self.dt)
        self.clamped = False
        dp = p - pos
        dist = math.sqrt(float(dp @ dp))
        if dist > self.max_pos_error_m:
            p = pos + dp * (self.max_pos_error_m / dist)
            self.clamped = True
        err = quat_rotvec_world(q, quat_wxyz)
        angle = math.sqrt(float(err @ err))
        if angle > self.max_rot_error_rad:
            q = _advance_world(quat_wxyz, err * (self.max_rot_error_rad / angle))
            self.clamped = True
        self.pos_ref, self.quat_ref = p, q
        lead = self.lead_s - 0.5 * self.dt
        return p + np.asarray(lin_vel) * lead, _advance_world(q, np.asarray(ang_vel) * lead)
