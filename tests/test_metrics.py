"""Metrics against hand-computed cases and an exhaustive brute-force reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from se3ds_gym import (
    dtw_distance,
    dtw_path,
    final_pos_error,
    final_quat_error,
    quat_conjugate,
    quat_error,
    quat_error_dtw,
    quat_from_rotvec,
    quat_half_angle_error,
    quat_multiply,
    rotation_angle,
    time_to_converge,
)


def _all_warping_paths(n, m):
    """Every monotone, continuous path from (0, 0) to (n-1, m-1) (exponential; tiny n, m)."""

    def rec(i, j):
        if (i, j) == (n - 1, m - 1):
            yield [(i, j)]
            return
        for di, dj in ((1, 0), (0, 1), (1, 1)):
            if i + di < n and j + dj < m:
                for rest in rec(i + di, j + dj):
                    yield [(i, j), *rest]

    return list(rec(0, 0))


def _brute_dtw(a, b):
    """Minimum over all warping paths of the summed Euclidean cost, and one minimising path."""
    best, best_path = math.inf, None
    for path in _all_warping_paths(len(a), len(b)):
        c = sum(float(np.linalg.norm(a[i] - b[j])) for i, j in path)
        if c < best:
            best, best_path = c, path
    return best, best_path


small_traj = st.integers(1, 5).flatmap(
    lambda n: arrays(np.float64, (n, 2), elements=st.floats(-10, 10, width=32))
)


# ---------------------------------------------------------------- DTW, hand-computed
def test_dtw_identical_is_zero():
    a = np.random.default_rng(0).normal(size=(50, 3))
    assert dtw_distance(a, a) == 0.0


def test_dtw_hand_computed_1d():
    # a = 0, 1, 2 ; b = 0, 2. Cost matrix |a_i - b_j|: [[0, 2], [1, 1], [2, 0]].
    # D = [[0, 2], [1, 1], [3, 1]] -> 1 (path (0,0) (1,0)|(1,1) (2,1)).
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[0.0], [2.0]])
    assert dtw_distance(a, b) == pytest.approx(1.0)
    assert dtw_distance(b, a) == pytest.approx(1.0)


def test_dtw_hand_computed_3d_euclidean_not_squared():
    # Single samples 3-4-5 apart: the cost is the Euclidean distance 5, not 25.
    assert dtw_distance([[0.0, 0.0, 0.0]], [[3.0, 4.0, 0.0]]) == pytest.approx(5.0)
    # Two samples each, constant offset (3, 4, 0): the diagonal path costs 2 * 5 = 10;
    # the result is a sum along the path, not divided by the length.
    a = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert dtw_distance(a, a + np.array([3.0, 4.0, 0.0])) == pytest.approx(10.0)


def test_dtw_time_warp_is_free():
    # The same path sampled twice as densely costs nothing.
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[0.0], [0.0], [1.0], [1.0], [2.0], [2.0]])
    assert dtw_distance(a, b) == 0.0


@given(small_traj, small_traj)
def test_dtw_matches_brute_force(a, b):
    want, _ = _brute_dtw(a, b)
    assert dtw_distance(a, b) == pytest.approx(want, rel=1e-9, abs=1e-9)
    assert dtw_distance(b, a) == pytest.approx(want, rel=1e-9, abs=1e-9)


@given(small_traj, small_traj)
def test_dtw_path_is_a_valid_optimal_warping_path(a, b):
    d, path = dtw_path(a, b)
    assert d == pytest.approx(dtw_distance(a, b), rel=1e-12, abs=1e-12)
    assert tuple(path[0]) == (0, 0)
    assert tuple(path[-1]) == (len(a) - 1, len(b) - 1)
    steps = np.diff(path, axis=0)
    assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(axis=1) >= 1)
    cost = np.linalg.norm(a[path[:, 0]] - b[path[:, 1]], axis=1).sum()
    assert cost == pytest.approx(d, rel=1e-9, abs=1e-9)


def test_dtw_bad_input():
    with pytest.raises(ValueError, match="dimensions differ"):
        dtw_distance(np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="at least one sample"):
        dtw_distance(np.zeros((0, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        dtw_distance(np.full((3, 3), np.nan), np.zeros((3, 3)))


# ---------------------------------------------------------------- quaternion error
def test_quat_error_hand_computed():
    # A rotation of angle theta about any axis scores theta / 2.
    q_ref = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    q = quat_from_rotvec(np.array([[0.2, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, 0.6]]))
    np.testing.assert_allclose(quat_half_angle_error(q_ref, q), [0.1, 0.2, 0.3], atol=1e-12)
    assert quat_error(q_ref, q) == pytest.approx(0.2)


def test_twice_the_half_angle_is_the_rotation_angle(rng):
    # Independent computation: the angle of the relative rotation q q_ref^-1.
    q_ref = quat_from_rotvec(rng.normal(size=(50, 3)))
    q = quat_from_rotvec(rng.normal(size=(50, 3)))
    full = rotation_angle(quat_multiply(q, quat_conjugate(q_ref)))
    np.testing.assert_allclose(2.0 * quat_half_angle_error(q_ref, q), full, atol=1e-9)
    np.testing.assert_allclose(2.0 * quat_half_angle_error(q_ref, -q), full, atol=1e-9)


def test_quat_error_q_and_minus_q_score_the_same(rng):
    q_ref = quat_from_rotvec(rng.normal(size=(20, 3)))
    q = quat_from_rotvec(rng.normal(size=(20, 3)))
    signs = np.where(rng.random(20) < 0.5, -1.0, 1.0)[:, None]
    assert quat_error(q_ref, q) == pytest.approx(quat_error(q_ref, signs * q), abs=1e-12)
    assert quat_error(q_ref, q) == pytest.approx(quat_error(-q_ref, q), abs=1e-12)
    assert quat_error(q, -q) == pytest.approx(0.0, abs=1e-7)


def test_quat_error_near_pi():
    # A half turn scores pi / 2 from either sign (clipping keeps arccos finite).
    q = np.array([[0.0, 1.0, 0.0, 0.0]])
    assert quat_error([[1.0, 0.0, 0.0, 0.0]], q) == pytest.approx(np.pi / 2)


def test_quat_error_shape_mismatch():
    with pytest.raises(ValueError, match="equal length"):
        quat_error(np.tile([1.0, 0, 0, 0], (3, 1)), np.tile([1.0, 0, 0, 0], (4, 1)))
    with pytest.raises(ValueError, match="unit quaternions"):
        quat_error([[2.0, 0, 0, 0]], [[1.0, 0, 0, 0]])


def test_quat_error_dtw_follows_the_position_alignment():
    # The reproduction follows the same path at half the speed (each demo pose twice); its
    # orientation matches the demo's pose for pose, so the DTW-aligned error is zero while the
    # time-aligned error over the demo's duration is not.
    t = np.linspace(0.0, 1.0, 21)
    pos_ref = np.stack([t, 0 * t, 0 * t], axis=1)
    q_ref = quat_from_rotvec(np.stack([0 * t, 0 * t, t], axis=1))
    slow = np.repeat(np.arange(21), 2)
    pos, q = pos_ref[slow], q_ref[slow]
    assert quat_error(q_ref, q[:21]) > 0.1
    assert quat_error_dtw(pos_ref, q_ref, pos, q) == pytest.approx(0.0, abs=1e-7)
    assert quat_error_dtw(pos_ref, q_ref, pos, -q) == pytest.approx(0.0, abs=1e-7)


# ---------------------------------------------------------------- attractor metrics
def test_final_errors_hand_computed():
    pos = np.array([[5.0, 5.0, 5.0], [1.0, 2.0, 2.0]])
    assert final_pos_error(pos, [0.0, 0.0, 0.0]) == pytest.approx(3.0)
    q = quat_from_rotvec(np.array([[1.0, 0, 0], [0, 0, 0.5]]))
    assert final_quat_error(q, [1.0, 0, 0, 0]) == pytest.approx(0.25)
    assert final_quat_error(-q, [1.0, 0, 0, 0]) == pytest.approx(0.25)
    assert final_quat_error(q, [-1.0, 0, 0, 0]) == pytest.approx(0.25)


def test_time_to_converge_hand_computed():
    t = np.arange(6) * 0.5
    # Distances to the origin: 4, 0.5, 3, 0.5, 0.2, 0.1; tolerance 1 -> stays in from t = 1.5.
    pos = np.array([[4.0, 0, 0], [0.5, 0, 0], [3.0, 0, 0], [0.5, 0, 0], [0.2, 0, 0], [0.1, 0, 0]])
    quat = np.tile([1.0, 0, 0, 0], (6, 1))
    att_p, att_q = np.zeros(3), np.array([1.0, 0, 0, 0])
    assert time_to_converge(t, pos, quat, att_p, att_q, pos_tol=1.0, quat_tol=0.1) == 1.5
    # Orientation still outside the tolerance at sample 3 (half-angle 0.15) -> 2.0.
    quat[3] = quat_from_rotvec([0.3, 0.0, 0.0])
    assert time_to_converge(t, pos, quat, att_p, att_q, pos_tol=1.0, quat_tol=0.1) == 2.0
    # -q at the attractor counts as converged.
    assert time_to_converge(t, pos, -quat, att_p, att_q, pos_tol=1.0, quat_tol=0.1) == 2.0
    # Never inside at the end -> NaN; always inside -> 0.
    assert math.isnan(time_to_converge(t, pos, quat, att_p, att_q, pos_tol=0.05, quat_tol=1.0))
    assert time_to_converge(t, pos, quat, att_p, att_q, pos_tol=10.0, quat_tol=1.0) == 0.0


def test_time_to_converge_bad_input():
    t = np.arange(3.0)
    pos, quat = np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1))
    with pytest.raises(ValueError, match="pos_tol"):
        time_to_converge(t, pos, quat, np.zeros(3), quat[0], pos_tol=-1.0, quat_tol=0.1)
    with pytest.raises(ValueError, match=r"pos: expected shape \(3, 3\)"):
        time_to_converge(t, pos[:2], quat, np.zeros(3), quat[0], pos_tol=1.0, quat_tol=0.1)


def test_quat_error_dtw_with_a_precomputed_path(rng):
    pos_ref, pos = rng.normal(size=(30, 3)), rng.normal(size=(25, 3))
    q_ref = quat_from_rotvec(rng.normal(size=(30, 3)))
    q = quat_from_rotvec(rng.normal(size=(25, 3)))
    _, path = dtw_path(pos_ref, pos)
    want = quat_error_dtw(pos_ref, q_ref, pos, q)
    assert quat_error_dtw(pos_ref, q_ref, pos, q, path=path) == want
    with pytest.raises(ValueError, match=r"path: expected integer index pairs"):
        quat_error_dtw(pos_ref, q_ref, pos, q, path=path[1:])
