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

    E(h) = sum_i |r^_ip - r_ip|^2 / <|r_p|^2> + |r^_iq - r_iq|^2 / <|r_q|^2>

The bandwidth is the minimiser of ``E`` over :data:`WIDE_BANDWIDTHS` times the extent. A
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
    candidates : ndarray, shape (C,)
        The bandwidths tried (demo units).
    scores : ndarray, shape (C,)
        ``E`` per candidate (nan with one demo).
    """

    wide_bandwidth: float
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
    """``E`` (len(h_grid),) of the left-out-by-demo wide regression."""
    norm_p = max(float(np.mean(np.sum(r[:, :3] ** 2, axis=1))), 1e-300)
    norm_q = max(float(np.mean(np.sum(r[:, 3:] ** 2, axis=1))), 1e-300)
    rp2 = np.sum(r[:, :3] ** 2, axis=1)
    rq2 = np.sum(r[:, 3:] ** 2, axis=1)
    d2 = np.where(same, np.inf, d2)
    rel = d2 - d2.min(axis=1, keepdims=True)
    out = np.empty(len(h_grid))
    for b, h in enumerate(h_grid):
        k = np.exp(-0.5 * rel / (h * h))
        s = k.sum(axis=1)
        fr = k @ r
        den_p = np.maximum(s * (k @ rp2), 1e-300)
        den_q = np.maximum(s * (k @ rq2), 1e-300)
        ap = np.minimum(np.sum(fr[:, :3] ** 2, axis=1) / den_p, 1.0)
        aq = np.minimum(np.sum(fr[:, 3:] ** 2, axis=1) / den_q, 1.0)
        err_p = np.sum(((ap**power / s)[:, None] * fr[:, :3] - r[:, :3]) ** 2)
        err_q = np.sum(((aq**power / s)[:, None] * fr[:, 3:] - r[:, 3:]) ** 2)
        out[b] = err_p / norm_p + err_q / norm_q
    return out


def select_wide_bandwidth(z, residual, demo_id, *, extent: float, power: float) -> Selection:
    """Choose the wide bandwidth by leave-one-demo-out cross-validation (module docstring).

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
        return Selection(float(h_grid[len(h_grid) // 2]), h_grid, np.full(len(h_grid), np.nan))
    d2 = np.sum((z[:, None, :] - z[None, :, :]) ** 2, axis=2)
    scores = _loo_errors(d2, demo_id[:, None] == demo_id[None, :], residual, h_grid, power)
    return Selection(float(h_grid[int(np.argmin(scores))]), h_grid, scores)


def narrow_bandwidth(z: np.ndarray, demo_id: np.ndarray) -> float:
    """:data:`NARROW_STEPS` times the median distance between consecutive rows of ``z`` (M, 6)
    of one demo (``demo_id`` (M,), rows in time order within each demo)."""
    demo_id = np.asarray(demo_id)
    step = np.linalg.norm(np.diff(z, axis=0), axis=1)[demo_id[1:] == demo_id[:-1]]
    step = step[step > 0]
    if step.size == 0:
        raise ValueError("demos: no two consecutive samples differ (every demo stands still)")
    return NARROW_STEPS * float(np.median(step))
