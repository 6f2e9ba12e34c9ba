"""Twist-controlled robosuite Franka Panda environments, their scripted experts and datasets.

``import se3ds_gym`` registers the ids of :data:`ENV_IDS` and :data:`GOAL_ENV_IDS` with
Gymnasium (string entry points: robosuite, and gymnasium-robotics for the goal ids, are
imported by ``gym.make``, not before). Every other name is importable
from here too and loads its module on first access: the env classes and the push wrapper
import robosuite / MuJoCo, the datasets h5py.

======================  ==========================================================
name                    what
======================  ==========================================================
``ENV_IDS``             ``se3ds_gym/BoxOpening-v0``, ``se3ds_gym/Pouring-v0``,
                        ``se3ds_gym/BookShelving-v0``, ``se3ds_gym/PlateMoving-v0``
``GOAL_ENV_IDS``        their goal-conditioned variants, ``se3ds_gym/BoxOpeningGoal-v0``
                        etc. (gymnasium-robotics' ``GoalEnv``; ``goal``, ``goal_tasks``);
                        ``PLAIN_ENV_OF_GOAL`` maps each to its plain id
``TwistPandaEnv``       the framework every task subclasses (``twist_env``)
``BoxOpeningEnv``       hinged lid, success at 60 degrees (``box_opening``)
``PouringEnv``          mug of spheres into a bowl, success at 50 % (``pouring``)
``BookShelvingEnv``     flat book turned upright into a shelf slot (``book_shelving``)
``PlateMovingEnv``      plate from a rack laid flat on a target (``plate_moving``)
``BoxOpeningGoalEnv``   the goal variants' classes (also ``PouringGoalEnv``,
                        ``BookShelvingGoalEnv``, ``PlateMovingGoalEnv``; ``goal_tasks``)
``HandPush``            wrapper: push the hand during an episode (``perturbation``)
``ScriptedExpert``      smooth SE(3) path through a task's keyframes (``experts``)
``collect_demos``       expert demonstrations of an id (``datasets``)
``load_default_demos``  the shipped demos of an id; ``default_dataset_path`` its file
======================  ==========================================================

Every id also runs as a vector env: ``gym.make_vec(id, num_envs=N, vectorization_mode="sync"``
or ``"async")``, sub-env ``i`` seeded with ``seed + i``, autoreset on the next step; close async
envs (each sub-env is a worker process). Rendering is offscreen: headless with EGL, chosen when
``MUJOCO_GL`` is unset and there is no display; set ``MUJOCO_GL=osmesa`` where EGL is missing.

Example: an episode step with a twist ``[v (m/s), omega (rad/s)]``, world frame:

>>> import gymnasium as gym
>>> import se3ds_gym
>>> env = gym.make("se3ds_gym/Pouring-v0")
>>> obs, info = env.reset(seed=0)
>>> obs["eef_pos"].shape, obs["eef_quat"].shape  # m, wxyz; world frame
((3,), (4,))
>>> obs, reward, terminated, truncated, info = env.step([0.02, 0.0, 0.0, 0.0, 0.0, 0.3])
>>> env.unwrapped.dt, info["is_success"], info["action_clipped"]
(0.05, False, False)
>>> env.close()
"""

from __future__ import annotations

import importlib

from se3ds_gym.envs.registration import (
    ENV_IDS,
    ENV_SPECS,
    GOAL_ENV_IDS,
    GOAL_ENV_SPECS,
    PLAIN_ENV_OF_GOAL,
    register_envs,
)

# name -> module that defines it; imported on first access, so that importing this package
# loads neither robosuite / MuJoCo, gymnasium-robotics nor h5py.
_LAZY = {
    "DEFAULT_DATASETS": "se3ds_gym.envs.datasets",
    "DemoCollection": "se3ds_gym.envs.datasets",
    "collect_demos": "se3ds_gym.envs.datasets",
    "default_dataset_path": "se3ds_gym.envs.datasets",
    "load_default_demos": "se3ds_gym.envs.datasets",
    "write_demo_dataset": "se3ds_gym.envs.datasets",
    "Keyframe": "se3ds_gym.envs.experts",
    "ScriptedExpert": "se3ds_gym.envs.experts",
    "SE3Path": "se3ds_gym.envs.experts",
    "TwistPandaEnv": "se3ds_gym.envs.twist_env",
    "UnreachablePoseError": "se3ds_gym.envs.twist_env",
    "BoxOpeningEnv": "se3ds_gym.envs.box_opening",
    "PouringEnv": "se3ds_gym.envs.pouring",
    "BookShelvingEnv": "se3ds_gym.envs.book_shelving",
    "PlateMovingEnv": "se3ds_gym.envs.plate_moving",
    "BoxOpeningGoalEnv": "se3ds_gym.envs.goal_tasks",
    "PouringGoalEnv": "se3ds_gym.envs.goal_tasks",
    "BookShelvingGoalEnv": "se3ds_gym.envs.goal_tasks",
    "PlateMovingGoalEnv": "se3ds_gym.envs.goal_tasks",
    "HandPush": "se3ds_gym.envs.perturbation",
    "PushRecord": "se3ds_gym.envs.perturbation",
    "PUSH_INFO_KEYS": "se3ds_gym.envs.perturbation",
}

__all__ = [
    "DEFAULT_DATASETS",
    "ENV_IDS",
    "ENV_SPECS",
    "GOAL_ENV_IDS",
    "GOAL_ENV_SPECS",
    "PLAIN_ENV_OF_GOAL",
    "PUSH_INFO_KEYS",
    "BookShelvingEnv",
    "BookShelvingGoalEnv",
    "BoxOpeningEnv",
    "BoxOpeningGoalEnv",
    "DemoCollection",
    "HandPush",
    "Keyframe",
    "PlateMovingEnv",
    "PlateMovingGoalEnv",
    "PouringEnv",
    "PouringGoalEnv",
    "PushRecord",
    "SE3Path",
    "ScriptedExpert",
    "TwistPandaEnv",
    "UnreachablePoseError",
    "collect_demos",
    "default_dataset_path",
    "load_default_demos",
    "register_envs",
    "write_demo_dataset",
]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'se3ds_gym.envs' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
