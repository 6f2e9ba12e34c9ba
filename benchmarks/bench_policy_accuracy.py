"""Reproduction accuracy of the policies on the RoboTasks9 tasks, against the accuracy targets.

Targets: DTW <= 560 and quaternion error <= 0.024 rad, averaged over the tasks.

Protocol: fit on all demos of a task; from each demo's first pose integrate the
predicted twist with the demo's own time step for the demo's length
(:func:`se3ds_gym.rollout`); DTW on positions (data units, mean over demos), quaternion error
``arccos(|q_ref . q|)`` time-aligned and along the positions' DTW path (rad, median over demos).

Usage::

    python -m benchmarks.bench_policy_accuracy [--data DIR] [--model SE3LPVDS|DecoupledSE3DS]
        [--set name=value ...] [--rate HZ]

``--set`` overrides a hyperparameter of the model (Python literal), e.g.
``--set n_components=8 --set smoothing_window=0``; the ablations in BENCHMARKS.md were run that
way.
"""

from __future__ import annotations

import argparse
import ast
import os
import time
from pathlib import Path

import numpy as np

import policies
from se3ds_gym import dtw_distance, load_robotasks9, quat_error, quat_error_dtw, rollout

TARGET_DTW = 560.0
TARGET_QUAT = 0.024
DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "robotasks9"


def evaluate_task(model, demos) -> dict:
    t0 = time.perf_counter()
    model.fit(demos)
    fit_s = time.perf_counter() - t0
    p0 = np.stack([d.pos[0] for d in demos])
    q0 = np.stack([d.quat[0] for d in demos])
    dts = {float(np.round(d.dt.mean(), 12)) for d in demos}
    lengths = {d.n_samples for d in demos}
    if len(dts) == 1 and len(lengths) == 1:
        r = rollout(model, p0, q0, dt=dts.pop(), n_steps=lengths.pop())
        runs = [(r.pos[i], r.quat[i]) for i in range(len(demos))]
    else:
        runs = []
        for d in demos:
            r = rollout(model, d.pos[0], d.quat[0], dt=float(d.dt.mean()), n_steps=d.n_samples)
            runs.append((r.pos[0], r.quat[0]))
    dtw = [dtw_distance(d.pos, p) for d, (p, _) in zip(demos, runs, strict=True)]
    qe = [quat_error(d.quat, q) for d, (_, q) in zip(demos, runs, strict=True)]
    qd = [quat_error_dtw(d.pos, d.quat, p, q) for d, (p, q) in zip(demos, runs, strict=True)]
    return {
        "dtw": float(np.mean(dtw)),
        "quat": float(np.median(qe)),
        "quat_dtw": float(np.median(qd)),
        "K": model.n_components_,
        "fit_s": fit_s,
        "n_params": model.n_params_,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--model", default="SE3LPVDS")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--rate", type=float, default=100.0, help="assumed sample rate, Hz")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        name, _, value = item.partition("=")
        overrides[name] = ast.literal_eval(value)
    cls = getattr(policies, args.model)
    data = load_robotasks9(args.data, sample_rate_hz=args.rate)
    cls(**overrides).fit(next(iter(data.values())))  # load the compiled kernels once
    print(
        f"model {args.model} {overrides or '(defaults)'}, {args.rate:g} Hz; "
        f"load average {tuple(round(x, 2) for x in os.getloadavg())}"
    )
    print(f"{'task':22s} {'DTW':>8s} {'quat err':>9s} {'q err DTW':>9s} {'K':>3s} "
          f"{'fit s':>6s} {'n_params':>8s}")  # fmt: skip
    rows = {}
    for task, demos in data.items():
        rows[task] = r = evaluate_task(cls(**overrides), demos)
        print(f"{task:22s} {r['dtw']:8.0f} {r['quat']:9.4f} {r['quat_dtw']:9.4f} {r['K']:3d} "
              f"{r['fit_s']:6.2f} {r['n_params']:8d}")  # fmt: skip
    avg = {k: float(np.mean([r[k] for r in rows.values()])) for k in ("dtw", "quat", "quat_dtw")}
    print(f"{'mean of tasks':22s} {avg['dtw']:8.0f} {avg['quat']:9.4f} {avg['quat_dtw']:9.4f}")
    print(f"targets: DTW <= {TARGET_DTW:.0f} (ratio {avg['dtw'] / TARGET_DTW:.2f}), "
          f"quat err <= {TARGET_QUAT} (ratio {avg['quat'] / TARGET_QUAT:.2f})")  # fmt: skip


if __name__ == "__main__":
    main()
