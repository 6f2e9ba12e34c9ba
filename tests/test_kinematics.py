import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from strategies import random_unit_quats, unit_quats

from se3ds_gym import kinematics as K
from se3ds_gym.preprocessing import finite_difference_twist
from se3ds_gym.quaternion import matrix_from_quat, quat_from_rotvec, quat_multiply


def _smooth_sequence(rng, n=200, dt=0.01):
    t = np.arange(n) * dt
    w = rng.normal(size=3)
    rv = np.outer(np.sin(t * 1.3), w) + np.outer(t, rng.normal(size=3))
    q = quat_multiply(quat_from_rotvec(rv), random_unit_quats(rng, 1)[0])
    p = np.cumsum(rng.normal(size=(n, 3)) * 0.01, axis=0)
    return t, p, q


def test_integrating_world_angular_velocity_reproduces_sequence(rng):
    t, p, q = _smooth_sequence(rng)
    tw = finite_difference_twist(t, p, q, "forward")
    pk, qk = p[0], q[0]
    for i in range(len(t) - 1):
        pk, qk = K.integrate_pose(pk, qk, tw[i, :3], tw[i, 3:], t[i + 1] - t[i])
        assert np.allclose(pk, p[i + 1], atol=1e-12)
        assert np.allclose(qk, q[i + 1], atol=1e-10)


def test_integrating_body_angular_velocity_reproduces_sequence(rng):
    t, _, q = _smooth_sequence(rng)
    wb = K.angular_velocity_body(q[:-1], q[1:], np.diff(t))
    qk = q[0]
    for i in range(len(t) - 1):
        qk = quat_multiply(qk, quat_from_rotvec(wb[i] * (t[i + 1] - t[i])))
        assert np.allclose(qk, q[i + 1], atol=1e-10)


@given(unit_quats(), unit_quats(), st.floats(1e-3, 1.0))
def test_world_and_body_frames_are_related_by_rotation(q0, q1, dt):
    ww = K.angular_velocity_world(q0, q1, dt)
    wb = K.angular_velocity_body(q0, q1, dt)
    # Compare the rotations they integrate to: for a relative rotation of exactly pi the sign
    # of the rotation vector is arbitrary, and the world and body frames may pick opposite ones
    # (e.g. q0 = (1, 0, 0, 5e-13), q1 = (0, 0, 1, 0)); below pi this is the same as comparing
    # the vectors.
    rot_world = matrix_from_quat(quat_from_rotvec(ww * dt))
    rot_body = matrix_from_quat(quat_from_rotvec(matrix_from_quat(q0) @ wb * dt))
    assert np.allclose(rot_world, rot_body, atol=1e-8)
    if np.linalg.norm(ww) * dt < np.pi - 1e-6:
        assert np.allclose(ww, matrix_from_quat(q0) @ wb, atol=1e-8)
    # q1 and -q1 are the same orientation: same velocity.
    assert np.allclose(ww, K.angular_velocity_world(q0, -q1, dt))


def test_angular_velocity_of_known_rotation():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = quat_from_rotvec(np.array([0.0, 0.0, 0.05]))
    assert np.allclose(K.angular_velocity_world(q0, q1, 0.1), [0, 0, 0.5])


def test_integrate_pose_batch_equals_single(rng):
    p = rng.normal(size=(5, 3))
    q = random_unit_quats(rng, 5)
    v, w = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    pb, qb = K.integrate_pose(p, q, v, w, 0.02)
    for i in range(5):
        ps, qs = K.integrate_pose(p[i], q[i], v[i], w[i], 0.02)
        assert np.allclose(pb[i], ps) and np.allclose(qb[i], qs)
    assert np.allclose(np.linalg.norm(qb, axis=1), 1.0)
    # World-frame omega rotates about a world axis: R(q_next) = Rot(w dt) R(q).
    ref = matrix_from_quat(quat_from_rotvec(w * 0.02)) @ matrix_from_quat(q)
    assert np.allclose(matrix_from_quat(qb), ref)
