"""Reproduction accuracy of the NODE baseline on the RoboTasks9 tasks (paper scenario 1).

For each task: fit ``NODEPolicy.from_preset(preset, **overrides)`` on all demos, roll it out
from each demo's first pose with the demo's own sample period and length
(:func:`se3ds_gym.rollout`), and score it with the baseline authors' metrics: DTW on positions
(mean over demos), quaternion error time-aligned and along the DTW path (median over demos).
Also prints fit time, iterations, parameter count, thread count and the load average.

Usage::

    python benchmarks/bench_node_accuracy.py [--data DIR] [--tasks openbox ...]
        [--preset default] [--threads 1] [--set key=value ...]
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
from se3ds_gym import load_robotasks9, quat_error, quat_error_dtw, rollout
from se3ds_gym.metrics import dtw_distance

ROOT = Path(__file__).resolve().parents[1]


class _Clocked:
    """A time-input policy driven by the rollout: step k is predicted at t = k dt (the rollout
    calls ``predict`` once per step, in order)."""

    def __init__(self, policy, dt: float) -> None:
        self.policy, self.dt, self.k = policy, dt, 0

    def predict(self, pos, quat):
        out = self.policy.predict(pos, quat, t=self.k * self.dt)
        self.k += 1
        return out


def evaluate(policy, demos) -> dict:
    """Roll out from every demo's first pose; DTW mean, quaternion errors median."""
    dt = demos[0].duration / (demos[0].n_samples - 1)
    if getattr(policy, "time_input", False):
        policy = _Clocked(policy, dt)
    n = demos[0].n_samples
    same = all(d.n_samples == n and np.isclose(d.duration / (n - 1), dt) for d in demos)
    if same:
        ro = rollout(policy, np.stack([d.pos[0] for d in demos]),
                     np.stack([d.quat[0] for d in demos]), dt=dt, n_steps=n)  # fmt: skip
        outs = [(ro.pos[i], ro.quat[i]) for i in range(len(demos))]
    else:
        if isinstance(policy, _Clocked):
            raise ValueError("time-input policies are evaluated on equally sampled demos only")
        outs = []
        for d in demos:
            ro = rollout(policy, d.pos[0], d.quat[0], dt=d.duration / (d.n_samples - 1),
                         n_steps=d.n_samples)  # fmt: skip
            outs.append((ro.pos[0], ro.quat[0]))
    dtw = [dtw_distance(d.pos, p) for d, (p, _) in zip(demos, outs, strict=True)]
    qe = [quat_error(d.quat, q) for d, (_, q) in zip(demos, outs, strict=True)]
    qd = [quat_error_dtw(d.pos, d.quat, p, q) for d, (p, q) in zip(demos, outs, strict=True)]
    return {"dtw": float(np.mean(dtw)), "quat_err": float(np.median(qe)),
            "quat_err_dtw": float(np.median(qd))}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "robotasks9")
    ap.add_argument("--tasks", nargs="*", default=None)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="hyperparameter overrides (Python literals)")  # fmt: skip
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    overrides.setdefault("progress", False)
    data = load_robotasks9(args.data)
    tasks = args.tasks or list(data)
    print(f"preset={args.preset} overrides={overrides} torch threads={args.threads} "
          f"load average at start={os.getloadavg()}")  # fmt: skip
    print("| task | DTW | quat. err (rad) | quat. err along DTW (rad) | fit time (s) | "
          "iterations | n_params | best iter |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    rows = []
    for task in tasks:
        demos = data[task]
        policy = NODEPolicy.from_preset(args.preset, **overrides)
        t0 = time.perf_counter()
        policy.fit(demos)
        fit_s = time.perf_counter() - t0
        m = evaluate(policy, demos)
        rows.append((m, fit_s))
        print(f"| {task} | {m['dtw']:.0f} | {m['quat_err']:.3f} | {m['quat_err_dtw']:.3f} | "
              f"{fit_s:.1f} | {policy.n_iter_} | {policy.n_params_} | {policy.best_iter_} |",
              flush=True)  # fmt: skip
    mean = {k: np.mean([r[0][k] for r in rows]) for k in rows[0][0]}
    print(f"| mean | {mean['dtw']:.0f} | {mean['quat_err']:.3f} | {mean['quat_err_dtw']:.3f} | "
          f"{np.mean([r[1] for r in rows]):.1f} | | | |")  # fmt: skip
    print(f"load average at end={os.getloadavg()}")


if __name__ == "__main__":
    main()
