"""Scaling of the Ray executor itself: units that sleep (no CPU) on 1, 2 and 4 workers.

A local Ray instance with ``k`` CPUs runs ``units`` jobs that each sleep ``sleep`` s through
:class:`se3ds_gym.evaluation.RayExecutor` (the same path as ``se3ds-eval --ray-address``). The
ideal wall time is ``units * sleep / k``; the overhead per unit is
``(wall * k - units * sleep) / units``. Target: overhead <= 50 ms per unit, so that the only
limit on scaling is the cluster's size. Ray's start-up (once per run of ``se3ds-eval``) is
printed separately. Prints the ratios measured in this run and the load average around it.

    python benchmarks/bench_eval_ray_scaling.py [--units 24] [--sleep 0.25] [--workers 1,2,4]
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from datetime import datetime, timezone

TARGET_OVERHEAD_S = 0.050


def sleep_unit(seconds: float, payload) -> int:
    """A synthetic unit: waits, uses no CPU, returns the size of what it was given."""
    time.sleep(seconds)
    return len(payload)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--units", type=int, default=24, help="jobs per run")
    p.add_argument("--sleep", type=float, default=0.25, help="seconds each job sleeps")
    p.add_argument("--workers", default="1,2,4", help="CPUs of the local Ray instance")
    args = p.parse_args()

    import numpy as np
    import ray

    from se3ds_gym.evaluation.executors import RayExecutor, Shared

    print(
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M UTC}, load average "
        f"{os.getloadavg()[0]:.1f}, {os.cpu_count()} cores, ray {ray.__version__}"
    )
    # Every job gets the same ~1 MB array, stored once (as a task's demos are).
    payload = Shared(np.zeros(125_000))
    rows = []
    for k in (int(w) for w in args.workers.split(",")):
        t0 = time.perf_counter()
        ray.init(
            num_cpus=k,
            _node_ip_address="127.0.0.1",
            include_dashboard=False,
            logging_level=logging.WARNING,
        )
        startup = time.perf_counter() - t0
        ex = RayExecutor(None, cpus_per_job=1)
        # Warm-up: the worker processes start (a long-lived cluster has them running).
        list(ex.run(sleep_unit, [(0.0, payload)] * (2 * k), on_change=None))
        t1 = time.perf_counter()
        out = list(ex.run(sleep_unit, [(args.sleep, payload)] * args.units, on_change=None))
        wall = time.perf_counter() - t1
        ray.shutdown()
        assert sorted(i for i, _ in out) == list(range(args.units))
        ideal = args.units * args.sleep / k
        overhead = (wall * k - args.units * args.sleep) / args.units
        rows.append((k, startup, wall, ideal, overhead))
    base = rows[0][2]
    print(
        f"{args.units} units of {args.sleep * 1000:.0f} ms sleep each\n"
        "workers | Ray start (s) | wall (s) | ideal (s) | speed-up vs 1 | per-unit overhead"
        " (ms) | ratio to 50 ms target"
    )
    for k, startup, wall, ideal, overhead in rows:
        print(
            f"{k:7d} | {startup:13.2f} | {wall:8.2f} | {ideal:9.2f} | {base / wall:13.2f} | "
            f"{overhead * 1000:22.1f} | {overhead / TARGET_OVERHEAD_S:.2f}"
        )
    print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
