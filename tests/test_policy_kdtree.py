"""The KD-tree of CLFSE3DS's kernel regression against a scan over every sample: the same nearest
squared distance (exactly), the same truncated neighbour set, the same kernel sums."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies import _kdtree
from policies._chart import chart
from policies.clf import kernel as clf_kernel
from se3ds_gym.quaternion import quat_normalize


def _scan_sqdist(points, zq):
    # the tree's operation order: ((u0^2 + u1^2) + u2^2) + ...
    u = points - zq
    d2 = u[:, 0] * u[:, 0]
    for j in range(1, u.shape[1]):
        d2 = d2 + u[:, j] * u[:, j]
    return d2


def _work(tree):
    return (
        np.empty(_kdtree.STACK_SIZE, np.int64),
        np.empty(_kdtree.STACK_SIZE),
        np.empty(tree[3].shape[0] // 2 + 1, np.int64),
        np.empty(tree[0].shape[0]),
    )


def _check_against_scan(points, tree, zq, cut):
    """The tree's nearest distance and neighbour set equal the scan's; returns the number of
    leaves the search kept."""
    stack, stack_d2, leaves, d2_rows = _work(tree)
    d, n = _kdtree.search(tree, zq, cut, stack, stack_d2, leaves, d2_rows)
    d2 = _scan_sqdist(points, zq)
    dmin = d2.min()
    assert d == dmin
    kept = leaves[:n]
    assert np.all(kept >= tree[3].shape[0] // 2)  # leaves only, each once
    assert len(set(kept.tolist())) == n
    rows = np.concatenate([np.arange(tree[5][i], tree[6][i]) for i in kept])
    # the distances it wrote are the scan's, bit for bit, and the nearest point is among them
    np.testing.assert_array_equal(d2_rows[rows], _scan_sqdist(tree[0][rows], zq))
    assert d2_rows[rows].min() == dmin
    found = tree[2][rows[d2_rows[rows] - d <= cut]]
    np.testing.assert_array_equal(np.sort(found), np.flatnonzero(d2 - dmin <= cut))
    return n


def _curves(rng, n_curves=9, n_per=300, dim=6):
    """Points along smooth random curves (the structure of demonstration samples)."""
    s = np.linspace(0, 1, n_per)[:, None]
    out = []
    for _ in range(n_curves):
        a, b, c = rng.normal(scale=[10.0] * dim, size=(3, dim))
        out.append(a + s * b + np.sin(3 * s) * c)
    return np.concatenate(out)


def test_build_reorders_the_points_by_leaf_with_tight_boxes(rng):
    pts = _curves(rng, n_curves=3, n_per=101)
    vals = rng.normal(size=(len(pts), 6))
    tree = _kdtree.build(pts, vals, leaf_size=8)
    p, v, order, lo, hi, start, end, cols = tree
    np.testing.assert_array_equal(p, pts[order])
    np.testing.assert_array_equal(cols, p.T)
    np.testing.assert_array_equal(v, vals[order])
    np.testing.assert_array_equal(np.sort(order), np.arange(len(pts)))
    first_leaf = lo.shape[0] // 2
    sizes = end[first_leaf:] - start[first_leaf:]
    assert sizes.max() <= 8 and sizes.min() >= 1
    np.testing.assert_array_equal(start[first_leaf + 1 :], end[first_leaf:-1])
    for i in range(lo.shape[0]):
        np.testing.assert_array_equal(lo[i], p[start[i] : end[i]].min(axis=0))
        np.testing.assert_array_equal(hi[i], p[start[i] : end[i]].max(axis=0))


@pytest.mark.parametrize("leaf_size", [1, 8, 50])
def test_queries_near_far_and_on_the_points_match_the_scan(rng, leaf_size):
    pts = _curves(rng)
    tree = _kdtree.build(pts, np.zeros((len(pts), 1)), leaf_size=leaf_size)
    near = pts[rng.integers(0, len(pts), 200)] + rng.normal(scale=0.5, size=(200, 6))
    far = rng.normal(scale=500.0, size=(50, 6))
    on = pts[rng.integers(0, len(pts), 50)]
    n_kept = []
    for zq in np.concatenate([near, far, on]):
        for cut in (0.0, 0.3, 4.0, 1e9):
            n_kept.append(_check_against_scan(pts, tree, zq, cut))
    if leaf_size < 50:  # the search prunes: small cuts keep few of the leaves
        assert np.median(n_kept[::4]) < 0.1 * (tree[3].shape[0] // 2 + 1)


def test_duplicate_points_ties_and_a_single_point(rng):
    base = rng.normal(size=(20, 6))
    pts = np.repeat(base, 7, axis=0)  # every point seven times
    tree = _kdtree.build(pts, np.zeros((len(pts), 1)), leaf_size=4)
    for zq in np.concatenate([base, base + 0.01, rng.normal(size=(20, 6))]):
        _check_against_scan(pts, tree, zq, 0.5)
    # points on an integer lattice: many exactly equal distances
    lattice = rng.integers(-2, 3, size=(300, 6)).astype(float)
    tree = _kdtree.build(lattice, np.zeros((300, 1)), leaf_size=8)
    for zq in rng.integers(-3, 4, size=(100, 6)).astype(float) / 2:
        _check_against_scan(lattice, tree, zq, 1.0)
    one = rng.normal(size=(1, 6))
    tree = _kdtree.build(one, np.ones((1, 2)))
    assert tree[3].shape == (1, 6)
    for zq in (one[0], one[0] + 1.0, np.zeros(6)):
        assert _check_against_scan(one, tree, zq, 1.0) == 1


def test_build_refuses_an_empty_point_set_and_other_dimensions():
    with pytest.raises(ValueError, match="at least one point"):
        _kdtree.build(np.zeros((0, 6)), np.zeros((0, 6)))
    for shape in ((10, 3), (10,), (10, 7)):
        with pytest.raises(ValueError, match=r"expected points of shape \(M, 6\)"):
            _kdtree.build(np.zeros(shape), np.zeros((10, 1)))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 80),
    leaf_size=st.integers(1, 10),
    cut=st.floats(0.0, 10.0),
)
def test_tree_search_equals_the_scan_on_random_point_sets(seed, n, leaf_size, cut):
    rng = np.random.default_rng(seed)
    # a coarse grid of coordinates so that duplicates and equal distances occur
    pts = rng.integers(-3, 4, size=(n, 6)) * rng.choice([0.5, 1.0, 3.0])
    tree = _kdtree.build(pts, np.zeros((n, 1)), leaf_size=leaf_size)
    for zq in np.concatenate([rng.normal(scale=3.0, size=(5, 6)), pts[:3]]):
        _check_against_scan(pts, tree, zq, cut)


@pytest.fixture(scope="module")
def clf_model():
    from policy_synthetic import synthetic_demos

    from policies import CLFSE3DS

    return CLFSE3DS(certify=False).fit(synthetic_demos(n_demos=3, n_samples=150, seed=5))


def test_regression_sums_match_numpy_at_random_orientations(clf_model, rng):
    m = clf_model
    tree = tuple(m._kernel[2])
    w, h = m.scales_.w, m.scales_.h
    lo, hi = m.pos_bounds_
    n_q = 300
    pos = lo + rng.uniform(-0.5, 1.5, size=(n_q, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(n_q, 4)))  # uniform on S^3: far from the data
    zq_all = np.concatenate([pos - m.attractor_pos_, w * chart(m.attractor_quat_, quat)], axis=1)
    i = rng.integers(0, len(m.samples_), 100)
    zq_all = np.concatenate([zq_all, m.samples_[i], m.samples_[i] + rng.normal(size=(100, 6))])
    cut = 36.0 * h * h
    work = _work(tree)
    f, s = np.empty(6), np.empty(6)
    for zq in zq_all:
        _check_against_scan(m.samples_, tree, zq, cut)
        wsum, dmin = clf_kernel._regress(zq, tree, h, work, f, s)
        d2 = _scan_sqdist(m.samples_, zq)
        assert dmin == d2.min()
        wt = np.where(d2 - dmin <= cut, np.exp(-(d2 - dmin) / (2 * h * h)), 0.0)
        assert wsum == pytest.approx(wt.sum(), rel=1e-13)
        for got, rows in ((f, m.targets_), (s, m.samples_)):
            scale = (wt @ np.abs(rows)).max()
            np.testing.assert_allclose(got, wt @ rows, rtol=1e-12, atol=1e-12 * scale)
