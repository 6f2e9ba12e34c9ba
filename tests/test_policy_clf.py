"""CLFSE3DS: the WSAQF Lyapunov functions' properties that the proof uses, the twist against an
independent numpy computation in every branch, the estimator contract."""

from __future__ import annotations

import numpy as np
import pytest
from clf_reference import twist as reference_twist
from clf_reference import value as reference_value
from hypothesis import given, settings
from hypothesis import strategies as st
from policy_synthetic import synthetic_demos
from sklearn.base import clone

from policies import CLFSE3DS, WSAQF, CertificateError, SE3LPVDSPrior
from policies._chart import quat_from_chart
from policies.clf.file import from_state
from policies.clf.lyapunov import (
    FACTOR_BOUND,
    MAX_CONDITION,
    WSAQFParams,
    _objective,
    bound_over_ball,
    fit_wsaqf,
    max_over_box,
    wsaqf_value_grad,
)
from se3ds_gym import Demonstration, NotFittedError, integrate_pose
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
    return WSAQFParams(p0, p, rng.normal(size=(n_terms, 3)))


vectors = st.lists(st.floats(-5, 5, allow_nan=False), min_size=3, max_size=3).map(np.array)


# ---------------------------------------------------------------- the Lyapunov functions
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), y=vectors)
def test_wsaqf_is_positive_definite_and_increases_along_rays(seed, y):
    par = _random_wsaqf(seed)
    v, g = wsaqf_value_grad(y[None], *par)
    if np.linalg.norm(y) < 1e-9:
        return
    assert v[0] >= np.linalg.eigvalsh(par.p0).min() * (y @ y) * (1 - 1e-9)
    # y . grad W >= 2 y^T P0 y: no critical point but the origin
    assert y @ g[0] >= 2 * y @ par.p0 @ y * (1 - 1e-9)
    ts = np.linspace(0.1, 2.0, 20)
    vs, _ = wsaqf_value_grad(ts[:, None] * y[None], *par)
    assert np.all(np.diff(vs) > 0)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 10_000), y=vectors, t=st.floats(0.0, 1.0))
def test_wsaqf_shrinks_at_least_quadratically_under_contraction(seed, y, t):
    # W(t y) <= t^2 W(y), the contraction step of the proof; and y . grad W >= 2 W
    par = _random_wsaqf(seed)
    (v,), (g,) = wsaqf_value_grad(y[None], *par)
    (vt,), _ = wsaqf_value_grad(t * y[None], *par)
    assert vt <= t * t * v * (1 + 1e-12) + 1e-300
    assert y @ g >= 2 * v * (1 - 1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), a=vectors, b=vectors, t=st.floats(0.0, 1.0))
def test_wsaqf_is_convex(seed, a, b, t):
    par = _random_wsaqf(seed)
    (va, vb, vm), _ = wsaqf_value_grad(np.stack([a, b, t * a + (1 - t) * b]), *par)
    assert vm <= t * va + (1 - t) * vb + 1e-9 * (1 + abs(va) + abs(vb))


def test_the_box_maximum_is_a_corner_and_the_ball_bound_holds(rng):
    for seed in range(5):
        par = _random_wsaqf(seed)
        lo, hi = rng.normal(size=3) - 2.0, rng.normal(size=3) + 2.0
        grid = lo + rng.uniform(size=(20000, 3)) * (hi - lo)
        v, _ = wsaqf_value_grad(grid, *par)
        assert v.max() <= max_over_box(par, lo, hi) * (1 + 1e-12)
        u = rng.normal(size=(20000, 3))
        u *= 1.7 / np.linalg.norm(u, axis=1, keepdims=True)
        vu, _ = wsaqf_value_grad(u * rng.uniform(size=(20000, 1)) ** 0.3, *par)
        assert vu.max() <= bound_over_ball(par, 1.7)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), y=vectors)
def test_wsaqf_gradient_matches_finite_differences(seed, y):
    par = _random_wsaqf(seed)
    _, g = wsaqf_value_grad(y[None], *par)
    eps = 1e-6
    fd = np.empty(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        vp, _ = wsaqf_value_grad((y + e)[None], *par)
        vm, _ = wsaqf_value_grad((y - e)[None], *par)
        fd[i] = (vp[0] - vm[0]) / (2 * eps)
    # W is C^1 but not C^2 where an asymmetric term switches on: the central difference errs by
    # about eps times the jump of its second derivative there, 2 |P_l (2y - mu_l)|^2
    jump = sum(
        2 * np.linalg.norm(pl @ (2 * y - ml)) ** 2 for pl, ml in zip(par.p, par.mu, strict=True)
    )
    (v,), _ = wsaqf_value_grad(y[None], *par)
    np.testing.assert_allclose(g[0], fd, rtol=1e-5, atol=eps * jump + 1e-7 * (1 + v))


def test_wsaqf_fit_gradient_and_condition_bound(rng):
    y = rng.normal(size=(200, 3))
    v = -y + 0.3 * rng.normal(size=(200, 3))
    nt = 6
    theta = rng.normal(size=nt + 3 * (nt + 3))
    _, grad = _objective(theta, y, v / np.linalg.norm(v, axis=1, keepdims=True), 3)
    fd = np.empty_like(theta)
    for i in range(len(theta)):
        e = np.zeros_like(theta)
        e[i] = 1e-6
        u = v / np.linalg.norm(v, axis=1, keepdims=True)
        fd[i] = (_objective(theta + e, y, u, 3)[0] - _objective(theta - e, y, u, 3)[0]) / 2e-6
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-7)
    p0, p, mu, _ = fit_wsaqf(y, v, n_terms=3, max_iter=50, random_state=0)
    eig = np.linalg.eigvalsh(p0)
    assert eig.min() > 0 and eig.max() / eig.min() <= MAX_CONDITION + 1 + 1e-9
    assert np.all(np.linalg.eigvalsh(p) >= -1e-12)
    assert np.all(mu >= y.min(axis=0) - 1e-9) and np.all(mu <= y.max(axis=0) + 1e-9)
    assert np.all(np.abs(np.linalg.cholesky(p + 1e-12 * np.eye(3))) <= FACTOR_BOUND * 3)


# ---------------------------------------------------------------- the twist
def _poses_everywhere(model, demos, rng, n=400):
    """Random poses in the box scaled by 2, poses near the samples and near the attractor
    (down to 1e-6 extents), rotations near pi, far poses, and the attractor itself."""
    lo, hi = model.pos_bounds_
    s = model.scales_
    parts_p, parts_q = [], []
    parts_p.append(lo + rng.uniform(-0.5, 1.5, (n, 3)) * (hi - lo))
    parts_q.append(quat_normalize(rng.normal(size=(n, 4))))
    near = np.concatenate([d.pos[::9] for d in demos])
    parts_p.append(near + rng.normal(scale=s.h, size=near.shape))
    parts_q.append(np.concatenate([d.quat[::9] for d in demos]))
    r = 10.0 ** rng.uniform(-6, 0, (n, 1))
    dirs = rng.normal(size=(n, 6))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    parts_p.append(model.attractor_pos_ + r * s.extent * dirs[:, :3])
    parts_q.append(quat_from_chart(model.attractor_quat_, r * dirs[:, 3:]))
    ax = rng.normal(size=(50, 3))
    ax *= (
        0.5 * np.pi * rng.uniform(0.86, 0.999, (50, 1)) / np.linalg.norm(ax, axis=1, keepdims=True)
    )
    parts_p.append(lo + rng.uniform(size=(50, 3)) * (hi - lo))
    parts_q.append(quat_from_chart(model.attractor_quat_, ax))
    parts_p.append(model.attractor_pos_ + 1e7 * s.extent * rng.normal(size=(5, 3)))
    parts_q.append(quat_normalize(rng.normal(size=(5, 4))))
    parts_p.append(model.attractor_pos_[None])
    parts_q.append(model.attractor_quat_[None])
    return np.concatenate(parts_p), np.concatenate(parts_q)


def _assert_twists_match(model, pos, quat):
    lin, ang = model.predict(pos, quat)
    rl, ra, branch = reference_twist(model, pos, quat)
    for got, want in ((lin, rl), (ang, ra)):
        err = np.linalg.norm(got - want, axis=1) / (1 + np.linalg.norm(want, axis=1))
        assert err.max() < 1e-9, f"twist differs from the reference at {np.argmax(err)}"
    return branch


def test_the_twist_is_the_independent_computation_in_every_branch(model, demos, rng):
    pos, quat = _poses_everywhere(model, demos, rng)
    branch = _assert_twists_match(model, pos, quat)
    assert {0, 6, 7} <= set(branch.tolist())
    # a model whose regressor is far too fast: the corrected velocity overshoots, so the step
    # falls back on the blends and on the contraction itself
    fast = clone(model)
    state = {k: getattr(model, k) for k in vars(model) if k.endswith("_") and k != "selection_"}
    state["targets_"] = model.targets_ * 1e6
    state["scales_"] = model.scales_._replace(
        speed_pos=model.scales_.speed_pos * 1e6, speed_quat=model.scales_.speed_quat * 1e6
    )
    from_state(fast, state)
    branch = _assert_twists_match(fast, pos, quat)
    assert set(range(8)) <= set(branch.tolist()), np.bincount(branch, minlength=8)


def test_every_emitted_twist_meets_the_guarantee_over_one_euler_step(model, demos, rng):
    for m in (model, CLFSE3DS(prior=None).fit(demos)):
        pos, quat = _poses_everywhere(m, demos, rng)
        lin, ang = m.predict(pos, quat)
        v0, _, _, _ = reference_value(m, pos, quat)
        v1, _, _, _ = reference_value(m, *integrate_pose(pos, quat, lin, ang, m.scales_.dt))
        g = m.guarantee_
        from policies.clf.guarantee import level_rate

        c = level_rate(g.rates, g.log_v_tol, g.log_v_max, np.where(v0 > 0, v0, 1.0))
        # within the far field's radius the guaranteed rate, beyond it a decrease
        far = np.abs(pos - m.attractor_pos_).max(axis=1) > 1e6 * m.scales_.extent
        ok = (v0 > 0) & ~far
        assert np.all(v1[ok] <= (1 - c[ok] * m.scales_.dt) * v0[ok] * (1 + 1e-12))
        assert far.sum() == 5 and np.all(v1[far] < v0[far])


def test_q_and_minus_q_give_the_same_twist_and_batches_do_not_matter(model, demos, rng):
    pos, quat = _poses_everywhere(model, demos, rng, n=100)
    lin, ang = model.predict(pos, quat)
    lin2, ang2 = model.predict(pos, -quat)
    np.testing.assert_allclose(lin, lin2, rtol=0, atol=1e-12 * (1 + np.abs(lin).max()))
    np.testing.assert_allclose(ang, ang2, rtol=0, atol=1e-12 * (1 + np.abs(ang).max()))
    big_p = np.concatenate([pos] * 12)  # past the parallel threshold
    big_q = np.concatenate([quat] * 12)
    bl, _ = model.predict(big_p, big_q)
    np.testing.assert_array_equal(bl[: len(pos)], lin)
    for i in (0, 7, len(pos) - 1):
        sl, sa = model.predict(pos[i], quat[i])
        np.testing.assert_array_equal(sl, lin[i])
        np.testing.assert_array_equal(sa, ang[i])


def test_predict_is_finite_at_every_finite_pose(model):
    pos = np.array([[1e100, -1e100, 3.0], [1e300, 1e300, -1e300], [-1.7e308, 0.0, 0.0]])
    quat = quat_normalize(np.array([[1.0, 2, 3, 4], [0.3, -1, 0.2, 0.1], [1.0, 0, 0, 0]]))
    lin, ang = model.predict(pos, quat)
    assert np.all(np.isfinite(lin)) and np.all(np.isfinite(ang))
    # pointing at the goal, at the far field's speed
    e = pos - model.attractor_pos_
    e /= np.abs(e).max(axis=1, keepdims=True)
    assert np.all(np.sum(lin * e, axis=1) < 0)


def test_chunked_predict_equals_one_call(model, rng, monkeypatch):
    from policies.clf import estimator

    pos = model.attractor_pos_ + rng.normal(scale=10.0, size=(2500, 3))
    quat = quat_normalize(rng.normal(size=(2500, 4)))
    lin, ang = model.predict(pos, quat)
    monkeypatch.setattr(estimator, "PREDICT_CHUNK", 1000)
    lc, ac = model.predict(pos, quat)
    np.testing.assert_array_equal(lin, lc)
    np.testing.assert_array_equal(ang, ac)


# ---------------------------------------------------------------- the estimator contract
def test_fit_returns_self_with_learned_attributes_and_a_passed_certificate(model):
    for name in ("samples_", "targets_", "flow_", "scales_", "guarantee_", "certificate_"):
        assert hasattr(model, name)
    assert model.certificate_.passed
    assert model.certificate_.convergence_time_s == model.guarantee_.convergence_time_s
    assert model.guarantee_.convergence_time_s <= 20 * model.scales_.time_scale
    assert len(model.get_params(deep=False)) <= 12


def test_clone_and_nested_set_params_leave_the_shared_defaults_alone(demos):
    a = CLFSE3DS()
    b = clone(a).set_params(prior__agreement_power=2.0, lyapunov__n_terms=1)
    assert b.prior.agreement_power == 2.0 and b.lyapunov.n_terms == 1
    assert a.prior.agreement_power == 0.5 and a.lyapunov.n_terms == 3
    assert CLFSE3DS().prior.agreement_power == 0.5
    assert clone(b).get_params()["prior__agreement_power"] == 2.0


def test_fit_refuses_an_uncertifiable_model_and_leaves_the_estimator_as_it_was(
    demos, model, monkeypatch
):
    import policies.clf.certificate as cert

    m = clone(model).fit(demos)
    before = m.samples_.copy()
    # a certificate that cannot pass: every rate doubled in what it checks
    real = cert.level_rate
    monkeypatch.setattr(cert, "level_rate", lambda *a: 2.0 * real(*a))
    with pytest.raises(CertificateError, match=r"CLFSE3DS\.fit: "):
        m.fit(demos[:2])
    np.testing.assert_array_equal(m.samples_, before)


def test_predict_before_fit_raises_not_fitted():
    with pytest.raises(NotFittedError, match="not fitted"):
        CLFSE3DS().predict(np.zeros(3), np.array([1.0, 0, 0, 0]))
    with pytest.raises(NotFittedError):
        CLFSE3DS().lyapunov_value(np.zeros(3), np.array([1.0, 0, 0, 0]))


def test_bad_input_is_refused_like_the_other_estimators(demos, model):
    with pytest.raises(ValueError, match="at least one Demonstration"):
        CLFSE3DS().fit([])
    other = Demonstration(t=demos[0].t, pos=demos[0].pos / 100, quat=demos[0].quat, pos_unit="m")
    with pytest.raises(ValueError, match="one position unit"):
        CLFSE3DS().fit([demos[0], other])
    with pytest.raises(ValueError, match=r"batch sizes differ"):
        model.predict(np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (3, 1)))
    with pytest.raises(ValueError):
        model.predict(np.full(3, np.nan), np.array([1.0, 0, 0, 0]))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bandwidth": -0.1}, "bandwidth"),
        ({"bandwidth": "wide"}, "bandwidth"),
        ({"orientation_scale": 0.0}, "orientation_scale"),
        ({"prior": "se3lpvds"}, "prior"),
        ({"prior": SE3LPVDSPrior(wide_bandwidth=-1.0)}, "prior.wide_bandwidth"),
        ({"prior": SE3LPVDSPrior(agreement_power=np.nan)}, "prior.agreement_power"),
        ({"prior": SE3LPVDSPrior(max_wide_samples=0)}, "prior.max_wide_samples"),
        ({"lyapunov": WSAQF(n_terms=-1)}, "lyapunov.n_terms"),
        ({"lyapunov": WSAQF(max_iter=2.5)}, "lyapunov.max_iter"),
        ({"lyapunov": "wsaqf"}, "lyapunov"),
        ({"convergence_horizon": 0.0}, "convergence_horizon"),
        ({"convergence_horizon": 1e9}, "convergence_horizon"),
        ({"max_samples": 0}, "max_samples"),
        ({"certify": 1}, "certify"),
        ({"random_state": -1}, "random_state"),
    ],
)
def test_invalid_hyperparameters_are_named(demos, kwargs, message):
    with pytest.raises(ValueError, match=message):
        CLFSE3DS(**kwargs).fit(demos)
    with pytest.raises(ValueError, match=message):
        CLFSE3DS(**kwargs).check_params()


def test_a_horizon_the_demos_step_cannot_follow_is_refused(demos):
    with pytest.raises(ValueError, match="convergence_horizon"):
        CLFSE3DS(convergence_horizon=0.05).fit(demos)


@pytest.mark.parametrize("version", [1, 2])
def test_files_of_the_first_clfse3ds_are_refused_with_a_message_to_refit(version):
    from pathlib import Path

    from se3ds_gym import ModelFileError

    path = Path(__file__).parent / "data" / f"model_v{version}_CLFSE3DS.npz"
    with pytest.raises(ModelFileError, match=f"version {version} CLFSE3DS file.*refit"):
        CLFSE3DS.load(path)
