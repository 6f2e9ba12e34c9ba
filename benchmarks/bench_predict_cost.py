"""Cost of ``predict`` for every kind with a model file: the latency of one state, the
throughput of a batch of 5e4, and the peak memory a large batch adds, optionally against the
package in another source tree.

Usage::

    python -m benchmarks.bench_predict_cost [--compare-with CHECKOUT] [--rounds 5]
        [--memory [--no-speed]] [--kinds SE3LPVDS NODEPolicy ...]          (from the root)

Every model is fitted once, on the shipped BoxOpening demos (NODE: the default network, one
training iteration; its cost does not depend on the weights), and saved; each measurement then
runs in a fresh interpreter that loads the file with ``PYTHONPATH`` set to this tree or to
``CHECKOUT`` (e.g. ``git archive <rev> | tar -x -C <dir>``), the two trees alternating
``--rounds`` times, so both see the same machine load. Latency: the best of 7 repeats of 500
calls on one state; throughput: the best of 5 calls on 5e4 states near the demos. Ratios are
this tree's time over the other's: the median of the rounds' ratios, and the ratio of the
best times. ``--memory``: the peak resident memory a call on 1e6 states (NODE) or 1e7 states
(the LPV kinds) adds to the process (Linux: ``VmHWM`` after the call, reset to the resident
size ``VmRSS`` just before it through ``/proc/self/clear_refs``), with the states already
allocated, one fresh process per tree and kind. The load average is printed around the run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("SE3LPVDS", "LPVDS", "QuaternionDS", "DecoupledSE3DS", "NODEPolicy")
#: Batch of the memory figure, per kind.
MEMORY_STATES = {"NODEPolicy": 1_000_000}
MEMORY_STATES_LPV = 10_000_000

_WORKER = r"""
import gc, json, sys, time, timeit, warnings
import numpy as np
warnings.simplefilter("ignore")
path, kind, mode, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
if kind == "NODEPolicy":
    from baselines import NODEPolicy as cls
else:
    import policies
    cls = getattr(policies, kind)
model = cls.load(path)
rng = np.random.default_rng(0)
centre = np.array([-0.06, 0.1, 1.05])


def states(b):
    pos = centre + rng.normal(scale=0.1, size=(b, 3))
    quat = rng.normal(size=(b, 4))
    return pos, quat / np.linalg.norm(quat, axis=1, keepdims=True)


if mode == "speed":
    p, q = states(1)
    p, q = p[0], q[0]
    model.predict(p, q)
    single = min(timeit.repeat(lambda: model.predict(p, q), number=500, repeat=7)) / 500
    pb, qb = states(n)
    model.predict(pb[:1000], qb[:1000])
    batch = []
    for _ in range(5):
        t0 = time.perf_counter()
        model.predict(pb, qb)
        batch.append(time.perf_counter() - t0)
    print(json.dumps({"single_s": single, "batch_s": min(batch)}))
else:
    p, q = states(64)
    model.predict(p, q)  # the compiled kernels are loaded
    pb, qb = states(n)
    gc.collect()

    def status(key):
        with open("/proc/self/status") as f:
            return next(int(x.split()[1]) for x in f if x.startswith(key + ":")) / 1024

    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # the peak (VmHWM) restarts from the current resident size
    before = status("VmRSS")
    lin, ang = model.predict(pb, qb)
    print(json.dumps({"baseline_mib": before, "added_mib": status("VmHWM") - before}))
"""


def _load() -> tuple[float, ...]:
    return tuple(round(x, 2) for x in os.getloadavg())


def fit_models(folder: Path, kinds) -> dict[str, Path]:
    """Save a model of each kind fitted on the shipped BoxOpening demos."""
    from baselines import NODEPolicy
    from policies import LPVDS, SE3LPVDS, DecoupledSE3DS, QuaternionDS
    from se3ds_gym.envs import load_default_demos

    demos = load_default_demos("se3ds_gym/BoxOpening-v0")
    make = {
        "SE3LPVDS": SE3LPVDS,
        "LPVDS": LPVDS,
        "QuaternionDS": QuaternionDS,
        "DecoupledSE3DS": DecoupledSE3DS,
        "NODEPolicy": lambda: NODEPolicy(n_iter=1, progress=False),
    }
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for kind in kinds:
            out[kind] = make[kind]().fit(demos).save(folder / kind)
    return out


def run_worker(tree: Path, path: Path, kind: str, mode: str, n: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", _WORKER, str(path), kind, mode, str(n)],
        check=True, env=env, cwd=tree, capture_output=True, text=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_speed(files, trees, rounds: int, batch: int) -> None:
    print(f"predict: one state (best of 7 x 500 calls) and a batch of {batch} (best of 5)")
    for kind, path in files.items():
        figures = {name: [] for name in trees}
        for _ in range(rounds):
            for name, tree in trees.items():
                figures[name].append(run_worker(tree, path, kind, "speed", batch))
        line = f"  {kind:15s}"
        for name, fig in figures.items():
            single = min(f["single_s"] for f in fig)
            rate = batch / min(f["batch_s"] for f in fig)
            line += f" {name}: {single * 1e6:7.1f} us, {rate:9.3g} states/s;"
        if len(trees) == 2:
            (a, fa), (b, fb) = figures.items()
            pairs = list(zip(fa, fb, strict=True))
            r1 = statistics.median(x["single_s"] / y["single_s"] for x, y in pairs)
            r2 = statistics.median(x["batch_s"] / y["batch_s"] for x, y in pairs)
            best1 = min(x["single_s"] for x in fa) / min(y["single_s"] for y in fb)
            best2 = min(x["batch_s"] for x in fa) / min(y["batch_s"] for y in fb)
            line += (f" time ratio {a}/{b}: one state {r1:.3f} (of the bests {best1:.3f}), "
                     f"batch {r2:.3f} ({best2:.3f})")  # fmt: skip
        print(line, f"(load {_load()})", flush=True)


def bench_memory(files, trees) -> None:
    print("peak resident memory a predict call adds (VmHWM - VmRSS before, states allocated)")
    for kind, path in files.items():
        n = MEMORY_STATES.get(kind, MEMORY_STATES_LPV)
        line = f"  {kind:15s} {n:.0e} states:"
        for name, tree in trees.items():
            m = run_worker(tree, path, kind, "memory", n)
            line += f" {name}: +{m['added_mib']:7.0f} MiB (over {m['baseline_mib']:.0f} MiB);"
        print(line, flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compare-with", type=Path, metavar="CHECKOUT")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--batch", type=int, default=50_000)
    ap.add_argument("--memory", action="store_true")
    ap.add_argument("--no-speed", action="store_true", help="only the memory figures")
    ap.add_argument("--kinds", nargs="*", default=list(KINDS), choices=KINDS)
    args = ap.parse_args(argv)
    trees = {"this": ROOT}
    if args.compare_with is not None:
        other = args.compare_with.resolve()
        if not (other / "policies" / "_kernels.py").is_file():
            raise SystemExit(f"--compare-with: no policies/_kernels.py in {other}")
        trees["other"] = other
    print(f"trees: {', '.join(f'{k} = {v}' for k, v in trees.items())}; load {_load()}")
    with tempfile.TemporaryDirectory(prefix="bench-predict-") as tmp:
        files = fit_models(Path(tmp), args.kinds)
        if not args.no_speed:
            bench_speed(files, trees, args.rounds, args.batch)
        if args.memory:
            bench_memory(files, trees)
    print(f"load average at the end {_load()}")


if __name__ == "__main__":
    main()
