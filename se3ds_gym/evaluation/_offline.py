"""Fit a policy, and reproduce each demo in each scenario kinematically (the offline mode).

Offline, a reproduction is the kinematic rollout of the policy's twist
(:func:`se3ds_gym.rollout`) with the demo's time step and length.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Sequence

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation._scoring import (
    Tolerances,
    demo_dt,
    episode_result,
    mixing_weights,
    score_episode,
    task_attractor,
)
from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.evaluation.results import EpisodeResult, FitResult, Trajectory
from se3ds_gym.evaluation.scenarios import (
    ScenarioConfig,
    check_fitted_scenarios,
    scenario_start,
    spatial_extent,
)
from se3ds_gym.rollout import Displacement, rollout

__all__ = ["evaluate_offline", "fit_policy"]


def fit_policy(spec, demos: Sequence[Demonstration], *, task: str, sweep: bool = False):
    """Build ``spec``'s estimator, fit it on ``demos`` and time the fit.

    Parameters
    ----------
    spec : PolicySpec
    demos : sequence of Demonstration
    task : str
        Task name recorded in the result.
    sweep : bool
        Mark the result as a cost-sweep fit.

    Returns
    -------
    policy : fitted estimator
    fit : FitResult
    """
    policy = spec.make()
    t0 = time.perf_counter()
    policy.fit(list(demos))
    dt = time.perf_counter() - t0
    n_params = getattr(policy, "n_params_", None)
    if n_params is None:
        raise EvaluationError(f"policy {spec.name!r} has no n_params_ after fit")
    fit = FitResult(
        policy=spec.name,
        task=task,
        n_demos=len(demos),
        n_samples=int(sum(d.n_samples for d in demos)),
        fit_time_s=dt,
        n_params=int(n_params),
        sweep=sweep,
    )
    return policy, fit


class _FiniteOnly:
    """Ask the policy only about finite states; diverged batch members get a NaN twist.

    Policies validate their input and reject NaN, so without this one diverging member would
    abort the whole batch.
    """

    def __init__(self, policy):
        self.policy = policy

    def predict(self, pos, quat):
        ok = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1)
        lin = np.full(pos.shape, np.nan)
        ang = np.full(pos.shape, np.nan)
        if ok.any():
            v, w = self.policy.predict(pos[ok], quat[ok])
            lin[ok], ang[ok] = v, w
        return lin, ang


def evaluate_offline(
    policy,
    demos: Sequence[Demonstration],
    *,
    policy_name: str,
    task: str,
    scenarios: Sequence[str],
    seeds: Sequence[int] = (0,),
    config: ScenarioConfig | None = None,
    tolerances: Tolerances | None = None,
    demo_indices: Sequence[int] | None = None,
) -> list[EpisodeResult]:
    """Kinematic reproductions of each demo in each scenario and seed.

    Each demo is reproduced with its own mean time step and number of samples; demos with the
    same time step are rolled out as one batch.

    Parameters
    ----------
    policy : fitted estimator with ``predict(pos, quat)``
    demos : sequence of Demonstration
        The task's demos (the references, and the source of the offsets' scale).
    policy_name, task : str
        Labels of the results.
    scenarios : sequence of str
        Subset of :data:`FITTED_SCENARIOS` (``heldout-demo``: :func:`evaluate_heldout`).
    seeds : sequence of int
    config : ScenarioConfig, optional
    tolerances : Tolerances, optional
    demo_indices : sequence of int, optional
        Evaluate only these demos (default: all).

    Returns
    -------
    list of EpisodeResult
        Ordered by scenario, seed, demo.
    """
    scenarios = check_fitted_scenarios(scenarios, "evaluate_offline")
    config = ScenarioConfig() if config is None else config
    tol = Tolerances() if tolerances is None else tolerances
    idx = list(range(len(demos))) if demo_indices is None else list(demo_indices)
    extent = spatial_extent(demos)
    att = task_attractor(demos)
    starts = [
        scenario_start(demos, i, sc, seed=seed, task=task, config=config, extent=extent)
        for sc in scenarios
        for seed in seeds
        for i in idx
    ]
    # Every scenario and seed of demos with one time step is one batch; members without a push
    # get a no-op displacement (zero offset, identity rotation) at sample 0.
    groups: dict[float, list[int]] = defaultdict(list)
    for j, s in enumerate(starts):
        groups[round(demo_dt(demos[s.demo]), 12)].append(j)
    ident, zero = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
    trajs: dict[int, Trajectory] = {}
    guarded = _FiniteOnly(policy)
    for dt, members in groups.items():
        ss = [starts[j] for j in members]
        disp = None
        if any(s.perturb_step is not None for s in ss):
            none = [s.perturb_step is None for s in ss]
            disp = Displacement(
                np.array([0 if n else s.perturb_step for s, n in zip(ss, none, strict=True)]),
                np.stack([zero if n else s.perturb_pos for s, n in zip(ss, none, strict=True)]),
                np.stack([ident if n else s.perturb_quat for s, n in zip(ss, none, strict=True)]),
            )
        with np.errstate(over="ignore", invalid="ignore"):
            r = rollout(
                guarded,
                np.stack([s.pos0 for s in ss]),
                np.stack([s.quat0 for s in ss]),
                dt=dt,
                n_steps=max(demos[s.demo].n_samples for s in ss),
                displacement=disp,
            )
        for b, (j, s) in enumerate(zip(members, ss, strict=True)):
            n = demos[s.demo].n_samples
            trajs[j] = Trajectory(r.t[:n], r.pos[b, :n], r.quat[b, :n])
    out = []
    for j, s in enumerate(starts):
        d = demos[s.demo]
        scores = score_episode(trajs[j], d, att, extent=extent, tolerances=tol)
        out.append(
            episode_result(
                policy_name,
                task,
                "offline",
                s,
                d,
                trajs[j],
                scores,
                success=None,
                n_clipped=0,
                gamma=mixing_weights(policy, trajs[j]),
                start_attempt=0,
            )
        )
    return out
