"""The data-driven choices of CLFSE3DS (policies/clf/selection.py): the orientation scale, the
wide bandwidth by leave-one-demo-out cross-validation and the narrow bandwidth, against
independent computations, and a fitted model's use of them."""

from __future__ import annotations

import itertools
import statistics

import numpy as np
import pytest
from policy_synthetic import synthetic_demos

from policies._chart import chart, chart_velocity
from policies.clf import CLFSE3DS, SE3LPVDSPrior
from policies.clf.prior import flow_velocity
from policies.clf.selection import (
    NARROW_STEPS,
    ORIENTATION_PATHS,
    ORIENTATION_RANGE,
    WIDE_BANDWIDTHS,
    narrow_bandwidth,
    orientation_scale,
    select_wide_bandwidth,
)
from se3ds_gym import Demonstration, prepare_demos


# ---------------------------------------------------------------- independent computations
def _brute_loo_errors(z, r, demo_id, h_grid, power):
    """``E(h)`` of the selection module's docstring, one prediction at a time: each sample of a
    demo is predicted by the explicit Nadaraya-Watson estimate over the other demos' samples
    only, each block damped by its agreement ``A_b^power`` (policies/clf/wide.py's docstring:
    ``A_b = |sum_j w_j r_jb|^2 / (sum_j w_j sum_j w_j |r_jb|^2)``, 0 if 0 / 0), then shrunk by
    the block's least-squares gain ``g_b = clip(sum pred . r / sum |pred|^2, 0, 1)``; the
    squared errors are summed, each block divided by its mean squared residual over all
    samples. Returns ``E`` (len(h_grid),) and the gains (len(h_grid), 2)."""
    blocks = (slice(0, 3), slice(3, 6))
    mean_sq = [float(np.mean(np.sum(r[:, b] ** 2, axis=1))) for b in blocks]
    out, gains = [], []
    for h in h_grid:
        preds = [np.zeros((len(z), 3)), np.zeros((len(z), 3))]
        for d in np.unique(demo_id):
            others = np.flatnonzero(demo_id != d)
            for i in np.flatnonzero(demo_id == d):
                d2 = np.array([float(np.dot(z[j] - z[i], z[j] - z[i])) for j in others])
                # weights relative to the nearest other sample (the normalisation cancels)
                w = np.exp(-(d2 - d2.min()) / (2.0 * h * h))
                for k, b in enumerate(blocks):
                    rb = r[others, b]
                    num = w @ rb
                    den = w.sum() * (w @ np.sum(rb**2, axis=1))
                    agreement = min(float(num @ num) / den, 1.0) if den > 0 else 0.0
                    preds[k][i] = agreement**power * num / w.sum()
        total, g_h = 0.0, []
        for k, (b, norm) in enumerate(zip(blocks, mean_sq, strict=True)):
            pred = preds[k]
            pp = float(np.sum(pred * pred))
            g = min(max(float(np.sum(pred * r[:, b])) / pp, 0.0), 1.0) if pp > 0 else 0.0
            g_h.append(g)
            total += float(np.sum((g * pred - r[:, b]) ** 2)) / norm
        out.append(total)
        gains.append(g_h)
    return np.array(out), np.array(gains)


def _random_demos_in_z(seed, n_demos, n_per_demo=(18, 25, 21, 30)):
    """Seeded rows ``z`` (M, 6), residuals (M, 6) and demo ids: curves that run close to each
    other, with residuals that share a smooth part and differ by a demo's own part."""
    rng = np.random.default_rng(seed)
    zs, rs, ids = [], [], []
    a = rng.normal(size=(6, 6))
    for d in range(n_demos):
        n = n_per_demo[d]
        t = np.linspace(0.0, 1.0, n)[:, None]
        direction = np.array([1.0, 0.6, -0.4, 0.3, 0.2, -0.5])
        z = t * direction + 0.08 * rng.normal(size=6) + 0.01 * rng.normal(size=(n, 6))
        r = np.sin(2.0 * z @ a) + 0.3 * rng.normal(size=6) + 0.05 * rng.normal(size=(n, 6))
        zs.append(z)
        rs.append(r)
        ids.append(np.full(n, d))
    return np.concatenate(zs), np.concatenate(rs), np.concatenate(ids)


def _path_lengths(rows):
    return sum(float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(rows))


def _brute_narrow(z, demo_id):
    """NARROW_STEPS times the median distance between consecutive rows of one demo, rows that
    repeat (a demo at rest) adding no step."""
    steps = []
    for i in range(1, len(z)):
        if demo_id[i] == demo_id[i - 1]:
            s = float(np.sqrt(np.sum((z[i] - z[i - 1]) ** 2)))
            if s > 0:
                steps.append(s)
    return NARROW_STEPS * statistics.median(steps)


def _strided(n, k):
    """``k`` evenly strided indices of ``n`` (the fit's subsampling)."""
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int))


# ---------------------------------------------------------------- the wide bandwidth
@pytest.mark.parametrize("power", [0.0, 0.5, 2.0])
@pytest.mark.parametrize("seed, n_demos", [(3, 3), (8, 4), (21, 4)])
def test_wide_bandwidth_errors_match_a_brute_force_leave_one_demo_out(seed, n_demos, power):
    z, r, ids = _random_demos_in_z(seed, n_demos)
    extent = 1.7
    sel = select_wide_bandwidth(z, r, ids, extent=extent, power=power)
    grid = np.array(WIDE_BANDWIDTHS) * extent
    np.testing.assert_allclose(sel.candidates, grid, rtol=1e-15)
    brute, brute_gains = _brute_loo_errors(z, r, ids, grid, power)
    np.testing.assert_allclose(sel.scores, brute, rtol=1e-9)
    np.testing.assert_allclose(sel.gains, brute_gains[int(np.argmin(brute))], rtol=1e-9, atol=1e-15)
    # the chosen bandwidth is the minimiser, and not a near tie
    best = int(np.argmin(brute))
    assert sel.wide_bandwidth == grid[best]
    assert np.sort(brute)[1] > brute[best] * (1 + 1e-6)


def test_the_agreement_damping_and_the_left_out_demo_change_the_errors():
    # the brute force can tell the variants apart: the damping counts, and so does leaving out
    # the whole demo rather than the sample alone
    z, r, ids = _random_demos_in_z(8, 4)
    grid = np.array(WIDE_BANDWIDTHS)
    plain = select_wide_bandwidth(z, r, ids, extent=1.0, power=0.0).scores
    damped = select_wide_bandwidth(z, r, ids, extent=1.0, power=2.0).scores
    assert np.all(np.abs(plain - damped) > 1e-6 * plain)
    leave_one_sample, _ = _brute_loo_errors(z, r, np.arange(len(z)), grid, 0.0)
    assert np.all(np.abs(leave_one_sample - plain) > 1e-3 * plain)


def test_each_demo_is_predicted_from_the_others_only():
    # two demos on the same path: demo 0's residual is +1, demo 1's -1 (position block). Left
    # out by demo, each is predicted by the other's, with full agreement: the prediction points
    # against every residual, so each block's best shrinkage is 0 and the error is the residual's
    # own, 1 per sample and block; predicted with its own samples it would be gain 1, error 0
    n = 12
    t = np.linspace(0.0, 1.0, n)[:, None]
    z = np.concatenate([t * np.ones(6), t * np.ones(6) + 1e-3])
    r = np.zeros((2 * n, 6))
    r[:n, :3], r[n:, :3] = 1.0 / np.sqrt(3), -1.0 / np.sqrt(3)
    r[:, 3:] = r[:, :3]
    ids = np.repeat([0, 1], n)
    sel = select_wide_bandwidth(z, r, ids, extent=1.0, power=0.5)
    # mean squared residual 1 per block: E = 2 blocks * 2n samples * |0 - 1|^2
    np.testing.assert_allclose(sel.scores, 2 * 2 * n * 1.0, rtol=1e-12)
    np.testing.assert_array_equal(sel.gains, [0.0, 0.0])
    brute, brute_gains = _brute_loo_errors(z, r, ids, sel.candidates, 0.5)
    np.testing.assert_allclose(sel.scores, brute, rtol=1e-12)
    np.testing.assert_array_equal(brute_gains, 0.0)


def test_one_demo_gives_the_middle_of_the_grid_and_no_scores():
    z, r, _ = _random_demos_in_z(5, 1)
    sel = select_wide_bandwidth(z, r, np.zeros(len(z), int), extent=2.5, power=0.5)
    grid = np.array(WIDE_BANDWIDTHS) * 2.5
    assert sel.wide_bandwidth == grid[len(grid) // 2]
    np.testing.assert_allclose(sel.candidates, grid, rtol=1e-15)
    assert sel.scores.shape == grid.shape and np.all(np.isnan(sel.scores))


def test_wide_selection_is_invariant_to_the_unit():
    z, r, ids = _random_demos_in_z(8, 4)
    a = select_wide_bandwidth(z, r, ids, extent=1.3, power=0.5)
    b = select_wide_bandwidth(100.0 * z, 100.0 * r, ids, extent=130.0, power=0.5)
    np.testing.assert_allclose(b.scores, a.scores, rtol=1e-9)
    np.testing.assert_allclose(b.wide_bandwidth, 100.0 * a.wide_bandwidth, rtol=1e-12)


# ---------------------------------------------------------------- the orientation scale
@pytest.mark.parametrize("seed", range(5))
def test_orientation_scale_is_the_median_path_ratio(seed):
    rng = np.random.default_rng(seed)
    n = 3 + seed % 3  # odd and even numbers of demos
    lp = rng.uniform(5.0, 50.0, size=n)
    lq = rng.uniform(0.3, 2.0, size=n)
    extent = 40.0
    expected = ORIENTATION_PATHS * statistics.median((lp / lq).tolist())
    assert ORIENTATION_RANGE[0] * extent < expected < ORIENTATION_RANGE[1] * extent
    assert orientation_scale(lp, lq, extent=extent) == pytest.approx(expected, rel=1e-14)


def test_orientation_scale_is_clipped_to_its_range_in_extents():
    lo, hi = ORIENTATION_RANGE
    extent = 7.0
    # a task that barely turns: ratios far above the range
    assert orientation_scale([100.0, 120.0, 90.0], [1e-2, 2e-2, 1e-2], extent=extent) == (
        pytest.approx(hi * extent, rel=1e-15)
    )
    # a task that barely moves: ratios far below it
    assert orientation_scale([1e-4, 2e-4, 1e-4], [1.0, 1.2, 0.9], extent=extent) == (
        pytest.approx(lo * extent, rel=1e-15)
    )
    # just inside both ends: not clipped
    w_in = 0.99 * hi * extent
    assert orientation_scale([w_in / ORIENTATION_PATHS], [1.0], extent=extent) == pytest.approx(
        w_in, rel=1e-14
    )


def test_a_demo_whose_orientation_does_not_move_counts_with_the_shortest_chart_path():
    from policies.clf.selection import MIN_CHART_PATH, ORIENTATION_RANGE

    lp = np.array([10.0, 12.0, 30.0])
    lq = np.array([0.8, 0.0, 1.0])
    ratios = [10.0 / 0.8, 12.0 / MIN_CHART_PATH, 30.0 / 1.0]
    expected = ORIENTATION_PATHS * statistics.median(ratios)
    assert orientation_scale(lp, lq, extent=40.0) == pytest.approx(expected, rel=1e-14)
    # every demo still: a large ratio, clipped to the range
    still = orientation_scale([10.0, 20.0, 40.0], [0.0, 0.0, 0.0], extent=40.0)
    assert still == pytest.approx(ORIENTATION_RANGE[1] * 40.0, rel=1e-14)
    assert np.isfinite(still)


def test_orientation_scale_does_not_jump_when_the_orientation_barely_moves():
    still = orientation_scale([10.0], [0.0], extent=40.0)
    barely = orientation_scale([10.0], [1e-12], extent=40.0)
    # more rotation never gives a larger w, and a rounding-sized rotation changes nothing
    assert barely <= still * (1 + 1e-9)


def test_orientation_scale_follows_the_unit():
    rng = np.random.default_rng(4)
    lp, lq = rng.uniform(5.0, 50.0, size=4), rng.uniform(0.3, 2.0, size=4)
    w = orientation_scale(lp, lq, extent=40.0)
    assert orientation_scale(100.0 * lp, lq, extent=4000.0) == pytest.approx(100.0 * w, rel=1e-13)


# ---------------------------------------------------------------- the narrow bandwidth
@pytest.mark.parametrize("seed", range(4))
def test_narrow_bandwidth_is_the_median_step_within_demos(seed):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(3, 9, size=3 + seed % 2)
    # steps of many sizes within the demos, and large jumps between them
    parts = [
        np.cumsum(rng.uniform(0.01, 1.0, size=(n, 1)) * rng.normal(size=(n, 6)), axis=0)
        for n in sizes
    ]
    parts = [p + 100.0 * k for k, p in enumerate(parts)]
    z = np.concatenate(parts)
    ids = np.repeat(np.arange(len(sizes)), sizes)
    h = narrow_bandwidth(z, ids)
    assert h == pytest.approx(_brute_narrow(z, ids), rel=1e-14)
    # the comparison can fail: the steps between demos would change the median
    all_steps = np.linalg.norm(np.diff(z, axis=0), axis=1)
    assert NARROW_STEPS * np.median(all_steps) != pytest.approx(h, rel=1e-3)


def test_narrow_bandwidth_skips_repeated_samples():
    rng = np.random.default_rng(7)
    z = np.cumsum(rng.normal(size=(10, 6)), axis=0)
    ids = np.repeat([0, 1], 5)
    rest = np.concatenate([z[:5], z[4:5], z[4:5], z[5:]])  # demo 0 rests at its end
    rest_ids = np.repeat([0, 1], [7, 5])
    assert narrow_bandwidth(rest, rest_ids) == pytest.approx(narrow_bandwidth(z, ids), rel=1e-15)
    assert narrow_bandwidth(rest, rest_ids) == pytest.approx(_brute_narrow(rest, rest_ids))


def test_narrow_bandwidth_follows_the_unit():
    rng = np.random.default_rng(9)
    z = np.cumsum(rng.normal(size=(20, 6)), axis=0)
    ids = np.repeat([0, 1, 2, 3], 5)
    assert narrow_bandwidth(100.0 * z, ids) == pytest.approx(
        100.0 * narrow_bandwidth(z, ids), rel=1e-13
    )


def test_narrow_bandwidth_refuses_demos_that_stand_still():
    z = np.repeat(np.arange(3.0)[:, None] * np.ones(6), 4, axis=0)  # 3 demos at 3 points
    ids = np.repeat([0, 1, 2], 4)
    with pytest.raises(ValueError, match="no two consecutive samples differ"):
        narrow_bandwidth(z, ids)
    # one sample per demo: no step within a demo either (the steps between them do not count)
    with pytest.raises(ValueError, match="no two consecutive samples differ"):
        narrow_bandwidth(np.arange(18.0).reshape(3, 6), np.arange(3))


# ---------------------------------------------------------------- a fitted model's choices
AUTO = dict(max_samples=150, prior=SE3LPVDSPrior(max_wide_samples=200))


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


@pytest.fixture(scope="module")
def auto_model(demos):
    return CLFSE3DS(**AUTO).fit(demos)


@pytest.fixture(scope="module")
def prepared(demos):
    """The fit's prepared data, computed here: ``z``, ``zd`` (N, 6) and more, before ``w``."""
    prep = prepare_demos(demos, smoothing_window=0.3, align_attractor=True)
    q_att = prep.attractor_quat
    x = chart(q_att, prep.quat)
    xd = np.concatenate([chart_velocity(q_att, d.quat, d.t) for d in prep.demos])
    return {
        "prep": prep,
        "e": prep.pos - prep.attractor_pos,
        "x": x,
        "v": prep.lin_vel,
        "xd": xd,
        "ids": np.repeat(np.arange(len(prep.n_samples)), prep.n_samples),
        "extent": float(np.linalg.norm(np.ptp(prep.pos, axis=0))),
        "paths": (
            [_path_lengths(d.pos) for d in prep.demos],
            [_path_lengths(chart(q_att, d.quat)) for d in prep.demos],
        ),
    }


def test_auto_scales_are_the_selection_functions_on_the_prepared_data(auto_model, prepared):
    m, d = auto_model, prepared
    prep, ids, extent = d["prep"], d["ids"], d["extent"]
    np.testing.assert_array_equal(m.attractor_pos_, prep.attractor_pos)
    assert m.scales_.extent == pytest.approx(extent, rel=1e-15)
    w = orientation_scale(*d["paths"], extent=extent)
    assert m.scales_.w == pytest.approx(w, rel=1e-12)
    z_all = np.concatenate([d["e"], w * d["x"]], axis=1)
    zd_all = np.concatenate([d["v"], w * d["xd"]], axis=1)
    # the narrow regression's samples: 150 evenly strided of the 360
    keep = _strided(len(z_all), AUTO["max_samples"])
    np.testing.assert_allclose(m.samples_, z_all[keep], rtol=1e-12, atol=1e-12 * extent)
    assert m.scales_.h == pytest.approx(narrow_bandwidth(z_all[keep], ids[keep]), rel=1e-12)
    assert m.scales_.h == pytest.approx(_brute_narrow(z_all[keep], ids[keep]), rel=1e-12)
    # the wide one's: 200, with the prior flow's residual
    sub = _strided(len(z_all), AUTO["prior"].max_wide_samples)
    pos, quat = np.ascontiguousarray(prep.pos[sub]), np.ascontiguousarray(prep.quat[sub])
    residual = zd_all[sub] - flow_velocity(m.flow_, w, pos, quat)
    np.testing.assert_allclose(m.wide_samples_, z_all[sub], rtol=1e-12, atol=1e-12 * extent)
    sel = select_wide_bandwidth(z_all[sub], residual, ids[sub], extent=extent, power=0.5)
    # the stored values are the residual, each block shrunk by its chosen gain
    np.testing.assert_allclose(m.selection_.gains, sel.gains, rtol=1e-9)
    shrunk = residual * np.repeat(sel.gains, 3)
    np.testing.assert_allclose(m.wide_values_[:, :6], shrunk, rtol=1e-9, atol=1e-9)
    assert m.scales_.wide_h == sel.wide_bandwidth
    np.testing.assert_allclose(m.selection_.scores, sel.scores, rtol=1e-9)
    np.testing.assert_allclose(m.selection_.candidates, sel.candidates, rtol=1e-15)
    # and the brute force agrees on the fitted data
    brute, brute_gains = _brute_loo_errors(z_all[sub], residual, ids[sub], sel.candidates, 0.5)
    np.testing.assert_allclose(m.selection_.scores, brute, rtol=1e-8)
    np.testing.assert_allclose(m.selection_.gains, brute_gains[np.argmin(brute)], rtol=1e-8)
    assert m.scales_.wide_h == sel.candidates[int(np.argmin(brute))]


def test_given_values_are_fractions_of_the_extent_used_exactly(demos, prepared):
    m = CLFSE3DS(
        bandwidth=0.021, orientation_scale=3.3, prior=SE3LPVDSPrior(wide_bandwidth=0.047)
    ).fit(demos)
    extent = prepared["extent"]
    assert m.scales_.extent == extent
    assert m.scales_.h == 0.021 * extent
    assert m.scales_.w == 3.3 * extent
    assert m.scales_.wide_h == 0.047 * extent
    assert m.selection_ is None
    z = np.concatenate([prepared["e"], 3.3 * extent * prepared["x"]], axis=1)
    np.testing.assert_allclose(m.samples_, z, rtol=1e-12, atol=1e-12 * extent)


def test_scaling_the_positions_scales_the_choices_and_keeps_the_grid_index(demos, auto_model):
    big = [
        Demonstration(
            t=d.t, pos=100.0 * d.pos, quat=d.quat, pos_unit=d.pos_unit, frame=d.frame, name=d.name
        )
        for d in demos
    ]
    m, b = auto_model, CLFSE3DS(**AUTO).fit(big)
    for name in ("extent", "w", "h", "wide_h"):
        assert getattr(b.scales_, name) == pytest.approx(100.0 * getattr(m.scales_, name), rel=1e-9)
    index = int(np.argmin(m.selection_.scores))
    assert int(np.argmin(b.selection_.scores)) == index
    assert b.scales_.wide_h == b.selection_.candidates[index]
    np.testing.assert_allclose(b.selection_.scores, m.selection_.scores, rtol=1e-6)


def test_a_fit_on_one_demo_uses_the_middle_of_the_grid(demos):
    m = CLFSE3DS(**AUTO).fit(demos[:1])
    grid = np.array(WIDE_BANDWIDTHS) * m.scales_.extent
    assert m.scales_.wide_h == grid[len(grid) // 2]
    assert np.all(np.isnan(m.selection_.scores))
    assert np.all(np.isinf(m.spacing_))
