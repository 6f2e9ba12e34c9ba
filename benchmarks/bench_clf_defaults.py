"""How CLFSE3DS's fixed design choices are chosen: leave-one-task-out over eight datasets.

Usage::

    python -m benchmarks.bench_clf_defaults [--data DIR] [--out DIR] [--workers N]   (from the root)

The datasets are the four RoboTasks9 tasks in ``--data`` and the four simulated datasets shipped
in the package. Each candidate (a set of values of the constants in :mod:`policies.clf.fit` and
:mod:`policies.clf.selection`, listed in :data:`CANDIDATES`) is evaluated on every dataset by
the offline comparison of ``se3ds-eval`` (:func:`se3ds_gym.evaluation.run_comparison`, seed 0)
in the four scenarios ``initial``, ``unmodeled``, ``perturbed`` and ``heldout-demo``, by the
task scores (DTW of the positions, mean over demos; time-aligned quaternion error, median over
demos), each divided by the same figure of SE3LPVDS (the paper's model, default settings). A
candidate's score on a dataset is the mean of the eight ratios.

Protocol: for each dataset held out, the candidate with the best mean score on the other seven
is chosen, and the held-out dataset's figures under that choice are printed (they were not used
to choose it). The default is the candidate with the best mean score on all eight. Results are
cached per candidate in ``--out`` (JSON), so a run can be resumed or extended.
"""

from __future__ import annotations

import argparse
import importlib
import json
import multiprocessing as mp
import warnings
from pathlib import Path

import numpy as np

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "robotasks9"
RT9_TASKS = ("openbox", "bottle2shelf", "platestandingtolying", "pouring")
SIM_ENVS = ("BoxOpening", "Pouring", "BookShelving", "PlateMoving")
SCENARIOS = ("initial", "unmodeled", "perturbed", "heldout-demo")
#: The candidates: name -> {"module.CONSTANT": value}; "default" is the shipped setting.
CANDIDATES = {
    "default": {},
    "narrow steps 0.3": {"policies.clf.selection.NARROW_STEPS": 0.3},
    "narrow steps 0.5": {"policies.clf.selection.NARROW_STEPS": 0.5},
    "far pull radius 0.16": {"policies.clf.fit.FAR_PULL_RADIUS": 0.16},
    "far pull radius 0.32": {"policies.clf.fit.FAR_PULL_RADIUS": 0.32},
    "orientation paths 2.5": {"policies.clf.selection.ORIENTATION_PATHS": 2.5},
}
REFERENCE = "SE3LPVDS"


def _datasets(data_dir: Path) -> list[str]:
    return [*(t for t in RT9_TASKS if (data_dir / f"{t}.npy").is_file()), *SIM_ENVS]


def _job(item):
    """Evaluate one candidate (or the reference) on one dataset: ``(dataset, {scenario: [DTW,
    quat]})``, the task scores."""
    candidate, name, data_dir = item
    warnings.simplefilter("ignore")
    for key, value in ({} if candidate == REFERENCE else CANDIDATES[candidate]).items():
        module, attr = key.rsplit(".", 1)
        setattr(importlib.import_module(module), attr, value)
    from se3ds_gym.evaluation import (
        check_policies,
        env_sources,
        robotasks9_sources,
        run_comparison,
    )

    if name in SIM_ENVS:
        sources = env_sources([f"se3ds_gym/{name}-v0"])
    else:
        sources = robotasks9_sources(data_dir, [name])
    policy = "se3-lpvds" if candidate == REFERENCE else "clf-se3ds"
    comp = run_comparison(sources, check_policies([policy]), scenarios=list(SCENARIOS))
    out = {s.scenario: [float(s.dtw), float(s.quat_error)] for s in comp.task_scores()}
    return name, out


def run_candidate(candidate: str, data_dir: Path, out_dir: Path, workers: int) -> dict:
    """``{dataset: {scenario: [DTW, quat error]}}``, cached in ``out_dir``."""
    path = out_dir / f"{candidate.replace(' ', '_')}.json"
    if path.is_file():
        return json.loads(path.read_text())["results"]
    items = [(candidate, name, data_dir) for name in _datasets(data_dir)]
    with mp.get_context("spawn").Pool(workers) as pool:
        results = dict(pool.map(_job, items))
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"candidate": candidate, "results": results}))
    tmp.replace(path)
    return results


def figures(results: dict, name: str) -> np.ndarray:
    """The eight task scores of a dataset: DTW then quaternion error, scenario by scenario."""
    return np.array([v for sc in SCENARIOS for v in results[name][sc]])


def select(candidates: dict, reference: dict, names: list[str]) -> tuple[dict, str, dict]:
    """The scores ``{candidate: {dataset: score}}``, the candidate chosen on all datasets, and
    for each held-out dataset the candidate chosen on the others."""
    ref = {n: figures(reference, n) for n in names}
    score = {
        c: {n: float(np.mean(figures(res, n) / ref[n])) for n in names}
        for c, res in candidates.items()
    }

    def best(on):
        return min(score, key=lambda c: (np.mean([score[c][n] for n in on]), c != "default"))

    held_out = {n: best([m for m in names if m != n]) for n in names}
    return score, best(names), held_out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--out", type=Path, default=Path("results") / "clf-defaults")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    names = _datasets(args.data)
    reference = run_candidate(REFERENCE, args.data, args.out, args.workers)
    candidates = {c: run_candidate(c, args.data, args.out, args.workers) for c in CANDIDATES}
    score, chosen, held_out = select(candidates, reference, names)
    print("score per candidate (mean of the eight ratios to SE3LPVDS: DTW and quaternion "
          f"error in {', '.join(SCENARIOS)}; lower is better), datasets "
          + ", ".join(names))  # fmt: skip
    for c in CANDIDATES:
        row = " ".join(f"{score[c][n]:.3f}" for n in names)
        print(f"  {c:24s} {row}   mean {np.mean(list(score[c].values())):.4f}")
    print("leave one dataset out: the candidate chosen on the other seven, and the held-out "
          f"dataset's DTW / quaternion error under it in {', '.join(SCENARIOS)} (SE3LPVDS's in "
          "brackets):")  # fmt: skip
    for n in names:
        f, r = candidates[held_out[n]][n], reference[n]
        row = ", ".join(f"{f[sc][0]:.4g} / {f[sc][1]:.3f} ({r[sc][0]:.4g} / {r[sc][1]:.3f})"
                        for sc in SCENARIOS)  # fmt: skip
        print(f"  {n:22s} {held_out[n]:24s} {row}")
    print(f"chosen on all eight: {chosen}")


if __name__ == "__main__":
    main()
