"""Compiled evaluation of :class:`policies.CLFSE3DS` (numba): the chart, the kernel regression,
the Lyapunov correction, the one-step check and the twist, for one state or a batch.

The math is that of :mod:`policies.clf_se3ds` (see its docstring; the velocity corrections
are in :mod:`policies._clf_projection`);
``tests/test_policy_clf.py`` checks the kernel against independent numpy computations. The
kernel regression (:func:`_regress`) finds the nearest sample and the samples that get a weight
with a KD-tree over the samples (:mod:`policies._kdtree`), exactly as a scan over all of them
would; the weights' ``exp`` is :func:`policies._exp.exp_neg_inplace`, over the samples that get
one, in a loop the compiler vectorises. A batch runs in parallel in chunks of states, each
allocating its scratch once.

The kernel tuple (built by :func:`policies._clf_file.from_state`; flat, as numba's parallel
loops need): ``p* (3,), q* (4,)``, the tangent basis at ``q*`` (4, 3), ``R(q*)`` (3, 3),
``params`` (24,), ``P0, P, mu`` of the position WSAQF, the same of the orientation WSAQF, then
the eight arrays of the samples' KD-tree (:func:`policies._kdtree.build`, from index 11). The
wide prior's tuple (:mod:`policies._clf_wide`, passed on its own so that a model without it
runs the kernel compiled without it): the eight arrays of its KD-tree and the samples'
spacings in the order of the samples' tree.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from policies import _kdtree
from policies._clf_projection import clip_speed, project, project2, project_joint, required_rate
from policies._clf_wide import MIN_FADE, PARAMS_INDEX, TRUNCATE, wide_arrays

__all__ = ["evaluate", "lyapunov"]

_PARALLEL_MIN_BATCH = 1024
#: States per task of the parallel loop (each task allocates its scratch once).
_CHUNK = 256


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


@numba.njit(cache=True)
def _scratch(k):  # pragma: no cover - compiled
    """Scratch of :func:`_run`: 18 vectors and the search's stacks and leaf list."""
    n_leaves = k[14].shape[0] // 2 + 1  # the tree's lo
    work = (
        np.empty(_kdtree.STACK_SIZE, np.int64),
        np.empty(_kdtree.STACK_SIZE),
        np.empty(n_leaves, np.int64),
        np.empty(k[11].shape[0]),  # the tree's points
    )
    return np.empty((18, 6)), work


@numba.njit(cache=True, error_model="numpy")
def _run(i0, i1, pos, quat, k, wide, plin, pgam, pa, lin, ang):  # pragma: no cover - compiled
    """The twists of states ``i0:i1``. The kernel tuple's arrays and the scratch's rows are
    unpacked once, before the loop over the states: indexing a tuple or slicing an array inside
    it would take (atomic) references every state. No division here has a zero divisor for a
    valid model (each is guarded or by a positive quantity), so numpy's error model (no check
    per division) changes nothing but the speed. ``wide``: the wide prior's tuple, or None
    (then compiled without it: the branch on ``wide is None`` is resolved at compile time)."""
    p_att, q_att, basis, r_att, prm = k[0], k[1], k[2], k[3], k[4]
    p0p, pp, mup, p0q, pq, muq = k[5], k[6], k[7], k[8], k[9], k[10]
    z, zd, lo, hi, start, end, cols = k[11], k[12], k[14], k[15], k[16], k[17], k[18]
    vec, work = _scratch(k)
    stack, stack_d2, leaves, d2_rows = work
    kidx = np.empty(z.shape[0], np.int64)
    karg = np.empty(z.shape[0])
    if wide is None:  # never read (h_wide = 0): the narrow tree's arrays stand in
        wz, wv, wlo, whi, wstart, wend, wcols = z, zd, lo, hi, start, end, cols
        spacing, wleaves, wd2_rows, wkidx, wkarg = karg, leaves, d2_rows, kidx, karg
    else:
        wz, wv, wlo, whi, wstart, wend, wcols = (
            wide[0], wide[1], wide[3], wide[4], wide[5], wide[6], wide[7]
        )  # fmt: skip
        spacing = wide[8]
        wleaves = np.empty(wlo.shape[0] // 2 + 1, np.int64)
        wd2_rows = np.empty(wz.shape[0])
        wkidx = np.empty(wz.shape[0], np.int64)
        wkarg = np.empty(wz.shape[0])
    x, zq, f, m, fp, fq, yb, g = vec[0], vec[1], vec[2], vec[3], vec[4], vec[5], vec[6], vec[7]
    up, uq, om, xs, ps, xb, cand = vec[8], vec[9], vec[10], vec[11], vec[12], vec[13], vec[14]
    prior, gp, f_wide = vec[15], vec[16], vec[17]
    w, h, kappa, r0, vmax_p, vmax_q, c_near, c_far, far_h, band, dt = (
        prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6], prm[7], prm[8], prm[9], prm[10]
    )  # fmt: skip
    n_halvings = int(prm[11])
    sp, sq, fade_h, flat_h, c_up = prm[12], prm[13], prm[14], prm[15], prm[16]
    kappa_far, r_far = prm[17], prm[18]
    joint = prm[19] > 0.0
    iw = PARAMS_INDEX
    h_wide, power, radius_s, width_s = prm[iw], prm[iw + 1], prm[iw + 2], prm[iw + 3]
    for i in range(np.uint64(i0), np.uint64(i1)):  # unsigned: no wrapping of negative indices
        q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        _chart(q0, q1, q2, q3, q_att, basis, x)
        for j in range(3):
            zq[j] = pos[i, j] - p_att[j]
            zq[3 + j] = w * x[j]
        # kernel regression with a pull toward the local data
        wsum, dmin, cnt = _regress_arrays(
            zq, z, zd, lo, hi, start, end, cols, h, stack, stack_d2, leaves, d2_rows, kidx, karg,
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
        r2 = 0.0
        for j in range(6):
            r2 += zq[j] * zq[j]
        b = math.exp(-0.5 * r2 / (r0 * r0))
        # the prior's flow (v, w sum_k gamma_k A_k x) plus the regressed residual, which fades
        # away from the samples
        for j in range(3):
            prior[j] = plin[i, j]
            acc = 0.0
            for kk in range(pgam.shape[1]):
                g_k = pgam[i, kk]
                acc += g_k * (pa[kk, j, 0] * x[0] + pa[kk, j, 1] * x[1] + pa[kk, j, 2] * x[2])
            prior[3 + j] = w * acc
        if h_wide > 0.0:  # the wide regression of the prior's residual (into the prior)
            wide_arrays(
                zq, wz, wv, wlo, whi, wstart, wend, wcols, h_wide, power, stack, stack_d2,
                wleaves, wd2_rows, wkidx, wkarg, f_wide,
            )  # fmt: skip
            for j in range(6):
                prior[j] += f_wide[j]
        a = 1.0
        if fade > 0.0:
            over = max(0.0, math.sqrt(dmin) - flat)
            a = math.exp(-0.5 * over * over / (fade * fade))
        # far from the samples, a pull back toward them
        pf = 0.0
        if r_far > 0.0:
            # kappa_far (1 - e) with e in [0, 1] is kappa_far itself when that is (+-)0
            pf = kappa_far
            if kappa_far != 0.0:
                u2 = dmin / (r_far * r_far)
                pf = kappa_far * (1.0 - math.exp(-0.5 * u2 * u2))
        for j in range(6):
            res = f[j] / wsum + kappa * (m[j] / wsum - zq[j])
            back = pf * (m[j] / wsum - zq[j])
            fj = (1.0 - b) * (prior[j] + a * res + back) - b * kappa * zq[j]
            if j < 3:
                fp[j] = fj
            else:
                fq[j - 3] = fj / w
        clip_speed(fp, vmax_p)
        clip_speed(fq, vmax_q)
        near = math.exp(-0.5 * dmin / (far_h * far_h))
        c = near * c_near + (1.0 - near) * c_far
        # the Lyapunov correction: jointly on the total V inside the orientation band, block by
        # block in it (and everywhere for the blockwise correction)
        for j in range(3):
            yb[j] = zq[j] / sp
        vp = _wsaqf(yb, p0p, pp, mup, gp)
        for j in range(3):
            gp[j] /= sp
        for j in range(3):
            yb[j] = x[j] / sq
        vq = _wsaqf(yb, p0q, pq, muq, g)
        for j in range(3):
            g[j] /= sq
        nx = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
        if joint and nx <= band:
            project_joint(fp, fq, gp, g, sp, sq, vp + vq, c, c_up, up, uq)
        else:
            project(fp, gp, required_rate(fp, gp, vp, c, c_up) * vp, up)
            cq = required_rate(fq, g, vq, c, c_up)
            if nx > band:
                project2(fq, g, -cq * vq, x, -0.5 * c * nx * nx, uq, cand)
            else:
                project(fq, g, cq * vq, uq)
        # one Euler step at dt must decrease V: halve the velocity until it does
        v0 = vp + vq
        scale = 1.0
        for _ in range(n_halvings + 1):
            for j in range(3):
                xs[j] = scale * uq[j]
            _omega(x, xs, r_att, om)
            if v0 <= 0.0:
                break
            for j in range(3):
                ps[j] = pos[i, j] + dt * scale * up[j]
            th = dt * math.sqrt(om[0] * om[0] + om[1] * om[1] + om[2] * om[2])
            ch = math.cos(0.5 * th)
            sh = 0.5 * dt * (math.sin(0.5 * th) / (0.5 * th) if th > 1e-12 else 1.0)
            d0, d1, d2, d3 = ch, sh * om[0], sh * om[1], sh * om[2]
            n0 = d0 * q0 - d1 * q1 - d2 * q2 - d3 * q3
            n1 = d0 * q1 + d1 * q0 + d2 * q3 - d3 * q2
            n2 = d0 * q2 - d1 * q3 + d2 * q0 + d3 * q1
            n3 = d0 * q3 + d1 * q2 - d2 * q1 + d3 * q0
            nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
            v1 = _value(
                ps, n0 / nn, n1 / nn, n2 / nn, n3 / nn, p_att, q_att, basis, sp, sq, p0p, pp, mup,
                p0q, pq, muq, xb, yb, g,
            )  # fmt: skip
            if v1 <= v0 - 0.5 * scale * dt * c * v0:
                break
            scale *= 0.5
        for j in range(3):
            lin[i, j] = scale * up[j]
            ang[i, j] = om[j]


@numba.njit(cache=True)
def _serial(pos, quat, k, wide, plin, pgam, pa, lin, ang):  # pragma: no cover - compiled
    _run(0, pos.shape[0], pos, quat, k, wide, plin, pgam, pa, lin, ang)


@numba.njit(cache=True, parallel=True)
def _parallel(pos, quat, k, wide, plin, pgam, pa, lin, ang):  # pragma: no cover - compiled
    n = pos.shape[0]
    for c in numba.prange((n + _CHUNK - 1) // _CHUNK):
        _run(c * _CHUNK, min((c + 1) * _CHUNK, n), pos, quat, k, wide, plin, pgam, pa, lin, ang)


@numba.njit(cache=True)
def _lyapunov(pos, quat, k, out):  # pragma: no cover - compiled
    p_att, q_att, basis, prm = k[0], k[1], k[2], k[4]
    p0p, pp, mup, p0q, pq, muq = k[5], k[6], k[7], k[8], k[9], k[10]
    x = np.empty(3)
    y = np.empty(3)
    g = np.empty(3)
    for i in range(pos.shape[0]):
        out[i] = _value(
            pos[i], quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], p_att, q_att, basis,
            prm[12], prm[13], p0p, pp, mup, p0q, pq, muq, x, y, g,
        )  # fmt: skip


def evaluate(
    k: tuple,
    pos: np.ndarray,
    quat: np.ndarray,
    prior: tuple | None = None,
    wide: tuple | None = None,
):
    """Linear velocity (B, 3) and world angular velocity (B, 3) at contiguous float64 poses.

    ``prior``: the prior flow there, ``(v (B, 3), gamma (B, K), A_quat (K, 3, 3))`` (its linear
    velocity, its gates and its orientation systems in chart coordinates), or None (no prior).
    ``wide``: the wide prior's tuple (the eight arrays of its KD-tree and the samples' spacings
    in the order of the first tree), or None (no wide prior).
    """
    b = pos.shape[0]
    lin = np.empty((b, 3))
    ang = np.empty((b, 3))
    if prior is None:
        prior = (np.zeros((b, 3)), np.zeros((b, 1)), np.zeros((1, 3, 3)))
    fn = _parallel if b >= _PARALLEL_MIN_BATCH else _serial
    fn(pos, quat, k, wide, *prior, lin, ang)
    return lin, ang


def lyapunov(k: tuple, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """``V`` (B,) at contiguous float64 poses."""
    out = np.empty(pos.shape[0])
    _lyapunov(pos, quat, k, out)
    return out
