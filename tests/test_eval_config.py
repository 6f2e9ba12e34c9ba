"""The comparison's configuration and its three steps: every value is refused once, by the
configuration (or the object that carries it), for the library and the command line alike; the
plan fits nothing and writes nothing; the output folder is held from before it is checked until
the report is written."""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest
from eval_doubles import CountingDS, synthetic_demos

import se3ds_gym.evaluation.compare as compare
from se3ds_gym.evaluation import (
    BadValueError,
    CommandedPush,
    ComparisonConfig,
    EvaluationError,
    Filmstrip,
    OutputFolder,
    TaskSource,
    UnknownNameError,
    WrenchPush,
    check_policies,
    claim_output_folder,
    execute_plan,
    plan_comparison,
    run_comparison,
    run_config,
)
from se3ds_gym.evaluation._lock import LOCK_NAME
from se3ds_gym.evaluation.cli import main

COUNT = "eval_doubles:CountingDS"


@pytest.fixture(scope="module")
def sources():
    return [TaskSource("toy", synthetic_demos(n_demos=3, n_samples=40), None, "synthetic")]


@pytest.fixture(scope="module")
def folder(tmp_path_factory, sources):
    """A RoboTasks9-layout folder holding the same task (3 demos, 40 samples, in cm)."""
    path = tmp_path_factory.mktemp("rt9")
    arr = np.stack([np.concatenate([100 * d.pos, d.quat], axis=1) for d in sources[0].demos])
    np.save(path / "toy.npy", arr)
    return path


@pytest.fixture(scope="module")
def specs():
    return check_policies([COUNT])


def _files(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


# ------------------------------------------------------------------ one check per value
BAD_VALUES = [
    # (keyword of ComparisonConfig, value, option, command-line value, error's detail)
    ("seeds", [], "--seeds", ",", ": expected one or more integers >= 0, got none"),
    ("seeds", [0, -1], "--seeds", "0,-1", ": expected integers >= 0, got [-1]"),
    ("sim_demos", 0, "--sim-demos", "0", ": expected an integer >= 1, got 0"),
    ("threads", 0, "--threads", "0", " must be >= 1, got 0"),
    (
        "cost_sizes",
        [5],
        "--cost-sizes",
        "5",
        ": expected total sample counts >= 6 (2 samples for each of the 3 demos of the first "
        "task, 'toy'), got [5]",
    ),
]


@pytest.mark.parametrize(
    "key, value, option, arg, detail", BAD_VALUES, ids=[f"{b[0]}={b[3]}" for b in BAD_VALUES]
)
def test_a_bad_value_is_refused_by_the_config_and_named_as_the_caller_knows_it(
    key, value, option, arg, detail, sources, specs, folder, tmp_path, capsys
):
    with pytest.raises(BadValueError) as caught:
        ComparisonConfig(sources, specs, ["initial"], **{key: value})
    assert (caught.value.name, caught.value.detail) == (key, detail)
    assert str(caught.value) == key + detail
    # The command line gives the same check's message, naming the option.
    CountingDS.n_fits = 0
    out = tmp_path / "o"
    assert main(["--robotasks9", str(folder), "--policies", COUNT, "--out", str(out),
                 "--no-progress", option, arg]) == 2  # fmt: skip
    assert capsys.readouterr().err == f"se3ds-eval: error: {option}{detail}\n"
    assert CountingDS.n_fits == 0 and not list(out.iterdir())


def test_the_objects_the_config_holds_check_their_own_values(folder, capsys, tmp_path):
    for make, name, detail in (
        (lambda: WrenchPush(max_duration_s=0), "max_duration_s", "> 0 (s), got 0"),
        (lambda: WrenchPush(max_duration_s=float("inf")), "max_duration_s", "got inf"),
        (lambda: CommandedPush(-1.0), "duration_s", "> 0 (s), got -1.0"),
        (lambda: Filmstrip(frames=13), "Filmstrip.frames", "[1, 12], got 13"),
    ):
        with pytest.raises(BadValueError) as caught:
            make()
        assert caught.value.name == name and caught.value.detail.endswith(detail)
        assert isinstance(caught.value, ValueError)
    argv = ["--robotasks9", str(folder), "--policies", COUNT, "--no-progress"]
    for extra, message in (
        (["--push-duration", "inf"], "--push-duration: expected a finite number > 0 (s), got inf"),
        (["--push", "commanded", "--push-duration", "0"], "--push-duration: expected a finite"),
        (["--filmstrip", "13"], "--filmstrip: expected an integer in [1, 12], got 13"),
        (["--filmstrip", "-1"], "--filmstrip: expected an integer >= 0 (0: none), got -1"),
    ):
        assert main([*argv, "--out", str(tmp_path / "o"), *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"se3ds-eval: error: {message}") and err.count("\n") == 1, err


def test_settings_that_do_not_go_together(sources, specs):
    for kwargs, error, message in (
        ({"scenarios": ["sideways"]}, UnknownNameError, "unknown scenario"),
        ({"modes": ["real"]}, UnknownNameError, "unknown mode.*'real'"),
        ({"scenarios": ["heldout-demo"], "modes": ["sim"]}, EvaluationError, "offline only"),
        ({"modes": ["offline", "sim"]}, EvaluationError, "mode 'sim' needs --env"),
        ({"scenarios": ["new-goal"]}, EvaluationError, "runs in simulation only"),
    ):
        kwargs = {"scenarios": ["initial"], **kwargs}
        with pytest.raises(error, match=message):
            ComparisonConfig(sources, specs, **kwargs)  # no env: RoboTasks9-like
    with pytest.raises(EvaluationError, match="no task to evaluate"):
        ComparisonConfig([], specs, ["initial"])
    with pytest.raises(EvaluationError, match="same task name"):
        ComparisonConfig([*sources, *sources], specs, ["initial"])
    with pytest.raises(EvaluationError, match="give one, not both"):
        OutputFolder("x", resume=True, overwrite=True)
    with pytest.raises(EvaluationError, match="need the output folder"):
        run_comparison(sources, specs, scenarios=["initial"], resume=True)


def test_the_config_keeps_the_checked_values(sources, specs):
    config = ComparisonConfig(
        sources, specs, ["perturbed", "initial", "perturbed"], seeds=[2, 0], modes=["offline"]
    )
    assert config.scenarios == ("perturbed", "initial") and config.seeds == (2, 0)
    assert config.modes == ("offline",) and config.new_goal_tasks == ()
    assert isinstance(config.push, WrenchPush) and config.threads == 1


# ------------------------------------------------------------------ the plan
def test_the_plan_fits_nothing_writes_nothing_and_is_what_runs(sources, specs, tmp_path):
    out = tmp_path / "o"
    config = ComparisonConfig(
        sources, specs, ["initial", "perturbed"], seeds=[0, 1], cost_sizes=[6],
        output=OutputFolder(out),
    )  # fmt: skip
    CountingDS.n_fits = 0
    with claim_output_folder(config.output):
        before = _files(out)
        plan = plan_comparison(config)
        assert _files(out) == before == {LOCK_NAME: before[LOCK_NAME]}
    assert CountingDS.n_fits == 0 and not (out / "units").exists()
    assert [str(k) for k in plan.keys] == [
        "toy/CountingDS/seed0",
        "toy/CountingDS/seed1",
        "toy/CountingDS/seed0 (sweep fit, 6)",
    ]
    assert plan.settings.scenarios == ("initial", "perturbed") and plan.settings.threads == 1
    assert plan.manifest["config"] == plan.record
    comp = run_config(config)
    assert CountingDS.n_fits == 3
    assert comp.config == plan.record
    assert json.loads((out / "units" / "manifest.json").read_text())["config"] == plan.record


def test_a_resume_of_another_run_is_refused_by_the_plan_leaving_the_folder(
    sources, specs, tmp_path
):
    out = tmp_path / "o"
    run_config(ComparisonConfig(sources, specs, ["initial"], output=OutputFolder(out)))
    before = _files(out)
    other = ComparisonConfig(sources, specs, ["unmodeled"], output=OutputFolder(out, resume=True))
    with claim_output_folder(other.output):
        with pytest.raises(EvaluationError, match=r"other configuration.*differs in: scenarios"):
            plan_comparison(other)
    assert _files(out) == before


# ------------------------------------------------------------------ the lock
def _held(folder: Path) -> bool:
    """Whether a run holds ``folder``'s lock (tried on a file description of our own)."""
    try:
        fd = os.open(folder / LOCK_NAME, os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        assert exc.errno in (errno.EAGAIN, errno.EACCES)
        return True
    finally:
        os.close(fd)
    return False


def _watch_steps(monkeypatch, out: Path) -> list[tuple[str, bool]]:
    seen = []

    def watched(name, f):
        def step(*args, **kwargs):
            seen.append((name, _held(out)))
            return f(*args, **kwargs)

        return step

    for name in ("plan_comparison", "execute_plan", "assemble"):
        monkeypatch.setattr(compare, name, watched(name, getattr(compare, name)))
    import se3ds_gym.evaluation.report as report

    monkeypatch.setattr(report, "write_report", watched("write_report", report.write_report))
    return seen


def test_the_library_holds_the_folder_across_plan_execute_and_assemble(
    sources, specs, tmp_path, monkeypatch
):
    out = tmp_path / "o"
    seen = _watch_steps(monkeypatch, out)
    run_comparison(sources, specs, scenarios=["initial"], out_dir=out)
    assert seen == [("plan_comparison", True), ("execute_plan", True), ("assemble", True)]
    assert not _held(out) and not (out / LOCK_NAME).exists()


def test_the_command_line_holds_the_folder_until_the_report_is_written(
    folder, tmp_path, monkeypatch
):
    out = tmp_path / "o"
    seen = _watch_steps(monkeypatch, out)
    argv = ["--robotasks9", str(folder), "--policies", COUNT, "--scenarios", "initial"]
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    assert seen == [
        ("plan_comparison", True),
        ("execute_plan", True),
        ("assemble", True),
        ("write_report", True),
    ]
    assert not (out / LOCK_NAME).exists()


def test_the_steps_refuse_a_folder_that_is_not_claimed_for_the_run(sources, specs, tmp_path):
    out = tmp_path / "o"
    config = ComparisonConfig(sources, specs, ["initial"], output=OutputFolder(out))
    CountingDS.n_fits = 0
    with pytest.raises(EvaluationError, match="plan_comparison needs the output folder"):
        plan_comparison(config)
    with claim_output_folder(OutputFolder(out, overwrite=True)):  # checked for another run
        with pytest.raises(EvaluationError, match="claimed for this run"):
            plan_comparison(config)
    with claim_output_folder(config.output):
        plan = plan_comparison(config)
    with pytest.raises(EvaluationError, match="execute_plan needs the output folder"):
        execute_plan(plan)
    assert not list(out.iterdir()) and CountingDS.n_fits == 0
