"""Gymnasium registration of the package's envs (no robosuite import until ``gym.make``)."""

from __future__ import annotations

import gymnasium as gym

__all__ = [
    "ENV_IDS",
    "ENV_SPECS",
    "GOAL_ENV_IDS",
    "GOAL_ENV_SPECS",
    "PLAIN_ENV_OF_GOAL",
    "register_envs",
]

#: id -> (entry point, max_episode_steps). A new task adds one line here.
ENV_SPECS: dict[str, tuple[str, int]] = {
    "se3ds_gym/BoxOpening-v0": ("se3ds_gym.envs.box_opening:BoxOpeningEnv", 200),
    "se3ds_gym/Pouring-v0": ("se3ds_gym.envs.pouring:PouringEnv", 200),
    "se3ds_gym/BookShelving-v0": ("se3ds_gym.envs.book_shelving:BookShelvingEnv", 200),
    "se3ds_gym/PlateMoving-v0": ("se3ds_gym.envs.plate_moving:PlateMovingEnv", 200),
}
ENV_IDS: tuple[str, ...] = tuple(ENV_SPECS)
#: The goal-conditioned variants (gymnasium-robotics' ``GoalEnv`` API), one line per task.
GOAL_ENV_SPECS: dict[str, tuple[str, int]] = {
    "se3ds_gym/BoxOpeningGoal-v0": ("se3ds_gym.envs.goal_tasks:BoxOpeningGoalEnv", 200),
    "se3ds_gym/PouringGoal-v0": ("se3ds_gym.envs.goal_tasks:PouringGoalEnv", 200),
    "se3ds_gym/BookShelvingGoal-v0": ("se3ds_gym.envs.goal_tasks:BookShelvingGoalEnv", 200),
    "se3ds_gym/PlateMovingGoal-v0": ("se3ds_gym.envs.goal_tasks:PlateMovingGoalEnv", 200),
}
GOAL_ENV_IDS: tuple[str, ...] = tuple(GOAL_ENV_SPECS)
#: goal id -> its plain id (``se3ds_gym/XGoal-v0`` -> ``se3ds_gym/X-v0``): the same scene and
#: demos.
PLAIN_ENV_OF_GOAL: dict[str, str] = {g: g.replace("Goal-v", "-v") for g in GOAL_ENV_SPECS}


def register_envs() -> None:
    """Register every id of :data:`ENV_SPECS` and :data:`GOAL_ENV_SPECS` (idempotent)."""
    for env_id, (entry_point, max_steps) in {**ENV_SPECS, **GOAL_ENV_SPECS}.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps)
