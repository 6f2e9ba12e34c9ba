"""What a comparison runs, checked once: :class:`ComparisonConfig` and :class:`OutputFolder`.

Every value of a comparison is checked here, when the configuration is made (the objects it
holds check their own: :class:`~se3ds_gym.evaluation.ScenarioConfig`,
:class:`~se3ds_gym.evaluation.Filmstrip`, the pushes); planning, running and assembling the
comparison (:mod:`se3ds_gym.evaluation.compare`) trust it. A value out of its range raises
:class:`~se3ds_gym.evaluation.errors.BadValueError`, which names the value as this module
does (``seeds``) and can be renamed by the caller (``se3ds-eval`` says ``--seeds``).

This module loads nothing heavy: the command line makes an :class:`OutputFolder` and takes it
(:func:`claim_output_folder`) before it imports the comparison.
"""

from __future__ import annotations

import numbers
import os
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from se3ds_gym.evaluation._film import Filmstrip
from se3ds_gym.evaluation._lock import hold_output_folder
from se3ds_gym.evaluation._pushes import SimPush, WrenchPush, check_push
from se3ds_gym.evaluation.errors import BadValueError, EvaluationError, UnknownNameError
from se3ds_gym.evaluation.registry import PolicySpec
from se3ds_gym.evaluation.results import MODES
from se3ds_gym.evaluation.scenarios import (
    HELDOUT_SCENARIO,
    NEW_GOAL_SCENARIO,
    ScenarioConfig,
    check_scenarios,
)

if TYPE_CHECKING:
    from se3ds_gym.evaluation._scoring import Tolerances
    from se3ds_gym.evaluation.sources import TaskSource

__all__ = [
    "ComparisonConfig",
    "OutputFolder",
    "check_claimed",
    "check_modes",
    "claim_output_folder",
]

#: Output folders this process holds and checked (real path -> (resume, overwrite)).
_claimed: dict[str, tuple[bool, bool]] = {}
_guard = threading.Lock()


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


@dataclass(frozen=True)
class OutputFolder:
    """Where a comparison stores its units and its report, and how it treats a stored run.

    Attributes
    ----------
    path : Path
        The output folder (created when it is claimed).
    resume : bool
        Keep the units of the run stored there (it must be this run: same configuration,
        thread count and package version) and run only the others, and those whose stored
        files fail verification.
    overwrite : bool
        Replace the run stored there; files se3ds-eval did not write are kept, and the run is
        refused if one is where it writes. A new run (neither flag) needs an empty folder.
    command : str or None
        The command line, recorded with the run and in the folder's lock.
    """

    path: Path
    resume: bool = False
    overwrite: bool = False
    command: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))
        if self.resume and self.overwrite:
            raise EvaluationError(
                "resume (--resume) continues the run stored in the output folder, overwrite "
                "(--overwrite) replaces it: give one, not both"
            )


@contextmanager
def claim_output_folder(output: OutputFolder) -> Iterator[Path]:
    """Hold the output folder's lock during the block, once its content allows the run.

    The lock is taken first, so that the folder cannot change between this check and the
    end of the block (a second se3ds-eval run into it is refused); then the folder is
    checked: empty for a new run, a stored run for ``resume``, nothing se3ds-eval did not
    write where it writes for ``overwrite`` (see
    :meth:`~se3ds_gym.evaluation.UnitStore.check_folder`). The checks that need the plan
    (a resumed run is this run; the units' files) are the plan's
    (:func:`~se3ds_gym.evaluation.compare.plan_comparison`).

    Raises
    ------
    FolderInUseError
        Another run holds the folder.
    EvaluationError
        The folder cannot be written, or its content does not allow the run (the message
        names what is in the way).
    """
    with hold_output_folder(output.path, command=output.command) as path:
        from se3ds_gym.evaluation.unit_store import UnitStore

        UnitStore(path).check_folder(resume=output.resume, overwrite=output.overwrite)
        key = os.path.realpath(path)
        with _guard:
            outer = _claimed.get(key)
            _claimed[key] = (output.resume, output.overwrite)
        try:
            yield path
        finally:
            with _guard:
                if outer is None:
                    del _claimed[key]
                else:
                    _claimed[key] = outer


def check_claimed(output: OutputFolder, step: str) -> None:
    """Raise unless this process holds ``output``, checked for its ``resume`` and
    ``overwrite`` (:func:`claim_output_folder`): a step that relies on the folder's checks.

    Raises
    ------
    EvaluationError
        Not claimed, or claimed for another kind of run.
    """
    with _guard:
        claimed = _claimed.get(os.path.realpath(output.path))
    if claimed != (output.resume, output.overwrite):
        raise EvaluationError(
            f"{step} needs the output folder {output.path} claimed for this run: call it "
            "inside claim_output_folder(config.output) (run_config does)"
        )


def _int_at_least(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise BadValueError(name, f" must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise BadValueError(name, f" must be >= {minimum}, got {value!r}")


@dataclass(frozen=True, eq=False)
class ComparisonConfig:
    """What a comparison fits and evaluates, and where it stores it; checked when made.

    Parameters
    ----------
    sources : sequence of TaskSource
        The tasks (at least one; their names distinct).
    policies : sequence of PolicySpec
        Already checked (:func:`~se3ds_gym.evaluation.check_policies`).
    scenarios : sequence of str
        Names of :data:`~se3ds_gym.evaluation.SCENARIOS` (duplicates removed).
        ``heldout-demo`` needs the ``offline`` mode; ``new-goal`` needs the ``sim`` mode and a
        source whose env has place goals (:func:`~se3ds_gym.evaluation.places_hand`), and
        runs on those sources only.
    seeds : sequence of int
        One fit per seed (>= 0; the estimator's own seed parameter is set to it), evaluated
        with the scenario draws of that seed.
    modes : sequence of {"offline", "sim"}
        ``sim`` runs only for sources with an ``env_id`` (at least one).
    scenario_config : ScenarioConfig, optional
        The scenarios' offsets (default ``ScenarioConfig()``).
    tolerances : Tolerances, optional
        Default ``Tolerances()``.
    sim_demos : int, optional
        In simulation, evaluate only the first ``sim_demos`` demos of each task (>= 1; all
        offline).
    push : SimPush, optional
        How the simulated ``perturbed`` scenario pushes the hand (default ``WrenchPush()``;
        or ``CommandedPush()``).
    cost_sizes : sequence of int
        Total sample counts of the cost-against-data-size sweep (each at least 2 samples per
        demo of the first task): every policy is also fitted on the first task's demos
        resampled to each total (fit time and parameter count only).
    threads : int
        torch / numba / BLAS threads of each unit (>= 1; results depend on it).
    filmstrip : Filmstrip, optional
        Render a filmstrip of one simulated episode of each unit of the first seed, on the
        sources whose env renders (:func:`~se3ds_gym.evaluation.renders`); default: none.
    output : OutputFolder, optional
        Store every finished unit in ``output.path / "units"`` as it completes; default: keep
        the results in memory only.

    Attributes
    ----------
    new_goal_tasks : tuple of str
        The tasks the ``new-goal`` scenario runs on (empty without it).

    Raises
    ------
    BadValueError
        A value out of its range (``seeds``, ``sim_demos``, ``threads``, ``cost_sizes``);
        ``name`` says which.
    UnknownNameError
        An unknown scenario or mode.
    EvaluationError
        Settings that do not go together (the message says what is missing).
    """

    sources: Sequence[TaskSource]
    policies: Sequence[PolicySpec]
    scenarios: Sequence[str]
    seeds: Sequence[int] = (0,)
    modes: Sequence[str] = ("offline",)
    scenario_config: ScenarioConfig = field(default_factory=ScenarioConfig)
    tolerances: Tolerances | None = None
    sim_demos: int | None = None
    push: SimPush = field(default_factory=WrenchPush)
    cost_sizes: Sequence[int] = ()
    threads: int = 1
    filmstrip: Filmstrip | None = None
    output: OutputFolder | None = None
    new_goal_tasks: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        # (Here, not at the top: the command line imports this module before it takes the
        # output folder's lock, and these load scipy and the envs' registry.)
        from se3ds_gym.evaluation._scoring import Tolerances
        from se3ds_gym.evaluation.sources import places_hand

        def put(name, value):
            object.__setattr__(self, name, value)

        sources, policies = tuple(self.sources), tuple(self.policies)
        if not sources:
            raise EvaluationError("no task to evaluate")
        names = [s.name for s in sources]
        if len(set(names)) != len(names):
            raise EvaluationError(f"two data sources have the same task name: {names}")
        scenarios, modes = check_scenarios(self.scenarios), check_modes(self.modes)
        if HELDOUT_SCENARIO in scenarios and "offline" not in modes:
            raise EvaluationError(
                f"the {HELDOUT_SCENARIO!r} scenario runs offline only; add the 'offline' mode"
            )
        if "sim" in modes and not any(s.env_id for s in sources):
            raise EvaluationError(
                "mode 'sim' needs --env: a task with an env id (RoboTasks9 tasks are evaluated "
                "offline only)"
            )
        new_goal_tasks = ()
        if NEW_GOAL_SCENARIO in scenarios:
            if "sim" not in modes:
                raise EvaluationError(
                    f"the {NEW_GOAL_SCENARIO!r} scenario runs in simulation only; add the 'sim' "
                    "mode"
                )
            new_goal_tasks = tuple(s.name for s in sources if s.env_id and places_hand(s.env_id))
            if not new_goal_tasks:
                raise EvaluationError(
                    f"the {NEW_GOAL_SCENARIO!r} scenario needs an env whose goals say where the "
                    "hand ends (se3ds_gym/BookShelvingGoal-v0, se3ds_gym/PlateMovingGoal-v0); "
                    "none of the envs given is one"
                )
        seeds = tuple(self.seeds)
        if not seeds:
            raise BadValueError("seeds", ": expected one or more integers >= 0, got none")
        seeds = tuple(int(s) for s in seeds)
        bad = [s for s in seeds if s < 0]
        if bad:
            raise BadValueError("seeds", f": expected integers >= 0, got {bad}")
        if self.sim_demos is not None and (
            isinstance(self.sim_demos, bool)
            or not isinstance(self.sim_demos, numbers.Integral)
            or self.sim_demos < 1
        ):
            raise BadValueError("sim_demos", f": expected an integer >= 1, got {self.sim_demos}")
        _int_at_least("threads", self.threads, 1)
        cost_sizes = tuple(int(n) for n in self.cost_sizes)
        minimum = 2 * len(sources[0].demos)
        bad = [n for n in cost_sizes if n < minimum]
        if bad:
            raise BadValueError(
                "cost_sizes",
                f": expected total sample counts >= {minimum} (2 samples for each of the "
                f"{len(sources[0].demos)} demos of the first task, {sources[0].name!r}), "
                f"got {bad}",
            )
        if not isinstance(self.scenario_config, ScenarioConfig):
            raise TypeError(
                f"scenario_config: expected a ScenarioConfig, got {type(self.scenario_config)}"
            )
        tolerances = Tolerances() if self.tolerances is None else self.tolerances
        if not isinstance(tolerances, Tolerances):
            raise TypeError(f"tolerances: expected Tolerances, got {type(tolerances)}")
        if self.filmstrip is not None and not isinstance(self.filmstrip, Filmstrip):
            raise TypeError(f"filmstrip: expected a Filmstrip or None, got {type(self.filmstrip)}")
        if self.output is not None and not isinstance(self.output, OutputFolder):
            raise TypeError(f"output: expected an OutputFolder or None, got {type(self.output)}")
        for name, value in (
            ("sources", sources),
            ("policies", policies),
            ("scenarios", scenarios),
            ("modes", modes),
            ("seeds", seeds),
            ("tolerances", tolerances),
            ("push", check_push(self.push)),
            ("cost_sizes", cost_sizes),
            ("new_goal_tasks", new_goal_tasks),
        ):
            put(name, value)
