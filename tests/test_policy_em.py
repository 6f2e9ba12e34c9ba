"""The numba EM against scikit-learn's GaussianMixture from the same initialisation."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.mixture import GaussianMixture

from policies._em import _m_step, fit_gmm


def _blobs(rng, n=900):
    centres = np.array([[0.0, 0, 0], [4, 0, 1], [0, 5, -2]])
    x = np.concatenate([rng.normal(size=(n // 3, 3)) @ rng.normal(size=(3, 3)) * 0.5 + c
                        for c in centres])  # fmt: skip
    return x


def test_em_matches_scikit_learn_from_the_same_start(rng):
    x = _blobs(rng)
    reg = 1e-3
    fit = fit_gmm(x, 3, reg_covar=reg, random_state=0, tol=1e-10, max_iter=500)
    # scikit-learn started from our first M-step (hard k-means labels) reaches the same optimum
    from policies._em import _kmeans

    labels = _kmeans(np.ascontiguousarray(x), 3, np.random.default_rng(0))
    resp = np.zeros((len(x), 3))
    resp[np.arange(len(x)), labels] = 1.0
    w0, m0, c0 = _m_step(np.ascontiguousarray(x), resp, reg)
    sk = GaussianMixture(
        3,
        covariance_type="full",
        reg_covar=reg,
        tol=1e-10,
        max_iter=500,
        weights_init=w0,
        means_init=m0,
        precisions_init=np.linalg.inv(c0),
    ).fit(x)
    order = np.argsort(fit.means[:, 0] + 10 * fit.means[:, 1])
    sk_order = np.argsort(sk.means_[:, 0] + 10 * sk.means_[:, 1])
    np.testing.assert_allclose(fit.means[order], sk.means_[sk_order], atol=1e-6)
    np.testing.assert_allclose(fit.covariances[order], sk.covariances_[sk_order], atol=1e-6)
    np.testing.assert_allclose(fit.weights[order], sk.weights_[sk_order], atol=1e-8)
    np.testing.assert_allclose(fit.bic, sk.bic(x), rtol=1e-8)
    np.testing.assert_array_equal(fit.predict(x), fit.labels)
    assert fit.converged


def test_bic_prefers_the_true_number_of_clusters(rng):
    x = _blobs(rng)
    bics = {k: fit_gmm(x, k, reg_covar=1e-6, random_state=0).bic for k in (1, 2, 3, 4, 6)}
    assert min(bics, key=bics.get) == 3


@pytest.mark.parametrize("seed", [0, 1])
def test_fit_is_reproducible_for_a_seed(rng, seed):
    x = _blobs(rng)
    a = fit_gmm(x, 4, reg_covar=1e-3, random_state=seed)
    b = fit_gmm(x, 4, reg_covar=1e-3, random_state=seed)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.labels, b.labels)
