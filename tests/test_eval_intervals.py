"""The table's 95 % intervals: the stratified bootstrap over seeds, against a plain computation
with the same draws, and its edge cases (one seed, diverged episodes)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from se3ds_gym.evaluation._intervals import (
    N_RESAMPLES,
    SEED,
    _resampled_scores,
    stratified_bootstrap_ci,
    task_score,
)
from se3ds_gym.evaluation.results import EpisodeResult, Trajectory, summarize

_value = st.one_of(
    st.floats(0.0, 10.0, allow_nan=False), st.just(float("nan")), st.just(float("inf"))
)
_seed_values = st.lists(_value, min_size=1, max_size=5)
_task = st.lists(_seed_values, min_size=1, max_size=4)


def _plain_task_scores(per_seed, kind, counts):
    """Each resample's task score from the pooled episodes themselves (np.repeat, then
    task_score): what the vectorised weighted mean / median must equal."""
    out = []
    for row in counts:
        pooled = np.concatenate(
            [np.repeat(np.asarray(v, float), c) for v, c in zip(per_seed, row, strict=True)]
        )
        out.append(task_score(pooled, kind))
    return np.array(out)


@given(per_seed=_task, kind=st.sampled_from(["mean", "median"]), seed=st.integers(0, 2**31))
def test_resampled_scores_equal_the_pooled_episodes_scores(per_seed, kind, seed):
    rng = np.random.default_rng(seed)
    s = len(per_seed)
    counts = rng.multinomial(s, np.full(s, 1.0 / s), size=20)
    counts[0] = 1  # the identity resample: the task's own score
    got = _resampled_scores([np.asarray(v, float) for v in per_seed], kind, counts)
    want = _plain_task_scores(per_seed, kind, counts)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    ok = ~np.isnan(want)
    assert np.allclose(got[ok], want[ok], rtol=1e-12, atol=0)
    pooled = np.concatenate([np.asarray(v, float) for v in per_seed])
    assert got[0] == pytest.approx(task_score(pooled, kind), rel=1e-12, nan_ok=True)


def _plain_ci(tasks, kind, level=0.95):
    """The interval computed resample by resample with the generator's own draws."""
    rng = np.random.default_rng(SEED)
    counts = [
        rng.multinomial(len(t), np.full(len(t), 1.0 / len(t)), size=N_RESAMPLES) for t in tasks
    ]
    scores = [_plain_task_scores(t, kind, c) for t, c in zip(tasks, counts, strict=True)]
    means = np.mean(np.where(np.isnan(scores), np.inf, scores), axis=0)
    a = 1 - level
    return tuple(np.quantile(means, [a / 2, 1 - a / 2], method="inverted_cdf"))


@pytest.mark.parametrize("kind", ["mean", "median"])
def test_interval_equals_the_plain_computation(kind):
    rng = np.random.default_rng(3)
    tasks = [
        [rng.normal(loc, 0.3, 6) for _ in range(4)] for loc in (1.0, 2.0, 5.0)
    ]  # 3 tasks x 4 seeds x 6 demos
    got = stratified_bootstrap_ci(tasks, kind)
    assert got == pytest.approx(_plain_ci(tasks, kind), rel=1e-12)
    point = np.mean([task_score(np.concatenate(t), kind) for t in tasks])
    assert got[0] < point < got[1]


def test_stratified_resampling_keeps_tasks_apart():
    """Seeds are drawn within a task: a task whose seeds all agree adds no spread, however far
    its score is from the others'."""
    rng = np.random.default_rng(0)
    varying = [rng.normal(1.0, 0.5, 6) for _ in range(5)]
    constant = [np.full(6, 100.0) for _ in range(5)]
    alone = stratified_bootstrap_ci([varying], "mean")
    both = stratified_bootstrap_ci([varying, constant], "mean")
    assert both == pytest.approx(((alone[0] + 100) / 2, (alone[1] + 100) / 2), rel=1e-12)


def test_no_interval_with_one_seed_and_degenerate_when_seeds_agree():
    assert stratified_bootstrap_ci([[np.ones(3)], [np.zeros(3)]], "mean") is None
    assert stratified_bootstrap_ci([], "median") is None
    same = [np.array([1.0, 2.0, 3.0])] * 3
    assert stratified_bootstrap_ci([same], "median") == (2.0, 2.0)
    with pytest.raises(ValueError, match="kind"):
        stratified_bootstrap_ci([same], "max")


def test_a_diverged_seed_gives_an_infinite_bound_not_nan():
    tasks = [[np.array([1.0, 1.2]), np.array([0.9, 1.1]), np.array([np.inf, 1.0])]]
    lo, hi = stratified_bootstrap_ci(tasks, "mean")
    assert np.isfinite(lo) and hi == np.inf
    lo, hi = stratified_bootstrap_ci(
        [[np.array([0.1, 0.2, np.nan]), np.array([np.nan, np.nan, np.nan])]], "median"
    )
    assert np.isfinite(lo) and hi == np.inf


def _episode(task, seed, demo, dtw, quat, success):
    traj = Trajectory(np.zeros(2), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))
    return EpisodeResult(
        policy="p", task=task, mode="sim", scenario="initial", seed=seed, demo=demo,
        pos_unit="m", dtw=dtw, n_ref_samples=10, quat_error=quat, quat_error_dtw=quat,
        final_pos_error=0.0, final_quat_error=0.0, time_to_converge=1.0, diverged=False,
        success=success, perturb_step=None, n_clipped=0, start_attempt=0, trajectory=traj,
    )  # fmt: skip


def test_summary_rows_carry_the_intervals_of_their_means():
    rng = np.random.default_rng(1)
    eps = [
        _episode(t, s, d, rng.uniform(1, 2), rng.uniform(0, 0.1), bool(rng.random() < 0.7))
        for t in ("a", "b")
        for s in range(3)
        for d in range(4)
    ]
    (row,) = summarize(eps, [])
    assert row.n_seeds == 3
    by_task = {t: [[e for e in eps if e.task == t and e.seed == s] for s in range(3)] for t in "ab"}
    for field, ci, kind, fn in (
        ("dtw_mean", row.dtw_mean_ci, "mean", lambda e: e.dtw),
        ("quat_error_mean", row.quat_error_mean_ci, "median", lambda e: e.quat_error),
        ("success_rate", row.success_rate_ci, "mean", lambda e: float(e.success)),
    ):
        tasks = [[np.array([fn(e) for e in seed]) for seed in by_task[t]] for t in "ab"]
        assert ci == stratified_bootstrap_ci(tasks, kind), field
        point = np.mean([task_score(np.concatenate(t), kind) for t in tasks])
        assert getattr(row, field) == pytest.approx(point, rel=1e-12), field
        assert ci[0] <= getattr(row, field) <= ci[1], field
    (one,) = summarize([e for e in eps if e.seed == 0], [])
    assert one.n_seeds == 1
    assert one.dtw_mean_ci is None and one.quat_error_mean_ci is None
    assert one.success_rate_ci is None
