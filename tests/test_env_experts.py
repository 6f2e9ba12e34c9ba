"""Scripted experts succeed through the twist interface; demos round-trip through HDF5."""

import gymnasium as gym
import numpy as np
import pytest

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym import load_demos_hdf5
from se3ds_gym.envs import ScriptedExpert, collect_demos, write_demo_dataset

pytestmark = pytest.mark.sim


def _run_expert(env, seed):
    """Run the expert like a policy: until terminated or truncated."""
    expert = ScriptedExpert(env.unwrapped)
    obs, info = env.reset(seed=seed)
    expert.reset(obs)
    infos = [info]
    while True:
        obs, reward, terminated, truncated, info = env.step(expert.act(obs))
        infos.append(info)
        if terminated or truncated:
            return reward, terminated, truncated, infos


@pytest.mark.parametrize("seed", [100, 101, 102])
def test_expert_succeeds(env, seed):
    reward, terminated, truncated, infos = _run_expert(env, seed)
    assert terminated and not truncated
    assert reward == 1.0 and infos[-1]["is_success"]
    assert not any(i["is_success"] for i in infos[:-1])  # terminates at the first success
    assert not any(i["action_clipped"] or i["reference_clamped"] for i in infos)
    if "cup_slip_m" in infos[-1]:
        assert max(i["cup_slip_m"] for i in infos) < 1e-3  # the held mug does not slip
        assert infos[0]["n_in_cup"] == 16


def test_success_measures(env):
    _, _, _, infos = _run_expert(env, 103)
    last = infos[-1]
    env_id = env.spec.id
    if env_id == "se3ds_gym/BoxOpening-v0":
        assert last["lid_angle_deg"] >= 60.0 > infos[-2]["lid_angle_deg"]
        assert abs(infos[0]["lid_angle_deg"]) < 1.0
    elif env_id == "se3ds_gym/Pouring-v0":
        assert last["n_in_bowl"] >= 8 > infos[-2]["n_in_bowl"]
        assert last["n_in_bowl"] + last["n_in_cup"] + last["n_spilled"] == 16
    elif env_id == "se3ds_gym/BookShelving-v0":
        assert last["in_slot"] and last["upright_deg"] <= 15.0
        assert not infos[-2]["in_slot"]  # upright before it is in: success comes with in_slot
        assert infos[0]["upright_deg"] > 75.0  # starts lying flat
        assert last["slot_offset_m"][2] <= 0.12  # centre below the dividers' top
    elif env_id == "se3ds_gym/PlateMoving-v0":
        assert last["on_table"] and last["tilt_deg"] <= 15.0 and last["target_dist_m"] <= 0.03
        assert infos[0]["tilt_deg"] > 80.0 and not infos[0]["released"]  # on edge, held
        released = [i["released"] for i in infos]
        k = released.index(True)
        assert all(released[k:])  # released once, never grasped again
        assert infos[k]["tilt_deg"] <= 15.0  # only a flat plate is let go
    else:
        raise AssertionError(f"no success measures checked for {env_id}")


# The two tasks whose success needs a large rotation (see their docstrings): the expert's
# path without its rotation (angular velocity zeroed) keeps the start orientation and fails.
_ORIENTATION_MEASURE = {
    "se3ds_gym/BookShelving-v0": "upright_deg",
    "se3ds_gym/PlateMoving-v0": "tilt_deg",
}


@pytest.mark.parametrize("env_id", sorted(_ORIENTATION_MEASURE))
def test_position_only_expert_fails(env_cache, env_id):
    env = env_cache(env_id)
    expert = ScriptedExpert(env.unwrapped)
    obs, info = env.reset(seed=104)
    expert.reset(obs)
    infos = [info]
    for _ in range(120):
        act = expert.act(obs)
        act[3:] = 0.0
        obs, _, terminated, _, info = env.step(act)
        infos.append(info)
        assert not terminated
    assert not any(i["is_success"] for i in infos)
    # The orientation measure of the success rule never gets near its 15 degrees.
    assert min(i[_ORIENTATION_MEASURE[env_id]] for i in infos) > 60.0


def test_collect_write_and_load(tmp_path):
    path, col = write_demo_dataset(tmp_path / "d.hdf5", "se3ds_gym/BoxOpening-v0", 1, seed=5)
    demos, extra = load_demos_hdf5(path, with_extra_obs=True)
    assert len(demos) == 1 and col.seeds == [5]
    d, ref = demos[0], col.demos[0]
    assert d.name == "se3ds_gym/BoxOpening-v0/seed5" and d.success is True
    assert np.array_equal(d.pos, ref.pos) and np.array_equal(d.quat, ref.quat)
    assert np.array_equal(d.twist, ref.twist) and np.array_equal(d.t, ref.t)
    assert d.pos_unit == "m" and d.frame == "world"
    assert np.allclose(np.diff(d.t), 0.05)
    assert set(extra[0]) == {"lid_angle", "lid_edge_pos"}
    assert extra[0]["lid_angle"].shape == (d.n_samples, 1)
    # The demo goes on past the success threshold to the expert's final pose, then rests.
    assert extra[0]["lid_angle"].max() > np.deg2rad(60.0)
    assert np.linalg.norm(d.twist[-1]) < 0.05


def test_collect_rejects_bad_n():
    with pytest.raises(ValueError, match="n: expected an integer >= 1"):
        collect_demos("se3ds_gym/BoxOpening-v0", 0)


def test_released_mug_falls():
    e = gym.make("se3ds_gym/Pouring-v0")
    try:
        obs, _ = e.reset(seed=0)
        z0 = obs["cup_pos"][2]
        e.unwrapped.release_held_body()
        for _ in range(4):
            obs, *_ = e.step(np.zeros(6))
        assert obs["cup_pos"][2] < z0 - 0.05  # falls freely (0.2 s: ~20 cm)
        obs, _ = e.reset(seed=0)  # a reset grasps it again
        for _ in range(4):
            obs, *_ = e.step(np.zeros(6))
        assert abs(obs["cup_pos"][2] - z0) < 1e-3
    finally:
        e.close()
