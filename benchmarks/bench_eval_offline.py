"""Offline evaluation speed: one policy on the four shared RoboTasks9 tasks x three scenarios.

Target: <= 30 s for SE(3) LPV-DS, fit included. Prints the time of each stage, the
ratio to the target, and the load average around the run (the machine is shared).

    python benchmarks/bench_eval_offline.py [--policy se3-lpvds] [--data DIR] [--report DIR]
"""

from __future__ import annotations

import argparse
import os
import time
from datetime import datetime, timezone
from pathlib import Path

TARGET_S = 30.0
ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="se3-lpvds", help="registered name or module:Class")
    p.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "robotasks9"))
    p.add_argument("--seeds", default="0")
    p.add_argument("--report", default=None, help="also write the report into this folder")
    args = p.parse_args()

    from se3ds_gym.evaluation import (
        FITTED_SCENARIOS,
        check_policies,
        robotasks9_sources,
        run_comparison,
        write_report,
    )
    from se3ds_gym.evaluation.report import format_summary_table

    load0 = os.getloadavg()
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    t0 = time.perf_counter()
    specs = check_policies([args.policy])
    sources = robotasks9_sources(args.data)
    t_load = time.perf_counter() - t0
    # Warm the numba DTW kernels outside the timed region (compiled once per machine, cached).
    from se3ds_gym.metrics import dtw_distance, dtw_path

    dtw_distance(sources[0].demos[0].pos[:5], sources[0].demos[1].pos[:5])
    dtw_path(sources[0].demos[0].pos[:5], sources[0].demos[1].pos[:5])
    t1 = time.perf_counter()
    comp = run_comparison(
        sources,
        specs,
        scenarios=FITTED_SCENARIOS,
        seeds=[int(s) for s in args.seeds.split(",")],
        modes=["offline"],
    )
    t_eval = time.perf_counter() - t1
    fit_s = sum(f.fit_time_s for f in comp.fits)
    load1 = os.getloadavg()
    print(
        f"{stamp}; load average before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
        f"after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}"
    )
    print(
        f"policy {specs[0].name}: {len(sources)} tasks "
        f"({', '.join(s.name for s in sources)}) x {len(FITTED_SCENARIOS)} scenarios, "
        f"{len(comp.episodes)} episodes"
    )
    print(
        f"load data {t_load:.2f} s; fit {fit_s:.2f} s; fit + evaluate {t_eval:.2f} s "
        f"(target {TARGET_S:.0f} s, ratio {t_eval / TARGET_S:.2f})"
    )
    if args.report:
        t2 = time.perf_counter()
        write_report(comp, args.report, command="benchmarks/bench_eval_offline.py")
        print(f"report and figures {time.perf_counter() - t2:.2f} s -> {args.report}")
    print(format_summary_table(comp.summary()))


if __name__ == "__main__":
    main()
