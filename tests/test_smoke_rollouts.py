"""Smoke rollouts: every policy, fitted on an env's shipped demos, drives that env closed loop.

Each policy is fitted on the shipped dataset of each registered id and run from demo 0's
start pose through the harness (``run_sim_episode``: reset with ``options``, twist actions
clipped to the action space): no exception, finite poses and twists along the way.
The LPV-DS models must also decrease their position Lyapunov function; the NODE is trained
for a few iterations only (it is a smoke test, not an accuracy test), so only finiteness is
asked of it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import se3ds_gym  # noqa: F401  (registers the envs)
from baselines import NODEPolicy
from policies import SE3LPVDS, DecoupledSE3DS
from se3ds_gym.envs.datasets import load_default_demos
from se3ds_gym.evaluation import run_sim_episode, scenario_start

pytestmark = [pytest.mark.sim, pytest.mark.slow]

ENV_IDS = (
    "se3ds_gym/BoxOpening-v0",
    "se3ds_gym/Pouring-v0",
    "se3ds_gym/BookShelving-v0",
    "se3ds_gym/PlateMoving-v0",
)
N_STEPS = 30


def _policies():
    return {
        "SE3LPVDS": lambda: SE3LPVDS(),
        "DecoupledSE3DS": lambda: DecoupledSE3DS(),
        "NODE": lambda: NODEPolicy(n_iter=5, eval_every=5, progress=False, random_state=0),
    }


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_policy_drives_every_env(env_id):
    demos = load_default_demos(env_id)
    start = scenario_start(demos, 0, "initial", seed=0, task=env_id)
    env = gym.make(env_id)
    try:
        for name, make in _policies().items():
            policy = make().fit(demos)
            traj, _, n_clipped = run_sim_episode(policy, env, start, N_STEPS, env_seed=0)
            assert traj.pos.shape == (N_STEPS, 3), name
            assert np.all(np.isfinite(traj.pos)) and np.all(np.isfinite(traj.quat)), name
            np.testing.assert_allclose(np.linalg.norm(traj.quat, axis=1), 1.0, atol=1e-9)
            assert 0 <= n_clipped < N_STEPS, name
            v, w = policy.predict(traj.pos, traj.quat)
            assert np.all(np.isfinite(v)) and np.all(np.isfinite(w)), name
            if name != "NODE":
                # The position Lyapunov function decreases along the executed path (not
                # necessarily the distance: PlateMoving lifts the plate away first).
                pm = getattr(policy, "position_model_", policy)
                e = traj.pos - pm.attractor_pos_
                v_lyap = np.einsum("bi,ij,bj->b", e, pm.P_pos_, e)
                assert v_lyap[-1] < v_lyap[0], (name, v_lyap[0], v_lyap[-1])
    finally:
        env.close()
