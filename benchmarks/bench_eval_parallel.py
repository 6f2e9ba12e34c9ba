"""The main job serially and with ``--workers 2``: wall time, ratio, and identical results.

Runs ``se3ds-eval`` (the Makefile's ``eval`` command by default) twice as a fresh process, once
with one worker and once with ``--workers 2``, into two temporary folders, and prints both wall
times (process start to exit, worker start-up included), their ratio (target >= 1.7 on two
cores), the load average around each run, and whether ``results.json`` is the same apart from
the wall-clock fields. Extra arguments after ``--`` are appended to both runs, to measure a
reduced configuration of the same structure (e.g. fewer NODE iterations or sim demos).

    python benchmarks/bench_eval_parallel.py [--workers 2] [-- --param node.n_iter=100 ...]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

TARGET_RATIO = 1.7
MAIN_JOB = [
    "--env", "se3ds_gym/BoxOpening-v0", "--env", "se3ds_gym/Pouring-v0",
    "--policies", "se3-lpvds,decoupled-se3ds,node", "--param", "node.n_iter=500",
]  # fmt: skip
TIMING = ("fit_time_s", "elapsed_s", "command")


def _untimed(x):
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in TIMING}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def _run(args: list[str], out: Path) -> tuple[float, float, float]:
    cmd = [sys.executable, "-m", "se3ds_gym.evaluation.cli", *args, "--out", str(out)]
    print("$ se3ds-eval " + shlex.join(cmd[3:]), flush=True)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, load0, os.getloadavg()[0]


def main() -> None:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv[: argv.index("--")] if "--" in argv else argv)

    job = MAIN_JOB + extra
    print(f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M UTC}, {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory(prefix="bench-eval-parallel-") as tmp:
        serial = _run([*job, "--no-progress"], Path(tmp) / "serial")
        par = _run([*job, "--no-progress", "--workers", str(args.workers)], Path(tmp) / "par")
        same = _untimed(json.loads((Path(tmp) / "serial" / "results.json").read_text())) == (
            _untimed(json.loads((Path(tmp) / "par" / "results.json").read_text()))
        )
    ratio = serial[0] / par[0]
    print(
        f"serial: {serial[0]:.1f} s (load {serial[1]:.1f} -> {serial[2]:.1f})\n"
        f"--workers {args.workers}: {par[0]:.1f} s (load {par[1]:.1f} -> {par[2]:.1f})\n"
        f"speed-up {ratio:.2f} (target >= {TARGET_RATIO}, ratio to target "
        f"{ratio / TARGET_RATIO:.2f}); results.json identical apart from wall-clock fields: "
        f"{same}"
    )


if __name__ == "__main__":
    main()
