"""Stability of the fitted policies on the RoboTasks9 tasks (target: every start converges).

For each task: :func:`policies.check_stability` (constraint eigenvalues, Lyapunov decrease at
sampled states on both covers) and :func:`policies.check_convergence` from 1000 random starts
(positions uniform in the demos' bounding box scaled 2x about its centre, orientations uniform on
SO(3), i.e. on both covers); a start converges when it is within 0.5 % of the demos' extent and
0.01 rad of the attractor within 10x the mean demo duration.

Usage::

    python -m benchmarks.bench_policy_stability [--data DIR] [--starts N]
        [--model SE3LPVDS|LPVDS|QuaternionDS|DecoupledSE3DS]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import policies
from policies import check_convergence, check_stability
from se3ds_gym import load_robotasks9

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "robotasks9"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--starts", type=int, default=1000)
    ap.add_argument("--model", default="SE3LPVDS")
    args = ap.parse_args(argv)
    cls = getattr(policies, args.model)
    data = load_robotasks9(args.data)
    print(f"model {args.model}, {args.starts} random starts per task")
    all_ok = True
    for task, demos in data.items():
        m = cls().fit(demos)
        rep = check_stability(m, n_states=20000)
        t0 = time.perf_counter()
        conv = check_convergence(m, n_starts=args.starts, random_state=0)
        dt = time.perf_counter() - t0
        blocks = [b for b in (rep.position, rep.orientation) if b is not None]
        print(
            f"{task:22s} certificate {'ok' if rep.passed else 'FAILED'}: max eig "
            f"{max(b.max_constraint_eig for b in blocks):.3g} 1/s, worst sampled dV/dt / V "
            f"{max(b.worst_rate for b in blocks):.3g} 1/s over {rep.n_states} states; "
            f"converged {100 * conv.frac_converged:.1f} % within {conv.horizon:.0f} s "
            f"(slowest {conv.max_time:.1f} s, ratio {conv.max_time / conv.horizon:.2f}) "
            f"[{dt:.0f} s]"
        )
        all_ok = all_ok and rep.passed and conv.frac_converged == 1.0
    print(f"all tasks: {'100 % converged, certificates hold' if all_ok else 'NOT MET'}; "
          f"load average {tuple(round(x, 2) for x in os.getloadavg())}")  # fmt: skip


if __name__ == "__main__":
    main()
