"""Import time of ``policies`` and ``se3ds_gym`` against ``numpy``, in one run.

Each statement runs as ``python -c "import X"`` in a fresh interpreter (the same Python, the
repository root first on ``PYTHONPATH``), so the figure is what a user waits for, interpreter
start-up included. The three statements are interleaved over the repeats, so they see the same
machine load; the ratios are of medians over the repeats.

Run::

    PYTHONPATH=. python benchmarks/bench_import.py [--repeats 10]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = ("numpy", "se3ds_gym", "policies")


def time_import(module: str, env: dict[str, str]) -> float:
    """Wall time in [s] of ``python -c "import <module>"`` in a fresh interpreter."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", f"import {module}"], check=True, env=env, cwd=ROOT)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    for module in MODULES:  # warm the file cache once, untimed
        time_import(module, env)
    times: dict[str, list[float]] = {m: [] for m in MODULES}
    for _ in range(args.repeats):
        for module in MODULES:
            times[module].append(time_import(module, env))

    def median(xs: list[float]) -> float:
        s = sorted(xs)
        n = len(s)
        return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{args.repeats} interleaved repeats, load average {load:.1f}")
    print("| statement | median (s) | min (s) | ratio to numpy (medians) |")
    print("| --- | --- | --- | --- |")
    ref = median(times["numpy"])
    for module in MODULES:
        med = median(times[module])
        print(
            f'| `python -c "import {module}"` | {med:.3f} | {min(times[module]):.3f} '
            f"| {med / ref:.1f} |"
        )


if __name__ == "__main__":
    main()
