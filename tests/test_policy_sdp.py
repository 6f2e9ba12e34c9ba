"""The convex programs: sufficient statistics, the LMI parametrisation, the Lyapunov matrix."""

from __future__ import annotations

import numpy as np
import pytest

from policies._sdp import (
    _parametrisation,
    learn_lyapunov,
    moments,
    solve_linear_systems,
    solve_linear_systems_per_sample,
)
from se3ds_gym import SolverError


def _problem(rng, n=400, k=3):
    gamma = rng.random((n, k)) ** 3
    gamma /= gamma.sum(axis=1, keepdims=True)
    x = rng.normal(scale=5.0, size=(n, 3))
    a_true = [np.array([[-1.0, 2.0, 0.0], [-2.0, -1.0, 0.0], [0.0, 0.0, -0.5]]) * (j + 1) for j in
              range(k)]  # fmt: skip
    y = sum(gamma[:, [j]] * (x @ a_true[j].T) for j in range(k)) + rng.normal(
        scale=0.5, size=(n, 3)
    )
    return gamma, x, y


def test_moments_are_the_least_squares_sufficient_statistics(rng):
    gamma, x, y = _problem(rng)
    g, h, c = moments(gamma, x, y)
    w = rng.normal(size=(9, 3))
    z = (gamma[:, :, None] * x[:, None, :]).reshape(len(x), -1)
    direct = np.mean(np.sum((z @ w - y) ** 2, axis=1))
    np.testing.assert_allclose(np.trace(w.T @ g @ w) - 2 * np.sum(h * w) + c, direct)


@pytest.mark.parametrize("learned_p", [False, True])
def test_sufficient_statistics_and_per_sample_programs_have_the_same_optimum(rng, learned_p):
    gamma, x, y = _problem(rng)
    p = np.eye(3)
    if learned_p:
        p = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 1.5]])
    kw = dict(margin=0.2, ridge=1e-3, time_scale=4.0, solver="CLARABEL")
    fast = solve_linear_systems(gamma, x, y, p, **kw)
    slow = solve_linear_systems_per_sample(gamma, x, y, p, **kw)
    assert fast.status == slow.status == "optimal"
    np.testing.assert_allclose(fast.a, slow.a, atol=2e-4 * np.abs(slow.a).max())
    np.testing.assert_allclose(fast.objective, slow.objective, rtol=1e-4)


def test_constraint_holds_with_the_margin_and_binds_when_the_data_is_unstable(rng):
    gamma, x, _ = _problem(rng)
    y = 0.7 * x  # an unstable target: the best stable fit sits on the margin
    p = np.diag([1.0, 3.0, 2.0])
    sol = solve_linear_systems(
        gamma, x, y, p, margin=0.5, ridge=0.0, time_scale=2.0, solver="CLARABEL"
    )
    r = 0.5 / 2.0  # margin / time scale, 1/s
    for a in sol.a:
        lhs = a.T @ p + p @ a + 2 * r * p
        assert np.linalg.eigvalsh(lhs).max() <= 1e-7
    worst = max(np.linalg.eigvalsh(a.T @ p + p @ a + 2 * r * p).max() for a in sol.a)
    assert worst > -1e-3  # active


def test_unconstrained_optimum_is_recovered_when_the_constraint_is_inactive(rng):
    n = 300
    gamma = np.ones((n, 1))
    x = rng.normal(size=(n, 3))
    a_true = np.array([[-2.0, 1.0, 0.0], [-1.0, -2.0, 0.5], [0.0, -0.5, -1.0]])
    y = x @ a_true.T
    sol = solve_linear_systems(
        gamma, x, y, np.eye(3), margin=0.01, ridge=0.0, time_scale=1.0, solver="CLARABEL"
    )
    np.testing.assert_allclose(sol.a[0], a_true, atol=1e-5)
    assert sol.objective < 1e-8


def test_parametrisation_spans_exactly_the_stable_set(rng):
    p = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 3.0]])
    t, w0, per = _parametrisation(p, np.array([0.3, 0.7]), 2)
    for _ in range(20):
        theta = []
        for _ in range(2):
            m = rng.normal(size=(3, 3))
            theta += [(m @ m.T).reshape(-1), rng.normal(size=3)]
        w = (w0 + t @ np.concatenate(theta)).reshape(6, 3)
        for j, r in enumerate([0.3, 0.7]):
            a = w[3 * j : 3 * j + 3].T
            assert np.linalg.eigvalsh(a.T @ p + p @ a + 2 * r * p).max() <= 1e-9
    # and every A meeting the constraint is reached: recover theta from a stable A
    l = np.linalg.cholesky(p)
    found = 0
    while found < 10:
        a = -1.5 * np.eye(3) + rng.normal(size=(3, 3))
        if np.linalg.eigvalsh(a.T @ p + p @ a + 2 * 0.3 * p).max() >= 0:
            continue
        found += 1
        b = l.T @ a @ np.linalg.inv(l.T)  # A = L^{-T} B L^T
        s = -(0.5 * (b + b.T)) - 0.3 * np.eye(3)
        assert np.linalg.eigvalsh(s).min() >= -1e-12
        om = 0.5 * (b - b.T)
        theta = np.concatenate([s.reshape(-1), [om[0, 1], om[0, 2], om[1, 2]], np.zeros(12)])
        w = (w0 + t @ theta).reshape(6, 3)
        np.testing.assert_allclose(w[:3].T, a, atol=1e-12)
    assert per == 12


def test_learned_lyapunov_makes_a_rotating_stable_flow_decrease(rng):
    # xdot = A x with A stable but not with P = I (x^T A x > 0 somewhere)
    a = np.array([[-0.1, 3.0, 0.0], [-0.3, -0.1, 0.0], [0.0, 0.0, -1.0]])
    x = rng.normal(size=(2000, 3))
    y = x @ a.T
    assert np.mean(np.sum(x * y, axis=1) >= 0) > 0.2
    p, status, violation = learn_lyapunov(
        x, y, max_condition=100.0, max_samples=500, solver="CLARABEL"
    )
    assert status == "optimal"
    assert violation == 0.0
    ev = np.linalg.eigvalsh(p)
    assert ev.min() >= 1.0 - 1e-9 and ev.max() <= 100.0 + 1e-9
    assert np.all(np.sum((x @ p) * y, axis=1) < 1e-9)


def test_solver_failure_raises_with_its_status(rng):
    gamma, x, y = _problem(rng, n=50)
    with pytest.raises(SolverError) as err:
        solve_linear_systems(
            gamma, x, y, np.eye(3), margin=0.1, ridge=0.0, time_scale=1.0, solver="OSQP"
        )
    assert err.value.status


def test_a_non_optimal_status_raises_and_carries_it():
    import cvxpy as cp

    from policies._sdp import _solve

    v = cp.Variable()
    prob = cp.Problem(cp.Minimize(v), [v >= 1, v <= 0])
    with pytest.raises(SolverError, match="infeasible") as err:
        _solve(prob, "CLARABEL", "toy program")
    assert err.value.status == "infeasible"


def test_an_inaccurate_optimum_is_used_with_a_warning_and_a_missing_one_raises():
    import cvxpy as cp

    from policies._sdp import _solve

    v = cp.Variable()

    class Inaccurate:
        status = None

        def __init__(self, value):
            self.value = value

        def solve(self, **kwargs):
            self.status = "optimal_inaccurate"
            v.value = self.value

        def variables(self):
            return [v]

    with pytest.warns(UserWarning, match="optimal_inaccurate.*certified"):
        assert _solve(Inaccurate(1.0), "CLARABEL", "toy program") == "optimal_inaccurate"
    v.value = None
    with pytest.raises(SolverError, match="no optimal solution") as err:
        _solve(Inaccurate(None), "CLARABEL", "toy program")
    assert err.value.status == "optimal_inaccurate"


def test_euler_step_condition_is_added_where_it_binds(rng):
    """With a step h the fitted systems also satisfy |L^T (I + h A) L^{-T}| < 1, i.e. one
    explicit Euler step decreases V; a fast rotating target makes the condition bind."""
    from policies._sdp import _step_norms

    n, k = 400, 2
    x = rng.normal(size=(n, 3))
    rot = np.array([[0.0, -40.0, 0.0], [40.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    y = x @ (rot - 0.5 * np.eye(3)).T
    gamma = np.full((n, k), 1.0 / k)
    p = np.diag([1.0, 2.0, 3.0])
    kw = dict(margin=0.1, ridge=0.0, time_scale=1.0, solver="CLARABEL")
    free = solve_linear_systems(gamma, x, y, p, **kw)
    assert _step_norms(free.a, p, 0.05).max() > 1.0  # an Euler step of 0.05 s would grow V
    held = solve_linear_systems(gamma, x, y, p, step_s=0.05, **kw)
    norms = _step_norms(held.a, p, 0.05)
    assert norms.max() <= 1.0 - 0.5 * 0.1 * 0.05 + 1e-6
    assert held.objective >= free.objective  # a constraint that binds costs fit
    # a small step does not bind: the same solution as without it
    tiny = solve_linear_systems(gamma, x, y, p, step_s=1e-4, **kw)
    np.testing.assert_allclose(tiny.a, free.a, atol=1e-6)
