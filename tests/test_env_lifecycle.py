"""The env lifecycle: nothing runs after close, step needs an episode started by a reset that
succeeded, and actions are real numbers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from se3ds_gym.envs import UnreachablePoseError

pytestmark = pytest.mark.sim

BOX = "se3ds_gym/BoxOpening-v0"


def test_step_and_reset_after_close_raise():
    env = gym.make(BOX)
    env.reset(seed=0)
    env.step(np.zeros(6))
    env.close()
    env.close()  # closing twice is allowed
    with pytest.raises(gym.error.ClosedEnvironmentError, match=r"step\(\) after close\(\)"):
        env.unwrapped.step(np.zeros(6))
    with pytest.raises(gym.error.ClosedEnvironmentError, match=r"reset\(\) after close\(\)"):
        env.unwrapped.reset(seed=0)
    with pytest.raises(gym.error.ClosedEnvironmentError):
        env.step(np.zeros(6))  # through the registered wrappers too


def test_close_frees_the_simulation_at_once():
    """The MuJoCo models and data are freed by close, not left to Python's cycle collector
    (an env and robosuite's objects refer to each other)."""
    import gc
    import weakref

    env = gym.make(BOX, render_mode="rgb_array", render_width=32, render_height=24)
    env.reset(seed=0)
    env.render()
    u = env.unwrapped
    sim = u.robosuite_env.sim
    native = [u.model, u.data, sim.model, sim.data, u._ik.model, u._ik.configuration.data]
    del sim
    refs = [weakref.ref(x) for x in native]
    del native
    gc.collect()
    gc.disable()  # nothing but reference counts from here
    try:
        assert all(r() is not None for r in refs)
        env.close()
        assert [r() is None for r in refs] == [True] * len(refs)
        # and the env itself, with its cycles, is garbage once dropped
        env_ref = weakref.ref(u)
        del env, u
    finally:
        gc.enable()
    gc.collect()
    assert env_ref() is None


def test_render_after_close_raises():
    env = gym.make(BOX, render_mode="rgb_array", render_width=32, render_height=24)
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError, match=r"render\(\) after close\(\)"):
        env.unwrapped.render()


def test_step_after_a_failed_reset_raises(box_env):
    env = box_env.unwrapped
    env.reset(seed=0)
    env.step(np.zeros(6))  # an episode is running
    with pytest.raises(UnreachablePoseError):
        env.reset(seed=0, options={"eef_pos": [1.5, 0.0, 1.0]})
    with pytest.raises(
        gym.error.ResetNeeded,
        match=r"the last reset\(\) failed \(UnreachablePoseError: .*\); call reset\(\) again",
    ):
        env.step(np.zeros(6))
    env.reset(seed=0)  # a good reset starts a new episode
    env.step(np.zeros(6))


def test_goal_env_step_after_a_failed_reset_raises(env_cache):
    env = env_cache("se3ds_gym/BoxOpeningGoal-v0").unwrapped
    env.reset(seed=0)
    env.step(np.zeros(6))
    with pytest.raises(ValueError, match="desired_goal"):
        env.reset(seed=0, options={"desired_goal": np.full(env.goal_space.shape, 1e9)})
    with pytest.raises(gym.error.ResetNeeded, match=r"the last reset\(\) failed \(ValueError"):
        env.step(np.zeros(6))
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    env.step(np.zeros(6))


def test_step_before_any_reset_raises():
    from se3ds_gym.envs.box_opening import BoxOpeningEnv

    env = BoxOpeningEnv()
    try:
        with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) first"):
            env.step(np.zeros(6))
    finally:
        env.close()


@pytest.mark.parametrize(
    "action, message",
    [
        (np.zeros(6, dtype=complex), "complex numbers"),
        ([0.0, 0.0, 0.0, 0.0, 0.0, 1j], "complex numbers"),
        (np.zeros(6, dtype=bool), "booleans"),
        ([True, False, True, False, True, False], "booleans"),
        (["0"] * 6, "strings"),
        ("000000", "strings"),
    ],
    ids=["complex-array", "complex-list", "bool-array", "bool-list", "numeric-strings", "str"],
)
def test_non_real_actions_are_refused(box_env, action, message):
    env = box_env.unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action .*: .*" + message):
        env.step(action)
