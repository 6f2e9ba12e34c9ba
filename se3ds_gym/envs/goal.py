"""Goal-conditioned variants of the tasks on Gymnasium-Robotics' ``GoalEnv`` API.

A goal variant is the plain task (same scene, same twist action, same physics) whose
observation is the ``Dict`` that ``gymnasium_robotics.core.GoalEnv`` requires:

=================  ============================================================
key                what
=================  ============================================================
``observation``    the plain observation as one float64 vector, in the order of
                   ``observation_keys`` (slices in ``observation_slices``)
``achieved_goal``  the quantity the task's success is decided on, now
``desired_goal``   its target for the episode, drawn at every reset from
                   ``self.np_random`` (``reset(options={"desired_goal": g})`` sets it)
=================  ============================================================

``compute_reward``, ``compute_terminated`` and ``compute_truncated`` take batches of achieved
and desired goals (any leading shape, broadcast against each other) and give what ``step``
returns for them, so that stored transitions can be relabelled with other goals (hindsight
experience replay). ``info`` is not used (achieved goals carry everything the rules need), so
any value is accepted for it:

>>> import gymnasium as gym
>>> import numpy as np
>>> import se3ds_gym
>>> env = gym.make("se3ds_gym/BoxOpeningGoal-v0")  # reward_type="dense": minus the distance
>>> u = env.unwrapped  # compute_reward & co. are on the env itself
>>> obs, info = env.reset(seed=0)
>>> obs["observation"].shape, obs["achieved_goal"].shape, obs["desired_goal"].shape  # lid, rad
((11,), (1,), (1,))
>>> _ = env.action_space.seed(0)
>>> achieved, rewards = [], []
>>> for _ in range(20):  # a stored rollout: its achieved goals and the rewards step returned
...     obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
...     achieved.append(obs["achieved_goal"])
...     rewards.append(reward)
>>> achieved = np.array(achieved)  # (T, 1)
>>> bool(np.array_equal(u.compute_reward(achieved, obs["desired_goal"], None), rewards))
True
>>> rng = np.random.default_rng(0)  # hindsight ("future"): a later step's achieved goal
>>> goals = achieved[[rng.integers(t, len(achieved)) for t in range(len(achieved))]]
>>> u.compute_reward(achieved, goals, None).shape, u.compute_terminated(achieved, goals, None).dtype
((20,), dtype('bool'))
>>> env.close()

Rewards (``reward_type``): ``"sparse"`` gives 1.0 on success and 0.0 otherwise (the plain ids'
reward; Fetch's sparse reward is this minus one); ``"dense"`` gives minus the distance from the
achieved goal to the set of achieved goals that succeed for the desired goal, so it is 0.0
exactly where the sparse reward is 1.0 (up to the boundary of that set). ``terminated`` is the
success, as in the plain ids; ``truncated`` is always False here (``max_episode_steps`` of the
registration truncates).

Every task's success rule depends on the goal only through ``achieved_goal - desired_goal``
(or its norm), so an achieved goal always succeeds as its own desired goal, and for
``default_goal`` the rule is the plain task's success rule.

``gymnasium_robotics`` is imported through this module only (``_gymnasium_robotics`` drops a
notice of its import that concerns its Adroit envs); importing it registers its own ids, so
this module is imported by ``gym.make`` of a goal id, not by ``import se3ds_gym``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from se3ds_gym.envs._gymnasium_robotics import GoalEnv
from se3ds_gym.quaternion import matrix_from_quat, quat_conjugate, quat_multiply
from se3ds_gym.validation import check_array

__all__ = ["REWARD_TYPES", "GoalEnv", "GoalTaskMixin"]

#: Valid values of the ``reward_type`` constructor argument.
REWARD_TYPES = ("sparse", "dense")
_RESET_KEYS = ("eef_pos", "eef_quat", "desired_goal")


class GoalTaskMixin:
    """The ``GoalEnv`` contract on top of a :class:`~se3ds_gym.envs.twist_env.TwistPandaEnv`
    task.

    A goal variant is declared as ``class XGoalEnv(GoalTaskMixin, XEnv, GoalEnv)`` (this
    order: the task's ``reset`` hands on to ``GoalEnv.reset``, which checks the observation
    space) and provides:

    ``observation_keys``
        The plain observation's keys in the order of the ``observation`` vector.
    ``goal_space``
        ``Box`` of the achieved and desired goals.
    ``default_goal``
        The plain task's goal (a property: it may depend on the scene).
    ``_achieved_goal() -> (k,)``
        The achieved goal of the current state.
    ``_sample_goal(rng) -> (k,)``
        The desired-goal distribution (draw only from ``rng``).
    ``_goal_success(achieved, desired)`` and ``_goal_distance(achieved, desired)``
        The rule and the distance to its success set, vectorised over leading dimensions of
        already broadcast ``(..., k)`` float64 arrays.
    ``_show_goal()`` (optional)
        Show the desired goal in the scene (runs inside the scene reset).
    ``place_goal = True`` and ``_goal_held_pose(desired) -> (pos (3,), quat (4,))`` (place
        goals only)
        A goal that says where the held body must end: its pose there (world frame, m, wxyz),
        from which :meth:`goal_eef_pose` gives the hand's.

    Parameters
    ----------
    render_mode : str or None
        As the plain task.
    reward_type : {"sparse", "dense"}
        Success (1.0 or 0.0) or minus the distance to the success set.
    **kwargs
        Passed to the plain task (``render_width``, ``render_height``, ``render_camera``).

    Attributes
    ----------
    observation_slices : dict of str to slice
        Where each plain observation entry lies in the ``observation`` vector (entries of
        shape ``(n, 3)`` are flattened row by row).
    plain_observation_space : gymnasium.spaces.Dict
        The plain task's observation space (the entries of ``observation``).
    """

    observation_keys: ClassVar[tuple[str, ...]]
    goal_space: ClassVar[spaces.Box]
    #: Whether a desired goal fixes where the hand ends (:meth:`goal_eef_pose`).
    place_goal: ClassVar[bool] = False

    def __init__(self, render_mode: str | None = None, *, reward_type: str = "sparse", **kwargs):
        if reward_type not in REWARD_TYPES:
            raise ValueError(
                f"reward_type: expected one of {list(REWARD_TYPES)}, got {reward_type!r}"
            )
        super().__init__(render_mode, **kwargs)
        self.reward_type = reward_type
        plain = self.observation_space
        if set(self.observation_keys) != set(plain.spaces):
            raise ValueError(
                f"{type(self).__name__}.observation_keys {sorted(self.observation_keys)} "
                f"do not match the task's observation keys {sorted(plain.spaces)}"
            )
        lows, highs, slices, start = [], [], {}, 0
        for key in self.observation_keys:
            box = plain[key]
            n = int(np.prod(box.shape))
            slices[key] = slice(start, start + n)
            start += n
            lows.append(np.ravel(box.low))
            highs.append(np.ravel(box.high))
        self.observation_slices = slices
        self.plain_observation_space = plain
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(
                    np.concatenate(lows), np.concatenate(highs), dtype=np.float64
                ),
                "achieved_goal": self.goal_space,
                "desired_goal": self.goal_space,
            }
        )
        self._requested_goal = None
        self._desired_goal = np.asarray(self.default_goal, dtype=np.float64).copy()

    # ------------------------------------------------------------------ GoalEnv API
    def compute_reward(self, achieved_goal, desired_goal, info: Any = None):
        """Reward of achieved goals for desired goals, shape: their broadcast batch shape.

        Parameters
        ----------
        achieved_goal, desired_goal : array_like, shape (..., k)
            Goals in the units of ``goal_space`` (see the class docstring).
        info : any
            Not used.

        Returns
        -------
        ndarray of float64, shape (...)
            1.0 / 0.0 (``"sparse"``) or minus the distance to the success set (``"dense"``).
        """
        a, g = self._check_goals(achieved_goal, desired_goal)
        if self.reward_type == "sparse":
            return self._goal_success(a, g).astype(np.float64)
        return 0.0 - self._goal_distance(a, g)  # 0.0, not -0.0, on success

    def compute_terminated(self, achieved_goal, desired_goal, info: Any = None):
        """Success of achieved goals for desired goals, bool array of the batch shape."""
        a, g = self._check_goals(achieved_goal, desired_goal)
        return np.asarray(self._goal_success(a, g), dtype=bool)

    def compute_truncated(self, achieved_goal, desired_goal, info: Any = None):
        """All False (time limits truncate), bool array of the batch shape."""
        a, _ = self._check_goals(achieved_goal, desired_goal)
        return np.zeros(a.shape[:-1], dtype=bool)

    @property
    def desired_goal(self) -> np.ndarray:
        """The current episode's desired goal, shape (k,) (a copy)."""
        return self._desired_goal.copy()

    def goal_eef_pose(self, desired_goal) -> tuple[np.ndarray, np.ndarray]:
        """Where the hand ends for a desired goal: the grip-site pose that holds the task's
        held body (``held_pose_in_eef``) at the goal's pose of it.

        The pose follows from the task's geometry alone (the class docstring's table says
        how): nothing is learned or simulated, and the env's state is not used. It is what a
        policy that can take a goal is moved to.

        Parameters
        ----------
        desired_goal : array_like, shape (k,)
            A goal of ``goal_space`` (units in the class docstring).

        Returns
        -------
        pos : ndarray, shape (3,)
            Grip-site position, world frame, m.
        quat : ndarray, shape (4,)
            Grip-site orientation, world frame, wxyz, on the hemisphere of
            ``nominal_eef_quat``.

        Raises
        ------
        NotImplementedError
            The task's goal does not say where the hand ends (``place_goal`` is False).
        ValueError
            A goal of the wrong shape, not finite, or outside ``goal_space``.
        """
        if not self.place_goal:
            raise NotImplementedError(
                f"{type(self).__name__}: its goal does not fix where the hand ends (not a place "
                "goal), so it has no goal_eef_pose"
            )
        goal = check_array(desired_goal, "desired_goal", self.goal_space.shape)
        if goal not in self.goal_space:
            raise ValueError(
                f"desired_goal: {goal.tolist()} is outside the goal space "
                f"[{self.goal_space.low.tolist()}, {self.goal_space.high.tolist()}]"
            )
        body_pos, body_quat = self._goal_held_pose(goal)
        rel_pos, rel_quat = (np.asarray(x, dtype=np.float64) for x in self.held_pose_in_eef)
        # The held body's world pose is the hand's composed with rel: p_b = p + R q_rel,
        # q_b = q rel_q; solved for the hand.
        quat = quat_multiply(body_quat, quat_conjugate(rel_quat))
        quat /= np.linalg.norm(quat)
        if quat @ np.asarray(self.nominal_eef_quat) < 0:
            quat = -quat
        return body_pos - matrix_from_quat(quat) @ rel_pos, quat

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """As the plain task; ``options["desired_goal"]`` (k,) sets the episode's goal
        instead of drawing it."""
        return super().reset(seed=seed, options=options)

    def _reset(self, *, seed: int | None, options: dict | None):
        # Inside the plain env's lifecycle (a failed reset, bad options included, ends the
        # episode): the goal options are checked and removed, the rest is the plain reset.
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ValueError(f"options: expected a dict or None, got {type(options).__name__}")
        unknown = sorted(set(options) - set(_RESET_KEYS))
        if unknown:
            raise ValueError(
                f"options: unknown key(s) {unknown}; valid keys are {list(_RESET_KEYS)}"
            )
        plain_options = {k: v for k, v in options.items() if k != "desired_goal"}
        self._requested_goal = None
        if "desired_goal" in options:
            goal = check_array(
                options["desired_goal"], "options['desired_goal']", self.goal_space.shape
            )
            if goal not in self.goal_space:
                raise ValueError(
                    f"options['desired_goal']: {goal.tolist()} is outside the goal space "
                    f"[{self.goal_space.low.tolist()}, {self.goal_space.high.tolist()}]"
                )
            self._requested_goal = goal
        obs, info = super()._reset(seed=seed, options=plain_options)
        goal_obs, _, _, _, info = self._goal_step_output(obs, info)
        return goal_obs, info

    def step(self, action):
        obs, _, _, _, info = super().step(action)
        return self._goal_step_output(obs, info)

    # ------------------------------------------------------------------ internals
    def _reset_task(self) -> None:
        # Inside the plain reset, after its own draws (initial pose, robosuite's rng): the
        # goal is drawn here so that _show_goal runs before the scene is settled.
        super()._reset_task()
        goal = self._requested_goal
        if goal is None:
            goal = np.asarray(self._sample_goal(self.np_random), dtype=np.float64)
        self._desired_goal = goal.copy()
        self._show_goal()

    def _show_goal(self) -> None:
        """Optional hook: show ``self._desired_goal`` in the scene (nothing by default)."""

    def _goal_step_output(self, obs: dict, info: dict):
        achieved = np.asarray(self._achieved_goal(), dtype=np.float64)
        goal_obs = {
            "observation": np.concatenate([np.ravel(obs[k]) for k in self.observation_keys]),
            "achieved_goal": achieved,
            "desired_goal": self._desired_goal.copy(),
        }
        g = self._desired_goal
        info = dict(info)
        info["is_success"] = bool(self.compute_terminated(achieved, g, info))
        reward = float(self.compute_reward(achieved, g, info))
        terminated = info["is_success"]
        truncated = bool(self.compute_truncated(achieved, g, info))
        return goal_obs, reward, terminated, truncated, info

    def _check_goals(self, achieved_goal, desired_goal):
        k = self.goal_space.shape
        a = check_array(achieved_goal, "achieved_goal", k, allow_batch=True)
        g = check_array(desired_goal, "desired_goal", k, allow_batch=True)
        try:
            return np.broadcast_arrays(a, g)
        except ValueError as exc:
            raise ValueError(
                f"achieved_goal {a.shape} and desired_goal {g.shape} do not broadcast"
            ) from exc
