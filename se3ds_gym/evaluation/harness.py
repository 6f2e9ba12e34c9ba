"""Fit a policy, reproduce each demo in each scenario, and score the reproductions.

Offline, a reproduction is the kinematic rollout of the policy's twist
(:func:`se3ds_gym.rollout`) with the demo's time step and length. In simulation it is the
closed loop of the policy and a registered env: ``reset`` with the scenario's start pose in
``options``, one ``step`` per control period with the predicted twist as the action, and the
executed end-effector path compared with the demo.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.evaluation.results import EpisodeResult, FitResult, Trajectory
from se3ds_gym.evaluation.scenarios import (
    ScenarioConfig,
    ScenarioStart,
    check_scenarios,
    scenario_start,
    spatial_extent,
)
from se3ds_gym.metrics import (
    dtw_path,
    final_pos_error,
    final_quat_error,
    quat_error,
    quat_error_dtw,
    time_to_converge,
)
from se3ds_gym.preprocessing import demo_attractor
from se3ds_gym.quaternion import rotvec_from_quat
from se3ds_gym.rollout import Displacement, rollout

__all__ = [
    "CommandedPush",
    "Tolerances",
    "evaluate_offline",
    "evaluate_sim",
    "fit_policy",
    "run_sim_episode",
    "score_episode",
    "task_attractor",
]


def task_attractor(demos: Sequence[Demonstration]) -> tuple[np.ndarray, np.ndarray]:
    """The task's goal pose: :func:`se3ds_gym.demo_attractor` of the demos.

    Returns
    -------
    pos_att : ndarray, shape (3,)
    quat_att : ndarray, shape (4,)
        wxyz, on the hemisphere of the first demo's end orientation.
    """
    return demo_attractor(demos)


@dataclass(frozen=True)
class Tolerances:
    """When a reproduction counts as converged to the attractor, or as diverged.

    Attributes
    ----------
    pos_fraction : float
        Convergence: position tolerance as a fraction of the demos' spatial extent.
    quat_rad : float
        Convergence: orientation tolerance on ``arccos(|q_att . q|)`` in rad (0.05 rad is a
        5.7 degree rotation).
    diverge_factor : float
        Divergence: the trajectory went further from the attractor than this many spatial
        extents (or left the finite numbers).
    """

    pos_fraction: float = 0.02
    quat_rad: float = 0.05
    diverge_factor: float = 10.0

    def __post_init__(self) -> None:
        for name in ("pos_fraction", "quat_rad", "diverge_factor"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"Tolerances.{name} must be a finite number > 0, got {v}")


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


def score_episode(
    traj: Trajectory,
    demo: Demonstration,
    attractor: tuple[np.ndarray, np.ndarray],
    *,
    extent: float,
    tolerances: Tolerances,
) -> dict:
    """The metrics of one reproduction compared with its demo.

    Parameters
    ----------
    traj : Trajectory
    demo : Demonstration
        The reference (same unit and frame).
    attractor : (ndarray (3,), ndarray (4,))
        The task's goal pose (:func:`task_attractor`).
    extent : float
        The task's :func:`spatial_extent`, scale of the tolerances.
    tolerances : Tolerances

    Returns
    -------
    dict
        The :data:`EPISODE_METRICS` and ``diverged``. A trajectory with non-finite samples
        has diverged, and its DTW and final position error are ``inf``, its angle errors and
        convergence time NaN; one that goes further than ``tolerances.diverge_factor * extent``
        from the attractor has diverged too, and keeps its (finite) metrics. The time-aligned
        quaternion error uses the first ``min(N, M)`` samples of both when the lengths differ
        (an episode that ended early in simulation).
    """
    finite = bool(np.all(np.isfinite(traj.pos)) and np.all(np.isfinite(traj.quat)))
    if not finite:
        return {
            "dtw": math.inf,
            "quat_error": math.nan,
            "quat_error_dtw": math.nan,
            "final_pos_error": math.inf,
            "final_quat_error": math.nan,
            "time_to_converge": math.nan,
            "diverged": True,
        }
    n = min(len(traj.t), demo.n_samples)
    far = float(np.max(np.linalg.norm(traj.pos - attractor[0], axis=1)))
    dtw, path = dtw_path(demo.pos, traj.pos)
    return {
        "dtw": dtw,
        "quat_error": quat_error(demo.quat[:n], traj.quat[:n]),
        "quat_error_dtw": quat_error_dtw(demo.pos, demo.quat, traj.pos, traj.quat, path=path),
        "final_pos_error": final_pos_error(traj.pos, attractor[0]),
        "final_quat_error": final_quat_error(traj.quat, attractor[1]),
        "time_to_converge": time_to_converge(
            traj.t,
            traj.pos,
            traj.quat,
            *attractor,
            pos_tol=tolerances.pos_fraction * extent,
            quat_tol=tolerances.quat_rad,
        ),
        "diverged": far > tolerances.diverge_factor * extent,
    }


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


def _gamma(policy, traj: Trajectory):
    fn = getattr(policy, "gamma", None)
    if fn is None or not (np.all(np.isfinite(traj.pos)) and np.all(np.isfinite(traj.quat))):
        return None
    return np.asarray(fn(traj.pos, traj.quat), dtype=np.float64)


def _demo_dt(d: Demonstration) -> float:
    return d.duration / (d.n_samples - 1)


def _episode(policy_name, task, mode, start: ScenarioStart, demo, traj, scores, **extra):
    return EpisodeResult(
        policy=policy_name,
        task=task,
        mode=mode,
        scenario=start.scenario,
        seed=start.seed,
        demo=start.demo,
        pos_unit=demo.pos_unit,
        perturb_step=start.perturb_step,
        trajectory=traj,
        **scores,
        **extra,
    )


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
        Subset of :data:`SCENARIOS`.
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
    scenarios = check_scenarios(scenarios)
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
        groups[round(_demo_dt(demos[s.demo]), 12)].append(j)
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
            _episode(
                policy_name,
                task,
                "offline",
                s,
                d,
                trajs[j],
                scores,
                success=None,
                n_clipped=0,
                gamma=_gamma(policy, trajs[j]),
                start_attempt=0,
            )
        )
    return out


# ---------------------------------------------------------------------------- simulation
class CommandedPush:
    """Push the hand in simulation by commanding the displacement as a twist.

    During the push the policy's action is replaced by the constant twist that moves the end
    effector by the scenario's offset in ``duration_s`` (longer if the action space cannot
    reach that speed); the controller executes it, and the policy then has to recover from
    wherever the hand ended up. It stands in for an external-wrench push.

    Parameters
    ----------
    duration_s : float
        Nominal duration of the push in s (> 0).
    """

    name = "commanded"

    def __init__(self, duration_s: float = 0.3):
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s}")
        self.duration_s = duration_s

    def describe(self) -> dict:
        """The push's settings for ``results.json``."""
        return {"kind": self.name, "duration_s": self.duration_s}

    def actions(self, dpos, dquat, dt: float, high: np.ndarray) -> np.ndarray:
        """The push's actions, shape (n, 6): a constant twist ``[v, omega]`` that moves by
        ``dpos`` and rotates by ``dquat`` (world frame) in ``n`` control periods of ``dt``."""
        twist = np.concatenate([np.asarray(dpos, float), rotvec_from_quat(dquat)])
        n = max(1, math.ceil(self.duration_s / dt - 1e-9))
        with np.errstate(divide="ignore", invalid="ignore"):
            need = np.nanmax(np.where(np.isfinite(high), np.abs(twist) / (n * dt) / high, 0.0))
        if need > 1.0:
            n = math.ceil(n * need)
        return np.tile(twist / (n * dt), (n, 1))


class WrenchPush:
    """Push the hand in simulation with an external force: the perturbation wrapper.

    Each ``perturbed`` episode runs inside :meth:`se3ds_gym.envs.HandPush.by_offset`: from
    the scenario's push step a force of ``force_n`` N along the scenario's position offset acts
    on the Panda hand until the hand has moved by the offset's length (or for at most
    ``max_duration_s``), the policy paused meanwhile; then the twist integration restarts from
    the pushed pose and the policy has to recover, as after a push on the real robot.

    Only the position part of the scenario's offset is applied: a torque on the hand also
    moves the grip site (with 120 N and 30-80 N m, a 5 cm / 20 degree offset gave 6-15 cm, in
    directions up to 90 degrees off), so the rotation part is left to :class:`CommandedPush`
    and to the offline scenario.

    Parameters
    ----------
    force_n : float
        Force magnitude, N (above the ~60 N the controller holds at its reference clamp).
    max_duration_s : float
        Longest push, s.
    """

    name = "wrench"

    def __init__(self, force_n: float = 120.0, max_duration_s: float = 1.0):
        if not force_n > 0:
            raise ValueError(f"force_n must be > 0 N, got {force_n}")
        if not max_duration_s > 0:
            raise ValueError(f"max_duration_s must be > 0 s, got {max_duration_s}")
        self.force_n = float(force_n)
        self.duration_s = float(max_duration_s)

    def describe(self) -> dict:
        """The push's settings for ``results.json``."""
        return {"kind": self.name, "force_n": self.force_n, "max_duration_s": self.duration_s}

    def check_env(self, env) -> None:
        """Raise :class:`EvaluationError` unless ``env`` can be pushed by a wrench."""
        if not hasattr(env.unwrapped, "set_hand_wrench"):
            raise EvaluationError(
                f"the wrench push needs a se3ds_gym TwistPandaEnv, got "
                f"{type(env.unwrapped).__name__}; use CommandedPush (--push commanded)"
            )

    def wrap(self, env, start: ScenarioStart):
        """``env`` wrapped in the push of this episode's start."""
        from se3ds_gym.envs.perturbation import HandPush

        self.check_env(env)
        return HandPush.by_offset(
            env, start.perturb_pos, start_step=start.perturb_step - 1,
            force_n=self.force_n, max_duration_s=self.duration_s,
        )  # fmt: skip


def _default_unreachable() -> tuple[type[BaseException], ...]:
    try:
        from se3ds_gym.envs import UnreachablePoseError
    except (ImportError, AttributeError):
        return ()
    return (UnreachablePoseError,)


def _env_seed(seed: int, task: str, demo: int) -> int:
    import zlib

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
    push: CommandedPush | WrenchPush | None = None,
):
    """One closed-loop episode of ``n_samples`` observations (``n_samples - 1`` steps).

    The episode runs for the demo's duration even when the env reports ``terminated`` (the
    se3ds-gym envs terminate on task success, while their demos go on to the end pose), so
    that the executed path is compared with the whole demo; it stops early only when the env
    truncates or the policy returns a non-finite twist.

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
        if hasattr(push, "wrap"):
            env = push.wrap(env, start)
        else:
            acts = push.actions(start.perturb_pos, start.perturb_quat, dt, np.maximum(-low, high))
            pushes = {start.perturb_step - 1 + j: a for j, a in enumerate(acts)}
    obs, info = env.reset(seed=env_seed, options={"eef_pos": start.pos0, "eef_quat": start.quat0})
    pos = np.full((n_samples, 3), np.nan)
    quat = np.full((n_samples, 4), np.nan)
    pos[0], quat[0] = _obs_pose(obs)
    reported = "is_success" in info
    success = bool(info.get("is_success", False))
    n_clipped = 0
    k_last = 0
    for k in range(n_samples - 1):
        if k in pushes:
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
        k_last = k + 1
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
    push: CommandedPush | WrenchPush | None = None,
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
        ``reset(options={"eef_pos", "eef_quat"})``; ``env.unwrapped.dt``).
    demos : sequence of Demonstration
        Sampled at the env's control period.
    push : WrenchPush or CommandedPush, optional
        How the ``perturbed`` scenario pushes the hand (default ``WrenchPush()``, the
        perturbation wrapper).
    on_episode : callable, optional
        Called with each result as it is produced (progress reporting).
    unreachable : tuple of exception types, optional
        What ``reset`` raises for an unreachable start pose (default: the se3ds-gym envs'
        ``UnreachablePoseError``).
    max_attempts : int
        Start-pose draws per episode before giving up (raises the last error).

    Other parameters are those of :func:`evaluate_offline`.
    """
    scenarios = check_scenarios(scenarios)
    config = ScenarioConfig() if config is None else config
    tol = Tolerances() if tolerances is None else tolerances
    push = WrenchPush() if push is None else push
    if "perturbed" in scenarios and hasattr(push, "check_env"):
        push.check_env(env)
    idx = list(range(len(demos))) if demo_indices is None else list(demo_indices)
    dt = float(env.unwrapped.dt)
    for i in idx:
        if abs(_demo_dt(demos[i]) - dt) > 1e-6 * dt:
            raise EvaluationError(
                f"{task}: demo {i} is sampled every {_demo_dt(demos[i]):.6g} s but the env's "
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
                e = _episode(
                    policy_name,
                    task,
                    "sim",
                    s,
                    demos[i],
                    traj,
                    scores,
                    success=success,
                    n_clipped=n_clipped,
                    gamma=_gamma(policy, traj),
                    start_attempt=attempt,
                )
                out.append(e)
                if on_episode is not None:
                    on_episode(e)
    return out
