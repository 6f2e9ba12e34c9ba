"""How CLFSE3DS's fixed design choices are chosen: leave-one-task-out over eight datasets.

Usage::

    python -m benchmarks.bench_clf_defaults [--data DIR] [--out DIR] [--workers N]   (from the root)

The datasets are the four RoboTasks9 tasks in ``--data`` and the four simulated datasets shipped
in the package. Each candidate (a set of values of the constants in :mod:`policies.clf.fit` and
:mod:`policies.clf.selection`, listed in :data:`CANDIDATES`) is fitted on every dataset and
scored offline in two scenarios: reproducing each demo from its start (``initial``) and
reproducing each demo with a model fitted on the others (``heldout``), by the DTW of the
positions (mean over demos) and the time-aligned quaternion error (median over demos), each
divided by the same figure of SE3LPVDS (the paper's model, default settings). A candidate's score
on a dataset is the mean of the four ratios.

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
#: The candidates: name -> {"module.CONSTANT": value}; "default" is the shipped setting.
CANDIDATES = {
    "default": {},
    "along-flow 10": {"policies.clf.fit.ALONG_FLOW": 10.0},
    "along-flow 1000": {"policies.clf.fit.ALONG_FLOW": 1000.0},
    "orientation paths 1.5": {"policies.clf.selection.ORIENTATION_PATHS": 1.5},
    "orientation paths 4": {"policies.clf.selection.ORIENTATION_PATHS": 4.0},
    "narrow steps 0.5": {"policies.clf.selection.NARROW_STEPS": 0.5},
    "narrow steps 1.2": {"policies.clf.selection.NARROW_STEPS": 1.2},
}
REFERENCE = "SE3LPVDS"


def _datasets(data_dir: Path) -> list[str]:
    return [*(t for t in RT9_TASKS if (data_dir / f"{t}.npy").is_file()), *SIM_ENVS]


def _load(name: str, data_dir: Path):
    from se3ds_gym import load_robotasks9
    from se3ds_gym.envs import load_default_demos

    if name in SIM_ENVS:
        return load_default_demos(f"se3ds_gym/{name}-v0")
    return load_robotasks9(data_dir, name)


def _job(item):
    """Fit one candidate (or the reference) on a dataset (all demos, or all but one) and roll out
    the demos it is scored on: ``(dataset, left_out, [(dtw, quat_error), ...])``."""
    candidate, name, left_out, data_dir = item
    warnings.simplefilter("ignore")
    from policies import CLFSE3DS, SE3LPVDS
    from se3ds_gym import dtw_distance, quat_error, rollout

    for key, value in ({} if candidate == REFERENCE else CANDIDATES[candidate]).items():
        module, attr = key.rsplit(".", 1)
        setattr(importlib.import_module(module), attr, value)
    demos = _load(name, data_dir)
    train = [d for i, d in enumerate(demos) if i != left_out]
    model = (SE3LPVDS() if candidate == REFERENCE else CLFSE3DS()).fit(train)
    out = []
    for i in range(len(demos)) if left_out is None else [left_out]:
        d = demos[i]
        r = rollout(
            model, d.pos[0], d.quat[0], dt=float(np.median(np.diff(d.t))), n_steps=d.n_samples
        )
        n = min(r.pos.shape[1], d.n_samples)
        out.append((dtw_distance(r.pos[0, :n], d.pos[:n]), quat_error(d.quat[:n], r.quat[0, :n])))
    return name, left_out, out


def run_candidate(candidate: str, data_dir: Path, out_dir: Path, workers: int) -> dict:
    """``{dataset: {"initial": [[dtw, quat], ...], "heldout": [...]}}``, cached in ``out_dir``."""
    path = out_dir / f"{candidate.replace(' ', '_')}.json"
    if path.is_file():
        return json.loads(path.read_text())["results"]
    items = []
    for name in _datasets(data_dir):
        n = len(_load(name, data_dir))
        items += [(candidate, name, None, data_dir)] + [
            (candidate, name, i, data_dir) for i in range(n)
        ]
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        res = pool.map(_job, items)
    results: dict = {}
    for name, left_out, rows in res:
        key = "initial" if left_out is None else "heldout"
        results.setdefault(name, {"initial": [], "heldout": []})[key] += [
            list(map(float, r)) for r in rows
        ]
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"candidate": candidate, "results": results}))
    tmp.replace(path)
    return results


def figures(results: dict, name: str) -> np.ndarray:
    """``[initial DTW, heldout DTW, initial quat, heldout quat]`` of a dataset (task scores)."""
    ini, ho = np.array(results[name]["initial"]), np.array(results[name]["heldout"])
    return np.array([ini[:, 0].mean(), ho[:, 0].mean(), np.median(ini[:, 1]), np.median(ho[:, 1])])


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
    print("score per candidate (mean of the ratios to SE3LPVDS of initial DTW, heldout DTW, "
          "initial quat, heldout quat; lower is better), datasets " + ", ".join(names))  # fmt: skip
    for c in CANDIDATES:
        row = " ".join(f"{score[c][n]:.3f}" for n in names)
        print(f"  {c:24s} {row}   mean {np.mean(list(score[c].values())):.4f}")
    print("leave one dataset out: the candidate chosen on the other seven, and the held-out "
          "dataset's figures under it (initial DTW / quat, heldout DTW / quat; SE3LPVDS's heldout "
          "in brackets):")  # fmt: skip
    for n in names:
        f, r = figures(candidates[held_out[n]], n), figures(reference, n)
        print(f"  {n:22s} {held_out[n]:24s} {f[0]:.4g} / {f[2]:.3f}, {f[1]:.4g} / {f[3]:.3f} "
              f"({r[1]:.4g} / {r[3]:.3f})")  # fmt: skip
    print(f"chosen on all eight: {chosen}")


if __name__ == "__main__":
    main()
