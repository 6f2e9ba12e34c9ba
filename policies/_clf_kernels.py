"""Compiled evaluation of :class:`policies.CLFSE3DS` (numba): the chart, the kernel regression,
the Lyapunov correction, the one-step check and the twist, for one state or a batch.

The math is that of :mod:`policies.clf_se3ds` (see its docstring);
``tests/test_policy_clf.py`` checks the kernel against independent numpy computations.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["GRID_CELL", "build_grid", "evaluate", "lyapunov"]

_PARALLEL_MIN_BATCH = 1024
#: Kernel weights below exp(-TRUNCATE / 2) of the nearest sample's are dropped.
_TRUNCATE = 36.0
#: Side of the position grid's cells in bandwidths (> sqrt(TRUNCATE), see the search).
GRID_CELL = 9.0
#: Largest number of cells along one axis (coarser cells for very small bandwidths).
_MAX_CELLS_PER_AXIS = 64


def build_grid(samples: np.ndarray, bandwidth: float):
    """Position grid over the samples (M, 6): ``(lo (3,), dims (3,) int64, start (C + 1,)
    int64, order (M,) int64, cell (1,))``; the samples of cell ``c`` are
    ``order[start[c]:start[c + 1]]``."""
    pos = samples[:, :3]
    lo = pos.min(axis=0)
    span = float(np.max(pos.max(axis=0) - lo))
    cell = max(GRID_CELL * bandwidth, span / _MAX_CELLS_PER_AXIS, 1e-12)
    dims = (np.floor((pos.max(axis=0) - lo) / cell).astype(np.int64) + 1).astype(np.int64)
    c = np.minimum(np.floor((pos - lo) / cell).astype(np.int64), dims - 1)
    flat = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    order = np.argsort(flat, kind="stable").astype(np.int64)
    counts = np.bincount(flat, minlength=int(np.prod(dims)))
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return lo, dims, start, order, np.array([cell])


@numba.njit(cache=True, inline="always")
def _chart(q0, q1, q2, q3, q_att, basis, out):  # pragma: no cover - compiled
    c = q0 * q_att[0] + q1 * q_att[1] + q2 * q_att[2] + q3 * q_att[3]
    y = np.empty(3)
    for j in range(3):
        y[j] = basis[0, j] * q0 + basis[1, j] * q1 + basis[2, j] * q2 + basis[3, j] * q3
    flip = c < 0.0
    if c == 0.0:  # the tie rule of policies._chart._hemisphere
        for j in range(3):
            if y[j] != 0.0:
                flip = y[j] < 0.0
                break
    if flip:
        c = -c
        for j in range(3):
            y[j] = -y[j]
    ny = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
    s = math.atan2(ny, c) / ny if ny > 0.0 else 0.0
    for j in range(3):
        out[j] = s * y[j]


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
def _value(pos, q0, q1, q2, q3, k, x_buf, y_buf, g_buf):  # pragma: no cover - compiled
    p_att, sp, sq = k[0], k[6][12], k[6][13]
    for j in range(3):
        y_buf[j] = (pos[j] - p_att[j]) / sp
    v = _wsaqf(y_buf, k[7], k[8], k[9], g_buf)
    _chart(q0, q1, q2, q3, k[1], k[2], x_buf)
    for j in range(3):
        y_buf[j] = x_buf[j] / sq
    return v + _wsaqf(y_buf, k[10], k[11], k[12], g_buf)


@numba.njit(cache=True, inline="always")
def _clip(vec, vmax):  # pragma: no cover - compiled
    nv = math.sqrt(vec[0] * vec[0] + vec[1] * vec[1] + vec[2] * vec[2])
    if nv > vmax:
        for j in range(3):
            vec[j] *= vmax / nv


@numba.njit(cache=True, inline="always")
def _project(f, g, rho, u):  # pragma: no cover - compiled
    gf = g[0] * f[0] + g[1] * f[1] + g[2] * f[2]
    gg = g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
    lam = (gf + rho) / gg if (gg > 0.0 and gf + rho > 0.0) else 0.0
    for j in range(3):
        u[j] = f[j] - lam * g[j]


@numba.njit(cache=True, inline="always")
def _feasible(u, a1, b1, a2, b2):  # pragma: no cover - compiled
    t = 1e-12 * (abs(b1) + abs(b2) + 1e-300)
    return (
        a1[0] * u[0] + a1[1] * u[1] + a1[2] * u[2] <= b1 + t
        and a2[0] * u[0] + a2[1] * u[1] + a2[2] * u[2] <= b2 + t
    )


@numba.njit(cache=True)
def _project2(f, a1, b1, a2, b2, u):  # pragma: no cover - compiled
    """Closest point to ``f`` with ``a1 . u <= b1`` and ``a2 . u <= b2`` (3-D)."""
    best = np.inf
    cand = np.empty(3)
    for case in range(4):
        if case == 0:
            for j in range(3):
                cand[j] = f[j]
        elif case < 3:
            a, b = (a1, b1) if case == 1 else (a2, b2)
            aa = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
            r = a[0] * f[0] + a[1] * f[1] + a[2] * f[2] - b
            lam = r / aa if (aa > 0.0 and r > 0.0) else 0.0
            for j in range(3):
                cand[j] = f[j] - lam * a[j]
        else:
            g11 = a1[0] * a1[0] + a1[1] * a1[1] + a1[2] * a1[2]
            g22 = a2[0] * a2[0] + a2[1] * a2[1] + a2[2] * a2[2]
            g12 = a1[0] * a2[0] + a1[1] * a2[1] + a1[2] * a2[2]
            det = g11 * g22 - g12 * g12
            if det <= 1e-14 * g11 * g22:
                continue
            r1 = a1[0] * f[0] + a1[1] * f[1] + a1[2] * f[2] - b1
            r2 = a2[0] * f[0] + a2[1] * f[1] + a2[2] * f[2] - b2
            l1 = (g22 * r1 - g12 * r2) / det
            l2 = (g11 * r2 - g12 * r1) / det
            if l1 < 0.0 or l2 < 0.0:
                continue
            for j in range(3):
                cand[j] = f[j] - l1 * a1[j] - l2 * a2[j]
        if _feasible(cand, a1, b1, a2, b2):
            d = (cand[0] - f[0]) ** 2 + (cand[1] - f[1]) ** 2 + (cand[2] - f[2]) ** 2
            if d < best:
                best = d
                for j in range(3):
                    u[j] = cand[j]
    if best == np.inf:  # not reached: -k a2 is feasible for k large (see clf_se3ds)
        for j in range(3):
            u[j] = -a2[j]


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


@numba.njit(cache=True, inline="always", fastmath={"contract", "arcp", "nsz"})
def _state(i, pos, quat, k, lin, ang):  # pragma: no cover - compiled
    p_att, q_att, basis, r_att, z, zd, prm = k[0], k[1], k[2], k[3], k[4], k[5], k[6]
    w, h, kappa, r0, vmax_p, vmax_q, c_near, c_far, far_h, band, dt = (
        prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6], prm[7], prm[8], prm[9], prm[10]
    )  # fmt: skip
    n_halvings = int(prm[11])
    sp, sq = prm[12], prm[13]
    x = np.empty(3)
    q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    _chart(q0, q1, q2, q3, q_att, basis, x)
    zq = np.empty(6)
    for j in range(3):
        zq[j] = pos[i, j] - p_att[j]
        zq[3 + j] = w * x[j]
    # kernel regression with a pull toward the local data
    n = z.shape[0]
    dist2 = np.empty(n)
    idx = np.empty(n, np.int64)
    cut = _TRUNCATE * h * h
    # candidates from the 27 grid cells around the query: a sample outside them is more than one
    # cell away, so when the nearest candidate's d^2 <= cell^2 - cut, the nearest sample and
    # every sample that gets a weight are among them; otherwise every sample
    lo, dims, start, order, cell = k[13], k[14], k[15], k[16], k[17][0]
    cnt = 0
    dmin = np.inf
    ix = math.floor((zq[0] - lo[0]) / cell)
    iy = math.floor((zq[1] - lo[1]) / cell)
    iz = math.floor((zq[2] - lo[2]) / cell)
    if -1 <= ix <= dims[0] and -1 <= iy <= dims[1] and -1 <= iz <= dims[2]:
        for a in range(max(ix - 1, 0), min(ix + 2, dims[0])):
            for bb in range(max(iy - 1, 0), min(iy + 2, dims[1])):
                for cc in range(max(iz - 1, 0), min(iz + 2, dims[2])):
                    ci = (a * dims[1] + bb) * dims[2] + cc
                    for t in range(start[ci], start[ci + 1]):
                        s = order[t]
                        d2 = 0.0
                        for j in range(6):
                            u = z[s, j] - zq[j]
                            d2 += u * u
                        idx[cnt] = s
                        dist2[cnt] = d2
                        cnt += 1
                        if d2 < dmin:
                            dmin = d2
    if cnt == 0 or dmin > cell * cell - cut:
        cnt = n
        dmin = np.inf
        for s in range(n):
            d2 = 0.0
            for j in range(6):
                u = z[s, j] - zq[j]
                d2 += u * u
            idx[s] = s
            dist2[s] = d2
            if d2 < dmin:
                dmin = d2
    inv = 0.5 / (h * h)
    f = np.zeros(6)
    m = np.zeros(6)
    wsum = 0.0
    for t in range(cnt):
        s = idx[t]
        d2 = dist2[t]
        if d2 - dmin > cut:
            continue
        ws = math.exp(-(d2 - dmin) * inv)
        wsum += ws
        for j in range(6):
            f[j] += ws * zd[s, j]
            m[j] += ws * z[s, j]
    r2 = 0.0
    for j in range(6):
        r2 += zq[j] * zq[j]
    b = math.exp(-0.5 * r2 / (r0 * r0))
    fp = np.empty(3)
    fq = np.empty(3)
    for j in range(6):
        fj = (1.0 - b) * (f[j] / wsum + kappa * (m[j] / wsum - zq[j])) - b * kappa * zq[j]
        if j < 3:
            fp[j] = fj
        else:
            fq[j - 3] = fj / w
    _clip(fp, vmax_p)
    _clip(fq, vmax_q)
    near = math.exp(-0.5 * dmin / (far_h * far_h))
    c = near * c_near + (1.0 - near) * c_far
    # the Lyapunov correction, block by block
    yb = np.empty(3)
    g = np.empty(3)
    for j in range(3):
        yb[j] = zq[j] / sp
    vp = _wsaqf(yb, k[7], k[8], k[9], g)
    for j in range(3):
        g[j] /= sp
    up = np.empty(3)
    _project(fp, g, c * vp, up)
    for j in range(3):
        yb[j] = x[j] / sq
    vq = _wsaqf(yb, k[10], k[11], k[12], g)
    for j in range(3):
        g[j] /= sq
    uq = np.empty(3)
    nx = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    if nx > band:
        _project2(fq, g, -c * vq, x, -0.5 * c * nx * nx, uq)
    else:
        _project(fq, g, c * vq, uq)
    # one Euler step at dt must decrease V: halve the velocity until it does
    v0 = vp + vq
    om = np.empty(3)
    xs = np.empty(3)
    ps = np.empty(3)
    xb = np.empty(3)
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
        v1 = _value(ps, n0 / nn, n1 / nn, n2 / nn, n3 / nn, k, xb, yb, g)
        if v1 <= v0 - 0.5 * scale * dt * c * v0:
            break
        scale *= 0.5
    for j in range(3):
        lin[i, j] = scale * up[j]
        ang[i, j] = om[j]


@numba.njit(cache=True)
def _serial(pos, quat, k, lin, ang):  # pragma: no cover - compiled
    for i in range(pos.shape[0]):
        _state(i, pos, quat, k, lin, ang)


@numba.njit(cache=True, parallel=True)
def _parallel(pos, quat, k, lin, ang):  # pragma: no cover - compiled
    for i in numba.prange(pos.shape[0]):
        _state(i, pos, quat, k, lin, ang)


@numba.njit(cache=True)
def _lyapunov(pos, quat, k, out):  # pragma: no cover - compiled
    x = np.empty(3)
    y = np.empty(3)
    g = np.empty(3)
    for i in range(pos.shape[0]):
        out[i] = _value(pos[i], quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3], k, x, y, g)


def evaluate(k: tuple, pos: np.ndarray, quat: np.ndarray):
    """Linear velocity (B, 3) and world angular velocity (B, 3) at contiguous float64 poses."""
    b = pos.shape[0]
    lin = np.empty((b, 3))
    ang = np.empty((b, 3))
    (_parallel if b >= _PARALLEL_MIN_BATCH else _serial)(pos, quat, k, lin, ang)
    return lin, ang


def lyapunov(k: tuple, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """``V`` (B,) at contiguous float64 poses."""
    out = np.empty(pos.shape[0])
    _lyapunov(pos, quat, k, out)
    return out
