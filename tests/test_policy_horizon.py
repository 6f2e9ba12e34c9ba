"""The convergence-horizon floor of SE3LPVDS: its constants, its correction and its guarantee."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from policy_synthetic import synthetic_demos

from policies import SE3LPVDS, check_convergence, check_stability
from policies._chart import chart, chart_velocity_from_angular_velocity
from policies._horizon import MAX_STEP_RATE, _limits, floor_constants, guaranteed_time
from policies.stability import random_poses


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=200, dt=0.02, seed=3)


@pytest.fixture(scope="module")
def slow_pair(demos):
    """A model whose systems barely satisfy a small margin, with and without a 3 T horizon."""
    kw = dict(n_components=4, stability_margin=0.02)
    return SE3LPVDS(**kw, convergence_horizon=3.0).fit(demos), SE3LPVDS(
        **kw, convergence_horizon=None
    ).fit(demos)


@pytest.mark.parametrize("bad", [0, -1.0, math.nan, math.inf, True, "8", [8.0]])
def test_a_bad_horizon_is_refused_before_fitting(demos, bad):
    with pytest.raises(ValueError, match="convergence_horizon"):
        SE3LPVDS(convergence_horizon=bad).fit(demos)


def test_a_horizon_the_step_cannot_follow_is_refused_with_the_shortest_allowed(demos):
    with pytest.raises(ValueError, match=r"convergence_horizon: the position .* shortest horizon"):
        SE3LPVDS(n_components=4, convergence_horizon=1e-3).fit(demos)


def _spd(rng, cond):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q @ np.diag(np.geomspace(1.0, cond, 3)) @ q.T


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    horizon=st.floats(0.5, 200.0),
    dt=st.floats(1e-3, 0.1),
    cond=st.floats(1.0, 100.0),
)
def test_the_constants_meet_the_horizon_with_the_smallest_speed(seed, horizon, dt, cond):
    rng = np.random.default_rng(seed)
    lo = rng.normal(scale=10.0, size=3)
    bounds = np.stack([lo, lo + rng.uniform(1.0, 50.0, size=3)])
    kw = dict(
        p_pos=_spd(rng, cond),
        p_quat=_spd(rng, cond),
        pos_bounds=bounds,
        attractor_pos=bounds.mean(axis=0) + rng.normal(size=3),
    )
    try:
        c = floor_constants(horizon, dt=dt, **kw)
    except ValueError as exc:
        assert "shortest horizon" in str(exc)
        return
    assert guaranteed_time(c, **kw) <= horizon * (1 + 1e-9)
    for i, block in ((0, "position"), (2, "orientation")):
        k, v_s = c[i], c[i + 1]
        assert k * dt / math.sqrt(v_s) <= MAX_STEP_RATE * (1 + 1e-9)
        p = kw["p_pos"] if i == 0 else kw["p_quat"]
        _, v_tol = _limits(p, bounds, kw["attractor_pos"], block)
        assert v_s >= v_tol * (1 - 1e-12)
        # the smallest speed: 1 % less (with its own switch point) misses the horizon
        slower = c.copy()
        slower[i] = 0.99 * k
        slower[i + 1] = max(v_tol, (0.99 * k * dt / MAX_STEP_RATE) ** 2)
        assert guaranteed_time(slower, **kw) > horizon


def test_no_floor_has_no_time_bound():
    p = np.eye(3)
    kw = dict(p_pos=p, p_quat=p, pos_bounds=np.array([[0.0] * 3, [1.0] * 3]), attractor_pos=0)
    assert guaranteed_time(np.zeros(4), **kw) == math.inf
    assert np.array_equal(floor_constants(None, dt=0.01, **kw), np.zeros(4))


def test_every_block_falls_at_least_at_the_floor_rate(slow_pair, rng):
    model = slow_pair[0]
    pos, quat = random_poses(model, 4000, scale=3.0, rng=rng)
    lin, ang = model.predict(pos, quat)
    k_p, vs_p, k_q, vs_q = model.floor_
    e = pos - model.attractor_pos_
    x = chart(model.attractor_quat_, quat)
    xd = chart_velocity_from_angular_velocity(model.attractor_quat_, x, ang)
    for y, u, p, k, v_s in ((e, lin, model.P_pos_, k_p, vs_p), (x, xd, model.P_quat_, k_q, vs_q)):
        v = np.einsum("bi,ij,bj->b", y, p, y)
        vdot = 2.0 * np.einsum("bi,ij,bj->b", y, p, u)
        phi = np.where(v >= v_s, k * np.sqrt(v), k * v / np.sqrt(v_s))
        assert np.all(vdot <= -phi + 1e-7 * (1.0 + phi))
    assert check_stability(model).passed


def test_the_horizon_bounds_the_time_to_converge_where_the_margin_alone_does_not(slow_pair):
    floored, paper = slow_pair
    assert guaranteed_time(
        floored.floor_,
        p_pos=floored.P_pos_,
        p_quat=floored.P_quat_,
        pos_bounds=floored.pos_bounds_,
        attractor_pos=floored.attractor_pos_,
    ) <= 3.0 * floored.time_scale_ * (1 + 1e-9)
    r = check_convergence(floored, n_starts=300, horizon_factor=3.0)
    assert r.frac_converged == 1.0
    assert check_convergence(paper, n_starts=300, horizon_factor=3.0).frac_converged < 1.0


def test_without_a_horizon_the_model_is_the_papers(demos, rng):
    floored = SE3LPVDS(n_components=4).fit(demos)
    paper = SE3LPVDS(n_components=4, convergence_horizon=None).fit(demos)
    assert np.array_equal(paper.floor_, np.zeros(4)) and np.all(floored.floor_ > 0)
    for name in ("A_pos_", "A_quat_", "P_pos_", "P_quat_"):
        np.testing.assert_array_equal(getattr(floored, name), getattr(paper, name))
    pos, quat = random_poses(paper, 500, scale=2.0, rng=rng)
    lin, _ = paper.predict(pos, quat)
    g = paper.gamma(pos, quat)
    np.testing.assert_allclose(
        lin, np.einsum("bk,kij,bj->bi", g, paper.A_pos_, pos - paper.attractor_pos_), atol=1e-9
    )


def test_the_horizon_survives_a_round_trip(slow_pair, tmp_path, rng):
    model = slow_pair[0]
    back = SE3LPVDS.load(model.save(tmp_path / "m.npz"))
    assert back.convergence_horizon == 3.0
    np.testing.assert_array_equal(back.floor_, model.floor_)
    pos, quat = random_poses(model, 200, scale=2.0, rng=rng)
    for a, b in zip(model.predict(pos, quat), back.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)
