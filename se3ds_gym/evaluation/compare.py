"""The comparison: fit every policy on the same demos of every task and evaluate them all.

Sources of tasks are RoboTasks9 folders (offline only) and registered se3-gym envs with their
shipped demos or a given HDF5 file (offline and in simulation). Everything that can be checked
(names, folders, env ids, output folder, policy classes) is checked by the ``check_*`` and
``*_sources`` helpers before any fit starts. :func:`run_comparison` plans the run as independent
units (:mod:`se3ds_gym.evaluation.units`), has an executor run them
(:mod:`se3ds_gym.evaluation.executors`) and stores each as it finishes
(:mod:`se3ds_gym.evaluation.unit_store`).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation._files import StoredFileError
from se3ds_gym.evaluation._film import Filmstrip
from se3ds_gym.evaluation._interrupts import watch_interrupts
from se3ds_gym.evaluation._lock import hold_output_folder
from se3ds_gym.evaluation._pushes import SimPush, WrenchPush, check_push
from se3ds_gym.evaluation._scoring import Tolerances
from se3ds_gym.evaluation.errors import EvaluationError, UnknownNameError
from se3ds_gym.evaluation.executors import Executor, SerialExecutor, Shared
from se3ds_gym.evaluation.progress import UnitProgress
from se3ds_gym.evaluation.registry import PolicySpec
from se3ds_gym.evaluation.results import MODES, Comparison
from se3ds_gym.evaluation.scenarios import (
    HELDOUT_SCENARIO,
    NEW_GOAL_SCENARIO,
    ScenarioConfig,
    check_scenarios,
)
from se3ds_gym.evaluation.unit_store import UnitStore, assemble_comparison, stored_units
from se3ds_gym.evaluation.units import (
    EvalSettings,
    Unit,
    UnitFailure,
    plan_units,
    run_unit,
)

__all__ = [
    "TaskSource",
    "check_env_ids",
    "check_modes",
    "check_output_dir",
    "env_sources",
    "places_hand",
    "registered_env_ids",
    "renders",
    "robotasks9_sources",
    "run_comparison",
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


def check_modes(modes: Sequence[str]) -> tuple[str, ...]:
    """Validate mode names (duplicates removed)."""
    modes = tuple(dict.fromkeys(modes))
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        raise UnknownNameError(
            f"unknown mode(s) {', '.join(map(repr, bad)) or '(none given)'}; valid modes: "
            f"{', '.join(MODES)}"
        )
    return modes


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


def check_output_dir(path) -> Path:
    """Create ``path`` if needed and check that a file can be written in it."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise EvaluationError(f"output folder {path} cannot be written ({exc})") from None
    return path


def _config(
    sources,
    policies,
    scenarios,
    seeds,
    modes,
    config,
    tolerances,
    sim_demos,
    push,
    cost_sizes,
    threads,
    new_goal,
    film,
) -> dict:
    return {
        "sources": [
            {"task": s.name, "env_id": s.env_id, "origin": s.origin, "n_demos": len(s.demos)}
            for s in sources
        ],
        "policies": [
            {"name": p.name, "target": p.target, "params": dict(p.params)} for p in policies
        ],
        "scenarios": list(scenarios),
        "seeds": list(seeds),
        "modes": list(modes),
        "scenario_config": vars(config or ScenarioConfig()),
        "tolerances": vars(tolerances or Tolerances()),
        "sim_demos": sim_demos,
        "push": None if "sim" not in modes else push.describe(),
        "cost_sizes": [int(n) for n in cost_sizes],
        "threads": int(threads),
        "new_goal": new_goal,
        "filmstrip": film,
    }


def _stderr(message: str) -> None:
    print(f"se3ds-eval: {message}", file=sys.stderr, flush=True)


def _failure_of(unit: Unit, out) -> UnitFailure | None:
    if isinstance(out, UnitFailure):
        return out
    if isinstance(out, BaseException):
        return UnitFailure(unit.key, f"{type(out).__name__}: {out}", "")
    return None


def run_comparison(
    sources: Sequence[TaskSource],
    policies: Sequence[PolicySpec],
    *,
    scenarios: Sequence[str],
    seeds: Sequence[int] = (0,),
    modes: Sequence[str] = ("offline",),
    config: ScenarioConfig | None = None,
    tolerances: Tolerances | None = None,
    sim_demos: int | None = None,
    push: SimPush | None = None,
    cost_sizes: Sequence[int] = (),
    progress: bool = False,
    executor: Executor | None = None,
    threads: int = 1,
    out_dir=None,
    resume: bool = False,
    command: str | None = None,
    overwrite: bool = False,
    log: Callable[[str], None] | None = None,
    filmstrip: Filmstrip | None = None,
) -> Comparison:
    """Fit each policy on each task's demos and evaluate it in each mode and scenario.

    The work is a set of independent units (:mod:`se3ds_gym.evaluation.units`), one per task,
    policy and seed, plus one per cost size and policy; ``executor`` runs them. The results
    do not depend on the executor, nor on the order in which the units finish.

    Parameters
    ----------
    sources : sequence of TaskSource
    policies : sequence of PolicySpec
        Already checked (:func:`se3ds_gym.evaluation.check_policies`).
    scenarios : sequence of str
        ``new-goal`` needs the ``sim`` mode and a source whose env has place goals
        (:func:`places_hand`); it runs on those sources only.
    seeds : sequence of int
        One fit per seed (the estimator's own seed parameter is set to it), evaluated with the
        scenario draws of that seed.
    modes : sequence of {"offline", "sim"}
        ``sim`` runs only for sources with an ``env_id``.
    config : ScenarioConfig, optional
    tolerances : Tolerances, optional
    sim_demos : int, optional
        In simulation, evaluate only the first ``sim_demos`` demos of each task (all offline).
    push : SimPush, optional
        How the simulated ``perturbed`` scenario pushes the hand (default ``WrenchPush()``;
        or ``CommandedPush()``).
    cost_sizes : sequence of int
        Total sample counts of the cost-against-data-size sweep: every policy is also fitted
        on the first task's demos resampled to each total (fit time and parameter count only).
    progress : bool
        Show the units' progress on stderr (:class:`UnitProgress`).
    executor : Executor, optional
        Where the units run (default: :class:`SerialExecutor`, in this process).
    threads : int
        torch / numba / BLAS threads of each unit.
    out_dir : str or Path, optional
        Store every finished unit in ``out_dir / "units"`` as it completes
        (:class:`UnitStore`); the comparison is then read back from there, every unit
        verified. The folder is locked while the run uses it, and must be empty unless
        ``resume`` or ``overwrite``.
    resume : bool
        With ``out_dir``: keep the units already stored there (the stored run must have the
        same configuration, thread count and package version) and run only the others, and
        those whose stored files fail verification (``log`` says which).
    command : str, optional
        The command line, recorded with the run.
    overwrite : bool
        With ``out_dir``: replace the run stored there; files se3ds-eval did not write are
        kept, and the run is refused if one is where it writes.
    log : callable, optional
        ``log(message)`` for what the run does that the results do not show (a stored unit
        run again); default: a line on stderr.
    filmstrip : Filmstrip, optional
        Render a filmstrip of one simulated episode of each unit of the first seed, on the
        sources whose env renders (:func:`renders`); default: none.

    Returns
    -------
    Comparison
        ``failures`` lists the units that raised, or whose stored files could not be used
        (the others are complete); ``runs`` the wall time of every run of ``out_dir``.

    Raises
    ------
    EvaluationError
        Bad settings; ``out_dir`` in use by another run, not free for a new run, or not the
        stored run; a file that cannot be written.
    KeyboardInterrupt
        Interrupted; the units finished so far are stored.
    """
    scenarios = check_scenarios(scenarios)
    modes = check_modes(modes)
    if HELDOUT_SCENARIO in scenarios and "offline" not in modes:
        raise EvaluationError(
            f"the {HELDOUT_SCENARIO!r} scenario runs offline only; add the 'offline' mode"
        )
    if not sources:
        raise EvaluationError("no task to evaluate")
    if "sim" in modes and not any(s.env_id for s in sources):
        raise EvaluationError("mode 'sim' needs at least one env task (--env)")
    if sim_demos is not None and sim_demos < 1:
        raise EvaluationError(f"sim_demos must be >= 1, got {sim_demos}")
    push = WrenchPush() if push is None else check_push(push)
    seeds = [int(s) for s in seeds]
    if not seeds or any(s < 0 for s in seeds):
        raise EvaluationError(f"seeds must be non-empty integers >= 0, got {seeds}")
    new_goal_tasks: list[str] = []
    goal_policies: list[str] = []
    if NEW_GOAL_SCENARIO in scenarios:
        if "sim" not in modes:
            raise EvaluationError(
                f"the {NEW_GOAL_SCENARIO!r} scenario runs in simulation only; add the 'sim' mode"
            )
        new_goal_tasks = [s.name for s in sources if s.env_id and places_hand(s.env_id)]
        if not new_goal_tasks:
            raise EvaluationError(
                f"the {NEW_GOAL_SCENARIO!r} scenario needs an env whose goals say where the "
                "hand ends (se3ds_gym/BookShelvingGoal-v0, se3ds_gym/PlateMovingGoal-v0); none "
                "of the envs given is one"
            )
        goal_policies = [p.name for p in policies if hasattr(p.load_class(), "with_attractor")]
    film_tasks: list[str] = []
    if filmstrip is not None and "sim" in modes:
        film_tasks = [s.name for s in sources if s.env_id and renders(s.env_id)]
    if (resume or overwrite) and out_dir is None:
        raise EvaluationError("resume and overwrite need the output folder of the run (out_dir)")
    if resume and overwrite:
        raise EvaluationError("resume continues the stored run, overwrite replaces it: not both")
    log = _stderr if log is None else log
    settings = EvalSettings(
        scenarios=scenarios,
        modes=modes,
        config=config or ScenarioConfig(),
        tolerances=tolerances or Tolerances(),
        sim_demos=sim_demos,
        push=push,
        threads=threads,
        new_goal_tasks=frozenset(new_goal_tasks),
        goal_policies=frozenset(goal_policies),
        film=filmstrip if film_tasks else None,
        film_tasks=frozenset(film_tasks),
        film_seed=seeds[0],
    )
    units = plan_units(sources, policies, seeds=seeds, settings=settings, cost_sizes=cost_sizes)
    run_config = _config(
        sources,
        policies,
        scenarios,
        seeds,
        modes,
        config,
        tolerances,
        sim_demos,
        push,
        cost_sizes,
        threads,
        (
            {"tasks": new_goal_tasks, "policies": goal_policies}
            if NEW_GOAL_SCENARIO in scenarios
            else None
        ),
        {**filmstrip.describe(), "tasks": film_tasks} if film_tasks else None,
    )
    demos = {s.name: list(s.demos) for s in sources}
    with ExitStack() as stack:
        store = None
        if out_dir is not None:
            stack.enter_context(hold_output_folder(out_dir, command=command))
            store = UnitStore(out_dir)
            store.start(
                config=run_config,
                keys=[u.key for u in units],
                demos=demos,
                command=command,
                resume=resume,
                overwrite=overwrite,
            )
        return _execute(units, demos, run_config, store, executor, progress, log)


def _usable(store: UnitStore, unit: Unit, log) -> bool:
    """Whether the stored unit passes every check (if not, says it runs again)."""
    if not store.is_stored(unit.key):
        return False
    try:
        store.load(unit.key)
    except StoredFileError as exc:
        log(f"stored unit {unit.key} is not used ({exc}); running it again")
        return False
    return True


def _execute(units, demos, run_config, store, executor, progress, log) -> Comparison:
    t0 = time.perf_counter()
    todo = [u for u in units if store is None or not _usable(store, u, log)]
    # The most expensive units first, so that none of them starts last (results keep the
    # plan's order whatever the order of completion).
    todo.sort(key=lambda u: -u.spec.cost)
    shared = {name: Shared(d) for name, d in demos.items()}
    jobs = [(u, shared[u.key.task]) for u in todo]
    executor = SerialExecutor() if executor is None else executor
    bar = UnitProgress(len(units), done=len(units) - len(todo), enabled=progress)
    results: dict = {}
    failures: dict = {}
    finished = (
        executor.run(
            run_unit,
            jobs,
            on_change=lambda: bar.running([str(todo[j].key) for j in executor.running()]),
        )
        if jobs
        else iter(())  # everything stored: no worker, no cluster to start
    )
    n_run, complete = 0, False
    try:
        with watch_interrupts() as interrupted:
            for i, out in finished:
                if interrupted():
                    # A Ctrl-C this process received did not stop the executor (the code it landed
                    # in dropped it): store nothing more, a unit that ended with it may have failed
                    # because of it.
                    raise KeyboardInterrupt("interrupted")
                unit = todo[i]
                failure = _failure_of(unit, out)
                if failure is not None:
                    failures[unit.key] = failure
                    if store is not None:
                        store.save_failure(failure)
                else:
                    results[unit.key] = out
                    if store is not None:
                        store.save(out)
                n_run += 1
                bar.finished(str(unit.key), failed=failure is not None)
        complete = True
    finally:
        close = getattr(finished, "close", None)
        if close is not None:
            close()  # stops the workers now, not when the generator is collected
        bar.close()
        if store is not None:
            try:
                store.finish_run(
                    wall_s=time.perf_counter() - t0, units_run=n_run, interrupted=not complete
                )
            except EvaluationError:
                if complete:
                    raise
    if store is None:
        done = [results[u.key] for u in units if u.key in results]
        return assemble_comparison(
            done,
            demos=demos,
            config=run_config,
            failures=[failures[u.key] for u in units if u.key in failures],
        )
    done, stored_failures = stored_units(store)
    return assemble_comparison(
        done, demos=demos, config=run_config, failures=stored_failures, runs=store.runs()
    )
