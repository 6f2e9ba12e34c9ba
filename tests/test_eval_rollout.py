"""The rollout's displacement hook (used by the ``perturbed`` scenario)."""

from __future__ import annotations

import numpy as np
import pytest

from se3ds_gym import Displacement, quat_from_rotvec, quat_multiply, rollout


class _Still:
    """Zero twist everywhere: the state only moves when it is displaced."""

    def predict(self, pos, quat):
        return np.zeros_like(pos), np.zeros((len(pos), 3))


class _ToOrigin:
    def predict(self, pos, quat):
        return -pos, np.zeros((len(pos), 3))


def test_displacement_moves_each_member_at_its_own_step():
    pos0 = np.zeros((2, 3))
    quat0 = np.tile([1.0, 0, 0, 0], (2, 1))
    dq = quat_from_rotvec(np.array([[0.0, 0.0, 0.3], [0.2, 0.0, 0.0]]))
    disp = Displacement(np.array([2, 4]), np.array([[1.0, 0, 0], [0, 2.0, 0]]), dq)
    r = rollout(_Still(), pos0, quat0, dt=0.1, n_steps=6, displacement=disp)
    np.testing.assert_allclose(r.pos[0, :2], 0.0)
    np.testing.assert_allclose(r.pos[0, 2:], [[1.0, 0, 0]] * 4)
    np.testing.assert_allclose(r.pos[1, :4], 0.0)
    np.testing.assert_allclose(r.pos[1, 4:], [[0, 2.0, 0]] * 2)
    np.testing.assert_allclose(r.quat[0, 2:], np.tile(dq[0], (4, 1)), atol=1e-12)
    np.testing.assert_allclose(r.quat[1, 4:], np.tile(dq[1], (2, 1)), atol=1e-12)


def test_displacement_rotation_is_world_frame():
    q0 = quat_from_rotvec([0.0, 0.5, 0.0])
    dq = quat_from_rotvec([0.0, 0.0, 0.4])
    disp = Displacement(np.array([1]), np.zeros((1, 3)), dq[None])
    r = rollout(_Still(), np.zeros(3), q0, dt=0.1, n_steps=3, displacement=disp)
    np.testing.assert_allclose(r.quat[0, 1], quat_multiply(dq, q0), atol=1e-12)


def test_no_displacement_equals_plain_rollout():
    pos0 = np.array([[1.0, 2.0, 3.0]])
    q0 = np.array([[1.0, 0, 0, 0]])
    a = rollout(_ToOrigin(), pos0, q0, dt=0.05, n_steps=20)
    disp = Displacement(np.array([10]), np.zeros((1, 3)), q0)
    b = rollout(_ToOrigin(), pos0, q0, dt=0.05, n_steps=20, displacement=disp)
    np.testing.assert_array_equal(a.pos, b.pos)
    # After a push the dynamics continue from the displaced state.
    disp = Displacement(np.array([10]), np.array([[1.0, 0, 0]]), q0)
    c = rollout(_ToOrigin(), pos0, q0, dt=0.05, n_steps=20, displacement=disp)
    np.testing.assert_array_equal(c.pos[0, :10], a.pos[0, :10])
    np.testing.assert_allclose(c.pos[0, 10], a.pos[0, 10] + [1.0, 0, 0])
    np.testing.assert_allclose(c.pos[0, 11], 0.95 * c.pos[0, 10])


def test_displacement_bad_input():
    q0 = np.array([[1.0, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"displacement.step: expected values in \[0, 4\]"):
        rollout(
            _Still(),
            np.zeros((1, 3)),
            q0,
            dt=0.1,
            n_steps=5,
            displacement=Displacement(np.array([5]), np.zeros((1, 3)), q0),
        )
    with pytest.raises(ValueError, match=r"displacement\.step: expected 1 integers"):
        rollout(
            _Still(),
            np.zeros((1, 3)),
            q0,
            dt=0.1,
            n_steps=5,
            displacement=Displacement(np.array([1.5]), np.zeros((1, 3)), q0),
        )
    with pytest.raises(ValueError, match=r"displacement.pos: expected shape \(1, 3\)"):
        rollout(
            _Still(),
            np.zeros((1, 3)),
            q0,
            dt=0.1,
            n_steps=5,
            displacement=Displacement(np.array([1]), np.zeros((2, 3)), q0),
        )
