"""The eval script: bad input fails early with a clear message; a tiny run writes every file."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from eval_doubles import CountingDS, synthetic_demos

from se3ds_gym import save_demos_hdf5
from se3ds_gym.evaluation import (
    POLICY_REGISTRY,
    EvaluationError,
    UnknownNameError,
    check_policies,
    parse_param_overrides,
    resolve_policy,
)
from se3ds_gym.evaluation.cli import main

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "se3ds_gym/TestKinematic-v0"
LIN = "eval_doubles:LinearPoseDS"
COUNT = "eval_doubles:CountingDS"


@pytest.fixture(scope="module")
def fake_env():
    # A registered step limit shorter than the demos (40 samples), like the real envs'.
    gym.register(
        ENV_ID,
        entry_point="eval_doubles:KinematicPoseEnv",
        kwargs={"dt": 0.05},
        max_episode_steps=10,
    )
    yield ENV_ID
    del gym.registry[ENV_ID]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "demos.hdf5"
    save_demos_hdf5(path, synthetic_demos(n_demos=3, n_samples=40), env_id=ENV_ID)
    return path


@pytest.fixture(scope="module")
def robotasks9_like(tmp_path_factory):
    """A folder in the RoboTasks9 layout (``<task>.npy`` of shape (demos, samples, 7), columns
    px, py, pz, qw, qx, qy, qz) holding one synthetic task, ``openbox``."""
    folder = tmp_path_factory.mktemp("robotasks9_like")
    demos = synthetic_demos(n_demos=3, n_samples=40, unit="cm")
    np.save(folder / "openbox.npy", np.stack([np.hstack([d.pos, d.quat]) for d in demos]))
    return folder


def _run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


# -------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "extra, message",
    [
        (["--policies", "se3-lpvds,nope"], "unknown policy 'nope'; registered policies: se3-lpvds"),
        (
            ["--scenarios", "initial,sideways"],
            "unknown scenario.*'sideways'.*valid scenarios: initial, unmodeled, perturbed",
        ),
        (["--modes", "offline,real"], "unknown mode.*'real'.*valid modes: offline, sim"),
        (["--param", "node-iters=5"], "expected POLICY.KEY=VALUE"),
        (["--param", "other.k=1"], "override.*not selected: other"),
    ],
)
def test_bad_names_list_the_valid_ones(extra, message, dataset, fake_env, tmp_path, capsys):
    argv = [
        "--env",
        f"{fake_env}={dataset}",
        "--policies",
        COUNT,
        "--out",
        str(tmp_path / "o"),
        "--no-progress",
        *extra,
    ]
    CountingDS.n_fits = 0
    code, _, err = _run(argv, capsys)
    assert code == 2
    assert err.startswith("se3ds-eval: error: ")
    import re

    assert re.search(message, err), err
    assert CountingDS.n_fits == 0


def test_missing_and_empty_data_folders(tmp_path, capsys):
    out = str(tmp_path / "o")
    code, _, err = _run(
        ["--robotasks9", str(tmp_path / "nowhere"), "--out", out, "--policies", COUNT], capsys
    )
    assert code == 2 and "RoboTasks9 folder not found" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = _run(["--robotasks9", str(empty), "--out", out, "--policies", COUNT], capsys)
    assert code == 2 and "holds no <task>.npy files" in err


def test_unknown_task_lists_the_tasks_there(robotasks9_like, tmp_path, capsys):
    code, _, err = _run(
        [
            "--robotasks9",
            str(robotasks9_like),
            "--tasks",
            "openbox,scoop",
            "--out",
            str(tmp_path),
            "--policies",
            COUNT,
        ],
        capsys,
    )
    assert code == 2 and "'scoop' not in" in err and "tasks there: openbox" in err


def test_unregistered_env_id(fake_env, tmp_path, capsys):
    code, _, err = _run(
        ["--env", "se3ds_gym/Nope-v0", "--out", str(tmp_path), "--policies", COUNT], capsys
    )
    assert code == 2
    assert "'se3ds_gym/Nope-v0' not registered" in err and fake_env in err


def test_goal_env_id_is_refused_with_its_plain_id(tmp_path, capsys):
    # The goal-conditioned variants have a goal-dictionary observation and no datasets.
    code, _, err = _run(
        ["--env", "se3ds_gym/PouringGoal-v0", "--out", str(tmp_path), "--policies", COUNT],
        capsys,
    )
    assert code == 2
    assert "goal-conditioned" in err and "'se3ds_gym/Pouring-v0'" in err


def test_list_envs_lists_only_the_goal_variants_with_place_goals(capsys):
    code, out, _ = _run(["--list-envs"], capsys)
    assert code == 0
    assert "se3ds_gym/Pouring-v0" in out.split()
    assert [e for e in out.split() if "Goal-v" in e] == [
        "se3ds_gym/BookShelvingGoal-v0",
        "se3ds_gym/PlateMovingGoal-v0",
    ]


def test_missing_dataset_file(fake_env, tmp_path, capsys):
    code, _, err = _run(
        [
            "--env",
            f"{fake_env}={tmp_path / 'none.hdf5'}",
            "--out",
            str(tmp_path),
            "--policies",
            COUNT,
        ],
        capsys,
    )
    assert code == 2 and "demo dataset not found" in err


def test_unwritable_output_folder(dataset, fake_env, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    CountingDS.n_fits = 0
    code, _, err = _run(
        ["--env", f"{fake_env}={dataset}", "--out", str(blocker / "sub"), "--policies", COUNT],
        capsys,
    )
    assert code == 2 and "cannot be written" in err
    assert CountingDS.n_fits == 0


def test_nothing_to_do_and_sim_without_env(robotasks9_like, tmp_path, capsys):
    code, _, err = _run(["--out", str(tmp_path)], capsys)
    assert code == 2 and "nothing to evaluate" in err
    code, _, err = _run(
        [
            "--robotasks9",
            str(robotasks9_like),
            "--modes",
            "sim",
            "--out",
            str(tmp_path),
            "--policies",
            COUNT,
        ],
        capsys,
    )
    assert code == 2 and "needs --env" in err


# -------------------------------------------------------------------------- registry
def test_registry_entries_and_import_strings():
    assert {"se3-lpvds", "node"} <= set(POLICY_REGISTRY)
    assert POLICY_REGISTRY["se3-lpvds"].target == "policies:SE3LPVDS"
    assert POLICY_REGISTRY["node"].target == "baselines:NODEPolicy"
    spec = resolve_policy(LIN)
    assert spec.name == "LinearPoseDS" and spec.make().__class__.__name__ == "LinearPoseDS"
    with pytest.raises(UnknownNameError, match="registered policies: se3-lpvds"):
        resolve_policy("lpvds++")
    with pytest.raises(EvaluationError, match="cannot import module 'no_such_module'"):
        check_policies(["no_such_module:X"])
    with pytest.raises(EvaluationError, match="bad parameters"):
        check_policies([LIN], {"LinearPoseDS": {"bogus": 1}})
    (s,) = check_policies([LIN], {"LinearPoseDS": {"min_gain": 0.5}})
    assert s.make().min_gain == 0.5
    assert parse_param_overrides(["node.n_iter=300", "node.preset=fast", "a.b=[1, 2]"]) == {
        "node": {"n_iter": 300, "preset": "fast"},
        "a": {"b": [1, 2]},
    }


def test_list_policies(capsys):
    code, out, _ = _run(["--list-policies"], capsys)
    assert code == 0 and "se3-lpvds" in out and "baselines:NODEPolicy" in out


def test_sim_redraws_an_unreachable_first_start(dataset, tmp_path, capsys):
    """The sim env's very first reset may be an unreachable start, redrawn by evaluate_sim:
    the run goes on (gymnasium's passive env checker would fail the next step)."""
    from eval_doubles import FakeUnreachableError, KinematicPoseEnv

    from se3ds_gym import load_demos_hdf5
    from se3ds_gym.envs import UnreachablePoseError
    from se3ds_gym.evaluation import scenario_start

    class Env(KinematicPoseEnv):
        """Raises the se3ds-gym envs' error for an unreachable start, as they do."""

        def reset(self, **kw):
            try:
                return super().reset(**kw)
            except FakeUnreachableError as exc:
                raise UnreachablePoseError(str(exc)) from exc

    demos = load_demos_hdf5(dataset)
    env_id, task = "se3ds_gym/TestUnreachable-v0", "TestUnreachable"
    first = scenario_start(demos, 0, "unmodeled", seed=0, task=task)
    gym.register(
        env_id,
        entry_point=lambda **kw: Env(**kw),
        kwargs={"dt": 0.05, "unreachable_above_z": first.pos0[2] - 1e-9},
    )
    out = tmp_path / "o"
    try:
        argv = ["--env", f"{env_id}={dataset}", "--policies", LIN, "--scenarios", "unmodeled"]
        argv += ["--modes", "sim", "--out", str(out), "--no-progress"]
        code, _, err = _run(argv, capsys)
    finally:
        del gym.registry[env_id]
    assert code == 0, err
    episodes = json.loads((out / "results.json").read_text())["episodes"]
    assert len(episodes) == 3
    assert next(e for e in episodes if e["demo"] == 0)["start_attempt"] >= 1


# -------------------------------------------------------------------------- end to end
def _check_outputs(out: Path, n_rows: int, modes: set[str]):
    for name in ("results.csv", "results.json", "report.md", "trajectories.npz"):
        assert (out / name).is_file(), name
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == n_rows
    assert {r["mode"] for r in rows} == modes
    doc = json.loads((out / "results.json").read_text())
    assert {"config", "summary", "task_scores", "fits", "episodes", "data_references"} <= set(doc)
    assert len(doc["episodes"]) == n_rows
    report = (out / "report.md").read_text()
    assert "## The paper's table" in report and "| scenario | policy |" in report
    pngs = sorted((out / "figures").glob("*.png"))
    assert {p.name.split("_")[0].removesuffix(".png") for p in pngs} >= {
        "table",
        "box",
        "cost",
        "task",
        "gamma",
    }
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"figures/{p.name}" in report
    with np.load(out / "trajectories.npz") as z:
        assert len(z.files) == 3 * n_rows
    return rows, doc


@pytest.mark.slow
def test_end_to_end_env_offline_and_sim(dataset, fake_env, tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = _run(
        [
            "--env",
            f"{fake_env}={dataset}",
            "--policies",
            f"{LIN},eval_doubles:ReplayPolicy",
            "--seeds",
            "0,1",
            "--sim-demos",
            "2",
            "--push",
            "commanded",
            "--cost-sizes",
            "30,60",
            "--out",
            str(out),
            "--no-progress",
        ],
        capsys,
    )
    assert code == 0, err
    # 2 policies x 3 scenarios x 2 seeds x (3 demos offline + 2 demos in sim)
    rows, doc = _check_outputs(out, 2 * 3 * 2 * (3 + 2), {"offline", "sim"})
    assert "**sim**" in stdout and "success" in stdout
    assert "Best policy per mode and scenario" in (out / "report.md").read_text()
    assert {r["success"] for r in rows if r["mode"] == "sim"} <= {"True", "False"}
    with np.load(out / "trajectories.npz") as z:
        assert z[
            f"LinearPoseDS/{doc['config']['sources'][0]['task']}/sim/initial/seed0/demo0/t"
        ].shape == (40,)
    assert len([f for f in doc["fits"] if f["sweep"]]) == 4
    assert doc["config"]["push"]["kind"] == "commanded"
    # The same command gives the same numbers.
    code, _, _ = _run(
        [
            "--env",
            f"{fake_env}={dataset}",
            "--policies",
            f"{LIN},eval_doubles:ReplayPolicy",
            "--seeds",
            "0,1",
            "--sim-demos",
            "2",
            "--push",
            "commanded",
            "--out",
            str(tmp_path / "again"),
            "--no-progress",
        ],
        capsys,
    )
    again = json.loads((tmp_path / "again" / "results.json").read_text())
    assert again["episodes"] == doc["episodes"]


def test_end_to_end_robotasks9(robotasks9_dir, tmp_path, capsys):
    out = tmp_path / "rt9"
    code, _, err = _run(
        [
            "--robotasks9",
            str(robotasks9_dir),
            "--tasks",
            "openbox",
            "--policies",
            LIN,
            "--out",
            str(out),
            "--no-progress",
        ],
        capsys,
    )
    assert code == 0, err
    _, doc = _check_outputs(out, 3 * 9, {"offline"})
    refs = {(r["task"], r["reference"]): r for r in doc["data_references"]}
    # The medoid / mean-trajectory reference points of the paper's data, recomputed.
    assert refs[("openbox", "medoid demo")]["dtw"] == pytest.approx(1255, abs=1)
    assert refs[("openbox", "mean trajectory")]["quat_error"] == pytest.approx(0.054, abs=1e-3)
    assert "paper's RoboTasks9 figures" in (out / "report.md").read_text()


def test_script_wrapper_runs(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "se3ds_eval.py"), "--help"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 0 and "--robotasks9" in r.stdout


def test_heldout_demo_runs_offline_only_and_is_reported(dataset, fake_env, tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = _run(
        [
            "--env",
            f"{fake_env}={dataset}",
            "--policies",
            LIN,
            "--scenarios",
            "initial,heldout-demo",
            "--modes",
            "offline,sim",
            "--sim-demos",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ],
        capsys,
    )
    assert code == 0, err
    # initial: 3 demos offline + 1 in sim; heldout-demo: 3 folds offline, none in sim
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 + 1 + 3 and {r["mode"] for r in rows} == {"offline", "sim"}
    doc = json.loads((out / "results.json").read_text())
    assert any(p.name.startswith("box") for p in (out / "figures").glob("*.png"))
    held = [r for r in rows if r["scenario"] == "heldout-demo"]
    assert len(held) == 3 and {r["mode"] for r in held} == {"offline"}
    assert [r["demo"] for r in held] == ["0", "1", "2"]
    assert "heldout-demo" in stdout
    assert "`heldout-demo` (offline only)" in (out / "report.md").read_text()
    assert len([f for f in doc["fits"] if not f["sweep"]]) == 1
