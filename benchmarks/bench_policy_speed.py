"""Cost of the policies: predict latency and throughput, fit time, the sufficient-statistics
program against the per-sample one, and fit time / parameters against data size (paper Fig. 4).

Usage::

    python -m benchmarks.bench_policy_speed [--data DIR] [--skip-per-sample]   (from the root)

Every figure is measured in this one run and printed with its target ratio; the machine is
shared, so the load average is printed too. Times are wall-clock (``time.perf_counter``; for
the single-state latency the best of several repeats), after one warm-up call that loads the
compiled kernels.
"""

from __future__ import annotations

import argparse
import os
import time
import timeit
from pathlib import Path

import numba
import numpy as np

from benchmarks.datasizes import DATA_SIZES, demos_of_size
from policies import SE3LPVDS
from policies._chart import chart, chart_velocity
from policies._sdp import solve_linear_systems, solve_linear_systems_per_sample
from se3ds_gym import load_robotasks9, quat_normalize

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "robotasks9"


def _load():
    return tuple(round(x, 2) for x in os.getloadavg())


def bench_predict(
    model,
    demos,
    *,
    n_single: int = 2000,
    batch: int = 200_000,
    batch_target: float = 1e6,
    detail: str | None = None,
) -> None:
    """Print the single-state latency (best of 7 repeats of ``n_single`` calls, target 50 us)
    and the batch throughput (best of 3 calls on ``batch`` states near the demos)."""
    rng = np.random.default_rng(0)
    d = demos[0]
    p, q = d.pos[100].copy(), d.quat[100].copy()
    model.predict(p, q)
    best = min(timeit.repeat(lambda: model.predict(p, q), number=n_single, repeat=7)) / n_single
    print(
        f"predict, one state:   {best * 1e6:8.1f} us   (target <= 50 us, ratio {best / 50e-6:.2f})"
    )
    pos = np.concatenate([x.pos for x in demos])
    quat = np.concatenate([x.quat for x in demos])
    b = batch
    idx = rng.integers(0, len(pos), b)
    pb = pos[idx] + rng.normal(scale=1.0, size=(b, 3))
    qb = quat_normalize(quat[idx] + rng.normal(scale=0.02, size=(b, 4)))
    model.predict(pb[: b // 40], qb[: b // 40])
    times, cpu = [], []
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        model.predict(pb, qb)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    rate = b / min(times)
    detail = f"K = {model.n_components_}" if detail is None else detail
    print(
        f"predict, batch {b}: {rate:10.3g} states/s (target >= {batch_target:g}, ratio "
        f"{rate / batch_target:.2f}); {b / min(cpu):.3g} states per CPU-second; "
        f"{numba.get_num_threads()} numba threads, {detail}"
    )


def bench_fit(data) -> None:
    print("fit time per task (default SE3LPVDS, all 9 demos, 9000 samples):")
    ratios = []
    for task, demos in data.items():
        times, cpu = [], []
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            m = SE3LPVDS().fit(demos)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        t = float(np.median(times))
        ratios.append(t / 0.5)
        print(f"  {task:22s} {t:6.3f} s wall, {np.median(cpu):6.3f} s CPU (median of 3; target "
              f"<= 0.5 s, ratio {t / 0.5:.2f}); K = {m.n_components_}")  # fmt: skip
    print(f"  worst ratio {max(ratios):.2f}; load average {_load()}")


def bench_sdp(demos, skip_per_sample: bool) -> None:
    m = SE3LPVDS().fit(demos)
    pos = np.concatenate([d.pos for d in demos])
    quat = np.concatenate([d.quat for d in demos])
    gamma = m.gamma(pos, quat)
    x = chart(m.attractor_quat_, quat)
    xd = np.concatenate([chart_velocity(m.attractor_quat_, d.quat, d.t) for d in demos])
    kw = dict(margin=0.1, ridge=1e-3, time_scale=m.time_scale_, solver="CLARABEL")
    t0 = time.perf_counter()
    fast = solve_linear_systems(gamma, x, xd, np.eye(3), **kw)
    t_fast = time.perf_counter() - t0
    n, k = gamma.shape
    print(f"orientation program, N = {n}, K = {k}:")
    print(f"  sufficient statistics: {t_fast:7.3f} s (moments, compile and solve)")
    if skip_per_sample:
        return
    t0 = time.perf_counter()
    slow = solve_linear_systems_per_sample(gamma, x, xd, np.eye(3), **kw)
    t_slow = time.perf_counter() - t0
    diff = float(np.abs(fast.a - slow.a).max() / np.abs(slow.a).max())
    print(f"  per-sample formulation: {t_slow:6.3f} s; ratio {t_slow / t_fast:.1f}x; "
          f"same optimum: max |dA| / max |A| = {diff:.1e}, "
          f"MSE {fast.objective:.6g} vs {slow.objective:.6g}")  # fmt: skip


def bench_sizes(data) -> None:
    print("fit time and parameters against data size (mean over the tasks; paper Fig. 4 top):")
    print(f"  {'samples':>8s} {'fit s':>7s} {'n_params':>9s} {'K':>5s}")
    for size in DATA_SIZES:
        ts, ps, ks = [], [], []
        for demos in data.values():
            sub = demos_of_size(demos, size)
            t0 = time.perf_counter()
            m = SE3LPVDS().fit(sub)
            ts.append(time.perf_counter() - t0)
            ps.append(m.n_params_)
            ks.append(m.n_components_)
        print(f"  {size:8d} {np.mean(ts):7.3f} {np.mean(ps):9.0f} {np.mean(ks):5.1f}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--skip-per-sample", action="store_true")
    args = ap.parse_args(argv)
    data = load_robotasks9(args.data)
    first = next(iter(data.values()))
    t0 = time.perf_counter()
    model = SE3LPVDS().fit(first)
    print(f"first fit in this process (loads the compiled kernels): "
          f"{time.perf_counter() - t0:.2f} s; load average {_load()}")  # fmt: skip
    bench_predict(model, first)
    bench_fit(data)
    bench_sdp(first, args.skip_per_sample)
    bench_sizes(data)
    print(f"load average at the end {_load()}")


if __name__ == "__main__":
    main()
