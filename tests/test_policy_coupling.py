"""Paper Fig. 3: after a position-only perturbation the coupled model holds the orientation in its
current linear system; the orientation-only model does not notice."""

from __future__ import annotations

import numpy as np
import pytest
from policy_synthetic import synthetic_demos

from policies import SE3LPVDS, QuaternionDS
from se3ds_gym import integrate_pose


def _run(model, p0, q0, dt, n, perturb_at=None, delta=None):
    p, q = p0.copy(), q0.copy()
    gam, quats = [], []
    for k in range(n):
        if k == perturb_at:
            p = p + delta  # the position is pushed; the orientation is left alone
        gam.append(model.gamma(p, q))
        quats.append(q)
        v, w = model.predict(p, q)
        p, q = integrate_pose(p, q, v, w, dt)
    return np.array(gam), np.array(quats)


def _switch_time(gam, component, start):
    """First step at or after ``start`` where ``component`` dominates."""
    dom = np.argmax(gam, axis=1)
    hits = np.nonzero(dom[start:] == component)[0]
    return start + int(hits[0]) if hits.size else len(gam)


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=200, dt=0.05, seed=4)


def _order(model):
    """Components sorted along the motion: by the orientation mean's distance to q*."""
    mq = model.mixture_.means_quat
    dist = np.arccos(np.clip(np.abs(mq @ model.attractor_quat_), 0, 1))
    return np.argsort(-dist)


def test_position_perturbation_delays_the_coupled_orientation_switch(demos):
    kw = dict(n_components=3, background_weight=0.0)
    se3 = SE3LPVDS(**kw).fit(demos)
    qds = QuaternionDS(**kw).fit(demos)
    d = demos[0]
    dt, n = float(d.dt[0]), 400
    p0, q0 = d.pos[0], d.quat[0]
    # unperturbed runs, and the step at which the middle component takes over
    g_se3, q_se3 = _run(se3, p0, q0, dt, n)
    _, mid, last = _order(se3)
    t_mid = _switch_time(g_se3, mid, 0)
    t_last = _switch_time(g_se3, last, t_mid)
    assert 0 < t_mid < t_last < n
    # push the position back to where the demo was at the start, midway through the middle phase
    k_p = (t_mid + t_last) // 2
    pos_before = p0 + (d.pos[0] - d.pos[len(d.pos) // 2])  # clearly behind
    p_run = p0.copy()
    q_run = q0.copy()
    for _ in range(k_p):  # reproduce the position at k_p to size the push
        v, w = se3.predict(p_run, q_run)
        p_run, q_run = integrate_pose(p_run, q_run, v, w, dt)
    delta = pos_before - p_run
    g_se3_p, q_se3_p = _run(se3, p0, q0, dt, n, perturb_at=k_p, delta=delta)
    t_last_p = _switch_time(g_se3_p, last, k_p)
    assert t_last_p > t_last + 10, (t_last, t_last_p)  # the switch is delayed
    # and the orientation lags behind the unperturbed one meanwhile
    k = (t_last + t_last_p) // 2
    ang = 2 * np.arccos(np.clip(np.abs(q_se3 @ se3.attractor_quat_), 0, 1))
    ang_p = 2 * np.arccos(np.clip(np.abs(q_se3_p @ se3.attractor_quat_), 0, 1))
    assert ang_p[k] > ang[k] + 0.02

    # the orientation-only model: same gamma and same orientation with or without the push
    g_q, q_q = _run(qds, p0, q0, dt, n)
    g_q_p, q_q_p = _run(qds, p0, q0, dt, n, perturb_at=k_p, delta=delta)
    np.testing.assert_array_equal(g_q_p, g_q)
    np.testing.assert_array_equal(q_q_p, q_q)
    last_q = _order(qds)[-1]
    assert _switch_time(g_q_p, last_q, k_p) == _switch_time(g_q, last_q, k_p)
