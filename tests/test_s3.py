import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from strategies import random_unit_quats, tangent_vectors, unit_quats

from se3ds_gym import s3
from se3ds_gym.quaternion import quat_from_rotvec, quat_multiply, rotation_angle


@given(unit_quats(), unit_quats())
def test_exp_log_round_trip(p, q):
    v = s3.s3_log(p, q)
    assert np.all(np.isfinite(v))
    d = s3.s3_distance(p, q)
    if d < np.pi - 1e-6:  # at exactly antipodal points the geodesic is not unique
        assert np.allclose(s3.s3_exp(p, v), q, atol=1e-9)


@given(unit_quats(), unit_quats())
def test_log_norm_is_distance_and_tangent(p, q):
    v = s3.s3_log(p, q)
    d = s3.s3_distance(p, q)
    assert np.isclose(np.linalg.norm(v), d, atol=1e-9)
    assert abs(v @ p) < 1e-9
    assert np.isclose(d, np.arccos(np.clip(p @ q, -1, 1)), atol=1e-6)


@given(unit_quats())
def test_log_of_self_and_exp_of_zero(p):
    assert np.array_equal(s3.s3_log(p, p), np.zeros(4)) or np.allclose(s3.s3_log(p, p), 0)
    assert np.allclose(s3.s3_exp(p, np.zeros(4)), p)
    assert s3.s3_distance(p, p) == pytest.approx(0.0, abs=1e-12)


@given(unit_quats(), st.sampled_from([0.0, 1e-15, 1e-12, 1e-9, 1e-6]))
def test_near_antipodal_is_finite(p, eps):
    other = quat_multiply(p, quat_from_rotvec(np.array([0.0, eps, 0.0])))
    q = -other
    v = s3.s3_log(p, q)
    assert np.all(np.isfinite(v))
    assert np.isclose(np.linalg.norm(v), s3.s3_distance(p, q), atol=1e-6)
    assert abs(v @ p) < 1e-9
    t = s3.s3_parallel_transport(p, q, np.r_[0.0, 0.0, 0.0, 0.0])
    assert np.all(np.isfinite(t))


@given(unit_quats(), unit_quats(), st.data())
def test_parallel_transport_isometry_and_tangency(p, q, data):
    if s3.s3_distance(p, q) > np.pi - 1e-6:
        return
    a = data.draw(tangent_vectors(p))
    b = data.draw(tangent_vectors(p))
    ta = s3.s3_parallel_transport(p, q, a)
    tb = s3.s3_parallel_transport(p, q, b)
    assert abs(ta @ q) < 1e-9 * max(1.0, np.linalg.norm(a))
    assert np.isclose(ta @ tb, a @ b, atol=1e-9)
    # Transporting back returns the original vector.
    assert np.allclose(s3.s3_parallel_transport(q, p, ta), a, atol=1e-9)


@given(unit_quats(), unit_quats())
def test_parallel_transport_of_log_direction(p, q):
    """The geodesic's own velocity transports to minus the log pointing back."""
    d = s3.s3_distance(p, q)
    if d < 1e-6 or d > np.pi - 1e-6:
        return
    t = s3.s3_parallel_transport(p, q, s3.s3_log(p, q))
    assert np.allclose(t, -s3.s3_log(q, p), atol=1e-8)


def test_parallel_transport_matches_paper_formula(rng):
    p, q = random_unit_quats(rng, 200), random_unit_quats(rng, 200)
    v = rng.normal(size=(200, 4))
    v -= np.sum(v * p, axis=1, keepdims=True) * p
    lpq, lqp = s3.s3_log(p, q), s3.s3_log(q, p)
    d2 = s3.s3_distance(p, q)[:, None] ** 2
    paper = v - np.sum(lpq * v, axis=1, keepdims=True) / d2 * (lpq + lqp)
    assert np.allclose(s3.s3_parallel_transport(p, q, v), paper, atol=1e-9)


def test_tangent_basis(rng):
    p = random_unit_quats(rng, 20)
    B = s3.s3_tangent_basis(p)
    assert B.shape == (20, 4, 3)
    assert np.allclose(np.swapaxes(B, -1, -2) @ B, np.eye(3), atol=1e-12)
    assert np.allclose(np.einsum("nij,ni->nj", B, p), 0, atol=1e-12)
    # Coordinates of log_p(q) in this basis are half the body-frame rotation vector.
    rv = rng.normal(size=(20, 3)) * 0.5
    q = quat_multiply(p, quat_from_rotvec(rv))
    coords = np.einsum("nij,ni->nj", B, s3.s3_log(p, q))
    assert np.allclose(coords, rv / 2, atol=1e-9)


def test_batch_equals_single(rng):
    p, q = random_unit_quats(rng, 6), random_unit_quats(rng, 6)
    v = s3.s3_log(p, q)
    e = s3.s3_exp(p, 0.3 * v)
    t = s3.s3_parallel_transport(p, q, v)
    for i in range(6):
        assert np.allclose(v[i], s3.s3_log(p[i], q[i]))
        assert np.allclose(e[i], s3.s3_exp(p[i], 0.3 * v[i]))
        assert np.allclose(t[i], s3.s3_parallel_transport(p[i], q[i], v[i]))
        assert np.isclose(s3.s3_distance(p, q)[i], s3.s3_distance(p[i], q[i]))
    # Broadcasting one point against many.
    assert np.allclose(s3.s3_log(p[0], q), s3.s3_log(np.repeat(p[:1], 6, 0), q))


def test_distance_is_half_rotation_angle(rng):
    p, q = random_unit_quats(rng, 50), random_unit_quats(rng, 50)
    q = np.where((np.sum(p * q, 1) < 0)[:, None], -q, q)  # same hemisphere
    rel = quat_multiply(np.array([1, -1, -1, -1.0]) * p, q)
    assert np.allclose(2 * s3.s3_distance(p, q), rotation_angle(rel))


def test_frechet_mean_of_symmetric_cloud(rng):
    center = random_unit_quats(rng, 1)[0]
    B = s3.s3_tangent_basis(center)
    offs = rng.normal(size=(30, 3)) * 0.2
    pts = s3.s3_exp(center, np.concatenate([offs, -offs]) @ B.T)  # symmetric about center
    res = s3.s3_frechet_mean(pts)
    assert res.converged and res.n_iter < 50
    assert np.allclose(res.mean, center, atol=1e-10)
    # The mean zeroes the average log (first-order optimality).
    assert np.linalg.norm(s3.s3_log(res.mean, pts).mean(0)) < 1e-10


def test_frechet_mean_weights_and_cap(rng):
    pts = random_unit_quats(rng, 2)
    pts[1] = pts[1] if pts[0] @ pts[1] > 0 else -pts[1]
    res = s3.s3_frechet_mean(pts, weights=[1.0, 0.0])
    assert np.allclose(res.mean, pts[0], atol=1e-10)
    mid = s3.s3_frechet_mean(pts).mean
    assert np.allclose(mid, s3.s3_interpolate(pts[0], pts[1], 0.5), atol=1e-9)
    capped = s3.s3_frechet_mean(random_unit_quats(rng, 10), max_iter=1, tol=0.0)
    assert capped.n_iter == 1 and not capped.converged


def test_frechet_mean_bad_input():
    with pytest.raises(ValueError, match=r"shape \(N, 4\)"):
        s3.s3_frechet_mean(np.zeros((0, 4)))
    with pytest.raises(ValueError, match="weights"):
        s3.s3_frechet_mean(np.eye(4), weights=[1, -1, 0, 0])


def test_interpolate_endpoints(rng):
    p, q = random_unit_quats(rng, 5), random_unit_quats(rng, 5)
    assert np.allclose(s3.s3_interpolate(p, q, np.zeros(5)), p)
    assert np.allclose(s3.s3_interpolate(p, q, np.ones(5)), q, atol=1e-9)
