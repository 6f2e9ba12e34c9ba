"""The wide term of :class:`policies.clf.prior.SE3LPVDSPrior`: a wide kernel regression of the
SE3LPVDS flow's residual, damped where neighbouring demonstrations disagree, and the spacing
between demonstrations that limits the narrow residual's reach.

With ``g`` the SE3LPVDS flow and ``r_i = zd_i - g(z_i)`` its residual at ``max_wide_samples``
evenly strided samples, the wide term is the Nadaraya-Watson regression (weights relative to
the nearest sample and truncated exactly like the narrow one, no pull) at the wide bandwidth,
each block ``b`` (position ``0:3``, orientation ``3:6``)
multiplied by its agreement to the power ``agreement_power``::

    f_wb(z) = A_b(z)^p sum_i w_i r_ib / sum_i w_i,
    A_b(z) = |sum_i w_i r_ib|^2 / (sum_i w_i sum_i w_i |r_ib|^2)    (in [0, 1]; 0 if 0 / 0)

(1 where neighbouring demos' residuals agree, 0 where they cancel). The tree's values carry
``r_i`` and ``|r_ip|^2``, ``|r_iq|^2`` (columns 6, 7).

The spacing of sample ``i`` is its distance (``z`` coordinates) to the nearest kept sample of
another demonstration (``+inf`` with one demonstration): the narrow residual keeps its full
weight up to ``min(c_0 h, radius_spacing s(z))`` and fades over ``min(c_r h, width_spacing
s(z))`` (at least :data:`MIN_FADE` ``h``), ``s(z)`` the narrow regression's average of the
spacings.
"""

from __future__ import annotations

import numba
import numpy as np

from policies import _kdtree
from policies.clf.prior import flow_velocity

__all__ = [
    "MIN_FADE",
    "TRUNCATE",
    "demo_spacing",
    "fit_wide",
    "wide_flow",
    "wide_values",
]

#: Kernel weights below exp(-TRUNCATE / 2) of the nearest sample's are dropped.
TRUNCATE = 36.0
#: Smallest fade width of the narrow residual, in bandwidths (where two demos touch, s = 0).
MIN_FADE = 1e-3


def wide_values(residual: np.ndarray) -> np.ndarray:
    """The wide tree's values (Mw, 8): the residuals ``r`` (Mw, 6) and their blocks' squared
    norms."""
    sq = np.stack([np.sum(residual[:, :3] ** 2, axis=1), np.sum(residual[:, 3:] ** 2, axis=1)])
    return np.ascontiguousarray(np.concatenate([residual, sq.T], axis=1))


def demo_spacing(z: np.ndarray, demo_id: np.ndarray) -> np.ndarray:
    """Distance (M,) from each row of ``z`` (M, 6) to the nearest row of another demo
    (``demo_id`` (M,)); ``+inf`` where there is no other demo."""
    from scipy.spatial import cKDTree

    out = np.full(len(z), np.inf)
    for i in np.unique(demo_id):
        mine = demo_id == i
        if np.any(~mine):
            out[mine] = cKDTree(z[~mine]).query(z[mine])[0]
    return out


@numba.njit(cache=True, inline="always")
def wide_arrays(
    zq,
    z,
    val,
    lo,
    hi,
    start,
    end,
    cols,
    h,
    power,
    stack,
    stack_d2,
    leaves,
    d2_rows,
    kidx,
    karg,
    out,
):  # pragma: no cover - compiled
    """The wide term at ``zq`` (6,) over the tree ``(z, val, _, lo, hi, start, end, cols)``
    (:func:`policies._kdtree.build`, values (Mw, 8)) at bandwidth ``h``; writes ``out`` (6,).
    ``kidx``, ``karg``: int64 / float64 scratch (Mw,)."""
    # as in the narrow regression: the samples with a weight and their weights, then the sums
    _, cnt = _kdtree.weighted_rows(
        lo, hi, start, end, cols, zq, TRUNCATE * h * h, 0.5 / (h * h), stack, stack_d2, leaves,
        d2_rows, kidx, karg,
    )  # fmt: skip
    wsum = 0.0
    f0, f1, f2, f3, f4, f5, sp, sq = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for c in range(cnt):
        s = np.uint64(kidx[c])
        ws = karg[c]
        wsum += ws
        f0 += ws * val[s, 0]
        f1 += ws * val[s, 1]
        f2 += ws * val[s, 2]
        f3 += ws * val[s, 3]
        f4 += ws * val[s, 4]
        f5 += ws * val[s, 5]
        sp += ws * val[s, 6]
        sq += ws * val[s, 7]
    den_p = wsum * sp
    den_q = wsum * sq
    ap = (f0 * f0 + f1 * f1 + f2 * f2) / den_p if den_p > 0.0 else 0.0
    aq = (f3 * f3 + f4 * f4 + f5 * f5) / den_q if den_q > 0.0 else 0.0
    gp = min(ap, 1.0) ** power / wsum
    gq = min(aq, 1.0) ** power / wsum
    out[0], out[1], out[2] = gp * f0, gp * f1, gp * f2
    out[3], out[4], out[5] = gq * f3, gq * f4, gq * f5


@numba.njit(cache=True)
def _wide_batch(z, val, lo, hi, start, end, cols, h, power, zq, out):  # pragma: no cover
    stack = np.empty(_kdtree.STACK_SIZE, np.int64)
    stack_d2 = np.empty(_kdtree.STACK_SIZE)
    leaves = np.empty(lo.shape[0] // 2 + 1, np.int64)
    d2_rows = np.empty(z.shape[0])
    kidx = np.empty(z.shape[0], np.int64)
    karg = np.empty(z.shape[0])
    for i in range(zq.shape[0]):
        wide_arrays(
            zq[i], z, val, lo, hi, start, end, cols, h, power, stack, stack_d2, leaves, d2_rows,
            kidx, karg, out[i],
        )  # fmt: skip


def wide_flow(tree: tuple, h: float, power: float, zq: np.ndarray) -> np.ndarray:
    """The wide term (B, 6) at the rows of ``zq`` (B, 6) over ``tree``
    (:func:`policies._kdtree.build` of the wide samples and :func:`wide_values`)."""
    out = np.empty((zq.shape[0], 6))
    z, val, _, lo, hi, start, end, cols = tree
    _wide_batch(
        z, val, lo, hi, start, end, cols, float(h), float(power),
        np.ascontiguousarray(zq, dtype=np.float64), out,
    )  # fmt: skip
    return out


def fit_wide(flow, prep, z_all, zd_all, keep, *, w, bandwidth, power, n_samples, gains=(1.0, 1.0)):
    """The wide term of a CLFSE3DS fit.

    Parameters
    ----------
    flow : SE3LPVDS
        The fitted prior flow ``g``.
    prep : se3ds_gym.preparation.PreparedDemos
        The prepared demonstrations (N samples in all).
    z_all, zd_all : ndarray, shape (N, 6)
        Every sample's ``z`` and demonstrated velocity ``zd``.
    keep : ndarray, shape (M,)
        The narrow regression's samples (indices into the N).
    w, bandwidth : float
        The orientation scale and the wide bandwidth (demo units).
    power : float
        ``agreement_power``.
    n_samples : int
        Largest number of wide samples (evenly strided).
    gains : (float, float)
        The shrinkage of the position and orientation blocks
        (:func:`policies.clf.selection.select_wide_bandwidth`): the residuals are stored times
        them.

    Returns
    -------
    wide_samples : ndarray, shape (Mw, 6)
    wide_values : ndarray, shape (Mw, 8)
        :func:`wide_values` of the prior's residual at the wide samples.
    spacing : ndarray, shape (M,)
        :func:`demo_spacing` of the kept samples.
    wide_at_keep : ndarray, shape (M, 6)
        The wide term at the kept samples.
    """
    n = len(z_all)
    sub = np.unique(np.linspace(0, n - 1, min(n, n_samples)).round().astype(int))
    pos, quat = np.ascontiguousarray(prep.pos[sub]), np.ascontiguousarray(prep.quat[sub])
    samples = np.ascontiguousarray(z_all[sub])
    residual = zd_all[sub] - flow_velocity(flow, w, pos, quat)
    residual[:, :3] *= gains[0]
    residual[:, 3:] *= gains[1]
    values = wide_values(residual)
    at_keep = wide_flow(_kdtree.build(samples, values), bandwidth, power, z_all[keep])
    demo_id = np.repeat(np.arange(len(prep.n_samples)), prep.n_samples)[keep]
    return samples, values, demo_spacing(z_all[keep], demo_id), at_keep
