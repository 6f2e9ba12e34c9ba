"""Cost and stability of CLFSE3DS: predict latency and throughput, fit time (with and without
its certificate), the sampled certificate and the convergence from random starts.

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

from benchmarks import bench_policy_speed as speed
from policies import CLFSE3DS, check_clf_certificate, check_convergence
from se3ds_gym import load_robotasks9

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
    if not (checkout / "policies" / "clf_se3ds.py").is_file():
        raise SystemExit(f"--compare-with: no policies/clf_se3ds.py in {checkout}")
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


def bench_stability(data, skip_convergence: bool, overrides: dict) -> None:
    print("certificate (20 000 sampled poses and their -q) and 1000 random starts (box x2, "
          "uniform S^3, Euler at the demo step, 10x the mean demo duration):")  # fmt: skip
    for task, demos in data.items():
        m = CLFSE3DS(**overrides).fit(demos)
        r = check_clf_certificate(m, random_state=1)
        line = (f"  {task:22s} passed {r.passed}, worst Vdot/V {r.worst_rate:.3g} 1/s "
                f"(bound {-0.5 * r.min_rate:.3g}), Euler-step increases {r.n_step_increases}, "
                f"worst step ratio {r.worst_step_ratio:.6f}")  # fmt: skip
        if not skip_convergence:
            c = check_convergence(m, n_starts=1000)
            line += f"; converged {100 * c.frac_converged:.1f} %, slowest {c.max_time:.1f} s"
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
