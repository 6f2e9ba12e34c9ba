"""95 % intervals on the means across tasks of the paper's table: the stratified bootstrap over
seeds (rliable's; Agarwal et al., "Deep RL at the edge of the statistical precipice", 2021).

A row's mean is the mean over tasks of a task score, computed on each task's episodes (DTW and
success: their mean; the quaternion error: their median, a diverged episode counting as the
worst; a task whose every episode diverged, as ``+inf`` in the mean over tasks, as in the
table). What varies from one run of the comparison to the next is the seeds: the fit's and the
scenarios' draws. One bootstrap resample draws, for each task separately (stratified by task),
as many seeds as that task has, with replacement; computes each task's score on the episodes of
the drawn seeds (a seed drawn twice counts twice); and takes their mean over tasks. The interval
is the 2.5 and 97.5 percentiles of :data:`N_RESAMPLES` resamples (the percentile bootstrap, as
rliable reports it), drawn from a generator of fixed seed, so the same episodes always give the
same interval. With one seed per task nothing is resampled: there is no interval.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["LEVEL", "N_RESAMPLES", "stratified_bootstrap_ci", "task_score"]

#: Resamples per interval.
N_RESAMPLES = 2000
#: Coverage of the intervals.
LEVEL = 0.95
#: Seed of the resampling generator.
SEED = 0


def task_score(values, kind: str) -> float:
    """A task's score of its episodes' values (1-D): ``"mean"``, or ``"median"`` with NaN (a
    diverged episode) counted as ``+inf``; NaN when every value is NaN."""
    x = np.asarray(values, dtype=np.float64)
    if kind == "mean":
        return float(np.mean(x))
    if x.size == 0 or np.all(np.isnan(x)):
        return float("nan")
    return float(np.median(np.where(np.isnan(x), np.inf, x)))


def _resampled_scores(per_seed: Sequence[np.ndarray], kind: str, counts: np.ndarray) -> np.ndarray:
    """One task's score for each resample: ``counts`` (B, S) is how often each of its S seeds
    is drawn; ``per_seed[s]`` the values of seed s's episodes. Returns shape (B,)."""
    if kind == "mean":
        sums = np.array([np.sum(v) for v in per_seed])
        sizes = np.array([len(v) for v in per_seed], dtype=np.float64)
        # A seed not drawn contributes nothing, also when its sum is infinite (0 * inf).
        with np.errstate(invalid="ignore"):
            drawn = np.where(counts > 0, counts * sums, 0.0)
        return drawn.sum(axis=1) / (counts @ sizes)
    values = np.concatenate(per_seed)
    owner = np.concatenate([np.full(len(v), s) for s, v in enumerate(per_seed)])
    weights = counts[:, owner].astype(np.float64)  # (B, n): each episode's multiplicity
    # As task_score: NaN when every drawn episode is NaN.
    all_nan = (weights * ~np.isnan(values)).sum(axis=1) == 0
    values = np.where(np.isnan(values), np.inf, values)
    order = np.argsort(values, kind="stable")
    values, weights = values[order], weights[:, order]
    cum = np.cumsum(weights, axis=1)
    total = cum[:, -1]
    # numpy's median of the pooled multiset: the middle element, or the mean of the two.
    lo_rank, hi_rank = np.floor((total - 1) / 2), np.ceil((total - 1) / 2)
    lo = values[np.argmax(cum > lo_rank[:, None], axis=1)]
    hi = values[np.argmax(cum > hi_rank[:, None], axis=1)]
    with np.errstate(invalid="ignore"):
        return np.where(all_nan, np.nan, np.where(lo == hi, lo, 0.5 * (lo + hi)))


def stratified_bootstrap_ci(
    tasks: Sequence[Sequence[np.ndarray]],
    kind: str,
    *,
    n_resamples: int = N_RESAMPLES,
    level: float = LEVEL,
    seed: int = SEED,
) -> tuple[float, float] | None:
    """The percentile interval of the mean over tasks of a task score, seeds resampled within
    each task.

    Parameters
    ----------
    tasks : sequence of sequences of 1-D arrays
        Per task, per seed: the values of that seed's episodes (DTW, a success as 0 / 1, ...).
    kind : {"mean", "median"}
        The task score (:func:`task_score`).
    n_resamples : int
    level : float
        Coverage, in (0, 1).
    seed : int
        Of the resampling generator.

    Returns
    -------
    (low, high) or None
        None when no task has two seeds (nothing to resample). Bounds are order statistics of
        the resampled means (``inverted_cdf`` quantiles), so an infinite score (a diverged
        reproduction's DTW) gives an infinite bound rather than NaN.
    """
    if kind not in ("mean", "median"):
        raise ValueError(f"kind: expected 'mean' or 'median', got {kind!r}")
    if not tasks or not any(len(t) > 1 for t in tasks):
        return None
    rng = np.random.default_rng(seed)
    total = np.zeros(n_resamples)
    for per_seed in tasks:
        s = len(per_seed)
        counts = rng.multinomial(s, np.full(s, 1.0 / s), size=n_resamples)
        scores = _resampled_scores([np.asarray(v, float) for v in per_seed], kind, counts)
        # As the table's mean over tasks: a task without a finite score counts as the worst.
        total = total + np.where(np.isnan(scores), np.inf, scores)
    means = total / len(tasks)
    alpha = 1.0 - level
    lo, hi = np.quantile(means, [alpha / 2, 1 - alpha / 2], method="inverted_cdf")
    return float(lo), float(hi)
