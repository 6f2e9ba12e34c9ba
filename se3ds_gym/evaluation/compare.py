"""The comparison: fit every policy on the same demos of every task and evaluate them all.

Sources of tasks are RoboTasks9 folders (offline only) and registered se3-gym envs with their
shipped demos or a given HDF5 file (offline and in simulation). Everything that can be checked
(names, folders, env ids, output folder, policy classes) is checked by the ``check_*`` and
``*_sources`` helpers before any fit starts.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation._offline import evaluate_offline, fit_policy
from se3ds_gym.evaluation._pushes import SimPush, WrenchPush, check_push
from se3ds_gym.evaluation._scoring import Tolerances
from se3ds_gym.evaluation._sim import evaluate_sim
from se3ds_gym.evaluation.errors import EvaluationError, UnknownNameError
from se3ds_gym.evaluation.registry import PolicySpec
from se3ds_gym.evaluation.results import MODES, Comparison
from se3ds_gym.evaluation.scenarios import ScenarioConfig, check_scenarios
from se3ds_gym.preprocessing import resample

__all__ = [
    "TaskSource",
    "check_env_ids",
    "check_modes",
    "check_output_dir",
    "env_sources",
    "registered_env_ids",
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
        Missing folder, a folder without task files.
    UnknownNameError
        A chosen task that is not in the folder (the message lists those that are).
    """
    from se3ds_gym.robotasks9 import load_robotasks9, robotasks9_tasks

    folder = Path(folder)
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


def registered_env_ids() -> list[str]:
    """The se3ds-gym env ids registered with Gymnasium (after importing ``se3ds_gym.envs``)."""
    import gymnasium as gym

    try:
        import se3ds_gym.envs  # noqa: F401  (registers the envs)
    except ImportError:
        pass
    return sorted(k for k in gym.registry if k.startswith("se3ds_gym/"))


def check_env_ids(env_ids: Sequence[str]) -> list[str]:
    """Check every id is registered (the message lists the registered se3ds-gym ids)."""
    import gymnasium as gym

    registered = registered_env_ids()
    bad = [e for e in env_ids if e not in gym.registry]
    if bad:
        raise UnknownNameError(
            f"env id(s) {', '.join(map(repr, bad))} not registered; registered se3ds-gym "
            f"envs: {', '.join(registered) or 'none (se3ds_gym.envs is not available)'}"
        )
    return list(dict.fromkeys(env_ids))


def _env_task_name(env_id: str) -> str:
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def env_sources(env_ids: Sequence[str], datasets: Sequence | None = None) -> list[TaskSource]:
    """Tasks simulated by registered envs, with the shipped demos or given HDF5 files.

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

            path = default_dataset_path(env_id)
            demos = load_default_demos(env_id)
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


def _resampled(demos: Sequence[Demonstration], n_total: int) -> list[Demonstration]:
    per = max(2, round(n_total / len(demos)))
    return [resample(d, n_samples=per) for d in demos]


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
) -> Comparison:
    """Fit each policy on each task's demos and evaluate it in each mode and scenario.

    Parameters
    ----------
    sources : sequence of TaskSource
    policies : sequence of PolicySpec
        Already checked (:func:`se3ds_gym.evaluation.check_policies`).
    scenarios : sequence of str
    seeds : sequence of int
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
        Show a tqdm progress bar on stderr.
    """
    scenarios = check_scenarios(scenarios)
    modes = check_modes(modes)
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

    def n_sim(src):
        n = len(src.demos) if sim_demos is None else min(sim_demos, len(src.demos))
        return n * len(scenarios) * len(seeds) if ("sim" in modes and src.env_id) else 0

    total = len(policies) * (
        sum(1 + ("offline" in modes) + n_sim(s) for s in sources) + len(cost_sizes)
    )
    from tqdm.auto import tqdm

    bar = tqdm(total=total, disable=not progress, unit="step", dynamic_ncols=True)
    result = Comparison(
        demos={s.name: list(s.demos) for s in sources},
        config={
            "sources": [
                {"task": s.name, "env_id": s.env_id, "origin": s.origin, "n_demos": len(s.demos)}
                for s in sources
            ],
            "policies": [
                {"name": p.name, "target": p.target, "params": dict(p.params)} for p in policies
            ],
            "scenarios": list(scenarios),
            "seeds": seeds,
            "modes": list(modes),
            "scenario_config": vars(config or ScenarioConfig()),
            "tolerances": vars(tolerances or Tolerances()),
            "sim_demos": sim_demos,
            "push": None if "sim" not in modes else push.describe(),
            "cost_sizes": list(cost_sizes),
        },
    )
    warmed: set[str] = set()
    try:
        for src in sources:
            env = None
            try:
                for spec in policies:
                    bar.set_description(f"{src.name}: fit {spec.name}")
                    if spec.warmup_fit and spec.target not in warmed:
                        spec.make().fit(list(src.demos))  # untimed: kernels, solver imports
                        warmed.add(spec.target)
                    policy, fit = fit_policy(spec, src.demos, task=src.name)
                    result.fits.append(fit)
                    bar.update()
                    if "offline" in modes:
                        # All scenarios and seeds in one batched rollout.
                        bar.set_description(f"{src.name}: {spec.name} offline")
                        result.episodes += evaluate_offline(
                            policy,
                            src.demos,
                            policy_name=spec.name,
                            task=src.name,
                            scenarios=scenarios,
                            seeds=seeds,
                            config=config,
                            tolerances=tolerances,
                        )
                        bar.update()
                    if "sim" in modes and src.env_id:
                        if env is None:
                            import gymnasium as gym

                            # The registered step limit may be shorter than a demo.
                            env = gym.make(
                                src.env_id,
                                max_episode_steps=max(d.n_samples for d in src.demos),
                            )
                        bar.set_description(f"{src.name}: {spec.name} sim")
                        k = len(src.demos) if sim_demos is None else min(sim_demos, len(src.demos))
                        result.episodes += evaluate_sim(
                            policy,
                            env,
                            src.demos,
                            policy_name=spec.name,
                            task=src.name,
                            scenarios=scenarios,
                            seeds=seeds,
                            config=config,
                            tolerances=tolerances,
                            demo_indices=range(k),
                            push=push,
                            on_episode=lambda _e: bar.update(),
                        )
            finally:
                if env is not None:
                    env.close()
        if cost_sizes:
            src = sources[0]
            for n_total in cost_sizes:
                demos = _resampled(src.demos, int(n_total))
                for spec in policies:
                    bar.set_description(f"cost sweep {n_total}: fit {spec.name}")
                    _, fit = fit_policy(spec, demos, task=src.name, sweep=True)
                    result.fits.append(fit)
                    bar.update()
    finally:
        bar.close()
    return result
