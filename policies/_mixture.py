"""The gating mixture: Gaussians on positions, rotations, or both (paper Sec. II-A, III-C, IV).

A component ``k`` has a weight ``w_k``, a position mean ``mu_p`` (when the mixture has a position
block), a quaternion mean ``mu_q`` on S^3 (when it has an orientation block) and a covariance
``Sigma_k`` over ``z = [p - mu_p, B(mu_q)^T log_{mu_q}(q)]``: the orientation block is measured in
3-D coordinates of the tangent space at the component's own mean, in the orthonormal basis
``B(mu) = [mu*i, mu*j, mu*k]`` (the density of paper Eq. 11 and 13, with a zero tangent mean).

Fitting (reproducible for a given ``random_state``):

1. Features: positions and the attractor-chart coordinates of the orientations (see
   :mod:`policies._chart`), each block divided by its per-coordinate RMS spread, the orientation
   block then multiplied by ``orientation_weight``.
2. A full-covariance Gaussian mixture (EM from k-means++ / Lloyd labels, ``reg_covar`` =
   ``covariance_floor ** 2`` in these standardised units; :mod:`policies._em`, the algorithm of
   scikit-learn's ``GaussianMixture``) is fitted for every candidate K on an evenly strided
   subsample of at most ``max_samples`` points; the candidate with the lowest BIC (on that
   subsample) is kept and labels every sample.
3. Each label group gives a component as in the paper: the mean position, the Frechet mean of
   the orientations (on the attractor's hemisphere), and the covariance of ``z`` above, to which
   ``(covariance_floor * spread)^2`` is added on the diagonal of each block, so that no
   component is thinner than that (this keeps the gating smooth between and off demonstrations).

Evaluation: every component with an orientation block is mirrored at ``-mu_q`` (weight halved,
same covariance in the mirrored basis ``B(-mu) = -B(mu)``), the posterior is computed over all
2K components, and each mirrored pair is summed. The mirrored coordinates follow from the
original ones: with ``c = mu . q``, ``y = B(mu)^T q``, ``d = atan2(|y|, c)``, the coordinates are
``(d / |y|) y`` at ``mu`` and ``-((pi - d) / |y|) y`` at ``-mu``. The resulting ``gamma`` is the
same
for ``q`` and ``-q`` (the reference code's truncation to the first K rows is the bug this avoids).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from policies._chart import chart
from policies._em import fit_gmm
from se3ds_gym.s3 import s3_frechet_mean, s3_log, s3_tangent_basis

__all__ = ["Mixture", "candidate_components", "fit_mixture"]


@dataclass(frozen=True)
class Mixture:
    """A fitted gating mixture of K components (mirrors not counted).

    Attributes
    ----------
    weights : ndarray, shape (K,)
        Prior weights, summing to one.
    means_pos : ndarray, shape (K, 3) or (K, 0)
        Position means (demo units); (K, 0) without a position block.
    means_quat : ndarray, shape (K, 4) or (K, 0)
        Quaternion means wxyz on S^3; (K, 0) without an orientation block.
    covariances : ndarray, shape (K, D, D)
        Covariances over ``[p - mu_p (demo units), tangent coordinates (rad)]``, D = 3 or 6.
    """

    weights: np.ndarray
    means_pos: np.ndarray
    means_quat: np.ndarray
    covariances: np.ndarray

    @property
    def n_components(self) -> int:
        return int(self.weights.shape[0])

    @property
    def has_pos(self) -> bool:
        return self.means_pos.shape[1] == 3

    @property
    def has_quat(self) -> bool:
        return self.means_quat.shape[1] == 4

    @property
    def n_params(self) -> int:
        """Free parameters: weights, means (3 each per block; a point on S^3 has 3), covariances."""
        k = self.n_components
        d = self.covariances.shape[1]
        return k + k * d + k * d * (d + 1) // 2

    def kernel_arrays(self) -> dict[str, np.ndarray]:
        """Precomputed, contiguous arrays for :mod:`policies._kernels`.

        ``precision`` (K, D, D), ``log_norm`` (K,) (log weight, halved for mirrored pairs, minus
        half the log-determinant; the common ``-D/2 log 2 pi`` is dropped), ``means_pos`` (K, 3)
        and ``frames`` (K, 4, 4) whose rows are ``mu_q`` and the basis ``B(mu_q)^T``.
        """
        k = self.n_components
        sign, logdet = np.linalg.slogdet(self.covariances)
        if np.any(sign <= 0):
            raise ValueError("mixture covariances must be positive definite")
        precision = np.linalg.inv(self.covariances)
        precision = 0.5 * (precision + np.swapaxes(precision, 1, 2))
        log_w = np.log(self.weights) - (np.log(2.0) if self.has_quat else 0.0)
        frames = np.zeros((k, 4, 4))
        if self.has_quat:
            frames[:, 0, :] = self.means_quat
            frames[:, 1:, :] = np.swapaxes(s3_tangent_basis(self.means_quat), 1, 2)
        means_pos = self.means_pos if self.has_pos else np.zeros((k, 3))
        return {
            "precision": np.ascontiguousarray(precision),
            "log_norm": np.ascontiguousarray(log_w - 0.5 * logdet),
            "means_pos": np.ascontiguousarray(means_pos),
            "frames": np.ascontiguousarray(frames),
        }


def candidate_components(n_components) -> tuple[int, ...]:
    """Validate ``n_components`` (an int >= 1 or a non-empty sequence of them)."""
    if isinstance(n_components, (bool, np.bool_)):
        raise ValueError(
            f"n_components: expected an int >= 1 or a sequence of them, got {n_components!r}"
        )
    if isinstance(n_components, (int, np.integer)):
        cands = (int(n_components),)
    elif isinstance(n_components, Sequence | range) and not isinstance(n_components, str):
        cands = tuple(n_components)
        if not cands or not all(
            isinstance(c, (int, np.integer)) and not isinstance(c, bool) for c in cands
        ):
            raise ValueError(
                f"n_components: expected an int >= 1 or a non-empty sequence of ints, got "
                f"{n_components!r}"
            )
        cands = tuple(sorted({int(c) for c in cands}))
    else:
        raise ValueError(
            f"n_components: expected an int >= 1 or a sequence of them, got {n_components!r}"
        )
    if min(cands) < 1:
        raise ValueError(f"n_components: every candidate must be >= 1, got {n_components!r}")
    return cands


def _spread(z: np.ndarray) -> float:
    """Per-coordinate RMS spread about the mean (floored away from zero)."""
    s = float(np.sqrt(np.mean((z - z.mean(axis=0)) ** 2)))
    return max(s, 1e-12)


def fit_mixture(
    pos: np.ndarray | None,
    quat: np.ndarray | None,
    q_att: np.ndarray | None,
    *,
    n_components,
    orientation_weight: float,
    covariance_floor: float,
    random_state: int | None,
    max_samples: int,
    background_weight: float = 0.0,
    background_scale: float = 3.0,
    orientation_covariance_floor: float | None = None,
) -> tuple[Mixture, dict]:
    """Fit the gating mixture (see the module docstring).

    Parameters
    ----------
    pos : ndarray, shape (N, 3) or None
        Positions (demo units), or None for an orientation-only mixture.
    quat : ndarray, shape (N, 4) or None
        Orientations wxyz, or None for a position-only mixture.
    q_att : ndarray, shape (4,) or None
        Orientation attractor (needed with ``quat``).

    orientation_covariance_floor : float, optional
        Floor of the orientation block's standard deviations (as a fraction of its RMS
        spread) in the component covariances, when it differs from ``covariance_floor``
        (the clustering itself uses ``covariance_floor``).
    background_weight : float
        When positive, a last component is appended: centred on the data (mean position,
        Frechet mean orientation), with the data's covariance (block-diagonal: position and
        orientation blocks) times ``background_scale ** 2``, and this weight (the others are
        scaled by ``1 - background_weight``). Near the demonstrations its posterior is negligible;
        far from them it dominates, so its linear system decides how far-away states return.

    Returns
    -------
    mixture : Mixture
    info : dict
        ``candidates``, ``bic`` (one value per candidate), ``n_components`` (selected, before
        components with fewer than 2 members were dropped), ``labels`` (N,) and ``floor`` (D,)
        (the variances added to each covariance's diagonal).

    Raises
    ------
    ValueError
        When no candidate K is supported by the data (each component needs D + 1 samples on
        average, D = 3 or 6).
    """
    blocks = []
    spreads = []
    n = (pos if pos is not None else quat).shape[0]
    if pos is not None:
        s = _spread(pos)
        blocks.append((pos - pos.mean(axis=0)) / s)
        spreads.append(s)
    if quat is not None:
        x = chart(q_att, quat)
        s = _spread(x)
        blocks.append(orientation_weight * (x - x.mean(axis=0)) / s)
        spreads.append(s)
    feats = np.concatenate(blocks, axis=1)
    d = feats.shape[1]
    cands = candidate_components(n_components)
    supported = tuple(c for c in cands if c * (d + 1) <= n)
    if not supported:
        raise ValueError(
            f"n_components={n_components!r} is larger than the data supports: {n} samples allow "
            f"at most K = {n // (d + 1)} components of dimension {d} (D + 1 = {d + 1} samples "
            "per component)"
        )
    m = min(n, max_samples)
    sub = feats[np.unique(np.linspace(0, n - 1, m).round().astype(int))]
    best = None
    bics = []
    for c in supported:
        gmm = fit_gmm(sub, c, reg_covar=covariance_floor**2, random_state=random_state)
        bic = float(gmm.bic)
        bics.append(bic)
        if best is None or bic < best[0]:
            best = (bic, gmm, c)
    labels = best[1].predict(feats)
    floors = [covariance_floor] * len(spreads)
    if quat is not None and orientation_covariance_floor is not None:
        floors[-1] = orientation_covariance_floor  # the orientation block comes last
    floor = np.concatenate([np.full(3, (f * s) ** 2) for f, s in zip(floors, spreads, strict=True)])
    if quat is not None:
        q_hemi = np.where((quat @ q_att < 0.0)[:, None], -quat, quat)
    w, mp, mq, cov = [], [], [], []
    for k in range(best[2]):
        sel = labels == k
        cnt = int(np.count_nonzero(sel))
        if cnt < 2:
            continue
        parts = []
        if pos is not None:
            mu = pos[sel].mean(axis=0)
            mp.append(mu)
            parts.append(pos[sel] - mu)
        if quat is not None:
            mu_q = s3_frechet_mean(q_hemi[sel]).mean
            mq.append(mu_q)
            parts.append(s3_log(mu_q, q_hemi[sel]) @ s3_tangent_basis(mu_q))
        z = np.concatenate(parts, axis=1)
        cov.append(z.T @ z / (cnt - 1) + np.diag(floor))
        w.append(cnt)
    weights = np.asarray(w, dtype=np.float64) / np.sum(w)
    if background_weight > 0:
        blocks_bg = []
        if pos is not None:
            mu = pos.mean(axis=0)
            mp.append(mu)
            blocks_bg.append(np.cov(pos.T, bias=True))
        if quat is not None:
            mu_q = s3_frechet_mean(q_hemi).mean
            mq.append(mu_q)
            z = s3_log(mu_q, q_hemi) @ s3_tangent_basis(mu_q)
            blocks_bg.append(z.T @ z / z.shape[0])
        c_bg = np.zeros((d, d))
        o = 0
        for b in blocks_bg:
            c_bg[o : o + 3, o : o + 3] = b
            o += 3
        cov.append(background_scale**2 * c_bg + np.diag(floor))
        weights = np.append(weights * (1.0 - background_weight), background_weight)
    kk = len(weights)
    mixture = Mixture(
        weights=weights,
        means_pos=np.asarray(mp).reshape(kk, 3) if pos is not None else np.zeros((kk, 0)),
        means_quat=np.asarray(mq).reshape(kk, 4) if quat is not None else np.zeros((kk, 0)),
        covariances=np.asarray(cov),
    )
    info = {
        "candidates": list(supported),
        "bic": bics,
        "n_components": best[2],
        "labels": labels,
        "floor": floor,
    }
    return mixture, info
