"""The evaluation's independent units of work, and how one unit runs.

An evaluation unit is one policy on one task with one seed: fit the policy on the task's
demos, then reproduce every demo in every scenario and mode with that fit. A sweep unit (cost
against data size) fits the policy on the task's demos resampled to a total sample count and is
not evaluated. Units share nothing, so they can run in any order, in any process, on any
machine; :func:`run_unit` makes a unit's result depend on its inputs only:

- Threads: torch, numba and the BLAS / OpenMP pools are limited to ``threads`` while the unit
  runs, whatever the executor. The thread count changes the order of floating-point
  reductions, so it is part of what defines a result; it also keeps N workers with one thread
  each from oversubscribing N cores.
- Randomness: the estimator's own seed parameter (``random_state`` or ``seed``, when its
  constructor has one and the policy's parameters do not set it) is the unit's seed, so seed 0
  fits exactly what a plain ``Class()`` fits. Before the fit the global generators
  (``random``, numpy's legacy one, torch's) are seeded from (seed, task, policy), so nothing
  depends on which units ran before in the same process.
- Interrupts: a Ctrl-C during the unit raises ``KeyboardInterrupt`` out of it, also when the code
  it landed in turned it into another exception or dropped it; a unit is recorded as failed for
  its own errors only.
"""

from __future__ import annotations

import inspect
import random
import re
import sys
import time
import traceback
import zlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation._film import Film, Filmstrip, FrameRecorder
from se3ds_gym.evaluation._heldout import evaluate_heldout
from se3ds_gym.evaluation._interrupts import caused_by_interrupt, watch_interrupts
from se3ds_gym.evaluation._offline import evaluate_offline, fit_policy
from se3ds_gym.evaluation._pushes import SimPush
from se3ds_gym.evaluation._scoring import Tolerances
from se3ds_gym.evaluation._sim import evaluate_sim
from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.evaluation.registry import PolicySpec
from se3ds_gym.evaluation.results import EpisodeResult, FitResult
from se3ds_gym.evaluation.scenarios import (
    HELDOUT_SCENARIO,
    NEW_GOAL_SCENARIO,
    ScenarioConfig,
    sim_scenarios,
)
from se3ds_gym.preprocessing import resample

__all__ = [
    "EvalSettings",
    "Unit",
    "UnitFailure",
    "UnitKey",
    "UnitResult",
    "episode_plan",
    "film_episode",
    "plan_keys",
    "plan_units",
    "run_unit",
    "unit_seed",
]

#: Constructor parameters that seed an estimator, in the order they are looked for.
SEED_PARAMS = ("random_state", "seed")


def _file_safe(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "-", s)


@dataclass(frozen=True)
class UnitKey:
    """What identifies a unit.

    Attributes
    ----------
    task, policy : str
    seed : int
    sweep_samples : int or None
        Total sample count of a sweep fit; None for an evaluation unit.
    """

    task: str
    policy: str
    seed: int
    sweep_samples: int | None = None

    @property
    def id(self) -> str:
        """A file-name-safe identifier, e.g. ``openbox__se3-lpvds__seed0``."""
        parts = [self.task, self.policy, f"seed{self.seed}"]
        if self.sweep_samples is not None:
            parts.insert(0, f"sweep{self.sweep_samples}")
        return "__".join(_file_safe(p) for p in parts)

    def __str__(self) -> str:
        s = f"{self.task}/{self.policy}/seed{self.seed}"
        return s if self.sweep_samples is None else f"{s} (sweep fit, {self.sweep_samples})"

    def to_json(self) -> dict:
        return {
            "task": self.task,
            "policy": self.policy,
            "seed": self.seed,
            "sweep_samples": self.sweep_samples,
        }

    @classmethod
    def from_json(cls, d: dict) -> UnitKey:
        return cls(str(d["task"]), str(d["policy"]), int(d["seed"]), d.get("sweep_samples"))


@dataclass(frozen=True)
class EvalSettings:
    """What every unit of one run shares.

    Attributes
    ----------
    scenarios, modes : tuple of str
        Already checked, as every value here (:class:`~se3ds_gym.evaluation.ComparisonConfig`).
    config : ScenarioConfig
    tolerances : Tolerances
    sim_demos : int or None
        In simulation, reproduce only the first ``sim_demos`` demos.
    push : SimPush or None
    threads : int
        torch / numba / BLAS threads of a unit (>= 1).
    new_goal_tasks : frozenset of str
        The tasks whose env has place goals: the ``new-goal`` scenario runs on these only.
    goal_policies : frozenset of str
        The policies that can be moved to a goal (``with_attractor``); the others run only
        the ``new-goal-unmoved`` reference.
    film : Filmstrip or None
        The filmstrips' frames; None: no filmstrip.
    film_tasks : frozenset of str
        The tasks whose env renders (``render_mode="rgb_array"``).
    film_seed : int or None
        The seed whose units are filmed (the run's first).
    """

    scenarios: tuple[str, ...]
    modes: tuple[str, ...]
    config: ScenarioConfig
    tolerances: Tolerances
    sim_demos: int | None = None
    push: SimPush | None = None
    threads: int = 1
    new_goal_tasks: frozenset[str] = frozenset()
    goal_policies: frozenset[str] = frozenset()
    film: Filmstrip | None = None
    film_tasks: frozenset[str] = frozenset()
    film_seed: int | None = None


@dataclass(frozen=True, eq=False)
class Unit:
    """One unit of work: its key, the policy to fit and the env for the ``sim`` mode.

    Attributes
    ----------
    key : UnitKey
    spec : PolicySpec
    env_spec : gymnasium.envs.registration.EnvSpec or None
        The env's registration, carried along so that worker processes need not register it.
    settings : EvalSettings
    """

    key: UnitKey
    spec: PolicySpec
    env_spec: object | None
    settings: EvalSettings


@dataclass(frozen=True, eq=False)
class UnitResult:
    """What a finished unit produced.

    Attributes
    ----------
    key : UnitKey
    fit : FitResult
    episodes : list of EpisodeResult
        Empty for a sweep unit.
    elapsed_s : float
        Wall-clock time of the whole unit (fit and rollouts) in s.
    cpu_s : float
        CPU time of the process that ran it, during the unit, in s (all its threads).
    film : Film or None
        The filmstrip of its first simulated episode (units of the filmed seed and tasks).
    """

    key: UnitKey
    fit: FitResult
    episodes: list[EpisodeResult]
    elapsed_s: float
    cpu_s: float
    film: Film | None = None


@dataclass(frozen=True)
class UnitFailure:
    """A unit that raised.

    Attributes
    ----------
    key : UnitKey
    error : str
        ``"ExceptionType: message"``.
    traceback : str
    """

    key: UnitKey
    error: str
    traceback: str


def unit_seed(seed: int, task: str, policy: str) -> int:
    """The 32-bit seed of the global generators in the unit (seed, task, policy)."""
    words = [int(seed), zlib.crc32(task.encode()), zlib.crc32(policy.encode())]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def plan_units(
    sources: Sequence,
    policies: Sequence[PolicySpec],
    *,
    seeds: Sequence[int],
    settings: EvalSettings,
    cost_sizes: Sequence[int] = (),
) -> list[Unit]:
    """Every unit of a comparison, in the order of its results.

    Evaluation units for each source, policy and seed; then one sweep unit per cost size and
    policy on the first source's demos, with the first seed.

    Parameters
    ----------
    sources : sequence of TaskSource
    policies : sequence of PolicySpec
    seeds : sequence of int
    settings : EvalSettings
    cost_sizes : sequence of int

    Raises
    ------
    EvaluationError
        Two units whose file names would collide (names that differ only in characters
        outside ``A-Za-z0-9._-``).
    """
    env_spec = {}
    if "sim" in settings.modes:
        import gymnasium as gym

        env_spec = {s.name: gym.spec(s.env_id) for s in sources if s.env_id}
    spec_of = {spec.name: spec for spec in policies}
    keys = plan_keys([s.name for s in sources], list(spec_of), seeds, cost_sizes)
    units = [
        Unit(
            k,
            spec_of[k.policy],
            None if k.sweep_samples is not None else env_spec.get(k.task),
            settings,
        )
        for k in keys
    ]
    ids = [u.key.id for u in units]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise EvaluationError(f"task or policy names collide in unit file names: {dup}")
    return units


def plan_keys(
    tasks: Sequence[str],
    policies: Sequence[str],
    seeds: Sequence[int],
    cost_sizes: Sequence[int] = (),
) -> list[UnitKey]:
    """The keys of a comparison's units, in the order of its results (see :func:`plan_units`)."""
    keys = [UnitKey(t, p, int(s)) for t in tasks for p in policies for s in seeds]
    keys += [UnitKey(tasks[0], p, int(seeds[0]), int(n)) for n in cost_sizes for p in policies]
    return keys


def episode_plan(
    key: UnitKey,
    *,
    scenarios: Sequence[str],
    modes: Sequence[str],
    n_demos: int,
    sim_demos: int | None,
    simulated: bool,
    place_goal: bool = False,
    moves: bool = False,
) -> list[tuple[str, str, int, int]]:
    """``(mode, scenario, seed, demo)`` of the episodes the unit produces, in their order.

    What :func:`run_unit` returns for ``key`` in a run of these settings on a task of
    ``n_demos`` demos (``simulated``: the task has an env and ``sim`` is a mode;
    ``place_goal``: its env has place goals; ``moves``: the policy can be moved to a goal,
    see :func:`~se3ds_gym.evaluation.scenarios.sim_scenarios`); the unit store checks a
    stored unit against it. A sweep unit has none.
    """
    if key.sweep_samples is not None:
        return []
    fitted = [sc for sc in scenarios if sc not in (HELDOUT_SCENARIO, NEW_GOAL_SCENARIO)]
    out = []
    if "offline" in modes:
        out += [("offline", sc, key.seed, i) for sc in fitted for i in range(n_demos)]
        if HELDOUT_SCENARIO in scenarios:
            out += [("offline", HELDOUT_SCENARIO, key.seed, i) for i in range(n_demos)]
    if "sim" in modes and simulated:
        k = n_demos if sim_demos is None else min(sim_demos, n_demos)
        sims = sim_scenarios(scenarios, place_goal=place_goal, moves=moves)
        out += [("sim", sc, key.seed, i) for sc in sims for i in range(k)]
    return out


def film_episode(plan: Sequence[tuple[str, str, int, int]]) -> int | None:
    """Index of the filmed episode of a filmed unit with this :func:`episode_plan`: its first
    simulated one (demo 0), or None when it has none."""
    return next((j for j, (mode, *_) in enumerate(plan) if mode == "sim"), None)


@contextmanager
def _thread_limits(n: int) -> Iterator[None]:
    """torch, numba, BLAS and OpenMP limited to ``n`` threads (restored afterwards)."""
    from threadpoolctl import threadpool_limits

    torch = sys.modules.get("torch")
    numba = sys.modules.get("numba")
    torch_before = torch.get_num_threads() if torch is not None else None
    numba_before = numba.get_num_threads() if numba is not None else None
    try:
        if torch is not None:
            torch.set_num_threads(n)
        if numba is not None:
            numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
        with threadpool_limits(limits=n):
            yield
    finally:
        if torch is not None:
            torch.set_num_threads(torch_before)
        if numba is not None:
            numba.set_num_threads(numba_before)


def _seed_globals(seed32: int) -> None:
    random.seed(seed32)
    np.random.seed(seed32)  # noqa: NPY002  (code that still draws from the legacy generator)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.manual_seed(seed32)


def _seeded(spec: PolicySpec, seed: int) -> PolicySpec:
    if any(p in spec.params for p in SEED_PARAMS):
        return spec
    try:
        accepted = inspect.signature(spec.load_class()).parameters
    except (TypeError, ValueError):
        return spec
    for name in SEED_PARAMS:
        if name in accepted:
            return spec.with_params(**{name: seed})
    return spec


def _resampled(demos: Sequence[Demonstration], n_total: int) -> list[Demonstration]:
    per = max(2, round(n_total / len(demos)))
    return [resample(d, n_samples=per) for d in demos]


#: Estimator classes already warmed up in this process (see ``PolicySpec.warmup_fit``).
_WARMED: set[str] = set()


def _run(
    unit: Unit, demos: Sequence[Demonstration]
) -> tuple[FitResult, list[EpisodeResult], Film | None]:
    # The episodes come in the order episode_plan lists: keep the two in step.
    key, s = unit.key, unit.settings
    spec = _seeded(unit.spec, key.seed)
    sweep = key.sweep_samples is not None
    demos = _resampled(demos, key.sweep_samples) if sweep else list(demos)
    if spec.warmup_fit and spec.target not in _WARMED:
        spec.make().fit(list(demos))  # untimed: kernels, solver imports
        _WARMED.add(spec.target)
    _seed_globals(unit_seed(key.seed, key.task, key.policy))
    policy, fit = fit_policy(spec, demos, task=key.task, sweep=sweep)
    episodes: list[EpisodeResult] = []
    if sweep:
        return fit, episodes, None
    fitted = tuple(sc for sc in s.scenarios if sc not in (HELDOUT_SCENARIO, NEW_GOAL_SCENARIO))
    common = {
        "policy_name": spec.name,
        "task": key.task,
        "seeds": [key.seed],
        "config": s.config,
        "tolerances": s.tolerances,
    }
    if "offline" in s.modes and fitted:
        # All scenarios in one batched rollout.
        episodes += evaluate_offline(policy, demos, scenarios=fitted, **common)
    if "offline" in s.modes and HELDOUT_SCENARIO in s.scenarios:
        # One more fit per demo, on the others (the fold fits are not the task's fit time).
        episodes += evaluate_heldout(
            spec,
            demos,
            task=key.task,
            seeds=[key.seed],
            config=s.config,
            tolerances=s.tolerances,
        )[0]
    simulated = tuple(
        sc
        for sc in s.scenarios
        if sc != HELDOUT_SCENARIO and (sc != NEW_GOAL_SCENARIO or key.task in s.new_goal_tasks)
    )
    film = None
    if "sim" in s.modes and unit.env_spec is not None and simulated:
        import gymnasium as gym

        filmed = s.film is not None and key.task in s.film_tasks and key.seed == s.film_seed
        recorder = None
        if filmed:
            shape = (s.film.height, s.film.width)
            recorder = FrameRecorder(s.film.steps(demos[0].n_samples), shape)
        # The registered step limit may be shorter than a demo; a pushed episode adds the
        # push's steps (run_sim_episode). No passive env checker: evaluate_sim redraws a start
        # whose reset raises, and after a failed first reset the checker fails the first step.
        env = gym.make(
            unit.env_spec,
            max_episode_steps=2 * max(d.n_samples for d in demos),
            disable_env_checker=True,
            **(s.film.render_kwargs() if filmed else {}),
        )
        try:
            k = len(demos) if s.sim_demos is None else min(s.sim_demos, len(demos))
            first = len(episodes)
            episodes += evaluate_sim(
                policy,
                env,
                demos,
                **common,
                scenarios=simulated,
                demo_indices=range(k),
                push=s.push,
                move_to_goal=key.policy in s.goal_policies,
                recorder=recorder,
            )
        finally:
            env.close()
        if recorder is not None:
            film = recorder.film(first)
    return fit, episodes, film


def run_unit(unit: Unit, demos: Sequence[Demonstration]) -> UnitResult | UnitFailure:
    """Run one unit: fit, then evaluate in every scenario and mode of its settings.

    Parameters
    ----------
    unit : Unit
    demos : sequence of Demonstration
        The demos of ``unit.key.task``.

    Returns
    -------
    UnitResult, or UnitFailure when the unit raised an ``Exception``.

    Raises
    ------
    KeyboardInterrupt
        A Ctrl-C (SIGINT) arrived during the unit: also when the code it landed in turned it
        into another exception or dropped it (:mod:`se3ds_gym.evaluation._interrupts`), so that
        an interrupt is never recorded as a failed unit and never lets the run go on.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    with watch_interrupts() as interrupted:
        try:
            unit.spec.load_class()  # import first, so that its thread pools exist to be limited
            with _thread_limits(unit.settings.threads):
                fit, episodes, film = _run(unit, demos)
        except Exception as exc:
            if interrupted() or caused_by_interrupt(exc):
                raise KeyboardInterrupt(f"{unit.key}: {type(exc).__name__}: {exc}") from exc
            return UnitFailure(unit.key, f"{type(exc).__name__}: {exc}", traceback.format_exc())
        if interrupted():
            raise KeyboardInterrupt(f"{unit.key}: interrupted (the interrupt was dropped)")
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    return UnitResult(unit.key, fit, episodes, elapsed, cpu, film)
