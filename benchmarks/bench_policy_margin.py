"""What SE3LPVDS's guarantees promise for the random-start convergence bound, and what
delivering it costs in accuracy: a larger margin, or the convergence-horizon floor (the default).

The certificate gives ``V_b(t) <= V_b(0) exp(-2 r t)`` per block (``V_p = e^T P_p e``,
``V_q = x^T P_q x``, ``r = stability_margin / T``). A start in the demos' bounding box scaled by
2 (the largest ``V_p`` is at a corner) is within the position tolerance (``0.005`` times the
largest box side) once ``V_p <= lambda_min(P_p) tol^2``, and a start anywhere on S^3
(``|x| <= pi / 2``) within 0.01 rad once ``V_q <= lambda_min(P_q) 0.01^2``, so the guarantee
alone bounds the time to converge by ``ln(V_max / V_tol) / (2 r)`` (the starts and
tolerances of :mod:`policies._horizon`). The
script prints that bound for each task and the rate ``r T`` at which it equals the 10 T budget
of ``check_convergence``, and the bound the default ``convergence_horizon`` guarantees
(:mod:`policies._horizon`). Then, for the margin alone (``convergence_horizon=None``) at each
margin given and for the defaults, the mean over tasks of the offline ``initial``,
``unmodeled``, ``perturbed`` and ``heldout-demo`` scores (DTW in cm over the 1000 samples /
quaternion error in rad) and the slowest of 1000 random starts.

    python -m benchmarks.bench_policy_margin [--data DIR] [--margins 0.1,0.6]   (from the root)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from policies import SE3LPVDS, check_convergence
from policies._horizon import _limits, guaranteed_time
from se3ds_gym import load_robotasks9
from se3ds_gym.evaluation import evaluate_heldout, evaluate_offline
from se3ds_gym.evaluation.registry import resolve_policy

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "robotasks9"
HORIZON = 10.0  # check_convergence's budget, in mean demo durations


def guarantee(model) -> tuple[float, float]:
    """(time bound in T at the model's margin, rate r T that makes it HORIZON), worst block:
    ``ln(V_max / V_tol) / (2 r)`` with the starts and tolerances of :mod:`policies._horizon`."""
    logs = []
    for p, block in ((model.P_pos_, "position"), (model.P_quat_, "orientation")):
        v_max, v_tol = _limits(p, model.pos_bounds_, model.attractor_pos_, block)
        logs.append(np.log(v_max / v_tol))
    worst = max(logs)
    return worst / (2.0 * model.stability_margin), worst / (2.0 * HORIZON)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--margins", default="0.1,0.6")
    args = ap.parse_args(argv)
    data = load_robotasks9(args.data)
    margins = [float(m) for m in args.margins.split(",")]
    for task, demos in data.items():
        model = SE3LPVDS().fit(demos)
        bound, needed = guarantee(model)
        floor = guaranteed_time(
            model.floor_,
            p_pos=model.P_pos_,
            p_quat=model.P_quat_,
            pos_bounds=model.pos_bounds_,
            attractor_pos=model.attractor_pos_,
        )
        floor_t = floor / model.time_scale_
        print(f"{task:22s} margin {model.stability_margin:g} alone: guaranteed <= {bound:.0f} T; "
              f"r T >= {needed:.2f} guarantees {HORIZON:g} T; convergence_horizon "
              f"{model.convergence_horizon:g}: guaranteed <= {floor_t:.2f} T")  # fmt: skip
    settings = [(f"stability_margin {m:g}, no horizon", dict(stability_margin=m,
                 convergence_horizon=None)) for m in margins]  # fmt: skip
    settings.append(("defaults (horizon floor)", {}))
    scenarios = ["initial", "unmodeled", "perturbed"]
    for label, params in settings:
        spec = resolve_policy("se3-lpvds").with_params(**params)
        scores = {name: [] for name in [*scenarios, "heldout-demo"]}
        slowest = []
        for task, demos in data.items():
            model = spec.make().fit(demos)
            eps = evaluate_offline(
                model, demos, policy_name="se3-lpvds", task=task, scenarios=scenarios
            )
            held, _ = evaluate_heldout(spec, demos, task=task)
            groups = {name: [e for e in eps if e.scenario == name] for name in scenarios}
            groups["heldout-demo"] = held
            for name, e in groups.items():
                scores[name].append(
                    (np.mean([x.dtw for x in e]), np.median([x.quat_error for x in e]))
                )
            slowest.append(check_convergence(model, n_starts=1000).max_time / model.time_scale_)
        line = ", ".join(
            f"{name} {np.mean([s[0] for s in v]):.0f} / {np.mean([s[1] for s in v]):.4f}"
            for name, v in scores.items()
        )
        print(f"{label}: {line}; slowest random start {max(slowest):.2f} T")


if __name__ == "__main__":
    main()
