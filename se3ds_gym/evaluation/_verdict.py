"""One sentence that says which policy is best where, from the paper's table."""

from __future__ import annotations

import math
from collections.abc import Sequence

from se3ds_gym.evaluation.results import SummaryRow

__all__ = ["best_policy_sentence"]


def _finite(x) -> bool:
    return x is not None and math.isfinite(x)


def _best(rows: Sequence[SummaryRow], mode: str) -> list[str]:
    """Names of the best policies of one group of rows (ties all listed).

    Offline: the lowest mean task DTW. In simulation: the highest success rate, ties broken by
    the lowest mean task DTW. Rows with a non-finite score never win.
    """
    if mode == "sim" and any(_finite(r.success_rate) for r in rows):

        def key(r):
            return (-(r.success_rate if _finite(r.success_rate) else -1.0), _dtw(r))
    else:

        def key(r):
            return (_dtw(r),)

    best = min(key(r) for r in rows)
    return [r.policy for r in rows if key(r) == best]


def _dtw(r: SummaryRow) -> float:
    return r.dtw_mean if _finite(r.dtw_mean) else math.inf


def best_policy_sentence(rows: Sequence[SummaryRow]) -> str:
    """Which policy is best in each mode and scenario, as one sentence.

    Offline the best policy has the lowest mean over tasks of the task DTW; in simulation the
    highest success rate (mean over tasks), then the lowest mean DTW.

    Parameters
    ----------
    rows : sequence of SummaryRow
        The paper's table (:meth:`Comparison.summary`).

    Returns
    -------
    str
        Empty when there are no rows.
    """
    groups: dict[tuple[str, str], list[SummaryRow]] = {}
    for r in rows:
        groups.setdefault((r.mode, r.scenario), []).append(r)
    if not groups:
        return ""
    parts = []
    for (mode, scenario), members in groups.items():
        if len(members) == 1:
            continue
        winners = _best(members, mode)
        parts.append(f"{mode} {scenario}: {' and '.join(winners)}")
    if not parts:
        return ""
    return (
        "Best policy per mode and scenario (offline: lowest mean task DTW; in simulation: "
        "highest success rate, then lowest mean DTW): " + "; ".join(parts) + "."
    )
