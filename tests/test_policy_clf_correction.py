"""CLFSE3DS's Lyapunov correction: the joint correction (the default) and the blockwise one,
against an independent numpy computation, and what the joint one allows that the blockwise one
does not."""

from __future__ import annotations

import numpy as np
import pytest
from policy_synthetic import progress, synthetic_demos
from test_policy_clf import independent_regression

from policies import CLFSE3DS
from policies._chart import chart, chart_velocity_from_angular_velocity
from policies._wsaqf import wsaqf_value_grad
from se3ds_gym import Demonstration, dtw_distance, integrate_pose


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


@pytest.fixture(scope="module", params=["joint", "blockwise"])
def fitted(request, demos):
    # a required rate high enough that the correction acts at many poses near the demos, and an
    # uphill rate above it (the required rate's blend)
    return CLFSE3DS(correction=request.param, rate=2.0, uphill_rate=4.0).fit(demos)


def _blocks(model, pos, quat):
    """Each block's ``W_b`` (B,) and its gradient in ``e`` and in ``x`` (B, 3), in numpy."""
    prm = model.params_
    sp, sq = prm[12], prm[13]
    e = pos - model.attractor_pos_
    x = chart(model.attractor_quat_, quat)
    lp, lq = model.lyapunov_pos_, model.lyapunov_quat_
    vp, gp = wsaqf_value_grad(e / sp, lp["P0"], lp["P"], lp["mu"])
    vq, gq = wsaqf_value_grad(x / sq, lq["P0"], lq["P"], lq["mu"])
    return vp, gp / sp, vq, gq / sq, x


def _rate(model, pos, quat):
    """The guaranteed rate ``c`` (B,) of the module docstring at the poses."""
    prm = model.params_
    w = prm[0]
    zq = np.concatenate(
        [pos - model.attractor_pos_, w * chart(model.attractor_quat_, quat)], axis=1
    )
    dmin = np.min(np.sum((model.samples_[None] - zq[:, None]) ** 2, axis=2), axis=1)
    near = np.exp(-0.5 * dmin / prm[8] ** 2)
    return near * prm[6] + (1 - near) * prm[7]


def independent_correction(model, pos, quat):
    """The corrected velocity ``(u_p, u_q)`` (B, 3) each, before the halving, in numpy."""
    prm = model.params_
    w, sp, sq, c_up = prm[0], prm[12], prm[13], prm[16]
    f = independent_regression(model, pos, quat)
    fp, fq = f[:, :3], f[:, 3:] / w
    vp, gp, vq, gq, _ = _blocks(model, pos, quat)
    c = _rate(model, pos, quat)

    def required(gf, v):
        if c_up <= 0:
            return c
        return c + (c_up - c) * np.clip(1 + gf / (c * v), 0, 1)

    if model.correction == "joint":
        gf = np.sum(gp * fp, axis=1) + np.sum(gq * fq, axis=1)
        v = vp + vq
        gmg = sp**2 * np.sum(gp**2, axis=1) + sq**2 * np.sum(gq**2, axis=1)
        lam = np.maximum(0.0, gf + required(gf, v) * v) / gmg
        return fp - lam[:, None] * sp**2 * gp, fq - lam[:, None] * sq**2 * gq
    out = []
    for fb, gb, vb in ((fp, gp, vp), (fq, gq, vq)):
        gf = np.sum(gb * fb, axis=1)
        lam = np.maximum(0.0, gf + required(gf, vb) * vb) / np.sum(gb**2, axis=1)
        out.append(fb - lam[:, None] * gb)
    return tuple(out)


def _poses_near_the_demos(model, demos, rng):
    """Demo samples displaced by about a bandwidth (away from the attractor's blend and the
    orientation band), where the regressor often climbs ``V``."""
    pos = np.concatenate([d.pos[5:-20:3] for d in demos])
    quat = np.concatenate([d.quat[5:-20:3] for d in demos])
    pos = pos + rng.normal(scale=model.params_[1], size=pos.shape)
    return pos, quat


def test_the_twist_is_the_independent_correction_where_no_halving_or_clip_acts(fitted, demos, rng):
    pos, quat = _poses_near_the_demos(fitted, demos, rng)
    lin, ang = fitted.predict(pos, quat)
    u_p, u_q = independent_correction(fitted, pos, quat)
    x = chart(fitted.attractor_quat_, quat)
    xdot = chart_velocity_from_angular_velocity(fitted.attractor_quat_, x, ang)
    tol = 1e-6 * (1 + np.linalg.norm(u_p, axis=1))
    close = (np.linalg.norm(lin - u_p, axis=1) < tol) & (
        np.linalg.norm(xdot - u_q, axis=1) < 1e-6 * (1 + np.linalg.norm(u_q, axis=1))
    )
    # most twists are the corrected velocity itself (no halving, no speed clip there), and the
    # correction acts at a good share of them, so the comparison checks it
    f = independent_regression(fitted, pos, quat)
    active = np.linalg.norm(u_p - f[:, :3], axis=1) > 1e-3 * np.linalg.norm(f[:, :3], axis=1)
    assert close.mean() >= 0.6
    assert (close & active).sum() >= 10


def _away_and_back(demos):
    """The demos with positions that first move away from the goal (to about 1.8 times the
    start's distance) and come back, while the orientation turns steadily to the goal's."""
    out = []
    for d in demos:
        s = progress(d.n_samples)[:, None]
        gain = (1.0 - s) * (1.0 + 2.0 * np.sin(np.pi * s))
        pos = d.pos[-1] + gain * (d.pos[0] - d.pos[-1])
        out.append(Demonstration(t=d.t, pos=pos, quat=d.quat, pos_unit="cm", name=d.name))
    return out


def test_the_joint_correction_lets_one_block_climb_while_v_falls(demos):
    away = _away_and_back(demos)
    h = 1e-6
    climbs, errors = {}, {}
    for name in ("joint", "blockwise"):
        m = CLFSE3DS(correction=name).fit(away)
        pos = np.concatenate([d.pos[5:60:2] for d in away])
        quat = np.concatenate([d.quat[5:60:2] for d in away])
        lin, ang = m.predict(pos, quat)
        vp0, _, vq0, _, _ = _blocks(m, pos, quat)
        p1, q1 = integrate_pose(pos, quat, lin, ang, h)
        vp1, _, vq1, _, _ = _blocks(m, p1, q1)
        assert np.all(vp1 + vq1 < vp0 + vq0)
        climbs[name] = np.mean(vp1 > vp0)
        reproductions = _rollouts(m, away)
        errors[name] = np.mean(
            [dtw_distance(d.pos, r) for d, r in zip(away, reproductions, strict=True)]
        )
    # the blockwise correction turns every climb of the position block down; the joint one lets
    # the demonstrated climb through, and reproduces the demonstrations better
    assert climbs["blockwise"] == 0.0
    assert climbs["joint"] > 0.2
    assert errors["joint"] < errors["blockwise"]


def _rollouts(model, demos):
    from se3ds_gym import rollout

    return [
        rollout(model, d.pos[0], d.quat[0], dt=float(d.dt[0]), n_steps=d.n_samples).pos[0]
        for d in demos
    ]


def test_an_unknown_correction_is_refused(demos):
    with pytest.raises(ValueError, match="correction"):
        CLFSE3DS(correction="both").fit(demos)
