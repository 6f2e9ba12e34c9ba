"""The NODE's 6-D pose state and the twist of a state velocity, against independent math."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from baselines._node_state import (
    left_jacobian_apply,
    pose_from_state,
    same_hemisphere,
    state_from_pose,
    twist_from_state_velocity,
)
from se3ds_gym.kinematics import angular_velocity_world
from se3ds_gym.quaternion import (
    matrix_from_quat,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    rotvec_from_quat,
)

finite = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = arrays(np.float64, 3, elements=finite)
vec4 = arrays(np.float64, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 0.1)


def _norm(rng, ori_std=None):
    return {
        "pos_mean": rng.normal(size=3),
        "pos_scale": rng.uniform(0.2, 3.0, size=3),
        "quat_att": quat_normalize(rng.normal(size=4)),
        "ori_mean": rng.uniform(-0.1, 0.1, size=3),
        "ori_std": rng.uniform(0.01, 0.5, size=3) if ori_std is None else np.asarray(ori_std),
    }


def _state_of_u(norm, pos_part, u):
    return np.concatenate([pos_part, (u - norm["ori_mean"]) / norm["ori_std"]], axis=-1)


def _twist_kw(norm):
    return {k: norm[k] for k in ("pos_scale", "quat_att", "ori_mean", "ori_std")}


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _left_jacobian_matrix_fd(r, eps=1e-6):
    """Columns ``k`` with ``[k]_x = (d/de R(r + e a_i)) R(r)^T`` for unit vectors ``a_i``
    (central differences of rotation matrices; independent of the closed form)."""
    r_mat = matrix_from_quat(quat_from_rotvec(r))
    cols = []
    for i in range(3):
        a = np.eye(3)[i]
        d = (matrix_from_quat(quat_from_rotvec(r + eps * a))
             - matrix_from_quat(quat_from_rotvec(r - eps * a))) / (2 * eps)  # fmt: skip
        w = d @ r_mat.T
        cols.append([w[2, 1], w[0, 2], w[1, 0]])
    return np.array(cols).T


@given(vec3.map(lambda v: 3.0 * v), vec3)
def test_left_jacobian_matches_finite_differences_of_rotations(r, a):
    if np.linalg.norm(r) > 3.1:  # beyond pi the rotation vector is not the principal one
        r = r * 3.1 / np.linalg.norm(r)
    want = _left_jacobian_matrix_fd(r) @ a
    np.testing.assert_allclose(left_jacobian_apply(r, a), want, atol=1e-6)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 1e-4 * (1 - 1e-9), 1e-4, 1e-3, np.pi - 1e-6])
def test_left_jacobian_near_zero_and_pi(angle):
    rng = np.random.default_rng(3)
    axis = quat_normalize(rng.normal(size=3))
    r, a = angle * axis, rng.normal(size=3)
    # Closed form evaluated in long double as an independent reference.
    t = np.longdouble(angle)
    if angle == 0.0:
        c1, c2 = np.longdouble(0.5), np.longdouble(1.0 / 6.0)
    else:
        c1 = (1 - np.cos(t)) / t**2 if angle > 1e-3 else 0.5 - t**2 / 24 + t**4 / 720
        c2 = (t - np.sin(t)) / t**3 if angle > 1e-3 else 1.0 / 6 - t**2 / 120 + t**4 / 5040
    k = _skew(r)
    want = (np.eye(3) + float(c1) * k + float(c2) * k @ k) @ a
    np.testing.assert_allclose(left_jacobian_apply(r, a), want, rtol=1e-12, atol=1e-15)
    # Identity at zero; J_l(r) r = r (rotation about the axis itself).
    np.testing.assert_allclose(left_jacobian_apply(r, r), r, atol=1e-15)


@given(vec3, vec3, vec4)
def test_state_round_trip(pos_raw, tangent, q_att_raw):
    rng = np.random.default_rng(0)
    norm = _norm(rng)
    norm["quat_att"] = q_att_raw / np.linalg.norm(q_att_raw)
    u = tangent * 0.45 * np.pi
    if np.linalg.norm(u) >= 0.499 * np.pi:  # beyond the hemisphere of q_att
        return
    x = _state_of_u(norm, pos_raw, u)
    pos, quat = pose_from_state(x, **norm)
    np.testing.assert_allclose(np.linalg.norm(quat), 1.0, atol=1e-12)
    np.testing.assert_allclose(state_from_pose(pos, quat, **norm), x, atol=1e-9)
    # q and -q are one rotation and one state.
    np.testing.assert_allclose(state_from_pose(pos, -quat, **norm), x, atol=1e-9)


def test_state_of_the_attractor_is_zero_and_log_coordinates_are_half_the_body_rotvec():
    rng = np.random.default_rng(1)
    norm = {**_norm(rng, ori_std=np.ones(3)), "ori_mean": np.zeros(3)}
    qa = norm["quat_att"]
    x = state_from_pose(norm["pos_mean"], qa, **norm)
    np.testing.assert_allclose(x, 0.0, atol=1e-15)
    q = quat_normalize(rng.normal(size=(50, 4)))
    u = state_from_pose(np.zeros((50, 3)), q, **norm)[:, 3:]
    body = rotvec_from_quat(quat_multiply(quat_conjugate(qa), q))  # frame of q_att
    np.testing.assert_allclose(u, 0.5 * body, atol=1e-12)


def test_same_hemisphere():
    qa = quat_normalize(np.array([0.3, -0.2, 0.9, 0.1]))
    q = quat_normalize(np.random.default_rng(2).normal(size=(40, 4)))
    out = same_hemisphere(q, qa)
    assert np.all(out @ qa >= 0)
    np.testing.assert_array_equal(np.abs(out), np.abs(q))


@pytest.mark.parametrize("seed", range(5))
def test_twist_from_state_velocity_matches_finite_differences(seed):
    """Move along x(t) = x + t xdot; the pose's finite-difference twist must match."""
    rng = np.random.default_rng(seed)
    norm = _norm(rng)
    n = 20
    u = rng.normal(size=(n, 3))
    u *= rng.uniform(0.0, 1.45, size=(n, 1)) / np.linalg.norm(u, axis=1, keepdims=True)
    u[0] = 0.0  # at the attractor
    u[1] = 1e-7  # next to it
    x = _state_of_u(norm, rng.normal(size=(n, 3)), u)
    xdot = rng.normal(size=(n, 6)) / np.r_[np.ones(3), norm["ori_std"]]
    eps = 1e-6
    p0, q0 = pose_from_state(x - eps * xdot, **norm)
    p1, q1 = pose_from_state(x + eps * xdot, **norm)
    v, w = twist_from_state_velocity(x, xdot, **_twist_kw(norm))
    np.testing.assert_allclose(v, (p1 - p0) / (2 * eps), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(w, angular_velocity_world(q0, q1, 2 * eps), rtol=1e-5, atol=1e-6)
