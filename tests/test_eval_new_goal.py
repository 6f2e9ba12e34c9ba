"""The new-goal scenario, the filmstrips and the report around them.

A kinematic goal env stands in for the goal ids (``eval_doubles.KinematicGoalEnv``: a place
goal, drawn at every reset from its seeded generator, and frames that say where the hand was),
so that the harness, the store's verification and the report are tested without MuJoCo; one
test runs the real PlateMovingGoal env, rendering headless.
"""

from __future__ import annotations

import json
import re
import shutil

import gymnasium as gym
import numpy as np
import pytest
from eval_doubles import SYNTHETIC_GOAL_ROTVEC, KinematicGoalEnv, synthetic_demos
from test_eval_store import _npz, _rehash, _rows, _unit_json

from se3ds_gym.evaluation import (
    NEW_GOAL_SCENARIO,
    UNMOVED_SCENARIO,
    Filmstrip,
    check_policies,
    env_sources,
    load_comparison,
    run_comparison,
    sim_scenarios,
)
from se3ds_gym.evaluation._sim import _env_seed
from se3ds_gym.evaluation.cli import main
from se3ds_gym.hdf5_io import save_demos_hdf5
from se3ds_gym.quaternion import quat_from_rotvec

GOAL_ID = "se3ds_gym/TestKinematicGoal-v0"
NO_GL_ID = "se3ds_gym/TestKinematicGoalNoGL-v0"
TASK = "TestKinematicGoal"
MOVABLE, FIXED = "eval_doubles:MovableLinearDS", "eval_doubles:LinearPoseDS"
ENV_KWARGS = {"dt": 0.05, "goal_range": 0.06, "goal_tol": 0.05}


@pytest.fixture(scope="module")
def goal_envs():
    gym.register(GOAL_ID, entry_point="eval_doubles:KinematicGoalEnv", kwargs=ENV_KWARGS)
    gym.register(
        NO_GL_ID,
        entry_point="eval_doubles:KinematicGoalEnv",
        kwargs={**ENV_KWARGS, "fail_render": True},
    )
    yield
    del gym.registry[GOAL_ID], gym.registry[NO_GL_ID]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("goal-data") / "demos.hdf5"
    save_demos_hdf5(path, synthetic_demos(n_demos=3, n_samples=40), env_id=GOAL_ID)
    return path


def _argv(dataset, out, *extra, env_id=GOAL_ID):
    return [
        "--env", f"{env_id}={dataset}", "--policies", f"{MOVABLE},{FIXED}",
        "--scenarios", "initial,new-goal", "--modes", "sim", "--seeds", "0,1",
        "--filmstrip", "3", "--out", str(out), "--no-progress", *extra,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def stored(goal_envs, dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("goal-run") / "run"
    assert main(_argv(dataset, out)) == 0
    return out


@pytest.fixture
def run(stored, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(stored, out, symlinks=True)
    return out


def _select(comp, **kw):
    return [e for e in comp.episodes if all(getattr(e, k) == v for k, v in kw.items())]


def test_sim_scenarios_expand_new_goal():
    sc = ("initial", "new-goal", "heldout-demo")
    assert sim_scenarios(sc, place_goal=True, moves=True) == (
        "initial",
        NEW_GOAL_SCENARIO,
        UNMOVED_SCENARIO,
    )
    assert sim_scenarios(sc, place_goal=True, moves=False) == ("initial", UNMOVED_SCENARIO)
    assert sim_scenarios(sc, place_goal=False, moves=True) == ("initial",)


def test_each_episode_has_the_goal_the_env_drew_for_its_seed_task_and_demo(stored):
    comp = load_comparison(stored)
    assert not comp.failures
    env = gym.make(GOAL_ID)
    quat = quat_from_rotvec(np.array(SYNTHETIC_GOAL_ROTVEC))
    goals = {}
    for seed in (0, 1):
        for demo in range(3):
            env.reset(seed=_env_seed(seed, TASK, demo))
            goal = env.unwrapped.desired_goal
            goals[(seed, demo)] = tuple(goal)
            same = _select(comp, seed=seed, demo=demo)
            new = [e for e in same if e.scenario in (NEW_GOAL_SCENARIO, UNMOVED_SCENARIO)]
            # moved and not moved, both policies: one goal, the env's own draw
            assert len(new) == 3
            for e in new:
                assert e.desired_goal == tuple(goal)
                assert np.allclose(e.goal_pose, [*goal, *quat], rtol=0, atol=1e-15)
            for e in same:
                if e.scenario == "initial":
                    assert e.desired_goal is None and e.goal_pose is None
    assert len(set(goals.values())) == 6
    # A policy without with_attractor cannot take a goal: only the unmoved reference.
    assert {e.scenario for e in _select(comp, policy="LinearPoseDS")} == {
        "initial",
        UNMOVED_SCENARIO,
    }
    assert len(_select(comp, policy="MovableLinearDS", scenario=NEW_GOAL_SCENARIO)) == 6
    assert comp.config["new_goal"] == {"tasks": [TASK], "policies": ["MovableLinearDS"]}


def test_the_moved_policy_goes_to_the_goal_and_the_unmoved_one_does_not(stored):
    comp = load_comparison(stored)
    moved = _select(comp, policy="MovableLinearDS", scenario=NEW_GOAL_SCENARIO)
    fixed = _select(comp, policy="MovableLinearDS", scenario=UNMOVED_SCENARIO)
    other = _select(comp, policy="LinearPoseDS", scenario=UNMOVED_SCENARIO)
    # The unmoved episodes are the same policy on the same starts: the same paths.
    for a, b in zip(fixed, other, strict=True):
        assert np.array_equal(a.trajectory.pos, b.trajectory.pos)
    for m, f in zip(moved, fixed, strict=True):
        assert (m.seed, m.demo) == (f.seed, f.demo)
        goal = np.array(m.goal_pose[:3])
        # the final error is measured to the episode's goal
        assert m.final_pos_error == pytest.approx(np.linalg.norm(m.trajectory.pos[-1] - goal))
        assert f.final_pos_error == pytest.approx(np.linalg.norm(f.trajectory.pos[-1] - goal))
    assert np.mean([m.final_pos_error for m in moved]) < 0.5 * np.mean(
        [f.final_pos_error for f in fixed]
    )
    assert np.mean([m.success for m in moved]) > np.mean([f.success for f in fixed])


def test_report_scores_moved_and_unmoved_and_says_who_cannot_take_a_goal(stored):
    report = (stored / "report.md").read_text()
    assert "## Moving the goal (new-goal)" in report
    table = report[report.index("## Moving the goal") :].split("\n## ")[0]
    row = next(line for line in table.splitlines() if "| LinearPoseDS |" in line)
    assert "cannot take a goal" in row
    # ... and in the paper's table, where it is not scored as a failure
    paper = report[report.index("## The paper's table") :].split("\n## ")[0]
    line = next(x for x in paper.splitlines() if x.startswith("| new-goal | LinearPoseDS |"))
    assert "cannot take a goal" in line and "0%" not in line
    assert "stratified bootstrap" in paper and "95% CI" in paper
    doc = json.loads((stored / "results.json").read_text())
    (row,) = [
        r
        for r in doc["summary"]
        if r["scenario"] == NEW_GOAL_SCENARIO and r["policy"] == "MovableLinearDS"
    ]
    assert row["n_seeds"] == 2 and len(row["success_rate_ci"]) == 2
    for name in ("table.png", f"filmstrip_{TASK}.png"):
        assert (stored / "figures" / name).read_bytes()[:4] == b"\x89PNG"
        assert f"figures/{name}" in report


def test_filmstrips_are_frames_of_the_first_simulated_episode_of_the_first_seed(stored):
    comp = load_comparison(stored)
    films = {e.policy: (f, e) for f, e in comp.films}
    assert set(films) == {"MovableLinearDS", "LinearPoseDS"}
    steps = Filmstrip(frames=3).steps(40)
    assert steps == [0, 20, 39]
    for f, e in films.values():
        assert (e.scenario, e.seed, e.demo) == ("initial", 0, 0)
        assert f.error is None and f.steps == tuple(steps)
        assert f.frames.shape == (3, 192, 256, 3) and f.frames.dtype == np.uint8
        # the double's frames encode where the hand was: the trajectory at those steps
        seen = f.frames[:, 0, 0, :].astype(float) / 100.0 - 1.0
        assert np.allclose(seen, e.trajectory.pos[steps], atol=0.006)
        assert bytes(f.frames[0, 1, :9, 0]) == b"agentview"  # the configured camera
    doc = json.loads((stored / "results.json").read_text())
    assert [(x["policy"], x["steps"], x["error"]) for x in doc["films"]] == [
        ("MovableLinearDS", steps, None),
        ("LinearPoseDS", steps, None),
    ]
    assert _unit_json(stored, f"{TASK}__LinearPoseDS__seed1")["film"] is None
    assert comp.config["filmstrip"] == {
        "frames": 3,
        "width": 256,
        "height": 192,
        "camera": "agentview",
        "tasks": [TASK],
    }


def test_filmstrip_settings_are_checked():
    for bad, match in (
        ({"frames": 0}, "frames"),
        ({"frames": 13}, "frames"),
        ({"width": 1000}, "width"),
        ({"height": 2.5}, "height"),
        ({"camera": ""}, "camera"),
    ):
        with pytest.raises(ValueError, match=f"Filmstrip.{match}"):
            Filmstrip(**bad)
    assert Filmstrip(frames=1).steps(40) == [0]
    assert Filmstrip(frames=12).steps(5) == [0, 1, 2, 3, 4]


def test_a_resumed_run_reproduces_the_new_goal_episodes(goal_envs, dataset, stored, run):
    unit = f"{TASK}__MovableLinearDS__seed1"
    for suffix in (".json", ".npz"):
        (run / "units" / f"{unit}{suffix}").unlink()
    assert main(_argv(dataset, run, "--resume")) == 0
    a, b = load_comparison(stored), load_comparison(run)
    assert [repr(e.row()) for e in a.episodes] == [repr(e.row()) for e in b.episodes]
    for x, y in zip(a.episodes, b.episodes, strict=True):
        assert np.array_equal(x.trajectory.pos, y.trajectory.pos)


UNIT = f"{TASK}__MovableLinearDS__seed0"


def _edit_row(scenario, f):
    def tamper(out):
        def g(row):
            if row["scenario"] == scenario:
                f(row)

        _rows(out, UNIT, g)
        _rehash(out)

    return tamper


def _edit_unit(f):
    def tamper(out):
        doc = _unit_json(out, UNIT)
        f(doc)
        (out / "units" / f"{UNIT}.json").write_text(json.dumps(doc))
        _rehash(out)

    return tamper


def _edit_arrays(f):
    def tamper(out):
        path = out / "units" / f"{UNIT}.npz"
        arrays = _npz(path)
        f(arrays)
        np.savez(path, **arrays)
        _rehash(out)

    return tamper


def _film_into_seed1(out):
    other = f"{TASK}__MovableLinearDS__seed1"
    doc = _unit_json(out, other)
    doc["film"] = _unit_json(out, UNIT)["film"]
    (out / "units" / f"{other}.json").write_text(json.dumps(doc))
    _rehash(out)


def _drop_new_goal(doc):
    doc["episodes"] = [r for r in doc["episodes"] if r["scenario"] != NEW_GOAL_SCENARIO]


TAMPERS = {
    "goal-in-initial": (_edit_row("initial", lambda r: r.update(desired_goal=[0.1])), "a goal"),
    "no-goal": (_edit_row(NEW_GOAL_SCENARIO, lambda r: r.update(goal_pose=None)), "goal_pose"),
    "not-unit": (
        _edit_row(NEW_GOAL_SCENARIO, lambda r: r.update(goal_pose=[0, 0, 0, 1, 1, 0, 0])),
        "unit quaternion",
    ),
    "nan-goal": (_edit_row(UNMOVED_SCENARIO, lambda r: r.update(desired_goal=["x"])), "finite"),
    "episodes-dropped": (_edit_unit(_drop_new_goal), "episodes, expected"),
    "moved-relabelled": (
        _edit_row(NEW_GOAL_SCENARIO, lambda r: r.update(scenario=UNMOVED_SCENARIO)),
        "expected",
    ),
    "frames-dropped": (_edit_arrays(lambda a: a.pop("film")), "'film' missing"),
    "frames-resized": (_edit_arrays(lambda a: a.update(film=a["film"][:, :8])), "'film'"),
    "frames-as-float": (_edit_arrays(lambda a: a.update(film=a["film"] / 255.0)), "'film'"),
    "steps-unsorted": (_edit_unit(lambda d: d["film"].update(steps=[20, 0, 39])), "steps"),
    "film-of-another-episode": (_edit_unit(lambda d: d["film"].update(episode=4)), "episode"),
    "error-with-frames": (_edit_unit(lambda d: d["film"].update(error="x")), "film"),
    "film-dropped": (_edit_unit(lambda d: d.update(film=None)), "film"),
}


@pytest.mark.parametrize("name", list(TAMPERS))
def test_a_tampered_new_goal_or_film_unit_is_not_used(name, run):
    tamper, reason = TAMPERS[name]
    tamper(run)
    comp = load_comparison(run)
    (failure,) = comp.failures
    assert failure["unit"] == f"{TASK}/MovableLinearDS/seed0"
    assert "not used" in failure["error"] and re.search(reason, failure["error"]), failure


def test_a_film_in_a_unit_the_run_does_not_film_is_refused(run):
    _film_into_seed1(run)
    (failure,) = load_comparison(run).failures
    assert (
        failure["unit"] == f"{TASK}/MovableLinearDS/seed1"
        and "films no episode" in (failure["error"])
    )


def test_without_an_opengl_context_the_run_completes_and_says_why(
    goal_envs, dataset, tmp_path, capsys
):
    out = tmp_path / "no-gl"
    assert main(_argv(dataset, out, "--seeds", "0", env_id=NO_GL_ID)) == 0
    comp = load_comparison(out)  # the films' errors pass verification
    assert {(f.frames, f.error) for f, _ in comp.films} == {
        (None, "RuntimeError: no OpenGL context (test double)")
    }
    report = (out / "report.md").read_text()
    assert "Filmstrips not rendered" in report and "no OpenGL context" in report
    assert not list((out / "figures").glob("filmstrip_*"))
    assert "cannot take a goal" in capsys.readouterr().out


def test_new_goal_needs_simulation_and_a_place_goal_env(goal_envs, dataset, tmp_path, capsys):
    code = main(_argv(dataset, tmp_path / "a", "--modes", "offline"))
    assert code == 2 and "simulation only" in capsys.readouterr().err
    gym.register("se3ds_gym/TestKinematicPlain-v0", entry_point="eval_doubles:KinematicPoseEnv")
    try:
        argv = _argv(dataset, tmp_path / "b", env_id="se3ds_gym/TestKinematicPlain-v0")
        code = main(argv)
    finally:
        del gym.registry["se3ds_gym/TestKinematicPlain-v0"]
    assert code == 2 and "goals say where the hand ends" in capsys.readouterr().err
    # offline, the goal env's source reproduces the paper's scenarios as any other
    src = env_sources([GOAL_ID], [dataset])
    comp = run_comparison(src, check_policies([MOVABLE]), scenarios=["initial"], modes=["offline"])
    assert {e.scenario for e in comp.episodes} == {"initial"}
    assert KinematicGoalEnv.place_goal


@pytest.mark.sim
@pytest.mark.slow
def test_plate_moving_goal_in_simulation_moves_renders_and_verifies(tmp_path):
    """The real goal env: the policy is moved to the hand pose of the drawn goal, the episode
    runs in MuJoCo and is filmed headless (skipped, with the reason, without an OpenGL
    context)."""
    out = tmp_path / "plate"
    argv = [
        "--env", "se3ds_gym/PlateMovingGoal-v0", "--policies", MOVABLE,
        "--scenarios", "new-goal", "--modes", "sim", "--sim-demos", "1", "--filmstrip", "2",
        "--out", str(out), "--no-progress",
    ]  # fmt: skip
    assert main(argv) == 0
    comp = load_comparison(out)
    moved = _select(comp, scenario=NEW_GOAL_SCENARIO)
    fixed = _select(comp, scenario=UNMOVED_SCENARIO)
    assert len(moved) == len(fixed) == 1
    (m,), (f,) = moved, fixed
    env = gym.make("se3ds_gym/PlateMovingGoal-v0", **Filmstrip().render_kwargs())
    demo = comp.demos["PlateMovingGoal"][0]
    options = {"eef_pos": demo.pos[0], "eef_quat": demo.quat[0]}
    env.reset(seed=_env_seed(0, "PlateMovingGoal", 0), options=options)
    goal = env.unwrapped.desired_goal
    pos, quat = env.unwrapped.goal_eef_pose(goal)
    try:
        first = env.render()  # the filmed episode's first frame, rendered again
    except Exception as exc:  # no OpenGL context here: compared below only if the run had one
        first = exc
    env.close()
    assert m.desired_goal == f.desired_goal == tuple(goal)
    assert np.allclose(m.goal_pose, [*pos, *quat], rtol=0, atol=0)
    assert m.success is not None and f.success is not None
    ((film, shown),) = comp.films
    if film.frames is None:
        pytest.skip(f"no offscreen rendering here: {film.error}")
    assert shown is m and film.frames.shape == (2, 192, 256, 3)
    assert np.abs(film.frames[0].astype(int) - first).mean() < 2.0  # same scene and camera
    assert film.frames.std() > 10  # an image of the scene, not a blank buffer
    assert not np.array_equal(film.frames[0], film.frames[1])  # the robot moved
    assert (out / "figures" / "filmstrip_PlateMovingGoal.png").is_file()
