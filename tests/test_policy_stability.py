"""Stability: the certificate, the sampled Lyapunov decrease, convergence from random starts."""

from __future__ import annotations

import numpy as np
import pytest
from policy_synthetic import synthetic_demos

from policies import (
    LPVDS,
    SE3LPVDS,
    DecoupledSE3DS,
    QuaternionDS,
    check_convergence,
    check_stability,
)
from policies._sdp import _parametrisation
from se3ds_gym import rollout
from se3ds_gym.envs import load_default_demos


@pytest.fixture(scope="module")
def demos():
    # every other demo stored on the other cover (-q): the fit must not care
    return synthetic_demos(n_demos=4, n_samples=150, seed=2, flip_sign=True)


@pytest.mark.parametrize("cls", [SE3LPVDS, LPVDS, QuaternionDS, DecoupledSE3DS])
def test_fitted_models_pass_the_stability_check(cls, demos):
    m = cls().fit(demos)
    rep = check_stability(m, n_states=3000)
    assert rep.passed
    assert rep.max_cover_difference <= 1e-12
    for block in (rep.position, rep.orientation):
        if block is None:
            continue
        assert block.max_constraint_eig < 0
        assert block.frac_decreasing == 1.0 and block.frac_step_decreasing == 1.0
        # the sampled decrease respects the certified rate (up to rounding)
        assert block.worst_rate <= -2 * block.certified_rate * (1 - 1e-6)
        # the default stability_margin, 0.1 / (mean demo duration), is certified
        assert block.certified_rate >= 0.1 / m.time_scale_ * (1 - 1e-6)
    assert (rep.position is None) == isinstance(m, QuaternionDS)
    assert (rep.orientation is None) == isinstance(m, LPVDS)


def _with_random_systems(model, rng, p_quat):
    """Replace the systems by random ones drawn from the exact parametrisation of the LMIs."""
    k = model.n_components_
    for name, p in (("pos", model.P_pos_), ("quat", p_quat)):
        t, w0, _ = _parametrisation(p, np.full(k, 0.05), k)
        theta = []
        for _ in range(k):
            m = rng.normal(size=(3, 3))
            theta += [(m @ m.T).reshape(-1), 3.0 * rng.normal(size=3)]
        w = (w0 + t @ np.concatenate(theta)).reshape(3 * k, 3)
        a = np.stack([w[3 * j : 3 * j + 3].T for j in range(k)])
        setattr(model, f"A_{name}_", a / model.time_scale_)
    model.P_quat_ = p_quat
    model._build_kernel()
    return model


def test_stability_argument_holds_for_random_certified_systems_and_any_p(demos, rng):
    """The proof of policies._chart, numerically: any systems meeting the constraint (here
    random, with strong rotation parts, and a non-identity orientation P) decrease V at every
    sampled state of SO(3), on both covers, including rotations by nearly pi."""
    m = SE3LPVDS(n_components=3).fit(demos)
    l = rng.normal(size=(3, 3))
    p_quat = l @ l.T + 0.5 * np.eye(3)
    _with_random_systems(m, rng, p_quat)
    rep = check_stability(m, n_states=5000, random_state=1)
    # The continuous-time argument (the random systems are not drawn to also meet the fitted
    # models' Euler-step condition, so only dV/dt is checked here).
    for block in (rep.position, rep.orientation):
        assert block.max_constraint_eig < 0 and block.frac_decreasing == 1.0, rep
    assert rep.max_cover_difference <= 1e-12
    assert rep.orientation.worst_rate < 0


def test_the_check_fails_for_an_unstable_system(demos, rng):
    m = LPVDS(n_components=2).fit(demos)
    m.A_pos_ = m.A_pos_.copy()
    m.A_pos_[0] = m.A_pos_[0] + 0.5 * np.eye(3)  # break the certificate of one system
    m._build_kernel()
    rep = check_stability(m, n_states=3000)
    assert not rep.passed
    assert rep.position.max_constraint_eig > 0


def test_start_at_minus_q_follows_the_same_rotations(demos):
    m = SE3LPVDS().fit(demos)
    p0, q0 = demos[0].pos[0], demos[0].quat[0]
    a = rollout(m, p0, q0, dt=0.05, n_steps=300)
    b = rollout(m, p0, -q0, dt=0.05, n_steps=300)
    np.testing.assert_allclose(b.pos, a.pos, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(a.quat * b.quat, axis=-1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(b.ang_vel, a.ang_vel, atol=1e-9)


def test_random_starts_reach_the_attractor_on_a_real_task():
    demos = load_default_demos("se3ds_gym/Pouring-v0")
    m = SE3LPVDS().fit(demos)
    # Starts are uniform on SO(3), far from these demos' nearly constant orientation: the
    # slowest needs about 40 demo durations to come within 0.01 rad, hence 60.
    rep = check_convergence(m, n_starts=100, horizon_factor=60.0, random_state=3)
    assert rep.frac_converged == 1.0, rep
    assert rep.max_time <= rep.horizon
