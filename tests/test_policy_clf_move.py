"""CLFSE3DS.with_attractor: a new model at a new goal, the original untouched; the twist against
the independent computation (the warp included); the learned field kept far from the goal; the
guarantee at the new goal; the file; bad goals refused."""

from __future__ import annotations

import re

import numpy as np
import pytest
from clf_reference import twist as reference_twist
from policy_synthetic import synthetic_demos

from policies import CLFSE3DS, check_clf_certificate
from se3ds_gym import quat_from_rotvec, quat_multiply, rollout
from se3ds_gym.quaternion import quat_normalize


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


@pytest.fixture(scope="module")
def model(demos):
    return CLFSE3DS().fit(demos)


def _goal(model, fraction=0.2, degrees=20.0, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    p = model.attractor_pos_ + fraction * model.scales_.extent * u
    q = quat_multiply(quat_from_rotvec(np.deg2rad(degrees) * axis), model.attractor_quat_)
    return p, q


@pytest.fixture(scope="module")
def moved(model):
    return model.with_attractor(*_goal(model))


def test_the_moved_model_is_new_fitted_and_certified_and_the_original_untouched(model, moved):
    before = model.predict(model.attractor_pos_ + 1.0, model.attractor_quat_)
    p, q = _goal(model)
    assert moved is not model
    np.testing.assert_allclose(moved.attractor_pos_, p)
    assert abs(abs(moved.attractor_quat_ @ q) - 1) < 1e-12
    assert model.move_ is None and moved.move_ is not None
    assert moved.certificate_.passed
    assert moved.guarantee_.convergence_time_s <= 20 * moved.scales_.time_scale
    after = model.predict(model.attractor_pos_ + 1.0, model.attractor_quat_)
    np.testing.assert_array_equal(before[0], after[0])
    assert check_clf_certificate(model).passed
    # the goal is the new one: a zero twist there, the field's only rest point
    lin, ang = moved.predict(p, q)
    np.testing.assert_allclose(lin, 0.0, atol=1e-12)
    np.testing.assert_allclose(ang, 0.0, atol=1e-12)


def test_the_moved_twist_is_the_independent_computation(moved, demos, rng):
    lo, hi = moved.pos_bounds_
    pos = lo + rng.uniform(-0.5, 1.5, (300, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(300, 4)))
    near = np.concatenate([d.pos[::5] for d in demos])
    pos = np.concatenate([pos, near, moved.attractor_pos_ + rng.normal(scale=2.0, size=(100, 3))])
    quat = np.concatenate(
        [
            quat,
            np.concatenate([d.quat[::5] for d in demos]),
            np.tile(moved.attractor_quat_, (100, 1)),
        ]
    )
    lin, ang = moved.predict(pos, quat)
    rl, ra, _ = reference_twist(moved, pos, quat)
    np.testing.assert_allclose(lin, rl, rtol=1e-9, atol=1e-9 * (1 + np.abs(rl).max()))
    np.testing.assert_allclose(ang, ra, rtol=1e-9, atol=1e-9 * (1 + np.abs(ra).max()))


def test_far_from_the_new_goal_the_field_is_the_learned_one(model, moved, rng):
    # beyond a few warp radii from the new goal the regression is the learned one (the
    # correction may differ: it is centred on the new goal); at the goal it is the learned
    # approach to the learned goal, carried over
    from clf_reference import regressor, warped

    lo, hi = model.pos_bounds_
    pos = lo + rng.uniform(-1.5, 2.5, (4000, 3)) * (hi - lo)
    quat = quat_normalize(rng.normal(size=(4000, 4)))
    rpos, _, _, _ = warped(moved, pos, quat)
    b = np.linalg.norm(rpos - pos, axis=1) / np.linalg.norm(moved.move_.delta)
    far = b < 1e-9
    assert far.sum() > 20
    f_old, _ = regressor(model, pos[far], quat[far])
    f_new, _ = regressor(moved, pos[far], quat[far])
    np.testing.assert_allclose(f_new, f_old, rtol=1e-6, atol=1e-6 * np.abs(f_old).max())
    p0, q0 = model.attractor_pos_ + 0.3, quat_normalize(model.attractor_quat_ + 0.01)
    mv = moved.move_
    r = quat_from_rotvec(mv.rotvec)
    f_at_old, _ = regressor(model, p0[None], q0[None])
    f_at_new, _ = regressor(moved, (p0 + mv.delta)[None], quat_multiply(r, q0)[None])
    # the same up to the warp's not being exactly 1 there (b = exp(-d^2 / (2 r^2)), d small)
    np.testing.assert_allclose(f_at_new, f_at_old, rtol=0.05, atol=0.05 * np.abs(f_at_old).max())


def test_the_demos_starts_reach_the_new_goal_within_the_guarantee_and_v_never_rises(moved, demos):
    s, g = moved.scales_, moved.guarantee_
    for d in demos:
        r = rollout(moved, d.pos[0], d.quat[0], dt=s.dt, n_steps=g.n_steps)
        v = moved.lyapunov_value(r.pos[0], r.quat[0])
        assert np.all(np.diff(v) <= 0)
        pe = np.linalg.norm(r.pos[0] - moved.attractor_pos_, axis=1)
        qe = np.arccos(np.clip(np.abs(r.quat[0] @ moved.attractor_quat_), 0, 1))
        inside = np.flatnonzero((pe <= 0.01 * s.extent) & (qe <= 0.05))
        assert inside.size and inside[0] * s.dt <= 10 * s.time_scale


def test_moving_twice_keeps_the_first_fit_and_moving_back_restores_it(model, moved):
    back = moved.with_attractor(model.attractor_pos_, model.attractor_quat_)
    np.testing.assert_allclose(back.move_.delta, 0.0, atol=1e-9)
    np.testing.assert_allclose(back.move_.rotvec, 0.0, atol=1e-9)
    p = model.attractor_pos_ + np.array([3.0, -2.0, 1.0])
    q = quat_normalize(model.attractor_quat_ + 0.01)
    lin_b, ang_b = back.predict(p, q)
    lin_o, ang_o = model.predict(p, q)
    np.testing.assert_allclose(lin_b, lin_o, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ang_b, ang_o, rtol=1e-6, atol=1e-9)
    again = moved.with_attractor(*_goal(model, seed=3))
    np.testing.assert_allclose(again.move_.delta, again.attractor_pos_ - model.attractor_pos_)


def test_the_moved_model_round_trips_through_its_file(moved, tmp_path, rng):
    loaded = CLFSE3DS.load(moved.save(tmp_path / "moved"))
    np.testing.assert_array_equal(loaded.move_.delta, moved.move_.delta)
    pos = moved.attractor_pos_ + rng.normal(scale=5.0, size=(50, 3))
    quat = quat_normalize(rng.normal(size=(50, 4)))
    for a, b in zip(moved.predict(pos, quat), loaded.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)
    assert loaded.guarantee_.convergence_time_s == moved.guarantee_.convergence_time_s


def test_bad_goals_are_refused(model):
    with pytest.raises(ValueError, match="with_attractor: pos"):
        model.with_attractor([0.0, 0.0], model.attractor_quat_)
    with pytest.raises(ValueError, match="with_attractor: quat"):
        model.with_attractor(model.attractor_pos_, [1.0, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="outside the demos' box"):
        model.with_attractor(
            model.attractor_pos_ + 10 * model.scales_.extent, model.attractor_quat_
        )
    with pytest.raises(ValueError, match="non-finite"):
        model.with_attractor([np.nan, 0, 0], model.attractor_quat_)


def test_the_openbox_goal_moved_by_a_fifth_of_the_extent_and_20_degrees(robotasks9_dir):
    from se3ds_gym import load_robotasks9

    demos = load_robotasks9(robotasks9_dir, "openbox")
    fitted = CLFSE3DS().fit(demos)
    m = fitted.with_attractor(*_goal(fitted))
    assert m.certificate_.passed
    s = m.scales_
    pos = np.array([d.pos[0] for d in demos])
    quat = np.array([d.quat[0] for d in demos])
    r = rollout(m, pos, quat, dt=s.dt, n_steps=round(10 * s.time_scale / s.dt))
    pe = np.linalg.norm(r.pos[:, -1] - m.attractor_pos_, axis=1)
    qe = np.arccos(np.clip(np.abs(r.quat[:, -1] @ m.attractor_quat_), 0, 1))
    assert np.all(pe <= 0.01 * s.extent) and np.all(qe <= 0.05)


def test_a_moved_file_whose_warp_radius_underflows_is_refused_as_a_model_file(moved, tmp_path):
    """Samples scaled by 1e-300 pass every bound of the schema, but the warp's radius (a quantile
    of their distances to the goal) squares to zero in the compiled kernel: the load refuses the
    file with a ModelFileError (the finite-twist check or the certificate), never another
    exception."""
    import json

    from se3ds_gym import ModelFileError

    path = moved.save(tmp_path / "moved")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["samples"] = arrays["samples"] * 1e-300
    header = json.loads(arrays.pop("__header__").tobytes())
    raw = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(tmp_path / "tiny.npz", __header__=raw, **arrays)
    try:
        loaded = CLFSE3DS.load(tmp_path / "tiny.npz")
    except ModelFileError as exc:
        assert re.search(r"predicts a twist that (cannot be computed|is not finite)|certificate",
                         str(exc)), exc  # fmt: skip
    else:  # a kernel that computes through: then its twist is finite
        pos = moved.attractor_pos_ + np.linspace(-50.0, 50.0, 30)[:, None]
        lin, ang = loaded.predict(pos, np.tile(moved.attractor_quat_, (30, 1)))
        assert np.all(np.isfinite(lin)) and np.all(np.isfinite(ang))
