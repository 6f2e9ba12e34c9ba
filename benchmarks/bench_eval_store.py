"""Cost of verifying a stored run, and how fast a run into a folder in use is refused.

1. Verification. ``se3ds-eval --report-only`` on a copy of a stored run (every stored unit
   and the demos verified, the report's files checked and recorded in the manifest) against
   the reference: the same report written from the same files read without any check
   (``json.loads`` and ``np.load``, as the store read them before it verified anything) with
   plain atomic writes. The two alternate in this process; prints the median of each and the
   ratio. Drawing the figures dominates both and varies by seconds on a loaded machine, so
   the verification's own work is also timed apart, many times over: the checked read of the
   run (folder check, manifest, demos, every unit) against the unchecked one, and the report's
   files written through the store's recording writer against plain atomic writes; their
   extra time, as a share of the reference ``--report-only``, is the cost. Target: at most 5 %.
2. Refusal. A fresh ``se3ds-eval`` process into a folder whose lock this process holds: its
   wall time from start to exit status 2 (Python start-up and imports included), and that of
   a process that only imports the command line, for comparison. Target: 1 s.

    python benchmarks/bench_eval_store.py --run results/main [--repeat 5]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

TARGET_RATIO = 1.05
TARGET_REFUSAL_S = 1.0


def unverified_comparison(folder: Path):
    """The stored comparison read without a single check (the reference)."""
    from se3ds_gym.demonstration import Demonstration
    from se3ds_gym.evaluation.results import EPISODE_METRICS, EpisodeResult, FitResult, Trajectory
    from se3ds_gym.evaluation.unit_store import assemble_comparison
    from se3ds_gym.evaluation.units import UnitKey, UnitResult

    units = folder / "units"
    manifest = json.loads((units / "manifest.json").read_text())
    demos = {}
    with np.load(units / "demos.npz", allow_pickle=False) as z:
        for k, task in enumerate(manifest["demos"]):
            demos[task["task"]] = [
                Demonstration(
                    t=z[f"task{k}/demo{i}/t"],
                    pos=z[f"task{k}/demo{i}/pos"],
                    quat=z[f"task{k}/demo{i}/quat"],
                    pos_unit=m["pos_unit"],
                    frame=m["frame"],
                    name=m["name"],
                    success=m["success"],
                    corrections=tuple(m["corrections"]),
                )
                for i, m in enumerate(task["demos"])
            ]
    results = []
    for d in manifest["units"]:
        key = UnitKey.from_json(d)
        doc = json.loads((units / f"{key.id}.json").read_text())
        episodes = []
        with np.load(units / f"{key.id}.npz", allow_pickle=False) as z:
            metrics = z["metrics"]
            for j, row in enumerate(doc["episodes"]):
                p = f"e{j}/"
                episodes.append(
                    EpisodeResult(
                        **row,
                        **{m: float(v) for m, v in zip(EPISODE_METRICS, metrics[j], strict=True)},
                        trajectory=Trajectory(z[p + "t"], z[p + "pos"], z[p + "quat"]),
                        gamma=z[p + "gamma"] if p + "gamma" in z.files else None,
                    )
                )
        results.append(
            UnitResult(key, FitResult(**doc["fit"]), episodes, doc["elapsed_s"], doc["cpu_s"])
        )
    comp = assemble_comparison(
        results, demos=demos, config=manifest["config"], failures=[], runs=manifest["runs"]
    )
    return comp, manifest["command"]


def reference(folder: Path) -> float:
    from se3ds_gym.evaluation.report import format_summary_table, write_report

    t0 = time.perf_counter()
    comp, command = unverified_comparison(folder)
    write_report(comp, folder, command=command)
    format_summary_table(comp.summary())
    return time.perf_counter() - t0


def candidate(folder: Path) -> float:
    from se3ds_gym.evaluation.cli import main

    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        status = main(["--report-only", str(folder)])
    elapsed = time.perf_counter() - t0
    assert status == 0, f"--report-only exited with {status}"
    return elapsed


def verified_read(folder: Path) -> float:
    from se3ds_gym.evaluation.unit_store import UnitStore, load_comparison

    t0 = time.perf_counter()
    UnitStore(folder).check_folder(resume=True)
    comp = load_comparison(folder)
    assert not comp.failures, comp.failures
    return time.perf_counter() - t0


def unchecked_read(folder: Path) -> float:
    t0 = time.perf_counter()
    unverified_comparison(folder)
    return time.perf_counter() - t0


def report_files(folder: Path) -> dict[Path, bytes]:
    names = ["results.csv", "results.json", "report.md", "trajectories.npz"]
    files = {folder / n: (folder / n).read_bytes() for n in names}
    files.update({p: p.read_bytes() for p in sorted((folder / "figures").glob("*.png"))})
    return files


def recorded_writes(folder: Path, files: dict[Path, bytes]) -> float:
    from se3ds_gym.evaluation.unit_store import UnitStore

    t0 = time.perf_counter()
    store = UnitStore(folder)
    write = store.output_writer()
    for path, data in files.items():
        write(path, data)
    store.flush()
    return time.perf_counter() - t0


def plain_writes(files: dict[Path, bytes]) -> float:
    from se3ds_gym.evaluation._files import atomic_write

    t0 = time.perf_counter()
    for path, data in files.items():
        atomic_write(path, data)
    return time.perf_counter() - t0


def refusal_times(repeat: int) -> tuple[list[float], list[float]]:
    from se3ds_gym.evaluation._lock import hold_output_folder

    refused, imports = [], []
    with tempfile.TemporaryDirectory() as tmp, hold_output_folder(Path(tmp) / "busy"):
        argv = ["--robotasks9", str(Path(tmp) / "data"), "--out", str(Path(tmp) / "busy")]
        for _ in range(repeat):
            t0 = time.perf_counter()
            r = subprocess.run(
                [sys.executable, "-m", "se3ds_gym.evaluation.cli", *argv],
                capture_output=True,
                text=True,
            )
            refused.append(time.perf_counter() - t0)
            assert r.returncode == 2 and "in use" in r.stderr, r.stderr
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", "import se3ds_gym.evaluation.cli"], check=True)
            imports.append(time.perf_counter() - t0)
    return refused, imports


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, default=Path("results/main"), help="a stored run")
    p.add_argument("--repeat", type=int, default=5, help="timed report-only pairs")
    p.add_argument("--repeat-parts", type=int, default=20, help="timed pairs of the parts")
    args = p.parse_args()
    print(
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M UTC}, load average "
        f"{os.getloadavg()[0]:.1f}, {os.cpu_count()} cores; stored run {args.run}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        ref_dir, cand_dir = Path(tmp) / "reference", Path(tmp) / "candidate"
        for d in (ref_dir, cand_dir):
            shutil.copytree(args.run, d, symlinks=True)
        n_units = len(json.loads((cand_dir / "units" / "manifest.json").read_text())["units"])
        size = sum(f.stat().st_size for f in (cand_dir / "units").iterdir()) / 1e6
        candidate(cand_dir)  # warm-up: imports, fonts, the first figure
        reference(ref_dir)
        ref, cand = [], []
        for k in range(args.repeat):  # ABBA: a drifting load weighs on both alike
            for run in ("ref", "cand") if k % 2 == 0 else ("cand", "ref"):
                if run == "ref":
                    ref.append(reference(ref_dir))
                else:
                    cand.append(candidate(cand_dir))
        files = report_files(cand_dir)
        plain_dir = Path(tmp) / "plain"
        plain_dir.mkdir()
        plain = {plain_dir / p.relative_to(cand_dir): data for p, data in files.items()}
        (plain_dir / "figures").mkdir()
        parts = {"checked read": [], "unchecked read": [], "recorded writes": [], "plain": []}
        for k in range(args.repeat_parts):
            order = [0, 1] if k % 2 == 0 else [1, 0]
            for j in order:
                if j == 0:
                    parts["checked read"].append(verified_read(cand_dir))
                    parts["recorded writes"].append(recorded_writes(cand_dir, files))
                else:
                    parts["unchecked read"].append(unchecked_read(cand_dir))
                    parts["plain"].append(plain_writes(plain))
    r, c = statistics.median(ref), statistics.median(cand)
    med = {k: statistics.median(v) for k, v in parts.items()}
    extra_read = med["checked read"] - med["unchecked read"]
    extra_write = med["recorded writes"] - med["plain"]
    print(f"{n_units} units, {size:.1f} MB in units/; {args.repeat} pairs, interleaved (ABBA)")
    print(
        f"report from unchecked files (reference): median {r:.3f} s  {[round(x, 3) for x in ref]}"
    )
    print(
        f"--report-only, verified (candidate):     median {c:.3f} s  {[round(x, 3) for x in cand]}"
    )
    print(f"end to end, ratio candidate / reference: {c / r:.3f}")
    ms = {k: round(v * 1e3) for k, v in med.items()}
    print(
        f"verification's own work ({args.repeat_parts} pairs each, interleaved, medians): "
        f"checked read {ms['checked read']} ms vs unchecked {ms['unchecked read']} ms "
        f"(+{extra_read * 1e3:.0f} ms); {len(files)} report files recorded "
        f"{ms['recorded writes']} ms vs plain {ms['plain']} ms (+{extra_write * 1e3:.0f} ms)"
    )
    cost = extra_read + extra_write
    share, target = cost / r, TARGET_RATIO - 1
    print(
        f"verification cost: {cost * 1e3:.0f} ms = {share:.1%} of the reference report-only "
        f"(target <= {target:.0%}: ratio {share / target:.2f})"
    )
    refused, imports = refusal_times(args.repeat)
    fr, fi = statistics.median(refused), statistics.median(imports)
    print(
        f"second run into a folder in use: exit 2 after median {fr:.2f} s "
        f"{[round(x, 2) for x in refused]} (target {TARGET_REFUSAL_S} s); "
        f"importing the command line alone: median {fi:.2f} s"
    )
    print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
