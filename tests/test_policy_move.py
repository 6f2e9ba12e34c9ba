"""with_attractor of SE3LPVDS, LPVDS, QuaternionDS and DecoupledSE3DS: a new model at a new goal,
the original untouched; the twist against an independent computation (the warp from its
definition, its Jacobian by finite differences); the warp a diffeomorphism (Jacobian bound, the
goal mapped onto the fitted one, the identity away from it); stability and the guarantee at the
new goal from random starts on both covers; the openbox target; the file; bad goals refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from move_reference import checked_twist, jacobian, lyapunov, moved_twist, phi, weights
from policy_synthetic import synthetic_demos

from policies import (
    LPVDS,
    SE3LPVDS,
    DecoupledSE3DS,
    QuaternionDS,
    check_convergence,
    check_stability,
)
from policies._horizon import POS_TOL_FRACTION, QUAT_TOL, guaranteed_time
from policies._move import MIN_DETERMINANT
from se3ds_gym import ModelFileError, NotFittedError, quat_from_rotvec, quat_multiply, rollout
from se3ds_gym.model_file import load_model_file, save_model_file
from se3ds_gym.quaternion import quat_normalize

CLASSES = (SE3LPVDS, LPVDS, QuaternionDS)


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=150, seed=5)


@pytest.fixture(scope="module")
def fitted(demos):
    return {cls: cls().fit(demos) for cls in (*CLASSES, DecoupledSE3DS)}


def _extent(model):
    return float(np.linalg.norm(np.diff(model.pos_bounds_, axis=0)))


def _goal(model, fraction=0.2, degrees=20.0, seed=0):
    """The fitted goal moved by ``fraction`` of the extent in a random direction (clipped to the
    demos' box scaled by 2) and turned by ``degrees`` about a random axis (world frame)."""
    if isinstance(model, DecoupledSE3DS):
        model = model.position_model_
    rng = np.random.default_rng(seed)
    u = rng.normal(size=3)
    axis = rng.normal(size=3)
    p = model.attractor_pos_ + fraction * _extent(model) * u / np.linalg.norm(u)
    lo, hi = model.pos_bounds_
    p = np.clip(p, 1.5 * lo - 0.5 * hi, 1.5 * hi - 0.5 * lo)  # inside the box scaled by 2
    q = quat_multiply(
        quat_from_rotvec(np.deg2rad(degrees) * axis / np.linalg.norm(axis)), model.attractor_quat_
    )
    return p, q


@pytest.fixture(scope="module")
def moved(fitted):
    return {cls: m.with_attractor(*_goal(m)) for cls, m in fitted.items()}


def _poses(model, rng, n=300):
    """Poses in the demos' box scaled by 2, in the warp's support and near the new goal."""
    lo, hi = model.pos_bounds_
    w = model.warp_
    r_p = w.pos_outer if w.has_pos else float(np.linalg.norm(hi - lo))
    r_q = min(w.quat_outer, 1.0) if w.has_quat else 1.0
    pos = [lo + rng.uniform(-0.5, 1.5, (n, 3)) * (hi - lo)]
    quat = [quat_normalize(rng.normal(size=(n, 4)))]
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    pos.append(w.goal_pos + r_p * rng.uniform(0, 1.1, (n, 1)) * u)
    angle = 2 * np.arcsin(np.minimum(r_q * rng.uniform(0, 1.1, (n, 1)), 1.0))
    quat.append(quat_multiply(quat_from_rotvec(angle * a), w.goal_quat))
    tiny_p = w.pos_inner if w.has_pos else 1e-3
    tiny_q = w.quat_inner if w.has_quat else 1e-3
    pos.append(w.goal_pos + rng.normal(scale=tiny_p, size=(n, 3)))
    quat.append(quat_multiply(quat_from_rotvec(rng.normal(scale=tiny_q, size=(n, 3))), w.goal_quat))
    return np.concatenate(pos), np.concatenate(quat)


# ---------------------------------------------------------------- the new model


@pytest.mark.parametrize("cls", CLASSES)
def test_the_moved_model_is_new_and_the_original_untouched(cls, demos):
    model = cls().fit(demos)
    lo, hi = model.pos_bounds_
    rng = np.random.default_rng(0)
    pos = lo + rng.uniform(-0.5, 1.5, (200, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(200, 4)))
    before = model.predict(pos, quat)
    state = {k: np.copy(v) for k, v in vars(model).items() if isinstance(v, np.ndarray)}
    p, q = _goal(model)
    m = model.with_attractor(p, q)
    assert m is not model and type(m) is cls
    assert model.move_ is None and model.warp_ is None and m.move_ is not None
    for k, v in state.items():
        np.testing.assert_array_equal(getattr(model, k), v, err_msg=k)
    after = model.predict(pos, quat)
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(m.attractor_pos_, p)
    assert abs(abs(m.attractor_quat_ @ q) - 1) < 1e-12
    assert m.get_params() == model.get_params() and m.n_params_ == model.n_params_
    # the new goal is a rest point of the new field, and the fitted goal no longer is
    lin, ang = m.predict(p, q)
    np.testing.assert_allclose(lin, 0.0, atol=1e-12)
    np.testing.assert_allclose(ang, 0.0, atol=1e-12)
    lin0, ang0 = m.predict(model.attractor_pos_, model.attractor_quat_)
    assert np.linalg.norm(lin0) + np.linalg.norm(ang0) > 0


@pytest.mark.parametrize("cls", CLASSES)
def test_the_moved_twist_is_the_independent_computation(cls, moved, rng):
    m = moved[cls]
    pos, quat = _poses(m, rng)
    lin, ang = m.predict(pos, quat)
    rl, ra, which = checked_twist(m, pos, quat)
    sure = np.all(which != -2, axis=1)
    assert sure.mean() > 0.95
    np.testing.assert_allclose(
        lin[sure], rl[sure], rtol=1e-6, atol=1e-6 * (1 + np.abs(rl).max())
    )  # fmt: skip
    np.testing.assert_allclose(
        ang[sure], ra[sure], rtol=1e-6, atol=1e-6 * (1 + np.abs(ra).max())
    )  # fmt: skip
    # where the one-step check keeps it, the twist is the pullback itself
    pl, pa = moved_twist(m, pos, quat)
    kept = np.all(which == -1, axis=1)
    assert kept.mean() > 0.5
    np.testing.assert_allclose(lin[kept], pl[kept], rtol=1e-6, atol=1e-6 * (1 + np.abs(pl).max()))
    np.testing.assert_allclose(ang[kept], pa[kept], rtol=1e-6, atol=1e-6 * (1 + np.abs(pa).max()))
    # the chart velocity at the new goal and the gates at the warped poses
    _, xdot = m.predict_tangent(pos[:50], quat[:50])
    from policies._chart import angular_velocity_from_chart_velocity, chart

    x = chart(m.attractor_quat_, quat[:50])
    np.testing.assert_allclose(
        angular_velocity_from_chart_velocity(m.attractor_quat_, x, xdot), ang[:50], atol=1e-9
    )
    from policy_reference import gamma_reference

    pz, qz = phi(m.warp_, pos, quat)
    np.testing.assert_allclose(m.gamma(pos, quat), gamma_reference(m, pz, qz), atol=1e-9)


def _half_angle_sine(q, goal):
    return np.sqrt(np.maximum(1.0 - (q @ goal) ** 2, 0.0))


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda v: np.linalg.norm(v) > 1e-3),
    st.tuples(*[st.floats(-1, 1)] * 3),
    st.floats(0.0, np.pi),
    st.tuples(*[st.floats(-50, 50)] * 3),
    st.floats(1e-4, 0.2),
    st.booleans(),
)
def test_one_step_turns_the_half_angle_sine_by_at_most_half_the_step(g, axis, angle, w, h, flip):
    """The bound behind the kernel's shortcut (no orientation check where one step cannot reach
    the warp's support): ``d(Exp(h omega) q) >= d(q) - h |omega| / 2`` with ``d`` the sine of half
    the angle to the goal, on both covers, from the goal to the antipode."""
    goal = np.asarray(g) / np.linalg.norm(g)
    a = np.asarray(axis)
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-9 else np.array([1.0, 0.0, 0.0])
    q = quat_multiply(quat_from_rotvec(angle * a), goal)
    q = -q if flip else q
    omega = np.asarray(w)
    after = quat_multiply(quat_from_rotvec(h * omega), q)
    step = 0.5 * h * np.linalg.norm(omega)
    assert _half_angle_sine(after, goal) >= _half_angle_sine(q, goal) - step - 1e-12


@pytest.mark.parametrize("cls", (SE3LPVDS, QuaternionDS))
def test_a_step_into_the_orientation_support_from_outside_it_is_checked(cls, moved, rng):
    """Orientations just outside the warp's orientation support whose Euler step enters it
    (within ``h |omega| / 2`` of its edge, where the kernel may not skip the check): the twist
    is the independent computation's (which checks every such step)."""
    m = moved[cls]
    w = m.warp_
    n = 3000
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    pos = w.goal_pos + rng.normal(size=(n, 3)) * _extent(m)
    pa = np.ones((n, 3))
    for _ in range(3):  # the band one step wide at the twist there
        d = w.quat_outer + rng.uniform(0.0, 1.0, n) * (0.5 * w.step * np.linalg.norm(pa, axis=1))
        angle = 2 * np.arcsin(np.minimum(d, 1.0))
        quat = quat_multiply(quat_from_rotvec(angle[:, None] * axis), w.goal_quat)
        _, pa = moved_twist(m, pos, quat)
    assert np.all(weights(w, pos, quat)[1] == 0)
    enters = weights(w, pos, quat_multiply(quat_from_rotvec(w.step * pa), quat))[1] > 0
    assert enters.sum() >= 100, enters.sum()
    lin, ang = m.predict(pos[enters], quat[enters])
    rl, ra, which = checked_twist(m, pos[enters], quat[enters])
    sure = which[:, 1] != -2
    assert sure.mean() > 0.9
    # (the reference's Jacobian is by finite differences, least accurate at the band's edge)
    np.testing.assert_allclose(ang[sure], ra[sure], rtol=1e-4, atol=1e-4 * (1 + np.abs(ra).max()))
    np.testing.assert_allclose(lin[sure], rl[sure], rtol=1e-4, atol=1e-4 * (1 + np.abs(rl).max()))


@pytest.mark.parametrize("cls", CLASSES)
def test_the_one_step_check_corrects_a_coarse_step_as_described(cls):
    # the shipped BoxOpening demos (h / T = 1 %): the pullback's Euler step does not always
    # lower W enough in the warp's band; the emitted twist is then the first accepted blend
    from se3ds_gym.envs import load_default_demos

    model = cls().fit(load_default_demos("se3ds_gym/BoxOpening-v0"))
    m = model.with_attractor(*_goal(model, 0.1, 10.0, seed=5))
    pos, quat = _poses(m, np.random.default_rng(0), n=250)
    lin, ang = m.predict(pos, quat)
    rl, ra, which = checked_twist(m, pos, quat)
    corrected = np.any(which >= 0, axis=1)
    assert corrected.sum() >= (1 if cls is QuaternionDS else 20)
    sure = np.all(which != -2, axis=1)
    np.testing.assert_allclose(lin[sure], rl[sure], rtol=1e-6, atol=1e-6 * (1 + np.abs(rl).max()))
    np.testing.assert_allclose(ang[sure], ra[sure], rtol=1e-6, atol=1e-6 * (1 + np.abs(ra).max()))
    # every emitted step lowers W, and the corrected twists still descend in continuous time
    from se3ds_gym.kinematics import integrate_pose

    w0 = lyapunov(m, pos, quat)
    w1 = lyapunov(m, *integrate_pose(pos, quat, lin, ang, m.dt_))
    for a, b in zip(w0, w1, strict=True):
        live = a > 1e-20
        assert np.all(b[live] < a[live])
    assert check_stability(m, n_states=3000).passed


def test_a_large_batch_is_the_same_as_small_ones(moved, rng):
    from policies import _kernels

    m = moved[SE3LPVDS]
    n = _kernels.CHUNK_STATES + 500
    pos, quat = _poses(m, rng, n=n // 3 + 1)
    pos, quat = pos[:n], quat[:n]
    lin, ang = m.predict(pos, quat)
    for s in (0, 1000, n - 700):
        a, b = m.predict(pos[s : s + 700], quat[s : s + 700])
        np.testing.assert_array_equal(a, lin[s : s + 700])
        np.testing.assert_array_equal(b, ang[s : s + 700])
    a, b = m.predict(pos[5], quat[5])
    np.testing.assert_array_equal(a, lin[5])


@pytest.mark.parametrize("cls", CLASSES)
def test_away_from_the_goal_the_field_is_the_fitted_systems(cls, fitted, moved, rng):
    # beyond the warp's support phi is the identity: the fitted gates and systems, with the
    # floor's speed of the moved guarantee (the same where the floor does not bind)
    from move_reference import fitted_field
    from policy_reference import twist_reference

    model, m = fitted[cls], moved[cls]
    lo, hi = model.pos_bounds_
    pos = lo + rng.uniform(-0.5, 1.5, (3000, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(3000, 4)))
    b_p, b_q = weights(m.warp_, pos, quat)
    lin0, ang0 = model.predict(pos, quat)
    from se3ds_gym.kinematics import integrate_pose

    n_p, n_q = weights(m.warp_, *integrate_pose(pos, quat, lin0, ang0, m.dt_))
    # beyond the support and more than one step from it (the one-step check looks one step on)
    far = (b_p == 0.0) & (b_q == 0.0) & (n_p == 0.0) & (n_q == 0.0)
    assert far.sum() > 100
    lin, ang = m.predict(pos[far], quat[far])
    rl, ra = twist_reference(fitted_field(m), pos[far], quat[far])
    np.testing.assert_allclose(lin, rl, rtol=1e-7, atol=1e-9 * (1 + np.abs(rl).max()))
    np.testing.assert_allclose(ang, ra, rtol=1e-7, atol=1e-9 * (1 + np.abs(ra).max()))
    lin0, ang0 = model.predict(pos[far], quat[far])
    np.testing.assert_allclose(m.gamma(pos[far], quat[far]), model.gamma(pos[far], quat[far]))
    if np.array_equal(m.floor_, model.floor_):  # the fitted goal, recovered up to rounding
        np.testing.assert_allclose(lin, lin0, rtol=1e-10, atol=1e-12 * (1 + np.abs(lin0).max()))
        np.testing.assert_allclose(ang, ang0, rtol=1e-10, atol=1e-12 * (1 + np.abs(ang0).max()))


@pytest.mark.parametrize("cls", CLASSES)
def test_near_the_goal_the_field_is_the_fitted_approach_translated_and_turned(cls, moved, rng):
    # inside the flat top phi is the rigid motion (p - delta, Exp(-rho) q): the twist is the
    # fitted one at the rigidly moved pose, its angular part turned back by Exp(rho)
    from move_reference import fitted_field
    from policy_reference import twist_reference

    from se3ds_gym.quaternion import matrix_from_quat

    m = moved[cls]
    w = m.warp_
    pos = w.goal_pos + rng.normal(scale=0.3 * max(w.pos_inner, 1e-3), size=(200, 3))
    rv = rng.normal(scale=0.3 * max(w.quat_inner, 1e-3), size=(200, 3))
    quat = quat_multiply(quat_from_rotvec(rv), w.goal_quat)
    b_p, b_q = weights(w, pos, quat)
    flat = (b_p == 1.0 if w.has_pos else True) & (b_q == 1.0 if w.has_quat else True)
    assert flat.sum() > 20
    pos, quat = pos[flat], quat[flat]
    pz = pos - w.delta
    qz = quat_multiply(quat_from_rotvec(-w.rotvec), quat)
    rl, ra = twist_reference(fitted_field(m), pz, qz)
    lin, ang = m.predict(pos, quat)
    np.testing.assert_allclose(lin, rl, rtol=1e-7, atol=1e-9 * (1 + np.abs(rl).max()))
    turned = ra @ matrix_from_quat(quat_from_rotvec(w.rotvec)).T
    np.testing.assert_allclose(ang, turned, rtol=1e-7, atol=1e-9 * (1 + np.abs(ra).max()))


# ---------------------------------------------------------------- the warp


@pytest.mark.parametrize("cls", CLASSES)
@pytest.mark.parametrize(("fraction", "degrees"), [(0.05, 5.0), (0.2, 20.0), (0.5, 120.0)])
def test_the_warp_is_a_diffeomorphism_onto_the_fitted_goal(cls, fitted, fraction, degrees, rng):
    model = fitted[cls]
    m = model.with_attractor(*_goal(model, fraction, degrees, seed=7))
    w = m.warp_
    p0, q0 = m._learned_goal()
    np.testing.assert_allclose(p0, model.attractor_pos_, atol=1e-12 * _extent(model))
    assert abs(abs(q0 @ model.attractor_quat_) - 1) < 1e-12
    # the new goal onto the fitted one
    pz, qz = phi(w, w.goal_pos[None], w.goal_quat[None])
    if w.has_pos:
        np.testing.assert_allclose(pz[0], p0, atol=1e-9 * _extent(model))
    if w.has_quat:
        assert abs(abs(qz[0] @ q0) - 1) < 1e-12
    # the Jacobian (finite differences): block diagonal (each block warped on its own), each
    # block's determinant at least the bound everywhere sampled
    pos, quat = _poses(m, rng)
    jac = jacobian(w, pos, quat)
    np.testing.assert_allclose(jac[:, :3, 3:], 0.0, atol=1e-6)
    np.testing.assert_allclose(jac[:, 3:, :3], 0.0, atol=1e-6)
    det = np.stack([np.linalg.det(jac[:, :3, :3]), np.linalg.det(jac[:, 3:, 3:])])
    assert det.min() >= MIN_DETERMINANT - 1e-5
    assert (det < 1 - 1e-6).any()  # the samples do reach where the warp bends
    # injective on the samples: distinct poses stay distinct (no fold)
    pz, qz = phi(w, pos, quat)
    i, j = rng.integers(0, len(pos), (2, 2000))
    ds = np.linalg.norm(pos[i] - pos[j], axis=1) + np.arccos(
        np.clip(np.abs(np.sum(quat[i] * quat[j], 1)), 0, 1)
    )
    dz = np.linalg.norm(pz[i] - pz[j], axis=1) + np.arccos(
        np.clip(np.abs(np.sum(qz[i] * qz[j], 1)), 0, 1)
    )
    assert np.all(dz[ds > 1e-6] > 0)


@settings(max_examples=25)
@given(
    fraction=st.floats(0.0, 0.6),
    degrees=st.floats(0.0, 180.0),
    seed=st.integers(0, 10_000),
)
def test_the_jacobian_bound_holds_for_any_move(fitted, fraction, degrees, seed):
    from policies._move import min_determinant_bound

    model = fitted[SE3LPVDS]
    m = model.with_attractor(*_goal(model, fraction, degrees, seed))
    if m.warp_ is None:
        return
    assert min_determinant_bound(m.warp_) >= MIN_DETERMINANT - 1e-12
    rng = np.random.default_rng(seed)
    pos, quat = _poses(m, rng, n=60)
    jac = jacobian(m.warp_, pos, quat)
    for blk in (jac[:, :3, :3], jac[:, 3:, 3:]):
        assert np.linalg.det(blk).min() >= MIN_DETERMINANT - 1e-5


@pytest.mark.parametrize("cls", CLASSES)
def test_q_and_minus_q_give_the_same_twist(cls, moved, rng):
    m = moved[cls]
    pos, quat = _poses(m, rng)
    for a, b in zip(m.predict(pos, quat), m.predict(pos, -quat), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * (1 + np.abs(a).max()))


# ---------------------------------------------------------------- stability at the new goal


@pytest.mark.parametrize("cls", (*CLASSES, DecoupledSE3DS))
def test_the_moved_model_passes_the_stability_check(cls, moved):
    report = check_stability(moved[cls], n_states=5000, random_state=3)
    assert report.passed
    for block in (report.position, report.orientation):
        if block is not None:
            assert block.frac_decreasing == 1.0 and block.frac_step_decreasing == 1.0


@pytest.mark.parametrize("cls", CLASSES)
def test_w_falls_at_every_step_from_random_starts_on_both_covers(cls, moved, rng):
    m = moved[cls]
    lo, hi = m.pos_bounds_
    n = 40
    pos = lo + rng.uniform(-0.5, 1.5, (n, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(n, 4)))
    quat[::2] *= -1
    r = rollout(m, pos, quat, dt=m.dt_, n_steps=round(8 * m.time_scale_ / m.dt_))
    for i in range(n):
        w_p, w_q = lyapunov(m, r.pos[i], r.quat[i])
        for w in (w_p, w_q):
            live = w[:-1] > 1e-20
            assert np.all(np.diff(w)[live] < 0)
    # both covers: the same rotations
    r2 = rollout(m, pos[:6], -quat[:6], dt=m.dt_, n_steps=50)
    np.testing.assert_allclose(r2.pos, r.pos[:6, :50], atol=1e-9 * _extent(m))
    np.testing.assert_allclose(np.abs(np.sum(r2.quat * r.quat[:6, :50], axis=2)), 1.0, atol=1e-9)


@pytest.mark.parametrize(("fraction", "degrees"), [(0.2, 20.0), (0.5, 90.0)])
def test_every_start_converges_to_the_new_goal_within_the_guaranteed_time(
    fitted, fraction, degrees
):
    model = fitted[SE3LPVDS]
    m = model.with_attractor(*_goal(model, fraction, degrees, seed=2))
    bound = guaranteed_time(
        m.floor_,
        p_pos=m.P_pos_,
        p_quat=m.P_quat_,
        pos_bounds=m.pos_bounds_,
        attractor_pos=m._learned_goal()[0],
        pos_shift=m.move_.delta,
    )
    horizon = m.convergence_horizon * m.time_scale_
    assert bound <= horizon * (1 + 1e-9)
    report = check_convergence(
        m,
        n_starts=300,
        horizon_factor=m.convergence_horizon,
        pos_tol_fraction=POS_TOL_FRACTION,
        quat_tol=QUAT_TOL,
        random_state=4,
    )
    assert report.frac_converged == 1.0
    assert report.max_time <= horizon


@pytest.mark.parametrize("cls", (LPVDS, QuaternionDS))
def test_without_a_horizon_every_start_converges_to_the_new_goal(cls, moved):
    # the margin's rate alone: about 60 T from the box scaled by 2 (policies._horizon)
    report = check_convergence(moved[cls], n_starts=100, horizon_factor=100.0, random_state=4)
    assert report.frac_converged == 1.0


def test_decoupled_moves_each_part_and_predicts_with_them(fitted, moved, rng):
    d = moved[DecoupledSE3DS]
    p, q = _goal(fitted[DecoupledSE3DS])
    assert d.move_[0] is not None and d.move_[1] is not None
    assert fitted[DecoupledSE3DS].move_ == (None, None)
    np.testing.assert_array_equal(d.attractor_pos_, p)
    pm = fitted[DecoupledSE3DS].position_model_.with_attractor(p, q)
    qm = fitted[DecoupledSE3DS].orientation_model_.with_attractor(p, q)
    pos, quat = _poses(pm, rng)
    lin, ang = d.predict(pos, quat)
    np.testing.assert_array_equal(lin, pm.predict(pos, quat)[0])
    np.testing.assert_array_equal(ang, qm.predict(pos, quat)[1])


# ---------------------------------------------------------------- moves and files


@pytest.mark.parametrize("cls", CLASSES)
def test_moving_twice_keeps_the_fit_and_moving_back_restores_it(cls, fitted, moved, rng):
    model, m = fitted[cls], moved[cls]
    again = m.with_attractor(*_goal(model, seed=3))
    direct = model.with_attractor(*_goal(model, seed=3))
    pos, quat = _poses(direct, rng)
    for a, b in zip(again.predict(pos, quat), direct.predict(pos, quat), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * (1 + np.abs(b).max()))
    back = m.with_attractor(model.attractor_pos_, model.attractor_quat_)
    for a, b in zip(back.predict(pos, quat), model.predict(pos, quat), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * (1 + np.abs(b).max()))
    same = model.with_attractor(model.attractor_pos_, -model.attractor_quat_)
    assert same.move_ is None
    for a, b in zip(same.predict(pos, quat), model.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("cls", (*CLASSES, DecoupledSE3DS))
def test_the_moved_model_round_trips_through_its_file(cls, moved, tmp_path, rng):
    m = moved[cls]
    loaded = cls.load(m.save(tmp_path / "moved"))
    part = m.position_model_ if cls is DecoupledSE3DS else m
    pos, quat = _poses(part, rng)
    for a, b in zip(m.predict(pos, quat), loaded.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.attractor_pos_, m.attractor_pos_)


def test_unmoved_files_are_as_before(fitted, tmp_path):
    path = fitted[SE3LPVDS].save(tmp_path / "plain")
    arrays, meta, _ = load_model_file(path, kind="SE3LPVDS", versions=(1,))
    assert "moved" not in meta and not any(k.startswith("move_") for k in arrays)


def _edited(m, tmp_path, name, *, arrays=None, meta=None, drop=()):
    path = m.save(tmp_path / "src")
    a, h, _ = load_model_file(path, kind=type(m).__name__, versions=(1,))
    a = {k: v for k, v in a.items() if k not in drop}
    a.update(arrays or {})
    h = dict(h)
    h.update(meta or {})
    return save_model_file(tmp_path / name, kind=type(m).__name__, version=1, arrays=a, meta=h)


def test_edited_move_files_are_refused(moved, tmp_path):
    m = moved[SE3LPVDS]
    cls = type(m)
    with pytest.raises(ModelFileError, match="move_delta"):
        cls.load(_edited(m, tmp_path, "a", drop=("move_delta",)))
    with pytest.raises(ModelFileError, match="move_rotvec"):
        cls.load(_edited(m, tmp_path, "b", arrays={"move_rotvec": np.array([3.0, 3.0, 0.0])}))
    with pytest.raises(ModelFileError, match="unexpected member 'move_delta'"):
        cls.load(_edited(m, tmp_path, "c", meta={"moved": False}))
    far = m.attractor_pos_ + 10 * _extent(m)
    with pytest.raises(ModelFileError, match="outside the demos' box"):
        cls.load(_edited(m, tmp_path, "d", arrays={"attractor_pos": far}))
    with pytest.raises(ModelFileError, match="moved"):
        cls.load(_edited(m, tmp_path, "e", meta={"moved": "yes"}))


# ---------------------------------------------------------------- bad goals


@pytest.mark.parametrize("cls", (*CLASSES, DecoupledSE3DS))
def test_bad_goals_are_refused(cls, fitted):
    model = fitted[cls]
    p, q = _goal(model)
    with pytest.raises(ValueError, match="with_attractor: pos"):
        model.with_attractor([0.0, 0.0], q)
    with pytest.raises(ValueError, match="with_attractor: quat"):
        model.with_attractor(p, [1.0, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="with_attractor: quat"):
        model.with_attractor(p, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="with_attractor: pos: contains 1 non-finite"):
        model.with_attractor([np.nan, 0.0, 0.0], q)
    with pytest.raises(ValueError, match="with_attractor: quat: contains 1 non-finite"):
        model.with_attractor(p, [np.inf, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="outside the demos' box scaled by 2"):
        model.with_attractor(p + 10 * _extent(model), q)
    with pytest.raises(ValueError, match="with_attractor: pos"):
        model.with_attractor(["a", "b", "c"], q)
    with pytest.raises(NotFittedError):
        cls().with_attractor(p, q)


# ---------------------------------------------------------------- the target


@pytest.mark.slow
def test_the_openbox_goal_moved_by_a_fifth_of_the_extent_and_20_degrees(robotasks9_dir):
    from se3ds_gym import load_robotasks9

    demos = load_robotasks9(robotasks9_dir, "openbox")
    fitted = SE3LPVDS().fit(demos)
    for seed in (0, 1):
        m = fitted.with_attractor(*_goal(fitted, seed=seed))
        assert check_stability(m, n_states=4000).passed
        ext = _extent(m)
        pos = np.array([d.pos[0] for d in demos])
        quat = np.array([d.quat[0] for d in demos])
        r = rollout(m, pos, quat, dt=m.dt_, n_steps=round(10 * m.time_scale_ / m.dt_))
        pe = np.linalg.norm(r.pos[:, -1] - m.attractor_pos_, axis=1)
        qe = np.arccos(np.clip(np.abs(r.quat[:, -1] @ m.attractor_quat_), 0, 1))
        assert np.all(pe <= 0.01 * ext) and np.all(qe <= 0.05)
