"""Compiled evaluation of :class:`policies.CLFSE3DS` (numba): the chart, the kernel regression,
the Lyapunov correction, the one-step check and the twist, for one state or a batch.

The math is that of :mod:`policies.clf.estimator` (its docstring has the model and the proof;
``tests/test_policy_clf*.py`` check this kernel against independent numpy computations). The
kernel regression (:func:`_regress_arrays`) finds the nearest sample and the samples that get a
weight with a KD-tree over the samples (:mod:`policies._kdtree`), exactly as a scan over all of
them would; the weights' ``exp`` is :func:`policies._exp.exp_neg_inplace`. A batch runs in
parallel in chunks of states, each allocating its scratch once.

The fitted state reaches the kernel as named tuples (:class:`Geometry`, :class:`Lyapunov`,
:class:`Tree`, :class:`WideTree`, :class:`Scalars`), built by :mod:`policies.clf.fit` and
:mod:`policies.clf.file`; the wide prior's tree is None for a model without it (the kernel is
then compiled without it).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from policies import _kdtree
from policies.clf.wide import MIN_FADE, TRUNCATE, wide_arrays

__all__ = [
    "Geometry",
    "Lyapunov",
    "Move",
    "Scalars",
    "Tree",
    "WideTree",
    "evaluate",
    "lyapunov",
    "pack_warp",
    "warp_poses",
]

_PARALLEL_MIN_BATCH = 1024
#: States per task of the parallel loop (each task allocates its scratch once).
_CHUNK = 256
#: Blends of the corrected velocity toward the safe contraction tried before the contraction
#: itself (weights 1 - 2^-j of the contraction, j = 1 .. N_BLENDS).
N_BLENDS = 4
#: A candidate twist is emitted when one Euler step gives ``V' <= V - ACCEPT c dt V``: a little
#: more than the guarantee asks, so that a recomputation of ``V'`` (another rounding) meets it.
ACCEPT = 1.0 + 1e-6


class Geometry(NamedTuple):
    """The attractor: ``p_att`` (3,), ``q_att`` (4,) wxyz, the tangent basis at ``q_att``
    (4, 3) and ``R(q_att)`` (3, 3)."""

    p_att: np.ndarray
    q_att: np.ndarray
    basis: np.ndarray
    r_att: np.ndarray


class Lyapunov(NamedTuple):
    """Each block's WSAQF (:class:`policies.clf.lyapunov.WSAQFParams`), position then
    orientation, in spread units, and the guaranteed decay rates of ``V`` by level
    (:class:`policies.clf.guarantee.Guarantee`, 1/s)."""

    p0_pos: np.ndarray
    p_pos: np.ndarray
    mu_pos: np.ndarray
    p0_quat: np.ndarray
    p_quat: np.ndarray
    mu_quat: np.ndarray
    rates: np.ndarray


class Tree(NamedTuple):
    """:func:`policies._kdtree.build` of the regression's samples and targets."""

    points: np.ndarray
    values: np.ndarray
    order: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    start: np.ndarray
    end: np.ndarray
    cols: np.ndarray


class WideTree(NamedTuple):
    """:func:`policies._kdtree.build` of the wide prior's samples and values
    (:func:`policies.clf.wide.wide_values`), and the narrow samples' spacings in the order of
    the narrow tree."""

    points: np.ndarray
    values: np.ndarray
    order: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    start: np.ndarray
    end: np.ndarray
    cols: np.ndarray
    spacing: np.ndarray


class Move(NamedTuple):
    """A model moved to a new goal (:meth:`policies.CLFSE3DS.with_attractor`): the regression's
    own frame (the goal it was learned for), the translation ``delta`` (3,) and the world-frame
    rotation vector ``rotvec`` (3,, rad) from it to the new goal, and the warp's radius (demo
    units, in ``z``)."""

    frame: Geometry
    delta: np.ndarray
    rotvec: np.ndarray
    radius: float
    #: The warp for the compiled kernel (:func:`pack_warp`), one array so that a call on one
    #: state unboxes little.
    packed: np.ndarray


class Scalars(NamedTuple):
    """The kernel's scalars, in demo units, rad and s (the estimator's docstring names them).

    ``w`` demo units per rad of chart; ``h`` the narrow bandwidth; ``pull`` ``kappa`` (1/s);
    ``origin_radius`` ``r0``; ``speed_pos`` / ``speed_quat`` the regressor's speed limits (demo
    units / s, rad / s of chart); ``dt`` the demos' step (s); ``spread_pos`` / ``spread_quat``
    ``s_p``, ``s_q``; ``fade`` / ``flat`` the residual's fade width and radius (0 fade: none);
    ``far_pull`` (1/s) and ``far_pull_radius``; the wide prior's bandwidth (0: none),
    ``agreement_power``, ``radius_spacing``, ``width_spacing``; ``band`` (rad, where the blend to
    the contraction starts); ``log_v_tol`` and ``level_width``, the levels of ``ln V`` of the
    rates; ``correction_margin`` (the corrected flow is asked to make ``V`` fall this many times
    faster than the guarantee) and ``safe_margin`` (the contraction's decay per step is this
    many times ``c dt``); ``far_radius`` and ``far_speed`` the far field's radius and speed
    (demo units, demo units / s, in ``z``)."""

    w: float
    h: float
    pull: float
    origin_radius: float
    speed_pos: float
    speed_quat: float
    dt: float
    spread_pos: float
    spread_quat: float
    fade: float
    flat: float
    far_pull: float
    far_pull_radius: float
    wide_h: float
    agreement_power: float
    radius_spacing: float
    width_spacing: float
    band: float
    log_v_tol: float
    level_width: float
    correction_margin: float
    safe_margin: float
    contraction: float
    along_flow: float
    far_radius: float
    far_speed: float


@numba.njit(cache=True, inline="always")
def _chart(q0, q1, q2, q3, q_att, basis, out):  # pragma: no cover - compiled
    c = q0 * q_att[0] + q1 * q_att[1] + q2 * q_att[2] + q3 * q_att[3]
    y0 = basis[0, 0] * q0 + basis[1, 0] * q1 + basis[2, 0] * q2 + basis[3, 0] * q3
    y1 = basis[0, 1] * q0 + basis[1, 1] * q1 + basis[2, 1] * q2 + basis[3, 1] * q3
    y2 = basis[0, 2] * q0 + basis[1, 2] * q1 + basis[2, 2] * q2 + basis[3, 2] * q3
    flip = c < 0.0
    if c == 0.0:  # the tie rule of policies._chart._hemisphere: the first nonzero y decides
        if y0 != 0.0:
            flip = y0 < 0.0
        elif y1 != 0.0:
            flip = y1 < 0.0
        elif y2 != 0.0:
            flip = y2 < 0.0
    if flip:
        c, y0, y1, y2 = -c, -y0, -y1, -y2
    ny = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    s = math.atan2(ny, c) / ny if ny > 0.0 else 0.0
    out[0] = s * y0
    out[1] = s * y1
    out[2] = s * y2


@numba.njit(cache=True, inline="always")
def _wsaqf(y, p0, p, mu, grad):  # pragma: no cover - compiled
    v = 0.0
    for a in range(3):
        ga = 0.0
        for b in range(3):
            ga += p0[a, b] * y[b]
        v += y[a] * ga
        grad[a] = 2.0 * ga
    for ell in range(p.shape[0]):
        al = 0.0
        for a in range(3):
            for b in range(3):
                al += y[a] * p[ell, a, b] * (y[b] - mu[ell, b])
        if al > 0.0:
            v += al * al
            for a in range(3):
                pm = 0.0
                for b in range(3):
                    pm += p[ell, a, b] * (2.0 * y[b] - mu[ell, b])
                grad[a] += 2.0 * al * pm
    return v


@numba.njit(cache=True, inline="always")
def _value(
    pos,
    q0,
    q1,
    q2,
    q3,
    p_att,
    q_att,
    basis,
    sp,
    sq,
    p0p,
    pp,
    mup,
    p0q,
    pq,
    muq,
    x_buf,
    y_buf,
    g_buf,
):  # pragma: no cover - compiled
    """``V`` at one pose; ``p0p, pp, mup`` and ``p0q, pq, muq``: the blocks' WSAQF."""
    for j in range(3):
        y_buf[j] = (pos[j] - p_att[j]) / sp
    v = _wsaqf(y_buf, p0p, pp, mup, g_buf)
    _chart(q0, q1, q2, q3, q_att, basis, x_buf)
    for j in range(3):
        y_buf[j] = x_buf[j] / sq
    return v + _wsaqf(y_buf, p0q, pq, muq, g_buf)


@numba.njit(cache=True, inline="always")
def _omega(x, xd, r_att, out):  # pragma: no cover - compiled
    r0, r1, r2 = 2.0 * x[0], 2.0 * x[1], 2.0 * x[2]
    a = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    if a < 1e-4:
        c1 = 0.5 - a * a / 24.0
        c2 = 1.0 / 6.0 - a * a / 120.0
    else:
        c1 = (1.0 - math.cos(a)) / (a * a)
        c2 = (a - math.sin(a)) / (a * a * a)
    w0, w1, w2 = 2.0 * xd[0], 2.0 * xd[1], 2.0 * xd[2]
    k0 = r1 * w2 - r2 * w1
    k1 = r2 * w0 - r0 * w2
    k2 = r0 * w1 - r1 * w0
    kk0 = r1 * k2 - r2 * k1
    kk1 = r2 * k0 - r0 * k2
    kk2 = r0 * k1 - r1 * k0
    b0 = w0 + c1 * k0 + c2 * kk0
    b1 = w1 + c1 * k1 + c2 * kk1
    b2 = w2 + c1 * k2 + c2 * kk2
    for j in range(3):
        out[j] = r_att[j, 0] * b0 + r_att[j, 1] * b1 + r_att[j, 2] * b2


@numba.njit(cache=True, inline="always")
def _regress_arrays(
    zq, z, zd, lo, hi, start, end, cols, h, stack, stack_d2, leaves, d2_rows, kidx, karg, f, m
):  # pragma: no cover - compiled
    """:func:`_regress` with the tree's arrays and the scratch passed one by one; also returns
    the number ``n`` of samples with a weight (``kidx[:n]`` their rows, ``karg[:n]`` their
    weights)."""
    # the kept samples and their weights first (policies._kdtree.weighted_rows), then the sums
    # (in registers: f and m could alias the samples' arrays, so accumulating in them would
    # store and reload every term); the same additions in the same order as one pass
    dmin, cnt = _kdtree.weighted_rows(
        lo, hi, start, end, cols, zq, TRUNCATE * h * h, 0.5 / (h * h), stack, stack_d2, leaves,
        d2_rows, kidx, karg,
    )  # fmt: skip
    wsum = 0.0
    f0, f1, f2, f3, f4, f5 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    m0, m1, m2, m3, m4, m5 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for c in range(cnt):
        s = np.uint64(kidx[c])
        ws = karg[c]
        wsum += ws
        f0 += ws * zd[s, 0]
        f1 += ws * zd[s, 1]
        f2 += ws * zd[s, 2]
        f3 += ws * zd[s, 3]
        f4 += ws * zd[s, 4]
        f5 += ws * zd[s, 5]
        m0 += ws * z[s, 0]
        m1 += ws * z[s, 1]
        m2 += ws * z[s, 2]
        m3 += ws * z[s, 3]
        m4 += ws * z[s, 4]
        m5 += ws * z[s, 5]
    f[0], f[1], f[2], f[3], f[4], f[5] = f0, f1, f2, f3, f4, f5
    m[0], m[1], m[2], m[3], m[4], m[5] = m0, m1, m2, m3, m4, m5
    return wsum, dmin, cnt


@numba.njit(cache=True)
def _regress(zq, tree, h, work, f, m):  # pragma: no cover - compiled
    """Truncated Gaussian-kernel sums at ``zq`` (6,) over the samples ``z_i`` of ``tree``
    (:func:`policies._kdtree.build` of the samples and their velocities ``zd_i``).

    With ``d_i = |z_i - zq|^2`` and ``dmin = min_i d_i``, the samples with
    ``d_i - dmin <= TRUNCATE h^2`` get ``w_i = exp(-(d_i - dmin) / (2 h^2))`` (the nearest one
    1), the others none. Writes ``f = sum_i w_i zd_i`` and ``m = sum_i w_i z_i`` (6,) and
    returns ``(sum_i w_i, dmin)``. ``work``: the search scratch of :func:`_scratch`.
    """
    wsum, dmin, _ = _regress_arrays(
        zq, tree[0], tree[1], tree[3], tree[4], tree[5], tree[6], tree[7], h, work[0], work[1],
        work[2], work[3], np.empty(tree[0].shape[0], np.int64), np.empty(tree[0].shape[0]), f, m,
    )  # fmt: skip
    return wsum, dmin


@numba.njit(cache=True, inline="always")
def _clip_speed(vec, vmax):  # pragma: no cover - compiled
    nv = math.sqrt(vec[0] * vec[0] + vec[1] * vec[1] + vec[2] * vec[2])
    if nv > vmax:
        for j in range(3):
            vec[j] *= vmax / nv


@numba.njit(cache=True, inline="always")
def _step_value(
    pos, q0, q1, q2, q3, lin, om, dt, geo, lyap, sp, sq, ps, xb, yb, g
):  # pragma: no cover
    """``V`` after one explicit Euler step of ``dt`` with the twist ``(lin, om)`` (the update of
    :func:`se3ds_gym.integrate_pose`: ``p + dt v``, ``exp(omega dt) q``)."""
    for j in range(3):
        ps[j] = pos[j] + dt * lin[j]
    th = dt * math.sqrt(om[0] * om[0] + om[1] * om[1] + om[2] * om[2])
    ch = math.cos(0.5 * th)
    sh = 0.5 * dt * (math.sin(0.5 * th) / (0.5 * th) if th > 1e-12 else 1.0)
    d0, d1, d2, d3 = ch, sh * om[0], sh * om[1], sh * om[2]
    n0 = d0 * q0 - d1 * q1 - d2 * q2 - d3 * q3
    n1 = d0 * q1 + d1 * q0 + d2 * q3 - d3 * q2
    n2 = d0 * q2 - d1 * q3 + d2 * q0 + d3 * q1
    n3 = d0 * q3 + d1 * q2 - d2 * q1 + d3 * q0
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    return _value(
        ps, n0 / nn, n1 / nn, n2 / nn, n3 / nn, geo.p_att, geo.q_att, geo.basis, sp, sq,
        lyap.p0_pos, lyap.p_pos, lyap.mu_pos, lyap.p0_quat, lyap.p_quat, lyap.mu_quat, xb, yb, g,
    )  # fmt: skip


@numba.njit(cache=True, error_model="numpy")
def _run(
    i0, i1, pos, quat, rpos, rquat, rgeo, moved, prior, geo, lyap, tree, wide, s, lin, ang
):  # pragma: no cover
    """The twists of states ``i0:i1`` (the estimator's docstring, "Twist"). ``prior`` (B, 6):
    the prior flow ``f0`` at the states (``[v, w xdot]``; zeros for none). ``moved``: for a model
    moved to a new goal (:meth:`policies.CLFSE3DS.with_attractor`) the regression is evaluated
    at the poses ``rpos`` (B, 3), ``rquat`` (B, 4) in its own frame ``rgeo`` (otherwise they are
    not read); the Lyapunov function, the contraction and the step always use ``geo``. The named
    tuples' arrays are unpacked once, before the loop over the states. No division has a zero
    divisor for a valid model (each is guarded or by a positive quantity), so numpy's error
    model changes nothing but the speed."""
    p_att, q_att, basis, r_att = geo.p_att, geo.q_att, geo.basis, geo.r_att
    p0p, pp, mup, p0q, pq, muq = (
        lyap.p0_pos, lyap.p_pos, lyap.mu_pos, lyap.p0_quat, lyap.p_quat, lyap.mu_quat
    )  # fmt: skip
    z, zd, lo, hi, start, end, cols = (
        tree.points, tree.values, tree.lo, tree.hi, tree.start, tree.end, tree.cols
    )  # fmt: skip
    n_pts = z.shape[0]
    stack = np.empty(_kdtree.STACK_SIZE, np.int64)
    stack_d2 = np.empty(_kdtree.STACK_SIZE)
    leaves = np.empty(lo.shape[0] // 2 + 1, np.int64)
    d2_rows = np.empty(n_pts)
    kidx = np.empty(n_pts, np.int64)
    karg = np.empty(n_pts)
    if wide is None:  # never read (wide_h = 0): the narrow tree's arrays stand in
        wz, wv, wlo, whi, wstart, wend, wcols = z, zd, lo, hi, start, end, cols
        spacing, wleaves, wd2_rows, wkidx, wkarg = karg, leaves, d2_rows, kidx, karg
    else:
        wz, wv, wlo, whi, wstart, wend, wcols = (
            wide.points, wide.values, wide.lo, wide.hi, wide.start, wide.end, wide.cols
        )  # fmt: skip
        spacing = wide.spacing
        wleaves = np.empty(wlo.shape[0] // 2 + 1, np.int64)
        wd2_rows = np.empty(wz.shape[0])
        wkidx = np.empty(wz.shape[0], np.int64)
        wkarg = np.empty(wz.shape[0])
    vec = np.empty((21, 6))
    x, zq, f, m, fp, fq, yb, gq = vec[0], vec[1], vec[2], vec[3], vec[4], vec[5], vec[6], vec[7]
    up, uq, om, xs, ps, xb, cp = vec[8], vec[9], vec[10], vec[11], vec[12], vec[13], vec[14]
    prior_f, gp, f_wide, xg, cq, zr = vec[15], vec[16], vec[17], vec[18], vec[19], vec[20]
    w, h, kappa, r0, dt = s.w, s.h, s.pull, s.origin_radius, s.dt
    sp, sq, fade_h, flat_h = s.spread_pos, s.spread_quat, s.fade, s.flat
    kappa_far, r_far = s.far_pull, s.far_pull_radius
    h_wide, power, radius_s, width_s = (
        s.wide_h,
        s.agreement_power,
        s.radius_spacing,
        s.width_spacing,
    )
    band, lv_tol, lv_width = s.band, s.log_v_tol, s.level_width
    rates = lyap.rates
    n_levels = rates.shape[0]
    for i in range(np.uint64(i0), np.uint64(i1)):  # unsigned: no wrapping of negative indices
        q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        _chart(q0, q1, q2, q3, q_att, basis, x)
        zmax = 0.0
        for j in range(3):
            zq[j] = pos[i, j] - p_att[j]
            zq[3 + j] = w * x[j]
        for j in range(6):
            zmax = max(zmax, abs(zq[j]))
        if zmax > s.far_radius:
            # far field: the contraction at the speed far_speed (in z), computed in a scaled
            # form so that no square overflows; W(t y) <= t^2 W(y) makes V fall
            nz2 = 0.0
            for j in range(6):
                nz2 += (zq[j] / zmax) ** 2
            c = s.far_speed / (zmax * math.sqrt(nz2))
            for j in range(3):
                lin[i, j] = -c * zq[j]
                xs[j] = -c * x[j]
            _omega(x, xs, r_att, om)
            for j in range(3):
                ang[i, j] = om[j]
            continue
        # the regression's coordinates: the pose's own, or for a moved model the warped pose's
        # in the frame the regression was learned in
        if not moved:
            for j in range(6):
                zr[j] = zq[j]
        else:
            _chart(rquat[i, 0], rquat[i, 1], rquat[i, 2], rquat[i, 3], rgeo.q_att, rgeo.basis, xb)
            for j in range(3):
                zr[j] = rpos[i, j] - rgeo.p_att[j]
                zr[3 + j] = w * xb[j]
        # kernel regression with a pull toward the local data
        wsum, dmin, cnt = _regress_arrays(
            zr, z, zd, lo, hi, start, end, cols, h, stack, stack_d2, leaves, d2_rows, kidx, karg,
            f, m,
        )  # fmt: skip
        flat, fade = flat_h, fade_h
        if h_wide > 0.0:
            # the residual's reach shrinks with the local spacing between demos (its kernel
            # average; +inf with one demo), the fade width never to zero
            ssum = 0.0
            for c in range(cnt):
                ssum += karg[c] * spacing[np.uint64(kidx[c])]
            s_avg = ssum / wsum
            if s_avg < np.inf:
                flat = min(flat, radius_s * s_avg)
                fade = min(fade, width_s * s_avg)
            fade = max(fade, MIN_FADE * h)
        for j in range(6):
            prior_f[j] = prior[i, j]
        if h_wide > 0.0:  # the wide regression of the prior's residual (into the prior)
            wide_arrays(
                zr, wz, wv, wlo, whi, wstart, wend, wcols, h_wide, power, stack, stack_d2,
                wleaves, wd2_rows, wkidx, wkarg, f_wide,
            )  # fmt: skip
            for j in range(6):
                prior_f[j] += f_wide[j]
        a = 1.0
        if fade > 0.0:
            over = max(0.0, math.sqrt(dmin) - flat)
            a = math.exp(-0.5 * over * over / (fade * fade))
        pf = 0.0  # far from the samples, a pull back toward them
        if kappa_far != 0.0:
            u2 = dmin / (r_far * r_far)
            pf = kappa_far * (1.0 - math.exp(-0.5 * u2 * u2))
        r2 = 0.0
        for j in range(6):
            r2 += zq[j] * zq[j]
            res = f[j] / wsum + kappa * (m[j] / wsum - zr[j])
            fj = prior_f[j] + a * res + pf * (m[j] / wsum - zr[j])
            if j < 3:
                fp[j] = fj
            else:
                fq[j - 3] = fj / w
        _clip_speed(fp, s.speed_pos)
        _clip_speed(fq, s.speed_quat)
        # the Lyapunov function and its gradients in e and x
        for j in range(3):
            yb[j] = zq[j] / sp
        vp = _wsaqf(yb, p0p, pp, mup, gp)
        for j in range(3):
            yb[j] = x[j] / sq
        vq = _wsaqf(yb, p0q, pq, muq, gq)
        for j in range(3):
            gp[j] /= sp
            gq[j] /= sq
        v0 = vp + vq
        if not v0 > 0.0:  # the attractor
            for j in range(3):
                lin[i, j] = 0.0
                ang[i, j] = 0.0
            continue
        # the guaranteed rate of V's level, the corrected flow's and the contraction's gain
        lev = math.floor((math.log(v0) - lv_tol) / lv_width)
        rate = rates[int(min(max(lev, 0.0), n_levels - 1.0))]
        c_corr = s.correction_margin * rate
        gain = max(-math.expm1(0.5 * math.log1p(-s.safe_margin * rate * dt)) / dt, s.contraction)
        # the flow blended into the contraction near the attractor and near rotations by pi
        nx = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
        beta = math.exp(-0.5 * r2 / (r0 * r0))
        if nx > band:
            t = min(1.0, (nx - band) / (0.5 * math.pi - band))
            beta = max(beta, t * t * (3.0 - 2.0 * t))
        for j in range(3):
            fp[j] = (1.0 - beta) * fp[j] - beta * gain * zq[j]
            fq[j] = (1.0 - beta) * fq[j] - beta * gain * x[j]
        # the joint correction: the closest velocity in the spread-scaled coordinates along
        # which V falls at correction_rate
        gf = 0.0
        gmg = 0.0
        for j in range(3):
            gf += gp[j] * fp[j] + gq[j] * fq[j]
            gmg += sp * sp * gp[j] * gp[j] + sq * sq * gq[j] * gq[j]
        r = gf + c_corr * v0
        for j in range(3):
            up[j] = fp[j]
            uq[j] = fq[j]
        if r > 0.0 and gmg > 0.0:
            # in the scaled coordinates xi = (e / sp, x / sq): the change is measured with the
            # metric I + b (I - f^ f^T), which prefers speeding the flow up along its own
            # direction (the path kept) where it descends V but too slowly; b fades to 0 as
            # the flow turns to level or uphill, or is slow against the speed the rate needs
            nf2 = 0.0
            for j in range(3):
                nf2 += fp[j] * fp[j] / (sp * sp) + fq[j] * fq[j] / (sq * sq)
            b = 0.0
            fg = 0.0
            if nf2 > 0.0 and gf < 0.0:
                fg = gf / math.sqrt(nf2)  # f^ . g_xi
                need2 = (c_corr * v0) ** 2 / gmg  # squared speed along g the rate needs
                b = s.along_flow * min(1.0, -fg / math.sqrt(gmg) / 0.2) * nf2 / (nf2 + 0.01 * need2)
            den = fg * fg + (gmg - fg * fg) / (1.0 + b)
            lam = r / den
            ka = lam * fg * b / (1.0 + b) / math.sqrt(nf2) if b > 0.0 else 0.0
            kg = lam / (1.0 + b)
            # u_xi = f_xi - lam N^-1 g_xi,  N^-1 g = (f^.g) f^ + (g - (f^.g) f^) / (1 + b)
            for j in range(3):
                up[j] = fp[j] - ka * fp[j] - kg * sp * sp * gp[j]
                uq[j] = fq[j] - ka * fq[j] - kg * sq * sq * gq[j]
        # one Euler step of dt must give V' <= (1 - c dt) V: the corrected velocity, then
        # blends toward the contraction, then the contraction itself (which does, by
        # W(t y) <= t^2 W(y))
        bound = v0 - ACCEPT * rate * dt * v0
        done = False
        for jb in range(N_BLENDS + 1):
            lam_b = 1.0 - 0.5**jb if jb > 0 else 0.0
            for j in range(3):
                cp[j] = (1.0 - lam_b) * up[j] - lam_b * gain * zq[j]
                cq[j] = (1.0 - lam_b) * uq[j] - lam_b * gain * x[j]
            _omega(x, cq, r_att, om)
            v1 = _step_value(pos[i], q0, q1, q2, q3, cp, om, dt, geo, lyap, sp, sq, ps, xb, yb, xg)
            if v1 <= bound:
                done = True
                break
        if not done:
            for j in range(3):
                cp[j] = -gain * zq[j]
                cq[j] = -gain * x[j]
            _omega(x, cq, r_att, om)
        for j in range(3):
            lin[i, j] = cp[j]
            ang[i, j] = om[j]


@numba.njit(cache=True)
def _serial(
    pos, quat, rpos, rquat, rgeo, moved, prior, geo, lyap, tree, wide, s, lin, ang
):  # pragma: no cover
    _run(
        0, pos.shape[0], pos, quat, rpos, rquat, rgeo, moved, prior, geo, lyap, tree, wide, s,
        lin, ang,
    )  # fmt: skip


@numba.njit(cache=True, parallel=True)
def _parallel(
    pos, quat, rpos, rquat, rgeo, moved, prior, geo, lyap, tree, wide, s, lin, ang
):  # pragma: no cover
    n = pos.shape[0]
    for c in numba.prange((n + _CHUNK - 1) // _CHUNK):
        _run(
            c * _CHUNK, min((c + 1) * _CHUNK, n), pos, quat, rpos, rquat, rgeo, moved, prior,
            geo, lyap, tree, wide, s, lin, ang,
        )  # fmt: skip


@numba.njit(cache=True)
def _lyapunov(pos, quat, geo, lyap, sp, sq, out):  # pragma: no cover - compiled
    x = np.empty(3)
    y = np.empty(3)
    g = np.empty(3)
    for i in range(pos.shape[0]):
        out[i] = _value(
            pos[i], quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], geo.p_att, geo.q_att,
            geo.basis, sp, sq, lyap.p0_pos, lyap.p_pos, lyap.mu_pos, lyap.p0_quat, lyap.p_quat,
            lyap.mu_quat, x, y, g,
        )  # fmt: skip


def pack_warp(goal: Geometry, delta, rotvec, radius: float) -> np.ndarray:
    """:attr:`Move.packed` (26,): the new goal's ``p_att`` (3), ``q_att`` (4) and tangent basis
    (12, row major 4 x 3), ``delta`` (3), ``rotvec`` (3) and the radius."""
    return np.ascontiguousarray(
        np.concatenate([goal.p_att, goal.q_att, goal.basis.ravel(), delta, rotvec, [radius]]),
        dtype=np.float64,
    )


@numba.njit(cache=True)
def _warp(pos, quat, mv, w, rpos, rquat):  # pragma: no cover - compiled
    x = np.empty(3)
    q_att = mv[3:7].copy()
    basis = mv[7:19].copy().reshape((4, 3))
    d0, d1, d2 = mv[19], mv[20], mv[21]
    t0, t1, t2 = mv[22], mv[23], mv[24]
    th = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    inv = 0.5 / (mv[25] * mv[25])
    for i in range(pos.shape[0]):
        q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        _chart(q0, q1, q2, q3, q_att, basis, x)
        d2s = 0.0
        for j in range(3):
            e = pos[i, j] - mv[j]
            d2s += e * e + w * w * x[j] * x[j]
        b = math.exp(-d2s * inv)
        rpos[i, 0] = pos[i, 0] - b * d0
        rpos[i, 1] = pos[i, 1] - b * d1
        rpos[i, 2] = pos[i, 2] - b * d2
        # Exp(-b rotvec) * q: the rotation by -b |rotvec| about rotvec's axis, in the world frame
        half = 0.5 * b * th
        c = math.cos(half)
        sn = -math.sin(half) / th if th > 0.0 else 0.0
        r0, r1, r2, r3 = c, sn * t0, sn * t1, sn * t2
        rquat[i, 0] = r0 * q0 - r1 * q1 - r2 * q2 - r3 * q3
        rquat[i, 1] = r0 * q1 + r1 * q0 + r2 * q3 - r3 * q2
        rquat[i, 2] = r0 * q2 - r1 * q3 + r2 * q0 + r3 * q1
        rquat[i, 3] = r0 * q3 + r1 * q2 - r2 * q1 + r3 * q0


def warp_poses(move, w, pos, quat):
    """The poses (B, 3), (B, 4) at which a moved model evaluates its regression: with
    ``b = exp(-d^2 / (2 radius^2))``, ``d`` the distance in ``z`` to the new goal, the
    position moved by ``-b delta`` and the orientation turned by ``Exp(-b rotvec)`` (world
    frame): at the new goal exactly into the regression's frame, far from it not at all."""
    rpos = np.empty_like(pos)
    rquat = np.empty_like(quat)
    _warp(pos, quat, move.packed, float(w), rpos, rquat)
    return rpos, rquat


def evaluate(geo, lyap, tree, wide, scalars, pos, quat, prior=None, reg=None):
    """Linear velocity (B, 3) and world angular velocity (B, 3) at contiguous float64 poses.

    ``prior``: the prior flow ``f0`` at the poses (or, with ``reg``, at the regression's poses),
    ``[v, w xdot]`` (B, 6), or None (none). ``reg``: None, or for a moved model the
    regression's poses and frame ``(rpos, rquat, Geometry)`` (see :func:`_run`).
    """
    b = pos.shape[0]
    lin = np.empty((b, 3))
    ang = np.empty((b, 3))
    if prior is None:
        prior = np.zeros((b, 6))
    fn = _parallel if b >= _PARALLEL_MIN_BATCH else _serial
    rpos, rquat, rgeo = (pos, quat, geo) if reg is None else reg
    fn(
        pos,
        quat,
        rpos,
        rquat,
        rgeo,
        reg is not None,
        prior,
        geo,
        lyap,
        tree,
        wide,
        scalars,
        lin,
        ang,
    )
    return lin, ang


def lyapunov(geo, lyap, scalars, pos, quat) -> np.ndarray:
    """``V`` (B,) at contiguous float64 poses."""
    out = np.empty(pos.shape[0])
    _lyapunov(pos, quat, geo, lyap, scalars.spread_pos, scalars.spread_quat, out)
    return out
