"""The twist-controlled Panda env framework shared by every task of the package.

A task is a subclass of :class:`TwistPandaEnv` that provides its objects as an MJCF fragment and
implements a handful of hooks (:mod:`~se3ds_gym.envs._task_hooks`); everything else is the
framework's: the control loop and the observation are here, the pieces in private modules
beside it:

==================  ============================================================
module              what
==================  ============================================================
``_controller``     robosuite's OSC configured for absolute world-frame goals
``_weld``           the held body's grasp weld in the task's MJCF fragment
``_ik``             IK to a requested pose; the nominal posture by continuation
``_initial_pose``   default initial-pose distribution, reset options, their checks
``_lifecycle``      no step without a good reset, nothing after close
``_rendering``      offscreen images and the choice of the OpenGL backend
``_sim_access``     poses of the grip site and bodies, the held body, the hand wrench
``reference``       the twist-integrated reference and the OSC goal that tracks it
==================  ============================================================
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from se3ds_gym.envs._controller import osc_pose_config
from se3ds_gym.envs._ik import ArmIK, solve_by_continuation
from se3ds_gym.envs._initial_pose import (
    UnreachablePoseError,
    check_ik_reached,
    check_reset_contacts,
    ik_reached,
    pose_from_reset_options,
    sample_pose_around,
    subtree_bodies,
)
from se3ds_gym.envs._lifecycle import Lifecycle
from se3ds_gym.envs._mj_pose import quat_wxyz_from_mat, rotvec_from_quat_wxyz
from se3ds_gym.envs._rendering import OffscreenRenderer
from se3ds_gym.envs._scene import SceneEnv
from se3ds_gym.envs._sim_access import SimAccessMixin
from se3ds_gym.envs._task_hooks import TaskHooks
from se3ds_gym.envs._weld import (
    EEF_BODY_NAME,
    GRASP_WELD_NAME,
    scene_with_grasp_weld,
    weld_pose_in_eef_body,
)
from se3ds_gym.envs.reference import ReferenceTracker
from se3ds_gym.validation import check_array

__all__ = ["GRASP_WELD_NAME", "HAND_BODY_NAME", "TwistPandaEnv", "UnreachablePoseError"]

#: Body of the Panda hand; :meth:`TwistPandaEnv.set_hand_wrench` applies wrenches to it.
HAND_BODY_NAME = "robot0_right_hand"
_ARM_JOINTS = tuple(f"robot0_joint{i}" for i in range(1, 8))
_FIRST_LINK = "robot0_link1"
# robosuite's default Panda posture (gripper pointing down); IK starts from it once, at
# construction, to find each task's nominal posture.
_ROBOSUITE_PANDA_QPOS = np.array(
    [0.0, np.pi / 16.0, 0.0, -np.pi / 2.0 - np.pi / 3.0, 0.0, np.pi - 0.2, np.pi / 4.0]
)


class TwistPandaEnv(SimAccessMixin, TaskHooks, gym.Env):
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
    OSC holds the hand at the twist-integrated reference like a spring, so the hand springs
    back once the push ends. To let the policy continue from where the push left the hand
    instead, call :meth:`reset_reference_to_measured` when the push ends; pushes that move the
    hand more than ``max_reference_error_m`` drag the reference along
    (``info["reference_clamped"]``).

    **Seeding.** All randomness (the initial pose, and the task's own) is drawn from
    ``self.np_random``; the scene uses no robosuite placement initializer, and robosuite's own
    ``rng`` is replaced from ``np_random`` at every reset.

    **Tasks.** A task subclasses this class and implements the hooks of
    :class:`~se3ds_gym.envs._task_hooks.TaskHooks` (scene fragment, task observation, setup,
    reset, evaluation, expert keyframes; optionally ``_before_step`` and its own
    ``_sample_initial_eef_pose``, which by default draws around the nominal pose within
    ``start_pos_halfwidth_m`` / ``start_rot_max_rad``).

    Parameters
    ----------
    render_mode : {None, "rgb_array"}
        ``"rgb_array"`` renders offscreen (headless: with EGL unless ``MUJOCO_GL`` chooses
        otherwise, see :mod:`~se3ds_gym.envs._rendering`).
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
    #: Continuation steps of the IK that finds the nominal posture (``solve_by_continuation``):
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

        self._rs = SceneEnv(
            scene_xml=scene_with_grasp_weld(self._scene_xml(), self.held_body),
            controller_config=osc_pose_config(self.osc_kp),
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
        # From robosuite's default posture (gripper down); see solve_by_continuation.
        nominal = solve_by_continuation(
            self._ik, self.nominal_eef_pos, self.nominal_eef_quat, self.nominal_ik_steps
        )
        if not ik_reached(nominal):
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
        self._lifecycle = Lifecycle(type(self).__name__)
        self._evaluation_key = None
        self._evaluation_cache = None

    # ================================================================ scene construction
    def _setup_ids(self) -> None:
        m = self.model
        self._site_id = m.site(self._rs.eef_site_name).id
        self._eef_body_id = m.body(EEF_BODY_NAME).id
        self.hand_body_id = m.body(HAND_BODY_NAME).id
        self._arm_qadr = np.array([m.joint(n).qposadr[0] for n in _ARM_JOINTS])
        grip = self._rs.gripper
        self._finger_qadr = np.array([m.joint(n).qposadr[0] for n in grip.joints])
        # Grip-site pose in its body's frame (constant).
        self._site_pos_in_body = m.site_pos[self._site_id].copy()
        self._site_quat_in_body = m.site_quat[self._site_id].copy()
        # Robot bodies (arm and gripper) and bodies exempt from the reset collision check.
        robot = subtree_bodies(m, _FIRST_LINK)
        self._robot_bodies = robot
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
        self._lifecycle.start_reset()
        try:
            out = self._reset(seed=seed, options=options)
        except Exception as exc:
            self._lifecycle.end_reset(exc)
            raise
        self._lifecycle.end_reset()
        return out

    def _reset(self, *, seed: int | None, options: dict | None):
        super().reset(seed=seed)
        pos0, quat0 = pose_from_reset_options(
            options, lambda: self._sample_initial_eef_pose(self.np_random)
        )
        ik = self._ik.solve(pos0, quat0)
        check_ik_reached(ik, pos0, quat0)
        robot = self._rs.robots[0]
        robot.init_qpos = ik.qpos_arm
        # Nothing in the scene draws from robosuite's rng, but replace it so that no state
        # carries over between episodes.
        self._rs.rng = np.random.default_rng(int(self.np_random.integers(2**63)))
        self._episode += 1
        self._rs.reset()  # soft reset: robot joints, controller, then _reset_scene
        check_reset_contacts(self.model, self.data, self._exempt_bodies, pos0, quat0)
        hold = np.concatenate([pos0, rotvec_from_quat_wxyz(quat0), [0.0]])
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
        """Advance one control step of :attr:`dt` s with a commanded twist.

        Parameters
        ----------
        action : array_like, shape (6,)
            Twist ``[v (m/s), omega (rad/s)]`` of the grip site, world frame; clipped to the
            action space's bounds. NaN or another shape raises ``ValueError``.

        Returns
        -------
        observation : dict
            The observation (the class docstring's table).
        reward : float
            1.0 on success, else 0.0.
        terminated : bool
            Whether the task succeeded.
        truncated : bool
            Always False here; the registered ids add a time limit.
        info : dict
            ``is_success``, the task's measures, ``action_clipped`` and
            ``reference_clamped``.
        """
        self._lifecycle.check_step()
        a = check_array(action, "action (twist [v (m/s), omega (rad/s)])", (6,))
        clipped = np.clip(a, self.action_space.low, self.action_space.high)
        was_clipped = bool(np.any(clipped != a))
        self._before_step()
        pos, quat = self.eef_pose()
        goal_pos, goal_quat = self._tracker.step(clipped[:3], clipped[3:], pos, quat)
        self._rs_action[:3] = goal_pos
        self._rs_action[3:6] = rotvec_from_quat_wxyz(goal_quat)
        self._rs.step(self._rs_action)
        obs = self._observation()
        success, measures = self.evaluation()
        info = {"is_success": bool(success), **measures}
        info.update(action_clipped=was_clipped, reference_clamped=self._tracker.clamped)
        return obs, float(success), bool(success), False, info

    def render(self):
        self._lifecycle.check_open("render")
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            h, w = self._render_size
            self._renderer = OffscreenRenderer(self.model, h, w, self._render_camera)
        return self._renderer.render(self.data)

    def close(self):
        """Release the renderer and the simulation; ``step``, ``reset`` and ``render`` raise
        afterwards (closing twice is allowed).

        The MuJoCo models and data (robosuite's simulation and the IK's) are freed here, not
        when the env is garbage: the env and robosuite's objects refer to each other, so only
        Python's cycle collector would free them, and it does not count their native memory
        (over 100 MB an env) towards running.
        """
        if self._lifecycle.closed:
            return
        self._lifecycle.close()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._rs.close()
        self.model = self.data = None
        self._ik = None

    # ================================================================ internals
    def _observation(self) -> dict[str, np.ndarray]:
        pos = self.data.site_xpos[self._site_id].copy()
        quat = quat_wxyz_from_mat(self.data.site_xmat[self._site_id])
        if float(np.dot(quat, self._last_quat)) < 0.0:
            quat = -quat
        self._last_quat = quat
        obs = {"eef_pos": pos, "eef_quat": quat.copy()}
        obs.update(self._task_observation())
        return obs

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
            p_body, q_body = weld_pose_in_eef_body(
                self._site_pos_in_body, self._site_quat_in_body, rel_p, rel_q
            )
            m.eq_data[self._grasp_eq_id, 3:6] = p_body
            m.eq_data[self._grasp_eq_id, 6:10] = q_body
            d.eq_active[self._grasp_eq_id] = 1
            m.body_gravcomp[self._held_body_id] = 1.0
            mujoco.mj_kinematics(m, d)
        self._reset_task()
        mujoco.mj_forward(m, d)

    # ================================================================ task hooks
    def _sample_initial_eef_pose(self, rng: np.random.Generator):
        """The default initial-pose distribution: around ``nominal_eef_pos`` within a cube of
        half-width ``start_pos_halfwidth_m``, ``nominal_eef_quat`` turned by at most
        ``start_rot_max_rad`` about a uniformly random axis (see ``sample_pose_around``).
        Draws only from ``rng``."""
        return sample_pose_around(
            rng,
            self.nominal_eef_pos,
            self.nominal_eef_quat,
            self.start_pos_halfwidth_m,
            self.start_rot_max_rad,
        )
