"""Cost and stability of CLFSE3DS: predict latency and throughput, fit time (with and without
its certificate), the sampled certificate, the continuous-time decrease at 1e5 sampled poses,
and the convergence from 1000 random starts within the guaranteed time (also for the looping
demonstrations of ``tests/policy_synthetic.py``).

Usage::

    python -m benchmarks.bench_clf_se3ds [--data DIR] [--skip-convergence] [--set NAME=VALUE ...]
        [--compare-with CHECKOUT [--rounds N]]                              (from the root)

Every figure is measured in this one run and printed with its target ratio; the machine is
shared, so the load average is printed too. Times are wall-clock (``time.perf_counter``; for
the single-state latency the best of several repeats), after a warm-up that loads the compiled
kernels. ``--compare-with`` times predict also with the package in another source tree (e.g.
``git archive <rev> | tar -x -C <dir>``), on the same fitted model (through its model file) and
the same states, alternating between the two ``--rounds`` times, then stops (a tree that
cannot read this tree's model file fits the same hyperparameters on the same demos instead).
``--set`` gives a hyperparameter of every model fitted (a Python literal, e.g.
``--set prior='"se3lpvds-wide"'``; repeatable).
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import bench_policy_speed as speed
from policies import CLFSE3DS, check_clf_certificate
from policies.clf.guarantee import POS_TOL_FRACTION, QUAT_TOL
from se3ds_gym import integrate_pose, load_robotasks9
from se3ds_gym.quaternion import quat_normalize

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "robotasks9"


def bench_predict(model, demos) -> None:
    speed.bench_predict(
        model,
        demos,
        n_single=500,
        batch=50_000,
        batch_target=5e5,
        detail=f"{len(model.samples_)} samples",
    )


_OTHER = """
import json, sys
from benchmarks import bench_clf_se3ds
from policies import CLFSE3DS
from se3ds_gym import ModelFileError, load_robotasks9
demos = next(iter(load_robotasks9(sys.argv[2]).values()))
try:
    model = CLFSE3DS.load(sys.argv[1])
except ModelFileError as exc:
    print(f"  (cannot read the model file: {exc}; fitting the same hyperparameters)")
    model = CLFSE3DS(**json.loads(sys.argv[3])).fit(demos)
bench_clf_se3ds.bench_predict(model, demos)
"""


def compare_with(
    model, demos, data_dir: Path, checkout: Path, rounds: int, overrides: dict
) -> None:
    """Predict's cost here and with the package in ``checkout``, alternately, on ``model``."""
    checkout = checkout.resolve()
    if not any((checkout / "policies" / f).exists() for f in ("clf", "clf_se3ds.py")):
        raise SystemExit(f"--compare-with: no CLFSE3DS in {checkout}/policies")
    env = dict(os.environ, PYTHONPATH=str(checkout))
    with tempfile.TemporaryDirectory(prefix="bench-clf-") as tmp:
        path = model.save(Path(tmp) / "model.npz")
        for r in range(rounds):
            print(f"round {r + 1}, this tree (load average {speed._load()}):", flush=True)
            bench_predict(model, demos)
            print(f"round {r + 1}, {checkout} (load average {speed._load()}):", flush=True)
            subprocess.run(
                [sys.executable, "-c", _OTHER, str(path), str(data_dir), json.dumps(overrides)],
                check=True,
                env=env,
                cwd=checkout,
            )


def bench_fit(data, overrides: dict) -> None:
    print(f"fit time per task ({overrides or 'defaults'}, all 9 demos):")
    for task, demos in data.items():
        t0 = time.perf_counter()
        CLFSE3DS(**{**overrides, "certify": False}).fit(demos)
        t_fit = time.perf_counter() - t0
        t0 = time.perf_counter()
        m = CLFSE3DS(**overrides).fit(demos)
        t_all = time.perf_counter() - t0
        print(f"  {task:22s} {t_fit:6.3f} s without the certificate, {t_all:6.3f} s with it "
              f"(target <= 1 s, ratio {t_all:.2f}); n_params {m.n_params_}")  # fmt: skip
    print(f"  load average {speed._load()}")


def _rollout_check(model, n_starts: int, seed: int):
    """Euler rollouts at the model's step from starts in the demos' box scaled by 2 with uniform
    orientations, for the guaranteed number of steps: the share within the guarantee's
    tolerances, the slowest time (s), and the number of steps at which ``V`` rose."""
    rng = np.random.default_rng(seed)
    lo, hi = model.pos_bounds_
    pos = 0.5 * (lo + hi) + rng.uniform(-1, 1, (n_starts, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(n_starts, 4)))
    s, g = model.scales_, model.guarantee_
    v = model.lyapunov_value(pos, quat)
    done = np.full(n_starts, -1)
    rises = 0
    for k in range(g.n_steps):
        lin, ang = model.predict(pos, quat)
        pos, quat = integrate_pose(pos, quat, lin, ang, s.dt)
        v1 = model.lyapunov_value(pos, quat)
        rises += int(np.sum(v1 > v))
        v = v1
        pe = np.linalg.norm(pos - model.attractor_pos_, axis=1)
        qe = np.arccos(np.clip(np.abs(quat @ model.attractor_quat_), 0.0, 1.0))
        inside = (pe <= POS_TOL_FRACTION * s.extent) & (qe <= QUAT_TOL)
        done[(done < 0) & inside] = k + 1
        if np.all(done > 0):
            break
    return float(np.mean(done > 0)), float(done.max() * s.dt), rises


def _decrease_check(model, n: int, seed: int):
    """``Vdot < 0`` at ``n`` poses (box x2, uniform S^3 and near the samples) away from the
    attractor (``V > 1e-12 V_max``): the number of poses where it fails."""
    from policies.clf.certificate import _vdot

    rng = np.random.default_rng(seed)
    lo, hi = model.pos_bounds_
    pos = 0.5 * (lo + hi) + rng.uniform(-1, 1, (n, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(n, 4)))
    v0 = model.lyapunov_value(pos, quat)
    lin, ang = model.predict(pos, quat)
    vdot = _vdot(model, pos, quat, lin, ang, v0)
    away = v0 > 1e-12 * np.exp(model.guarantee_.log_v_max)
    return int(np.sum(vdot[away] >= 0)), int(np.sum(away))


def bench_stability(data, skip_convergence: bool, overrides: dict) -> None:
    print("certificate (its own 25 000 sampled poses and their -q), Vdot < 0 at 1e5 more poses, "
          "and 1000 random starts (box x2, uniform S^3, Euler at the demo step) within the "
          "guaranteed time (within 1 % of the extent and 0.05 rad):")  # fmt: skip
    for task, demos in data.items():
        m = CLFSE3DS(**overrides).fit(demos)
        r = m.certificate_ or check_clf_certificate(m)
        bad, n_away = _decrease_check(m, 100_000, seed=1)
        t_g = m.guarantee_.convergence_time_s
        line = (f"  {task:22s} passed {r.passed}, worst Vdot/(c V) {r.worst_rate:.3g} and step "
                f"(V'-V)/(c dt V) {r.worst_step_ratio:.3g} (bounds -1); Vdot >= 0 at {bad} of "
                f"{n_away}; guaranteed {t_g:.1f} s = "
                f"{t_g / m.scales_.time_scale:.1f} T")  # fmt: skip
        if not skip_convergence:
            frac, slowest, rises = _rollout_check(m, 1000, seed=2)
            line += (f"; converged {100 * frac:.1f} %, slowest {slowest:.1f} s "
                     f"({slowest / m.scales_.time_scale:.2f} T), V rose at {rises} "
                     "steps")  # fmt: skip
        print(line, flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--skip-convergence", action="store_true")
    ap.add_argument("--compare-with", type=Path, metavar="CHECKOUT")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set: expected NAME=VALUE, got {item!r}")
        try:
            overrides[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise SystemExit(f"--set {name}: {value!r} is not a Python literal") from None
    data = load_robotasks9(args.data)
    if not args.skip_convergence:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from policy_synthetic import loop_demos

        data["loop demos (synthetic)"] = loop_demos()
    first = next(iter(data.values()))
    t0 = time.perf_counter()
    model = CLFSE3DS(**overrides).fit(first)
    print(f"first fit in this process (loads the compiled kernels): "
          f"{time.perf_counter() - t0:.2f} s; load average {speed._load()}")  # fmt: skip
    if args.compare_with is not None:
        compare_with(model, first, args.data, args.compare_with, args.rounds, overrides)
        return
    bench_predict(model, first)
    bench_fit(data, overrides)
    bench_stability(data, args.skip_convergence, overrides)


if __name__ == "__main__":
    main()
