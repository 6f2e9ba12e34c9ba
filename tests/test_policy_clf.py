"""CLFSE3DS: the WSAQF Lyapunov functions, the correction, stability, the estimator contract."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from policy_synthetic import synthetic_demos
from sklearn.base import clone

from policies import CLFSE3DS, CertificateError, check_clf_certificate
from policies._chart import chart, chart_velocity_from_angular_velocity, quat_from_chart
from policies._wsaqf import (
    FACTOR_BOUND,
    MAX_CONDITION,
    _objective,
    fit_wsaqf,
    wsaqf_value_grad,
)
from se3ds_gym import Demonstration, ModelFileError, NotFittedError, integrate_pose, prepare_demos
from se3ds_gym.quaternion import quat_normalize


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


@pytest.fixture(scope="module")
def model(demos):
    return CLFSE3DS().fit(demos)


def _random_wsaqf(seed, n_terms=3):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3))
    p0 = a @ a.T + 0.1 * np.eye(3)
    b = rng.normal(size=(n_terms, 3, 3))
    p = b @ np.swapaxes(b, 1, 2)
    return p0, p, rng.normal(size=(n_terms, 3))


vectors = st.lists(st.floats(-5, 5, allow_nan=False), min_size=3, max_size=3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), y=vectors)
def test_wsaqf_is_positive_definite_and_increases_along_rays(seed, y):
    p0, p, mu = _random_wsaqf(seed)
    v, g = wsaqf_value_grad(y[None], p0, p, mu)
    if np.linalg.norm(y) < 1e-9:
        return
    assert v[0] >= np.linalg.eigvalsh(p0).min() * (y @ y) * (1 - 1e-9)
    # y . grad W >= 2 y^T P0 y: no critical point but the origin
    assert y @ g[0] >= 2 * y @ p0 @ y * (1 - 1e-9)
    ts = np.linspace(0.1, 2.0, 20)
    vs, _ = wsaqf_value_grad(ts[:, None] * y[None], p0, p, mu)
    assert np.all(np.diff(vs) > 0)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), y=vectors)
def test_wsaqf_gradient_matches_finite_differences(seed, y):
    p0, p, mu = _random_wsaqf(seed)
    _, g = wsaqf_value_grad(y[None], p0, p, mu)
    h = 1e-7  # central differences; the second derivative jumps where an a_l changes sign
    num = [
        (wsaqf_value_grad((y + h * e)[None], p0, p, mu)[0] - wsaqf_value_grad((y - h * e)[None],
         p0, p, mu)[0])[0] / (2 * h) for e in np.eye(3)
    ]  # fmt: skip
    np.testing.assert_allclose(
        g[0],
        num,
        rtol=1e-4,
        atol=1e-4 * (1 + np.abs(g).max()) + 1e-6 * np.abs(p).sum() * np.abs(mu).sum(),
    )


def test_wsaqf_fit_gradient_and_condition_bound():
    rng = np.random.default_rng(0)
    y = rng.normal(size=(200, 3))
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    theta = rng.normal(size=6 + 3 * 9)
    _, grad = _objective(theta, y, u, 3)
    num = np.array([
        (_objective(theta + 1e-6 * e, y, u, 3)[0] - _objective(theta - 1e-6 * e, y, u, 3)[0]) / 2e-6
        for e in np.eye(len(theta))
    ])  # fmt: skip
    np.testing.assert_allclose(grad, num, atol=1e-7)
    p0, p, _, _ = fit_wsaqf(y, -y + 0.1 * u, n_terms=2, max_iter=50, random_state=0)
    ev = np.linalg.eigvalsh(p0)
    assert ev.min() > 0 and ev.max() / ev.min() <= MAX_CONDITION + 1 + 1e-9
    assert all(np.linalg.eigvalsh(pl).min() >= -1e-12 for pl in p)


def test_wsaqf_fit_keeps_the_asymmetric_terms_bounded_on_a_stiff_dataset():
    # The shipped BoxOpening demos' orientation block: without bounds the criterion (which
    # ignores the scale of grad W) drove these terms to norms ~4e4 with centres ~100 spreads
    # away, and W spanned 12 orders of magnitude over the demos.
    from se3ds_gym.envs import load_default_demos

    demos = load_default_demos("se3ds_gym/BoxOpening-v0")
    m = CLFSE3DS(certify=False, random_state=0).fit(demos)
    lyap = m.lyapunov_quat_
    bound = 6 * FACTOR_BOUND**2  # |L|_F^2 <= 6 entries of at most FACTOR_BOUND
    assert all(np.linalg.eigvalsh(pl).max() <= bound + 1e-9 for pl in lyap["P"])
    # the centres lie in the box of the samples the fit sees: the prepared (smoothed, aligned)
    # demos, whose range differs slightly from the raw demos'
    prep = prepare_demos(
        demos, smoothing_window=m.smoothing_window, align_attractor=m.align_attractor
    )
    x = chart(m.attractor_quat_, prep.quat) / m.params_[13]
    assert np.all(lyap["mu"] >= x.min(axis=0) - 1e-9) and np.all(lyap["mu"] <= x.max(axis=0) + 1e-9)
    pos = np.concatenate([d.pos for d in demos])
    quat = np.concatenate([d.quat for d in demos])
    v = m.lyapunov(pos, quat)
    assert v.max() / np.median(v) < 1e6


def test_a_curved_demo_that_climbs_a_quadratic_descends_the_learned_wsaqf():
    s = np.linspace(0, 1, 300)[:, None]
    # moves away from the goal first (|y| grows), then comes back
    y = (1 - s) * np.array([3.0, 0, 0]) + np.sin(np.pi * s) * np.array([4.0, 3.0, 0])
    vel = np.gradient(y, axis=0)
    climbs_quadratic = np.mean(np.sum(y * vel, axis=1) > 0)
    p0, p, mu, _ = fit_wsaqf(y, vel, n_terms=3, max_iter=300, random_state=0)
    _, g = wsaqf_value_grad(y, p0, p, mu)
    climbs_learned = np.mean(np.sum(g * vel, axis=1) > 0)
    assert climbs_quadratic > 0.2
    assert climbs_learned < 0.5 * climbs_quadratic


def test_fit_returns_self_with_learned_attributes_and_a_passed_certificate(model):
    assert model.n_params_ > 0
    assert model.certificate_.passed, model.certificate_.reason
    assert model.samples_.shape[1] == 6 and model.velocities_.shape == model.samples_.shape
    assert clone(model).get_params() == model.get_params()
    assert not hasattr(clone(model), "samples_")


def test_lyapunov_is_zero_only_at_the_attractor_and_even_in_q(model, rng):
    p_att, q_att = model.attractor_pos_, model.attractor_quat_
    assert model.lyapunov(p_att, q_att) == pytest.approx(0.0, abs=1e-12)
    assert model.lyapunov(p_att, -q_att) == pytest.approx(0.0, abs=1e-12)
    pos = p_att + rng.normal(scale=10.0, size=(200, 3))
    quat = quat_normalize(rng.normal(size=(200, 4)))
    v = model.lyapunov(pos, quat)
    assert np.all(v > 0)
    np.testing.assert_array_equal(v, model.lyapunov(pos, -quat))
    lin, ang = model.predict(pos, quat)
    lin2, ang2 = model.predict(pos, -quat)
    np.testing.assert_array_equal(lin, lin2)
    np.testing.assert_array_equal(ang, ang2)


def test_commanded_twist_decreases_v_in_continuous_time_and_over_one_step(model, rng):
    lo, hi = model.pos_bounds_
    pos = lo + rng.uniform(-0.5, 1.5, size=(2000, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(2000, 4)))
    # rotations by exactly pi from the attractor too
    axis = rng.normal(size=(200, 3))
    axis *= (np.pi / 2) / np.linalg.norm(axis, axis=1, keepdims=True)
    pos = np.concatenate([pos, pos[:200]])
    quat = np.concatenate([quat, quat_from_chart(model.attractor_quat_, axis)])
    v0 = model.lyapunov(pos, quat)
    lin, ang = model.predict(pos, quat)
    h = 1e-6
    v_h = model.lyapunov(*integrate_pose(pos, quat, lin, ang, h))
    c_min = 2.0 ** -model.params_[11] * min(model.params_[6], model.params_[7])
    assert np.all((v_h - v0) / h <= -0.5 * c_min * v0)
    v_dt = model.lyapunov(*integrate_pose(pos, quat, lin, ang, model.dt_))
    assert np.all(v_dt < v0)


def test_random_starts_on_both_covers_and_at_pi_converge(model, rng):
    n = 60
    lo, hi = model.pos_bounds_
    pos = lo + rng.uniform(-0.5, 1.5, size=(n, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(n, 4)))
    axis = rng.normal(size=(10, 3))
    axis *= (np.pi / 2) / np.linalg.norm(axis, axis=1, keepdims=True)
    pos = np.concatenate([pos, pos, pos[:10]])
    quat = np.concatenate([quat, -quat, quat_from_chart(model.attractor_quat_, axis)])
    dt = model.dt_
    for _ in range(int(10 * model.time_scale_ / dt)):
        lin, ang = model.predict(pos, quat)
        pos, quat = integrate_pose(pos, quat, lin, ang, dt)
    ext = np.max(hi - lo)
    assert np.all(np.linalg.norm(pos - model.attractor_pos_, axis=1) < 0.005 * ext)
    assert np.all(np.linalg.norm(chart(model.attractor_quat_, quat), axis=1) < 0.01)


def test_reproduces_a_demo_that_moves_away_from_the_goal(model, demos):
    from se3ds_gym import rollout

    d = demos[0]
    r = rollout(model, d.pos[0], d.quat[0], dt=float(d.dt[0]), n_steps=d.n_samples)
    assert np.max(np.linalg.norm(r.pos[0] - d.pos, axis=1)) < 0.05 * np.ptp(d.pos, axis=0).max()


def independent_regression(model, pos, quat):
    """The regressor ``f`` (B, 6) of the module docstring, in numpy (the prior through its own
    ``predict`` and the inverse chart Jacobian), away from the attractor's blend."""
    if model.prior == "se3lpvds-wide":
        from test_policy_clf_wide import independent_wide_regression

        return independent_wide_regression(model, pos, quat)
    w, h, kappa = model.params_[0], model.params_[1], model.params_[2]
    fade, flat, kappa_far, r_far = model.params_[[14, 15, 17, 18]]
    x = chart(model.attractor_quat_, quat)
    zq = np.concatenate([pos - model.attractor_pos_, w * x], axis=1)
    d2 = np.sum((model.samples_[None] - zq[:, None]) ** 2, axis=2)
    dmin = d2.min(axis=1, keepdims=True)
    wt = np.exp(-(d2 - dmin) / (2 * h * h))
    wt /= wt.sum(axis=1, keepdims=True)
    to_data = wt @ model.samples_ - zq
    res = wt @ model.velocities_ + kappa * to_data
    back = kappa_far * (1 - np.exp(-0.5 * (dmin / r_far**2) ** 2)) * to_data if r_far > 0 else 0
    if model.prior_ is None:
        return res + back
    lin, ang = model.prior_.predict(pos, quat)
    xdot = chart_velocity_from_angular_velocity(model.attractor_quat_, x, ang)
    a = np.exp(-0.5 * np.maximum(0.0, np.sqrt(dmin) - flat) ** 2 / fade**2)
    return np.concatenate([lin, w * xdot], axis=1) + a * res + back


def test_predict_matches_an_independent_numpy_regression_away_from_corrections(model, demos):
    # at the demos' own samples, far from the attractor, the correction is mostly inactive:
    # the twist is the regression's
    d = demos[1]
    i = np.arange(10, 60, 5)
    lin, _ = model.predict(d.pos[i], d.quat[i])
    f = independent_regression(model, d.pos[i], d.quat[i])
    close = np.linalg.norm(lin - f[:, :3], axis=1) < 1e-6 * (1 + np.linalg.norm(f[:, :3], axis=1))
    assert close.mean() >= 0.5


def test_save_load_round_trip_gives_identical_predictions(model, tmp_path, rng):
    path = model.save(tmp_path / "clf")
    loaded = CLFSE3DS.load(path)
    pos = model.attractor_pos_ + rng.normal(scale=5.0, size=(50, 3))
    quat = quat_normalize(rng.normal(size=(50, 4)))
    for a, b in zip(model.predict(pos, quat), loaded.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)
    assert loaded.certificate_.passed
    assert loaded.n_params_ == model.n_params_


def test_loading_refuses_a_corrupted_or_uncertified_model(model, tmp_path):
    import json
    import zipfile

    path = model.save(tmp_path / "clf")
    with zipfile.ZipFile(path) as z:
        files = {n: z.read(n) for n in z.namelist()}
    bad = dict(files)
    arr = np.load(path, allow_pickle=False)
    p0 = -np.eye(3)
    import io

    buf = io.BytesIO()
    np.save(buf, p0)
    bad["P0_pos.npy"] = buf.getvalue()
    out = tmp_path / "bad.npz"
    with zipfile.ZipFile(out, "w") as z:
        for n, b in bad.items():
            z.writestr(n, b)
    with pytest.raises(ModelFileError, match="inconsistent CLFSE3DS model file"):
        CLFSE3DS.load(out)
    header = json.loads(bytes(arr["__header__"]).decode()) if "__header__" in arr else None
    assert header is None or header["kind"] == "CLFSE3DS"
    with pytest.raises(ModelFileError, match="holds a 'CLFSE3DS' model"):
        from policies import SE3LPVDS

        SE3LPVDS.load(path)


def test_fit_refuses_an_uncertifiable_model(demos):
    # no halving and a huge guaranteed rate: one Euler step overshoots somewhere
    with pytest.raises(CertificateError, match=r"CLFSE3DS\.fit: "):
        CLFSE3DS(rate=2000.0, far_rate=2000.0, n_halvings=0, pull=0.0).fit(demos)
    m = CLFSE3DS(rate=2000.0, far_rate=2000.0, n_halvings=0, pull=0.0, certify=False).fit(demos)
    assert not check_clf_certificate(m).passed
    assert m.certificate_ is None


def test_predict_before_fit_raises_not_fitted():
    with pytest.raises(NotFittedError, match="not fitted"):
        CLFSE3DS().predict(np.zeros(3), np.array([1.0, 0, 0, 0]))
    with pytest.raises(NotFittedError):
        CLFSE3DS().lyapunov(np.zeros(3), np.array([1.0, 0, 0, 0]))


def test_bad_input_is_refused_like_the_other_estimators(demos, model):
    with pytest.raises(ValueError, match="at least one Demonstration"):
        CLFSE3DS().fit([])
    other = Demonstration(t=demos[0].t, pos=demos[0].pos / 100, quat=demos[0].quat, pos_unit="m")
    with pytest.raises(ValueError, match="one position unit"):
        CLFSE3DS().fit([demos[0], other])
    with pytest.raises(ValueError, match=r"pos: expected shape \(3\), got \(2,\)"):
        model.predict(np.zeros(2), np.array([1.0, 0, 0, 0]))
    with pytest.raises(ValueError, match="unit quaternions"):
        model.predict(np.zeros(3), np.array([2.0, 0, 0, 0]))
    with pytest.raises(ValueError, match="non-finite"):
        model.lyapunov(np.array([0.0, np.nan, 0.0]), np.array([1.0, 0, 0, 0]))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"bandwidth": 0.0}, "bandwidth: expected a finite number > 0"),
        ({"rate": -1.0}, "rate: expected a finite number > 0"),
        ({"pull": float("nan")}, "pull: expected a finite number >= 0"),
        ({"n_terms": 1.5}, "n_terms: expected an int >= 0"),
        ({"max_samples": 0}, "max_samples: expected an int > 0"),
        ({"band_fraction": 1.0}, r"band_fraction: expected a number in \(0, 1\)"),
        ({"certify": "yes"}, "certify: expected a bool"),
        ({"prior": "gmm"}, r'Invalid prior "gmm". Must be one of \['),
        ({"residual_width": 0.0}, "residual_width: expected a finite number > 0"),
        ({"random_state": 1.5}, "random_state"),
        ({"smoothing_window": -0.1}, "smoothing_window"),
        ({"align_attractor": "yes"}, "align_attractor"),
    ],
)
def test_invalid_hyperparameters_are_named(demos, kwargs, message):
    with pytest.raises(ValueError, match=message):
        CLFSE3DS(**kwargs).fit(demos)


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_a_state_twist_does_not_depend_on_its_batch(model, demos, seed):
    """The kernel reuses its scratch from state to state and runs a large batch in parallel
    chunks: every state's twist is still exactly the one it gets alone (any order, any batch)."""
    from policies import _clf_kernels

    rng = np.random.default_rng(seed)
    pos = np.concatenate([d.pos for d in demos])
    quat = np.concatenate([d.quat for d in demos])
    n = _clf_kernels._PARALLEL_MIN_BATCH + 100
    i = rng.integers(0, len(pos), n)
    scale = rng.choice([0.01, 1.0, 50.0], size=(n, 1))  # on, near and far from the samples
    p = pos[i] + scale * rng.normal(size=(n, 3))
    q = quat_normalize(quat[i] + rng.choice([0.01, 1.0], size=(n, 1)) * rng.normal(size=(n, 4)))
    lin, ang = model.predict(p, q)  # the parallel loop
    perm = rng.permutation(n)
    lin_p, ang_p = model.predict(p[perm], q[perm])
    np.testing.assert_array_equal(lin_p, lin[perm])
    np.testing.assert_array_equal(ang_p, ang[perm])
    for k in rng.integers(0, n, 20):  # the serial loop, one state at a time
        lk, ak = model.predict(p[k], q[k])
        np.testing.assert_array_equal(lk, lin[k])
        np.testing.assert_array_equal(ak, ang[k])


def test_tree_search_gives_the_scan_result(demos, rng):
    # the kernel without a prior (the wide prior's trees: tests/test_policy_clf_wide.py)
    model = CLFSE3DS(prior="none").fit(demos)
    from policies import _clf_kernels, _kdtree

    pos = np.concatenate([d.pos for d in demos])
    quat = np.concatenate([d.quat for d in demos])
    i = rng.integers(0, len(pos), 900)
    p = pos[i] + rng.normal(scale=0.5, size=(900, 3))
    q = quat_normalize(quat[i] + rng.normal(scale=0.01, size=(900, 4)))
    p = np.concatenate([p, model.attractor_pos_ + rng.normal(scale=50.0, size=(200, 3))])
    q = np.concatenate([q, quat_normalize(rng.normal(size=(200, 4)))])
    # one leaf holding every sample: the search scans them all
    scan = _kdtree.build(model.samples_, model.velocities_, leaf_size=len(model.samples_))
    assert scan[3].shape[0] == 1
    full = (*model._kernel[:11], *scan)
    for b in (len(p), 7):  # the parallel and the serial loop
        for a, c in zip(
            _clf_kernels.evaluate(model._kernel, p[:b], q[:b]),
            _clf_kernels.evaluate(full, p[:b], q[:b]),
            strict=True,
        ):
            np.testing.assert_allclose(a, c, rtol=1e-9, atol=1e-12)
