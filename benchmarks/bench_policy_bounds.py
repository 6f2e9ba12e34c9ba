"""How local must a first-order flow be to reach the accuracy targets of bench_policy_accuracy?

A reference, not a policy: a Nadaraya-Watson (Gaussian-kernel) regression of the demonstrated
velocities on the state, with no stability guarantee, rolled out with the protocol of
``bench_policy_accuracy``. The state is ``[p, w * chart(q)]`` (``w`` in position units per rad,
``chart`` the tangent coordinates at the attractor), the bandwidth ``h`` is in position units;
velocity targets are those of the policies (Savitzky-Golay 0.3 s, forward differences; angular
velocity from the smoothed quaternions). A small ``h`` with a large ``w`` replays each
demonstration from its own start (memorisation); the mixture-gated LPV-DS is a far smoother
flow than any of these.

Usage::

    python -m benchmarks.bench_policy_bounds [--data DIR] [--pairs h,w h,w ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from benchmarks.bench_policy_accuracy import DEFAULT_DATA, evaluate_task
from policies._chart import chart
from se3ds_gym import demo_attractor, load_robotasks9, smooth_savgol, with_velocities


class NadarayaWatsonFlow:
    """Kernel regression of the twist on ``[p, w chart(q)]`` over the k nearest samples."""

    n_components_ = 0

    def __init__(self, bandwidth: float, orientation_scale: float, k: int = 30):
        self.bandwidth, self.orientation_scale, self.k = bandwidth, orientation_scale, k

    def fit(self, demos):
        demos = [with_velocities(smooth_savgol(d, 31)) for d in demos]
        self.q_att = demo_attractor(demos)[1]
        pos = np.concatenate([d.pos for d in demos])
        quat = np.concatenate([d.quat for d in demos])
        self.twist = np.concatenate([d.twist for d in demos])
        self.tree = cKDTree(self._features(pos, quat))
        self.n_params_ = int(self.twist.size + 7 * len(pos))
        return self

    def _features(self, pos, quat):
        return np.concatenate([pos, self.orientation_scale * chart(self.q_att, quat)], axis=1)

    def predict(self, pos, quat):
        pos, quat = np.atleast_2d(pos), np.atleast_2d(quat)
        dist, idx = self.tree.query(self._features(pos, quat), self.k)
        w = np.exp(-0.5 * (dist / self.bandwidth) ** 2 + 0.5 * (dist[:, :1] / self.bandwidth) ** 2)
        w /= w.sum(axis=1, keepdims=True)
        tw = np.einsum("bk,bkd->bd", w, self.twist[idx])
        return tw[:, :3], tw[:, 3:]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--pairs", nargs="*", default=["3,0", "0.3,0", "1,10", "1,30", "1,100",
                                                  "0.3,100"])  # fmt: skip
    args = ap.parse_args(argv)
    data = load_robotasks9(args.data)
    print("Nadaraya-Watson flow (no stability): mean over tasks of DTW, quat err, along DTW")
    for pair in args.pairs:
        h, w = (float(v) for v in pair.split(","))
        rows = [evaluate_task(NadarayaWatsonFlow(h, w), demos) for demos in data.values()]
        per = " ".join(f"{r['dtw']:.0f}" for r in rows)
        print(f"  h = {h:4g}, w = {w:5g}: DTW {np.mean([r['dtw'] for r in rows]):6.0f} "
              f"({per}), quat err {np.mean([r['quat'] for r in rows]):.4f}, "
              f"along DTW {np.mean([r['quat_dtw'] for r in rows]):.4f}")  # fmt: skip


if __name__ == "__main__":
    main()
