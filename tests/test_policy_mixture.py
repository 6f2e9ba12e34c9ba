"""The gating mixture: fit, mirroring, and gamma against an independent computation."""

from __future__ import annotations

import numpy as np
import pytest
from policy_reference import gamma_reference
from policy_synthetic import synthetic_demos

from policies import LPVDS, SE3LPVDS, QuaternionDS
from policies._mixture import candidate_components, fit_mixture
from se3ds_gym import quat_normalize, s3_log, s3_tangent_basis


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=4, n_samples=150, seed=3)


@pytest.fixture(scope="module", params=[SE3LPVDS, LPVDS, QuaternionDS])
def fitted(request, demos):
    return request.param(n_components=4).fit(demos)


def _near_data(demos, rng, n=200):
    pos = np.concatenate([d.pos for d in demos])
    quat = np.concatenate([d.quat for d in demos])
    idx = rng.integers(0, len(pos), n)
    return pos[idx] + rng.normal(scale=2.0, size=(n, 3)), quat_normalize(
        quat[idx] + rng.normal(scale=0.1, size=(n, 4))
    )


def test_gamma_matches_independent_mirrored_posterior(fitted, demos, rng):
    pos, quat = _near_data(demos, rng)
    g = fitted.gamma(pos, quat)
    assert g.shape == (len(pos), fitted.n_components_)
    np.testing.assert_allclose(g.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(g, gamma_reference(fitted, pos, quat), atol=1e-9)


def test_gamma_is_the_same_on_both_covers_including_far_orientations(fitted, rng):
    pos = rng.normal(scale=30.0, size=(300, 3))
    quat = quat_normalize(rng.normal(size=(300, 4)))  # uniform on S^3: both hemispheres
    g = fitted.gamma(pos, quat)
    np.testing.assert_allclose(fitted.gamma(pos, -quat), g, atol=1e-12)
    if fitted.mixture_.has_quat:
        # the truncation bug of the reference code (first K rows only) would differ here
        np.testing.assert_allclose(g, gamma_reference(fitted, pos, quat), atol=1e-7)


def test_the_orientation_block_can_have_its_own_floor(demos):
    """The floor added to the covariances is per block; the clustering does not change."""
    pos = np.concatenate([d.pos for d in demos])
    quat = np.concatenate([d.quat for d in demos])
    q_att = demos[0].quat[-1]
    kw = dict(n_components=3, orientation_weight=1.0, covariance_floor=0.1, random_state=0,
              max_samples=1000)  # fmt: skip
    same, info_same = fit_mixture(pos, quat, q_att, **kw)
    wide, info_wide = fit_mixture(pos, quat, q_att, orientation_covariance_floor=0.5, **kw)
    np.testing.assert_array_equal(info_same["labels"], info_wide["labels"])
    np.testing.assert_allclose(info_wide["floor"][:3], info_same["floor"][:3])
    np.testing.assert_allclose(info_wide["floor"][3:], 25.0 * info_same["floor"][3:])
    np.testing.assert_allclose(
        wide.covariances - same.covariances,
        np.broadcast_to(np.diag(info_wide["floor"] - info_same["floor"]), same.covariances.shape),
        atol=1e-12,
    )
    # SE3LPVDS uses it (default 0.5); LPVDS and QuaternionDS have one block and no such knob.
    assert SE3LPVDS().orientation_covariance_floor == 0.5
    assert "orientation_covariance_floor" not in LPVDS().get_params()
    assert "orientation_covariance_floor" not in QuaternionDS().get_params()


def test_components_have_riemannian_means_and_tangent_covariances(demos):
    pos = np.concatenate([d.pos for d in demos])
    quat = np.concatenate([d.quat for d in demos])
    q_att = demos[0].quat[-1]
    mix, info = fit_mixture(
        pos,
        quat,
        q_att,
        n_components=3,
        orientation_weight=1.0,
        covariance_floor=0.1,
        random_state=0,
        max_samples=1000,
    )
    labels = info["labels"]
    assert mix.n_components == 3
    np.testing.assert_allclose(mix.weights, np.bincount(labels) / len(labels))
    for k in range(3):
        sel = labels == k
        mu_q = mix.means_quat[k]
        np.testing.assert_allclose(np.linalg.norm(mu_q), 1.0, atol=1e-12)
        tang = s3_log(mu_q, quat[sel]) @ s3_tangent_basis(mu_q)
        # Frechet mean: the members' tangent vectors at the mean average to zero
        np.testing.assert_allclose(tang.mean(axis=0), 0.0, atol=1e-9)
        z = np.concatenate([pos[sel] - pos[sel].mean(axis=0), tang], axis=1)
        want = z.T @ z / (sel.sum() - 1) + np.diag(info["floor"])
        np.testing.assert_allclose(mix.covariances[k], want, atol=1e-9)
        np.testing.assert_allclose(mix.means_pos[k], pos[sel].mean(axis=0))


def test_model_selection_by_bic_is_reproducible(demos):
    kw = dict(n_components=(2, 3, 4, 5), random_state=7, background_weight=0.05)
    a = SE3LPVDS(**kw).fit(demos)
    b = SE3LPVDS(**kw).fit(demos)
    assert sorted(a.bic_) == [2, 3, 4, 5]
    best = min(a.bic_, key=a.bic_.get)
    assert a.n_components_ == best + 1  # plus the background component
    assert a.bic_ == b.bic_
    np.testing.assert_array_equal(a.mixture_.covariances, b.mixture_.covariances)


def test_background_component_is_last_and_negligible_near_the_data(demos, rng):
    m = SE3LPVDS(n_components=3, background_weight=0.05).fit(demos)
    assert m.n_components_ == 4
    pos = np.concatenate([d.pos for d in demos])
    quat = np.concatenate([d.quat for d in demos])
    assert m.gamma(pos, quat)[:, -1].max() < 0.05
    far = m.gamma(pos[:50] + 500.0, quat[:50])
    assert far[:, -1].min() > 0.99


@pytest.mark.parametrize(
    "value, message",
    [
        (0, "every candidate must be >= 1"),
        ([], "non-empty sequence"),
        ("8", "expected an int"),
        (2.5, "expected an int"),
        (True, "expected an int"),
        ([2, 3.0], "non-empty sequence of ints"),
    ],
)
def test_invalid_n_components_is_rejected(value, message):
    with pytest.raises(ValueError, match=message):
        candidate_components(value)


def test_candidates_are_sorted_and_deduplicated():
    assert candidate_components(range(6, 1, -2)) == (2, 4, 6)
    assert candidate_components([3, 3, 1]) == (1, 3)
    assert candidate_components(np.int64(5)) == (5,)


def test_more_components_than_the_data_supports_is_an_error():
    demos = synthetic_demos(n_demos=1, n_samples=20)
    with pytest.raises(ValueError, match="larger than the data supports"):
        SE3LPVDS(n_components=10).fit(demos)
    # a range keeps only the supported candidates
    m = SE3LPVDS(n_components=(1, 2, 10), background_weight=0.0).fit(demos)
    assert sorted(m.bic_) == [1, 2]
