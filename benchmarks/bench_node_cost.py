"""Cost of the NODE baseline: fit time and parameter count against data size, predict latency.

The data sizes are the shared ladder of :mod:`benchmarks.datasizes` (the SE(3) LPV-DS cost
benchmark uses the same, so both land on one plot): every demo of a RoboTasks9 task is resampled
so that the total sample count is ``n_total``. Also measures the ``"paper"`` preset's time per
iteration (3 x 1500 ELU, dopri5 1e-6 / 1e-7, authors' minibatch) and extrapolates it to its
50 000 iterations, and ``predict``'s latency for one state and for batches.

Usage::

    python -m benchmarks.bench_node_cost [--data DIR] [--task openbox] [--threads 1]
        [--sizes 300 1000 ...] [--paper-iters 3] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import ast
import os
import time
from pathlib import Path

import numpy as np
import torch

from baselines import NODEPolicy
from benchmarks.datasizes import DATA_SIZES, demos_of_size
from se3ds_gym import load_robotasks9

ROOT = Path(__file__).resolve().parents[1]


def _overrides(items) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def _latency(policy, pos, quat, repeats: int) -> float:
    policy.predict(pos, quat)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        policy.predict(pos, quat)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "robotasks9")
    ap.add_argument("--task", default="openbox")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--sizes", type=int, nargs="*", default=list(DATA_SIZES))
    ap.add_argument("--paper-iters", type=int, default=3,
                    help="iterations timed for the paper preset (0: skip)")  # fmt: skip
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    overrides = {"progress": False, "n_threads": args.threads, **_overrides(args.set)}
    demos = load_robotasks9(args.data, args.task)
    print(f"task={args.task} demos={len(demos)} overrides={overrides} "
          f"torch threads={args.threads} load average at start={os.getloadavg()}")  # fmt: skip

    print("\n| total samples | samples/demo | fit time (s) | iterations | ms/iter | n_params |")
    print("| --- | --- | --- | --- | --- | --- |")
    policy = None
    for n_total in args.sizes:
        sized = demos_of_size(demos, n_total)
        policy = NODEPolicy.from_preset("default", **overrides)
        t0 = time.perf_counter()
        policy.fit(sized)
        fit_s = time.perf_counter() - t0
        print(f"| {sum(d.n_samples for d in sized)} | {sized[0].n_samples} | {fit_s:.1f} | "
              f"{policy.n_iter_} | {1000 * fit_s / max(policy.n_iter_, 1):.1f} | "
              f"{policy.n_params_} |", flush=True)  # fmt: skip

    if policy is not None:
        print("\n| predict batch | latency (ms) | per state (us) |")
        print("| --- | --- | --- |")
        rng = np.random.default_rng(0)
        for b in (1, 9, 100, 1000):
            pos = policy.pos_mean_ + rng.normal(size=(b, 3)) * policy.pos_scale_
            quat = np.tile(policy.quat_att_, (b, 1))
            if b == 1:
                lat = _latency(policy, pos[0], quat[0], 2000)
            else:
                lat = _latency(policy, pos, quat, 200)
            print(f"| {b if b > 1 else '1 (single state)'} | {1000 * lat:.3f} | "
                  f"{1e6 * lat / b:.1f} |")  # fmt: skip

    if args.paper_iters > 0:
        paper_threads = args.threads
        paper = NODEPolicy.from_preset(
            "paper", n_iter=args.paper_iters, eval_every=10**9, progress=False,
            n_threads=paper_threads,
        )  # fmt: skip
        t0 = time.perf_counter()
        paper.fit(demos)
        fit_s = time.perf_counter() - t0
        per_iter = fit_s / args.paper_iters  # includes the two all-demo evaluations
        print(f"\npaper preset ({paper.n_params_} parameters, {paper_threads} threads): "
              f"{fit_s:.1f} s for {args.paper_iters} iterations plus two all-demo evaluations "
              f"= {per_iter:.1f} s/iteration, so about {per_iter * 50_000 / 3600:.0f} h for "
              "its 50 000 iterations on this CPU")  # fmt: skip
    print(f"load average at end={os.getloadavg()}")


if __name__ == "__main__":
    main()
