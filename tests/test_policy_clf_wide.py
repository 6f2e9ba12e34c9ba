"""CLFSE3DS's prior variants: the wide regression with its agreement factor and the spacing
between demos against independent numpy computations; the twist of every prior variant (the
wide prior, the SE3LPVDS flow alone, no prior, one demo) against the independent computation of
tests/clf_reference.py; a RoboTasks9 task certifies."""

from __future__ import annotations

import numpy as np
import pytest
from clf_reference import twist as reference_twist
from policy_synthetic import synthetic_demos

from policies import CLFSE3DS, SE3LPVDSPrior
from policies.clf.wide import TRUNCATE, demo_spacing, wide_flow, wide_values
from se3ds_gym import load_robotasks9
from se3ds_gym.quaternion import quat_normalize


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


def _nw_weights(samples, zq, bw):
    """Kernel weights (B, M) relative to the nearest sample, truncated like the kernel's."""
    d2 = np.sum((samples[None] - zq[:, None]) ** 2, axis=2)
    dmin = d2.min(axis=1, keepdims=True)
    wt = np.exp(-(d2 - dmin) / (2 * bw * bw))
    wt[d2 - dmin > TRUNCATE * bw * bw] = 0.0
    return wt, dmin


def independent_wide_term(samples, residual, bw, power, zq):
    """The wide regression (B, 6) of ``residual`` (Mw, 6), each block times its agreement."""
    wt, _ = _nw_weights(samples, zq, bw)
    wsum = wt.sum(axis=1, keepdims=True)
    out = np.empty((len(zq), 6))
    for b in (slice(0, 3), slice(3, 6)):
        mean = wt @ residual[:, b] / wsum
        msq = wt @ np.sum(residual[:, b] ** 2, axis=1) / wsum[:, 0]
        agree = np.divide(np.sum(mean**2, axis=1), msq, out=np.zeros(len(zq)), where=msq > 0)
        out[:, b] = np.minimum(agree, 1.0)[:, None] ** power * mean
    return out


def test_the_wide_kernel_matches_numpy_and_its_agreement_factor(rng):
    z = rng.normal(size=(200, 6))
    r = rng.normal(size=(200, 6))
    zq = rng.normal(scale=1.5, size=(50, 6))
    for power in (0.0, 0.5, 1.0):
        for bw in (0.05, 0.5, 3.0):  # few samples get a weight, some, all
            got = wide_flow(_tree(z, wide_values(r)), bw, power, zq)
            np.testing.assert_allclose(
                got, independent_wide_term(z, r, bw, power, zq), rtol=1e-10, atol=1e-12
            )
    # two samples, equidistant: equal residuals are kept whole, opposite ones cancel to 0, and
    # the blocks are damped separately
    two = np.array([[1.0, 0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0, 0]])
    same = np.array([[1.0, 2, 3, 4, 5, 6], [1.0, 2, 3, 4, 5, 6]])
    half = np.array([[1.0, 2, 3, 4, 5, 6], [-1.0, -2, -3, 4, 5, 6]])
    at = np.zeros((1, 6))
    np.testing.assert_allclose(wide_flow(_tree(two, wide_values(same)), 1.0, 0.5, at), same[:1])
    np.testing.assert_allclose(
        wide_flow(_tree(two, wide_values(half)), 1.0, 0.5, at), [[0, 0, 0, 4, 5, 6]], atol=1e-15
    )
    # orthogonal residuals agree by half (|mean|^2 / mean |r|^2 = 1/2)
    orth = np.array([[2.0, 0, 0, 0, 0, 0], [0, 2.0, 0, 0, 0, 0]])
    np.testing.assert_allclose(
        wide_flow(_tree(two, wide_values(orth)), 1.0, 1.0, at), [[0.5, 0.5, 0, 0, 0, 0]]
    )
    zero = wide_flow(_tree(two, wide_values(np.zeros((2, 6)))), 1.0, 0.5, at)
    np.testing.assert_array_equal(zero, np.zeros((1, 6)))  # 0 / 0: no residual, no term


def _tree(z, values):
    from policies import _kdtree

    return _kdtree.build(z, values)


def test_the_spacing_is_the_distance_to_the_nearest_sample_of_another_demo(rng):
    z = rng.normal(size=(60, 6))
    ids = rng.integers(0, 3, size=60)
    d = np.linalg.norm(z[:, None] - z[None], axis=2)
    d[ids[:, None] == ids[None]] = np.inf
    np.testing.assert_allclose(demo_spacing(z, ids), d.min(axis=1), rtol=1e-12)
    assert np.all(np.isinf(demo_spacing(z, np.zeros(60, int))))


@pytest.mark.parametrize(
    "variant",
    ["wide", "flow only", "no prior", "one demo", "given scales"],
)
def test_every_prior_variant_matches_the_independent_twist(variant, demos, rng):
    kwargs = {
        "wide": {},
        "flow only": {"prior": SE3LPVDSPrior(wide_bandwidth=None)},
        "no prior": {"prior": None},
        "one demo": {},
        "given scales": {
            "bandwidth": 0.01,
            "orientation_scale": 2.0,
            "prior": SE3LPVDSPrior(wide_bandwidth=0.08, agreement_power=2.0),
        },
    }[variant]
    m = CLFSE3DS(**kwargs).fit(demos[:1] if variant == "one demo" else demos)
    assert m.certificate_.passed
    if variant == "one demo":
        assert np.all(np.isinf(m.spacing_))
    if variant == "given scales":
        assert m.scales_.h == pytest.approx(0.01 * m.scales_.extent)
        assert m.scales_.w == pytest.approx(2.0 * m.scales_.extent)
        assert m.scales_.wide_h == pytest.approx(0.08 * m.scales_.extent)
    assert (m.wide_samples_ is None) == (variant in ("flow only", "no prior"))
    assert (m.flow_ is None) == (variant == "no prior")
    lo, hi = m.pos_bounds_
    pos = lo + rng.uniform(-0.2, 1.2, (200, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(200, 4)))
    near = np.concatenate([d.pos[::6] for d in demos])
    pos = np.concatenate([pos, near + rng.normal(scale=m.scales_.h, size=near.shape)])
    quat = np.concatenate([quat, np.concatenate([d.quat[::6] for d in demos])])
    lin, ang = m.predict(pos, quat)
    rl, ra, _ = reference_twist(m, pos, quat)
    np.testing.assert_allclose(lin, rl, rtol=1e-9, atol=1e-9 * (1 + np.abs(rl).max()))
    np.testing.assert_allclose(ang, ra, rtol=1e-9, atol=1e-9 * (1 + np.abs(ra).max()))


def test_the_targets_are_the_demo_velocities_minus_the_prior(demos):
    from policies._chart import chart_velocity
    from se3ds_gym import prepare_demos

    m = CLFSE3DS().fit(demos)
    prep = prepare_demos(demos, smoothing_window=0.3, align_attractor=True)
    w = m.scales_.w
    xd = np.concatenate([chart_velocity(m.attractor_quat_, d.quat, d.t) for d in prep.demos])
    zd = np.concatenate([prep.lin_vel, w * xd], axis=1)
    keep = np.unique(np.linspace(0, len(zd) - 1, min(len(zd), 3000)).round().astype(int))
    lin, xdot = m.flow_.predict_tangent(prep.pos[keep], prep.quat[keep])
    flow = np.concatenate([lin, w * xdot], axis=1)
    wide = wide_flow(
        _tree(m.wide_samples_, m.wide_values_), m.scales_.wide_h, m.prior.agreement_power,
        np.concatenate([prep.pos[keep] - m.attractor_pos_, m.samples_[:, 3:]], axis=1),
    )  # fmt: skip
    np.testing.assert_allclose(m.targets_, zd[keep] - flow - wide, rtol=1e-9, atol=1e-9)


def test_certificate_passes_on_a_robotasks9_task(robotasks9_dir):
    m = CLFSE3DS().fit(load_robotasks9(robotasks9_dir, "openbox"))
    assert m.certificate_.passed
    assert m.guarantee_.convergence_time_s <= 20 * m.scales_.time_scale
