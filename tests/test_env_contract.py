"""The env contract shared by every registered id: spaces, seeding, reset options, actions,
rendering, check_env. One env instance per id is shared by the module."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs import UnreachablePoseError
from se3ds_gym.metrics import quat_half_angle_error
from se3ds_gym.quaternion import quat_from_rotvec, quat_multiply

pytestmark = pytest.mark.sim


def _rollout(e, seed, n_steps):
    obs, _ = e.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [obs]
    for _ in range(n_steps):
        a = rng.uniform(-1.0, 1.0, size=6) * np.array([0.05] * 3 + [0.3] * 3)
        obs, *_ = e.step(a)
        trace.append(obs)
    return trace


def test_check_env(env):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # check_env reports problems as warnings
        # A recommendation for RL agents, not a contract violation: the action is a twist in
        # physical units (m/s, rad/s) by design.
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        check_env(env.unwrapped, skip_render_check=True, skip_close_check=True)


def test_spaces_and_dtypes(env):
    u = env.unwrapped
    assert u.metadata["render_modes"] == ["rgb_array"]
    assert u.metadata["render_fps"] == round(1.0 / u.dt) == 20
    assert u.action_space.shape == (6,) and u.action_space.dtype == np.float64
    assert np.allclose(u.action_space.high, [0.25] * 3 + [1.5] * 3)
    assert np.allclose(u.action_space.low, -u.action_space.high)
    obs, info = env.reset(seed=0)
    assert set(obs) == set(u.observation_space.spaces)
    for key, val in obs.items():
        space = u.observation_space[key]
        assert val.dtype == np.float64 == space.dtype, key
        assert val.shape == space.shape, key
    assert obs in u.observation_space
    assert np.linalg.norm(obs["eef_quat"]) == pytest.approx(1.0)
    # Every episode starts on the hemisphere of the task's nominal orientation.
    assert np.dot(obs["eef_quat"], u.nominal_eef_quat) > 0.0
    assert info["is_success"] is False


@pytest.mark.slow
def test_same_seed_same_rollout_two_instances(env):
    other = gym.make(env.spec.id)
    try:
        a = _rollout(env, seed=7, n_steps=50)
        b = _rollout(other, seed=7, n_steps=50)
    finally:
        other.close()
    for oa, ob in zip(a, b, strict=True):
        for key in oa:
            assert np.array_equal(oa[key], ob[key]), key


def test_mujoco_arena_is_small_and_suffices(env):
    """32 MB per env instead of robosuite's 1.25 GB (whose virtual size made os.fork fail
    in async vector envs), and no MuJoCo warning (e.g. arena full) in a random rollout."""
    u = env.unwrapped
    assert u.model.narena == 32 * 2**20
    _rollout(env, seed=5, n_steps=40)
    assert [int(w.number) for w in u.data.warning] == [0] * len(u.data.warning)
    assert u.data.maxuse_arena < 0.1 * u.model.narena


def test_reseeding_after_other_episodes_is_deterministic(env):
    a = _rollout(env, seed=3, n_steps=15)
    _rollout(env, seed=11, n_steps=5)
    b = _rollout(env, seed=3, n_steps=15)
    for oa, ob in zip(a, b, strict=True):
        for key in oa:
            assert np.array_equal(oa[key], ob[key]), key
    c = _rollout(env, seed=4, n_steps=0)
    assert not np.array_equal(a[0]["eef_pos"], c[0]["eef_pos"])


def test_default_initial_pose_distribution(env):
    u = env.unwrapped
    nominal_p = np.array(u.nominal_eef_pos)
    nominal_q = np.array(u.nominal_eef_quat)
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        dp = np.abs(obs["eef_pos"] - nominal_p)
        assert np.all(dp <= u.start_pos_halfwidth_m + 0.005)
        angle = 2.0 * quat_half_angle_error(nominal_q, obs["eef_quat"])  # rotation angle
        assert angle <= u.start_rot_max_rad + 0.05


def test_reset_options_reach_the_requested_pose(env):
    u = env.unwrapped
    rng = np.random.default_rng(0)
    nominal_p = np.array(u.nominal_eef_pos)
    nominal_q = np.array(u.nominal_eef_quat)
    # Near the corners of the default start region (every task keeps it free: PlateMoving's
    # plate stands in a rack, so arbitrary nearby poses may collide and raise).
    for _ in range(2):
        pos = nominal_p + u.start_pos_halfwidth_m * rng.choice([-0.9, 0.9], size=3)
        axis = rng.normal(size=3)
        axis *= 0.9 * u.start_rot_max_rad / np.linalg.norm(axis)
        quat = quat_multiply(quat_from_rotvec(axis), nominal_q)
        obs, _ = env.reset(seed=1, options={"eef_pos": pos, "eef_quat": quat})
        assert np.linalg.norm(obs["eef_pos"] - pos) < 0.005
        assert 2.0 * quat_half_angle_error(quat, obs["eef_quat"]) < 0.05
    # Outside it: 4 cm above a default start, which is free space in every task.
    obs0, _ = env.reset(seed=0)
    pos = obs0["eef_pos"] + np.array([0.0, 0.0, 0.04])
    obs, _ = env.reset(seed=1, options={"eef_pos": pos, "eef_quat": obs0["eef_quat"]})
    assert np.linalg.norm(obs["eef_pos"] - pos) < 0.005
    assert 2.0 * quat_half_angle_error(obs0["eef_quat"], obs["eef_quat"]) < 0.05
    # Only one of the two: the other is drawn from the default distribution.
    obs, _ = env.reset(seed=2, options={"eef_pos": pos})
    assert np.linalg.norm(obs["eef_pos"] - pos) < 0.005
    assert u.reference_pose[0] == pytest.approx(obs["eef_pos"])


@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        (
            {"eef_pos": [0.1, 0.2]},
            ValueError,
            r"options\['eef_pos'\].*expected shape \(3\), got \(2,\)",
        ),
        ({"eef_pos": [np.nan, 0.0, 1.0]}, ValueError, r"options\['eef_pos'\].*non-finite"),
        ({"eef_quat": [1.0, 1.0, 0.0, 0.0]}, ValueError, r"options\['eef_quat'\].*unit"),
        ({"eef_pose": [0.0] * 7}, ValueError, r"unknown key\(s\) \['eef_pose'\]"),
        ({"eef_pos": [1.5, 0.0, 1.0]}, UnreachablePoseError, "not reachable by the arm"),
        ({"eef_pos": [0.0, 0.0, 0.7]}, UnreachablePoseError, "not reachable|into"),
    ],
)
def test_bad_reset_options_raise(env, options, error, match):
    with pytest.raises(error, match=match):
        env.reset(seed=0, options=options)
    env.reset(seed=0)  # the env is still usable


def test_pose_inside_the_table_raises(env):
    obs, _ = env.reset(seed=0)
    pos = obs["eef_pos"].copy()
    pos[2] = 0.79  # 1 cm under the table top, reachable by the arm
    with pytest.raises(UnreachablePoseError, match=r"into 'table'|not reachable"):
        env.reset(seed=0, options={"eef_pos": pos})


def test_actions_are_validated_and_clipped(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action.*expected shape \(6\), got \(7,\)"):
        env.step(np.zeros(7))
    with pytest.raises(ValueError, match=r"action.*non-finite"):
        env.step(np.array([0.0, np.inf, 0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"action.*non-finite"):
        env.step(np.array([np.nan] * 6))
    _, _, _, _, info = env.step(np.zeros(6))
    assert info["action_clipped"] is False
    obs0, _ = env.reset(seed=0)
    big = np.array([10.0, 0, 0, 0, 0, 0])
    _, _, _, _, info = env.step(big)
    assert info["action_clipped"] is True
    # The reference moved by the clipped speed only.
    ref, _ = env.unwrapped.reference_pose
    assert ref[0] - obs0["eef_pos"][0] == pytest.approx(0.25 * env.unwrapped.dt, abs=1e-9)


def test_quaternion_is_sign_continuous_within_an_episode(env):
    env.reset(seed=0)
    prev = None
    for _ in range(25):  # 1.5 rad/s about z for 1.25 s turns the hand by ~1.9 rad
        obs, *_ = env.step(np.array([0, 0, 0, 0, 0, 1.5]))
        if prev is not None:
            assert np.dot(prev, obs["eef_quat"]) > 0.0
        prev = obs["eef_quat"]


@pytest.mark.slow
def test_rgb_array_render_headless(env):
    e = gym.make(env.spec.id, render_mode="rgb_array", render_width=160, render_height=120)
    try:
        e.reset(seed=0)
        img = e.render()
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8
        assert img.std() > 5.0  # not a blank image
        # The full check, render and close checks included (they make two more instances).
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
            check_env(e.unwrapped)
    finally:
        e.close()


def test_hand_wrench_pushes_and_reset_clears_it(env):
    u = env.unwrapped
    obs0, _ = env.reset(seed=0)
    u.set_hand_wrench([0.0, 0.0, 30.0], [0.0, 0.0, 0.0])
    for _ in range(6):
        obs, *_ = env.step(np.zeros(6))
    dz = obs["eef_pos"][2] - obs0["eef_pos"][2]
    assert dz > 0.01  # 30 N up against the OSC stiffness (and the clamped reference)
    env.reset(seed=0)
    assert not np.any(u.data.xfrc_applied)
    u.set_hand_wrench([0.0, 0.0, 30.0], [0.0, 0.0, 0.0])
    u.clear_hand_wrench()
    obs, *_ = env.step(np.zeros(6))
    assert abs(obs["eef_pos"][2] - obs0["eef_pos"][2]) < 0.002
    with pytest.raises(ValueError, match="force_world"):
        u.set_hand_wrench([0.0, 1.0], [0.0, 0.0, 0.0])


def test_nominal_posture_is_clear_of_the_joint_limits(env):
    """IK by continuation from the gripper-down posture (``nominal_ik_steps``): solved in
    one go, BookShelving's sideways gripper ended 0.06 rad from joint 1's limit."""
    ik = env.unwrapped._ik
    names = [f"robot0_joint{i}" for i in range(1, 8)]
    lo, hi = ik.model.jnt_range[[ik.model.joint(n).id for n in names]].T
    q = ik.qpos_nominal
    assert np.min(np.minimum(q - lo, hi - q)) > 0.3


def test_zero_twist_holds_the_pose(env):
    """The hand stays at its reference under a zero twist: a held body's weight is
    compensated (MuJoCo skips gravcomp unless it is declared when the model is compiled; the
    mug's 0.15 kg then made the hand sag 1.1 mm below its reference)."""
    u = env.unwrapped
    obs0, _ = env.reset(seed=3)
    if u.held_body is not None:
        assert u.model.ngravcomp > 0
        assert u.model.body_gravcomp[u.model.body(u.held_body).id] == 1.0
    for _ in range(20):
        obs, *_ = env.step(np.zeros(6))
    ref, _ = u.reference_pose
    assert np.linalg.norm(obs["eef_pos"] - obs0["eef_pos"]) < 3e-4
    assert np.linalg.norm(ref - obs["eef_pos"]) < 3e-4


def test_task_fragments_merge_by_section():
    from se3ds_gym.envs._scene import merge_mjcf

    base = "<mujoco><worldbody><body name='a'/></worldbody></mujoco>"
    frag = (
        "<mujoco><worldbody><body name='b'/></worldbody>"
        "<contact><exclude body1='a' body2='b'/></contact></mujoco>"
    )
    out = merge_mjcf(base, frag)
    assert 'name="a"' in out and 'name="b"' in out and "<exclude" in out
    with pytest.raises(ValueError, match=r"section <option> is not supported"):
        merge_mjcf(base, "<mujoco><option timestep='0.01'/></mujoco>")
    with pytest.raises(ValueError, match=r"expected a <mujoco> root, got <worldbody>"):
        merge_mjcf(base, "<worldbody/>")
