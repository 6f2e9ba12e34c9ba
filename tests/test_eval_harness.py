"""The harness: offline and simulated reproductions scored against their demos."""

from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from eval_doubles import (
    ExplodingDS,
    FakeUnreachableError,
    KinematicPoseEnv,
    LinearPoseDS,
    NaNBeyond,
    ReplayPolicy,
    synthetic_demos,
)

from se3ds_gym import quat_conjugate, quat_multiply, rotation_angle
from se3ds_gym.evaluation import (
    CommandedPush,
    EpisodeResult,
    EvaluationError,
    FitResult,
    SimPush,
    Tolerances,
    Trajectory,
    WrenchPush,
    evaluate_offline,
    evaluate_sim,
    format_summary_table,
    run_sim_episode,
    scenario_start,
    score_episode,
    spatial_extent,
    summarize,
    task_attractor,
    task_scores,
)

ALL = ("initial", "unmodeled", "perturbed")


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=40)


@pytest.fixture(scope="module")
def linear(demos):
    return LinearPoseDS().fit(demos)


def test_replay_of_the_demo_scores_zero_and_offsets_cost(demos):
    eps = evaluate_offline(
        ReplayPolicy().fit(demos),
        demos,
        policy_name="replay",
        task="t",
        scenarios=ALL,
        demo_indices=[0],
    )
    by = {e.scenario: e for e in eps}
    assert by["initial"].dtw == pytest.approx(0.0, abs=1e-9)
    assert by["initial"].quat_error == pytest.approx(0.0, abs=1e-7)
    assert by["initial"].quat_error_dtw == pytest.approx(0.0, abs=1e-7)
    assert by["unmodeled"].dtw > 1.0 and by["unmodeled"].quat_error > 0.05
    assert by["perturbed"].dtw > 0.1
    # The push is visible in the trajectory at its step, and the replay ends at the goal.
    e = by["perturbed"]
    k = e.perturb_step
    jump = np.linalg.norm(e.trajectory.pos[k] - e.trajectory.pos[k - 1])
    assert jump > 0.5 * 0.2 * spatial_extent(demos)
    np.testing.assert_allclose(by["initial"].trajectory.pos, demos[0].pos, atol=1e-12)


def test_offline_results_are_complete_ordered_and_reproducible(demos, linear):
    a = evaluate_offline(linear, demos, policy_name="lin", task="t", scenarios=ALL, seeds=[0, 1])
    b = evaluate_offline(linear, demos, policy_name="lin", task="t", scenarios=ALL, seeds=[0, 1])
    assert [(e.scenario, e.seed, e.demo) for e in a] == [
        (sc, s, i) for sc in ALL for s in (0, 1) for i in range(3)
    ]
    for x, y in zip(a, b, strict=True):
        assert repr(x.row()) == repr(y.row())  # repr: NaN == NaN
        np.testing.assert_array_equal(x.trajectory.pos, y.trajectory.pos)
    for e in a:
        assert e.trajectory.pos.shape == (40, 3) and e.trajectory.t[1] == pytest.approx(0.05)
        assert not e.diverged and e.mode == "offline" and e.success is None
        assert e.gamma.shape == (40, 2)
    # initial does not depend on the seed; unmodeled does.
    init = [e for e in a if e.scenario == "initial"]
    assert init[0].dtw == init[3].dtw
    unm = [e for e in a if e.scenario == "unmodeled"]
    assert unm[0].dtw != unm[3].dtw


def test_batching_does_not_change_results(demos, linear):
    full = evaluate_offline(linear, demos, policy_name="lin", task="t", scenarios=ALL)
    one = evaluate_offline(
        linear, demos, policy_name="lin", task="t", scenarios=["perturbed"], demo_indices=[2]
    )
    ref = next(e for e in full if e.scenario == "perturbed" and e.demo == 2)
    np.testing.assert_allclose(one[0].trajectory.pos, ref.trajectory.pos, rtol=0, atol=1e-12)
    assert one[0].dtw == pytest.approx(ref.dtw, rel=1e-12)


def test_demos_of_different_lengths_and_steps(linear):
    d = synthetic_demos(n_demos=2, n_samples=30) + synthetic_demos(
        n_demos=1, n_samples=50, dt=0.02, seed=1
    )
    eps = evaluate_offline(linear, d, policy_name="lin", task="t", scenarios=["perturbed"])
    assert [len(e.trajectory.t) for e in eps] == [30, 30, 50]
    assert eps[2].trajectory.t[1] == pytest.approx(0.02)
    assert [e.perturb_step for e in eps] == [9, 9, 15]


def test_diverging_policy_is_flagged_and_does_not_stop_the_batch(demos):
    eps = evaluate_offline(
        ExplodingDS().fit(demos), demos, policy_name="x", task="t", scenarios=["initial"]
    )
    assert all(e.diverged for e in eps) and all(e.dtw > 1e3 for e in eps)
    # NaN for one member only: that member is diverged with inf / NaN metrics, others not.
    # Demo 2 starts 1 m higher, where the policy breaks down (z > 1).
    d = [*demos[:2], demos[2].replace(pos=demos[2].pos + np.array([0.0, 0.0, 1.0]))]
    pol = NaNBeyond(limit=1.0, axis=2).fit(d)
    eps = evaluate_offline(pol, d, policy_name="nan", task="t", scenarios=["initial"])
    bad = [e for e in eps if e.diverged]
    good = [e for e in eps if not e.diverged]
    assert [e.demo for e in bad] == [2] and len(good) == 2
    for e in bad:
        assert math.isinf(e.dtw) and math.isnan(e.quat_error) and e.gamma is None
    for e in good:
        assert np.isfinite(e.dtw)


def test_score_is_sign_invariant(demos):
    d = demos[0]
    att = task_attractor(demos)
    traj = Trajectory(d.t, d.pos + 0.01, d.quat)
    flip = np.where((np.arange(d.n_samples) % 3 == 0)[:, None], -d.quat, d.quat)
    a = score_episode(traj, d, att, extent=1.0, tolerances=Tolerances())
    b = score_episode(
        Trajectory(d.t, d.pos + 0.01, flip), d, att, extent=1.0, tolerances=Tolerances()
    )
    c = score_episode(traj, d, (att[0], -att[1]), extent=1.0, tolerances=Tolerances())
    for k in a:
        assert a[k] == pytest.approx(b[k], abs=1e-7) and a[k] == pytest.approx(c[k], abs=1e-7)


def test_time_to_converge_and_final_errors(demos, linear):
    long = synthetic_demos(n_demos=3, n_samples=200)
    pol = LinearPoseDS().fit(long)
    eps = evaluate_offline(pol, long, policy_name="lin", task="t", scenarios=["initial"])
    for e in eps:
        assert e.final_pos_error < 0.02 * spatial_extent(long)
        assert 0 < e.time_to_converge < long[0].duration
    short = evaluate_offline(
        pol,
        synthetic_demos(n_demos=3, n_samples=5),
        policy_name="lin",
        task="t",
        scenarios=["initial"],
    )
    assert all(math.isnan(e.time_to_converge) for e in short)


def _ep(task, scenario, dtw, q, policy="p", seed=0, demo=0, diverged=False, success=None, n_ref=10):
    t = np.zeros(1)
    return EpisodeResult(
        policy=policy,
        task=task,
        mode="offline",
        scenario=scenario,
        seed=seed,
        demo=demo,
        pos_unit="cm",
        dtw=dtw,
        n_ref_samples=n_ref,
        quat_error=q,
        quat_error_dtw=q,
        final_pos_error=1.0,
        final_quat_error=0.1,
        time_to_converge=2.0,
        diverged=diverged,
        success=success,
        perturb_step=None,
        n_clipped=0,
        start_attempt=0,
        trajectory=Trajectory(t, np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]])),
    )


def test_task_scores_use_mean_dtw_and_median_quat_error():
    eps = [
        _ep("a", "initial", d, q, demo=i)
        for i, (d, q) in enumerate([(1.0, 0.1), (2.0, 0.5), (9.0, 0.2)])
    ]
    (s,) = task_scores(eps)
    assert s.dtw == pytest.approx(4.0) and s.quat_error == pytest.approx(0.2)
    assert s.n_episodes == 3 and s.converged_fraction == 1.0 and s.success_rate is None
    # A diverged episode's NaN angle counts as the worst, not as missing.
    eps.append(_ep("a", "initial", math.inf, math.nan, demo=3, diverged=True))
    (s,) = task_scores(eps)
    assert math.isinf(s.dtw) and s.quat_error == pytest.approx(0.35) and s.n_diverged == 1


def test_summary_is_across_task_scores():
    eps = []
    for k, task in enumerate("abcde"):
        eps += [_ep(task, "initial", 10.0 * (k + 1), 0.01 * (k + 1), demo=i) for i in range(2)]
    fits = [FitResult("p", t, 2, 100, 0.5 + k, 10 * (k + 1)) for k, t in enumerate("abcde")]
    fits.append(FitResult("p", "a", 2, 50, 99.0, 1, sweep=True))
    (r,) = summarize(eps, fits)
    assert (r.dtw_mean, r.dtw_median, r.dtw_q1, r.dtw_q3) == pytest.approx((30, 30, 20, 40))
    assert r.quat_error_median == pytest.approx(0.03)
    assert r.n_tasks == 5 and r.n_episodes == 10
    assert r.fit_time_s == pytest.approx(2.5) and r.n_params == pytest.approx(30)


# ------------------------------------------------------------------------------ simulation
def test_sim_episode_on_an_exact_env_matches_the_offline_rollout(demos, linear):
    env = KinematicPoseEnv(dt=0.05)
    off = evaluate_offline(linear, demos, policy_name="lin", task="t", scenarios=["unmodeled"])
    sim = evaluate_sim(linear, env, demos, policy_name="lin", task="t", scenarios=["unmodeled"])
    for a, b in zip(off, sim, strict=True):
        assert b.mode == "sim" and b.success is not None and b.n_clipped == 0
        np.testing.assert_allclose(b.trajectory.pos, a.trajectory.pos, atol=1e-9)
        assert b.dtw == pytest.approx(a.dtw, rel=1e-6)


def test_commanded_push_displaces_by_the_offset(demos):
    class Still:
        def predict(self, pos, quat):
            return np.zeros(3), np.zeros(3)

    env = KinematicPoseEnv(dt=0.05, max_lin=10.0, max_ang=10.0)
    s = scenario_start(demos, 0, "perturbed", seed=0, task="t")
    traj, _, _ = run_sim_episode(Still(), env, s, 40, env_seed=0, push=CommandedPush(0.3))
    k = s.perturb_step
    n_push = 6  # 0.3 s at 0.05 s
    np.testing.assert_allclose(traj.pos[k - 1], demos[0].pos[0])
    np.testing.assert_allclose(
        traj.pos[k - 1 + n_push], demos[0].pos[0] + s.perturb_pos, atol=1e-12
    )
    rel = quat_multiply(traj.quat[-1], quat_conjugate(demos[0].quat[0]))
    assert rotation_angle(rel) == pytest.approx(np.deg2rad(20.0), abs=1e-9)
    # With tight action bounds the push takes longer but still arrives, without clipping.
    env = KinematicPoseEnv(dt=0.05, max_lin=0.01, max_ang=10.0)
    traj, _, n_clipped = run_sim_episode(Still(), env, s, 200, env_seed=0, push=CommandedPush(0.3))
    np.testing.assert_allclose(traj.pos[-1], demos[0].pos[0] + s.perturb_pos, atol=1e-12)
    assert n_clipped == 0


def test_a_push_is_anything_with_the_sim_push_protocol(demos):
    """The sim loop uses only describe, check_env and apply: a user-defined push that holds
    the hand still (zero twist) for three steps from the push step replaces exactly those
    actions, and an object without the protocol is rejected by name."""

    class Hold:
        def describe(self):
            return {"kind": "hold"}

        def check_env(self, env):
            pass

        def apply(self, env, start):
            return env, {start.perturb_step - 1 + j: np.zeros(6) for j in range(3)}

    assert isinstance(Hold(), SimPush)
    assert isinstance(CommandedPush(), SimPush) and isinstance(WrenchPush(), SimPush)
    env = KinematicPoseEnv(dt=0.05, max_lin=10.0, max_ang=10.0)
    lin = LinearPoseDS().fit(demos)
    s = scenario_start(demos, 0, "perturbed", seed=0, task="t")
    held, _, _ = run_sim_episode(lin, env, s, 40, env_seed=0, push=Hold())
    k = s.perturb_step
    free, _, _ = run_sim_episode(lin, env, replace(s, perturb_step=None), 40, env_seed=0)
    np.testing.assert_array_equal(held.pos[:k], free.pos[:k])
    np.testing.assert_array_equal(held.pos[k - 1 : k + 3], np.repeat(held.pos[k - 1 : k], 4, 0))
    assert not np.allclose(held.pos[k + 3], held.pos[k + 2])

    class DescribeOnly:
        def describe(self):
            return {}

    with pytest.raises(TypeError, match=r"expected a SimPush.*without check_env, apply"):
        run_sim_episode(lin, env, s, 40, env_seed=0, push=DescribeOnly())
    with pytest.raises(TypeError, match="expected a SimPush"):
        evaluate_sim(
            lin, env, demos, policy_name="l", task="t", scenarios=["perturbed"], push="wrench"
        )


def test_the_push_steps_are_added_to_the_episode(demos):
    """The policy acts n_samples - 1 times in every scenario: the steps whose action a push
    replaces, and those in which the env paused the policy, come on top."""

    class Counting:
        n_calls = 0

        def predict(self, pos, quat):
            self.n_calls += 1
            return np.zeros(3), np.zeros(3)

    class PausingEnv(gym.Wrapper):
        """Pauses the policy (executes a zero twist) at steps 2 and 3, as HandPush does."""

        def reset(self, **kw):
            self.k = 0
            return self.env.reset(**kw)

        def step(self, action):
            paused = self.k in (2, 3)
            self.k += 1
            obs, r, term, trunc, info = self.env.step(np.zeros(6) if paused else action)
            return obs, r, term, trunc, {**info, "policy_paused": paused}

    class PausingPush:
        def describe(self):
            return {"kind": "pausing"}

        def check_env(self, env):
            pass

        def apply(self, env, start):
            return PausingEnv(env), {}

    env = KinematicPoseEnv(dt=0.05, max_lin=10.0, max_ang=10.0)
    s = scenario_start(demos, 0, "perturbed", seed=0, task="t")
    for push, n_push, n_predict in (
        (CommandedPush(0.3), 6, 39),  # 6 replaced steps, the policy is not asked then
        (PausingPush(), 2, 41),  # 2 paused steps, the policy's action is discarded
    ):
        policy = Counting()
        traj, _, _ = run_sim_episode(policy, env, s, 40, env_seed=0, push=push)
        assert len(traj.t) == 40 + n_push
        assert policy.n_calls == n_predict
    policy = Counting()
    traj, _, _ = run_sim_episode(policy, env, replace(s, perturb_step=None), 40, env_seed=0)
    assert len(traj.t) == 40 and policy.n_calls == 39

    class EndlessPause(PausingPush):
        def apply(self, env, start):
            wrapped = PausingEnv(env)
            wrapped.step = lambda a: (*env.step(np.zeros(6))[:4], {"policy_paused": True})
            return wrapped, {}

    # A push that never lets go is cut off at twice the episode.
    traj, _, _ = run_sim_episode(Counting(), env, s, 40, env_seed=0, push=EndlessPause())
    assert len(traj.t) == 79


def test_evaluation_all_names_exist():
    import se3ds_gym.evaluation as ev

    for name in ev.__all__:
        assert hasattr(ev, name), f"se3ds_gym.evaluation.{name} listed in __all__ but missing"


def test_sim_clipping_is_counted_and_success_reported(demos, linear):
    env = KinematicPoseEnv(dt=0.05, max_lin=0.05)
    fast = LinearPoseDS().fit(demos)
    fast.a_ *= 20.0
    (e,) = evaluate_sim(
        fast, env, demos, policy_name="f", task="t", scenarios=["initial"], demo_indices=[0]
    )
    assert e.n_clipped > 0
    long = synthetic_demos(n_demos=1, n_samples=300)
    (e,) = evaluate_sim(
        LinearPoseDS().fit(long),
        KinematicPoseEnv(dt=0.05),
        long,
        policy_name="l",
        task="t",
        scenarios=["initial"],
    )
    assert e.success is True


def test_sim_rejects_demos_at_another_period(demos, linear):
    with pytest.raises(EvaluationError, match=r"control period is 0\.1 s"):
        evaluate_sim(
            linear,
            KinematicPoseEnv(dt=0.1),
            demos,
            policy_name="l",
            task="t",
            scenarios=["initial"],
        )


def test_sim_nan_action_ends_the_episode_as_diverged(demos):
    pol = NaNBeyond(limit=demos[0].pos[0, 0] + 0.01).fit(demos)
    (e,) = evaluate_sim(
        pol,
        KinematicPoseEnv(),
        demos,
        policy_name="n",
        task="t",
        scenarios=["initial"],
        demo_indices=[0],
    )
    assert e.diverged and math.isinf(e.dtw) and len(e.trajectory.t) < 40


def test_sim_runs_past_termination_and_reports_success():
    long = synthetic_demos(n_demos=1, n_samples=300)
    pol = LinearPoseDS().fit(long)
    (e,) = evaluate_sim(
        pol, KinematicPoseEnv(goal_tol=0.05), long, policy_name="l", task="t", scenarios=["initial"]
    )
    assert e.success is True
    assert len(e.trajectory.t) == 300  # not cut at the first success


def test_sim_redraws_unreachable_starts(demos, linear):
    # Starts more than 2 cm above the demos' highest start are out of reach.
    z_max = max(d.pos[0, 2] for d in demos) + 0.02
    env = KinematicPoseEnv(unreachable_above_z=z_max)
    eps = evaluate_sim(
        linear,
        env,
        demos,
        policy_name="l",
        task="t",
        scenarios=["unmodeled"],
        seeds=range(4),
        unreachable=(FakeUnreachableError,),
    )
    redrawn = [e for e in eps if e.start_attempt > 0]
    assert redrawn, "the offsets of this test should hit the unreachable region"
    ext = spatial_extent(demos)
    for e in eps:
        assert e.trajectory.pos[0, 2] <= z_max
        assert np.linalg.norm(e.trajectory.pos[0] - demos[e.demo].pos[0]) == pytest.approx(
            0.2 * ext
        )
    # Offline keeps the first draw.
    off = evaluate_offline(
        linear, demos, policy_name="l", task="t", scenarios=["unmodeled"], seeds=range(4)
    )
    assert all(e.start_attempt == 0 for e in off)
    # An unreachable demo start is an error, not a redraw.
    env = KinematicPoseEnv(unreachable_above_z=-10.0)
    with pytest.raises(FakeUnreachableError):
        evaluate_sim(
            linear,
            env,
            demos,
            policy_name="l",
            task="t",
            scenarios=["initial"],
            unreachable=(FakeUnreachableError,),
        )


def test_wrench_push_needs_a_pushable_env(demos, linear):
    with pytest.raises(EvaluationError, match="--push commanded"):
        evaluate_sim(
            linear,
            KinematicPoseEnv(dt=0.05),
            demos,
            policy_name="l",
            task="t",
            scenarios=["perturbed"],
        )
    # Without the perturbed scenario the push is never needed.
    evaluate_sim(
        linear,
        KinematicPoseEnv(dt=0.05),
        demos,
        policy_name="l",
        task="t",
        scenarios=["initial"],
        demo_indices=[0],
    )


@pytest.mark.sim
def test_wrench_push_moves_the_simulated_hand_by_the_offset():
    import se3ds_gym  # noqa: F401  (registers the envs)
    from se3ds_gym.evaluation.scenarios import ScenarioStart

    class Still:
        def predict(self, pos, quat):
            return np.zeros(3), np.zeros(3)

    class RecordingWrenchPush(WrenchPush):
        def apply(self, env, start):
            self.wrapped, actions = super().apply(env, start)
            return self.wrapped, actions

    env = gym.make("se3ds_gym/BoxOpening-v0")
    try:
        obs, _ = env.reset(seed=0)
        p0, q0 = obs["eef_pos"].copy(), obs["eef_quat"].copy()
        offset = np.array([0.0, -0.04, 0.0])
        s = ScenarioStart(
            "perturbed",
            0,
            0,
            p0,
            q0,
            perturb_step=5,
            perturb_pos=offset,
            perturb_quat=np.array([1.0, 0.0, 0.0, 0.0]),
        )
        push = RecordingWrenchPush()
        traj, _, _ = run_sim_episode(Still(), env, s, 30, env_seed=0, push=push)
    finally:
        env.close()
    # The push's steps (the policy paused) come on top of the episode's 29 steps.
    assert len(traj.t) == 30 + push.wrapped.record.n_steps
    before = traj.pos[4] - p0
    moved = traj.pos[-1] - traj.pos[4]
    assert np.linalg.norm(before) < 0.003  # nothing happens before the push
    assert 0.03 < np.linalg.norm(moved) < 0.05  # the hand stays where the push left it
    assert moved @ offset / (np.linalg.norm(moved) * np.linalg.norm(offset)) > 0.95


def test_a_warmup_fit_runs_once_per_estimator_and_is_not_timed():
    from eval_doubles import CountingDS, synthetic_demos

    from se3ds_gym.evaluation import PolicySpec, TaskSource, run_comparison

    sources = [TaskSource(f"t{i}", synthetic_demos(seed=i)) for i in range(2)]
    for warm, n_fits in ((False, 2), (True, 3)):
        CountingDS.n_fits = 0
        spec = PolicySpec("c", "eval_doubles:CountingDS", warmup_fit=warm)
        comp = run_comparison(sources, [spec], scenarios=["initial"])
        assert CountingDS.n_fits == n_fits
        assert len(comp.fits) == 2  # the warm-up fit is not recorded
    from se3ds_gym.evaluation import POLICY_REGISTRY

    assert POLICY_REGISTRY["se3-lpvds"].warmup_fit and not POLICY_REGISTRY["node"].warmup_fit
    assert POLICY_REGISTRY["se3-lpvds"].with_params(ridge=0.0).warmup_fit


def test_dtw_per_sample_divides_each_episode_by_its_reference_length():
    # Two demos of different lengths: the per-sample score is the mean of the ratios, not the
    # ratio of the means; the summary averages the tasks' per-sample scores.
    eps = [_ep("a", "initial", 100.0, 0.1, demo=0, n_ref=100)]
    eps.append(_ep("a", "initial", 100.0, 0.1, demo=1, n_ref=50))
    eps.append(_ep("b", "initial", 30.0, 0.1, demo=0, n_ref=10))
    sa, sb = task_scores(eps)
    assert sa.dtw_per_sample == pytest.approx((1.0 + 2.0) / 2)
    assert sa.n_ref_samples == pytest.approx(75.0) and sb.dtw_per_sample == pytest.approx(3.0)
    (row,) = summarize(eps, [])
    assert row.dtw_per_sample_mean == pytest.approx((1.5 + 3.0) / 2)
    assert row.n_ref_samples == pytest.approx((75.0 + 10.0) / 2)
    table = format_summary_table([row])
    assert "DTW per sample (cm)" in table and "| 2.25 | 42 |" in table
