"""Differential inverse kinematics of the Panda arm for initial end-effector poses (mink)."""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from se3ds_gym.envs._mj_pose import quat_wxyz_from_mat
from se3ds_gym.quaternion import quat_conjugate, quat_multiply, rotvec_from_quat
from se3ds_gym.s3 import s3_interpolate

__all__ = ["ArmIK", "IKResult", "solve_by_continuation"]


@dataclass(frozen=True)
class IKResult:
    """Outcome of :meth:`ArmIK.solve`.

    Attributes
    ----------
    qpos_arm : ndarray, shape (7,)
        Arm joint angles in rad.
    pos_error_m : float
        Distance between the reached and the requested site position (m).
    rot_error_rad : float
        Rotation angle between the reached and the requested site orientation (rad).
    n_iter : int
        Iterations used.
    """

    qpos_arm: np.ndarray
    pos_error_m: float
    rot_error_rad: float
    n_iter: int


class ArmIK:
    """Joint angles that put a site of the robot-only model at a world pose.

    Iterates mink's QP-based differential IK (frame task on the site, a weak posture task
    towards ``qpos_nominal`` that resolves the redundancy, joint limits as constraints) from
    ``qpos_nominal``, so the answer depends only on the requested pose.

    Parameters
    ----------
    robot_xml : str
        MJCF of the robot alone, at its world pose.
    site_name : str
        Site whose pose is controlled.
    arm_joint_names : sequence of str
        The 7 arm joints (the model's other joints stay at their reference positions).
    qpos_nominal : array_like, shape (7,)
        Start and posture target, rad.

    Attributes
    ----------
    model : mujoco.MjModel
        The robot-only model.
    site_id : int
        Id of the controlled site in ``model``.
    arm_qpos_adr : ndarray of int, shape (7,)
        ``qpos`` addresses of the arm joints in ``model``.
    """

    def __init__(self, robot_xml: str, site_name: str, arm_joint_names, qpos_nominal):
        self.model = mujoco.MjModel.from_xml_string(robot_xml)
        self.site_name = site_name
        self.site_id = self.model.site(site_name).id
        self.arm_qpos_adr = np.array([self.model.joint(n).qposadr[0] for n in arm_joint_names])
        self.configuration = mink.Configuration(self.model, self.model.qpos0.copy())
        self._frame_task = mink.FrameTask(
            site_name, "site", position_cost=1.0, orientation_cost=0.5, lm_damping=1e-3
        )
        self._posture_task = mink.PostureTask(self.model, cost=1e-3)
        self._limits = [mink.ConfigurationLimit(self.model)]
        self.set_nominal(qpos_nominal)

    def set_nominal(self, qpos_nominal) -> None:
        """Make ``qpos_nominal`` (7,) rad the start and posture target of :meth:`solve`."""
        self.qpos_nominal = np.asarray(qpos_nominal, dtype=np.float64).copy()
        q0 = self.model.qpos0.copy()
        q0[self.arm_qpos_adr] = self.qpos_nominal
        self._q0 = q0
        self._posture_task.set_target(q0)

    def solve(
        self,
        pos,
        quat_wxyz,
        *,
        max_iters: int = 300,
        pos_tol_m: float = 1e-4,
        rot_tol_rad: float = 1e-3,
        step_s: float = 0.05,
    ) -> IKResult:
        """Solve for the arm joints that put the site at ``pos`` (m) with ``quat_wxyz``.

        Stops when both errors are below the tolerances or after ``max_iters`` iterations; the
        caller decides whether the remaining error is acceptable.
        """
        pos = np.asarray(pos, dtype=np.float64)
        quat_wxyz = np.asarray(quat_wxyz, dtype=np.float64)
        cfg = self.configuration
        cfg.update(self._q0)
        target = mink.SE3.from_rotation_and_translation(mink.SO3(quat_wxyz), pos)
        self._frame_task.set_target(target)
        tasks = [self._frame_task, self._posture_task]
        pos_err = rot_err = np.inf
        n_iter = 0
        while n_iter < max_iters:
            vel = mink.solve_ik(cfg, tasks, step_s, "quadprog", damping=1e-4, limits=self._limits)
            cfg.integrate_inplace(vel, step_s)
            n_iter += 1
            pos_err, rot_err = self._errors(cfg.data, pos, quat_wxyz)
            if pos_err < pos_tol_m and rot_err < rot_tol_rad:
                break
        return IKResult(
            qpos_arm=cfg.q[self.arm_qpos_adr].copy(),
            pos_error_m=float(pos_err),
            rot_error_rad=float(rot_err),
            n_iter=n_iter,
        )

    def _errors(self, data, pos, quat_wxyz):
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self.site_id])
        pos_err = np.linalg.norm(data.site_xpos[self.site_id] - pos)
        rot_err = np.linalg.norm(rotvec_from_quat(quat_multiply(quat_wxyz, quat_conjugate(quat))))
        return pos_err, rot_err


def solve_by_continuation(ik: ArmIK, pos, quat_wxyz, n_steps: int) -> IKResult:
    """IK for a pose far from ``ik``'s nominal posture, reached in ``n_steps`` stages.

    With ``n_steps > 1`` the pose is reached by continuation: IK to poses along the straight
    line and the geodesic from the nominal posture's site pose to ``pos`` (m), ``quat_wxyz``,
    each solved from (and regularised towards) the previous solution, which becomes ``ik``'s
    nominal posture. Solved in one go, a large reorientation (the gripper turned sideways)
    ends in a flipped posture next to the joint limits.
    """
    target_p = np.asarray(pos, dtype=np.float64)
    target_q = np.asarray(quat_wxyz, dtype=np.float64)
    n = int(n_steps)
    if n > 1:
        data = mujoco.MjData(ik.model)
        data.qpos[:] = ik.model.qpos0
        data.qpos[ik.arm_qpos_adr] = ik.qpos_nominal
        mujoco.mj_kinematics(ik.model, data)
        p0 = data.site_xpos[ik.site_id].copy()
        q0 = quat_wxyz_from_mat(data.site_xmat[ik.site_id])
        q_end = target_q if np.dot(q0, target_q) >= 0.0 else -target_q
    for k in range(1, n + 1):
        if k < n:
            s = k / n
            pos_k, quat_k = (1.0 - s) * p0 + s * target_p, s3_interpolate(q0, q_end, s)
        else:
            pos_k, quat_k = target_p, target_q
        result = ik.solve(pos_k, quat_k, max_iters=1000)
        if k < n:
            ik.set_nominal(result.qpos_arm)
    return result
