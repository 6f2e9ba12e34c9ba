"""The hooks a task implements to become a :class:`~se3ds_gym.envs.twist_env.TwistPandaEnv`."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["TaskHooks"]


class TaskHooks:
    """What a task subclass of ``TwistPandaEnv`` provides; the env calls these hooks.

    Every hook but ``_before_step`` must be implemented. A task may also override
    ``TwistPandaEnv._sample_initial_eef_pose(rng) -> (pos (3,) m, quat (4,) wxyz)``, its
    default initial-pose distribution (drawing only from ``rng``).
    """

    def _scene_xml(self) -> str:
        """MJCF fragment with the task's bodies (``<worldbody>``), optionally ``<asset>``,
        ``<equality>``, ``<contact>``."""
        raise NotImplementedError

    def _task_observation_space(self) -> dict[str, spaces.Box]:
        """Spaces of the task's entries of the observation (float64)."""
        raise NotImplementedError

    def _task_observation(self) -> dict[str, np.ndarray]:
        """The task's entries of the observation (float64)."""
        raise NotImplementedError

    def _setup_task(self) -> None:
        """Look up ids once the MuJoCo model exists."""
        raise NotImplementedError

    def _reset_task(self) -> None:
        """Put the task's objects in their initial state (robot joints are already set)."""
        raise NotImplementedError

    def _evaluate(self) -> tuple[bool, dict[str, Any]]:
        """Success and the task's measures (put into ``info``) for the current state."""
        raise NotImplementedError

    def expert_keyframes(self):
        """Key poses (list of :class:`~se3ds_gym.envs.experts.Keyframe`) of the scripted
        expert from the current (just reset) state."""
        raise NotImplementedError

    def _before_step(self) -> None:
        """Optional hook: runs at the start of every ``step`` (after the action is
        validated, before the physics), on the state the policy observed; e.g. a task that
        lets go of its held body when it is placed."""
