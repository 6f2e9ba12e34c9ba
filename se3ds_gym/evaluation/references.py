"""Reference points computed from the demonstrations alone (no learning).

For a task, with the metrics of :mod:`se3ds_gym.metrics` and the authors' aggregation (DTW:
mean over demos; quaternion error: median over demos):

- ``medoid``: the best single real demo used as the reproduction of every demo of the task
  (itself included); the DTW and the quaternion-error scores each take their own best demo.
- ``mean trajectory``: the time-wise mean of the demos (positions averaged, orientations
  averaged on one hemisphere and normalised) as the reproduction of every demo; only when all
  demos have the same number of samples.

A policy reproducing from each demo's own start (the ``initial`` scenario) can beat both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.metrics import dtw_distance, quat_error

__all__ = ["DataReference", "data_references"]


@dataclass(frozen=True)
class DataReference:
    """Scores of one data-only reference reproduction on one task."""

    task: str
    reference: str
    pos_unit: str
    dtw: float
    quat_error: float

    def row(self) -> dict:
        return {
            "task": self.task,
            "reference": self.reference,
            "pos_unit": self.pos_unit,
            "dtw": self.dtw,
            "quat_error": self.quat_error,
        }


def data_references(task: str, demos: Sequence[Demonstration]) -> list[DataReference]:
    """The ``medoid`` and (equal lengths only) ``mean trajectory`` references of a task."""
    n = len(demos)
    unit = demos[0].pos_unit
    dtw = np.array([[dtw_distance(a.pos, b.pos) for b in demos] for a in demos])
    same_len = len({d.n_samples for d in demos}) == 1
    out = []
    if same_len:
        qerr = np.array([[quat_error(a.quat, b.quat) for b in demos] for a in demos])
        med_q = float(np.min(np.median(qerr, axis=0)))
    else:
        med_q = float("nan")
    out.append(DataReference(task, "medoid demo", unit, float(np.min(dtw.mean(axis=0))), med_q))
    if same_len and n > 1:
        mean_pos = np.mean([d.pos for d in demos], axis=0)
        qs = np.stack([d.quat for d in demos], axis=1)  # (T, n, 4)
        qs = np.where((np.sum(qs * qs[:, :1], axis=-1) < 0)[..., None], -qs, qs)
        mean_q = qs.mean(axis=1)
        mean_q /= np.linalg.norm(mean_q, axis=1, keepdims=True)
        out.append(
            DataReference(
                task,
                "mean trajectory",
                unit,
                float(np.mean([dtw_distance(d.pos, mean_pos) for d in demos])),
                float(np.median([quat_error(d.quat, mean_q) for d in demos])),
            )
        )
    return out
