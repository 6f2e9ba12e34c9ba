import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from strategies import random_unit_quats, unit_quats

from se3ds_gym import quaternion as Q


def same_rotation(a, b, atol=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    return np.allclose(a, b, atol=atol) or np.allclose(a, -b, atol=atol)


def test_product_identity_and_inverse(rng):
    q = random_unit_quats(rng, 50)
    ident = np.array([1.0, 0, 0, 0])
    assert np.allclose(Q.quat_multiply(ident, q), q)
    assert np.allclose(Q.quat_multiply(q, Q.quat_conjugate(q)), ident, atol=1e-12)


def test_product_matches_scipy_composition(rng):
    a, b = random_unit_quats(rng, 100), random_unit_quats(rng, 100)
    ra = Rotation.from_quat(a, scalar_first=True)
    rb = Rotation.from_quat(b, scalar_first=True)
    ref = (ra * rb).as_quat(scalar_first=True)
    got = Q.quat_multiply(a, b)
    for g, r in zip(got, ref, strict=True):
        assert same_rotation(g, r)


def test_product_is_not_commutative():
    i = np.array([0.0, 1, 0, 0])
    j = np.array([0.0, 0, 1, 0])
    assert np.allclose(Q.quat_multiply(i, j), [0, 0, 0, 1])
    assert np.allclose(Q.quat_multiply(j, i), [0, 0, 0, -1])


@given(unit_quats())
def test_matrix_round_trip_and_scipy(q):
    R = Q.matrix_from_quat(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R, Rotation.from_quat(q, scalar_first=True).as_matrix(), atol=1e-12)
    q2 = Q.quat_from_matrix(R)
    assert q2[0] >= 0
    assert same_rotation(q2, q, atol=1e-9)


@given(unit_quats())
def test_rotvec_round_trip_and_scipy(q):
    r = Q.rotvec_from_quat(q)
    assert np.all(np.isfinite(r))
    assert np.linalg.norm(r) <= np.pi + 1e-12
    ref = Rotation.from_quat(q, scalar_first=True).as_rotvec()
    # At angle pi, r and -r are the same rotation.
    assert np.allclose(r, ref, atol=1e-8) or np.isclose(np.linalg.norm(r), np.pi, atol=1e-6)
    assert same_rotation(Q.quat_from_rotvec(r), q, atol=1e-9)


@given(st.floats(0.0, 1e-6), st.integers(0, 2))
def test_rotvec_small_angles_exact(angle, axis):
    r = np.zeros(3)
    r[axis] = angle
    q = Q.quat_from_rotvec(r)
    assert np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(Q.rotvec_from_quat(q), r, rtol=1e-9, atol=1e-300)


def test_rotvec_sign_invariant(rng):
    q = random_unit_quats(rng, 100)
    assert np.allclose(Q.rotvec_from_quat(q), Q.rotvec_from_quat(-q))
    assert np.allclose(Q.rotation_angle(q), Q.rotation_angle(-q))
    assert np.allclose(Q.rotation_angle(q), np.linalg.norm(Q.rotvec_from_quat(q), axis=1))


def test_canonical_sign():
    q = np.array([[-0.5, 0.5, 0.5, 0.5], [0.0, -1.0, 0.0, 0.0], [0.5, -0.5, 0.5, 0.5]])
    c = Q.quat_canonical(q)
    assert np.allclose(c[0], [0.5, -0.5, -0.5, -0.5])
    assert np.allclose(c[1], [0.0, 1.0, 0.0, 0.0])
    assert np.allclose(c[2], q[2])
    assert np.allclose(Q.quat_canonical(-q), c)


def test_xyzw_round_trip_and_scipy(rng):
    q = random_unit_quats(rng, 10)
    xyzw = Q.quat_xyzw_from_wxyz(q)
    assert np.allclose(xyzw[:, 3], q[:, 0]) and np.allclose(xyzw[:, :3], q[:, 1:])
    ref = Rotation.from_quat(q, scalar_first=True).as_quat()  # scipy: x, y, z, w
    for a, b in zip(xyzw, ref, strict=True):
        assert same_rotation(a, b)
    assert np.allclose(Q.quat_wxyz_from_xyzw(xyzw), q)


def test_make_continuous(rng):
    base = random_unit_quats(rng, 1)[0]
    # A slowly rotating sequence with random sign flips.
    rv = np.linspace(0, 1.5, 40)[:, None] * np.array([0.3, -0.2, 0.9])
    seq = Q.quat_multiply(Q.quat_from_rotvec(rv), base)
    signs = np.where(rng.random(40) < 0.3, -1.0, 1.0)
    signs[0] = 1.0
    fixed, n = Q.quat_make_continuous(seq * signs[:, None])
    assert np.allclose(fixed, seq)
    assert n == int(np.count_nonzero(np.diff(signs) != 0))
    # Batch over a leading dimension equals per-sequence results.
    batch = np.stack([seq * signs[:, None], -seq])
    fb, nb = Q.quat_make_continuous(batch)
    assert np.allclose(fb[0], seq) and np.allclose(fb[1], -seq)
    assert nb == n


def test_batch_equals_single(rng):
    a, b = random_unit_quats(rng, 7), random_unit_quats(rng, 7)
    prod = Q.quat_multiply(a, b)
    R = Q.matrix_from_quat(a.reshape(7, 1, 4))
    for i in range(7):
        assert np.allclose(prod[i], Q.quat_multiply(a[i], b[i]))
        assert np.allclose(R[i, 0], Q.matrix_from_quat(a[i]))
        assert np.allclose(Q.rotvec_from_quat(a)[i], Q.rotvec_from_quat(a[i]))


def test_normalize_rejects_zero():
    with pytest.raises(ValueError, match="zero quaternion"):
        Q.quat_normalize(np.zeros(4))
