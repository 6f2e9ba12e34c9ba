"""Result records of an evaluation and their aggregation into the paper's tables.

Per episode (one policy reproducing one demo in one scenario, mode and seed) an
:class:`EpisodeResult` keeps the metrics and the trajectory. Aggregation follows the RoboTasks9
baseline's authors (Auddy et al.): a task's DTW score is the **mean** over its episodes, its
quaternion-error score the **median**; the paper's table then gives, per mode, scenario and
policy, the mean, median and quartiles of the task scores across tasks.
"""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation.scenarios import RESULT_SCENARIOS

__all__ = [
    "EPISODE_METRICS",
    "MODES",
    "Comparison",
    "EpisodeResult",
    "FitResult",
    "SummaryRow",
    "TaskScore",
    "Trajectory",
    "summarize",
    "task_scores",
]

#: Evaluation modes: kinematic rollouts, and closed loop in a simulated env.
MODES = ("offline", "sim")

#: The per-episode metrics, in table order.
EPISODE_METRICS = (
    "dtw",
    "quat_error",
    "quat_error_dtw",
    "final_pos_error",
    "final_quat_error",
    "time_to_converge",
)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A reproduced pose trajectory.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Times in s from the start.
    pos : ndarray, shape (N, 3)
        Positions (the demos' unit and frame).
    quat : ndarray, shape (N, 4)
        Orientations wxyz.
    """

    t: np.ndarray
    pos: np.ndarray
    quat: np.ndarray


@dataclass(frozen=True, eq=False)
class EpisodeResult:
    """Metrics of one reproduction, compared with the demo it was started from.

    Attributes
    ----------
    policy, task, mode, scenario : str
    seed : int
    demo : int
        Index of the reference demo in its task.
    pos_unit : str
        Unit of the positions and of ``dtw`` and ``final_pos_error``.
    dtw : float
        :func:`se3ds_gym.dtw_distance` to the demo's positions (``inf`` if diverged): a sum over
        the alignment of the demo's ``n_ref_samples`` samples with the reproduction's.
    n_ref_samples : int
        Number of samples of the reference demo (``dtw / n_ref_samples`` is the DTW per
        sample, comparable between differently sampled protocols).
    quat_error : float
        Time-aligned :func:`se3ds_gym.quat_error` (rad, NaN if diverged).
    quat_error_dtw : float
        :func:`se3ds_gym.quat_error_dtw` along the positions' DTW path (rad).
    final_pos_error : float
        Distance of the last position to the task's attractor (``pos_unit``; in the new-goal
        scenarios to the episode's ``goal_pose``).
    final_quat_error : float
        ``arccos(|q_att . q|)`` of the last orientation (rad).
    time_to_converge : float
        :func:`se3ds_gym.time_to_converge` in s (NaN when not converged within the rollout).
    diverged : bool
        The trajectory left the finite numbers (its metrics are ``inf`` / NaN).
    success : bool or None
        Whether the env reported task success at some step of the episode (sim only).
    perturb_step : int or None
        Sample index of the push (``perturbed`` only).
    n_clipped : int
        Steps whose action was clipped to the env's action space (sim only; 0 offline).
    start_attempt : int
        Which draw of the scenario's offset was used (> 0 only in simulation, when the first
        start poses could not be reached).
    trajectory : Trajectory
    gamma : ndarray, shape (N, K), or None
        The policy's mixing weights along the trajectory, for policies that expose ``gamma``.
    desired_goal : tuple of float, or None
        The episode's desired goal, drawn by the env (``new-goal`` and ``new-goal-unmoved``
        only; the goal env's units).
    goal_pose : tuple of 7 float, or None
        The hand pose that goal asks for (``env.unwrapped.goal_eef_pose``): position (3,)
        then orientation wxyz (4,), world frame; the final errors and the convergence of these
        episodes are measured to it (new-goal scenarios only).
    """

    policy: str
    task: str
    mode: str
    scenario: str
    seed: int
    demo: int
    pos_unit: str
    dtw: float
    n_ref_samples: int
    quat_error: float
    quat_error_dtw: float
    final_pos_error: float
    final_quat_error: float
    time_to_converge: float
    diverged: bool
    success: bool | None
    perturb_step: int | None
    n_clipped: int
    start_attempt: int
    trajectory: Trajectory = field(repr=False)
    gamma: np.ndarray | None = field(default=None, repr=False)
    desired_goal: tuple[float, ...] | None = None
    goal_pose: tuple[float, ...] | None = None

    def row(self) -> dict:
        """The scalar fields as a flat dict (one CSV / JSON row)."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name not in ("trajectory", "gamma")
        }


@dataclass(frozen=True)
class FitResult:
    """Cost of fitting one policy on one set of demos.

    Attributes
    ----------
    policy, task : str
    n_demos : int
    n_samples : int
        Total number of samples the policy was fitted on.
    fit_time_s : float
        Wall-clock time of ``fit`` in s.
    n_params : int
        The fitted policy's ``n_params_``.
    sweep : bool
        True for the extra fits of the cost-against-data-size sweep (not evaluated).
    """

    policy: str
    task: str
    n_demos: int
    n_samples: int
    fit_time_s: float
    n_params: int
    sweep: bool = False

    def row(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class TaskScore:
    """Scores of one policy on one task in one mode and scenario (over demos and seeds).

    ``dtw`` and ``final_pos_error`` are means (the authors' DTW score), ``dtw_per_sample`` the
    mean of each episode's ``dtw / n_ref_samples`` and ``n_ref_samples`` the mean number of
    samples of the reference demos; the angle errors and
    ``time_to_converge`` are medians (the authors' quaternion-error score);
    ``time_to_converge`` is the median over the converged episodes only, and
    ``converged_fraction`` says how many did. ``success_rate`` is None offline. ``n_diverged``
    counts the episodes flagged ``diverged`` and those whose DTW is not finite (a trajectory
    that left the finite numbers).
    """

    policy: str
    task: str
    mode: str
    scenario: str
    n_episodes: int
    n_diverged: int
    dtw: float
    dtw_per_sample: float
    n_ref_samples: float
    quat_error: float
    quat_error_dtw: float
    final_pos_error: float
    final_quat_error: float
    time_to_converge: float
    converged_fraction: float
    success_rate: float | None

    def row(self) -> dict:
        return dataclasses.asdict(self)


def _median(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0 or np.all(np.isnan(x)):
        return math.nan
    # Diverged episodes (NaN angles) count as the worst possible, not as missing.
    return float(np.median(np.where(np.isnan(x), np.inf, x)))


def task_scores(episodes: Iterable[EpisodeResult]) -> list[TaskScore]:
    """One :class:`TaskScore` per (policy, task, mode, scenario), in first-seen order."""
    groups: dict[tuple, list[EpisodeResult]] = defaultdict(list)
    for e in episodes:
        groups[(e.policy, e.task, e.mode, e.scenario)].append(e)
    out = []
    for (policy, task, mode, scenario), eps in groups.items():
        ttc = np.array([e.time_to_converge for e in eps])
        conv = ~np.isnan(ttc)
        succ = [e.success for e in eps if e.success is not None]
        out.append(
            TaskScore(
                policy=policy,
                task=task,
                mode=mode,
                scenario=scenario,
                n_episodes=len(eps),
                n_diverged=sum(bool(e.diverged) or not math.isfinite(e.dtw) for e in eps),
                dtw=float(np.mean([e.dtw for e in eps])),
                dtw_per_sample=float(np.mean([e.dtw / e.n_ref_samples for e in eps])),
                n_ref_samples=float(np.mean([e.n_ref_samples for e in eps])),
                quat_error=_median([e.quat_error for e in eps]),
                quat_error_dtw=_median([e.quat_error_dtw for e in eps]),
                final_pos_error=float(np.mean([e.final_pos_error for e in eps])),
                final_quat_error=_median([e.final_quat_error for e in eps]),
                time_to_converge=float(np.median(ttc[conv])) if conv.any() else math.nan,
                converged_fraction=float(conv.mean()),
                success_rate=float(np.mean(succ)) if succ else None,
            )
        )
    return out


@dataclass(frozen=True)
class SummaryRow:
    """One row of the paper's table: statistics across tasks of the task scores.

    ``*_mean``, ``*_median``, ``*_q1``, ``*_q3``: mean, median, lower and upper quartile over
    tasks of the task's DTW (``pos_unit``) and quaternion-error (rad) scores;
    ``dtw_per_sample_mean`` the mean over tasks of their ``dtw_per_sample`` and
    ``n_ref_samples`` the mean over tasks of their reference demos' samples. ``fit_time_s``
    and ``n_params`` are means over the tasks' fits; ``success_rate`` is the mean over tasks
    (sim only). ``n_seeds`` is the most seeds a task of the row has; with two or more,
    ``dtw_mean_ci``, ``quat_error_mean_ci`` and ``success_rate_ci`` are 95 % stratified
    bootstrap intervals (low, high) of ``dtw_mean``, ``quat_error_mean`` and ``success_rate``
    (seeds resampled within each task: :mod:`._intervals`), else None.
    """

    mode: str
    scenario: str
    policy: str
    pos_unit: str
    n_tasks: int
    n_episodes: int
    n_diverged: int
    dtw_mean: float
    dtw_median: float
    dtw_q1: float
    dtw_q3: float
    dtw_per_sample_mean: float
    n_ref_samples: float
    quat_error_mean: float
    quat_error_median: float
    quat_error_q1: float
    quat_error_q3: float
    quat_error_dtw_median: float
    converged_fraction: float
    success_rate: float | None
    fit_time_s: float
    n_params: float
    n_seeds: int = 1
    dtw_mean_ci: tuple[float, float] | None = None
    quat_error_mean_ci: tuple[float, float] | None = None
    success_rate_ci: tuple[float, float] | None = None

    def row(self) -> dict:
        return dataclasses.asdict(self)


def _seed_groups(episodes: Sequence[EpisodeResult]) -> dict[tuple, dict[int, list]]:
    """Episodes by (policy, task, mode, scenario), then by seed (in first-seen order)."""
    out: dict[tuple, dict[int, list]] = defaultdict(lambda: defaultdict(list))
    for e in episodes:
        out[(e.policy, e.task, e.mode, e.scenario)][e.seed].append(e)
    return out


def _intervals(per_task: list[dict[int, list]]) -> dict:
    """The bootstrap intervals of a row's means (``per_task``: each task's episodes by seed)."""
    from se3ds_gym.evaluation._intervals import stratified_bootstrap_ci

    def values(fn):
        return [
            [np.array([fn(e) for e in eps], dtype=float) for eps in t.values()] for t in per_task
        ]

    out = {
        "dtw_mean_ci": stratified_bootstrap_ci(values(lambda e: e.dtw), "mean"),
        "quat_error_mean_ci": stratified_bootstrap_ci(values(lambda e: e.quat_error), "median"),
        "success_rate_ci": None,
    }
    with_success = [
        {s: [e for e in eps if e.success is not None] for s, eps in t.items()} for t in per_task
    ]
    with_success = [{s: eps for s, eps in t.items() if eps} for t in with_success]
    with_success = [t for t in with_success if t]
    if with_success:
        out["success_rate_ci"] = stratified_bootstrap_ci(
            [
                [np.array([float(e.success) for e in eps]) for eps in t.values()]
                for t in with_success
            ],
            "mean",
        )
    return out


def _stats(x):
    x = np.asarray(x, dtype=np.float64)
    if np.all(np.isnan(x)):
        return (math.nan,) * 4
    x = np.where(np.isnan(x), np.inf, x)
    with np.errstate(invalid="ignore"):
        q1, med, q3 = np.percentile(x, [25, 50, 75])
    return float(np.mean(x)), float(med), float(q1), float(q3)


def summarize(episodes: Sequence[EpisodeResult], fits: Sequence[FitResult]) -> list[SummaryRow]:
    """The paper's table, one :class:`SummaryRow` per (mode, scenario, policy, position unit).

    Tasks in different position units (RoboTasks9 in cm, the simulated tasks in m) are never
    aggregated together. Rows are ordered by unit, mode and scenario (in :data:`MODES` and
    :data:`RESULT_SCENARIOS` order), then by policy in first-seen order.
    """
    scores = task_scores(episodes)
    by_seed = _seed_groups(episodes)
    units = {(e.policy, e.task): e.pos_unit for e in episodes}
    fits_of = {(f.policy, f.task): f for f in fits if not f.sweep}
    groups: dict[tuple, list[TaskScore]] = defaultdict(list)
    policy_order: dict[str, int] = {}
    for s in scores:
        policy_order.setdefault(s.policy, len(policy_order))
        groups[(s.mode, s.scenario, s.policy, units[(s.policy, s.task)])].append(s)

    def rank(key):
        mode, scenario, policy, unit = key
        return (
            unit,
            MODES.index(mode) if mode in MODES else len(MODES),
            RESULT_SCENARIOS.index(scenario)
            if scenario in RESULT_SCENARIOS
            else len(RESULT_SCENARIOS),
            policy_order[policy],
        )

    rows = []
    for (mode, scenario, policy, unit), ss in sorted(groups.items(), key=lambda kv: rank(kv[0])):
        d = _stats([s.dtw for s in ss])
        q = _stats([s.quat_error for s in ss])
        succ = [s.success_rate for s in ss if s.success_rate is not None]
        pf = [fits_of[(policy, s.task)] for s in ss if (policy, s.task) in fits_of]
        per_task = [by_seed[(policy, s.task, mode, scenario)] for s in ss]
        rows.append(
            SummaryRow(
                mode=mode,
                scenario=scenario,
                policy=policy,
                pos_unit=unit,
                n_tasks=len(ss),
                n_episodes=sum(s.n_episodes for s in ss),
                n_diverged=sum(s.n_diverged for s in ss),
                dtw_mean=d[0],
                dtw_median=d[1],
                dtw_q1=d[2],
                dtw_q3=d[3],
                dtw_per_sample_mean=_stats([s.dtw_per_sample for s in ss])[0],
                n_ref_samples=float(np.mean([s.n_ref_samples for s in ss])),
                quat_error_mean=q[0],
                quat_error_median=q[1],
                quat_error_q1=q[2],
                quat_error_q3=q[3],
                quat_error_dtw_median=_median([s.quat_error_dtw for s in ss]),
                converged_fraction=float(np.mean([s.converged_fraction for s in ss])),
                success_rate=float(np.mean(succ)) if succ else None,
                fit_time_s=float(np.mean([f.fit_time_s for f in pf])) if pf else math.nan,
                n_params=float(np.mean([f.n_params for f in pf])) if pf else math.nan,
                n_seeds=max(len(t) for t in per_task),
                **_intervals(per_task),
            )
        )
    return rows


@dataclass(eq=False)
class Comparison:
    """Everything one comparison run produced.

    Attributes
    ----------
    episodes : list of EpisodeResult
    fits : list of FitResult
    demos : dict of str to list of Demonstration
        The demos of each task, as the policies were fitted on them.
    config : dict
        JSON-serialisable description of the run (sources, policies, scenarios, seeds...).
    failures : list of dict
        Units that did not finish, or whose stored files could not be used: ``{"unit",
        "error", "traceback"}`` each.
    runs : list of dict
        The runs that produced the units, first to last (a run, then each ``--resume``):
        ``command``, ``resume``, ``started_utc``, ``wall_s`` (wall-clock time of the run, s;
        None if it never finished), ``units_run``, ``interrupted``. Empty when not recorded.
    unit_time_s : float or None
        The units' compute time: the sum of their wall-clock times (s), whichever run ran them.
    unit_cpu_s : float or None
        The sum of the units' CPU times (s).
    films : list of (Film, EpisodeResult)
        The filmstrips (:class:`~se3ds_gym.evaluation._film.Film`) of the filmed units, each
        with the episode it shows, in result order.
    """

    episodes: list[EpisodeResult] = field(default_factory=list)
    fits: list[FitResult] = field(default_factory=list)
    demos: dict[str, list[Demonstration]] = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    failures: list[dict] = field(default_factory=list)
    runs: list[dict] = field(default_factory=list)
    unit_time_s: float | None = None
    unit_cpu_s: float | None = None
    films: list = field(default_factory=list)

    def task_scores(self) -> list[TaskScore]:
        return task_scores(self.episodes)

    def summary(self) -> list[SummaryRow]:
        return summarize(self.episodes, self.fits)
