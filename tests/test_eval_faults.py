"""Faults of the processes that run the units: a dead worker, SIGTERM or SIGHUP to the driver.

A worker that dies fails its own unit only; a driver stopped by SIGTERM or SIGHUP stops its
workers, keeps the finished units and leaves no process behind, on the local pool and on a
local Ray instance. Every fault is placed with gates (files the test doubles wait on), never
with sleeps, so the tests do not depend on the machine's speed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from eval_doubles import write_robotasks9

from se3ds_gym.evaluation import RayExecutor, check_policies, robotasks9_sources, run_comparison
from se3ds_gym.evaluation.cli import main

ROOT = Path(__file__).resolve().parents[1]
TASKS = ("alpha", "beta", "gamma", "delta", "epsilon", "zeta")


def _env(**extra) -> dict:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")]),
        **extra,
    }


def _wait_until(condition, proc, what: str, timeout_s: float = 300) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the run ended before {what}: {proc.communicate()}")
        assert time.monotonic() < deadline, f"not {what} within {timeout_s} s"
        time.sleep(0.02)


def _session_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


# ------------------------------------------------------------------ a dead worker
@pytest.mark.slow
def test_a_dead_worker_fails_only_its_own_unit(tmp_path, capsys):
    data = write_robotasks9(tmp_path / "data", tasks=TASKS)
    gate = tmp_path / "gate"
    gate.mkdir()
    (gate / "die").touch()
    out = tmp_path / "o"
    argv = [
        "--robotasks9", str(data), "--policies", "eval_doubles:DyingDS",
        "--param", "DyingDS.task=beta", "--param", f'DyingDS.gate="{gate}"',
        "--scenarios", "initial", "--out", str(out), "--workers", "2", "--no-progress",
    ]  # fmt: skip
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert (gate / "started").exists() and (gate / "dead.pid").exists(), "no crash was staged"
    doc = json.loads((out / "results.json").read_text())
    assert [f["unit"] for f in doc["failed_units"]] == ["beta/DyingDS/seed0"]
    assert "died" in doc["failed_units"][0]["error"], doc["failed_units"]
    assert {e["task"] for e in doc["episodes"]} == set(TASKS) - {"beta"}
    assert "1 unit(s) did not finish" in err

    (gate / "die").unlink()
    assert main([*argv, "--resume"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert not doc["failed_units"] and {e["task"] for e in doc["episodes"]} == set(TASKS)


# ------------------------------------------------------------------ SIGTERM, SIGHUP
def _gated_run(tmp_path, *extra: str):
    data = write_robotasks9(tmp_path / "data", tasks=("alpha", "beta", "gamma"))
    out = tmp_path / "o"
    gate = tmp_path / "gate"
    gate.touch()  # SlowFitDS waits on it once a unit is stored
    argv = [
        "--robotasks9", str(data), "--policies", "eval_doubles:SlowFitDS", "--seeds", "0,1",
        "--scenarios", "initial", "--out", str(out), "--no-progress", *extra,
    ]  # fmt: skip
    env = _env(SE3DS_TEST_GATE=str(gate), SE3DS_TEST_UNITS=str(out / "units"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "se3ds_gym.evaluation.cli", *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group: what it leaves behind can be found
    )
    return proc, argv, out, gate


def _stop_and_check(proc, sig, out, gate, *, group: bool = False, timeout_s: float = 120):
    _wait_until(Path(f"{gate}.waiting").exists, proc, "a unit waits on the gate")
    if group:  # every process of the run, as a closed terminal or `kill -- -PGID` does
        os.killpg(proc.pid, sig)
    else:  # the driver only, as `kill PID` does
        os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=timeout_s)
    err = err.decode()
    gate.unlink(missing_ok=True)
    assert proc.returncode == 128 + sig, err
    assert "--resume" in err and signal.Signals(sig).name in err, err
    stored = list((out / "units").glob("*__seed*.json"))
    assert 0 < len(stored) < 6
    assert not (out / "results.json").exists()
    assert not (out / ".se3ds-eval.lock").exists()
    assert not list((out / "units").glob("*.error.json")), "a stopped unit counted as failed"
    # every process it started (workers, the resource tracker, Ray's) is gone
    deadline = time.monotonic() + 60
    while not _session_gone(proc.pid):
        if time.monotonic() > deadline:
            ps = subprocess.run(["ps", "-o", "pid,pgid,cmd", "-g", str(proc.pid)],
                                capture_output=True, text=True).stdout  # fmt: skip
            pytest.fail(f"processes left behind:\n{ps}")
        time.sleep(0.05)
    return stored


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig, workers, group",
    [(signal.SIGTERM, 2, False), (signal.SIGHUP, 2, True), (signal.SIGHUP, 1, False)],
    ids=["sigterm", "sighup-to-the-group", "sighup-serial"],
)
def test_sigterm_and_sighup_stop_the_run_like_ctrl_c(sig, workers, group, tmp_path):
    proc, argv, out, gate = _gated_run(tmp_path, "--workers", str(workers))
    stored = _stop_and_check(proc, sig, out, gate, group=group)
    mtimes = {p: p.stat().st_mtime_ns for p in stored}
    assert main([*argv, "--resume"]) == 0
    assert {p: p.stat().st_mtime_ns for p in stored} == mtimes  # not run again
    assert len(list((out / "units").glob("*__seed*.json"))) == 6


@pytest.mark.slow
def test_workers_of_a_killed_driver_exit_by_themselves(tmp_path):
    """SIGKILL cannot be handled: the driver dies at once, and its workers notice and exit."""
    proc, argv, _, gate = _gated_run(tmp_path, "--workers", "2")
    _wait_until(Path(f"{gate}.waiting").exists, proc, "a unit waits on the gate")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    deadline = time.monotonic() + 60
    while not _session_gone(proc.pid):  # the gate still exists: only the watchdog ends them
        assert time.monotonic() < deadline, "workers outlived their driver"
        time.sleep(0.05)
    gate.unlink()
    assert main([*argv, "--resume"]) == 0  # the dead run's lock was no obstacle


@pytest.mark.slow
def test_sigterm_on_the_ray_path_stops_its_local_instance(tmp_path):
    pytest.importorskip("ray")
    proc, _, out, gate = _gated_run(tmp_path, "--ray-address", "local", "--workers", "2")
    _stop_and_check(proc, signal.SIGTERM, out, gate)


# ------------------------------------------------------------------ Ray
def test_the_local_ray_instance_binds_to_the_loopback_address(monkeypatch):
    ray = pytest.importorskip("ray")
    calls = []

    class Stop(Exception):
        pass

    def fake_init(**kwargs):
        calls.append(kwargs)
        raise Stop

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", fake_init)
    for address in ("local", None):
        with pytest.raises(Stop):
            RayExecutor(address, num_cpus=2)._init()
    for kwargs in calls:
        assert kwargs["_node_ip_address"] == "127.0.0.1"
        assert kwargs["include_dashboard"] is False


@pytest.mark.slow
def test_a_dead_ray_worker_fails_only_its_own_unit(ray_local, tmp_path):
    data = write_robotasks9(tmp_path / "data", tasks=("alpha", "beta", "gamma"))
    specs = check_policies(["eval_doubles:DyingDS"], {"DyingDS": {"task": "beta"}})
    comp = run_comparison(
        robotasks9_sources(data),
        specs,
        scenarios=["initial"],
        executor=RayExecutor(None, max_retries=0),
        out_dir=tmp_path / "o",
    )
    assert [f["unit"] for f in comp.failures] == ["beta/DyingDS/seed0"]
    assert {e.task for e in comp.episodes} == {"alpha", "gamma"}
