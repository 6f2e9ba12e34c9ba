import numpy as np
import pytest

from se3ds_gym import rollout
from se3ds_gym.quaternion import quat_from_rotvec, quat_multiply


class LinearToOrigin:
    """v = -k p, omega = constant: exact solutions are known."""

    def __init__(self, k, omega):
        self.k, self.omega = k, np.asarray(omega, dtype=float)

    def predict(self, pos, quat):
        pos = np.asarray(pos)
        return -self.k * pos, np.broadcast_to(self.omega, pos.shape).copy()


def test_rollout_matches_explicit_euler_and_exact_rotation():
    pol = LinearToOrigin(2.0, [0.0, 0.0, 0.3])
    p0 = np.array([[1.0, -2.0, 0.5], [0.0, 1.0, 0.0]])
    q0 = np.array([[1.0, 0, 0, 0], [0.0, 1, 0, 0]])
    r = rollout(pol, p0, q0, dt=0.01, n_steps=101)
    assert r.pos.shape == (2, 101, 3) and r.quat.shape == (2, 101, 4)
    assert np.allclose(r.t[-1], 1.0)
    assert np.allclose(r.pos[:, -1], p0 * (1 - 0.02) ** 100)
    ref = quat_multiply(quat_from_rotvec(np.array([0.0, 0.0, 0.3])), q0)
    assert np.allclose(r.quat[:, -1], ref, atol=1e-12)
    assert np.allclose(r.lin_vel[:, 0], -2.0 * p0)
    single = rollout(pol, p0[0], q0[0], dt=0.01, n_steps=101)
    assert np.allclose(single.pos[0], r.pos[0])


def test_rollout_bad_input():
    pol = LinearToOrigin(1.0, [0, 0, 0])
    with pytest.raises(ValueError, match="dt"):
        rollout(pol, np.zeros(3), [1, 0, 0, 0], dt=0.0, n_steps=3)
    with pytest.raises(ValueError, match="n_steps"):
        rollout(pol, np.zeros(3), [1, 0, 0, 0], dt=0.1, n_steps=0)
    with pytest.raises(ValueError, match="quat0"):
        rollout(pol, np.zeros(3), [2, 0, 0, 0], dt=0.1, n_steps=3)
