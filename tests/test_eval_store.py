"""The results folder of ``se3ds-eval``: nothing in it is lost or mixed up.

A new run refuses a folder that holds a run or files it did not write; ``--overwrite`` replaces
only what se3ds-eval wrote; a lock keeps a second run out; every stored unit is verified before
it is used; the report files are written atomically; the report keeps the run times. Faults
(a full disk, a read-only folder) are injected at the file writes, not timed.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import math
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from eval_doubles import CountingDS, write_robotasks9

from se3ds_gym.evaluation import (
    EvaluationError,
    TaskSource,
    UnitKey,
    check_policies,
    load_comparison,
    run_comparison,
    task_scores,
)
from se3ds_gym.evaluation.cli import main

ROOT = Path(__file__).resolve().parents[1]
LIN = "eval_doubles:LinearPoseDS"
LOCK = ".se3ds-eval.lock"
UNIT = "alpha__LinearPoseDS__seed0"


def _argv(data: Path, out: Path, *extra: str) -> list[str]:
    return [
        "--robotasks9", str(data), "--policies", LIN, "--scenarios", "initial,perturbed",
        "--out", str(out), "--no-progress", *extra,
    ]  # fmt: skip


def _snapshot(folder: Path) -> dict[str, tuple]:
    """Every entry under ``folder`` (links not followed): its type, content hash and mtime."""
    out = {}
    for p in sorted(folder.rglob("*")):
        st = p.lstat()
        if p.is_symlink():
            out[str(p.relative_to(folder))] = ("link", os.readlink(p))
        elif p.is_file():
            digest = hashlib.sha256(p.read_bytes()).hexdigest()
            out[str(p.relative_to(folder))] = ("file", digest, st.st_mtime_ns)
        else:
            out[str(p.relative_to(folder))] = ("dir",)
    return out


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_robotasks9(tmp_path_factory.mktemp("data"), tasks=("alpha", "beta"))


@pytest.fixture(scope="module")
def stored(data, tmp_path_factory):
    """A finished run of two units (LinearPoseDS on alpha and beta), report included."""
    out = tmp_path_factory.mktemp("stored") / "run"
    assert main(_argv(data, out)) == 0
    return out


@pytest.fixture
def run(stored, tmp_path):
    """A copy of the stored run to tamper with."""
    out = tmp_path / "run"
    shutil.copytree(stored, out, symlinks=True)
    return out


# ------------------------------------------------------------------ refusal, --overwrite
def test_a_new_run_into_a_finished_run_exits_2_and_changes_nothing(data, run, capsys):
    before = _snapshot(run)
    assert main(_argv(data, run)) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and "--overwrite" in err
    assert _snapshot(run) == before


def test_a_new_run_refuses_files_it_did_not_write(data, tmp_path, capsys):
    out = tmp_path / "o"
    (out / "units").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    (out / "units" / "experiment_plan.json").write_text("{}")
    before = _snapshot(out)
    assert main(_argv(data, out)) == 2
    err = capsys.readouterr().err
    assert "did not write" in err and "notes.txt" in err and "units" in err
    assert _snapshot(out) == before
    # --overwrite writes beside them and deletes neither.
    assert main(_argv(data, out, "--overwrite")) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "units" / "experiment_plan.json").read_text() == "{}"


def test_a_symlinked_units_folder_is_never_followed(data, tmp_path, capsys):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "calibration.json").write_text('{"k": 1}')
    np.savez(elsewhere / "weights.npz", w=np.ones(3))
    out = tmp_path / "o"
    out.mkdir()
    (out / "units").symlink_to(elsewhere, target_is_directory=True)
    mine = _snapshot(elsewhere)
    for extra in ([], ["--overwrite"], ["--resume"]):
        assert main(_argv(data, out, *extra)) == 2
        err = capsys.readouterr().err
        assert "units" in err, err
        assert _snapshot(elsewhere) == mine
    assert main(["--report-only", str(out)]) == 2
    assert _snapshot(elsewhere) == mine


def test_an_out_folder_that_is_a_link_is_used(data, tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real, target_is_directory=True)
    assert main(_argv(data, tmp_path / "link")) == 0
    assert (real / "units" / f"{UNIT}.json").is_file()
    assert main(["--report-only", str(tmp_path / "link")]) == 0


def test_overwrite_deletes_nothing_through_a_link_even_if_recorded(data, run, tmp_path, capsys):
    """A forged record of a file behind a link in the folder: the file is not deleted."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "photo.png").write_bytes(b"precious")
    (run / "album").symlink_to(elsewhere, target_is_directory=True)
    doc = _manifest(run)
    doc["files"]["album/photo.png"] = [hashlib.sha256(b"precious").hexdigest()]
    _write_manifest(run, doc)
    assert main(_argv(data, run, "--overwrite")) == 0
    assert (elsewhere / "photo.png").read_bytes() == b"precious"
    assert (run / "album").is_symlink()


def test_units_being_a_file_is_a_clear_error(data, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "units").write_text("not a folder")
    for extra in ([], ["--overwrite"], ["--resume"]):
        assert main(_argv(data, out, *extra)) == 2
        assert "units" in capsys.readouterr().err
    assert (out / "units").read_text() == "not a folder"


def test_overwrite_replaces_what_the_tool_wrote_and_keeps_the_rest(data, run, tmp_path, capsys):
    (run / "units" / "experiment_plan.json").write_text("{}")
    (run / "figures" / "my_plot.txt").write_text("mine")
    argv = [*_argv(data, run, "--overwrite"), "--scenarios", "unmodeled"]
    # a user's file where the new run writes: refused, nothing changed
    (run / "figures" / "my_plot.txt").rename(run / "figures" / "mine.png")
    before = _snapshot(run)
    assert main(argv) == 2
    assert "figures/mine.png" in capsys.readouterr().err
    assert _snapshot(run) == before
    (run / "figures" / "mine.png").rename(run / "figures" / "my_plot.txt")
    assert main(argv) == 0
    assert (run / "units" / "experiment_plan.json").read_text() == "{}"
    assert (run / "figures" / "my_plot.txt").read_text() == "mine"
    solo = tmp_path / "solo"
    assert main([*_argv(data, solo), "--scenarios", "unmodeled"]) == 0
    assert (run / "results.csv").read_bytes() == (solo / "results.csv").read_bytes()
    # the first run's files that the second did not write again are gone
    left = sorted(p.name for p in (run / "units").iterdir())
    assert left == sorted([*(p.name for p in (solo / "units").iterdir()), "experiment_plan.json"])
    figures = sorted(p.name for p in (run / "figures").iterdir())
    assert figures == sorted([*(p.name for p in (solo / "figures").iterdir()), "my_plot.txt"])


def test_a_report_file_the_tool_did_not_write_is_not_replaced(run, capsys):
    (run / "report.md").write_text("my own notes")
    assert main(["--report-only", str(run)]) == 2
    assert "report.md" in capsys.readouterr().err
    assert (run / "report.md").read_text() == "my own notes"


def test_resume_and_overwrite_exclude_each_other(data, run, capsys):
    assert main(_argv(data, run, "--resume", "--overwrite")) == 2
    assert "--overwrite" in capsys.readouterr().err


# ------------------------------------------------------------------ the lock
def test_a_second_run_into_a_folder_in_use_exits_2_at_once(data, tmp_path, capsys):
    out = tmp_path / "busy"
    gate = tmp_path / "gate"
    gate.touch()  # SlowFitDS waits on it once a unit is stored
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")]),
        "SE3DS_TEST_GATE": str(gate),
        "SE3DS_TEST_UNITS": str(out / "units"),
    }
    policies = "eval_doubles:SlowFitDS"
    first = [*_argv(data, out), "--policies", policies, "--seeds", "0,1"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "se3ds_gym.evaluation.cli", *first],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        waiting = Path(f"{gate}.waiting")
        deadline = time.monotonic() + 300
        while not waiting.exists() and proc.poll() is None:
            assert time.monotonic() < deadline, "no unit finished in 300 s"
            time.sleep(0.02)
        assert proc.poll() is None, proc.communicate()
        before = _snapshot(out)
        CountingDS.n_fits = 0
        for extra in ([], ["--resume"], ["--overwrite"]):
            argv = [*_argv(data, out, *extra), "--policies", "eval_doubles:CountingDS"]
            assert main(argv) == 2
            err = capsys.readouterr().err
            assert "in use" in err and f"pid {proc.pid}" in err, err
        assert main(["--report-only", str(out)]) == 2
        assert "in use" in capsys.readouterr().err
        assert CountingDS.n_fits == 0
        assert _snapshot(out) == before
    finally:
        gate.unlink()
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    assert not (out / LOCK).exists()
    solo = tmp_path / "solo"
    env.pop("SE3DS_TEST_GATE")
    solo_argv = [str(solo) if a == str(out) else a for a in first]
    subprocess.run(
        [sys.executable, "-m", "se3ds_gym.evaluation.cli", *solo_argv],
        env=env, check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    assert (out / "results.csv").read_bytes() == (solo / "results.csv").read_bytes()


def test_a_run_refused_by_the_lock_loads_nothing_heavy(tmp_path):
    """Refused before it imports the comparison, scipy, matplotlib, numba or torch: at once
    (``benchmarks/bench_eval_store.py`` measures how long that takes)."""
    from se3ds_gym.evaluation._lock import hold_output_folder

    code = (
        "import sys\n"
        "from se3ds_gym.evaluation.cli import main\n"
        f"status = main(['--robotasks9', 'nowhere', '--out', {str(tmp_path / 'busy')!r}])\n"
        "heavy = ('scipy.signal', 'matplotlib', 'numba', 'torch', 'se3ds_gym.evaluation.compare')\n"
        "print(status, [m for m in heavy if m in sys.modules])\n"
    )
    with hold_output_folder(tmp_path / "busy"):
        r = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            timeout=120,
        )
    assert r.stdout.split("\n")[0] == "2 []", (r.stdout, r.stderr)
    assert "in use" in r.stderr and f"pid {os.getpid()}" in r.stderr


def test_a_stale_lock_of_a_dead_process_is_taken_over(data, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / LOCK).write_text(json.dumps({"pid": 999999999, "host": "gone"}))
    assert main(_argv(data, out)) == 0
    assert not (out / LOCK).exists()


def test_the_lock_is_released_on_every_exit(data, run, tmp_path, monkeypatch):
    import se3ds_gym.evaluation.report as report

    assert main(_argv(data, run)) == 2  # refused
    assert not (run / LOCK).exists()
    assert main(_argv(data, run, "--resume", "--seeds", "5")) == 2  # another run
    assert not (run / LOCK).exists()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_report", interrupted)
    assert main(_argv(data, run, "--resume")) == 130
    assert not (run / LOCK).exists()


# ------------------------------------------------------------------ verification
def _manifest(out: Path) -> dict:
    return json.loads((out / "units" / "manifest.json").read_text())


def _write_manifest(out: Path, doc: dict) -> None:
    (out / "units" / "manifest.json").write_text(json.dumps(doc, indent=1))


def _rehash(out: Path) -> None:
    """Record the files' current content in the manifest, as a forger would (defeats the hash
    check, so that the checks behind it are tested)."""
    doc = _manifest(out)
    for rel in doc.get("files", {}):
        p = out / rel
        if p.is_file():
            doc["files"][rel] = [hashlib.sha256(p.read_bytes()).hexdigest()]
    _write_manifest(out, doc)


def _npz(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _unit_json(out: Path, unit: str = UNIT) -> dict:
    return json.loads((out / "units" / f"{unit}.json").read_text())


def _other_run(data: Path, tmp: Path, *extra: str) -> Path:
    other = tmp / "other"
    assert main(_argv(data, other, *extra)) == 0
    return other


def _copy_unit(src: Path, dst: Path) -> None:
    for suffix in (".json", ".npz"):
        shutil.copy(src / "units" / f"{UNIT}{suffix}", dst / "units" / f"{UNIT}{suffix}")


def _rows(out: Path, unit: str, f) -> None:
    doc = _unit_json(out, unit)
    for row in doc["episodes"]:
        f(row)
    (out / "units" / f"{unit}.json").write_text(json.dumps(doc))


def _metrics(out: Path, f) -> None:
    arrays = _npz(out / "units" / f"{UNIT}.npz")
    arrays["metrics"] = f(arrays["metrics"])
    np.savez(out / "units" / f"{UNIT}.npz", **arrays)


def _npy_member(name: str, header: dict, payload: bytes) -> tuple[str, bytes]:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    return f"{name}.npy", buf.getvalue() + payload


def _replace_member(path: Path, member: str, data: bytes, *, compress: bool = False) -> None:
    with zipfile.ZipFile(path) as z:
        items = {i.filename: z.read(i) for i in z.infolist()}
    items[member] = data
    with zipfile.ZipFile(path, "w") as z:
        for name, blob in items.items():
            z.writestr(name, blob, compress_type=zipfile.ZIP_DEFLATED if compress else None)


def _tamper_other_offsets(out, data, tmp):
    _copy_unit(_other_run(data, tmp, "--pos-offset", "0.3"), out)
    _rehash(out)


def _tamper_other_demos(out, data, tmp):
    other = write_robotasks9(tmp / "other-data", tasks=("alpha", "beta"), seed=7)
    _copy_unit(_other_run(other, tmp), out)
    _rehash(out)


def _tamper_symlinks(out, data, tmp):
    outside = tmp / "outside"
    outside.mkdir()
    for suffix in (".json", ".npz"):
        p = out / "units" / f"{UNIT}{suffix}"
        shutil.copy(p, outside / p.name)
        p.unlink()
        p.symlink_to(outside / p.name)


def _tamper_rows(out, data, tmp):
    def f(row):
        row["policy"], row["scenario"] = "node", "unmodeled"

    _rows(out, UNIT, f)
    _rehash(out)


def _tamper_scenario_only(out, data, tmp):
    # every row claims to be 'initial': a scenario of the run, but not the unit's episodes
    _rows(out, UNIT, lambda row: row.update(scenario="initial"))
    _rehash(out)


def _tamper_minus_inf(out, data, tmp):
    _metrics(out, lambda m: np.full_like(m, -np.inf))
    _rehash(out)


def _tamper_truncated_json(out, data, tmp):
    p = out / "units" / f"{UNIT}.json"
    p.write_bytes(p.read_bytes()[:100])
    _rehash(out)


def _tamper_changed_json(out, data, tmp):
    p = out / "units" / f"{UNIT}.json"
    p.write_bytes(p.read_bytes().replace(b'"n_params": 9', b'"n_params": 8'))


def _tamper_object_array(out, data, tmp):
    arrays = _npz(out / "units" / f"{UNIT}.npz")
    arrays["metrics"] = np.array([object()] * 3, dtype=object)
    np.savez(out / "units" / f"{UNIT}.npz", **arrays)
    _rehash(out)


def _tamper_huge_shape(out, data, tmp):
    header = {"descr": "<f8", "fortran_order": False, "shape": (100_000_000_000, 6)}
    _replace_member(out / "units" / f"{UNIT}.npz", *_npy_member("metrics", header, b"\0" * 8 * 36))
    _rehash(out)


def _tamper_short_metrics(out, data, tmp):
    _metrics(out, lambda m: m[:, :3])
    _rehash(out)


def _tamper_deep_json(out, data, tmp):
    (out / "units" / f"{UNIT}.json").write_text("[" * 200_000 + "]" * 200_000)
    _rehash(out)


def _tamper_zip_bomb(out, data, tmp):
    # 2.9 MB of deflated zeros that would expand to 2.9 GB; here 40 MB (0.04 MB on disk)
    n = 40_000_000 // 48
    header = {"descr": "<f8", "fortran_order": False, "shape": (n, 6)}
    member = _npy_member("metrics", header, bytes(n * 48))
    _replace_member(out / "units" / f"{UNIT}.npz", *member, compress=True)
    _rehash(out)


def _tamper_other_unit(out, data, tmp):
    for suffix in (".json", ".npz"):
        shutil.copy(
            out / "units" / f"beta__LinearPoseDS__seed0{suffix}",
            out / "units" / f"{UNIT}{suffix}",
        )
    _rehash(out)


UNIT_TAMPERS = {
    "other-offsets": (_tamper_other_offsets, "another run|configuration"),
    "other-demos": (_tamper_other_demos, "demonstrations|another run"),
    "symlink": (_tamper_symlinks, "symbolic link|not a regular file"),
    "rows-rewritten": (_tamper_rows, "policy"),
    "scenario-rewritten": (_tamper_scenario_only, "episode"),
    "minus-inf": (_tamper_minus_inf, "dtw"),
    "truncated-json": (_tamper_truncated_json, "JSON"),
    "changed-json": (_tamper_changed_json, "SHA-256"),
    "object-array": (_tamper_object_array, "dtype"),
    "huge-shape": (_tamper_huge_shape, "declares shape"),
    "short-metrics": (_tamper_short_metrics, "metrics"),
    "deep-json": (_tamper_deep_json, "JSON"),
    "zip-bomb": (_tamper_zip_bomb, "compressed"),
    "other-unit": (_tamper_other_unit, "holds unit"),
}


def _sources(data: Path):
    from se3ds_gym.evaluation import robotasks9_sources

    return robotasks9_sources(data, ["alpha", "beta"])


def _rows_and_trajectories(comp):
    return [
        (repr(e.row()), e.trajectory.pos.tobytes(), e.trajectory.quat.tobytes())
        for e in comp.episodes
    ]


@pytest.mark.parametrize("name", list(UNIT_TAMPERS))
def test_a_tampered_unit_is_not_used_and_resume_reruns_it(name, data, stored, run, tmp_path):
    tamper, reason = UNIT_TAMPERS[name]
    tamper(run, data, tmp_path)
    comp = load_comparison(run)  # no exception, whatever the damage
    (failure,) = comp.failures
    assert failure["unit"] == "alpha/LinearPoseDS/seed0"
    assert "not used" in failure["error"]
    assert __import__("re").search(reason, failure["error"]), failure["error"]
    assert {e.task for e in comp.episodes} == {"beta"}

    messages = []
    again = run_comparison(
        _sources(data),
        check_policies([LIN]),
        scenarios=["initial", "perturbed"],
        out_dir=run,
        resume=True,
        log=messages.append,
    )
    assert not again.failures
    assert any("alpha/LinearPoseDS/seed0" in m and "again" in m for m in messages), messages
    assert _rows_and_trajectories(again) == _rows_and_trajectories(load_comparison(stored))


def test_report_only_names_a_tampered_unit_and_exits_1(run, capsys):
    _tamper_rows(run, None, None)
    assert main(["--report-only", str(run)]) == 1
    err = capsys.readouterr().err
    assert "alpha/LinearPoseDS/seed0" in err and "--resume" in err
    doc = json.loads((run / "results.json").read_text())
    assert {e["task"] for e in doc["episodes"]} == {"beta"}
    assert [f["unit"] for f in doc["failed_units"]] == ["alpha/LinearPoseDS/seed0"]


def test_resume_says_it_reruns_a_corrupt_unit(data, run, capsys):
    _tamper_truncated_json(run, data, None)
    assert main(_argv(data, run, "--resume")) == 0
    err = capsys.readouterr().err
    assert "alpha/LinearPoseDS/seed0" in err and "running it again" in err


def _edit_manifest(f):
    def tamper(out):
        doc = _manifest(out)
        f(doc)
        _write_manifest(out, doc)

    return tamper


def _nan_demos(out):
    arrays = _npz(out / "units" / "demos.npz")
    arrays["task0/demo1/pos"][5] = np.nan
    np.savez(out / "units" / "demos.npz", **arrays)
    _rehash(out)


def _changed_demos(out):
    arrays = _npz(out / "units" / "demos.npz")
    arrays["task0/demo1/pos"][5] += 1e-9
    np.savez(out / "units" / "demos.npz", **arrays)


def _extra_demo(doc):
    doc["demos"][0]["demos"].append(dict(doc["demos"][0]["demos"][0]))


MANIFEST_TAMPERS = {
    "duplicated-unit": (_edit_manifest(lambda d: d["units"].append(d["units"][0])), "twice"),
    "edited-config": (
        _edit_manifest(lambda d: d["config"]["scenario_config"].update(pos_offset_fraction=0.5)),
        "configuration",
    ),
    "wrong-demos-sha256": (
        _edit_manifest(lambda d: d.update(demos_sha256="0" * 64)),
        "demos",
    ),
    "extra-demo": (_edit_manifest(_extra_demo), "demo"),
    "nan-in-demos": (_nan_demos, "demos.npz"),
    "changed-demos": (_changed_demos, "demos.npz"),
    "truncated-manifest": (
        lambda out: (out / "units" / "manifest.json").write_text('{"format": "se3ds-eval-u'),
        "manifest.json",
    ),
    "deep-manifest": (
        lambda out: (out / "units" / "manifest.json").write_text("[" * 200_000 + "]" * 200_000),
        "manifest.json",
    ),
}


@pytest.mark.parametrize("name", list(MANIFEST_TAMPERS))
def test_a_tampered_manifest_or_demos_file_is_a_clear_error(name, run, capsys):
    tamper, reason = MANIFEST_TAMPERS[name]
    tamper(run)
    with pytest.raises(EvaluationError, match=reason):
        load_comparison(run)
    assert main(["--report-only", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("se3ds-eval: error: ") and "Traceback" not in err


def test_resume_with_another_thread_count_or_package_version_is_refused(
    data, run, monkeypatch, capsys
):
    assert main(_argv(data, run, "--resume", "--threads", "2")) == 2
    assert "threads" in capsys.readouterr().err
    import se3ds_gym

    monkeypatch.setattr(se3ds_gym, "__version__", "99.0")
    assert main(_argv(data, run, "--resume")) == 2
    assert "99.0" in capsys.readouterr().err
    doc = _manifest(run)
    assert doc["config"]["threads"] == 1 and doc["package_version"] != "99.0"


def test_non_finite_metrics_are_shown_as_such_and_count_as_diverged():
    from test_eval_harness import _ep

    from se3ds_gym.evaluation.report import _f

    assert (_f(-math.inf), _f(math.inf), _f(math.nan)) == ("-inf", "inf", "n/a")
    eps = [_ep("a", "initial", 1.0, 0.1), _ep("a", "initial", math.inf, 0.1, demo=1)]
    (s,) = task_scores(eps)
    assert s.n_diverged == 1 and math.isinf(s.dtw)


# ------------------------------------------------------------------ atomic reports, faults
class _FullDisk:
    """``open`` for writing files whose name contains ``name``: the write fails with ENOSPC
    after ``limit`` bytes, as on a full disk (other files are opened as usual)."""

    def __init__(self, real, name: str, limit: int = 1000, err=errno.ENOSPC):
        self.real, self.name, self.limit, self.err = real, name, limit, err

    def __call__(self, file, mode="r", *args, **kwargs):
        f = self.real(file, mode, *args, **kwargs)
        if isinstance(file, (str, os.PathLike)) and self.name in os.fspath(file):
            if any(c in mode for c in "wxa+"):
                return _Failing(f, self.limit, self.err)
        return f


class _Failing:
    def __init__(self, f, limit, err):
        self._f, self._left, self._err = f, limit, err

    def write(self, b):
        if len(b) > self._left:
            self._f.write(b[: self._left])
            self._left = 0
            self._f.flush()
            raise OSError(self._err, os.strerror(self._err))
        self._left -= len(b)
        return self._f.write(b)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


def _full_disk(monkeypatch, name, err=errno.ENOSPC):
    import builtins

    fake = _FullDisk(builtins.open, name, err=err)
    monkeypatch.setattr(builtins, "open", fake)
    monkeypatch.setattr(io, "open", fake)


def test_a_full_disk_while_the_report_is_written_exits_2_and_truncates_nothing(
    data, run, monkeypatch, capsys
):
    before = (run / "trajectories.npz").read_bytes()
    _full_disk(monkeypatch, "trajectories.npz")
    assert main(["--report-only", str(run)]) == 2
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert "No space left on device" in err and "trajectories.npz" in err
    assert (run / "trajectories.npz").read_bytes() == before  # the old file, whole
    assert not [p for p in run.rglob("*.tmp")]
    assert main(["--report-only", str(run)]) == 0


def test_a_full_disk_while_a_unit_is_stored_exits_2(data, tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    _full_disk(monkeypatch, "beta__LinearPoseDS__seed0.npz")
    assert main(_argv(data, out)) == 2
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert "No space left on device" in err and "--resume" in err
    assert not [p for p in out.rglob("*.tmp")]
    assert main(_argv(data, out, "--resume")) == 0


def test_report_only_on_a_read_only_folder_exits_2(run, monkeypatch, capsys):
    if os.geteuid() != 0:
        os.chmod(run, 0o555)
    else:  # root writes anywhere: inject the error at the file system calls
        real_open = os.open

        def ro_open(path, flags, *args, **kwargs):
            if str(run) in os.fspath(path) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
                raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fspath(path))
            return real_open(path, flags, *args, **kwargs)

        monkeypatch.setattr(os, "open", ro_open)
        _full_disk(monkeypatch, str(run), err=errno.EROFS)
    try:
        assert main(["--report-only", str(run)]) == 2
    finally:
        os.chmod(run, 0o755)
    err = capsys.readouterr().err
    assert err.startswith("se3ds-eval: error: ") and "cannot be written" in err


# ------------------------------------------------------------------ run times
def test_the_report_keeps_every_run_time_and_the_units_compute_time(data, run, capsys):
    assert main(_argv(data, run, "--resume")) == 0  # a resume that has nothing to run
    doc = json.loads((run / "results.json").read_text())
    runs = doc["runs"]
    assert [r["resume"] for r in runs] == [False, True]
    assert [r["units_run"] for r in runs] == [2, 0]
    assert all(r["wall_s"] > 0 for r in runs)
    units = [_unit_json(run, u) for u in (UNIT, "beta__LinearPoseDS__seed0")]
    assert doc["unit_time_s"] == pytest.approx(sum(u["elapsed_s"] for u in units))
    report = (run / "report.md").read_text()
    assert "first run" in report and "resume 1" in report and "compute time" in report
    lines = [ln for ln in report.splitlines() if "compute time" in ln or "first run" in ln]
    assert main(["--report-only", str(run)]) == 0
    again = (run / "report.md").read_text()
    assert [ln for ln in again.splitlines() if "compute time" in ln or "first run" in ln] == lines
    assert json.loads((run / "results.json").read_text())["runs"] == runs


def test_the_store_records_the_unit_key_and_its_hashes(run):
    doc = _manifest(run)
    assert UnitKey.from_json(doc["units"][0]) == UnitKey("alpha", "LinearPoseDS", 0)
    for suffix in (".json", ".npz"):
        rel = f"units/{UNIT}{suffix}"
        digest = hashlib.sha256((run / rel).read_bytes()).hexdigest()
        assert doc["files"][rel] == [digest]
    with zipfile.ZipFile(run / "units" / f"{UNIT}.npz") as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_STORED}


def test_a_library_run_into_a_folder_with_a_run_is_refused(data, run):
    sources = [TaskSource(s.name, s.demos, None, s.origin) for s in _sources(data)]
    with pytest.raises(EvaluationError, match="already holds a run"):
        run_comparison(sources, check_policies([LIN]), scenarios=["initial"], out_dir=run)
    comp = run_comparison(
        sources, check_policies([LIN]), scenarios=["initial"], out_dir=run, overwrite=True
    )
    assert not comp.failures and len(comp.episodes) == 6
