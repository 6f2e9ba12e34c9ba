"""Reproduce demos in closed loop with a registered env (the sim mode), scored like offline.

A reproduction is the closed loop of the policy and the env: ``reset`` with the scenario's
start pose in ``options``, one ``step`` per control period with the predicted twist as the
action, and the executed end-effector path compared with the demo. The ``perturbed``
scenario's push is a :class:`~se3ds_gym.evaluation.SimPush`; the steps it takes are added to
the episode, so that the policy acts for the demo's duration in every scenario. The env's
``reset`` seed of an
episode depends only on the scenario seed, the task and the demo, so that every policy meets
the same env.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation._pushes import SimPush, WrenchPush, check_push
from se3ds_gym.evaluation._scoring import (
    Tolerances,
    demo_dt,
    episode_result,
    mixing_weights,
    score_episode,
    task_attractor,
)
from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.evaluation.results import EpisodeResult, Trajectory
from se3ds_gym.evaluation.scenarios import (
    ScenarioConfig,
    ScenarioStart,
    check_fitted_scenarios,
    scenario_start,
    spatial_extent,
)

__all__ = ["evaluate_sim", "run_sim_episode"]


def _default_unreachable() -> tuple[type[BaseException], ...]:
    try:
        from se3ds_gym.envs import UnreachablePoseError
    except (ImportError, AttributeError):
        return ()
    return (UnreachablePoseError,)


def _env_seed(seed: int, task: str, demo: int) -> int:
    """The env's ``reset`` seed for one episode: depends only on the scenario seed, the task
    name and the demo's index (the same for every policy, scenario and start attempt)."""
    return int(np.random.SeedSequence([seed, zlib.crc32(task.encode()), demo]).generate_state(1)[0])


def _obs_pose(obs):
    return (
        np.asarray(obs["eef_pos"], dtype=np.float64).copy(),
        np.asarray(obs["eef_quat"], dtype=np.float64).copy(),
    )


def run_sim_episode(
    policy,
    env,
    start: ScenarioStart,
    n_samples: int,
    *,
    env_seed: int,
    push: SimPush | None = None,
):
    """One closed-loop episode in which the policy acts ``n_samples - 1`` times.

    The episode runs for the demo's duration even when the env reports ``terminated`` (the
    se3ds-gym envs terminate on task success, while their demos go on to the end pose), so
    that the executed path is compared with the whole demo; it stops early only when the env
    truncates or the policy returns a non-finite twist.

    Steps that belong to the push are not counted in that duration: the ones whose action
    the push replaces (:meth:`SimPush.apply`) and the ones in which the env executed a zero
    twist instead of the action (``info["policy_paused"]``, the paused policy of
    :class:`~se3ds_gym.envs.HandPush`). The offline ``perturbed`` scenario displaces the state
    between two samples; in simulation the push takes time, and without this a push would
    also shorten the time the policy has for the task, by up to a second (the wrench push's
    longest duration). The episode then has ``n_samples`` plus that many observations, at
    most ``2 n_samples - 1`` (a push that never ends is cut off there).

    Parameters
    ----------
    policy : fitted estimator with ``predict(pos, quat)``
    env : gymnasium.Env
        As for :func:`evaluate_sim`; its step limit, if any, must allow
        ``2 (n_samples - 1)`` steps when the episode is pushed.
    start : ScenarioStart
    n_samples : int
        Observations of the episode without the push's steps.
    env_seed : int
        Seed of ``env.reset``.
    push : SimPush, optional
        Required when ``start`` has a push; :meth:`SimPush.apply` gives the env to step and
        the actions that replace the policy's.

    Returns
    -------
    traj : Trajectory
        The executed end-effector path (observations, the env's frame and unit).
    success : bool or None
        Whether ``info["is_success"]`` was true at some step (None if the env does not say).
    n_clipped : int
        Steps whose action had to be clipped to the action space.
    """
    dt = float(env.unwrapped.dt)
    low = np.asarray(env.action_space.low, dtype=np.float64)
    high = np.asarray(env.action_space.high, dtype=np.float64)
    pushes: dict[int, np.ndarray] = {}
    if start.perturb_step is not None:
        if push is None:
            raise EvaluationError("the perturbed scenario in simulation needs a push")
        env, pushes = check_push(push).apply(env, start)
    obs, info = env.reset(seed=env_seed, options={"eef_pos": start.pos0, "eef_quat": start.quat0})
    n_policy = n_samples - 1
    max_steps = 2 * n_policy if start.perturb_step is not None else n_policy
    pos = np.full((max_steps + 1, 3), np.nan)
    quat = np.full((max_steps + 1, 4), np.nan)
    pos[0], quat[0] = _obs_pose(obs)
    reported = "is_success" in info
    success = bool(info.get("is_success", False))
    n_clipped = 0
    k_last = 0
    k = 0
    while n_policy > 0 and k < max_steps:
        replaced = k in pushes
        if replaced:
            action = pushes[k]
        else:
            v, w = policy.predict(pos[k], quat[k])
            action = np.concatenate([np.ravel(v), np.ravel(w)])
        if not np.all(np.isfinite(action)):
            k_last = k + 1  # leave sample k + 1 NaN: the episode is scored as diverged
            break
        clipped = np.clip(action, low, high)
        n_clipped += int(np.any(clipped != action))
        obs, _, _terminated, truncated, info = env.step(clipped.astype(env.action_space.dtype))
        pos[k + 1], quat[k + 1] = _obs_pose(obs)
        k += 1
        k_last = k
        if not (replaced or info.get("policy_paused", False)):
            n_policy -= 1
        reported = reported or "is_success" in info
        success = success or bool(info.get("is_success", False))
        if truncated:
            break
    t = dt * np.arange(k_last + 1)
    traj = Trajectory(t, pos[: k_last + 1], quat[: k_last + 1])
    return traj, (success if reported else None), n_clipped


def evaluate_sim(
    policy,
    env,
    demos: Sequence[Demonstration],
    *,
    policy_name: str,
    task: str,
    scenarios: Sequence[str],
    seeds: Sequence[int] = (0,),
    config: ScenarioConfig | None = None,
    tolerances: Tolerances | None = None,
    demo_indices: Sequence[int] | None = None,
    push: SimPush | None = None,
    on_episode: Callable[[EpisodeResult], None] | None = None,
    unreachable: tuple[type[BaseException], ...] | None = None,
    max_attempts: int = 10,
) -> list[EpisodeResult]:
    """Closed-loop reproductions of demos in a simulated env, scored like the offline ones.

    A start pose the env cannot reach (``reset`` raises one of ``unreachable``) is replaced by
    another offset of the same size (``scenario_start(..., attempt=k)``), up to
    ``max_attempts`` draws; ``EpisodeResult.start_attempt`` records which draw was used.

    Parameters
    ----------
    policy : fitted estimator
        Fitted on demos in the env's unit and frame (the shipped datasets: metres, world).
    env : gymnasium.Env
        A se3ds-gym env (Dict observation with ``eef_pos``, ``eef_quat``; twist action;
        ``reset(options={"eef_pos", "eef_quat"})``; ``env.unwrapped.dt``), with a step
        limit, if any, of at least twice the longest demo (see :func:`run_sim_episode`).
    demos : sequence of Demonstration
        Sampled at the env's control period.
    push : SimPush, optional
        How the ``perturbed`` scenario pushes the hand (default ``WrenchPush()``, the
        perturbation wrapper; :class:`CommandedPush` commands the displacement instead).
    on_episode : callable, optional
        Called with each result as it is produced (progress reporting).
    unreachable : tuple of exception types, optional
        What ``reset`` raises for an unreachable start pose (default: the se3ds-gym envs'
        ``UnreachablePoseError``).
    max_attempts : int
        Start-pose draws per episode before giving up (raises the last error).

    Other parameters are those of :func:`evaluate_offline`.
    """
    scenarios = check_fitted_scenarios(scenarios, "evaluate_sim")
    config = ScenarioConfig() if config is None else config
    tol = Tolerances() if tolerances is None else tolerances
    push = WrenchPush() if push is None else check_push(push)
    if "perturbed" in scenarios:
        push.check_env(env)
    idx = list(range(len(demos))) if demo_indices is None else list(demo_indices)
    dt = float(env.unwrapped.dt)
    for i in idx:
        if abs(demo_dt(demos[i]) - dt) > 1e-6 * dt:
            raise EvaluationError(
                f"{task}: demo {i} is sampled every {demo_dt(demos[i]):.6g} s but the env's "
                f"control period is {dt:.6g} s; resample the demos to the env's period"
            )
    if unreachable is None:
        unreachable = _default_unreachable()
    extent = spatial_extent(demos)
    att = task_attractor(demos)
    out = []
    for scenario in scenarios:
        for seed in seeds:
            for i in idx:
                for attempt in range(max_attempts):
                    s = scenario_start(
                        demos,
                        i,
                        scenario,
                        seed=seed,
                        task=task,
                        config=config,
                        extent=extent,
                        attempt=attempt,
                    )
                    try:
                        traj, success, n_clipped = run_sim_episode(
                            policy,
                            env,
                            s,
                            demos[i].n_samples,
                            env_seed=_env_seed(seed, task, i),
                            push=push,
                        )
                        break
                    except unreachable:
                        if scenario == "initial" or attempt + 1 == max_attempts:
                            raise
                scores = score_episode(traj, demos[i], att, extent=extent, tolerances=tol)
                e = episode_result(
                    policy_name,
                    task,
                    "sim",
                    s,
                    demos[i],
                    traj,
                    scores,
                    success=success,
                    n_clipped=n_clipped,
                    gamma=mixing_weights(policy, traj),
                    start_attempt=attempt,
                )
                out.append(e)
                if on_episode is not None:
                    on_episode(e)
    return out
