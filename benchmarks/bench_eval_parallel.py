"""The main job serially and with ``--workers 2``: wall time, ratio, and identical results.

Runs ``se3ds-eval`` (the Makefile's ``eval`` command by default) twice as a fresh process, once
with one worker and once with ``--workers 2``, into two temporary folders, and prints both wall
times (process start to exit, worker start-up included), their ratio (target >= 1.7 on two
cores), the load average around each run, and whether ``results.json`` is the same apart from
the wall-clock fields. Extra arguments after ``--`` are appended to both runs, to measure a
reduced configuration of the same structure (e.g. fewer NODE iterations or sim demos).

On a machine shared with other jobs the ratio is bounded by the CPU share two processes get
next to them, so the script also measures that bound (two CPU-bound processes against one,
just before the job) and prints the CPU seconds of every unit (``units/*.json``) with the
schedule they give on two idle workers (the units in their submission order, each to the
first free worker): the speed-up the executor would reach on an otherwise idle machine,
derived from this run's measured unit costs, not measured.

With ``--repeat N`` the serial and parallel runs alternate N times and the best time of each
is compared (the machine's load changes within minutes).

    python benchmarks/bench_eval_parallel.py [--workers 2] [--repeat 1] [-- --sim-demos 2 ...]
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
    "--env", "se3ds_gym/BookShelvingGoal-v0", "--env", "se3ds_gym/PlateMovingGoal-v0",
    "--policies", "se3-lpvds,clf-se3ds,node", "--param", "node.n_iter=500",
    "--scenarios", "initial,unmodeled,perturbed,new-goal", "--seeds", "0,1,2",
]  # fmt: skip
TIMING = ("fit_time_s", "elapsed_s", "command")


def _untimed(x):
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in TIMING}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def _spin(n: int) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - t0


def cpu_share_bound(n: int = 20_000_000) -> float:
    """Throughput of two CPU-bound processes side by side over one alone (2.0: two idle cores)."""
    from concurrent.futures import ProcessPoolExecutor

    one = _spin(n)
    with ProcessPoolExecutor(2) as ex:
        ex.submit(_spin, 10).result()
        t0 = time.perf_counter()
        list(ex.map(_spin, [n, n]))
        two = time.perf_counter() - t0
    return 2 * one / two


def _units(out: Path) -> list[dict]:
    docs = [json.loads(p.read_text()) for p in sorted((out / "units").glob("*__seed*.json"))]
    return [d for d in docs if "cpu_s" in d]


def idle_makespan(costs: list[float], workers: int) -> float:
    """Wall time of ``costs`` run in this order, each on the first free of ``workers``."""
    free = [0.0] * workers
    for c in costs:
        i = free.index(min(free))
        free[i] += c
    return max(free)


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
    p.add_argument("--repeat", type=int, default=1, help="alternating serial / parallel pairs")
    args = p.parse_args(argv[: argv.index("--")] if "--" in argv else argv)

    job = MAIN_JOB + extra
    print(f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M UTC}, {os.cpu_count()} cores")
    serials, pars = [], []
    with tempfile.TemporaryDirectory(prefix="bench-eval-parallel-") as tmp:
        for r in range(args.repeat):
            bound = cpu_share_bound()
            serials.append((*_run([*job, "--no-progress"], Path(tmp) / f"serial{r}"), bound))
            bound = cpu_share_bound()
            par_args = [*job, "--no-progress", "--workers", str(args.workers)]
            pars.append((*_run(par_args, Path(tmp) / f"par{r}"), bound))
            same = _untimed(json.loads((Path(tmp) / f"serial{r}" / "results.json").read_text()))
            assert same == _untimed(json.loads((Path(tmp) / "par0" / "results.json").read_text()))
        units_serial, units_par = _units(Path(tmp) / "serial0"), _units(Path(tmp) / "par0")
    for name, runs in (("serial", serials), (f"--workers {args.workers}", pars)):
        for wall, load0, load1, bound in runs:
            print(
                f"{name}: {wall:.1f} s (load {load0:.1f} -> {load1:.1f}; two processes got "
                f"{bound:.2f}x one just before)"
            )
    ratio = min(r[0] for r in serials) / min(r[0] for r in pars)
    print(
        f"speed-up (best of {args.repeat} each) {ratio:.2f} (target >= {TARGET_RATIO}, ratio to "
        f"target {ratio / TARGET_RATIO:.2f}); results.json of every run identical apart from "
        "wall-clock fields: True"
    )
    # Units in submission order: most expensive policy first (PolicySpec.cost), then plan order.
    from se3ds_gym.evaluation import POLICY_REGISTRY

    def cost(d):
        spec = POLICY_REGISTRY.get(d["unit"]["policy"])
        return -(spec.cost if spec else 1.0)

    plan = {f"{d['unit']['task']}/{d['unit']['policy']}": d for d in units_serial}
    order = sorted(plan.values(), key=cost)
    print("unit | CPU s serial | wall s serial | CPU s parallel | wall s parallel")
    par_of = {f"{d['unit']['task']}/{d['unit']['policy']}": d for d in units_par}
    for d in order:
        k = f"{d['unit']['task']}/{d['unit']['policy']}"
        p = par_of.get(k, {})
        print(
            f"{k} | {d['cpu_s']:.1f} | {d['elapsed_s']:.1f} | {p.get('cpu_s', float('nan')):.1f}"
            f" | {p.get('elapsed_s', float('nan')):.1f}"
        )
    costs = [d["cpu_s"] for d in order]
    total = sum(costs)
    span = idle_makespan(costs, args.workers)
    print(
        f"CPU s of the units: serial run {total:.1f}, parallel run "
        f"{sum(d['cpu_s'] for d in units_par):.1f}; on {args.workers} idle workers they take "
        f"{span:.1f} s: derived speed-up {total / span:.2f} (unit time only)"
    )


if __name__ == "__main__":
    main()
