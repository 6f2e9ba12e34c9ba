"""``gym.make_vec`` works for every id in both modes: batched spaces, per-env seeding (env i
gets seed + i), autoreset (next-step mode), and the push wrapper's info through processes.

Every async env is closed in a ``finally`` (its worker processes must not outlive the test).
"""

import gymnasium as gym
import numpy as np
import pytest

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs import ENV_IDS, HandPush

pytestmark = [pytest.mark.sim, pytest.mark.slow]

_N_STEPS = 3  # episode length of the vector envs here, so that autoreset happens quickly


_SEED = 10
_REFERENCES = {}


def _actions(n_envs):
    rng = np.random.default_rng(0)
    twist = rng.uniform(-1, 1, size=(_N_STEPS + 1, n_envs, 6))
    return twist * np.array([0.05] * 3 + [0.3] * 3)


def _single_reference(env_id, n_envs):
    """Spaces and what each sub-env must produce: reset(seed + i), the actions, then an
    unseeded reset (computed once per id, shared by the sync and async tests)."""
    if env_id not in _REFERENCES:
        env = gym.make(env_id, max_episode_steps=_N_STEPS)
        actions = _actions(n_envs)
        traces = []
        try:
            for i in range(n_envs):
                obs, _ = env.reset(seed=_SEED + i)
                trace = [obs]
                for a in actions[:_N_STEPS, i]:
                    obs, *_ = env.step(a)
                    trace.append(obs)
                obs, _ = env.reset()
                trace.append(obs)
                traces.append(trace)
        finally:
            env.close()
        _REFERENCES[env_id] = (env.observation_space, env.action_space, traces)
    return _REFERENCES[env_id]


def _vector_trace(venv, seed, actions):
    obs, _ = venv.reset(seed=seed)
    trace, flags = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, _ = venv.step(a)
        trace.append(obs)
        flags.append((terminated.copy(), truncated.copy(), reward.copy()))
    return trace, flags


def _check(venv, env_id):
    n = venv.num_envs
    obs_space, act_space, ref = _single_reference(env_id, n)
    assert venv.single_observation_space == obs_space
    assert venv.single_action_space == act_space
    assert venv.action_space.shape == (n, 6)
    for key, space in venv.single_observation_space.spaces.items():
        assert venv.observation_space[key].shape == (n, *space.shape)
    trace, flags = _vector_trace(venv, _SEED, _actions(n))
    for k in range(_N_STEPS + 2):
        for i in range(n):
            for key in trace[k]:
                assert np.array_equal(trace[k][key][i], ref[i][k][key]), (k, i, key)
    # Truncated at the time limit, then reset on the next step (reward 0, not terminated).
    terminated, truncated, _ = flags[_N_STEPS - 1]
    assert truncated.all() and not terminated.any()
    terminated, truncated, reward = flags[_N_STEPS]
    assert not truncated.any() and not terminated.any() and not reward.any()
    assert trace[0] in venv.observation_space


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sync_vector_env(env_id):
    venv = gym.make_vec(env_id, num_envs=2, vectorization_mode="sync", max_episode_steps=_N_STEPS)
    try:
        _check(venv, env_id)
    finally:
        venv.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_async_vector_env(env_id):
    venv = gym.make_vec(env_id, num_envs=2, vectorization_mode="async", max_episode_steps=_N_STEPS)
    try:
        _check(venv, env_id)
    finally:
        venv.close()


def _push(env):
    return HandPush(env, force_world=[0.0, 0.0, 30.0], start_step=1, duration_s=0.1)


def test_push_info_through_async_workers():
    venv = gym.make_vec(
        "se3ds_gym/BoxOpening-v0", num_envs=2, vectorization_mode="async", wrappers=[_push]
    )
    try:
        venv.reset(seed=0)
        _, _, _, _, info = venv.step(np.zeros((2, 6)))
        assert not info["push_active"].any()
        _, _, _, _, info = venv.step(np.zeros((2, 6)))
        assert info["push_active"].all()
        assert np.allclose(info["push_force_world"], [[0.0, 0.0, 30.0]] * 2)
        _, _, _, _, info = venv.step(np.zeros((2, 6)))
        assert (info["push_end_step"] == 2).all()
        assert (info["push_offset_m"][:, 2] > 0.003).all()
    finally:
        venv.close()
