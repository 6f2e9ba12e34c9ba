"""Moving a fitted policy's goal (``with_attractor``): how far a goal may move before the
reproduction suffers, and what the move costs.

Usage::

    python -m benchmarks.bench_goal_move [--data DIR] [--tasks openbox BoxOpening ...]
        [--models SE3LPVDS CLFSE3DS recentred] [--directions 2] [--no-curve] [--no-cost]

(a) The curve. Per dataset (the shared RoboTasks9 tasks and the four shipped sim datasets) and
model, fitted once on all demos; per move (a fraction of the demos' extent, the diagonal of
their box, and a rotation angle) and per seeded random direction and axis (a direction whose
goal leaves the demos' box scaled by 2 is drawn again), the fitted model is moved with
``with_attractor`` and each demo's first pose is rolled out (:func:`se3ds_gym.rollout`, the
demos' step):

- ``reach``: the share of the demos' starts within 1 % of the extent and 0.05 rad of the new
  goal after 10 mean demo durations T;
- ``dtw %``: the DTW (positions) of the reproduction over the demo's own length against the
  demo bent to the new goal, divided by the number of samples and the extent (in %). The demo
  is bent as ``prepare_demos`` aligns demos to a common end: translation ``s(t) delta`` and
  world rotation ``Exp(s(t) rho)``, ``s`` growing linearly from 0 at the first sample to 1 at
  the last, so the start is the demo's own (a rigidly moved demo would charge even a perfect
  policy the whole move at the start). At move 0 it is the demo;
- ``qdtw``: the quaternion error (rad) along that DTW path, median over demos;
- ``kept``: the median over the demos' starts of ``|twist_moved - twist_fitted| /
  |twist_fitted|`` (linear and angular parts summed in the norm, each scaled by the fitted
  twist's part): 0 where the field at the starts is still the learned one.

``recentred`` is the design ``with_attractor`` does not use, for comparison: the SE3LPVDS's
systems re-centred on the new goal with the gates kept (``A_k (p - p')``, the chart at ``q'``,
the floor recomputed), which keeps the LMI proof as it is but changes the field everywhere.

(b) The cost, on openbox: one fit's time (a process's second fit: the first compiles the
kernels) against ``with_attractor``'s (median of 5 moves), and ``predict`` of the moved model
against the fitted one's, interleaved in one process: one state
(best of 7 repeats of 300 calls, at a demo start) and a batch of 5e4 states (best of 3 calls,
uniform in the demos' box scaled by 2); ratios moved / fitted, median over 7 rounds. For
SE3LPVDS also a batch of 5e4 states inside the warp's support, where every state is warped.

The load average is printed around the run.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time
import timeit
import warnings
from pathlib import Path

import numpy as np

import policies
from se3ds_gym import (
    dtw_path,
    load_robotasks9,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    rollout,
    rotvec_from_quat,
)
from se3ds_gym.metrics import quat_half_angle_error
from se3ds_gym.s3 import s3_interpolate

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "robotasks9"
ROBOTASKS = ("openbox", "bottle2shelf", "platestandingtolying", "pouring")
SIM = ("BoxOpening", "Pouring", "BookShelving", "PlateMoving")
#: (fraction of the extent, degrees).
MOVES = (
    (0.0, 0.0),
    (0.05, 5.0),
    (0.1, 10.0),
    (0.2, 0.0),
    (0.0, 20.0),
    (0.2, 20.0),
    (0.3, 20.0),
    (0.2, 40.0),
    (0.5, 40.0),
)
POS_TOL, QUAT_TOL, HORIZON_T = 0.01, 0.05, 10.0


def load(name, data):
    if name in ROBOTASKS:
        return load_robotasks9(data, name)
    from se3ds_gym.envs import load_default_demos

    return load_default_demos(f"se3ds_gym/{name}-v0")


def extent(model) -> float:
    return float(np.linalg.norm(np.diff(model.pos_bounds_, axis=0)))


def time_scale(model) -> float:
    """The mean demo duration T (s) the model was fitted with."""
    scales = getattr(model, "scales_", None)
    return float(scales.time_scale if scales is not None else model.time_scale_)


def attractor(model):
    """The fitted goal ``(p*, q*)``."""
    return model.attractor_pos_, model.attractor_quat_


def goals(model, fraction, degrees, n, seed):
    """``n`` goals: the fitted one moved by ``fraction`` of the extent along seeded random
    directions (redrawn while the goal leaves the box scaled by 2) and turned by ``degrees``."""
    rng = np.random.default_rng(seed)
    p0, q0 = attractor(model)
    lo, hi = model.pos_bounds_
    centre, side = 0.5 * (lo + hi), hi - lo
    out = []
    while len(out) < n:
        for _ in range(1000):
            u = rng.normal(size=3)
            p = p0 + fraction * extent(model) * u / np.linalg.norm(u)
            if np.all(np.abs(p - centre) <= side):
                break
        else:
            return out
        axis = rng.normal(size=3)
        r = quat_from_rotvec(np.deg2rad(degrees) * axis / np.linalg.norm(axis))
        out.append((p, quat_multiply(r, q0)))
    return out


def recentred(model, pos, quat):
    """The rejected design: the systems re-centred on the new goal, the gates kept."""
    m = copy.deepcopy(model)
    m.attractor_pos_ = np.asarray(pos, dtype=float)
    m.attractor_quat_ = np.asarray(quat, dtype=float)
    m.move_ = None
    m._build_kernel()
    return m


def bent(d, delta, rotvec):
    """The demo bent to the new goal (module docstring)."""
    s = (d.t - d.t[0]) / (d.t[-1] - d.t[0])
    rt = s3_interpolate(np.array([1.0, 0.0, 0.0, 0.0]), quat_from_rotvec(rotvec), s)
    return d.pos + s[:, None] * delta, quat_multiply(rt, d.quat)


def score(fitted, moved, demos, goal):
    p_new, q_new = goal
    p0, q0 = attractor(fitted)
    delta = p_new - p0
    rotvec = rotvec_from_quat(quat_multiply(q_new, quat_conjugate(q0)))
    ext = extent(fitted)
    dt = float(np.median(np.diff(demos[0].t)))
    starts_p = np.stack([d.pos[0] for d in demos])
    starts_q = np.stack([d.quat[0] for d in demos])
    n = max(round(HORIZON_T * time_scale(fitted) / dt), max(d.n_samples for d in demos))
    r = rollout(moved, starts_p, starts_q, dt=dt, n_steps=n)
    pe = np.linalg.norm(r.pos[:, -1] - p_new, axis=1)
    qe = quat_half_angle_error(np.tile(q_new, (len(demos), 1)), r.quat[:, -1])
    reach = float(np.mean((pe <= POS_TOL * ext) & (qe <= QUAT_TOL)))
    dtw, qd = [], []
    for i, d in enumerate(demos):
        bp, bq = bent(d, delta, rotvec)
        m = d.n_samples
        dist, path = dtw_path(bp, r.pos[i, :m])
        dtw.append(dist / (m * ext))
        qd.append(float(np.mean(quat_half_angle_error(bq[path[:, 0]], r.quat[i, :m][path[:, 1]]))))
    l0, a0 = fitted.predict(starts_p, starts_q)
    l1, a1 = moved.predict(starts_p, starts_q)
    sl = np.maximum(np.linalg.norm(l0, axis=1), 1e-300)
    sa = np.maximum(np.linalg.norm(a0, axis=1), 1e-300)
    kept = np.hypot(np.linalg.norm(l1 - l0, axis=1) / sl, np.linalg.norm(a1 - a0, axis=1) / sa)
    return reach, 100.0 * float(np.mean(dtw)), float(np.median(qd)), float(np.median(kept))


def fit(kind, demos):
    cls = policies.SE3LPVDS if kind == "recentred" else getattr(policies, kind)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = cls().fit(demos)
    return model, time.perf_counter() - t0


def move(kind, model, goal):
    return recentred(model, *goal) if kind == "recentred" else model.with_attractor(*goal)


def curve(names, kinds, data, n_dirs) -> None:
    print(
        f"(a) curve: reach = share of starts within {POS_TOL:.0%} of the extent and "
        f"{QUAT_TOL} rad after {HORIZON_T:g} T; dtw % per sample of the extent against the bent "
        "demo; qdtw rad; kept = median relative change of the twist at the starts; "
        f"{n_dirs} directions per move (mean)"
    )
    summary: dict[tuple, list] = {}
    for name in names:
        demos = load(name, data)
        fitted = {}
        for kind in kinds:
            base = "SE3LPVDS" if kind == "recentred" else kind
            if base not in fitted:
                fitted[base] = fit(base, demos)[0]
        for kind in kinds:
            model = fitted["SE3LPVDS" if kind == "recentred" else kind]
            for k, (fraction, degrees) in enumerate(MOVES):
                rows = []
                for goal in goals(model, fraction, degrees, n_dirs, seed=1000 * k + 7):
                    rows.append(score(model, move(kind, model, goal), demos, goal))
                if not rows:
                    print(f"{name:22s} {kind:9s} move {fraction:4.2f} {degrees:4.0f} deg: no goal")
                    continue
                reach, dtw, qd, kept = np.mean(rows, axis=0)
                summary.setdefault((kind, fraction, degrees), []).append((reach, dtw, qd, kept))
                print(
                    f"{name:22s} {kind:9s} move {fraction:4.2f} {degrees:4.0f} deg  "
                    f"reach {reach:5.2f}  dtw % {dtw:6.3f}  qdtw {qd:.4f}  kept {kept:.3f}",
                    flush=True,
                )
    print(f"mean over the {len(names)} datasets:")
    for (kind, fraction, degrees), rows in summary.items():
        reach, dtw, qd, kept = np.mean(rows, axis=0)
        print(
            f"  {kind:9s} move {fraction:4.2f} {degrees:4.0f} deg  reach {reach:5.2f}  "
            f"dtw % {dtw:6.3f}  qdtw {qd:.4f}  kept {kept:.3f}  ({len(rows)} datasets)"
        )


def _best(fn, number, repeat):
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number


def cost(kinds, data) -> None:
    demos = load("openbox", data)
    print("(b) cost on openbox (fit once; with_attractor median of 5; predict interleaved)")
    rng = np.random.default_rng(0)
    for kind in [k for k in kinds if k != "recentred"]:
        fit(kind, demos)  # the first fit of a process compiles the kernels
        model, fit_s = fit(kind, demos)
        targets = goals(model, 0.2, 20.0, 5, seed=3)
        times = []
        for goal in targets:
            t0 = time.perf_counter()
            moved = model.with_attractor(*goal)
            times.append(time.perf_counter() - t0)
        move_s = statistics.median(times)
        lo, hi = model.pos_bounds_
        batch_p = 0.5 * (lo + hi) + rng.uniform(-1, 1, (50_000, 3)) * (hi - lo)
        batch_q = rng.normal(size=(50_000, 4))
        batch_q /= np.linalg.norm(batch_q, axis=1, keepdims=True)
        one_p, one_q = demos[0].pos[0].copy(), demos[0].quat[0].copy()
        cases = [("one state", one_p, one_q, 300, 7), ("batch 5e4 box", batch_p, batch_q, 1, 3)]
        warp = getattr(moved, "warp_", None)
        if warp is not None:
            from policies._move import support_poses

            sp, sq = support_poses(warp, 50_000, rng, batch_p, batch_q)
            cases.append(("batch 5e4 support", sp, sq, 1, 3))
        for m in (model, moved):  # compile and warm up
            for _, p, q, _, _ in cases:
                m.predict(p, q)
        print(
            f"  {kind}: fit {fit_s:.2f} s, with_attractor {move_s:.3f} s "
            f"(ratio {move_s / fit_s:.3f})"
        )
        for label, p, q, number, repeat in cases:
            ratios, t_fit, t_mov = [], [], []
            for _ in range(7):
                a = _best(lambda m=model, p=p, q=q: m.predict(p, q), number, repeat)
                b = _best(lambda m=moved, p=p, q=q: m.predict(p, q), number, repeat)
                ratios.append(b / a)
                t_fit.append(a)
                t_mov.append(b)
            print(
                f"    predict {label:18s} fitted {min(t_fit) * 1e6:10.1f} us  moved "
                f"{min(t_mov) * 1e6:10.1f} us  ratio {statistics.median(ratios):.3f}"
            )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--tasks", nargs="+", default=[*ROBOTASKS, *SIM])
    ap.add_argument("--models", nargs="+", default=["SE3LPVDS", "CLFSE3DS", "recentred"])
    ap.add_argument("--directions", type=int, default=2)
    ap.add_argument("--no-curve", action="store_true")
    ap.add_argument("--no-cost", action="store_true")
    args = ap.parse_args(argv)
    print(f"load average at start: {os.getloadavg()}")
    t0 = time.perf_counter()
    if not args.no_curve:
        curve(args.tasks, args.models, args.data, args.directions)
    if not args.no_cost:
        cost(args.models, args.data)
    print(f"load average at end: {os.getloadavg()}; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
