"""Poses and wrenches in the MuJoCo state of a :class:`~se3ds_gym.envs.twist_env.TwistPandaEnv`.

The methods of :class:`SimAccessMixin` are part of the env's public API (tasks, the push
wrapper and tests use them); they live here to keep the env module to its control loop.
"""

from __future__ import annotations

import mujoco
import numpy as np

from se3ds_gym.envs._mj_pose import quat_wxyz_from_mat
from se3ds_gym.validation import check_array

__all__ = ["SimAccessMixin"]


class SimAccessMixin:
    """Grip-site and body poses, free-body placement, the held body and the hand wrench.

    Expects ``model``, ``data``, ``hand_body_id``, ``_site_id``, ``_held_body_id`` and
    ``_grasp_eq_id`` on the instance (set by ``TwistPandaEnv.__init__``).
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    hand_body_id: int

    def eef_pose(self):
        """Measured grip-site pose: position (3,) m and orientation (4,) wxyz, world frame."""
        return (
            self.data.site_xpos[self._site_id].copy(),
            quat_wxyz_from_mat(self.data.site_xmat[self._site_id]),
        )

    def body_pose(self, body_id: int):
        """World pose of a body: position (3,) m, orientation (4,) wxyz."""
        return self.data.xpos[body_id].copy(), self.data.xquat[body_id].copy()

    def set_free_body_pose(self, body_id: int, pos, quat_wxyz) -> None:
        """Set the free joint of ``body_id`` to a world pose and zero its velocity."""
        jnt = self.model.body_jntadr[body_id]
        if jnt < 0 or self.model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"body {self.model.body(body_id).name!r} has no free joint")
        qa, da = self.model.jnt_qposadr[jnt], self.model.jnt_dofadr[jnt]
        self.data.qpos[qa : qa + 3] = pos
        self.data.qpos[qa + 3 : qa + 7] = quat_wxyz
        self.data.qvel[da : da + 6] = 0.0

    def eef_to_world(self, pos_in_eef, quat_in_eef):
        """World pose (position (3,) m, orientation (4,) wxyz) of a pose given in the current
        grip-site frame."""
        mat = self.data.site_xmat[self._site_id].reshape(3, 3)
        q = quat_wxyz_from_mat(self.data.site_xmat[self._site_id])
        out = np.empty(4)
        mujoco.mju_mulQuat(out, q, np.asarray(quat_in_eef, dtype=np.float64))
        return self.data.site_xpos[self._site_id] + mat @ np.asarray(pos_in_eef), out

    def release_held_body(self) -> None:
        """Deactivate the grasp weld and the held body's weight compensation."""
        if self._grasp_eq_id is None:
            raise ValueError(f"{type(self).__name__} holds no body (held_body is None)")
        self.data.eq_active[self._grasp_eq_id] = 0
        self.model.body_gravcomp[self._held_body_id] = 0.0

    def set_hand_wrench(self, force_world, torque_world) -> None:
        """Apply a force (N) and torque (N m), world frame, at the hand body's centre of mass.

        Written to ``data.xfrc_applied[hand_body_id]``; it acts at every physics step of the
        following ``step`` calls until :meth:`clear_hand_wrench` or ``reset``.
        """
        f = check_array(force_world, "force_world", (3,))
        t = check_array(torque_world, "torque_world", (3,))
        self.data.xfrc_applied[self.hand_body_id, :3] = f
        self.data.xfrc_applied[self.hand_body_id, 3:] = t

    def clear_hand_wrench(self) -> None:
        """Remove the wrench set by :meth:`set_hand_wrench`."""
        self.data.xfrc_applied[self.hand_body_id] = 0.0
