"""The twist is executed faithfully: constant twists along / about each world axis reach the
commanded displacement within 2 %, with cross-axis drift under 3 mm and 0.01 rad."""

import numpy as np
import pytest

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs.diagnostics import measure_twist_tracking

pytestmark = pytest.mark.sim

# A start pose in free space (15 cm above and in front of the box).
_START = {"eef_pos": np.array([-0.06, -0.28, 1.06])}


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_linear_velocity_is_tracked(box_env, axis):
    twist = np.zeros(6)
    twist[axis] = 0.05
    r = measure_twist_tracking(box_env, twist, 2.0, options=_START)
    assert np.allclose(r.commanded[axis], 0.1)
    assert abs(r.rel_error) < 0.02
    assert r.cross_pos_m < 0.003
    assert r.cross_rot_rad < 0.01
    assert abs(r.lag_s) < 0.05


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_angular_velocity_is_tracked(box_env, axis):
    twist = np.zeros(6)
    twist[3 + axis] = 0.5
    r = measure_twist_tracking(box_env, twist, 1.0, options=_START)
    assert np.allclose(r.commanded[3 + axis], 0.5)
    assert abs(r.rel_error) < 0.02
    assert r.cross_pos_m < 0.003
    assert r.cross_rot_rad < 0.01
    assert abs(r.lag_s) < 0.05


def test_measurement_rejects_mixed_twists(box_env):
    with pytest.raises(ValueError, match="pure translation or a pure rotation"):
        measure_twist_tracking(box_env, [0.01, 0, 0, 0.1, 0, 0], 0.5)
