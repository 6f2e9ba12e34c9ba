"""An independent numpy computation of CLFSE3DS's twist, written from the model's docstring
(policies/clf/estimator.py) rather than from the compiled kernel: brute-force kernel sums over
every sample, the prior through SE3LPVDS.predict_tangent, the Lyapunov function through the
WSAQF's numpy value and gradient, the step through se3ds_gym.integrate_pose."""

from __future__ import annotations

import numpy as np

from policies._chart import angular_velocity_from_chart_velocity, chart
from policies.clf.fit import kernel_scalars
from policies.clf.guarantee import level_rate
from policies.clf.lyapunov import wsaqf_value_grad
from policies.clf.wide import MIN_FADE, TRUNCATE
from se3ds_gym import integrate_pose

#: The candidates' weights of the contraction (the docstring's step 3), then the contraction.
BLENDS = (0.0, 0.5, 0.75, 0.875, 0.9375)
ACCEPT = 1.0 + 1e-6


def scalars(model):
    return kernel_scalars(
        model.scales_,
        model.guarantee_,
        has_prior=model.flow_ is not None,
        agreement_power=0.0 if model.prior is None else model.prior.agreement_power,
    )


def value(model, pos, quat):
    """``V`` (B,) and its gradients in ``e`` and ``x`` (B, 3) each, and ``x`` (B, 3)."""
    s = model.scales_
    x = chart(model.attractor_quat_, quat)
    vp, gp = wsaqf_value_grad((pos - model.attractor_pos_) / s.spread_pos, *model.lyapunov_pos_)
    vq, gq = wsaqf_value_grad(x / s.spread_quat, *model.lyapunov_quat_)
    return vp + vq, gp / s.spread_pos, gq / s.spread_quat, x


def _kernel_sums(zq, z, values, h):
    """Truncated Gaussian weights relative to the nearest sample: (B, M) weights, dmin (B,)."""
    d2 = np.sum((zq[:, None, :] - z[None, :, :]) ** 2, axis=2)
    dmin = d2.min(axis=1)
    rel = d2 - dmin[:, None]
    wt = np.where(rel <= TRUNCATE * h * h, np.exp(-0.5 * rel / (h * h)), 0.0)
    return wt, dmin


def warped(model, pos, quat):
    """The poses at which a moved model evaluates its regression and the regression's frame
    (policies/clf/move.py): ``b = exp(-d^2 / (2 r^2))``, ``p - b delta``, ``Exp(-b rotvec) q``."""
    from se3ds_gym import quat_from_rotvec, quat_multiply

    mv = model.move_
    if mv is None:
        return pos, quat, model.attractor_pos_, model.attractor_quat_
    s = model.scales_
    x = chart(model.attractor_quat_, quat)
    d2 = np.sum((pos - model.attractor_pos_) ** 2, axis=1) + s.w**2 * np.sum(x**2, axis=1)
    radius = 0.35 * max(np.quantile(np.linalg.norm(model.samples_, axis=1), 0.9), 0.01 * s.extent)
    b = np.exp(-0.5 * d2 / radius**2)
    rpos = pos - b[:, None] * mv.delta
    rquat = quat_multiply(quat_from_rotvec(-b[:, None] * mv.rotvec), quat)
    p0 = model.attractor_pos_ - mv.delta
    q0 = quat_multiply(quat_from_rotvec(-mv.rotvec), model.attractor_quat_)
    return rpos, rquat, p0, q0


def regressor(model, pos, quat):
    """The regressor ``f`` (B, 6) in ``z`` units before the speed clip, and ``z`` (B, 6)."""
    s = scalars(model)
    x = chart(model.attractor_quat_, quat)
    zq = np.concatenate([pos - model.attractor_pos_, s.w * x], axis=1)
    rpos, rquat, p0, q0 = warped(model, pos, quat)
    zr = np.concatenate([rpos - p0, s.w * chart(q0, rquat)], axis=1)
    wt, dmin = _kernel_sums(zr, model.samples_, model.targets_, s.h)
    wsum = wt.sum(axis=1, keepdims=True)
    res = wt @ model.targets_ / wsum
    to_data = wt @ model.samples_ / wsum - zr
    prior = np.zeros_like(zq)
    flat, fade = np.full(len(zq), s.flat), np.full(len(zq), s.fade)
    if model.flow_ is not None:
        lin, xdot = model.flow_.predict_tangent(rpos, rquat)
        prior = np.concatenate([lin, s.w * xdot], axis=1)
    if model.wide_samples_ is not None:
        with np.errstate(invalid="ignore"):
            weighted = np.where(wt > 0, wt * model.spacing_[None, :], 0.0)
        s_avg = weighted.sum(axis=1) / wsum[:, 0]
        finite = np.isfinite(s_avg)
        flat = np.where(finite, np.minimum(flat, s.radius_spacing * s_avg), flat)
        fade = np.where(finite, np.minimum(fade, s.width_spacing * s_avg), fade)
        fade = np.maximum(fade, MIN_FADE * s.h)
        ww, _ = _kernel_sums(zr, model.wide_samples_, None, s.wide_h)
        wv = model.wide_values_
        sw = ww.sum(axis=1)
        fr = ww @ wv[:, :6]
        for blk, col in ((slice(0, 3), 6), (slice(3, 6), 7)):
            den = sw * (ww @ wv[:, col])
            agree = np.where(
                den > 0, np.sum(fr[:, blk] ** 2, axis=1) / np.where(den > 0, den, 1), 0
            )
            prior[:, blk] += (np.minimum(agree, 1.0) ** s.agreement_power / sw)[:, None] * fr[
                :, blk
            ]
    a = np.ones(len(zq))
    if s.fade > 0:
        a = np.exp(-0.5 * np.maximum(0.0, np.sqrt(dmin) - flat) ** 2 / fade**2)
    pf = s.far_pull * (1 - np.exp(-0.5 * (dmin / s.far_pull_radius**2) ** 2))
    f = prior + a[:, None] * (res + s.pull * to_data) + pf[:, None] * to_data
    return f, zq


def twist(model, pos, quat):
    """``(lin, ang, branch)``: the twist (B, 3) each and which branch emitted it (B,): 0-4 the
    candidates of step 3, 5 the contraction, 6 the far field, 7 the attractor."""
    pos = np.atleast_2d(np.asarray(pos, dtype=float))
    quat = np.atleast_2d(np.asarray(quat, dtype=float))
    s = scalars(model)
    g = model.guarantee_
    dt = s.dt
    f, zq = regressor(model, pos, quat)
    e = zq[:, :3]
    v0, gp, gq, x = value(model, pos, quat)
    fp, fq = f[:, :3].copy(), f[:, 3:] / s.w
    for blk, vmax in ((fp, s.speed_pos), (fq, s.speed_quat)):
        n = np.linalg.norm(blk, axis=1, keepdims=True)
        blk *= np.where(n > vmax, vmax / np.where(n > 0, n, 1), 1.0)
    c = level_rate(g.rates, g.log_v_tol, g.log_v_max, np.where(v0 > 0, v0, 1.0))
    gain = np.maximum((1 - np.sqrt(1 - s.safe_margin * c * dt)) / dt, s.contraction)
    nx = np.linalg.norm(x, axis=1)
    beta = np.exp(-0.5 * np.sum(zq**2, axis=1) / s.origin_radius**2)
    t = np.clip((nx - s.band) / (0.5 * np.pi - s.band), 0, 1)
    beta = np.maximum(beta, np.where(nx > s.band, t * t * (3 - 2 * t), 0.0))
    us_p, us_q = -gain[:, None] * e, -gain[:, None] * x
    fp = (1 - beta)[:, None] * fp + beta[:, None] * us_p
    fq = (1 - beta)[:, None] * fq + beta[:, None] * us_q
    # the correction in the scaled coordinates xi = (e / s_p, x / s_q), with the metric
    # N = I + b (I - f^ f^T): u_xi = f_xi - lam N^-1 g_xi, lam the smallest meeting the rate
    sc = np.concatenate([np.full(3, s.spread_pos), np.full(3, s.spread_quat)])
    f_xi = np.concatenate([fp, fq], axis=1) / sc
    g_xi = np.concatenate([gp, gq], axis=1) * sc
    gf = np.sum(f_xi * g_xi, axis=1)
    gg = np.sum(g_xi**2, axis=1)
    rho = s.correction_margin * c * v0
    nf = np.linalg.norm(f_xi, axis=1)
    fhat = f_xi / np.where(nf > 0, nf, 1.0)[:, None]
    cos = -gf / np.where((nf > 0) & (gg > 0), nf * np.sqrt(gg), 1.0)
    b = (
        s.along_flow
        * np.clip(cos / 0.2, 0, 1)
        * nf**2
        / (nf**2 + 0.01 * rho**2 / np.where(gg > 0, gg, 1))
    )
    b = np.where((nf > 0) & (gf < 0), b, 0.0)
    fg = np.sum(fhat * g_xi, axis=1)
    ninv_g = fg[:, None] * fhat + (g_xi - fg[:, None] * fhat) / (1 + b)[:, None]
    den = np.sum(g_xi * ninv_g, axis=1)
    need = (gf + rho > 0) & (gg > 0)
    lam = np.where(need, (gf + rho) / np.where(need, den, 1.0), 0.0)
    u = (f_xi - lam[:, None] * ninv_g) * sc
    up, uq = u[:, :3], u[:, 3:]
    lin, cq = us_p.copy(), us_q.copy()
    branch = np.full(len(pos), 5)
    bound = v0 - ACCEPT * c * dt * v0
    undecided = np.ones(len(pos), bool)
    for j, lb in enumerate(BLENDS):
        cp_j = (1 - lb) * up + lb * us_p
        cq_j = (1 - lb) * uq + lb * us_q
        om = angular_velocity_from_chart_velocity(model.attractor_quat_, x, cq_j)
        v1, _, _, _ = value(model, *integrate_pose(pos, quat, cp_j, om, dt))
        take = undecided & (v1 <= bound)
        lin[take], cq[take], branch[take] = cp_j[take], cq_j[take], j
        undecided &= ~take
    zmax = np.abs(zq).max(axis=1)
    far = zmax > s.far_radius
    if np.any(far):
        k = s.far_speed / np.linalg.norm(zq[far] / zmax[far, None], axis=1) / zmax[far]
        lin[far], cq[far], branch[far] = -k[:, None] * e[far], -k[:, None] * x[far], 6
    at = ~(v0 > 0) & ~far
    lin[at], cq[at], branch[at] = 0.0, 0.0, 7
    ang = angular_velocity_from_chart_velocity(model.attractor_quat_, x, cq)
    return lin, ang, branch
