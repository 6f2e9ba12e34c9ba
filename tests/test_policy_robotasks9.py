"""The policies on real data (one RoboTasks9 task): fit, stability, reproduction accuracy.

The full per-task figures are measured by benchmarks/bench_policy_accuracy.py; this test guards
against regressions with bounds well above the measured values (openbox: DTW 761, quaternion
error 0.060 rad when this was written).
"""

from __future__ import annotations

import numpy as np
import pytest

from policies import SE3LPVDS, check_stability
from se3ds_gym import dtw_distance, load_robotasks9, quat_error, rollout


@pytest.fixture(scope="module")
def openbox(robotasks9_dir):
    return load_robotasks9(robotasks9_dir, "openbox")


@pytest.fixture(scope="module")
def model(openbox):
    return SE3LPVDS().fit(openbox)


def test_fit_on_a_real_task(model, openbox):
    assert all(s == "optimal" for s in model.solver_status_.values())
    assert model.pos_unit_ == "cm"
    np.testing.assert_allclose(model.attractor_pos_, openbox[0].pos[-1], atol=1e-6)
    assert 4 <= model.n_components_ <= 13
    assert check_stability(model, n_states=5000).passed


def test_reproductions_from_the_demo_starts(model, openbox):
    p0 = np.stack([d.pos[0] for d in openbox])
    q0 = np.stack([d.quat[0] for d in openbox])
    r = rollout(model, p0, q0, dt=float(openbox[0].dt[0]), n_steps=openbox[0].n_samples)
    dtw = np.mean([dtw_distance(d.pos, r.pos[i]) for i, d in enumerate(openbox)])
    qe = np.median([quat_error(d.quat, r.quat[i]) for i, d in enumerate(openbox)])
    assert dtw < 1100.0
    assert qe < 0.08
    # every reproduction ends at the attractor
    assert np.linalg.norm(r.pos[:, -1] - model.attractor_pos_, axis=1).max() < 1.0
