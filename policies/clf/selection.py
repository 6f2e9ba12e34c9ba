"""Data-driven choices of :class:`policies.CLFSE3DS` (its ``"auto"`` hyperparameters): the
orientation scale, the wide bandwidth and the narrow bandwidth, from the demonstrations being
fitted.

Orientation scale: the demos' own ratio of translation to rotation
-------------------------------------------------------------------
The kernel distance is ``|e - e_i|^2 + w^2 |x - x_i|^2`` (``e`` position, ``x`` chart), so ``w``
(demo units per rad) sets how much an orientation difference counts against a position one.
``w`` is :data:`ORIENTATION_PATHS` times the median over the demos of the ratio of each demo's
position path length to its chart path length: a unit of progress along a demonstration then
weighs alike in both blocks, whatever the task's mix of translation and rotation (a chart path
shorter than :data:`MIN_CHART_PATH` counts as that long, so a demo whose orientation hardly
moves gives a large ratio, not an infinite one); ``w`` is then clipped to
:data:`ORIENTATION_RANGE` extents per rad.

Wide bandwidth: leave-one-demo-out cross-validation
----------------------------------------------------
The wide regression (:mod:`policies.clf.wide`) carries to a start near, but not on, the
demonstrations what the demonstrations nearby agree on. How well it does is measured on the
demos themselves: each demo's residuals ``r_i`` (the prior flow's error at its samples) are
predicted by the wide regression of the *other* demos' residuals (the same Nadaraya-Watson
estimate with the agreement damping, on the wide samples), and the error is summed over every
demo, each block divided by its mean squared residual::

    E(h) = min_gp sum_i |gp r^_ip - r_ip|^2 / <|r_p|^2>
         + min_gq sum_i |gq r^_iq - r_iq|^2 / <|r_q|^2>

each block shrunk by its best gain ``g_b = clip(sum_i r^_ib . r_ib / sum_i |r^_ib|^2, 0, 1)``:
a block whose wide regression does not carry from one demo to the next (on a task whose demos
correct the prior differently, its left-out predictions are no better than none) gets a small
gain, and the policy then follows the prior there instead of one neighbour's correction. The
bandwidth is the minimiser of ``E`` over :data:`WIDE_BANDWIDTHS` times the extent, and the
wide term is used with that bandwidth's gains (the residuals stored for it are scaled by them;
the agreement factor does not change under that scaling). A
Nadaraya-Watson estimate left out by demo needs no refit (the left-out demo's samples are dropped
from the weights), so each candidate costs one pass over a (Mw, Mw) distance matrix. With one
demo there is nothing to leave out: the middle of the grid is used.

Narrow bandwidth: the demos' sampling
-------------------------------------
The narrow regression reproduces the demonstrations: its kernel must bridge consecutive samples
(or the flow between them is the nearest sample's) and no more. Its bandwidth is
:data:`NARROW_STEPS` times the median distance (in ``z``) between consecutive regression samples
of a demo.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "NARROW_STEPS",
    "ORIENTATION_PATHS",
    "WIDE_BANDWIDTHS",
    "Selection",
    "narrow_bandwidth",
    "orientation_scale",
    "select_wide_bandwidth",
]

#: Orientation scale, in median ratios of a demo's position path length to its chart path length.
ORIENTATION_PATHS = 1.5
#: Shortest chart path a demo counts with, rad (0.1 degree of rotation).
MIN_CHART_PATH = 1e-3 * np.pi / 2
#: Range of the orientation scale, in extents per rad.
ORIENTATION_RANGE = (0.1, 100.0)
#: Candidate wide bandwidths, in fractions of the extent.
WIDE_BANDWIDTHS = (0.02, 0.03, 0.045, 0.065, 0.1, 0.15)
#: Narrow bandwidth, in median distances between consecutive samples of a demo.
NARROW_STEPS = 0.8


class Selection(NamedTuple):
    """The wide bandwidth :func:`select_wide_bandwidth` chose and the errors behind it.

    Attributes
    ----------
    wide_bandwidth : float
        Demo units.
    gains : ndarray, shape (2,)
        The shrinkage of the wide term's position and orientation blocks, in [0, 1] (1 with
        one demo).
    candidates : ndarray, shape (C,)
        The bandwidths tried (demo units).
    scores : ndarray, shape (C,)
        ``E`` per candidate, each block at its best shrinkage (nan with one demo).
    """

    wide_bandwidth: float
    gains: np.ndarray
    candidates: np.ndarray
    scores: np.ndarray


def orientation_scale(pos_paths, chart_paths, *, extent: float) -> float:
    """``w`` (demo units per rad) from each demo's position and chart path lengths (module
    docstring), within :data:`ORIENTATION_RANGE` extents per rad."""
    lp = np.asarray(pos_paths, dtype=float)
    lq = np.maximum(np.asarray(chart_paths, dtype=float), MIN_CHART_PATH)
    w = ORIENTATION_PATHS * float(np.median(lp / lq))
    return float(np.clip(w, ORIENTATION_RANGE[0] * extent, ORIENTATION_RANGE[1] * extent))


def _loo_errors(d2, same, r, h_grid, power):
    """``E`` (len(h_grid),) of the left-out-by-demo wide regression with each block's best
    shrinkage, and those shrinkages (len(h_grid), 2)."""
    out = np.empty(len(h_grid))
    gains = np.empty((len(h_grid), 2))
    blocks = (slice(0, 3), slice(3, 6))
    norms = [max(float(np.mean(np.sum(r[:, b] ** 2, axis=1))), 1e-300) for b in blocks]
    sq = [np.sum(r[:, b] ** 2, axis=1) for b in blocks]
    d2 = np.where(same, np.inf, d2)
    rel = d2 - d2.min(axis=1, keepdims=True)
    for i, h in enumerate(h_grid):
        k = np.exp(-0.5 * rel / (h * h))
        s = k.sum(axis=1)
        fr = k @ r
        err = 0.0
        for j, b in enumerate(blocks):
            agree = np.minimum(
                np.sum(fr[:, b] ** 2, axis=1) / np.maximum(s * (k @ sq[j]), 1e-300), 1.0
            )
            pred = (agree**power / s)[:, None] * fr[:, b]
            pp = float(np.sum(pred * pred))
            g = min(max(float(np.sum(pred * r[:, b])) / pp, 0.0), 1.0) if pp > 0 else 0.0
            gains[i, j] = g
            err += float(np.sum((g * pred - r[:, b]) ** 2)) / norms[j]
        out[i] = err
    return out, gains


def select_wide_bandwidth(z, residual, demo_id, *, extent: float, power: float) -> Selection:
    """Choose the wide bandwidth and the blocks' shrinkages by leave-one-demo-out
    cross-validation (module docstring).

    Parameters
    ----------
    z : ndarray, shape (M, 6)
        The wide samples ``[e, w x]``.
    residual : ndarray, shape (M, 6)
        The prior flow's residual there (``[v, w xdot]``, demo units / s).
    demo_id : ndarray, shape (M,)
    extent : float
    power : float
        The agreement power.
    """
    h_grid = np.array([f * extent for f in WIDE_BANDWIDTHS])
    demo_id = np.asarray(demo_id)
    if len(np.unique(demo_id)) < 2:
        nan = np.full(len(h_grid), np.nan)
        return Selection(float(h_grid[len(h_grid) // 2]), np.ones(2), h_grid, nan)
    d2 = np.sum((z[:, None, :] - z[None, :, :]) ** 2, axis=2)
    scores, gains = _loo_errors(d2, demo_id[:, None] == demo_id[None, :], residual, h_grid, power)
    best = int(np.argmin(scores))
    return Selection(float(h_grid[best]), gains[best], h_grid, scores)


def narrow_bandwidth(z: np.ndarray, demo_id: np.ndarray) -> float:
    """:data:`NARROW_STEPS` times the median distance between consecutive rows of ``z`` (M, 6)
    of one demo (``demo_id`` (M,), rows in time order within each demo)."""
    demo_id = np.asarray(demo_id)
    step = np.linalg.norm(np.diff(z, axis=0), axis=1)[demo_id[1:] == demo_id[:-1]]
    step = step[step > 0]
    if step.size == 0:
        raise ValueError("demos: no two consecutive samples differ (every demo stands still)")
    return NARROW_STEPS * float(np.median(step))
