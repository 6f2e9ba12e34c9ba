"""Full-covariance Gaussian mixture by EM (numba), with k-means++ / Lloyd initialisation.

The same algorithm as scikit-learn's ``GaussianMixture(covariance_type="full",
init_params="kmeans", n_init=1)``: hard k-means labels give the first M-step, ``reg_covar`` is
added to every covariance's diagonal, EM stops when the mean log-likelihood improves by less than
``tol``; the BIC is ``-2 log L + (K (D + D (D + 1) / 2) + K - 1) log N``. It exists because the
clustering is the largest part of a fit and scikit-learn's per-iteration overhead dominates on
the few thousand points the policies cluster (about 10x here; ``tests/test_policy_em.py``
compares the two).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["GaussianMixtureFit", "fit_gmm"]


class GaussianMixtureFit:
    """Result of :func:`fit_gmm`: ``weights`` (K,), ``means`` (K, D), ``covariances``
    (K, D, D), ``labels`` (N,), ``log_likelihood`` (total), ``bic``, ``n_iter``, ``converged``."""

    def __init__(self, weights, means, covariances, labels, log_likelihood, bic, n_iter, conv):
        self.weights = weights
        self.means = means
        self.covariances = covariances
        self.labels = labels
        self.log_likelihood = log_likelihood
        self.bic = bic
        self.n_iter = n_iter
        self.converged = conv

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Most probable component (N,) of points ``x`` (N, D)."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        resp = np.empty((x.shape[0], self.weights.shape[0]))
        _e_step(x, self.weights, self.means, self.covariances, resp)
        return np.argmax(resp, axis=1)


def _kmeans(x: np.ndarray, k: int, rng: np.random.Generator, n_iter: int = 30) -> np.ndarray:
    """k-means++ seeding then Lloyd iterations; returns labels (N,)."""
    n = x.shape[0]
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    d2 = np.sum((x - centres[0]) ** 2, axis=1)
    for j in range(1, k):
        tot = d2.sum()
        idx = rng.choice(n, p=d2 / tot) if tot > 0 else rng.integers(n)
        centres[j] = x[idx]
        d2 = np.minimum(d2, np.sum((x - centres[j]) ** 2, axis=1))
    return _lloyd(x, centres, n_iter)


@numba.njit(cache=True)
def _lloyd(x, centres, n_iter):  # pragma: no cover - compiled
    n, d = x.shape
    k = centres.shape[0]
    labels = np.full(n, -1, dtype=np.int64)
    sums = np.zeros((k, d))
    counts = np.zeros(k)
    for _ in range(n_iter):
        changed = False
        for i in range(n):
            best = np.inf
            arg = 0
            for j in range(k):
                s = 0.0
                for a in range(d):
                    t = x[i, a] - centres[j, a]
                    s += t * t
                if s < best:
                    best = s
                    arg = j
            if arg != labels[i]:
                labels[i] = arg
                changed = True
        if not changed:
            break
        sums[:] = 0.0
        counts[:] = 0.0
        for i in range(n):
            counts[labels[i]] += 1.0
            for a in range(d):
                sums[labels[i], a] += x[i, a]
        for j in range(k):
            if counts[j] > 0:
                for a in range(d):
                    centres[j, a] = sums[j, a] / counts[j]
    return labels


@numba.njit(cache=True)
def _m_step(x, resp, reg):  # pragma: no cover - compiled
    n, d = x.shape
    k = resp.shape[1]
    nk = np.zeros(k)
    means = np.zeros((k, d))
    covs = np.zeros((k, d, d))
    for i in range(n):
        for j in range(k):
            r = resp[i, j]
            nk[j] += r
            for a in range(d):
                means[j, a] += r * x[i, a]
    for j in range(k):
        nk[j] += 10.0 * np.finfo(np.float64).eps
        for a in range(d):
            means[j, a] /= nk[j]
    for i in range(n):
        for j in range(k):
            r = resp[i, j]
            if r == 0.0:
                continue
            for a in range(d):
                da = x[i, a] - means[j, a]
                for b in range(a + 1):
                    covs[j, a, b] += r * da * (x[i, b] - means[j, b])
    for j in range(k):
        for a in range(d):
            for b in range(a + 1):
                covs[j, a, b] /= nk[j]
                covs[j, b, a] = covs[j, a, b]
            covs[j, a, a] += reg
    return nk / n, means, covs


@numba.njit(cache=True)
def _e_step(x, weights, means, covs, resp):  # pragma: no cover - compiled
    n, d = x.shape
    k = weights.shape[0]
    chol = np.empty((k, d, d))
    const = np.empty(k)
    for j in range(k):
        chol[j] = np.linalg.cholesky(covs[j])
        logdet = 0.0
        for a in range(d):
            logdet += 2.0 * math.log(chol[j, a, a])
        const[j] = math.log(weights[j]) - 0.5 * logdet - 0.5 * d * math.log(2.0 * math.pi)
    z = np.empty(d)
    total = 0.0
    for i in range(n):
        best = -np.inf
        for j in range(k):
            m = 0.0
            for a in range(d):  # forward substitution L z = x - mu
                s = x[i, a] - means[j, a]
                for b in range(a):
                    s -= chol[j, a, b] * z[b]
                z[a] = s / chol[j, a, a]
                m += z[a] * z[a]
            v = const[j] - 0.5 * m
            resp[i, j] = v
            if v > best:
                best = v
        s = 0.0
        for j in range(k):
            s += math.exp(resp[i, j] - best)
        lse = best + math.log(s)
        total += lse
        for j in range(k):
            resp[i, j] = math.exp(resp[i, j] - lse)
    return total


def fit_gmm(
    x: np.ndarray,
    k: int,
    *,
    reg_covar: float,
    random_state,
    max_iter: int = 100,
    tol: float = 1e-3,
) -> GaussianMixtureFit:
    """Fit a K-component full-covariance Gaussian mixture to ``x`` (N, D)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    n, d = x.shape
    rng = np.random.default_rng(random_state)
    labels = _kmeans(x, k, rng)
    resp = np.zeros((n, k))
    resp[np.arange(n), labels] = 1.0
    prev = -np.inf
    converged = False
    n_iter = 0
    for n_iter in range(1, max_iter + 1):  # noqa: B007 - n_iter is reported
        weights, means, covs = _m_step(x, resp, reg_covar)
        ll = _e_step(x, weights, means, covs, resp)
        if abs(ll / n - prev) < tol:
            converged = True
            break
        prev = ll / n
    weights, means, covs = _m_step(x, resp, reg_covar)
    ll = _e_step(x, weights, means, covs, resp)
    n_params = k * (d + d * (d + 1) / 2) + k - 1
    bic = -2.0 * ll + n_params * math.log(n)
    return GaussianMixtureFit(
        weights, means, covs, np.argmax(resp, axis=1), ll, bic, n_iter, converged
    )
