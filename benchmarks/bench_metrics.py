"""Metric speed: DTW on 1000 x 1000 positions (target: well under 50 ms) and the quaternion
errors on 1000 samples. Prints the ratio to the target, measured in this run.

    python benchmarks/bench_metrics.py
"""

from __future__ import annotations

import os
import time

import numpy as np

from se3ds_gym import dtw_distance, quat_error, quat_error_dtw
from se3ds_gym.quaternion import quat_normalize

TARGET_DTW_S = 0.050


def _median_time(fn, repeats: int = 20) -> float:
    fn()  # compile / warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    rng = np.random.default_rng(0)
    n = 1000
    a, b = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    qa = quat_normalize(rng.normal(size=(n, 4)))
    qb = quat_normalize(rng.normal(size=(n, 4)))
    print(f"load average before {os.getloadavg()}")
    t = _median_time(lambda: dtw_distance(a, b))
    print(f"dtw_distance {n} x {n}: {1e3 * t:.2f} ms (target 50 ms, ratio {t / TARGET_DTW_S:.3f})")
    t = _median_time(lambda: quat_error(qa, qb))
    print(f"quat_error {n} samples: {1e3 * t:.3f} ms")
    t = _median_time(lambda: quat_error_dtw(a, qa, b, qb))
    print(f"quat_error_dtw {n} x {n} (DTW path included): {1e3 * t:.2f} ms")


if __name__ == "__main__":
    main()
