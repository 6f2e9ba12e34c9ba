"""Scripted experts: a smooth SE(3) path through a task's key poses, tracked through the twist.

A task lists :class:`Keyframe` poses (``TwistPandaEnv.expert_keyframes``) for the state it was
just reset to. :class:`SE3Path` joins the start pose and the keyframes with one C2 cubic spline
in position and in orientation (the rotation vector of each pose relative to the start
orientation, world frame), with zero velocity at the two ends only; :class:`ScriptedExpert`
commands the path's twist plus a proportional correction of the measured pose error, through
the same ``step(twist)`` interface a policy uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from se3ds_gym.kinematics import angular_velocity_world
from se3ds_gym.quaternion import (
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    rotvec_from_quat,
)
from se3ds_gym.validation import check_array, check_quat_wxyz

__all__ = ["Keyframe", "SE3Path", "ScriptedExpert"]


@dataclass(frozen=True)
class Keyframe:
    """A key pose of an expert path.

    Attributes
    ----------
    time_s : float
        Time (s from the start of the episode) at which the path passes through the pose.
    pos : ndarray, shape (3,)
        Position, m, world frame.
    quat : ndarray, shape (4,)
        Orientation, wxyz, world frame.
    """

    time_s: float
    pos: np.ndarray
    quat: np.ndarray


class SE3Path:
    """C2 path through ``(0, pos0, quat0)`` and keyframes, at rest at both ends.

    Orientations are splined as rotation vectors ``r_i = log(q_i q_0^-1)`` (world frame), so the
    keyframes must stay within pi rad of the start orientation; each keyframe's quaternion is
    taken on the side nearest its predecessor's rotation vector.

    Parameters
    ----------
    pos0 : array_like, shape (3,)
        Start position, m.
    quat0 : array_like, shape (4,)
        Start orientation, wxyz.
    keyframes : sequence of Keyframe
        With strictly increasing ``time_s > 0``.
    """

    def __init__(self, pos0, quat0, keyframes):
        pos0 = check_array(pos0, "pos0", (3,))
        quat0 = check_quat_wxyz(quat0, "quat0")
        times = [0.0] + [float(k.time_s) for k in keyframes]
        if len(times) < 2 or np.any(np.diff(times) <= 0):
            raise ValueError(f"keyframes: need strictly increasing times > 0, got {times[1:]}")
        pos = [pos0] + [check_array(k.pos, "keyframe.pos", (3,)) for k in keyframes]
        rot = [np.zeros(3)]
        for k in keyframes:
            q = check_quat_wxyz(k.quat, "keyframe.quat")
            r = rotvec_from_quat(quat_multiply(q, quat_conjugate(quat0)))
            rot.append(r)
        self.quat0 = quat0
        self.duration_s = times[-1]
        bc = ((1, np.zeros(3)), (1, np.zeros(3)))
        self._pos = CubicSpline(times, np.array(pos), bc_type=bc)
        self._rot = CubicSpline(times, np.array(rot), bc_type=bc)

    def pose(self, t):
        """Pose at time ``t`` s (clamped to the path): position (3,) m, orientation (4,) wxyz."""
        t = float(np.clip(t, 0.0, self.duration_s))
        return self._pos(t), quat_multiply(quat_from_rotvec(self._rot(t)), self.quat0)


class ScriptedExpert:
    """Follow a task's :class:`SE3Path` with ``twist = path twist + gain * pose error``.

    Parameters
    ----------
    env : TwistPandaEnv
        The unwrapped env (its ``expert_keyframes`` and action bounds are used).
    pos_gain : float
        Proportional gain on the position error, 1/s.
    rot_gain : float
        Proportional gain on the orientation error, 1/s.

    Notes
    -----
    Call :meth:`reset` with the first observation of every episode, then :meth:`act` with each
    observation; time is counted in control steps of ``env.dt``.
    """

    def __init__(self, env, *, pos_gain: float = 4.0, rot_gain: float = 4.0):
        self.env = env
        self.pos_gain = pos_gain
        self.rot_gain = rot_gain
        self.path: SE3Path | None = None
        self._k = 0

    def reset(self, obs) -> SE3Path:
        """Plan the path from the observation returned by ``env.reset``."""
        self.path = SE3Path(obs["eef_pos"], obs["eef_quat"], self.env.expert_keyframes())
        self._k = 0
        return self.path

    @property
    def done(self) -> bool:
        """Whether the path has been played to its end."""
        return self.path is not None and self._k * self.env.dt >= self.path.duration_s

    def act(self, obs) -> np.ndarray:
        """Twist (6,) ``[v (m/s), omega (rad/s)]`` for the current observation."""
        if self.path is None:
            raise RuntimeError("ScriptedExpert.act called before reset")
        # The observation is at t_k = k dt and the command acts over [t_k, t_k + dt]:
        # feed-forward the path's mean twist over the step, correct the error at t_k.
        t = self._k * self.env.dt
        self._k += 1
        dt = self.env.dt
        p_des, q_des = self.path.pose(t)
        p_next, q_next = self.path.pose(t + dt)
        v_des = (p_next - p_des) / dt
        w_des = angular_velocity_world(q_des, q_next, dt)
        v = v_des + self.pos_gain * (p_des - obs["eef_pos"])
        err = rotvec_from_quat(quat_multiply(q_des, quat_conjugate(obs["eef_quat"])))
        w = w_des + self.rot_gain * err
        act = np.concatenate([v, w])
        space = self.env.action_space
        return np.clip(act, space.low, space.high)
