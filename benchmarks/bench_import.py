"""Import time of ``policies`` and ``se3ds_gym`` against ``numpy``, in one run.

Each statement runs as ``python -c "import X"`` in a fresh interpreter (the same Python, the
checkout's root first on ``PYTHONPATH``), so the figure is what a user waits for, interpreter
start-up included. All statements are interleaved over the repeats, so they see the same
machine load; the ratios are of medians over the repeats. ``--against DIR`` also times the
same imports from another checkout (e.g. a worktree of an older commit), interleaved with
this one's.

Run::

    PYTHONPATH=. python benchmarks/bench_import.py [--repeats 10] [--against DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = ("numpy", "se3ds_gym", "policies")


def time_import(module: str, root: Path) -> float:
    """Wall time in [s] of ``python -c "import <module>"`` in a fresh interpreter, with
    ``root`` first on ``PYTHONPATH``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", f"import {module}"], check=True, env=env, cwd=root)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--against", type=Path, help="another checkout to time as well")
    args = parser.parse_args()

    roots = {"this checkout": ROOT}
    if args.against is not None:
        roots["--against"] = args.against.resolve()
    cases = [(label, root, m) for label, root in roots.items() for m in MODULES]
    for _, root, module in cases:  # warm the file cache once, untimed
        time_import(module, root)
    times: dict[tuple[str, str], list[float]] = {(c[0], c[2]): [] for c in cases}
    for _ in range(args.repeats):
        for label, root, module in cases:
            times[(label, module)].append(time_import(module, root))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{args.repeats} interleaved repeats, load average {load:.1f} at the end")
    print("| checkout | statement | median (s) | min (s) | ratio to numpy (medians) |")
    print("| --- | --- | --- | --- | --- |")
    for label in roots:
        ref = statistics.median(times[(label, "numpy")])
        for module in MODULES:
            ts = times[(label, module)]
            med = statistics.median(ts)
            print(
                f'| {label} | `python -c "import {module}"` | {med:.3f} | {min(ts):.3f} '
                f"| {med / ref:.1f} |"
            )


if __name__ == "__main__":
    main()
