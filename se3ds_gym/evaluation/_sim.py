"""Reproduce demos in closed loop with a registered env (the sim mode), scored like offline.

A reproduction is the closed loop of the policy and the env: ``reset`` with the scenario's
start pose in ``options``, one ``step`` per control period with the predicted twist as the
action, and the executed end-effector path compared with the demo. The ``perturbed``
scenario's push is a :class:`~se3ds_gym.evaluation.SimPush`; the steps it takes are added to
the episode, so that the policy acts for the demo's duration in every scenario. The env's
``reset`` seed of an
episode depends only on the scenario seed, the task and the demo, so that every policy meets
the same env.

Goal-conditioned envs (a ``GoalEnv`` observation: ``observation``, ``achieved_goal``,
``desired_goal``) are read through their ``observation_slices``. The paper's scenarios run
them at their plain goal (``reset(options={"desired_goal": default_goal})``: the plain task);
the ``new-goal`` scenario lets the env draw the episode's goal at the reset (after its other
draws, from the same seed) and moves the policy to the hand pose the goal asks for
(``policy.with_attractor(*env.unwrapped.goal_eef_pose(goal))``); its reference
``new-goal-unmoved`` runs the same episode with the policy as fitted. Both are scored against
that hand pose (final errors, convergence) and by the env's success for the drawn goal.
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
    NEW_GOAL_SCENARIO,
    UNMOVED_SCENARIO,
    ScenarioConfig,
    ScenarioStart,
    check_fitted_scenarios,
    scenario_start,
    sim_scenarios,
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


def goal_env(env):
    """``env.unwrapped`` when its observation is a goal dictionary (the ``GoalEnv`` API:
    ``observation``, ``achieved_goal``, ``desired_goal``), else None."""
    from gymnasium import spaces

    u = env.unwrapped
    space = getattr(u, "observation_space", None)
    if isinstance(space, spaces.Dict) and "desired_goal" in space.spaces:
        return u
    return None


def _pose_reader(env) -> Callable:
    """``read(obs) -> (pos (3,), quat (4,))``: the end-effector pose of an observation."""
    goal = goal_env(env)
    if goal is None:
        return _obs_pose
    where = getattr(goal, "observation_slices", None)
    if not isinstance(where, dict) or not {"eef_pos", "eef_quat"} <= set(where):
        raise EvaluationError(
            f"{type(goal).__name__}: a goal env needs observation_slices with eef_pos and "
            "eef_quat to be simulated"
        )
    pos_at, quat_at = where["eef_pos"], where["eef_quat"]

    def read(obs):
        vec = np.asarray(obs["observation"], dtype=np.float64)
        return vec[pos_at].copy(), vec[quat_at].copy()

    return read


#: The scenarios that start at the demo's first pose without a push (nothing to draw again).
_FIRST_POSE_STARTS = ("initial", NEW_GOAL_SCENARIO, UNMOVED_SCENARIO)


class _GoalMove:
    """``adapt(env)`` of a new-goal episode: after the reset, reads the goal the env drew and
    the hand pose it asks for, and gives the policy moved there (or, ``move=False``, as it
    is)."""

    def __init__(self, policy, *, move: bool):
        self.policy = policy
        self.move = move
        self.goal: np.ndarray | None = None
        self.pose: tuple[np.ndarray, np.ndarray] | None = None
        self.used = policy

    def __call__(self, env):
        u = goal_env(env)
        self.goal = np.asarray(u.desired_goal, dtype=np.float64).copy()
        pos, quat = u.goal_eef_pose(self.goal)
        self.pose = (np.asarray(pos, dtype=np.float64), np.asarray(quat, dtype=np.float64))
        self.used = self.policy.with_attractor(*self.pose) if self.move else self.policy
        return self.used


def run_sim_episode(
    policy,
    env,
    start: ScenarioStart,
    n_samples: int,
    *,
    env_seed: int,
    push: SimPush | None = None,
    options: dict | None = None,
    adapt: Callable | None = None,
    observer: Callable | None = None,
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
    options : dict, optional
        More ``reset`` options besides the start pose (a goal env's ``desired_goal``).
    adapt : callable, optional
        ``adapt(env) -> policy``, called once after the reset: the policy to run instead
        (the new-goal scenario moves it to the goal the env drew).
    observer : callable, optional
        ``observer(k, env)`` after the reset (``k = 0``) and after each step (``k`` the
        observation's index); renders the filmstrips (:class:`._film.FrameRecorder`).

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
    read = _pose_reader(env)
    reset_options = {"eef_pos": start.pos0, "eef_quat": start.quat0, **(options or {})}
    obs, info = env.reset(seed=env_seed, options=reset_options)
    if adapt is not None:
        policy = adapt(env)
    if observer is not None:
        observer(0, env)
    n_policy = n_samples - 1
    max_steps = 2 * n_policy if start.perturb_step is not None else n_policy
    pos = np.full((max_steps + 1, 3), np.nan)
    quat = np.full((max_steps + 1, 4), np.nan)
    pos[0], quat[0] = read(obs)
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
        pos[k + 1], quat[k + 1] = read(obs)
        k += 1
        k_last = k
        if observer is not None:
            observer(k, env)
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
    move_to_goal: bool | None = None,
    recorder: Callable | None = None,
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
        A se3ds-gym env (Dict observation with ``eef_pos``, ``eef_quat``, or a goal env's
        ``observation`` vector with its ``observation_slices``; twist action;
        ``reset(options={"eef_pos", "eef_quat"})``; ``env.unwrapped.dt``), with a step
        limit, if any, of at least twice the longest demo (see :func:`run_sim_episode`).
    demos : sequence of Demonstration
        Sampled at the env's control period.
    scenarios : sequence of str
        Subset of ``initial``, ``unmodeled``, ``perturbed`` and ``new-goal`` (a goal env
        with place goals only: ``env.unwrapped.place_goal``). ``new-goal`` gives the episodes
        ``new-goal`` (the policy moved; only when it can be) and ``new-goal-unmoved``, in
        that order (:func:`~se3ds_gym.evaluation.scenarios.sim_scenarios`).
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
    move_to_goal : bool, optional
        Whether the new-goal scenario moves the policy (``policy.with_attractor``); default:
        whether it has ``with_attractor``. True for a policy without it raises.
    recorder : callable, optional
        ``recorder(k, env)``, the ``observer`` of the first episode (a filmstrip's
        :class:`._film.FrameRecorder`).

    Other parameters are those of :func:`evaluate_offline`.
    """
    scenarios = check_fitted_scenarios(scenarios, "evaluate_sim", new_goal=True)
    config = ScenarioConfig() if config is None else config
    tol = Tolerances() if tolerances is None else tolerances
    push = WrenchPush() if push is None else check_push(push)
    if "perturbed" in scenarios:
        push.check_env(env)
    movable = hasattr(policy, "with_attractor")
    move_to_goal = movable if move_to_goal is None else bool(move_to_goal)
    goal = goal_env(env)
    if NEW_GOAL_SCENARIO in scenarios:
        if goal is None or not getattr(goal, "place_goal", False):
            raise EvaluationError(
                f"{task}: the {NEW_GOAL_SCENARIO!r} scenario needs a goal env whose goals say "
                f"where the hand ends (place_goal); {type(env.unwrapped).__name__} is not one"
            )
        if move_to_goal and not movable:
            raise EvaluationError(
                f"{policy_name}: cannot be moved to a goal (no with_attractor method)"
            )
    plain_goal = None if goal is None else {"desired_goal": np.asarray(goal.default_goal, float)}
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
    episodes = sim_scenarios(scenarios, place_goal=goal is not None, moves=move_to_goal)
    for scenario in episodes:
        for seed in seeds:
            for i in idx:
                new_goal = scenario in (NEW_GOAL_SCENARIO, UNMOVED_SCENARIO)
                observer, recorder = recorder, None  # the first episode only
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
                    chosen = _GoalMove(policy, move=scenario == NEW_GOAL_SCENARIO)
                    try:
                        traj, success, n_clipped = run_sim_episode(
                            policy,
                            env,
                            s,
                            demos[i].n_samples,
                            env_seed=_env_seed(seed, task, i),
                            push=push,
                            options=None if new_goal else plain_goal,
                            adapt=chosen if new_goal else None,
                            observer=observer,
                        )
                        break
                    except unreachable:
                        # Only an offset start can be drawn again.
                        if scenario in _FIRST_POSE_STARTS or attempt + 1 == max_attempts:
                            raise
                goal_pose = chosen.pose if new_goal else att
                scores = score_episode(traj, demos[i], goal_pose, extent=extent, tolerances=tol)
                extra = {}
                if new_goal:
                    extra = {
                        "desired_goal": tuple(float(x) for x in chosen.goal),
                        "goal_pose": tuple(float(x) for x in np.concatenate(chosen.pose)),
                    }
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
                    gamma=mixing_weights(chosen.used, traj),
                    start_attempt=attempt,
                    **extra,
                )
                out.append(e)
                if on_episode is not None:
                    on_episode(e)
    return out
