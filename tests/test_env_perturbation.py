"""The push wrapper: it displaces the hand by a measurable amount, re-anchors or springs back
as configured, records what it did in ``info``, and a zero push changes nothing."""

import gymnasium as gym
import numpy as np
import pytest

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs import PUSH_INFO_KEYS, HandPush

pytestmark = pytest.mark.sim

_ID = "se3ds_gym/BoxOpening-v0"  # the cheapest env; the hand starts in free space


def _twists(seed, n):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(n, 6)) * np.array([0.03] * 3 + [0.2] * 3)


def _rollout(e, actions, seed=0):
    obs, info = e.reset(seed=seed)
    trace, infos = [obs], [info]
    for a in actions:
        obs, _, _, _, info = e.step(a)
        trace.append(obs)
        infos.append(info)
    return trace, infos


def test_zero_push_changes_nothing(box_env):
    actions = _twists(0, 30)
    bare, _ = _rollout(box_env, actions)
    wrapped = HandPush(box_env, start_step=5, duration_s=0.5)
    pushed, infos = _rollout(wrapped, actions)
    for a, b in zip(bare, pushed, strict=True):
        for key in a:
            assert np.array_equal(a[key], b[key]), key
    # Nor does the zero offset of by_offset (whose pushes pause the policy).
    control, _ = _rollout(HandPush.by_offset(box_env, np.zeros(3), start_step=5), actions)
    for a, b in zip(bare, control, strict=True):
        for key in a:
            assert np.array_equal(a[key], b[key]), key
    # Same bookkeeping as a real push: the window is steps 5..14.
    active = [i["push_active"] for i in infos[1:]]
    assert active == [False] * 5 + [True] * 10 + [False] * 15
    assert all(set(PUSH_INFO_KEYS) <= set(i) for i in infos)
    assert not any(i["policy_paused"] for i in infos)  # a zero push pauses nothing
    assert not any(np.any(i["push_force_world"]) for i in infos)
    rec = wrapped.record
    assert (rec.start_step, rec.end_step, rec.n_steps) == (5, 14, 10)
    assert infos[-1]["push_end_step"] == 14 and infos[3]["push_end_step"] == -1
    # The offset of the zero push is the controller's tracking error of the random twists.
    assert np.linalg.norm(rec.offset_m) < 2e-3


def test_push_displaces_the_hand_and_reanchors(box_env):
    force = np.array([0.0, -40.0, 0.0])  # away from the box
    w = HandPush(box_env, force_world=force, start_step=2, duration_s=0.5)
    trace, infos = _rollout(w, np.zeros((32, 6)))
    rec = w.record
    assert (rec.start_step, rec.end_step, rec.stopped_early) == (2, 11, False)
    # 40 N against the controller's ~2 N/mm: about 2 cm, along the force.
    assert 0.012 < np.linalg.norm(rec.offset_m) < 0.035
    assert rec.offset_m[1] / np.linalg.norm(rec.offset_m) < -0.95
    # Zero twist: the offset is the displacement from where the push began.
    assert np.allclose(rec.offset_m, rec.pos_end - rec.pos_start, atol=1e-9)
    for k, info in enumerate(infos[1:]):
        assert info["push_active"] == (2 <= k <= 11)
        want = force if info["push_active"] else np.zeros(3)
        assert np.array_equal(info["push_force_world"], want)
    assert not any(i["policy_paused"] for i in infos)  # pause_policy=False: the policy acts
    assert not np.any(box_env.unwrapped.data.xfrc_applied)  # cleared when the push ended
    # Re-anchored: the policy (here a zero twist) continues from the pushed pose.
    assert np.linalg.norm(trace[-1]["eef_pos"] - rec.pos_end) < 0.004
    assert np.allclose(infos[-1]["push_offset_m"], rec.offset_m)  # frozen after the push


def test_push_without_reanchoring_springs_back(box_env):
    w = HandPush(
        box_env, force_world=[0.0, -40.0, 0.0], start_step=2, duration_s=0.5, reanchor=False
    )
    trace, _ = _rollout(w, np.zeros((32, 6)))
    assert np.linalg.norm(w.record.offset_m) > 0.012
    assert np.linalg.norm(trace[-1]["eef_pos"] - trace[0]["eef_pos"]) < 0.002


def test_torque_push_turns_the_hand(box_env):
    w = HandPush(box_env, torque_world=[0.0, 0.0, 8.0], start_step=1, duration_s=0.4)
    _rollout(w, np.zeros((12, 6)))
    rot = w.record.rotation_rad
    assert np.linalg.norm(rot) > 0.04  # ~120 N m/rad at the wrist
    assert rot[2] / np.linalg.norm(rot) > 0.9


def test_by_offset_reaches_the_requested_displacement(box_env):
    w = HandPush.by_offset(box_env, [0.0, -0.05, 0.0], start_step=2)
    assert w.pause_policy and w.stop_offset_m == pytest.approx(0.05)
    assert np.allclose(w.force_world, [0.0, -120.0, 0.0])
    # A policy pushing the other way is paused during the push.
    trace, infos = _rollout(w, np.tile([0.0, 0.05, 0.0, 0.0, 0.0, 0.0], (20, 1)))
    rec = w.record
    assert rec.stopped_early and rec.n_steps < 10
    # info says which steps were the push's: exactly those of the push.
    paused = [i["policy_paused"] for i in infos]
    assert paused == [i["push_active"] for i in infos]
    assert paused == [False] * 3 + [True] * rec.n_steps + [False] * (18 - rec.n_steps)
    assert 0.04 < np.linalg.norm(rec.offset_m) < 0.065
    assert np.allclose(rec.offset_m, rec.pos_end - rec.pos_start, atol=1e-9)
    # After the push the policy moves the hand again (+y at 5 cm/s).
    assert trace[-1]["eef_pos"][1] - rec.pos_end[1] > 0.01
    # A malformed action is still rejected while the policy is paused.
    w.reset(seed=0)
    w.step(np.zeros(6))
    w.step(np.zeros(6))
    with pytest.raises(ValueError, match="action"):
        w.step(np.full(6, np.nan))


def test_push_ends_with_the_episode():
    e = HandPush(gym.make(_ID, max_episode_steps=8), force_world=[0, 0, 30.0], start_step=5)
    try:
        _, infos = _rollout(e, np.zeros((8, 6)))
        assert infos[-1]["push_end_step"] == 7 and e.record.n_steps == 3
        assert not np.any(e.unwrapped.data.xfrc_applied)
    finally:
        e.close()


def test_start_window_is_seeded_and_independent_of_the_env(box_env):
    w = HandPush(box_env, force_world=[0, 0, 30.0], start_window=(10, 40))
    starts = []
    for seed in range(6):
        obs, info = w.reset(seed=seed)
        starts.append(info["push_start_step"])
        obs_bare, _ = box_env.reset(seed=seed)
        assert np.array_equal(obs["eef_pos"], obs_bare["eef_pos"])  # env stream untouched
    assert all(10 <= s <= 40 for s in starts) and len(set(starts)) > 1
    again = [w.reset(seed=seed)[1]["push_start_step"] for seed in range(6)]
    assert again == starts
    # Unseeded resets continue the wrapper's stream.
    w.reset(seed=0)
    a = [w.reset()[1]["push_start_step"] for _ in range(3)]
    w.reset(seed=0)
    assert [w.reset()[1]["push_start_step"] for _ in range(3)] == a


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({}, "exactly one of start_step and start_window"),
        ({"start_step": 1, "start_window": (1, 2)}, "exactly one"),
        ({"start_step": -1}, r"start_step: expected an integer >= 0"),
        ({"start_window": (5, 2)}, r"start_window: expected integers"),
        ({"start_window": (1, 2, 3)}, r"start_window: expected integers"),
        ({"start_step": 0, "duration_s": 0.0}, r"duration_s: expected a finite time > 0"),
        ({"start_step": 0, "force_world": [1.0, 2.0]}, r"force_world.*expected shape \(3\)"),
        ({"start_step": 0, "torque_world": [np.nan, 0, 0]}, r"torque_world.*non-finite"),
        ({"start_step": 0, "stop_offset_m": -0.1}, r"stop_offset_m: expected None or"),
    ],
)
def test_bad_parameters_raise(box_env, kwargs, match):
    with pytest.raises(ValueError, match=match):
        HandPush(box_env, **kwargs)


def test_needs_a_twist_env():
    with pytest.raises(TypeError, match="needs a se3ds_gym TwistPandaEnv"):
        HandPush(gym.make("CartPole-v1"), start_step=0)
