"""The twist-controlled Panda env framework shared by every task of the package.

A task is a subclass of :class:`TwistPandaEnv` that provides its objects as an MJCF fragment and
implements a handful of hooks (see the class docstring); everything else (the robosuite scene,
the control path from twist to joint torques, resets to a requested end-effector pose, the
observation of the end effector, rendering, held objects, external wrenches on the hand) is
here.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from robosuite.controllers import load_composite_controller_config

from se3ds_gym.envs._ik import ArmIK
from se3ds_gym.envs._scene import SceneEnv
from se3ds_gym.envs.reference import ReferenceTracker
from se3ds_gym.quaternion import matrix_from_quat, quat_from_rotvec, quat_multiply
from se3ds_gym.s3 import s3_interpolate
from se3ds_gym.validation import check_array, check_quat_wxyz

__all__ = ["GRASP_WELD_NAME", "HAND_BODY_NAME", "TwistPandaEnv", "UnreachablePoseError"]

#: Body of the Panda hand; :meth:`TwistPandaEnv.set_hand_wrench` applies wrenches to it.
HAND_BODY_NAME = "robot0_right_hand"
#: Name of the weld equality that holds a task's ``held_body`` in the gripper.
GRASP_WELD_NAME = "se3ds_grasp"
_EEF_BODY_NAME = "gripper0_right_eef"
_ARM_JOINTS = tuple(f"robot0_joint{i}" for i in range(1, 8))
_FIRST_LINK = "robot0_link1"
# robosuite's default Panda posture (gripper pointing down); IK starts from it once, at
# construction, to find each task's nominal posture.
_ROBOSUITE_PANDA_QPOS = np.array(
    [0.0, np.pi / 16.0, 0.0, -np.pi / 2.0 - np.pi / 3.0, 0.0, np.pi - 0.2, np.pi / 4.0]
)
# A reset pose counts as reached when IK gets this close (the contract allows 5 mm / 0.05 rad
# after settling; IK itself converges to 1e-4 m / 1e-3 rad when the pose is reachable).
_IK_ACCEPT_M = 1e-3
_IK_ACCEPT_RAD = 1e-2
# Penetration depth (m) between the robot (and what it holds) and the rest of the scene above
# which a requested initial pose is rejected.
_RESET_PENETRATION_M = 2e-3


class UnreachablePoseError(ValueError):
    """A requested initial end-effector pose cannot be reached (IK residual or collision)."""


def _quat_wxyz_from_mat(mat9) -> np.ndarray:
    """Unit quaternion (4,) wxyz, ``w >= 0``, of a row-major rotation matrix (9,)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, mat9)
    return -q if q[0] < 0.0 else q


def _rotvec(q) -> np.ndarray:
    """Rotation vector (3,) rad of one quaternion (4,) wxyz (the shorter rotation)."""
    out = np.empty(3)
    mujoco.mju_quat2Vel(out, q, 1.0)
    return out


class TwistPandaEnv(gym.Env):
    """Base class of the Franka Panda envs driven by an end-effector twist.

    **Control path.** Each ``step`` integrates a reference pose from the commanded twist
    (:func:`se3ds_gym.kinematics.integrate_pose`, world frame) and hands robosuite's
    operational-space controller (``OSC_POSE``, absolute world-frame goals, coupled
    position/orientation, ``kp = osc_kp``, critically damped) a goal that leads the reference
    by the controller's velocity time constant, which cancels its tracking lag
    (:mod:`se3ds_gym.envs.reference`). The reference is held within ``max_reference_error_m``
    / ``max_reference_error_rad`` of the measured pose (anti-windup under contact or pushes).
    The OSC and the physics run every ``physics_timestep`` s, the policy every ``dt`` s.

    **Observation.** ``eef_pos`` (3,) m and ``eef_quat`` (4,) wxyz of the gripper's grip site in
    the world frame (position and orientation of the same site), plus the task's entries.
    ``eef_quat`` is sign-continuous within an episode (each one on the hemisphere of the
    previous one; the first one of an episode on the hemisphere of ``nominal_eef_quat``, so
    that the demonstrations of a task all lie on one hemisphere).

    **Action.** ``Box(6,)`` twist ``[v (m/s), omega (rad/s)]``, world frame, bounds
    ``+-max_lin_speed`` and ``+-max_ang_speed`` per component. Out-of-bound components are
    clipped to the bounds (``info["action_clipped"]`` says so); NaN/inf or a shape other than
    (6,) raise ``ValueError``.

    **Reset.** ``reset(seed=..., options={"eef_pos": (3,), "eef_quat": (4,) wxyz})``: the arm
    joints come from IK (mink) for the requested pose, the scene is placed, and the env settles
    for ``settle_time_s`` with the OSC holding the pose. Missing option entries are drawn from
    the task's default initial-pose distribution. An unreachable pose (IK residual above
    1 mm / 0.01 rad) or one that puts the robot into the scene raises
    :class:`UnreachablePoseError` (a ``ValueError``); malformed values raise ``ValueError``.
    Resets never rebuild the MuJoCo model (robosuite's soft reset): the scene is the same in
    every episode.

    **Held objects.** A task that sets ``held_body`` gets a weld equality (named
    :data:`GRASP_WELD_NAME`) between the gripper and that body, placed at
    ``held_pose_in_eef`` at every reset; the body's weight is compensated (MuJoCo
    ``gravcomp``), as a Franka controller does for a configured payload.
    :meth:`release_held_body` lets it go.

    **External wrench.** :meth:`set_hand_wrench` applies a world-frame force and torque to the
    Panda hand body (``data.xfrc_applied``) at every physics step until cleared or reset. The
    OSC holds the hand at the twist-integrated reference like an impedance (about 2 N/mm
    along x at BoxOpening's start: 20 N for 0.5 s moves it 9 mm, and it springs back once the
    push ends). To let the policy continue from where the push left the hand instead, call
    :meth:`reset_reference_to_measured` when the push ends; pushes that move the hand more
    than ``max_reference_error_m`` drag the reference along (``info["reference_clamped"]``).

    **Seeding.** All randomness (the initial pose, and the task's own) is drawn from
    ``self.np_random``; the scene uses no robosuite placement initializer, and robosuite's own
    ``rng`` is replaced from ``np_random`` at every reset.

    Task hooks (a subclass implements them)
    --------------------------------------
    ``_scene_xml() -> str``
        MJCF fragment with the task's bodies (``<worldbody>``), optionally ``<asset>``,
        ``<equality>``, ``<contact>``.
    ``_task_observation_space() -> dict[str, Box]`` and ``_task_observation() -> dict``
        Task entries of the observation (float64).
    ``_sample_initial_eef_pose(rng) -> (pos (3,), quat wxyz (4,))``
        The default initial-pose distribution (draw only from ``rng``); the base class draws
        around the nominal pose within ``start_pos_halfwidth_m`` / ``start_rot_max_rad``.
    ``_setup_task()``
        Look up ids once the MuJoCo model exists.
    ``_reset_task()``
        Put the task's objects in their initial state (robot joints are already set).
    ``_evaluate() -> (success: bool, measures: dict)``
        Success and the task's measures, put into ``info``.
    ``expert_keyframes() -> list[Keyframe]``
        Key poses of the scripted expert from the current (just reset) state.
    ``_before_step()`` (optional)
        Called at the start of every ``step``, before the physics.

    Parameters
    ----------
    render_mode : {None, "rgb_array"}
        ``"rgb_array"`` renders offscreen (set ``MUJOCO_GL=egl`` or ``osmesa`` headless).
    render_width, render_height : int
        Image size in pixels (at most 640 x 480, MuJoCo's default offscreen buffer).
    render_camera : str, optional
        robosuite arena camera (``frontview``, ``agentview``, ``birdview``, ``sideview``);
        default: the task's ``default_camera``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    # ---- control constants (a task may override them)
    control_freq: ClassVar[int] = 20
    physics_timestep: ClassVar[float] = 0.005
    max_lin_speed: ClassVar[float] = 0.25
    max_ang_speed: ClassVar[float] = 1.5
    osc_kp: ClassVar[float] = 150.0
    max_reference_error_m: ClassVar[float] = 0.03
    max_reference_error_rad: ClassVar[float] = 0.3
    settle_time_s: ClassVar[float] = 0.2
    # ---- task constants
    #: Gripper closure held during the episode, -1 (open, 8 cm) ... 1 (closed).
    gripper_closure: ClassVar[float] = 1.0
    #: Nominal initial pose (m, wxyz); IK starts from the posture found for it.
    nominal_eef_pos: ClassVar[tuple[float, float, float]] = (-0.1, 0.0, 1.0)
    nominal_eef_quat: ClassVar[tuple[float, float, float, float]] = (0.0, 1.0, 0.0, 0.0)
    #: Default initial-pose distribution (see ``_sample_initial_eef_pose``).
    start_pos_halfwidth_m: ClassVar[float] = 0.03
    start_rot_max_rad: ClassVar[float] = 0.15
    #: Body welded to the gripper at reset (None: nothing held) and its pose in the grip-site
    #: frame (m, wxyz).
    held_body: ClassVar[str | None] = None
    held_pose_in_eef: ClassVar[tuple[tuple, tuple]] = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    #: Bodies whose contacts with the robot are ignored by the reset collision check (besides
    #: ``held_body``), e.g. the contents of a held cup.
    attached_bodies: ClassVar[tuple[str, ...]] = ()
    default_camera: ClassVar[str] = "frontview"
    #: Continuation steps of the IK that finds the nominal posture (see ``_nominal_posture``);
    #: tasks whose nominal orientation is far from pointing down need several.
    nominal_ik_steps: ClassVar[int] = 1

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        render_width: int = 480,
        render_height: int = 360,
        render_camera: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self._render_size = (int(render_height), int(render_width))
        self._render_camera = render_camera or self.default_camera
        self._renderer = None
        self.metadata = dict(self.metadata, render_fps=self.control_freq)

        cfg = load_composite_controller_config(robot="Panda")
        arm = cfg["body_parts"]["right"]
        arm.update(
            input_type="absolute",
            input_ref_frame="world",
            uncouple_pos_ori=False,
            kp=self.osc_kp,
            damping_ratio=1.0,
            interpolation=None,
        )
        self._rs = SceneEnv(
            scene_xml=self._full_scene_xml(),
            controller_config=cfg,
            physics_timestep=self.physics_timestep,
            control_freq=self.control_freq,
            success_fn=lambda: self.evaluation()[0],
            reset_fn=self._reset_scene,
        )
        self.model: mujoco.MjModel = self._rs.sim.model._model
        self.data: mujoco.MjData = self._rs.sim.data._data
        self.dt = 1.0 / self.control_freq
        self._setup_ids()
        self._setup_task()

        osc_kd_over_kp = 2.0 / np.sqrt(self.osc_kp)
        self._tracker = ReferenceTracker(
            dt=self.dt,
            lead_s=osc_kd_over_kp,
            max_pos_error_m=self.max_reference_error_m,
            max_rot_error_rad=self.max_reference_error_rad,
        )
        self._ik = ArmIK(
            self._rs.robot_xml(), self._rs.eef_site_name, _ARM_JOINTS, _ROBOSUITE_PANDA_QPOS
        )
        nominal = self._nominal_posture()
        if nominal.pos_error_m > _IK_ACCEPT_M or nominal.rot_error_rad > _IK_ACCEPT_RAD:
            raise RuntimeError(
                f"{type(self).__name__}: nominal_eef_pose is not reachable "
                f"(IK residual {nominal.pos_error_m:.3g} m, {nominal.rot_error_rad:.3g} rad)"
            )
        self._ik.set_nominal(nominal.qpos_arm)

        v, w = self.max_lin_speed, self.max_ang_speed
        self.action_space = spaces.Box(
            low=np.array([-v] * 3 + [-w] * 3),
            high=np.array([v] * 3 + [w] * 3),
            dtype=np.float64,
        )
        obs_spaces = {
            "eef_pos": self.position_space(3),
            "eef_quat": spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float64),
        }
        task_spaces = self._task_observation_space()
        clash = set(task_spaces) & set(obs_spaces)
        if clash:
            raise ValueError(f"task observation keys clash with the eef keys: {sorted(clash)}")
        obs_spaces.update(task_spaces)
        self.observation_space = spaces.Dict(obs_spaces)

        self._rs_action = np.zeros(7)
        self._last_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._episode = 0
        self._evaluation_key = None
        self._evaluation_cache = None

    # ================================================================ scene construction
    def _nominal_posture(self):
        """IK for the nominal pose, from robosuite's default posture (gripper down).

        With ``nominal_ik_steps > 1`` the pose is reached by continuation: IK to poses along
        the straight line and the geodesic from the default posture's grip pose to the nominal
        pose, each solved from (and regularised towards) the previous solution. Solved in one
        go, a large reorientation (the gripper turned sideways) ends in a flipped posture
        next to the joint limits.
        """
        ik = self._ik  # set to robosuite's default posture
        target_p = np.asarray(self.nominal_eef_pos, dtype=np.float64)
        target_q = np.asarray(self.nominal_eef_quat, dtype=np.float64)
        n = int(self.nominal_ik_steps)
        if n > 1:
            data = mujoco.MjData(ik.model)
            data.qpos[:] = ik.model.qpos0
            data.qpos[ik.arm_qpos_adr] = ik.qpos_nominal
            mujoco.mj_kinematics(ik.model, data)
            p0 = data.site_xpos[ik.site_id].copy()
            q0 = _quat_wxyz_from_mat(data.site_xmat[ik.site_id])
            q_end = target_q if np.dot(q0, target_q) >= 0.0 else -target_q
        for k in range(1, n + 1):
            if k < n:
                s = k / n
                pos, quat = (1.0 - s) * p0 + s * target_p, s3_interpolate(q0, q_end, s)
            else:
                pos, quat = target_p, target_q
            result = ik.solve(pos, quat, max_iters=1000)
            if k < n:
                ik.set_nominal(result.qpos_arm)
        return result

    def _full_scene_xml(self) -> str:
        frag = ET.fromstring(self._scene_xml())
        if self.held_body is not None:
            # MuJoCo computes gravity compensation only if some body has it when the model is
            # compiled (mjModel.ngravcomp > 0): declare it here, toggle it at run time.
            body = frag.find(f".//body[@name='{self.held_body}']")
            if body is None:
                raise ValueError(f"held_body {self.held_body!r} is not a body of the fragment")
            body.set("gravcomp", "1")
            eq = frag.find("equality")
            if eq is None:
                eq = ET.SubElement(frag, "equality")
            ET.SubElement(
                eq,
                "weld",
                name=GRASP_WELD_NAME,
                body1=_EEF_BODY_NAME,
                body2=self.held_body,
                solref="0.01 1",
            )
        return ET.tostring(frag, encoding="unicode")

    def _setup_ids(self) -> None:
        m = self.model
        self._site_id = m.site(self._rs.eef_site_name).id
        self._eef_body_id = m.body(_EEF_BODY_NAME).id
        self.hand_body_id = m.body(HAND_BODY_NAME).id
        self._arm_qadr = np.array([m.joint(n).qposadr[0] for n in _ARM_JOINTS])
        grip = self._rs.gripper
        self._finger_qadr = np.array([m.joint(n).qposadr[0] for n in grip.joints])
        # Grip-site pose in its body's frame (constant).
        self._site_pos_in_body = m.site_pos[self._site_id].copy()
        self._site_quat_in_body = m.site_quat[self._site_id].copy()
        # Robot bodies (arm and gripper) and bodies exempt from the reset collision check.
        first = m.body(_FIRST_LINK).id
        robot = []
        for b in range(m.nbody):
            a = b
            while a not in (0, first):
                a = m.body_parentid[a]
            if a == first:
                robot.append(b)
        self._robot_bodies = np.array(robot)
        exempt = list(robot)
        self._held_body_id = None
        self._grasp_eq_id = None
        if self.held_body is not None:
            self._held_body_id = m.body(self.held_body).id
            self._grasp_eq_id = m.equality(GRASP_WELD_NAME).id
            exempt.append(self._held_body_id)
        exempt += [m.body(n).id for n in self.attached_bodies]
        self._exempt_bodies = np.array(sorted(set(exempt)))

    # ================================================================ helpers for tasks
    #: Bound (m) of every world-frame position in the observations: finite, and far beyond
    #: anything the scene can reach (the table top is 0.8 m above the floor).
    POSITION_BOUND_M: ClassVar[float] = 10.0

    @classmethod
    def position_space(cls, *shape: int) -> spaces.Box:
        """Observation space of world-frame positions in m, shape ``shape``."""
        b = cls.POSITION_BOUND_M
        return spaces.Box(-b, b, shape=shape, dtype=np.float64)

    def eef_pose(self):
        """Measured grip-site pose: position (3,) m and orientation (4,) wxyz, world frame."""
        return (
            self.data.site_xpos[self._site_id].copy(),
            _quat_wxyz_from_mat(self.data.site_xmat[self._site_id]),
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
        q = _quat_wxyz_from_mat(self.data.site_xmat[self._site_id])
        out = np.empty(4)
        mujoco.mju_mulQuat(out, q, np.asarray(quat_in_eef, dtype=np.float64))
        return self.data.site_xpos[self._site_id] + mat @ np.asarray(pos_in_eef), out

    @property
    def state_key(self) -> tuple[int, float]:
        """``(episode number, simulation time)``: changes whenever the state may have changed,
        for tasks that cache quantities derived from it."""
        return self._episode, float(self.data.time)

    def evaluation(self) -> tuple[bool, dict[str, Any]]:
        """The task's ``_evaluate()`` for the current state (computed once per state)."""
        key = self.state_key
        if self._evaluation_key != key:
            self._evaluation_cache = self._evaluate()
            self._evaluation_key = key
        return self._evaluation_cache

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

    def reset_reference_to_measured(self) -> None:
        """Restart the twist integration from the measured pose (e.g. after a push)."""
        self._tracker.reset(*self.eef_pose())

    @property
    def reference_pose(self):
        """The twist-integrated reference pose: position (3,) m, orientation (4,) wxyz."""
        return self._tracker.pos_ref.copy(), self._tracker.quat_ref.copy()

    @property
    def robosuite_env(self) -> SceneEnv:
        """The wrapped robosuite environment."""
        return self._rs

    # ================================================================ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        pos0, quat0 = self._parse_reset_options(options)
        ik = self._ik.solve(pos0, quat0)
        if ik.pos_error_m > _IK_ACCEPT_M or ik.rot_error_rad > _IK_ACCEPT_RAD:
            raise UnreachablePoseError(
                f"initial pose eef_pos={np.round(pos0, 4).tolist()}, "
                f"eef_quat={np.round(quat0, 4).tolist()} is not reachable by the arm: IK "
                f"stopped {ik.pos_error_m * 1e3:.1f} mm / {ik.rot_error_rad:.3f} rad away "
                f"(accepted: {_IK_ACCEPT_M * 1e3:g} mm / {_IK_ACCEPT_RAD:g} rad)"
            )
        robot = self._rs.robots[0]
        robot.init_qpos = ik.qpos_arm
        # Nothing in the scene draws from robosuite's rng, but replace it so that no state
        # carries over between episodes.
        self._rs.rng = np.random.default_rng(int(self.np_random.integers(2**63)))
        self._episode += 1
        self._rs.reset()  # soft reset: robot joints, controller, then _reset_scene
        self._check_reset_contacts(pos0, quat0)
        hold = np.concatenate([pos0, _rotvec(quat0), [0.0]])
        for _ in range(round(self.settle_time_s / self.dt)):
            self._rs.step(hold)
        pos, quat = self.eef_pose()
        # The hemisphere of the nominal orientation, the same for every episode of the task.
        self._last_quat = np.asarray(self.nominal_eef_quat, dtype=np.float64)
        self._tracker.reset(pos, quat)
        obs = self._observation()
        success, measures = self.evaluation()
        info = {"is_success": bool(success), **measures}
        info.update(action_clipped=False, reference_clamped=False)
        return obs, info

    def step(self, action):
        a = check_array(action, "action (twist [v (m/s), omega (rad/s)])", (6,))
        clipped = np.clip(a, self.action_space.low, self.action_space.high)
        was_clipped = bool(np.any(clipped != a))
        self._before_step()
        pos, quat = self.eef_pose()
        goal_pos, goal_quat = self._tracker.step(clipped[:3], clipped[3:], pos, quat)
        self._rs_action[:3] = goal_pos
        self._rs_action[3:6] = _rotvec(goal_quat)
        self._rs.step(self._rs_action)
        obs = self._observation()
        success, measures = self.evaluation()
        info = {"is_success": bool(success), **measures}
        info.update(action_clipped=was_clipped, reference_clamped=self._tracker.clamped)
        return obs, float(success), bool(success), False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        self._update_render_scene()
        return self._renderer.render().copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ================================================================ internals
    def _update_render_scene(self) -> None:
        if self._renderer is None:
            h, w = self._render_size
            self._renderer = mujoco.Renderer(self.model, height=h, width=w)
            # robosuite keeps collision meshes in geom group 0 and visual ones in group 1.
            self._render_option = mujoco.MjvOption()
            self._render_option.geomgroup[0] = 0
        self._renderer.update_scene(
            self.data, camera=self._render_camera, scene_option=self._render_option
        )

    def _observation(self) -> dict[str, np.ndarray]:
        pos = self.data.site_xpos[self._site_id].copy()
        quat = _quat_wxyz_from_mat(self.data.site_xmat[self._site_id])
        if float(np.dot(quat, self._last_quat)) < 0.0:
            quat = -quat
        self._last_quat = quat
        obs = {"eef_pos": pos, "eef_quat": quat.copy()}
        obs.update(self._task_observation())
        return obs

    def _parse_reset_options(self, options):
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ValueError(f"options: expected a dict or None, got {type(options).__name__}")
        unknown = sorted(set(options) - {"eef_pos", "eef_quat"})
        if unknown:
            raise ValueError(
                f"options: unknown key(s) {unknown}; valid keys are ['eef_pos', 'eef_quat']"
            )
        pos, quat = self._sample_initial_eef_pose(self.np_random)
        if "eef_pos" in options:
            pos = check_array(options["eef_pos"], "options['eef_pos'] (m, world frame)", (3,))
        if "eef_quat" in options:
            quat = check_quat_wxyz(
                check_array(options["eef_quat"], "options['eef_quat'] (wxyz)", (4,)),
                "options['eef_quat'] (wxyz)",
            )
        return np.array(pos, dtype=np.float64), np.array(quat, dtype=np.float64)

    def _reset_scene(self) -> None:
        """robosuite's reset hook: gripper opening, held body, then the task's objects."""
        m, d = self.model, self.data
        c = float(self.gripper_closure)
        grip = self._rs.gripper
        grip.current_action = np.array([-c, c])
        d.qpos[self._finger_qadr] = [0.02 * (1.0 - c), -0.02 * (1.0 - c)]
        mujoco.mj_kinematics(m, d)
        if self._held_body_id is not None:
            rel_p, rel_q = self.held_pose_in_eef
            pos, quat = self.eef_to_world(rel_p, rel_q)
            self.set_free_body_pose(self._held_body_id, pos, quat)
            # Weld data: the held body's pose in the frame of the eef body.
            q_site = self._site_quat_in_body
            p_body = self._site_pos_in_body + matrix_from_quat(q_site) @ np.asarray(rel_p)
            q_body = quat_multiply(q_site, rel_q)
            m.eq_data[self._grasp_eq_id, 3:6] = p_body
            m.eq_data[self._grasp_eq_id, 6:10] = q_body
            d.eq_active[self._grasp_eq_id] = 1
            m.body_gravcomp[self._held_body_id] = 1.0
            mujoco.mj_kinematics(m, d)
        self._reset_task()
        mujoco.mj_forward(m, d)

    def _check_reset_contacts(self, pos0, quat0) -> None:
        m, d = self.model, self.data
        for i in range(d.ncon):
            con = d.contact[i]
            if con.dist > -_RESET_PENETRATION_M:
                continue
            b1, b2 = m.geom_bodyid[con.geom1], m.geom_bodyid[con.geom2]
            e1, e2 = b1 in self._exempt_bodies, b2 in self._exempt_bodies
            if e1 == e2:
                continue
            robot_b, other_b = (b1, b2) if e1 else (b2, b1)
            raise UnreachablePoseError(
                f"initial pose eef_pos={np.round(pos0, 4).tolist()}, "
                f"eef_quat={np.round(quat0, 4).tolist()} puts {m.body(robot_b).name!r} "
                f"{-con.dist * 1e3:.1f} mm into {m.body(other_b).name!r}"
            )

    # ================================================================ task hooks
    def _scene_xml(self) -> str:
        raise NotImplementedError

    def _task_observation_space(self) -> dict[str, spaces.Box]:
        raise NotImplementedError

    def _task_observation(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _sample_initial_eef_pose(self, rng: np.random.Generator):
        """The default initial-pose distribution: ``nominal_eef_pos`` plus a uniform offset in
        a cube of half-width ``start_pos_halfwidth_m``, and ``nominal_eef_quat`` rotated by a
        world-frame rotation vector with a uniformly random axis and an angle uniform in
        ``[0, start_rot_max_rad]``. Draws only from ``rng``."""
        pos = np.asarray(self.nominal_eef_pos) + rng.uniform(
            -self.start_pos_halfwidth_m, self.start_pos_halfwidth_m, size=3
        )
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0.0, self.start_rot_max_rad)
        quat = quat_multiply(quat_from_rotvec(axis * angle), np.asarray(self.nominal_eef_quat))
        return pos, quat

    def _setup_task(self) -> None:
        raise NotImplementedError

    def _reset_task(self) -> None:
        raise NotImplementedError

    def _evaluate(self) -> tuple[bool, dict[str, Any]]:
        raise NotImplementedError

    def expert_keyframes(self):
        raise NotImplementedError

    def _before_step(self) -> None:
        """Optional hook: runs at the start of every ``step`` (after the action is
        validated, before the physics), on the state the policy observed; e.g. a task that
        lets go of its held body when it is placed."""
