"""The ``heldout-demo`` scenario: leave one demo out, fit on the others, reproduce the left-out one.

Reproducing the demos a policy was trained on rewards memorising them; a user needs the
behaviour from a start the policy has not seen with a motion like the demonstrated ones. Per
demo ``i`` of a task, the policy is built from its spec (same parameters), fitted on the other
demos, and rolled out offline from demo ``i``'s first pose with demo ``i``'s time step and
length. The episode is scored against demo ``i`` exactly like an ``initial`` episode, with the
attractor and spatial extent of the task's full set of demos (so the scores compare with the
other scenarios').
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation._offline import evaluate_offline, fit_policy
from se3ds_gym.evaluation._scoring import Tolerances
from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.evaluation.results import EpisodeResult, FitResult
from se3ds_gym.evaluation.scenarios import HELDOUT_SCENARIO, ScenarioConfig

__all__ = ["evaluate_heldout"]


def evaluate_heldout(
    spec,
    demos: Sequence[Demonstration],
    *,
    task: str,
    seeds: Sequence[int] = (0,),
    config: ScenarioConfig | None = None,
    tolerances: Tolerances | None = None,
    demo_indices: Sequence[int] | None = None,
    on_fold=None,
) -> tuple[list[EpisodeResult], list[FitResult]]:
    """Leave-one-demo-out reproductions of a task's demos, offline.

    Parameters
    ----------
    spec : PolicySpec
        The policy (a new estimator is built and fitted per left-out demo).
    demos : sequence of Demonstration
        All demos of the task (at least 2).
    task : str
        Task name of the results.
    seeds : sequence of int
        Scenario seeds. The start is the demo's own first pose whatever the seed (like
        ``initial``); each fold is fitted once and its episode recorded once per seed.
    config : ScenarioConfig, optional
    tolerances : Tolerances, optional
    demo_indices : sequence of int, optional
        Leave out only these demos (default: each in turn).
    on_fold : callable, optional
        Called with the left-out demo's index after each fold (progress reporting).

    Returns
    -------
    episodes : list of EpisodeResult
        Scenario ``"heldout-demo"``, mode ``"offline"``, ordered by seed, then demo.
    fits : list of FitResult
        One per fold (trained on ``len(demos) - 1`` demos).

    Raises
    ------
    EvaluationError
        Fewer than 2 demos, or a demo index out of range.
    """
    demos = list(demos)
    if len(demos) < 2:
        raise EvaluationError(
            f"the {HELDOUT_SCENARIO!r} scenario needs at least 2 demos of task {task!r}, "
            f"got {len(demos)}"
        )
    idx = list(range(len(demos))) if demo_indices is None else [int(i) for i in demo_indices]
    bad = [i for i in idx if not 0 <= i < len(demos)]
    if bad:
        raise EvaluationError(
            f"demo index(es) {bad} out of range for task {task!r} with {len(demos)} demos"
        )
    by_demo: dict[int, list[EpisodeResult]] = {}
    fits = []
    for i in idx:
        train = [d for j, d in enumerate(demos) if j != i]
        policy, fit = fit_policy(spec, train, task=task)
        fits.append(fit)
        episodes = evaluate_offline(
            policy,
            demos,
            policy_name=spec.name,
            task=task,
            scenarios=("initial",),
            seeds=seeds,
            config=config,
            tolerances=tolerances,
            demo_indices=[i],
        )
        by_demo[i] = [dataclasses.replace(e, scenario=HELDOUT_SCENARIO) for e in episodes]
        if on_fold is not None:
            on_fold(i)
    episodes = [by_demo[i][k] for k in range(len(seeds)) for i in idx]
    return episodes, fits
