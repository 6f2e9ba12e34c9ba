"""The comparison as independent units: the executors agree, runs resume, failures are reported.

The executors are compared on real policies (SE(3) LPV-DS and a tiny NODE): their results must
be the same bit for bit, whatever process ran a unit and in which order the units finished.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from eval_doubles import CountingDS, synthetic_demos, write_robotasks9

from se3ds_gym.evaluation import (
    EvaluationError,
    PolicySpec,
    PoolExecutor,
    RayExecutor,
    ScenarioConfig,
    SerialExecutor,
    TaskSource,
    Tolerances,
    UnitFailure,
    UnitKey,
    UnitStore,
    check_policies,
    load_comparison,
    plan_units,
    run_comparison,
    run_unit,
    write_report,
)
from se3ds_gym.evaluation.cli import main
from se3ds_gym.evaluation.progress import UnitProgress
from se3ds_gym.evaluation.units import EvalSettings, unit_seed

ROOT = Path(__file__).resolve().parents[1]
TINY_NODE = {"hidden_sizes": [16], "n_iter": 12, "window": 5, "batch_size": 8, "eval_every": 6}
TIMING = ("fit_time_s", "elapsed_s", "runs", "unit_time_s", "unit_cpu_s")


def _untimed(x):
    """``results.json`` without the wall-clock fields (the only ones that may differ)."""
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in TIMING}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def _results(folder: Path) -> dict:
    return _untimed(json.loads((folder / "results.json").read_text()))


def _trajectories(folder: Path) -> dict:
    with np.load(folder / "trajectories.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _assert_same_outputs(a: Path, b: Path, *, same_command: bool = True) -> None:
    ra, rb = _results(a), _results(b)
    if not same_command:  # runs into two folders: --out differs
        assert ra.pop("command") != rb.pop("command")
    assert ra == rb
    ta, tb = _trajectories(a), _trajectories(b)
    assert list(ta) == list(tb)
    for k in ta:
        assert ta[k].tobytes() == tb[k].tobytes(), k


# ------------------------------------------------------------------ executors agree
@pytest.fixture(scope="module")
def small_comparison():
    sources = [TaskSource("synth", synthetic_demos(n_demos=3, n_samples=40), None, "synthetic")]
    specs = check_policies(["se3-lpvds", "node"], {"node": TINY_NODE})
    return sources, specs


def _run_into(folder, small_comparison, executor):
    sources, specs = small_comparison
    comp = run_comparison(
        sources,
        specs,
        scenarios=["initial", "unmodeled", "perturbed"],
        seeds=[0, 1],
        executor=executor,
        out_dir=folder,
    )
    write_report(comp, folder, references=False)
    return comp


@pytest.mark.slow
def test_serial_pool_and_ray_give_identical_results(small_comparison, ray_local, tmp_path):
    serial = _run_into(tmp_path / "serial", small_comparison, SerialExecutor())
    _run_into(tmp_path / "pool", small_comparison, PoolExecutor(2))
    _run_into(tmp_path / "ray", small_comparison, RayExecutor(None))
    # 2 policies x 2 seeds, three scenarios x three demos each, every unit finished.
    assert not serial.failures and len(serial.fits) == 4 and len(serial.episodes) == 36
    _assert_same_outputs(tmp_path / "serial", tmp_path / "pool")
    _assert_same_outputs(tmp_path / "serial", tmp_path / "ray")
    # The two seeds are two different fits (the estimators' own seed is the unit's seed).
    node = [e for e in serial.episodes if e.policy == "node" and e.scenario == "initial"]
    by_seed = {s: [e.dtw for e in node if e.seed == s] for s in (0, 1)}
    assert by_seed[0] != by_seed[1]


def test_unit_seed_depends_on_seed_task_and_policy():
    base = unit_seed(0, "openbox", "node")
    assert base == unit_seed(0, "openbox", "node")
    assert len({base, unit_seed(1, "openbox", "node"), unit_seed(0, "pouring", "node"),
                unit_seed(0, "openbox", "se3-lpvds")}) == 4  # fmt: skip


def test_a_unit_runs_the_same_after_other_units_in_the_process(small_comparison, tmp_path):
    """Global generators drawn from by earlier units do not change a unit's result."""
    sources, specs = small_comparison
    lpv = [s for s in specs if s.name == "se3-lpvds"]
    kw = {"scenarios": ["unmodeled"], "seeds": [1]}
    alone = run_comparison(sources, lpv, **kw)
    np.random.seed(123)  # noqa: NPY002
    np.random.random(17)  # noqa: NPY002
    again = run_comparison(sources, lpv, **kw)
    for a, b in zip(alone.episodes, again.episodes, strict=True):
        assert a.trajectory.pos.tobytes() == b.trajectory.pos.tobytes()


# ------------------------------------------------------------------ store
def test_the_store_round_trips_a_unit_exactly(small_comparison, tmp_path):
    sources, _ = small_comparison
    spec = PolicySpec("lin", "eval_doubles:ExplodingDS")
    comp = run_comparison(sources, [spec], scenarios=["initial", "perturbed"], out_dir=tmp_path)
    assert any(e.diverged for e in comp.episodes)  # inf / NaN metrics survive the trip
    again = load_comparison(tmp_path)
    for a, b in zip(comp.episodes, again.episodes, strict=True):
        assert a.row().keys() == b.row().keys()
        for k, v in a.row().items():
            w = b.row()[k]
            assert (v == w) or (isinstance(v, float) and np.isnan(v) and np.isnan(w)), k
        assert a.trajectory.quat.tobytes() == b.trajectory.quat.tobytes()
    store = UnitStore(tmp_path)
    assert [p.name for p in store.folder.iterdir() if p.name.endswith(".tmp")] == []
    with np.load(store.folder / "synth__lin__seed0.npz", allow_pickle=False) as z:
        assert z["metrics"].shape == (len(comp.episodes), 6)
    assert store.keys() == [UnitKey("synth", "lin", 0)]
    assert [d.pos.tobytes() for d in again.demos["synth"]] == [
        d.pos.tobytes() for d in sources[0].demos
    ]


def test_resume_refuses_a_different_run(small_comparison, tmp_path):
    sources, _ = small_comparison
    spec = PolicySpec("lin", "eval_doubles:LinearPoseDS")
    run_comparison(sources, [spec], scenarios=["initial"], out_dir=tmp_path)
    with pytest.raises(EvaluationError, match=r"other configuration.*differs in: scenarios"):
        run_comparison(sources, [spec], scenarios=["unmodeled"], out_dir=tmp_path, resume=True)
    with pytest.raises(EvaluationError, match="no stored evaluation"):
        run_comparison(sources, [spec], scenarios=["initial"], out_dir=tmp_path / "new",
                       resume=True)  # fmt: skip


# ------------------------------------------------------------------ resume after a kill
def _cli_args(data: Path, out: Path) -> list[str]:
    return [
        "--robotasks9", str(data), "--policies", "se3-lpvds,eval_doubles:SlowFitDS",
        "--seeds", "0,1", "--scenarios", "initial,perturbed", "--out", str(out),
    ]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig, workers",
    [(signal.SIGINT, 1), (signal.SIGKILL, 1), (signal.SIGINT, 2)],
    ids=["ctrl-c", "crash", "ctrl-c-two-workers"],
)
def test_resume_after_a_killed_run_gives_the_uninterrupted_results(sig, workers, tmp_path):
    data = write_robotasks9(tmp_path / "data")
    out = tmp_path / "killed"
    units = out / "units"
    gate = tmp_path / "gate"
    gate.touch()  # SlowFitDS waits once a unit is stored, until the run is killed
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")]),
        "SE3DS_TEST_GATE": str(gate),
        "SE3DS_TEST_UNITS": str(units),
    }
    cmd = [sys.executable, "-m", "se3ds_gym.evaluation.cli", *_cli_args(data, out)]
    cmd += ["--workers", str(workers)]
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    deadline = time.monotonic() + 300
    waiting = Path(str(gate) + ".waiting")
    while not waiting.exists() and proc.poll() is None:
        assert time.monotonic() < deadline, "no unit finished in 300 s"
        time.sleep(0.02)
    # a SlowFitDS fit is waiting on the gate (not in a solver): interrupt the run there
    os.killpg(proc.pid, sig)  # Ctrl-C reaches the whole process group
    gate.unlink()  # a worker that finishes its unit after Ctrl-C need not wait
    _, err = proc.communicate(timeout=120)
    stored = {p.name: p.stat().st_mtime_ns for p in units.glob("*__seed*.json")}
    assert 0 < len(stored) < 12, "the run was not interrupted half-way"
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and b"--resume" in err
    else:
        assert proc.returncode == -signal.SIGKILL
    assert not (out / "results.json").exists()

    assert main([*_cli_args(data, out), "--resume", "--no-progress"]) == 0
    # The units stored before the kill were not run again.
    assert {p: (units / p).stat().st_mtime_ns for p in stored} == stored
    assert len(list(units.glob("*__seed*.json"))) == 12
    assert main([*_cli_args(data, tmp_path / "whole"), "--no-progress"]) == 0
    _assert_same_outputs(out, tmp_path / "whole", same_command=False)


# ------------------------------------------------------------------ Ctrl-C turned into an error
def _unit_of(policy: str, params: dict):
    demos = synthetic_demos(n_demos=2, n_samples=30)
    (spec,) = check_policies([f"eval_doubles:{policy}"], {policy: params})
    settings = EvalSettings(
        scenarios=("initial",), modes=("offline",), config=ScenarioConfig(), tolerances=Tolerances()
    )
    source = TaskSource("synth", demos, None, "synthetic")
    (unit,) = plan_units([source], [spec], seeds=[0], settings=settings)
    return unit, demos


@pytest.mark.parametrize("how", ["chained", "dropped"])
def test_a_ctrl_c_that_does_not_come_out_of_the_fit_as_one_still_stops_the_unit(how):
    # "chained": the fit raises a SystemError caused by the KeyboardInterrupt (a numba kernel
    # returning an array does that); "dropped": the fit goes on as if nothing happened.
    unit, demos = _unit_of("InterruptedFitDS", {"how": how})
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        run_unit(unit, demos)
    assert signal.getsignal(signal.SIGINT) is before


def test_a_genuine_fit_error_is_still_a_failed_unit():
    unit, demos = _unit_of("RaisingDS", {})
    out = run_unit(unit, demos)
    assert isinstance(out, UnitFailure)
    assert out.error == "ValueError: cannot fit the any demos (test double)"


class _DroppingExecutor(SerialExecutor):
    """Serial; after the first unit this process gets a Ctrl-C that the code it lands in drops,
    and the next unit comes back failed (as one whose worker died of the same Ctrl-C)."""

    def run(self, fn, jobs, *, on_change=None):
        for k, (i, out) in enumerate(super().run(fn, jobs, on_change=on_change)):
            if k == 1:
                try:
                    signal.raise_signal(signal.SIGINT)
                except KeyboardInterrupt:
                    pass
                out = RuntimeError("worker died")
            yield i, out


def test_a_ctrl_c_dropped_in_the_main_process_stores_nothing_more(tmp_path):
    sources = [TaskSource("synth", synthetic_demos(n_demos=2, n_samples=30), None, "synthetic")]
    specs = check_policies(["eval_doubles:LinearPoseDS"])
    with pytest.raises(KeyboardInterrupt):
        run_comparison(sources, specs, scenarios=["initial"], seeds=[0, 1, 2],
                       executor=_DroppingExecutor(), out_dir=tmp_path)  # fmt: skip
    stored = sorted(p.name for p in (tmp_path / "units").glob("*__seed*.json"))
    assert stored == ["synth__LinearPoseDS__seed0.json"]


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_a_ctrl_c_turned_into_an_error_stops_the_run_and_resume_completes(
    workers, tmp_path, monkeypatch, capsys
):
    data = write_robotasks9(tmp_path / "data", tasks=("alpha", "beta"))
    out = tmp_path / "o"
    argv = [
        "--robotasks9", str(data),
        "--policies", "eval_doubles:LinearPoseDS,eval_doubles:InterruptedFitDS",
        "--scenarios", "initial", "--out", str(out), "--no-progress",
    ]  # fmt: skip
    flag = tmp_path / "interrupt"
    flag.touch()  # the first InterruptedFitDS fit is interrupted (in a worker with --workers 2)
    monkeypatch.setenv("SE3DS_TEST_INTERRUPT", str(flag))
    assert main([*argv, "--workers", str(workers)]) == 130
    assert not flag.exists(), "no fit was interrupted"
    assert "--resume" in capsys.readouterr().err
    units = out / "units"
    assert not list(units.glob("*.error.json")), "the interrupt was recorded as a failed unit"
    assert len(list(units.glob("*__seed*.json"))) < 4
    assert not (out / "results.json").exists()

    assert main([*argv, "--resume"]) == 0
    assert not list(units.glob("*.error.json"))
    assert len(list(units.glob("*__seed*.json"))) == 4


@pytest.mark.parametrize("dropped", [False, True], ids=["raised", "dropped"])
def test_a_ctrl_c_while_the_report_is_written_stops_with_130(
    dropped, tmp_path, monkeypatch, capsys
):
    import se3ds_gym.evaluation.report as report

    data = write_robotasks9(tmp_path / "data", tasks=("alpha",))
    out = tmp_path / "o"
    argv = [
        "--robotasks9", str(data), "--policies", "eval_doubles:LinearPoseDS",
        "--scenarios", "initial", "--out", str(out), "--no-progress",
    ]  # fmt: skip
    write_report = report.write_report

    def interrupted(*args, **kwargs):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            if not dropped:
                raise
        return write_report(*args, **kwargs)

    monkeypatch.setattr(report, "write_report", interrupted)
    try:
        status = main(argv)
    except KeyboardInterrupt:  # not let through: it would stop the test session
        pytest.fail("the KeyboardInterrupt came out of se3ds-eval")
    assert status == 130
    assert "--resume" in capsys.readouterr().err
    monkeypatch.setattr(report, "write_report", write_report)
    assert main([*argv, "--resume"]) == 0
    assert (out / "report.md").is_file()


# ------------------------------------------------------------------ failures, report-only
@pytest.mark.slow
def test_a_failing_unit_is_reported_and_the_others_complete(tmp_path, capsys):
    data = write_robotasks9(tmp_path / "data")
    out = tmp_path / "o"
    argv = [
        "--robotasks9", str(data), "--tasks", "alpha,beta",
        "--policies", "eval_doubles:LinearPoseDS,eval_doubles:RaisingDS",
        "--param", "RaisingDS.task=beta", "--scenarios", "initial", "--out", str(out),
        "--workers", "2", "--no-progress",
    ]  # fmt: skip
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "1 unit(s) did not finish" in err
    assert "beta/RaisingDS/seed0: ValueError: cannot fit the beta demos (test double)" in err
    doc = json.loads((out / "results.json").read_text())
    assert [f["unit"] for f in doc["failed_units"]] == ["beta/RaisingDS/seed0"]
    assert "Traceback" in doc["failed_units"][0]["traceback"]
    done = {(e["task"], e["policy"]) for e in doc["episodes"]}
    assert done == {("alpha", "LinearPoseDS"), ("beta", "LinearPoseDS"), ("alpha", "RaisingDS")}
    assert "beta/RaisingDS/seed0" in (out / "report.md").read_text()
    assert (out / "units" / "beta__RaisingDS__seed0.error.json").is_file()


def test_report_only_redraws_the_stored_run_without_fitting(tmp_path, capsys):
    data = write_robotasks9(tmp_path / "data", tasks=("alpha",))
    out = tmp_path / "o"
    argv = ["--robotasks9", str(data), "--policies", "eval_doubles:CountingDS", "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    before = json.loads((out / "results.json").read_text())
    for p in ("results.json", "results.csv", "report.md", "trajectories.npz"):
        (out / p).unlink()
    n_fits = CountingDS.n_fits
    assert main(["--report-only", str(out)]) == 0
    assert CountingDS.n_fits == n_fits
    after = json.loads((out / "results.json").read_text())
    assert _untimed(after) == _untimed(before)  # fit times are the stored ones
    assert after["fits"] == before["fits"]
    for k in ("elapsed_s", "runs", "unit_time_s", "unit_cpu_s"):  # and so are the run times
        assert after[k] == before[k], k
    assert (out / "report.md").is_file() and any((out / "figures").glob("*.png"))
    capsys.readouterr()
    assert main(["--report-only", str(tmp_path / "nothing")]) == 2
    assert "no stored evaluation" in capsys.readouterr().err


# ------------------------------------------------------------------ progress
def test_progress_off_a_terminal_writes_few_lines():
    stream = io.StringIO()
    bar = UnitProgress(50, done=2, stream=stream, interval_s=3600)
    for i in range(48):
        bar.running([f"t/p/seed{i}"])
        bar.finished(f"t/p/seed{i}", failed=i == 3)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert lines == [
        "se3ds-eval: units 2/50 done; running t/p/seed0",
        "se3ds-eval: units 50/50 done, 1 failed",
    ]


# ------------------------------------------------------------------ choosing the executor
def test_make_executor_follows_workers_and_ray_address():
    from se3ds_gym.evaluation import make_executor

    assert isinstance(make_executor(1), SerialExecutor)
    pool = make_executor(3)
    assert isinstance(pool, PoolExecutor) and pool.workers == 3
    ray = make_executor(2, "local", threads_per_job=2)
    assert isinstance(ray, RayExecutor) and (ray.address, ray.num_cpus, ray.cpus_per_job) == (
        "local",
        4,
        2,
    )
    assert make_executor(1, "auto").num_cpus is None
    with pytest.raises(EvaluationError, match="--workers must be an integer >= 1, got 0"):
        make_executor(0)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--workers", "0"], "--workers must be an integer >= 1, got 0"),
        (["--threads", "0"], "--threads must be >= 1, got 0"),
        (["--resume"], "no stored evaluation in"),
    ],
)
def test_bad_execution_options_fail_before_any_fit(extra, message, tmp_path, capsys):
    data = write_robotasks9(tmp_path / "data", tasks=("alpha",))
    n_fits = CountingDS.n_fits
    argv = ["--robotasks9", str(data), "--policies", "eval_doubles:CountingDS"]
    assert main([*argv, "--out", str(tmp_path / "o"), *extra]) == 2
    assert message in capsys.readouterr().err
    assert CountingDS.n_fits == n_fits
