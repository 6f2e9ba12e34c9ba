"""A KD-tree over a fixed set of points in R^6 (built with numpy, searched from numba): the exact
nearest squared distance and the leaves that can hold a point within a margin of it, in one
descent, and the kernel regressions' rows within that margin with their Gaussian weights.

Layout: a complete binary tree of depth ``D`` stored implicitly (the children of node ``i``
are ``2 i + 1`` and ``2 i + 2``, the leaves are the last ``2^D`` nodes). Each split halves its
node's points along the axis of largest spread, so every leaf holds ``floor`` or ``ceil`` of
``M / 2^D <= leaf_size`` points. The points are reordered so that every node's points are the
contiguous rows ``start[i]:end[i]``, and each node keeps the tight bounding box of its points.

Exactness: the squared distance of a point (summed axis by axis in axis order) and the squared
distance of a box (the same, over the per-axis gaps) are computed without contraction (these
functions are compiled without fast-math flags; the six axes are unrolled, the sums kept in
registers). Rounding is monotone, so the box distance
never exceeds the distance of a point inside the box in floating point either, and the search
prunes only boxes that cannot hold an answer: its results are those of a scan over every point.
"""

from __future__ import annotations

import numba
import numpy as np

from policies._exp import exp_neg_inplace

__all__ = ["DIM", "LEAF_SIZE", "STACK_SIZE", "build", "search", "search_arrays", "weighted_rows"]

#: Dimension of the points.
DIM = 6
#: Largest number of points in a leaf.
LEAF_SIZE = 64
#: Length of the search stack (the depth plus one suffices; a tree deeper than 62 would need
#: more than 2^62 points).
STACK_SIZE = 64


def build(points: np.ndarray, values: np.ndarray, leaf_size: int = LEAF_SIZE) -> tuple:
    """KD-tree over ``points`` (M, D), M >= 1, D = :data:`DIM`, carrying one row of ``values``
    (M, E) per point.

    Returns
    -------
    tuple
        ``(points (M, D), values (M, E), order (M,) int64, lo (N, D), hi (N, D),
        start (N,) int64, end (N,) int64, columns (D, M))``: the points and values reordered
        by leaf (``points[r] == original[order[r]]``), the nodes' bounding boxes and row
        ranges (``N = 2^(depth + 1) - 1`` nodes), and the reordered points axis by axis (what
        the search reads). Contiguous float64 / int64 arrays.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != DIM:
        raise ValueError(f"build: expected points of shape (M, {DIM}), got {points.shape}")
    m = points.shape[0]
    if m < 1 or leaf_size < 1:
        raise ValueError(f"build: expected at least one point and leaf_size >= 1, got {m}, "
                         f"{leaf_size}")  # fmt: skip
    depth = 0
    while -(-m // (1 << depth)) > leaf_size:
        depth += 1
    n_nodes = (1 << (depth + 1)) - 1
    first_leaf = (1 << depth) - 1
    start = np.zeros(n_nodes, np.int64)
    end = np.zeros(n_nodes, np.int64)
    end[0] = m
    order = np.arange(m, dtype=np.int64)
    for i in range(first_leaf):
        s, e = start[i], end[i]
        seg = order[s:e]
        if e - s > 1:
            p = points[seg]
            axis = int(np.argmax(p.max(axis=0) - p.min(axis=0)))
            order[s:e] = seg[np.argsort(p[:, axis], kind="stable")]
        mid = (s + e) // 2
        start[2 * i + 1], end[2 * i + 1] = s, mid
        start[2 * i + 2], end[2 * i + 2] = mid, e
    pts = np.ascontiguousarray(points[order])
    lo = np.full((n_nodes, points.shape[1]), np.inf)
    hi = np.full((n_nodes, points.shape[1]), -np.inf)
    for i in range(first_leaf, n_nodes):
        if end[i] > start[i]:
            lo[i] = pts[start[i] : end[i]].min(axis=0)
            hi[i] = pts[start[i] : end[i]].max(axis=0)
    for i in range(first_leaf - 1, -1, -1):
        lo[i] = np.minimum(lo[2 * i + 1], lo[2 * i + 2])
        hi[i] = np.maximum(hi[2 * i + 1], hi[2 * i + 2])
    vals = np.ascontiguousarray(np.asarray(values, dtype=np.float64)[order])
    return pts, vals, order, lo, hi, start, end, np.ascontiguousarray(pts.T)


@numba.njit(cache=True, inline="always")
def _box_sqdist(lo, hi, i, z0, z1, z2, z3, z4, z5):  # pragma: no cover - compiled
    # the gap to the box per axis (at most one of the two differences is positive), without
    # branches: they would be mispredicted half of the time
    d2 = 0.0
    u = max(lo[i, 0] - z0, z0 - hi[i, 0], 0.0)
    d2 += u * u
    u = max(lo[i, 1] - z1, z1 - hi[i, 1], 0.0)
    d2 += u * u
    u = max(lo[i, 2] - z2, z2 - hi[i, 2], 0.0)
    d2 += u * u
    u = max(lo[i, 3] - z3, z3 - hi[i, 3], 0.0)
    d2 += u * u
    u = max(lo[i, 4] - z4, z4 - hi[i, 4], 0.0)
    d2 += u * u
    u = max(lo[i, 5] - z5, z5 - hi[i, 5], 0.0)
    d2 += u * u
    return d2


@numba.njit(cache=True)
def search(tree, zq, cut, stack, stack_d2, leaves, d2):  # pragma: no cover - compiled
    """The nearest squared distance ``dmin`` from ``zq`` and the leaves that can hold a point
    with ``d2 - dmin <= cut``, in one nearer-child-first descent.

    A node is skipped when its box has ``d2_box - d > cut`` for the smallest ``d`` found so
    far (``d >= dmin``, so then also ``d2_box - dmin > cut``, and ``d2_box > dmin``): the kept
    leaves hold the nearest point and every point with ``d2 - dmin <= cut`` (the differences
    rounded the same way).

    Parameters
    ----------
    tree : tuple
        From :func:`build`.
    zq : ndarray, shape (D,)
    cut : float
        ``>= 0``.
    stack, stack_d2 : ndarray, shape (STACK_SIZE,)
        int64 / float64 scratch.
    leaves : ndarray, shape (L,)
        int64, receives the kept leaves (``L`` = number of leaves suffices).
    d2 : ndarray, shape (M,)
        Receives the squared distances of the kept leaves' points (rows in the tree's order).

    Returns
    -------
    (float, int)
        ``dmin`` and the number of kept leaves.
    """
    lo, hi, start, end, cols = tree[3], tree[4], tree[5], tree[6], tree[7]
    return search_arrays(lo, hi, start, end, cols, zq, cut, stack, stack_d2, leaves, d2)


@numba.njit(cache=True, inline="always")
def search_arrays(
    lo, hi, start, end, cols, zq, cut, stack, stack_d2, leaves, d2
):  # pragma: no cover - compiled
    """:func:`search` with the tree's arrays ``lo, hi, start, end, columns`` passed one by one
    (a caller's loop then takes no references to the tuple's members)."""
    first_leaf = lo.shape[0] // 2
    z0, z1, z2, z3, z4, z5 = zq[0], zq[1], zq[2], zq[3], zq[4], zq[5]
    best = np.inf
    n = 0
    top = 0
    stack[0] = 0
    stack_d2[0] = _box_sqdist(lo, hi, 0, z0, z1, z2, z3, z4, z5)
    while top >= 0:
        # unsigned node and row indices: signed ones would be wrapped (negative indices count
        # from the end) at every access
        i = np.uint64(stack[top])
        bd = stack_d2[top]
        top -= 1
        if bd - best > cut:
            continue
        if i >= first_leaf:
            for r in range(np.uint64(start[i]), np.uint64(end[i])):
                d = 0.0
                u = cols[0, r] - z0
                d += u * u
                u = cols[1, r] - z1
                d += u * u
                u = cols[2, r] - z2
                d += u * u
                u = cols[3, r] - z3
                d += u * u
                u = cols[4, r] - z4
                d += u * u
                u = cols[5, r] - z5
                d += u * u
                d2[r] = d
            for r in range(np.uint64(start[i]), np.uint64(end[i])):
                if d2[r] < best:
                    best = d2[r]
            leaves[n] = i
            n += 1
            continue
        a, b = 2 * i + 1, 2 * i + 2
        da = _box_sqdist(lo, hi, a, z0, z1, z2, z3, z4, z5)
        db = _box_sqdist(lo, hi, b, z0, z1, z2, z3, z4, z5)
        if da > db:  # the nearer child is popped first
            a, b, da, db = b, a, db, da
        if db - best <= cut:
            top += 1
            stack[top] = b
            stack_d2[top] = db
        if da - best <= cut:
            top += 1
            stack[top] = a
            stack_d2[top] = da
    return best, n


@numba.njit(cache=True, inline="always")
def weighted_rows(
    lo, hi, start, end, cols, zq, cut, inv, stack, stack_d2, leaves, d2_rows, kidx, karg
):  # pragma: no cover - compiled
    """The rows with ``d2 - dmin <= cut`` and their Gaussian weights ``exp(-(d2 - dmin) inv)``
    (the nearest row 1), from one :func:`search_arrays`.

    Writes their rows (tree order) into ``kidx[:n]`` and their weights into ``karg[:n]``
    (int64 / float64 scratch of at least the number of points) and returns ``(dmin, n)``. The
    rows are compacted without a branch per row, then weighted in one loop
    (:func:`policies._exp.exp_neg_inplace`, vectorised).
    """
    dmin, n_leaves = search_arrays(
        lo, hi, start, end, cols, zq, cut, stack, stack_d2, leaves, d2_rows
    )
    cnt = 0
    for t in range(n_leaves):
        leaf = np.uint64(leaves[t])
        for s in range(np.uint64(start[leaf]), np.uint64(end[leaf])):
            e = d2_rows[s] - dmin
            kidx[cnt] = s
            karg[cnt] = e
            cnt += not (e > cut)
    exp_neg_inplace(karg, cnt, inv)
    return dmin, cnt
