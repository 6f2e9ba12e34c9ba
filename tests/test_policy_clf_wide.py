"""CLFSE3DS with the wide prior (``prior="se3lpvds-wide"``): the wide regression with its
agreement factor and the spacing-capped residual against independent numpy computations, the
model file (version 3, and version 2 files of the previous release), the hyperparameters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from policy_synthetic import synthetic_demos
from sklearn.base import clone
from test_policy_clf import independent_regression
from test_policy_clf_prior import _rewrite

from policies import CLFSE3DS, check_clf_certificate
from policies._chart import chart, chart_velocity, chart_velocity_from_angular_velocity
from policies._clf_wide import (
    MIN_FADE,
    PARAMS_INDEX,
    TRUNCATE,
    demo_spacing,
    wide_flow,
    wide_values,
)
from se3ds_gym import ModelFileError, load_robotasks9, prepare_demos
from se3ds_gym.model_file import load_model_file

DATA = Path(__file__).parent / "data"

#: The settings the wide prior was measured with.
WIDE = dict(
    prior="se3lpvds-wide",
    rate=0.1,
    far_rate=0.1,
    uphill_rate=0.5,
    far_pull=20.0,
    residual_radius=1.5,
    residual_width=1.0,
)


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


@pytest.fixture(scope="module")
def model(demos):
    return CLFSE3DS(**WIDE).fit(demos)


@pytest.fixture(scope="module")
def single(demos):
    return CLFSE3DS(**WIDE).fit(demos[:1])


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


def independent_wide_regression(model, pos, quat, *, with_wide=True):
    """The regressor ``f`` (B, 6) of the module docstring with the wide prior, in numpy, away
    from the attractor's blend (``with_wide=False``: without the wide term, which must then
    disagree with the kernel)."""
    prm = model.params_
    w, h, kappa, fade, flat = prm[0], prm[1], prm[2], prm[14], prm[15]
    kappa_far, r_far = prm[17], prm[18]
    bw_wide, power, radius_s, width_s = prm[PARAMS_INDEX : PARAMS_INDEX + 4]
    x = chart(model.attractor_quat_, quat)
    zq = np.concatenate([pos - model.attractor_pos_, w * x], axis=1)
    wide = independent_wide_term(model.wide_samples_, model.wide_values_[:, :6], bw_wide, power, zq)
    wt, dmin = _nw_weights(model.samples_, zq, h)
    wt /= wt.sum(axis=1, keepdims=True)
    to_data = wt @ model.samples_ - zq
    res = wt @ model.velocities_ + kappa * to_data
    back = kappa_far * (1 - np.exp(-0.5 * (dmin / r_far**2) ** 2)) * to_data
    # one demo: +inf spacings, averaged (over the samples with a weight) to +inf
    s = np.array([row[row > 0] @ model.spacing_[row > 0] for row in wt])[:, None]
    flat_z = np.minimum(flat, radius_s * s)
    fade_z = np.maximum(np.minimum(fade, width_s * s), MIN_FADE * h)
    a = np.exp(-0.5 * np.maximum(0.0, np.sqrt(dmin) - flat_z) ** 2 / fade_z**2)
    lin, ang = model.prior_.predict(pos, quat)
    xdot = chart_velocity_from_angular_velocity(model.attractor_quat_, x, ang)
    f_s = np.concatenate([lin, w * xdot], axis=1)
    return f_s + (wide if with_wide else 0.0) + a * res + back


def _poses_around_the_data(model, rng, lo, hi, n=300):
    """The samples displaced by ``lo``-``hi`` bandwidths in random directions."""
    from policies._chart import quat_from_chart

    w, h = model.params_[0], model.params_[1]
    z = model.samples_[rng.integers(len(model.samples_), size=n)]
    u = rng.normal(size=z.shape)
    z = z + u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(lo, hi, size=(n, 1)) * h
    return z[:, :3] + model.attractor_pos_, quat_from_chart(model.attractor_quat_, z[:, 3:] / w)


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


def test_the_targets_are_the_demo_velocities_minus_the_two_prior_terms(model, demos):
    prep = prepare_demos(demos, smoothing_window=0.3, align_attractor=True)
    w, q_att = model.params_[0], model.attractor_quat_
    xd = np.concatenate([chart_velocity(q_att, d.quat, d.t) for d in prep.demos])
    zd = np.concatenate([prep.lin_vel, w * xd], axis=1)
    assert len(model.samples_) == len(zd)
    lin, ang = model.prior_.predict(prep.pos, prep.quat)
    xdot = chart_velocity_from_angular_velocity(q_att, chart(q_att, prep.quat), ang)
    f_s = np.concatenate([lin, w * xdot], axis=1)
    # the wide samples: every ~len/600-th sample, their values the prior's residual there
    assert len(model.wide_samples_) == min(len(zd), model.prior_samples)
    idx = [int(np.argmin(np.sum((model.samples_ - s) ** 2, axis=1))) for s in model.wide_samples_]
    np.testing.assert_allclose(
        model.wide_values_[:, :6], (zd - f_s)[idx], rtol=1e-9, atol=1e-9 * np.abs(zd).max()
    )
    wide = independent_wide_term(
        model.wide_samples_,
        model.wide_values_[:, :6],
        *model.params_[PARAMS_INDEX : PARAMS_INDEX + 2],
        model.samples_,
    )
    np.testing.assert_allclose(
        model.velocities_ + f_s + wide, zd, rtol=1e-9, atol=1e-9 * np.abs(zd).max()
    )
    assert np.abs(wide).max() > 1e-3 * np.abs(zd).max()  # the wide term is not negligible


@pytest.mark.parametrize("lo, hi", [(0.0, 3.0), (1.0, 8.0), (10.0, 25.0)])
def test_the_twist_is_the_independent_regression_where_no_correction_acts(model, rng, lo, hi):
    # on, near and far from the samples; the correction acts only where f would let V fall
    # too slowly, so many states get f itself, and without the wide term they would not
    pos, quat = _poses_around_the_data(model, rng, lo, hi)
    lin, _ = model.predict(pos, quat)
    f = independent_wide_regression(model, pos, quat)[:, :3]
    f_nw = independent_wide_regression(model, pos, quat, with_wide=False)[:, :3]
    unclipped = np.linalg.norm(f, axis=1) < model.params_[4]
    close = np.linalg.norm(lin - f, axis=1) < 1e-6 * (1 + np.linalg.norm(f, axis=1))
    close_nw = np.linalg.norm(lin - f_nw, axis=1) < 1e-6 * (1 + np.linalg.norm(f_nw, axis=1))
    assert unclipped.mean() > 0.5
    assert close[unclipped].mean() >= 0.8
    assert close_nw.mean() < 0.05


def test_the_spacing_caps_the_residual_reach(model, single, rng):
    # with several demos the local spacing caps the reach somewhere; with one the caps hold
    h = model.params_[1]
    pos, quat = _poses_around_the_data(model, rng, 0.0, 3.0)
    x = chart(model.attractor_quat_, quat)
    zq = np.concatenate([pos - model.attractor_pos_, model.params_[0] * x], axis=1)
    wt, _ = _nw_weights(model.samples_, zq, h)
    s = wt @ model.spacing_ / wt.sum(axis=1)
    assert np.mean(model.params_[PARAMS_INDEX + 2] * s < model.params_[15]) > 0.1
    assert np.all(np.isinf(single.spacing_))
    pos1, quat1 = _poses_around_the_data(single, rng, 0.0, 8.0)
    lin, _ = single.predict(pos1, quat1)
    f = independent_wide_regression(single, pos1, quat1)[:, :3]
    close = np.linalg.norm(lin - f, axis=1) < 1e-6 * (1 + np.linalg.norm(f, axis=1))
    assert close.mean() >= 0.3


def test_q_and_minus_q_give_the_same_twist(model, rng):
    pos, quat = _poses_around_the_data(model, rng, 0.0, 30.0, n=200)
    for a, b in zip(model.predict(pos, quat), model.predict(pos, -quat), strict=True):
        np.testing.assert_array_equal(a, b)


def test_tree_search_gives_the_scan_result_for_both_trees(model, rng):
    from policies import _clf_kernels, _kdtree

    pos, quat = _poses_around_the_data(model, rng, 0.0, 40.0, n=1200)
    # one leaf holding every sample of each tree: the searches scan them all
    scan = _kdtree.build(model.samples_, model.velocities_, leaf_size=len(model.samples_))
    wide = _kdtree.build(
        model.wide_samples_, model.wide_values_, leaf_size=len(model.wide_samples_)
    )
    assert scan[3].shape[0] == 1 and wide[3].shape[0] == 1
    full = (*model._kernel[:11], *scan)
    full_wide = (*wide, np.ascontiguousarray(model.spacing_[scan[2]]))
    for b in (len(pos), 7):  # the parallel and the serial loop
        f0 = _prior(model, pos[:b], quat[:b])
        for a, c in zip(
            _clf_kernels.evaluate(model._kernel, pos[:b], quat[:b], f0, model._wide_kernel),
            _clf_kernels.evaluate(full, pos[:b], quat[:b], f0, full_wide),
            strict=True,
        ):
            np.testing.assert_allclose(a, c, rtol=1e-9, atol=1e-12)


def _prior(model, pos, quat):
    from policies._clf_prior import prior_flow

    return prior_flow(model.prior_, pos, quat)


def test_fit_contract_and_parameter_count(model, demos):
    assert model.certificate_.passed
    assert model.params_.shape == (PARAMS_INDEX + 4,)
    assert model.wide_samples_.shape == (len(model.wide_values_), 6)
    n = (
        model.samples_.size + model.velocities_.size + model.prior_.n_params_
        + sum(a.size for b in (model.lyapunov_pos_, model.lyapunov_quat_) for a in b.values())
        + model.wide_samples_.size + model.wide_values_.size + model.spacing_.size
    )  # fmt: skip
    assert model.n_params_ == n
    twin = clone(model).set_params(agreement_power=1.0)
    assert twin.get_params()["agreement_power"] == 1.0 and model.agreement_power == 0.5
    assert not hasattr(twin, "params_")
    other = CLFSE3DS(**WIDE, agreement_power=0.0).fit(demos)
    assert not np.array_equal(other.velocities_, model.velocities_)
    for plain in (CLFSE3DS(prior="none").fit(demos), CLFSE3DS(prior="se3lpvds").fit(demos)):
        assert plain.wide_samples_ is None and plain.spacing_ is None
        np.testing.assert_array_equal(plain.params_[PARAMS_INDEX:], 0.0)


def test_certificate_passes_on_a_robotasks9_task(robotasks9_dir):
    demos = load_robotasks9(robotasks9_dir, "bottle2shelf")
    m = CLFSE3DS(**WIDE).fit(demos)
    assert m.certificate_.passed
    r = check_clf_certificate(m, random_state=3)
    assert r.passed and r.n_step_increases == 0


@pytest.mark.parametrize("which", ["model", "single"])
def test_a_version_3_file_round_trips(which, model, single, tmp_path, rng):
    m = model if which == "model" else single
    path = m.save(tmp_path / "clf")
    arrays, _, version = load_model_file(path, kind="CLFSE3DS", versions=(3,))
    assert version == 3
    assert {"wide_samples", "wide_values", "spacing"} <= set(arrays)
    assert np.all(np.isfinite(arrays["spacing"]))  # +inf is written as -1
    loaded = CLFSE3DS.load(path)
    assert loaded.get_params() == m.get_params()
    np.testing.assert_array_equal(loaded.spacing_, m.spacing_)
    assert loaded.n_params_ == m.n_params_
    pos, quat = _poses_around_the_data(m, rng, 0.0, 30.0, n=50)
    for a, b in zip(m.predict(pos, quat), loaded.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_file_with_bad_wide_arrays_is_refused(model, tmp_path):
    path = model.save(tmp_path / "clf")
    cases = {
        "missing array 'wide_values'": dict(drop=["wide_values.npy"]),
        "array 'spacing' has shape": dict(replace={"spacing.npy": model.spacing_[:-1]}),
        "array 'wide_values' has shape": dict(
            replace={"wide_values.npy": model.wide_values_[:, :6]}
        ),
        "spacing: expected distances": dict(
            replace={"spacing.npy": np.full_like(model.spacing_, -2.0)}
        ),
        "expected squared norms": dict(
            replace={"wide_values.npy": model.wide_values_ * [1, 1, 1, 1, 1, 1, -1, 1]}
        ),
        "non-finite": dict(replace={"wide_samples.npy": model.wide_samples_ * np.nan}),
        "bandwidth does not match": dict(
            replace={"params.npy": np.concatenate([model.params_[:PARAMS_INDEX], np.zeros(4)])}
        ),
    }
    for i, (message, change) in enumerate(cases.items()):
        bad = _rewrite(path, tmp_path / f"bad{i}.npz", **change)
        with pytest.raises(ModelFileError, match=message):
            CLFSE3DS.load(bad)


def test_version_2_files_of_the_previous_release_load_and_predict_the_same():
    # written by the release before the wide prior (prior="se3lpvds"): the prior and no-prior
    # kernels are unchanged, up to rounding (the compiled code may order a sum differently)
    ref = np.load(DATA / "model_v2_CLFSE3DS_predictions.npz")
    model = CLFSE3DS.load(DATA / "model_v2_CLFSE3DS.npz")
    assert model.prior == "se3lpvds" and model.prior_ is not None
    assert model.wide_samples_ is None and model.params_.shape == (PARAMS_INDEX + 4,)
    assert model.certificate_.passed
    lin, ang = model.predict(ref["pos"], ref["quat"])
    np.testing.assert_allclose(lin, ref["lin_vel"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ang, ref["ang_vel"], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"prior_bandwidth": 0.0}, "prior_bandwidth: expected a finite number > 0"),
        ({"prior_samples": 0}, "prior_samples: expected an int > 0"),
        ({"prior_samples": 10.5}, "prior_samples: expected an int > 0"),
        ({"agreement_power": -0.5}, "agreement_power: expected a finite number >= 0"),
        ({"radius_spacing": float("inf")}, "radius_spacing: expected a finite number >= 0"),
        ({"width_spacing": 0.0}, "width_spacing: expected a finite number > 0"),
        ({"prior": "wide"}, r'Invalid prior "wide". Must be one of \['),
    ],
)
def test_invalid_wide_hyperparameters_are_named(demos, kwargs, message):
    with pytest.raises(ValueError, match=message):
        CLFSE3DS(**{**WIDE, **kwargs}).fit(demos)


def test_prior_and_no_prior_models_keep_their_regression(demos, rng):
    # the existing independent reference still describes the two other options
    for m in (CLFSE3DS(prior="none").fit(demos), CLFSE3DS(prior="se3lpvds").fit(demos)):
        pos, quat = _poses_around_the_data(m, rng, 0.0, 3.0, n=100)
        lin, _ = m.predict(pos, quat)
        f = independent_regression(m, pos, quat)[:, :3]
        close = np.linalg.norm(lin - f, axis=1) < 1e-6 * (1 + np.linalg.norm(f, axis=1))
        assert close.mean() >= 0.3
