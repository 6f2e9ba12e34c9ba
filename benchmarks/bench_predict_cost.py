"""Cost of ``predict`` for every kind with a model file: the latency of one state, the
throughput of a batch of 5e4, and the peak memory a large batch adds, optionally against the
package in another source tree.

Usage::

    python -m benchmarks.bench_predict_cost [--compare-with CHECKOUT] [--rounds 7]
        [--memory [--no-speed]] [--kinds SE3LPVDS NODEPolicy ...]          (from the root)

Every model is fitted once, on the shipped BoxOpening demos (NODE: the default network, one
training iteration; its cost does not depend on the weights), and saved. ``--compare-with``
imports the packages of ``CHECKOUT`` (e.g. ``git archive <rev> | tar -x -C <dir>``) into this
same process beside this tree's (its modules are taken out of ``sys.modules`` under their
names once imported, so both sets live side by side; predict has no import inside it), and
each tree loads the saved files with its own code. The two trees then alternate ``--rounds``
times on the same model and the same states: the latency is the best of 7 repeats of 500
calls on one state, the throughput the best of 3 calls on 5e4 states near the demos, and the
ratios (this tree's time over the other's) are the medians over the rounds of each round's
ratio, so both trees see the same machine load.

``--memory``: the peak resident memory a call on 1e6 states (NODE) or 1e7 states (the LPV
kinds) adds to a fresh process per tree and kind (Linux: ``VmHWM`` after the call, reset to the
resident size ``VmRSS`` just before it through ``/proc/self/clear_refs``), with the states
already allocated. The load average is printed around the run.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("SE3LPVDS", "LPVDS", "QuaternionDS", "DecoupledSE3DS", "NODEPolicy")
PACKAGES = ("se3ds_gym", "policies", "baselines")
#: Batch of the memory figure, per kind.
MEMORY_STATES = {"NODEPolicy": 1_000_000}
MEMORY_STATES_LPV = 10_000_000
#: Centre of the states (the BoxOpening demos' region, m).
CENTRE = np.array([-0.06, 0.1, 1.05])

_MEMORY = r"""
import gc, json, sys, warnings
import numpy as np
warnings.simplefilter("ignore")
path, kind, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
if kind == "NODEPolicy":
    from baselines import NODEPolicy as cls
else:
    import policies
    cls = getattr(policies, kind)
model = cls.load(path)
rng = np.random.default_rng(0)


def states(b):
    pos = np.array([-0.06, 0.1, 1.05]) + rng.normal(scale=0.1, size=(b, 3))
    quat = rng.normal(size=(b, 4))
    return pos, quat / np.linalg.norm(quat, axis=1, keepdims=True)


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


def _classes() -> dict:
    baselines = importlib.import_module("baselines")
    policies = importlib.import_module("policies")
    out = {k: getattr(policies, k) for k in KINDS if k != "NODEPolicy"}
    out["NODEPolicy"] = baselines.NODEPolicy
    return out


def import_tree(tree: Path) -> dict:
    """The model classes of the packages in ``tree``, imported beside this tree's."""
    mine = {k: m for k, m in sys.modules.items() if k.split(".")[0] in PACKAGES}
    for k in mine:
        del sys.modules[k]
    sys.path.insert(0, str(tree))
    try:
        classes = _classes()
        if Path(sys.modules["policies"].__file__).resolve().parents[1] != tree.resolve():
            raise SystemExit(f"--compare-with: imported {sys.modules['policies'].__file__}")
    finally:
        sys.path.remove(str(tree))
        for k in [k for k in sys.modules if k.split(".")[0] in PACKAGES]:
            del sys.modules[k]
        sys.modules.update(mine)
    return classes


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


def _states(rng, b):
    pos = CENTRE + rng.normal(scale=0.1, size=(b, 3))
    quat = rng.normal(size=(b, 4))
    return pos, quat / np.linalg.norm(quat, axis=1, keepdims=True)


def _time(model, p, q, pb, qb) -> tuple[float, float]:
    single = min(timeit.repeat(lambda: model.predict(p, q), number=500, repeat=7)) / 500
    batch = []
    for _ in range(3):
        t0 = time.perf_counter()
        model.predict(pb, qb)
        batch.append(time.perf_counter() - t0)
    return single, min(batch)


def bench_speed(files, trees: dict, rounds: int, batch: int) -> None:
    print(f"predict: one state (best of 7 x 500 calls) and a batch of {batch} (best of 3), "
          f"{rounds} rounds")  # fmt: skip
    rng = np.random.default_rng(0)
    (p,), (q,) = _states(rng, 1)
    pb, qb = _states(rng, batch)
    for kind, path in files.items():
        models = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for name, classes in trees.items():
                models[name] = classes[kind].load(path)
                models[name].predict(pb[:1000], qb[:1000])  # warm-up: the compiled kernels
        figures = {name: [] for name in trees}
        for _ in range(rounds):
            for name, model in models.items():
                figures[name].append(_time(model, p, q, pb, qb))
        line = f"  {kind:15s}"
        for name, fig in figures.items():
            single = min(f[0] for f in fig)
            rate = batch / min(f[1] for f in fig)
            line += f" {name}: {single * 1e6:6.1f} us, {rate:9.3g} states/s;"
        if len(trees) == 2:
            (a, fa), (b, fb) = figures.items()
            r1 = statistics.median(x[0] / y[0] for x, y in zip(fa, fb, strict=True))
            r2 = statistics.median(x[1] / y[1] for x, y in zip(fa, fb, strict=True))
            line += f" time ratio {a}/{b}: one state {r1:.3f}, batch {r2:.3f}"
        print(line, f"(load {_load()})", flush=True)


def bench_memory(files, roots: dict) -> None:
    print("peak resident memory a predict call adds (VmHWM - VmRSS before, states allocated)")
    for kind, path in files.items():
        n = MEMORY_STATES.get(kind, MEMORY_STATES_LPV)
        line = f"  {kind:15s} {n:.0e} states:"
        for name, tree in roots.items():
            env = dict(os.environ, PYTHONPATH=str(tree))
            out = subprocess.run(
                [sys.executable, "-c", _MEMORY, str(path), kind, str(n)],
                check=True, env=env, cwd=tree, capture_output=True, text=True,
            )  # fmt: skip
            m = json.loads(out.stdout.strip().splitlines()[-1])
            line += f" {name}: +{m['added_mib']:6.0f} MiB (over {m['baseline_mib']:.0f} MiB);"
        print(line, flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compare-with", type=Path, metavar="CHECKOUT")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--batch", type=int, default=50_000)
    ap.add_argument("--memory", action="store_true")
    ap.add_argument("--no-speed", action="store_true", help="only the memory figures")
    ap.add_argument("--kinds", nargs="*", default=list(KINDS), choices=KINDS)
    args = ap.parse_args(argv)
    roots = {"this": ROOT}
    if args.compare_with is not None:
        roots["other"] = args.compare_with.resolve()
        if not (roots["other"] / "policies" / "_kernels.py").is_file():
            raise SystemExit(f"--compare-with: no policies/_kernels.py in {roots['other']}")
    print(f"trees: {', '.join(f'{k} = {v}' for k, v in roots.items())}; load {_load()}")
    trees = {"this": None}
    if "other" in roots:
        trees["other"] = import_tree(roots["other"])
    trees["this"] = _classes()
    with tempfile.TemporaryDirectory(prefix="bench-predict-") as tmp:
        files = fit_models(Path(tmp), args.kinds)
        if not args.no_speed:
            bench_speed(files, trees, args.rounds, args.batch)
        if args.memory:
            bench_memory(files, roots)
    print(f"load average at the end {_load()}")


if __name__ == "__main__":
    main()
