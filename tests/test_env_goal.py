"""The goal-conditioned ids: GoalEnv contract, relabelled rewards, seeding, and the plain ids
left as they were. One env instance per (id, reward type) is shared by the module."""

import json
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs import (
    ENV_IDS,
    ENV_SPECS,
    GOAL_ENV_IDS,
    GOAL_ENV_SPECS,
    PLAIN_ENV_OF_GOAL,
    ScriptedExpert,
)

ROOT = Path(__file__).resolve().parents[1]
PLAIN_OF = dict(zip(GOAL_ENV_IDS, ENV_IDS, strict=True))


@pytest.fixture(scope="module", params=GOAL_ENV_IDS)
def env(request, env_cache):
    """Each goal id in turn (one instance per id and module)."""
    with env_cache.held(request.param) as e:
        yield e


def _plain_obs(u, goal_obs):
    """The eef entries of a goal observation (what the scripted expert reads)."""
    vec = goal_obs["observation"]
    return {k: vec[u.observation_slices[k]] for k in ("eef_pos", "eef_quat")}


def _random_twists(seed, n):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(n, 6)) * np.array([0.05] * 3 + [0.3] * 3)


def _expert_rollout(env, seed, desired_goal=None, extra_steps=5):
    """Expert twists until the plain task succeeds (plus a few), stepping past termination;
    returns the actions and the per-step outputs."""
    u = env.unwrapped
    options = None if desired_goal is None else {"desired_goal": desired_goal}
    obs, _ = u.reset(seed=seed, options=options)
    expert = ScriptedExpert(u)
    expert.reset(_plain_obs(u, obs))
    actions, steps, left = [], [], extra_steps
    for _ in range(150):
        a = expert.act(_plain_obs(u, obs))
        obs, r, term, trunc, info = u.step(a)
        actions.append(a)
        steps.append((obs, r, term, trunc, info))
        if u.evaluation()[0]:
            left -= 1
            if left < 0:
                break
    return np.array(actions), steps


def _replay(env, seed, actions, desired_goal):
    u = env.unwrapped
    u.reset(seed=seed, options={"desired_goal": desired_goal})
    return [u.step(a) for a in actions]


@pytest.mark.sim
def test_check_env(env):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        check_env(env.unwrapped, skip_render_check=True, skip_close_check=True)


@pytest.mark.sim
def test_goal_observation_is_the_plain_one_with_goals(env, env_cache):
    """Same seed and twists: the observation vector is the plain observation flattened, the
    plain measures are in info, and the default goal decides success as the plain task."""
    u = env.unwrapped
    plain = env_cache(PLAIN_OF[env.spec.id]).unwrapped
    assert isinstance(u, __import__("gymnasium_robotics").core.GoalEnv)
    assert set(u.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    assert u.plain_observation_space == plain.observation_space
    assert u.action_space == plain.action_space
    obs, info = u.reset(seed=4, options={"desired_goal": u.default_goal})
    p_obs, p_info = plain.reset(seed=4)
    for t, a in enumerate(_random_twists(4, 25)):
        assert obs in u.observation_space
        for key, val in obs.items():
            assert val.dtype == np.float64, key
        for key in u.observation_keys:
            part = obs["observation"][u.observation_slices[key]]
            assert np.array_equal(part, np.ravel(p_obs[key])), (t, key)
        assert np.array_equal(obs["desired_goal"], u.default_goal)
        assert info.keys() == p_info.keys()
        for key, val in p_info.items():
            assert np.array_equal(info[key], val), (t, key)
        obs, r, term, trunc, info = u.step(a)
        p_obs, p_r, p_term, p_trunc, p_info = plain.step(a)
        assert (r, term, trunc) == (p_r, p_term, p_trunc)


@pytest.mark.sim
def test_default_goal_success_is_the_plain_rule(env):
    """Along an expert rollout that succeeds: the rule on the default goal equals the plain
    task's success at every step (both outcomes occur)."""
    u = env.unwrapped
    _, steps = _expert_rollout(env, seed=2)
    rule = [bool(u.compute_terminated(s[0]["achieved_goal"], u.default_goal, s[4])) for s in steps]
    plain = [_plain_success(env, s) for s in steps]
    assert rule == plain
    assert rule[0] is False and rule[-1] is True


def _plain_success(env, step):
    # The plain measures stay in info; the plain task's success rule on them:
    info = step[4]
    name = PLAIN_OF[env.spec.id]
    if name == "se3ds_gym/BoxOpening-v0":
        return info["lid_angle_deg"] >= 60.0
    if name == "se3ds_gym/Pouring-v0":
        return info["n_in_bowl"] >= 8
    if name == "se3ds_gym/BookShelving-v0":
        return info["in_slot"] and info["upright_deg"] <= 15.0
    return info["on_table"] and info["tilt_deg"] <= 15.0 and info["target_dist_m"] <= 0.03


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
@pytest.mark.parametrize("env_id", GOAL_ENV_IDS)
def test_compute_reward_on_relabelled_goals_equals_step(env_id, reward_type, env_cache):
    """HER: a rollout's achieved goals as desired goals. compute_reward / compute_terminated
    on the batch equal what step returns when the episode is run with that goal."""
    env = env_cache(env_id, reward_type=reward_type)
    u = env.unwrapped
    actions, steps = _expert_rollout(env, seed=5)
    achieved = np.array([s[0]["achieved_goal"] for s in steps])
    desired = steps[0][0]["desired_goal"]
    rewards = np.array([s[1] for s in steps])
    infos = [s[4] for s in steps]
    batch = u.compute_reward(achieved, np.broadcast_to(desired, achieved.shape), infos)
    assert batch.shape == (len(steps),) and np.array_equal(batch, rewards)
    # Relabel with the final achieved goal and with one from the middle, and re-run.
    for k in (len(steps) - 1, len(steps) // 2):
        goal = achieved[k]
        replay = _replay(env, 5, actions, goal)
        assert np.array_equal(np.array([s[0]["achieved_goal"] for s in replay]), achieved)
        r_step = np.array([s[1] for s in replay])
        term_step = np.array([s[2] for s in replay])
        assert np.array_equal(u.compute_reward(achieved, goal, infos), r_step)
        assert np.array_equal(u.compute_terminated(achieved, goal, infos), term_step)
        assert not u.compute_truncated(achieved, goal, infos).any()
        assert term_step[k]  # an achieved goal succeeds as its own desired goal
    # "future" relabelling: one goal per transition, from the same or a later step.
    rng = np.random.default_rng(0)
    future = achieved[[rng.integers(t, len(steps)) for t in range(len(steps))]]
    batch = u.compute_reward(achieved, future, infos)
    one_by_one = [float(u.compute_reward(achieved[t], future[t], None)) for t in range(len(steps))]
    assert np.array_equal(batch, one_by_one)
    success = u.compute_terminated(achieved, future, None)
    assert np.array_equal(batch == (1.0 if reward_type == "sparse" else 0.0), success)
    assert np.all(u.compute_terminated(achieved, achieved, None))


@pytest.mark.sim
def test_batch_shapes_and_errors(env):
    u = env.unwrapped
    k = u.goal_space.shape[0]
    a = np.broadcast_to(u.default_goal, (2, 3, k))
    assert u.compute_reward(a, u.default_goal, None).shape == (2, 3)
    assert u.compute_terminated(a, a, None).shape == (2, 3)
    assert u.compute_truncated(a, a, None).shape == (2, 3)
    with pytest.raises(ValueError, match=rf"achieved_goal: expected shape \(\.\.\., {k}\)"):
        u.compute_reward(np.zeros(k + 1), u.default_goal, None)
    with pytest.raises(ValueError, match="do not broadcast"):
        u.compute_reward(np.zeros((2, k)), np.zeros((3, k)), None)
    with pytest.raises(ValueError, match=r"options\['desired_goal'\]: expected shape"):
        u.reset(seed=0, options={"desired_goal": np.zeros(k + 1)})
    with pytest.raises(ValueError, match="outside the goal space"):
        u.reset(seed=0, options={"desired_goal": np.full(k, 100.0)})
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['goal'\]; valid keys are"):
        u.reset(seed=0, options={"goal": u.default_goal})
    # numbers as strings, in an object array or not: refused, not parsed
    text = np.array([str(v) for v in u.default_goal], dtype=object)
    for goal in (text, text.astype(str), text.astype(bytes)):
        with pytest.raises(ValueError, match="desired_goal: expected a numeric array of real"):
            u.compute_reward(u.default_goal, goal, None)
        with pytest.raises(ValueError, match="achieved_goal: expected a numeric array of real"):
            u.compute_terminated(goal, u.default_goal, None)
        with pytest.raises(ValueError, match=r"options\['desired_goal'\]: expected a numeric"):
            u.reset(seed=0, options={"desired_goal": goal})


@pytest.mark.sim
def test_plain_id_of_each_goal_id():
    assert PLAIN_ENV_OF_GOAL == PLAIN_OF
    for goal_id, plain_id in PLAIN_ENV_OF_GOAL.items():
        assert GOAL_ENV_SPECS[goal_id][0].split(":")[1] == ENV_SPECS[plain_id][0].split(":")[
            1
        ].replace("Env", "GoalEnv")


def test_reward_type_is_checked():
    with pytest.raises(ValueError, match=r"reward_type: expected one of \['sparse', 'dense'\]"):
        gym.make("se3ds_gym/BoxOpeningGoal-v0", reward_type="shaped")


@pytest.mark.sim
def test_same_seed_same_goal_and_rollout(env):
    u = env.unwrapped
    twists = _random_twists(9, 10)

    def run(seed):
        obs, _ = u.reset(seed=seed)
        trace = [obs]
        trace += [u.step(a)[0] for a in twists]
        return trace

    a, b = run(3), run(3)
    for oa, ob in zip(a, b, strict=True):
        for key in oa:
            assert np.array_equal(oa[key], ob[key]), key
    c = run(4)
    assert not np.array_equal(a[0]["desired_goal"], c[0]["desired_goal"])
    assert not np.array_equal(a[0]["observation"], c[0]["observation"])


@pytest.mark.sim
def test_desired_goal_distribution(env):
    u = env.unwrapped
    rng = np.random.default_rng(0)
    goals = np.array([u._sample_goal(rng) for _ in range(2000)])
    default = u.default_goal
    name = PLAIN_OF[env.spec.id]
    if name == "se3ds_gym/BoxOpening-v0":
        lo, hi = np.deg2rad([[45.0], [75.0]])
    elif name == "se3ds_gym/Pouring-v0":
        lo, hi = np.array([[0.25], [0.75]])
    elif name == "se3ds_gym/BookShelving-v0":
        lo, hi = default + np.array([[-0.02, 0, 0, 0], [0.02, 0, 0, 0]])
    else:
        lo, hi = default + np.array([[-0.03, -0.03, 0.0], [0.03, 0.03, 0.0]])
    assert np.all(goals >= lo) and np.all(goals <= hi)
    spread = goals.max(axis=0) - goals.min(axis=0)
    assert np.allclose(spread, hi - lo, atol=0.01 * np.max(hi - lo))
    assert np.all(goals.mean(axis=0) == pytest.approx(default, abs=0.03 * np.max(hi - lo)))
    # Episodes draw from the same distribution, and the plate's mark shows the goal.
    obs, _ = u.reset(seed=6)
    assert np.all(obs["desired_goal"] >= lo) and np.all(obs["desired_goal"] <= hi)
    if name == "se3ds_gym/PlateMoving-v0":
        mark = u.model.body("plate_target").id
        assert np.array_equal(u.data.xpos[mark, :2], obs["desired_goal"][:2])


_PLAIN_SPACES = {
    "se3ds_gym/BoxOpening-v0": {"eef_pos": 3, "eef_quat": 4, "lid_angle": 1, "lid_edge_pos": 3},
    "se3ds_gym/Pouring-v0": {
        "eef_pos": 3,
        "eef_quat": 4,
        "cup_pos": 3,
        "cup_quat": 4,
        "particle_pos": 48,
        "fraction_in_bowl": 1,
        "fraction_in_cup": 1,
    },
    "se3ds_gym/BookShelving-v0": {"eef_pos": 3, "eef_quat": 4, "book_pos": 3, "book_quat": 4},
    "se3ds_gym/PlateMoving-v0": {
        "eef_pos": 3,
        "eef_quat": 4,
        "plate_pos": 3,
        "plate_quat": 4,
        "released": 1,
    },
}

_PLAIN_ROLLOUT = """
import json, sys
import gymnasium as gym, numpy as np
import se3ds_gym
out = {}
for env_id in sys.argv[1:]:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=8)
    rng = np.random.default_rng(8)
    rows = [np.concatenate([np.ravel(obs[k]) for k in sorted(obs)]).tolist()]
    for _ in range(15):
        a = rng.uniform(-1.0, 1.0, size=6) * np.array([0.05] * 3 + [0.3] * 3)
        obs, r, term, trunc, info = env.step(a)
        rows.append(np.concatenate([np.ravel(obs[k]) for k in sorted(obs)] + [[r]]).tolist())
    out[env_id] = rows
out["gymnasium_robotics"] = "gymnasium_robotics" in sys.modules
print(json.dumps(out))
"""


@pytest.mark.sim
def test_plain_ids_are_unchanged(env_cache):
    """The plain ids keep their entry points, spaces and dynamics: a same-seed rollout in a
    process that never loads the goal code equals one here, after the goal envs were made."""
    for env_id in GOAL_ENV_IDS:
        env_cache(env_id)
    for env_id, (entry_point, steps) in ENV_SPECS.items():
        spec = gym.spec(env_id)
        assert (
            (spec.entry_point, spec.max_episode_steps)
            == (entry_point, steps)
            == (
                entry_point,
                200,
            )
        )
        assert not entry_point.startswith("se3ds_gym.envs.goal")
        space = env_cache(env_id).unwrapped.observation_space
        assert {k: int(np.prod(s.shape)) for k, s in space.spaces.items()} == _PLAIN_SPACES[env_id]
    assert set(GOAL_ENV_SPECS).isdisjoint(ENV_IDS)
    out = subprocess.run(
        [sys.executable, "-c", _PLAIN_ROLLOUT, *ENV_IDS],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    fresh = json.loads(out.stdout.strip().splitlines()[-1])
    assert fresh.pop("gymnasium_robotics") is False
    for env_id in ENV_IDS:
        env = env_cache(env_id)
        obs, _ = env.reset(seed=8)
        rng = np.random.default_rng(8)
        rows = [np.concatenate([np.ravel(obs[k]) for k in sorted(obs)])]
        for _ in range(15):
            a = rng.uniform(-1.0, 1.0, size=6) * np.array([0.05] * 3 + [0.3] * 3)
            obs, r, *_ = env.step(a)
            rows.append(np.concatenate([np.ravel(obs[k]) for k in sorted(obs)] + [[r]]))
        for t, (mine, theirs) in enumerate(zip(rows, fresh[env_id], strict=True)):
            assert np.array_equal(mine, theirs), (env_id, t)


# achieved, desired, sparse reward, dense reward: worked by hand from the documented rules.
_RULE_EXAMPLES = {
    "se3ds_gym/BoxOpeningGoal-v0": [
        ([0.5], [1.0], 0.0, -0.5),
        ([1.2], [1.0], 1.0, 0.0),
    ],
    "se3ds_gym/PouringGoal-v0": [
        ([0.25], [0.5], 0.0, -0.25),
        ([0.5], [0.5], 1.0, 0.0),
    ],
    "se3ds_gym/BookShelvingGoal-v0": [
        ([0.043, 0.0, 0.10, 0.0], [0.0, 0.0, 0.10, 0.0], 0.0, -0.01),  # 1 cm beyond 3.3 cm
        ([0.0, 0.0, 0.15, 0.0], [0.0, 0.0, 0.10, 0.0], 0.0, -0.03),  # 3 cm above 2 cm
        ([0.0, 0.0, 0.10, np.deg2rad(25.0)], [0.0, 0.0, 0.10, 0.0], 0.0, -0.1 * np.deg2rad(10)),
        ([0.03, -0.015, 0.01, 0.2], [0.0, 0.0, 0.10, 0.0], 1.0, 0.0),
    ],
    "se3ds_gym/PlateMovingGoal-v0": [
        ([0.05, 0.0, 1.0], [0.0, 0.0, 1.0], 0.0, -0.02),
        ([0.02, 0.0, 0.0], [0.0, 0.0, 1.0], 0.0, -0.09),  # near, but not lying flat
        ([0.02, 0.0, 0.0], [0.0, 0.0, 0.0], 1.0, 0.0),
        ([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], 1.0, 0.0),
    ],
}


@pytest.mark.sim
@pytest.mark.parametrize("env_id", GOAL_ENV_IDS)
def test_rules_on_worked_examples(env_id, env_cache):
    sparse = env_cache(env_id).unwrapped
    dense = env_cache(env_id, reward_type="dense").unwrapped
    rows = _RULE_EXAMPLES[env_id]
    a, g, r_sparse, r_dense = (np.array([row[i] for row in rows], dtype=float) for i in range(4))
    assert np.array_equal(sparse.compute_reward(a, g, None), r_sparse)
    assert np.allclose(dense.compute_reward(a, g, None), r_dense, rtol=0, atol=1e-12)
    assert np.array_equal(sparse.compute_terminated(a, g, None), r_sparse == 1.0)


# ---------------------------------------------------------------- where a place goal puts the hand
PLACE_GOAL_IDS = ("se3ds_gym/BookShelvingGoal-v0", "se3ds_gym/PlateMovingGoal-v0")


def _held_body_pose(u, hand_pos, hand_quat):
    """The held body's world pose for a hand pose, composed with scipy (independently of the
    package's quaternion code): ``p_b = p + R(q) p_rel``, ``q_b = q * q_rel``."""
    from scipy.spatial.transform import Rotation

    rel_p, rel_q = (np.asarray(x, dtype=float) for x in u.held_pose_in_eef)
    hand = Rotation.from_quat(np.roll(hand_quat, -1))
    body = hand * Rotation.from_quat(np.roll(rel_q, -1))
    return hand_pos + hand.apply(rel_p), body.as_matrix()


def _achieved_place(env_id, u, hand_pos, hand_quat):
    """What the hand pose places, in the goal's terms: the book's centre minus the slot's
    floor centre and its angle from upright; the plate's centre x, y, its lowest point above
    the table and its normal's angle from up."""
    from se3ds_gym.envs._scene import TABLE_TOP_Z
    from se3ds_gym.envs.book_shelving import _FLOOR_Z, _SHELF_X, _SLOT_Y
    from se3ds_gym.envs.plate_moving import _FLOOR_HALF_THICK, _PLATE_R

    pos, mat = _held_body_pose(u, hand_pos, hand_quat)
    tilt = float(np.arccos(np.clip(mat[2, 2], -1.0, 1.0)))
    if env_id == "se3ds_gym/BookShelvingGoal-v0":
        return np.append(pos - [_SHELF_X, _SLOT_Y, _FLOOR_Z], tilt)
    lowest = pos[2] - _PLATE_R * np.sin(tilt) - _FLOOR_HALF_THICK * np.cos(tilt)
    return np.array([pos[0], pos[1], lowest - TABLE_TOP_Z, tilt])


@pytest.mark.sim
def test_goal_eef_pose_of_the_default_goal_is_the_demos_end_pose(env):
    """For the plain goal the hand goes where the scripted expert's path ends (exactly) and
    where the shipped demos end (their mean end pose, within a millimetre)."""
    from se3ds_gym.envs import load_default_demos
    from se3ds_gym.preprocessing import demo_attractor

    u = env.unwrapped
    if env.spec.id not in PLACE_GOAL_IDS:
        assert not u.place_goal
        with pytest.raises(NotImplementedError, match="not a place goal"):
            u.goal_eef_pose(u.default_goal)
        return
    assert u.place_goal
    pos, quat = u.goal_eef_pose(u.default_goal)
    assert pos.shape == (3,) and quat.shape == (4,)
    assert np.linalg.norm(quat) == pytest.approx(1.0, abs=1e-12)
    assert quat @ np.asarray(u.nominal_eef_quat) > 0
    u.reset(seed=0)
    last = u.expert_keyframes()[-1]
    assert np.allclose(pos, last.pos, rtol=0, atol=1e-12)
    assert abs(quat @ last.quat) == pytest.approx(1.0, abs=1e-12)
    demo_pos, demo_quat = demo_attractor(load_default_demos(PLAIN_OF[env.spec.id]))
    assert np.linalg.norm(pos - demo_pos) < 1e-3
    assert np.arccos(min(1.0, abs(quat @ demo_quat))) < 2e-3


@pytest.mark.sim
@pytest.mark.parametrize("env_id", PLACE_GOAL_IDS)
def test_goal_eef_pose_holds_the_body_at_the_goal(env_id, env_cache):
    """Shifting the goal shifts the hand by the same offset, and the hand pose holds the body
    where the goal says (composed independently); the env's own goal draws included."""
    u = env_cache(env_id).unwrapped
    rng = np.random.default_rng(5)
    default = u.default_goal
    p0, q0 = u.goal_eef_pose(default)
    goals = [u._sample_goal(rng) for _ in range(20)]
    if env_id == "se3ds_gym/BookShelvingGoal-v0":
        goals += [default + rng.uniform(-0.05, 0.05, 4) * [1, 1, 1, 0] for _ in range(20)]
        goals += [np.array([0.01, -0.005, 0.08, a]) for a in (0.1, 0.5, 1.5, np.pi)]
    else:
        goals += [np.append(default[:2] + rng.uniform(-0.1, 0.1, 2), f) for f in (0.0, 1.0)]
    for g in goals:
        pos, quat = u.goal_eef_pose(g)
        placed = _achieved_place(env_id, u, pos, quat)
        if env_id == "se3ds_gym/BookShelvingGoal-v0":
            want = g + np.array([0.0, 0.0, u.PLACE_CLEARANCE_M, 0.0])
            if g[3] == 0.0:
                assert np.allclose(pos - p0, g[:3] - default[:3], rtol=0, atol=1e-12)
                assert np.allclose(quat, q0, rtol=0, atol=1e-12)
        else:
            want = np.array([g[0], g[1], u.PLACE_CLEARANCE_M, 0.0])
            assert np.allclose(pos - p0, [*(g[:2] - default[:2]), 0.0], rtol=0, atol=1e-12)
            assert np.allclose(quat, q0, rtol=0, atol=1e-12)
        assert np.allclose(placed, want, rtol=0, atol=1e-9), (g, placed)
        # The book at the goal's height counts as placed for its goal.
        if env_id == "se3ds_gym/BookShelvingGoal-v0":
            assert u.compute_terminated(placed, g, None)


@pytest.mark.sim
@pytest.mark.parametrize("env_id", PLACE_GOAL_IDS)
def test_goal_eef_pose_refuses_bad_goals(env_id, env_cache):
    u = env_cache(env_id).unwrapped
    k = u.goal_space.shape[0]
    with pytest.raises(ValueError, match="desired_goal"):
        u.goal_eef_pose(np.zeros(k + 1))
    with pytest.raises(ValueError, match="desired_goal"):
        u.goal_eef_pose(np.full(k, np.nan))
    with pytest.raises(ValueError, match="outside the goal space"):
        u.goal_eef_pose(u.goal_space.high + 1.0)
