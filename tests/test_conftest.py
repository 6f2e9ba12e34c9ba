"""The test suite's env cache: bounded between tests, never closing an instance in use."""

from __future__ import annotations

import gymnasium as gym
import pytest
from conftest import EnvCache

IDS = ("CartPole-v1", "MountainCar-v0", "Acrobot-v1", "Pendulum-v1")


class _FakeEnv:
    def __init__(self, env_id, closed, **kwargs):
        self.env_id, self._closed = env_id, closed

    def close(self):
        self._closed.append(self.env_id)


def test_trim_closes_the_least_recently_used_unheld_instances(monkeypatch):
    closed = []
    monkeypatch.setattr(gym, "make", lambda env_id, **kw: _FakeEnv(env_id, closed, **kw))
    cache = EnvCache()
    envs = {env_id: cache(env_id) for env_id in IDS}
    assert cache("CartPole-v1") is envs["CartPole-v1"]  # same instance, now most recent
    assert cache("CartPole-v1", max_episode_steps=7) is not envs["CartPole-v1"]
    with cache.held("MountainCar-v0") as held:
        assert held is envs["MountainCar-v0"]
        cache.trim(2)
        # LRU order: MountainCar (held), Acrobot, Pendulum, CartPole, CartPole(7)
        assert closed == ["Acrobot-v1", "Pendulum-v1", "CartPole-v1"]
        cache.trim(0)
        assert closed == ["Acrobot-v1", "Pendulum-v1", "CartPole-v1", "CartPole-v1"]
    assert cache("MountainCar-v0") is held  # kept while held
    cache.trim(1)
    assert len(closed) == 4
    remade = cache("Acrobot-v1")
    assert remade is not envs["Acrobot-v1"]  # made again after it was closed
    cache.close()
    assert sorted(closed[4:]) == ["Acrobot-v1", "MountainCar-v0"]


@pytest.mark.parametrize("keep", [0, 3])
def test_trim_never_goes_below_what_is_held(keep):
    cache = EnvCache()
    try:
        with cache.held("CartPole-v1") as a, cache.held("CartPole-v1") as b:
            assert a is b
            cache.trim(keep)
            assert cache("CartPole-v1") is a
        cache.trim(0)
        assert cache("CartPole-v1") is not a
    finally:
        cache.close()
