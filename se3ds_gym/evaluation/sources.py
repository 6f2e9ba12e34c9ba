"""Where a comparison's tasks come from: RoboTasks9 folders (offline only) and registered
se3ds-gym envs with their shipped demos or a given HDF5 file (offline and in simulation).

The ``*_sources`` helpers check the names, folders and env ids they are given; the env-id
helpers say which ids the comparison can simulate (:func:`registered_env_ids`), which of them
have goals that say where the hand ends (:func:`places_hand`, the ``new-goal`` scenario) and
which render images (:func:`renders`, the filmstrips). :mod:`se3ds_gym.evaluation.compare`
re-exports them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation.errors import EvaluationError, UnknownNameError

__all__ = [
    "TaskSource",
    "check_env_ids",
    "env_sources",
    "places_hand",
    "registered_env_ids",
    "renders",
    "robotasks9_sources",
]


@dataclass(frozen=True, eq=False)
class TaskSource:
    """The demos of one task, and the env that simulates it (if any).

    Attributes
    ----------
    name : str
        Task name in the results.
    demos : list of Demonstration
    env_id : str or None
        Gymnasium id for the ``sim`` mode.
    origin : str
        Where the demos came from (folder or file), for the report.
    """

    name: str
    demos: list[Demonstration] = field(repr=False)
    env_id: str | None = None
    origin: str = ""


def robotasks9_sources(
    folder, tasks: Sequence[str] | None = None, *, sample_rate_hz: float = 100.0
) -> list[TaskSource]:
    """Tasks of a RoboTasks9 folder (all ``<task>.npy`` found, or the chosen subset).

    Raises
    ------
    EvaluationError
        Missing folder, a file instead of a folder, a folder without task files.
    UnknownNameError
        A chosen task that is not in the folder (the message lists those that are).
    """
    from se3ds_gym.robotasks9 import load_robotasks9, robotasks9_tasks

    folder = Path(folder)
    if folder.is_file():
        raise EvaluationError(
            f"RoboTasks9 path {folder} is a file; give the folder that holds the <task>.npy "
            f"files (e.g. {folder.parent}) and choose tasks with --tasks"
        )
    if not folder.is_dir():
        raise EvaluationError(f"RoboTasks9 folder not found: {folder}")
    found = robotasks9_tasks(folder)
    if not found:
        raise EvaluationError(f"RoboTasks9 folder {folder} holds no <task>.npy files")
    chosen = list(found) if not tasks else list(dict.fromkeys(tasks))
    bad = [t for t in chosen if t not in found]
    if bad:
        raise UnknownNameError(
            f"task(s) {', '.join(map(repr, bad))} not in {folder}; tasks there: {', '.join(found)}"
        )
    return [
        TaskSource(
            t,
            load_robotasks9(folder, t, sample_rate_hz=sample_rate_hz),
            None,
            str(folder / f"{t}.npy"),
        )
        for t in chosen
    ]


def _goal_env_ids() -> dict[str, str]:
    """The package's goal ids, each with its plain id (empty without ``se3ds_gym.envs``)."""
    try:
        from se3ds_gym.envs.registration import PLAIN_ENV_OF_GOAL
    except ImportError:
        return {}
    return PLAIN_ENV_OF_GOAL


def _env_class(env_id: str):
    """The class a registered id makes (None for a factory function)."""
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    entry = gym.spec(env_id).entry_point
    creator = load_env_creator(entry) if isinstance(entry, str) else entry
    return creator if isinstance(creator, type) else None


def places_hand(env_id: str) -> bool:
    """Whether the env's goals say where the hand ends (a goal env with ``place_goal``: its
    ``goal_eef_pose`` maps a desired goal to the hand's goal pose; the ``new-goal``
    scenario)."""
    return bool(getattr(_env_class(env_id), "place_goal", False))


def renders(env_id: str) -> bool:
    """Whether the env renders offscreen images (``rgb_array`` in its render modes)."""
    try:
        metadata = getattr(_env_class(env_id), "metadata", None)
    except ImportError:
        return False
    return isinstance(metadata, dict) and "rgb_array" in metadata.get("render_modes", ())


def registered_env_ids() -> list[str]:
    """The se3ds-gym env ids the comparison can simulate (after importing ``se3ds_gym.envs``).

    The goal-conditioned variants (``se3ds_gym/*Goal-v0``) are listed when their goals say
    where the hand ends (BookShelvingGoal, PlateMovingGoal: the ``new-goal`` scenario); the
    others are left out: their plain ids run the same scenes.
    """
    import gymnasium as gym

    try:
        import se3ds_gym.envs  # noqa: F401  (registers the envs)
    except ImportError:
        pass
    goal = _goal_env_ids()
    ours = sorted(k for k in list(gym.registry) if k.startswith("se3ds_gym/"))
    # (Loading a goal id's class imports gymnasium_robotics, which registers its own ids.)
    return [k for k in ours if k not in goal or _place_goal_id(k)]


def _place_goal_id(env_id: str) -> bool:
    try:
        return places_hand(env_id)
    except ImportError:
        return False


def check_env_ids(env_ids: Sequence[str]) -> list[str]:
    """Check every id is registered and simulable (the message lists the ids that are).

    A goal id is simulable when its goals say where the hand ends (:func:`places_hand`): the
    paper's scenarios run it at its plain goal, ``new-goal`` at the goals it draws.
    """
    import gymnasium as gym

    goal = _goal_env_ids()
    bad_goal = [e for e in env_ids if e in goal and not _place_goal_id(e)]
    if bad_goal:
        raise UnknownNameError(
            f"env id(s) {', '.join(map(repr, bad_goal))} are goal-conditioned variants whose "
            "goals do not say where the hand ends, which the comparison does not run; use the "
            f"plain id(s) {', '.join(repr(goal[e]) for e in bad_goal)}"
        )
    bad = [e for e in env_ids if e not in gym.registry]
    if bad:
        registered = registered_env_ids()
        raise UnknownNameError(
            f"env id(s) {', '.join(map(repr, bad))} not registered; registered se3ds-gym "
            f"envs: {', '.join(registered) or 'none (se3ds_gym.envs is not available)'}"
        )
    return list(dict.fromkeys(env_ids))


def _env_task_name(env_id: str) -> str:
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def env_sources(env_ids: Sequence[str], datasets: Sequence | None = None) -> list[TaskSource]:
    """Tasks simulated by registered envs, with the shipped demos or given HDF5 files.

    A goal id's shipped demos are its plain id's (the same scene and expert).

    Parameters
    ----------
    env_ids : sequence of str
    datasets : sequence of (str, Path or None), optional
        One entry per env id: an HDF5 demo file to use instead of the shipped dataset.
    """
    from se3ds_gym.hdf5_io import load_demos_hdf5

    env_ids = check_env_ids(env_ids)
    datasets = [None] * len(env_ids) if not datasets else list(datasets)
    if len(datasets) != len(env_ids):
        raise EvaluationError(
            f"give one dataset per env: {len(env_ids)} env(s), {len(datasets)} dataset(s)"
        )
    out = []
    for env_id, ds in zip(env_ids, datasets, strict=True):
        if ds is None:
            from se3ds_gym.envs import default_dataset_path, load_default_demos

            plain = _goal_env_ids().get(env_id, env_id)
            path = default_dataset_path(plain)
            demos = load_default_demos(plain)
        else:
            path = Path(ds)
            if not path.is_file():
                raise EvaluationError(f"demo dataset not found: {path}")
            demos = load_demos_hdf5(path)
        if not demos:
            raise EvaluationError(f"{path}: no demonstrations")
        out.append(TaskSource(_env_task_name(env_id), list(demos), env_id, str(path)))
    return out
