"""The comparison: fit every policy on the same demos of every task and evaluate them all.

Sources of tasks are RoboTasks9 folders (offline only) and registered se3ds-gym envs with their
shipped demos or a given HDF5 file (offline and in simulation): :mod:`se3ds_gym.evaluation.sources`
(re-exported here), whose ``*_sources`` helpers check the names, folders and env ids they are
given. A :class:`~se3ds_gym.evaluation.ComparisonConfig`
checks every other value once, when it is made. Then the comparison runs in three steps, which
:func:`run_config` (and :func:`run_comparison`, its keyword form) chains while it holds the
output folder:

1. :func:`plan_comparison`: the independent units (:mod:`se3ds_gym.evaluation.units`) and what
   is stored with them; no fit, no file written (the plan is checked against the folder).
2. :func:`execute_plan`: an executor (:mod:`se3ds_gym.evaluation.executors`) runs the units not
   stored yet, each stored as it finishes (:mod:`se3ds_gym.evaluation.unit_store`).
3. :func:`assemble`: the :class:`Comparison`, read back from the store (verified).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation._files import StoredFileError
from se3ds_gym.evaluation._film import Filmstrip
from se3ds_gym.evaluation._interrupts import watch_interrupts
from se3ds_gym.evaluation._pushes import SimPush, WrenchPush
from se3ds_gym.evaluation._scoring import Tolerances
from se3ds_gym.evaluation.config import (
    ComparisonConfig,
    OutputFolder,
    check_claimed,
    claim_output_folder,
)
from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.evaluation.executors import Executor, SerialExecutor, Shared
from se3ds_gym.evaluation.progress import UnitProgress
from se3ds_gym.evaluation.registry import PolicySpec
from se3ds_gym.evaluation.results import Comparison
from se3ds_gym.evaluation.scenarios import NEW_GOAL_SCENARIO, ScenarioConfig
from se3ds_gym.evaluation.sources import (
    TaskSource,
    check_env_ids,
    env_sources,
    places_hand,
    registered_env_ids,
    renders,
    robotasks9_sources,
)
from se3ds_gym.evaluation.unit_store import (
    UnitStore,
    assemble_comparison,
    run_manifest,
    stored_units,
)
from se3ds_gym.evaluation.units import (
    EvalSettings,
    Unit,
    UnitFailure,
    UnitKey,
    plan_units,
    run_unit,
)

__all__ = [
    "ComparisonPlan",
    "Execution",
    "TaskSource",
    "assemble",
    "check_env_ids",
    "check_output_dir",
    "env_sources",
    "execute_plan",
    "places_hand",
    "plan_comparison",
    "registered_env_ids",
    "renders",
    "robotasks9_sources",
    "run_comparison",
    "run_config",
]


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


def _stderr(message: str) -> None:
    print(f"se3ds-eval: {message}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- plan
@dataclass(frozen=True, eq=False)
class ComparisonPlan:
    """A comparison's units and what is stored with them, made from a checked configuration.

    Attributes
    ----------
    config : ComparisonConfig
    settings : EvalSettings
        What every unit shares.
    units : tuple of Unit
        Every unit, in the order of the results.
    record : dict
        The run's configuration as it is stored (``Comparison.config``, the manifest's
        ``config``; JSON types).
    demos : dict
        The demos every policy is fitted on, by task.
    store : UnitStore or None
        The store in ``config.output``, checked against this plan (None without an output
        folder).
    manifest : dict or None
        What the store records of this plan (:func:`~se3ds_gym.evaluation.unit_store.run_manifest`).
    """

    config: ComparisonConfig
    settings: EvalSettings
    units: tuple[Unit, ...]
    record: dict
    demos: dict[str, list[Demonstration]]
    store: UnitStore | None = None
    manifest: dict | None = None

    @property
    def keys(self) -> list[UnitKey]:
        """The units' keys, in result order."""
        return [u.key for u in self.units]


def _record(
    config: ComparisonConfig, goal_policies: tuple[str, ...], film_tasks: tuple[str, ...]
) -> dict:
    return {
        "sources": [
            {"task": s.name, "env_id": s.env_id, "origin": s.origin, "n_demos": len(s.demos)}
            for s in config.sources
        ],
        "policies": [
            {"name": p.name, "target": p.target, "params": dict(p.params)} for p in config.policies
        ],
        "scenarios": list(config.scenarios),
        "seeds": list(config.seeds),
        "modes": list(config.modes),
        "scenario_config": vars(config.scenario_config),
        "tolerances": vars(config.tolerances),
        "sim_demos": config.sim_demos,
        "push": None if "sim" not in config.modes else config.push.describe(),
        "cost_sizes": list(config.cost_sizes),
        "threads": config.threads,
        "new_goal": (
            {"tasks": list(config.new_goal_tasks), "policies": list(goal_policies)}
            if NEW_GOAL_SCENARIO in config.scenarios
            else None
        ),
        "filmstrip": (
            {**config.filmstrip.describe(), "tasks": list(film_tasks)} if film_tasks else None
        ),
    }


def plan_comparison(config: ComparisonConfig) -> ComparisonPlan:
    """The units of a comparison, and what is stored with them; no fit, no file written.

    With ``config.output``, the folder must be claimed for it
    (:func:`~se3ds_gym.evaluation.config.claim_output_folder`); the plan is then checked
    against it (read only): the units' files are free (``overwrite``), the stored run is
    this one and its demos pass verification (``resume``).

    Raises
    ------
    EvaluationError
        Task or policy names that collide in the units' file names; the output folder not
        claimed, its stored run another one, or files se3ds-eval did not write where the
        units go.
    """
    goal_policies: tuple[str, ...] = ()
    if config.new_goal_tasks:
        goal_policies = tuple(
            p.name for p in config.policies if hasattr(p.load_class(), "with_attractor")
        )
    film_tasks: tuple[str, ...] = ()
    if config.filmstrip is not None and "sim" in config.modes:
        film_tasks = tuple(s.name for s in config.sources if s.env_id and renders(s.env_id))
    settings = EvalSettings(
        scenarios=config.scenarios,
        modes=config.modes,
        config=config.scenario_config,
        tolerances=config.tolerances,
        sim_demos=config.sim_demos,
        push=config.push,
        threads=config.threads,
        new_goal_tasks=frozenset(config.new_goal_tasks),
        goal_policies=frozenset(goal_policies),
        film=config.filmstrip if film_tasks else None,
        film_tasks=frozenset(film_tasks),
        film_seed=config.seeds[0],
    )
    units = plan_units(
        config.sources,
        config.policies,
        seeds=config.seeds,
        settings=settings,
        cost_sizes=config.cost_sizes,
    )
    record = _record(config, goal_policies, film_tasks)
    demos = {s.name: list(s.demos) for s in config.sources}
    store = manifest = None
    if config.output is not None:
        out = config.output
        check_claimed(out, "plan_comparison")
        store = UnitStore(out.path)
        manifest = run_manifest(
            config=record, keys=[u.key for u in units], demos=demos, command=out.command
        )
        store.check_plan(manifest, resume=out.resume, overwrite=out.overwrite)
    return ComparisonPlan(config, settings, tuple(units), record, demos, store, manifest)


# ---------------------------------------------------------------------------- execute
@dataclass(frozen=True, eq=False)
class Execution:
    """What running a plan's units produced (those stored before are in the store only).

    Attributes
    ----------
    results : dict of UnitKey to UnitResult
        The units this run finished.
    failures : dict of UnitKey to UnitFailure
        The units this run ran that raised (or whose worker died).
    units_run : int
    """

    results: dict
    failures: dict
    units_run: int


def _failure_of(unit: Unit, out) -> UnitFailure | None:
    if isinstance(out, UnitFailure):
        return out
    if isinstance(out, BaseException):
        return UnitFailure(unit.key, f"{type(out).__name__}: {out}", "")
    return None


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


def execute_plan(
    plan: ComparisonPlan,
    *,
    executor: Executor | None = None,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> Execution:
    """Run the plan's units (with a store: record the run, then each unit as it finishes).

    With ``plan.store`` the folder must still be claimed (the plan's checks stand); the units
    stored there that pass verification are not run again (``log`` says which are).

    Parameters
    ----------
    plan : ComparisonPlan
    executor : Executor, optional
        Where the units run (default: :class:`SerialExecutor`, in this process). The results
        do not depend on it, nor on the order in which the units finish.
    progress : bool
        Show the units' progress on stderr (:class:`UnitProgress`).
    log : callable, optional
        ``log(message)`` for what the run does that the results do not show (a stored unit
        run again); default: a line on stderr.

    Raises
    ------
    EvaluationError
        The output folder no longer claimed; a file that cannot be written.
    KeyboardInterrupt
        Interrupted (also SIGTERM and SIGHUP under ``se3ds-eval``); the units finished so
        far are stored.
    """
    log = _stderr if log is None else log
    store, output = plan.store, plan.config.output
    if store is not None:
        check_claimed(output, "execute_plan")
        store.start(
            plan.manifest,
            demos=plan.demos,
            command=output.command,
            resume=output.resume,
            overwrite=output.overwrite,
        )
    t0 = time.perf_counter()
    units = plan.units
    todo = [u for u in units if store is None or not _usable(store, u, log)]
    # The most expensive units first, so that none of them starts last (results keep the
    # plan's order whatever the order of completion).
    todo.sort(key=lambda u: -u.spec.cost)
    shared = {name: Shared(d) for name, d in plan.demos.items()}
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
    return Execution(results, failures, n_run)


# ---------------------------------------------------------------------------- assemble
def assemble(plan: ComparisonPlan, execution: Execution) -> Comparison:
    """The comparison of an executed plan, in the plan's order.

    With a store, every unit is read back from it, verified (those stored by earlier runs
    too); ``failures`` lists the units that are not stored or fail verification, ``runs``
    the wall time of every run of the folder. Without one, the execution's results.
    """
    store = plan.store
    if store is None:
        keys = plan.keys
        return assemble_comparison(
            [execution.results[k] for k in keys if k in execution.results],
            demos=plan.demos,
            config=plan.record,
            failures=[execution.failures[k] for k in keys if k in execution.failures],
        )
    done, stored_failures = stored_units(store)
    return assemble_comparison(
        done, demos=plan.demos, config=plan.record, failures=stored_failures, runs=store.runs()
    )


# ---------------------------------------------------------------------------- all three
def run_config(
    config: ComparisonConfig,
    *,
    executor: Executor | None = None,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> Comparison:
    """Plan, execute and assemble a comparison; with ``config.output``, hold its folder all
    along (:func:`~se3ds_gym.evaluation.config.claim_output_folder`, from before the folder is
    checked until the comparison is read back).

    See :func:`execute_plan` for ``executor``, ``progress`` and ``log``, and
    :func:`run_comparison` for what is returned and raised.
    """
    with ExitStack() as stack:
        if config.output is not None:
            stack.enter_context(claim_output_folder(config.output))
        plan = plan_comparison(config)
        return assemble(plan, execute_plan(plan, executor=executor, progress=progress, log=log))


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
    do not depend on the executor, nor on the order in which the units finish. This is
    :func:`run_config` of the :class:`~se3ds_gym.evaluation.ComparisonConfig` of these
    arguments (which checks them; see it for ``sources`` to ``filmstrip``: ``config`` is its
    ``scenario_config``, and ``out_dir``, ``resume``, ``overwrite`` and ``command`` its
    ``output``).

    Parameters
    ----------
    out_dir : str or Path, optional
        Store every finished unit in ``out_dir / "units"`` as it completes
        (:class:`UnitStore`); the comparison is then read back from there, every unit
        verified. The folder is locked while the run uses it, and must be empty unless
        ``resume`` or ``overwrite`` (:class:`~se3ds_gym.evaluation.OutputFolder`).
    progress, executor, log
        See :func:`execute_plan`.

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
    if (resume or overwrite) and out_dir is None:
        raise EvaluationError("resume and overwrite need the output folder of the run (out_dir)")
    checked = ComparisonConfig(
        sources,
        policies,
        scenarios,
        seeds=seeds,
        modes=modes,
        scenario_config=ScenarioConfig() if config is None else config,
        tolerances=tolerances,
        sim_demos=sim_demos,
        push=WrenchPush() if push is None else push,
        cost_sizes=cost_sizes,
        threads=threads,
        filmstrip=filmstrip,
        output=(
            None
            if out_dir is None
            else OutputFolder(out_dir, resume=resume, overwrite=overwrite, command=command)
        ),
    )
    return run_config(checked, executor=executor, progress=progress, log=log)
