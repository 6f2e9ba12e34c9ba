"""The orientation representation: chart, its inverse, and the chart-velocity <-> twist maps."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from strategies import unit_quats

from policies._chart import (
    angular_velocity_from_chart_velocity,
    chart,
    chart_velocity,
    chart_velocity_from_angular_velocity,
    left_jacobian,
    quat_from_chart,
)
from se3ds_gym import (
    angular_velocity_world,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    rotvec_from_quat,
)


def _same_rotation(a, b, atol=1e-9):
    return np.allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=atol)


@given(unit_quats(), unit_quats())
def test_chart_is_half_the_body_rotvec_and_sign_invariant(q_att, q):
    x = chart(q_att, q)
    assert np.linalg.norm(x) <= np.pi / 2 + 1e-12
    np.testing.assert_allclose(chart(q_att, -q), x, atol=1e-12)
    # independent: half the rotation vector of conj(q_att) * q (shorter rotation)
    want = 0.5 * rotvec_from_quat(quat_multiply(quat_conjugate(q_att), q))
    if np.linalg.norm(want) < np.pi / 2 - 1e-6:  # away from the rotations by pi
        np.testing.assert_allclose(x, want, atol=1e-9)
    assert _same_rotation(quat_from_chart(q_att, x), q)


@given(unit_quats(), st.integers(0, 2**31 - 1))
def test_quat_from_chart_inverts_chart_in_the_open_ball(q_att, seed):
    x = np.random.default_rng(seed).uniform(-0.9, 0.9, size=(20, 3))
    np.testing.assert_allclose(chart(q_att, quat_from_chart(q_att, x)), x, atol=1e-9)


def test_left_jacobian_matches_finite_differences_of_the_exponential():
    rng = np.random.default_rng(0)
    for r in [np.zeros(3), np.array([1e-6, 0, 0]), *rng.normal(size=(5, 3)), [0, 0, 3.1]]:
        r = np.asarray(r, dtype=float)
        h = 1e-6
        q = quat_from_rotvec(r)
        jac = np.empty((3, 3))
        for j in range(3):
            dr = np.zeros(3)
            dr[j] = h
            # world-frame angular velocity of exp(r + t dr) at t = 0
            jac[:, j] = angular_velocity_world(
                quat_from_rotvec(r - dr), quat_from_rotvec(r + dr), 2 * h
            )
        np.testing.assert_allclose(left_jacobian(r), jac, atol=1e-6)
        assert q.shape == (4,)


@given(unit_quats(), st.integers(0, 2**31 - 1))
def test_angular_velocity_moves_the_chart_point_with_the_chart_velocity(q_att, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.8, 0.8, size=3)
    xdot = rng.normal(size=3)
    h = 1e-6
    want = angular_velocity_world(
        quat_from_chart(q_att, x - h * xdot), quat_from_chart(q_att, x + h * xdot), 2 * h
    )
    got = angular_velocity_from_chart_velocity(q_att, x, xdot)
    np.testing.assert_allclose(got, want, atol=1e-5 * max(1.0, np.abs(want).max()))
    np.testing.assert_allclose(chart_velocity_from_angular_velocity(q_att, x, got), xdot, atol=1e-9)


def test_chart_velocity_is_the_forward_difference_and_ignores_sign_flips():
    rng = np.random.default_rng(1)
    q_att = quat_from_rotvec(rng.normal(size=3))
    x = np.cumsum(rng.normal(scale=0.01, size=(50, 3)), axis=0) + 0.3
    q = quat_from_chart(q_att, x)
    t = np.cumsum(rng.uniform(0.01, 0.02, size=50))
    v = chart_velocity(q_att, q, t)
    np.testing.assert_allclose(v[:-1], np.diff(x, axis=0) / np.diff(t)[:, None], atol=1e-9)
    np.testing.assert_array_equal(v[-1], 0.0)
    q_mixed = q * np.where(np.arange(50) % 3 == 0, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(chart_velocity(q_att, q_mixed, t), v, atol=1e-9)
