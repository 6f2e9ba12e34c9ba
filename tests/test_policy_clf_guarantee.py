"""CLFSE3DS's time guarantee: the contraction step the proof rests on, the bound on the number of
steps, the rates chosen from the demos, rollouts from random starts (the stated time, ``V``
never rising), the looping demonstrations that stalled the first version, and the certificate
(its own seed, the bound it states)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from clf_reference import value as reference_value
from hypothesis import given, settings
from hypothesis import strategies as st
from policy_synthetic import loop_demos, synthetic_demos

from policies import CLFSE3DS, check_clf_certificate
from policies._chart import angular_velocity_from_chart_velocity, chart, quat_from_chart
from policies.clf import guarantee as gmod
from se3ds_gym import integrate_pose
from se3ds_gym.quaternion import quat_normalize


@pytest.fixture(scope="module")
def model():
    return CLFSE3DS().fit(synthetic_demos(n_demos=3, n_samples=120, seed=11))


@pytest.fixture(scope="module")
def loop_model():
    return CLFSE3DS().fit(loop_demos())


def _starts(model, n, rng):
    """Positions uniform in the demos' box scaled by 2, orientations uniform on S^3."""
    lo, hi = model.pos_bounds_
    centre, side = 0.5 * (lo + hi), hi - lo
    return centre + rng.uniform(-1, 1, (n, 3)) * side, quat_normalize(rng.normal(size=(n, 4)))


def _roll(model, pos, quat, n_steps):
    """Euler rollout at the model's step: the step at which each start is within the
    tolerances (-1: never) and whether ``V`` ever rose."""
    s = model.scales_
    v = model.lyapunov_value(pos, quat)
    done = np.full(len(pos), -1)
    rose = False
    for k in range(n_steps):
        lin, ang = model.predict(pos, quat)
        pos, quat = integrate_pose(pos, quat, lin, ang, s.dt)
        v1 = model.lyapunov_value(pos, quat)
        rose |= bool(np.any(v1 > v))
        v = v1
        pe = np.linalg.norm(pos - model.attractor_pos_, axis=1)
        qe = np.arccos(np.clip(np.abs(quat @ model.attractor_quat_), 0, 1))
        inside = (pe <= gmod.POS_TOL_FRACTION * s.extent) & (qe <= gmod.QUAT_TOL)
        done[(done < 0) & inside] = k + 1
        if np.all(done > 0):
            break
    return done, rose


# ---------------------------------------------------------------- the contraction
def test_one_step_of_the_contraction_is_exact_on_both_blocks(model, rng):
    # e' = (1 - kappa) e and chart(q') = (1 - kappa) x exactly, with omega = -2 k R(q*) x
    n = 200
    pos, quat = _starts(model, n, rng)
    dt = model.scales_.dt
    for kappa in (1e-4, 0.1, 0.5, 1.0):
        k = kappa / dt
        e = pos - model.attractor_pos_
        x = chart(model.attractor_quat_, quat)
        ang = angular_velocity_from_chart_velocity(model.attractor_quat_, x, -k * x)
        p1, q1 = integrate_pose(pos, quat, -k * e, ang, dt)
        np.testing.assert_allclose(p1 - model.attractor_pos_, (1 - kappa) * e, atol=1e-9)
        np.testing.assert_allclose(chart(model.attractor_quat_, q1), (1 - kappa) * x, atol=1e-12)
        v0, _, _, _ = reference_value(model, pos, quat)
        v1, _, _, _ = reference_value(model, p1, q1)
        assert np.all(v1 <= (1 - kappa) ** 2 * v0 * (1 + 1e-9) + 1e-12 * v0)


# ---------------------------------------------------------------- the bound and the rates
@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    lo=st.floats(-12, 0),
    span=st.floats(0.5, 30),
    dt=st.floats(0.001, 0.1),
    start=st.floats(0.0, 1.0),
)
def test_the_step_bound_covers_the_slowest_admissible_decay(seed, lo, span, dt, start):
    # from any V <= V_max, the slowest sequence the guarantee admits (V falls by exactly c(V) dt
    # V at each step) is within the tolerance after at most convergence_steps steps; simulated
    # level by level (a constant factor per step within a level, carried across levels)
    rng = np.random.default_rng(seed)
    rates = np.exp(rng.uniform(math.log(1e-3), math.log(0.5 / dt), gmod.N_LEVELS))
    n = gmod.convergence_steps(rates, lo, lo + span, dt)
    width = span / gmod.N_LEVELS
    log_v = lo + start * span
    steps = 0
    while log_v > lo:
        b = min(int((log_v - lo) // width), gmod.N_LEVELS - 1)
        ell = -math.log1p(-rates[b] * dt)
        k = max(1, math.ceil((log_v - (lo + b * width)) / ell))  # steps until below the level
        log_v -= k * ell
        steps += k
    assert steps <= n


def test_the_chosen_rates_meet_the_horizon_and_follow_the_demos(rng):
    lo, hi, dt, t_scale = -10.0, 12.0, 0.01, 10.0
    log_v = rng.uniform(lo, hi - 8, 5000)  # no sample in the top levels
    r = np.where(log_v > 0, 0.05, 3.0) + rng.uniform(0, 0.1, 5000)  # slow high, fast low
    w = np.ones(5000)
    horizon = 20 * t_scale
    rates = gmod.choose_rates(
        log_v, r, w, log_v_tol=lo, log_v_max=hi, horizon_s=horizon, dt=dt, time_scale=t_scale,
        margin=1.5,
    )  # fmt: skip
    g = gmod.guarantee(rates, log_v_tol=lo, log_v_max=hi, dt=dt, horizon_s=horizon)
    assert g.convergence_time_s <= horizon
    # the budget is loose: no sample is bent (m c <= r everywhere) and the empty levels take
    # the largest rate
    level = np.floor((log_v - lo) / ((hi - lo) / gmod.N_LEVELS)).astype(int)
    assert np.all(1.5 * rates[level] <= r * (1 + 1e-6))
    assert np.all(rates[level.max() + 1 :] == pytest.approx(gmod.MAX_RATE / t_scale))
    assert rates[level[log_v > 0]].max() < rates[level[log_v < -1]].min()
    # a tight budget (the demos barely descend): it is used, and every level is bent alike
    tight = gmod.choose_rates(
        log_v, 0.001 + 0 * r, w, log_v_tol=lo, log_v_max=hi, horizon_s=horizon, dt=dt,
        time_scale=t_scale, margin=1.5,
    )  # fmt: skip
    g = gmod.guarantee(tight, log_v_tol=lo, log_v_max=hi, dt=dt, horizon_s=horizon)
    assert 0.97 * horizon <= g.convergence_time_s <= horizon
    with pytest.raises(ValueError, match="convergence_horizon"):
        gmod.choose_rates(
            log_v, r, w, log_v_tol=lo, log_v_max=hi, horizon_s=0.5, dt=dt, time_scale=t_scale,
            margin=1.5,
        )  # fmt: skip
    with pytest.raises(ValueError, match="beyond the horizon"):
        gmod.guarantee(rates / 10, log_v_tol=lo, log_v_max=hi, dt=dt, horizon_s=horizon)
    with pytest.raises(ValueError, match="rates"):
        gmod.guarantee(-rates, log_v_tol=lo, log_v_max=hi, dt=dt, horizon_s=horizon)


# ---------------------------------------------------------------- rollouts
def test_random_starts_converge_within_the_stated_time_and_v_never_rises(model, rng):
    g = model.guarantee_
    assert g.convergence_time_s <= 20 * model.scales_.time_scale
    pos, quat = _starts(model, 300, rng)
    # rotations by pi and the other cover too
    axis = rng.normal(size=(20, 3))
    axis *= 0.5 * np.pi / np.linalg.norm(axis, axis=1, keepdims=True)
    pos = np.concatenate([pos, pos[:20]])
    quat = np.concatenate([quat, -quat_from_chart(model.attractor_quat_, axis)])
    done, rose = _roll(model, pos, quat, g.n_steps)
    assert np.all(done > 0)
    assert done.max() <= g.n_steps
    assert not rose


def test_the_looping_demos_converge_and_v_never_rises(loop_model, rng):
    m = loop_model
    assert m.certificate_.passed
    assert m.guarantee_.convergence_time_s <= 20 * m.scales_.time_scale
    pos, quat = _starts(m, 40, rng)
    done, rose = _roll(m, pos, quat, round(20 * m.scales_.time_scale / m.scales_.dt))
    assert np.all(done > 0), f"{np.sum(done < 0)} of 40 starts did not converge within 20 T"
    assert not rose
    # along se3ds_gym.rollout too, from the demos' own starts
    from se3ds_gym import rollout

    for d in loop_demos():
        r = rollout(m, d.pos[0], d.quat[0], dt=m.scales_.dt, n_steps=m.guarantee_.n_steps)
        v = m.lyapunov_value(r.pos[0], r.quat[0])
        assert np.all(np.diff(v) <= 0)


def test_at_poses_near_the_attractor_of_the_looping_demos_v_falls_at_the_rate(loop_model, rng):
    # where the first version's halving emitted a twist that raised V (Vdot / V = +4e-4 1/s)
    m = loop_model
    s = m.scales_
    n = 200_000
    r = 10.0 ** rng.uniform(-5, -1, (n, 1))
    dirs = rng.normal(size=(n, 6))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pos = m.attractor_pos_ + r * s.extent * dirs[:, :3]
    quat = quat_from_chart(m.attractor_quat_, 0.5 * r * dirs[:, 3:])
    lin, ang = m.predict(pos, quat)
    v0 = m.lyapunov_value(pos, quat)
    v1 = m.lyapunov_value(*integrate_pose(pos, quat, lin, ang, s.dt))
    g = m.guarantee_
    c = gmod.level_rate(g.rates, g.log_v_tol, g.log_v_max, v0)
    assert np.all(v1 <= (1 - c * s.dt) * v0 * (1 + 1e-12))


# ---------------------------------------------------------------- the certificate
def test_the_certificate_checks_the_stated_bound_from_its_own_seed(model, monkeypatch):
    report = check_clf_certificate(model)
    assert report.passed
    assert report.worst_rate <= -1.0 and report.worst_step_ratio <= -1.0
    assert report.convergence_time_s == model.guarantee_.convergence_time_s
    # the model's seed plays no part in the poses it checks
    other = CLFSE3DS(random_state=7)
    for k, v in vars(model).items():
        if k.endswith("_") or k == "_kernel":
            setattr(other, k, v)
    assert check_clf_certificate(other) == report
    # a twist that meets the bound only half way fails it
    real = type(model).predict

    def slow(self, pos, quat):
        lin, ang = real(self, pos, quat)
        return 0.3 * lin, 0.3 * ang

    monkeypatch.setattr(type(model), "predict", slow)
    bad = check_clf_certificate(model)
    assert not bad.passed and "too slow" in bad.reason
