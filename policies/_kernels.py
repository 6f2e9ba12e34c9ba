"""Compiled evaluation of the gated LPV systems (numba): gamma, the position velocity, the
chart velocity and the world angular velocity, for one state or a batch.

One kernel serves the three models: ``has_pos`` / ``has_quat`` say which blocks the mixture and
the systems have; a model moved to a new goal evaluates the learned field at the warped pose and
pushes it forward (:func:`_moved_state`, the math of :mod:`policies._move`). The math is that of
:mod:`policies._mixture` (mirrored posterior) and :mod:`policies._chart` (chart and left
Jacobian); ``tests/test_policy_kernels.py`` and ``tests/test_policy_move.py`` check the kernel
against independent numpy computations.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from se3ds_gym.validation import QUAT_NORM_TOL, check_pose_batch

__all__ = ["checked_poses", "evaluate", "fast_states"]

_PARALLEL_MIN_BATCH = 2048
#: States per kernel call of :func:`evaluate` (its scratch is ``2 K`` doubles per state).
CHUNK_STATES = 1 << 16


@numba.njit(cache=True, inline="always")
def _floor(y0, y1, y2, u0, u1, u2, p, k, v_s):  # pragma: no cover - compiled
    """The minimal correction of :mod:`policies._horizon`: ``u`` plus a component along ``-P y``
    so that ``d(y^T P y)/dt = 2 y^T P u <= -phi(V)``."""
    g0 = p[0, 0] * y0 + p[0, 1] * y1 + p[0, 2] * y2
    g1 = p[1, 0] * y0 + p[1, 1] * y1 + p[1, 2] * y2
    g2 = p[2, 0] * y0 + p[2, 1] * y1 + p[2, 2] * y2
    v = g0 * y0 + g1 * y1 + g2 * y2
    gg = g0 * g0 + g1 * g1 + g2 * g2
    if not gg > 0.0:
        return u0, u1, u2
    phi = k * math.sqrt(v) if v >= v_s else k * v / math.sqrt(v_s)
    viol = g0 * u0 + g1 * u1 + g2 * u2 + 0.5 * phi
    if viol > 0.0:
        a = viol / gg
        return u0 - a * g0, u1 - a * g1, u2 - a * g2
    return u0, u1, u2


@numba.njit(cache=True, inline="always", fastmath={"contract", "arcp", "nsz"})
def _state(
    i,
    pos,
    quat,
    has_pos,
    has_quat,
    means_pos,
    frames,
    precision,
    log_norm,
    a_pos,
    p_att,
    a_quat,
    q_att,
    basis_att,
    r_att,
    p_pos,
    p_quat,
    floor,
    lin,
    ang,
    gam,
    want_gamma,
    want_chart,
    logs,
):  # pragma: no cover - compiled
    k_n = log_norm.shape[0]
    off = 3 if has_pos else 0
    q0 = 0.0
    q1 = 0.0
    q2 = 0.0
    q3 = 0.0
    if has_quat:
        q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        dot = q0 * q_att[0] + q1 * q_att[1] + q2 * q_att[2] + q3 * q_att[3]
        if dot == 0.0:  # equator: the tie rule of policies._chart._hemisphere
            for j in range(3):
                key = (
                    basis_att[0, j] * q0
                    + basis_att[1, j] * q1
                    + basis_att[2, j] * q2
                    + basis_att[3, j] * q3
                )
                if key != 0.0:
                    dot = key
                    break
        if dot < 0.0:
            q0, q1, q2, q3 = -q0, -q1, -q2, -q3
    n_logs = 2 * k_n if has_quat else k_n
    best = -np.inf
    for k in range(k_n):
        lam = precision[k]
        # Mahalanobis form of z = [dp, alpha y]: a + 2 alpha b + alpha^2 c
        qa = 0.0
        if has_pos:
            d0 = pos[i, 0] - means_pos[k, 0]
            d1 = pos[i, 1] - means_pos[k, 1]
            d2 = pos[i, 2] - means_pos[k, 2]
            qa = (
                lam[0, 0] * d0 * d0
                + lam[1, 1] * d1 * d1
                + lam[2, 2] * d2 * d2
                + 2.0 * (lam[0, 1] * d0 * d1 + lam[0, 2] * d0 * d2 + lam[1, 2] * d1 * d2)
            )
        if has_quat:
            f = frames[k]
            c = f[0, 0] * q0 + f[0, 1] * q1 + f[0, 2] * q2 + f[0, 3] * q3
            y0 = f[1, 0] * q0 + f[1, 1] * q1 + f[1, 2] * q2 + f[1, 3] * q3
            y1 = f[2, 0] * q0 + f[2, 1] * q1 + f[2, 2] * q2 + f[2, 3] * q3
            y2 = f[3, 0] * q0 + f[3, 1] * q1 + f[3, 2] * q2 + f[3, 3] * q3
            s = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
            o = off
            qc = (
                lam[o, o] * y0 * y0
                + lam[o + 1, o + 1] * y1 * y1
                + lam[o + 2, o + 2] * y2 * y2
                + 2.0
                * (lam[o, o + 1] * y0 * y1 + lam[o, o + 2] * y0 * y2 + lam[o + 1, o + 2] * y1 * y2)
            )
            qb = 0.0
            if has_pos:
                qb = (
                    d0 * (lam[0, 3] * y0 + lam[0, 4] * y1 + lam[0, 5] * y2)
                    + d1 * (lam[1, 3] * y0 + lam[1, 4] * y1 + lam[1, 5] * y2)
                    + d2 * (lam[2, 3] * y0 + lam[2, 4] * y1 + lam[2, 5] * y2)
                )
            if s > 1e-12:
                ang_d = math.atan2(s, c)
                al = ang_d / s
                am = -(math.pi - ang_d) / s
                m = qa + 2.0 * al * qb + al * al * qc
                mm = qa + 2.0 * am * qb + am * am * qc
            else:
                # q at +-mu: zero tangent vector at the near copy; the far copy is at distance pi
                # (direction undefined; the first basis direction is used, as in s3_log)
                far = math.pi * math.pi * lam[o, o]
                if c > 0.0:
                    m = qa
                    mm = qa + far
                else:
                    m = qa + far
                    mm = qa
            v = log_norm[k] - 0.5 * m
            vm = log_norm[k] - 0.5 * mm
            logs[i, k] = v
            logs[i, k_n + k] = vm
            best = max(best, v, vm)
        else:
            v = log_norm[k] - 0.5 * qa
            logs[i, k] = v
            best = max(best, v)
    if not best > -np.inf:  # every density underflowed (a state absurdly far away): equal gates
        best = 0.0
        for k in range(n_logs):
            logs[i, k] = 0.0
    tot = 0.0
    for k in range(n_logs):
        u = logs[i, k] - best
        # exp(-46) < 1e-20: such terms cannot change a double sum that holds exp(0) = 1
        e = math.exp(u) if u > -46.0 else 0.0
        logs[i, k] = e
        tot += e
    if has_quat:
        for k in range(k_n):
            logs[i, k] = (logs[i, k] + logs[i, k_n + k]) / tot
    else:
        for k in range(k_n):
            logs[i, k] /= tot
    if want_gamma:
        for k in range(k_n):
            gam[i, k] = logs[i, k]
    if has_pos:
        e0 = pos[i, 0] - p_att[0]
        e1 = pos[i, 1] - p_att[1]
        e2 = pos[i, 2] - p_att[2]
        for r in range(3):
            acc = 0.0
            for k in range(k_n):
                ak = a_pos[k]
                acc += logs[i, k] * (ak[r, 0] * e0 + ak[r, 1] * e1 + ak[r, 2] * e2)
            lin[i, r] = acc
        if floor[0] > 0.0:
            lin[i, 0], lin[i, 1], lin[i, 2] = _floor(
                e0, e1, e2, lin[i, 0], lin[i, 1], lin[i, 2], p_pos, floor[0], floor[1]
            )
    else:
        lin[i, 0], lin[i, 1], lin[i, 2] = 0.0, 0.0, 0.0
    if has_quat:
        # chart coordinates of q (already on q_att's hemisphere)
        c = q_att[0] * q0 + q_att[1] * q1 + q_att[2] * q2 + q_att[3] * q3
        ba = basis_att
        y0 = ba[0, 0] * q0 + ba[1, 0] * q1 + ba[2, 0] * q2 + ba[3, 0] * q3
        y1 = ba[0, 1] * q0 + ba[1, 1] * q1 + ba[2, 1] * q2 + ba[3, 1] * q3
        y2 = ba[0, 2] * q0 + ba[1, 2] * q1 + ba[2, 2] * q2 + ba[3, 2] * q3
        s = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        ratio = math.atan2(s, c) / s if s > 1e-12 else 1.0 / max(c, 1e-300)
        x0, x1, x2 = ratio * y0, ratio * y1, ratio * y2
        xd0 = 0.0
        xd1 = 0.0
        xd2 = 0.0
        for k in range(k_n):
            ak = a_quat[k]
            g = logs[i, k]
            xd0 += g * (ak[0, 0] * x0 + ak[0, 1] * x1 + ak[0, 2] * x2)
            xd1 += g * (ak[1, 0] * x0 + ak[1, 1] * x1 + ak[1, 2] * x2)
            xd2 += g * (ak[2, 0] * x0 + ak[2, 1] * x1 + ak[2, 2] * x2)
        if floor[2] > 0.0:
            xd0, xd1, xd2 = _floor(x0, x1, x2, xd0, xd1, xd2, p_quat, floor[2], floor[3])
        if want_chart:  # the chart velocity itself (policies.SE3LPVDS.predict_tangent)
            ang[i, 0], ang[i, 1], ang[i, 2] = xd0, xd1, xd2
            return
        # w = J_l(r) v with r = 2x, v = 2 xdot
        r0, r1, r2 = 2.0 * x0, 2.0 * x1, 2.0 * x2
        v0, v1, v2 = 2.0 * xd0, 2.0 * xd1, 2.0 * xd2
        th2 = r0 * r0 + r1 * r1 + r2 * r2
        th = math.sqrt(th2)
        if th < 1e-4:
            c1 = 0.5 - th2 / 24.0
            c2 = 1.0 / 6.0 - th2 / 120.0
        else:
            c1 = (1.0 - math.cos(th)) / th2
            c2 = (th - math.sin(th)) / (th2 * th)
        k0 = r1 * v2 - r2 * v1
        k1 = r2 * v0 - r0 * v2
        k2 = r0 * v1 - r1 * v0
        kk0 = r1 * k2 - r2 * k1
        kk1 = r2 * k0 - r0 * k2
        kk2 = r0 * k1 - r1 * k0
        w0 = v0 + c1 * k0 + c2 * kk0
        w1 = v1 + c1 * k1 + c2 * kk1
        w2 = v2 + c1 * k2 + c2 * kk2
        for r in range(3):
            ang[i, r] = r_att[r, 0] * w0 + r_att[r, 1] * w1 + r_att[r, 2] * w2
    else:
        ang[i, 0], ang[i, 1], ang[i, 2] = 0.0, 0.0, 0.0


#: Blends of a moved model's twist toward the pulled-back contraction tried before the
#: contraction itself (weights 1 - 2^-j of the contraction, j = 1 .. MOVE_BLENDS), and the
#: halvings of the contraction's speed after it (:mod:`policies._move`, "Euler steps").
MOVE_BLENDS = 4
MOVE_HALVINGS = 60
#: The share of the fitted step's decrease of ``V`` a moved model's step must give ``W``.
MOVE_STEP_SHARE = 0.5


@numba.njit(cache=True, inline="always")
def _beta(d, r0, r1):  # pragma: no cover - compiled
    """``beta(d)`` of :mod:`policies._move` and ``beta'(d) / d``."""
    if d >= r1:
        return 0.0, 0.0
    if d <= r0:
        return 1.0, 0.0
    u = (d - r0) / (r1 - r0)
    return 1.0 - u * u * (3.0 - 2.0 * u), -6.0 * u * (1.0 - u) / ((r1 - r0) * d)


@numba.njit(cache=True, inline="always")
def _quad(p, x0, x1, x2):  # pragma: no cover - compiled
    return (
        p[0, 0] * x0 * x0
        + p[1, 1] * x1 * x1
        + p[2, 2] * x2 * x2
        + 2.0 * (p[0, 1] * x0 * x1 + p[0, 2] * x0 * x2 + p[1, 2] * x1 * x2)
    )


@numba.njit(cache=True, inline="always")
def _rotate(r0, r1, r2, q0, q1, q2, q3):  # pragma: no cover - compiled
    """``Exp(r) q`` (``r`` a world-frame rotation vector)."""
    a = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    if a > 0.0:
        s = math.sin(0.5 * a) / a
        c = math.cos(0.5 * a)
    else:
        s = 0.5
        c = 1.0
    a0, a1, a2, a3 = c, s * r0, s * r1, s * r2
    return (
        a0 * q0 - a1 * q1 - a2 * q2 - a3 * q3,
        a0 * q1 + a1 * q0 + a2 * q3 - a3 * q2,
        a0 * q2 - a1 * q3 + a2 * q0 + a3 * q1,
        a0 * q3 + a1 * q2 - a2 * q1 + a3 * q0,
    )


@numba.njit(cache=True, inline="always")
def _chart_at(q_att, basis_att, q0, q1, q2, q3):  # pragma: no cover - compiled
    """``chart_{q*}(q)`` (sign-invariant; the tie rule at the equator does not change ``V``)."""
    c = q_att[0] * q0 + q_att[1] * q1 + q_att[2] * q2 + q_att[3] * q3
    ba = basis_att
    y0 = ba[0, 0] * q0 + ba[1, 0] * q1 + ba[2, 0] * q2 + ba[3, 0] * q3
    y1 = ba[0, 1] * q0 + ba[1, 1] * q1 + ba[2, 1] * q2 + ba[3, 1] * q3
    y2 = ba[0, 2] * q0 + ba[1, 2] * q1 + ba[2, 2] * q2 + ba[3, 2] * q3
    if c < 0.0:
        c, y0, y1, y2 = -c, -y0, -y1, -y2
    s = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    ratio = math.atan2(s, c) / s if s > 1e-12 else 1.0 / max(c, 1e-300)
    return ratio * y0, ratio * y1, ratio * y2


@numba.njit(cache=True, inline="always")
def _w_pos(mv, p_att, p_pos, x0, x1, x2):  # pragma: no cover - compiled
    """``W_p`` at the position ``x``."""
    e0, e1, e2 = x0 - mv[0], x1 - mv[1], x2 - mv[2]
    b, _ = _beta(math.sqrt(e0 * e0 + e1 * e1 + e2 * e2), mv[35], mv[36])
    return _quad(
        p_pos, x0 - b * mv[28] - p_att[0], x1 - b * mv[29] - p_att[1], x2 - b * mv[30] - p_att[2]
    )


@numba.njit(cache=True, inline="always")
def _w_quat(mv, q_att, basis_att, p_quat, q0, q1, q2, q3):  # pragma: no cover - compiled
    """``W_q`` at the orientation ``q``."""
    c = q0 * mv[3] + q1 * mv[4] + q2 * mv[5] + q3 * mv[6]
    b, _ = _beta(math.sqrt(max(1.0 - c * c, 0.0)), mv[37], mv[38])
    z0, z1, z2, z3 = _rotate(-b * mv[31], -b * mv[32], -b * mv[33], q0, q1, q2, q3)
    x0, x1, x2 = _chart_at(q_att, basis_att, z0, z1, z2, z3)
    return _quad(p_quat, x0, x1, x2)


@numba.njit(cache=True, inline="always")
def _floor_rate(floor, j, v):  # pragma: no cover - compiled
    """``psi(V) / (2 V)`` of the block's floor (:mod:`policies._horizon`; 0 without one)."""
    k, v_s = floor[j], floor[j + 1]
    if not k > 0.0 or not v > 0.0:
        return 0.0
    phi = k * math.sqrt(v) if v >= v_s else k * v / math.sqrt(v_s)
    return 0.5 * phi / v


@numba.njit(cache=True, inline="always")
def _moved_state(
    i,
    pos,
    quat,
    pos_w,
    quat_w,
    mv,
    has_pos,
    has_quat,
    means_pos,
    frames,
    precision,
    log_norm,
    a_pos,
    p_att,
    a_quat,
    q_att,
    basis_att,
    r_att,
    p_pos,
    p_quat,
    floor,
    lin,
    ang,
    gam,
    want_gamma,
    want_chart,
    logs,
):  # pragma: no cover - compiled
    """A moved model's state ``i`` (:mod:`policies._move`): the learned field at the warped pose
    ``phi(s)`` (written to ``pos_w[i]``, ``quat_w[i]``), pushed forward by ``Dphi^{-1}``, then
    each block's one-step check ("Euler steps" of :mod:`policies._move`).

    ``mv`` is :meth:`policies._move.Warp.pack`: ``p'`` [0:3], ``q'`` [3:7], ``B(q')`` [7:19]
    (row major 4 x 3), ``R(q')`` [19:28], ``delta`` [28:31], ``rho`` [31:34], ``|rho|`` [34],
    ``r0_p``, ``r1_p`` [35:37], ``r0_q``, ``r1_q`` [37:39], the step ``h`` [39] and the margin
    rate ``r`` [40]."""
    e0 = pos[i, 0] - mv[0]
    e1 = pos[i, 1] - mv[1]
    e2 = pos[i, 2] - mv[2]
    q0, q1, q2, q3 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    c = q0 * mv[3] + q1 * mv[4] + q2 * mv[5] + q3 * mv[6]
    b_p, k_p = _beta(math.sqrt(e0 * e0 + e1 * e1 + e2 * e2), mv[35], mv[36])
    b_q, k_q = _beta(math.sqrt(max(1.0 - c * c, 0.0)), mv[37], mv[38])
    if not has_pos:
        b_p, k_p = 0.0, 0.0
    if not has_quat:
        b_q, k_q = 0.0, 0.0
    dx, dy, dz = mv[28], mv[29], mv[30]
    rx, ry, rz = mv[31], mv[32], mv[33]
    rn = mv[34]
    h = mv[39]
    pos_w[i, 0] = pos[i, 0] - b_p * dx
    pos_w[i, 1] = pos[i, 1] - b_p * dy
    pos_w[i, 2] = pos[i, 2] - b_p * dz
    # Exp(-b_q rho) q: half angle b_q |rho| / 2 about -rho
    sh = 0.0
    ch = 1.0
    nx = 0.0
    ny = 0.0
    nz = 0.0
    if rn > 0.0 and b_q > 0.0:
        sh = math.sin(0.5 * b_q * rn)
        ch = math.cos(0.5 * b_q * rn)
        nx, ny, nz = rx / rn, ry / rn, rz / rn
    a0, a1, a2, a3 = ch, -sh * nx, -sh * ny, -sh * nz
    quat_w[i, 0] = a0 * q0 - a1 * q1 - a2 * q2 - a3 * q3
    quat_w[i, 1] = a0 * q1 + a1 * q0 + a2 * q3 - a3 * q2
    quat_w[i, 2] = a0 * q2 - a1 * q3 + a2 * q0 + a3 * q1
    quat_w[i, 3] = a0 * q3 + a1 * q2 - a2 * q1 + a3 * q0
    _state(
        i, pos_w, quat_w, has_pos, has_quat, means_pos, frames, precision, log_norm, a_pos,
        p_att, a_quat, q_att, basis_att, r_att, p_pos, p_quat, floor, lin, ang, gam,
        want_gamma, want_chart, logs,
    )  # fmt: skip
    if has_pos:
        # pushforward: v = v_z + delta (g_p . v_z) / (1 - g_p . delta), g_p = k_p e
        vzx, vzy, vzz = lin[i, 0], lin[i, 1], lin[i, 2]
        den = 1.0 - k_p * (e0 * dx + e1 * dy + e2 * dz)
        lam = k_p * (e0 * vzx + e1 * vzy + e2 * vzz) / den
        vx, vy, vz = vzx + lam * dx, vzy + lam * dy, vzz + lam * dz
        # one step: W_p must fall by at least MOVE_STEP_SHARE of the fitted step's fall
        p0, p1, p2 = pos[i, 0], pos[i, 1], pos[i, 2]
        if b_p > 0.0 or _beta(
            math.sqrt((p0 + h * vx - mv[0]) ** 2 + (p1 + h * vy - mv[1]) ** 2
                      + (p2 + h * vz - mv[2]) ** 2), mv[35], mv[36])[0] > 0.0:  # fmt: skip
            f0 = pos_w[i, 0] - p_att[0]
            f1 = pos_w[i, 1] - p_att[1]
            f2 = pos_w[i, 2] - p_att[2]
            v0 = _quad(p_pos, f0, f1, f2)
            fall = v0 - _quad(p_pos, f0 + h * vzx, f1 + h * vzy, f2 + h * vzz)
            bound = v0 - MOVE_STEP_SHARE * max(fall, 0.0)
            w1 = _w_pos(mv, p_att, p_pos, p0 + h * vx, p1 + h * vy, p2 + h * vz)
            if v0 > 0.0 and not (w1 <= bound and w1 < v0):
                # the pulled-back contraction -kappa (p_z - p*), kappa at least the learned
                # speed's, the margin's and the floor's rate
                nrm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
                kap = max(
                    math.sqrt(vzx * vzx + vzy * vzy + vzz * vzz) / nrm,
                    mv[40],
                    _floor_rate(floor, 0, v0),
                )
                cx, cy, cz = -kap * f0, -kap * f1, -kap * f2
                lam = k_p * (e0 * cx + e1 * cy + e2 * cz) / den
                cx, cy, cz = cx + lam * dx, cy + lam * dy, cz + lam * dz
                done = False
                w = 0.5
                for _ in range(MOVE_BLENDS + 1):
                    ux = (1.0 - w) * vx + w * cx
                    uy = (1.0 - w) * vy + w * cy
                    uz = (1.0 - w) * vz + w * cz
                    w1 = _w_pos(mv, p_att, p_pos, p0 + h * ux, p1 + h * uy, p2 + h * uz)
                    if w1 <= bound and w1 < v0:
                        done = True
                        break
                    w = 1.0 if w >= 1.0 - 0.5**MOVE_BLENDS else 1.0 - 0.5 * (1.0 - w)
                s = 0.5
                for _ in range(MOVE_HALVINGS):
                    if done:
                        break
                    ux, uy, uz = s * cx, s * cy, s * cz
                    w1 = _w_pos(mv, p_att, p_pos, p0 + h * ux, p1 + h * uy, p2 + h * uz)
                    done = w1 < v0
                    s *= 0.5
                if not done:
                    ux, uy, uz = 0.0, 0.0, 0.0
                vx, vy, vz = ux, uy, uz
        lin[i, 0], lin[i, 1], lin[i, 2] = vx, vy, vz
    if has_quat:
        wzx, wzy, wzz = ang[i, 0], ang[i, 1], ang[i, 2]
        # w_r = R_b^T omega_z: omega_z turned by +b_q rho (Rodrigues)
        cs = 1.0 - 2.0 * sh * sh
        sn = 2.0 * sh * ch
        nd = (nx * wzx + ny * wzy + nz * wzz) * (1.0 - cs)
        ox = wzx * cs + (ny * wzz - nz * wzy) * sn + nx * nd
        oy = wzy * cs + (nz * wzx - nx * wzz) * sn + ny * nd
        oz = wzz * cs + (nx * wzy - ny * wzx) * sn + nz * nd
        # omega = w_r + rho (g_q . w_r) / (1 - g_q . rho), g_q = k_q c R(q') y / 2
        y0 = q0 * mv[7] + q1 * mv[10] + q2 * mv[13] + q3 * mv[16]
        y1 = q0 * mv[8] + q1 * mv[11] + q2 * mv[14] + q3 * mv[17]
        y2 = q0 * mv[9] + q1 * mv[12] + q2 * mv[15] + q3 * mv[18]
        f = 0.5 * k_q * c
        gx = f * (mv[19] * y0 + mv[20] * y1 + mv[21] * y2)
        gy = f * (mv[22] * y0 + mv[23] * y1 + mv[24] * y2)
        gz = f * (mv[25] * y0 + mv[26] * y1 + mv[27] * y2)
        den = 1.0 - (gx * rx + gy * ry + gz * rz)
        lam = (gx * ox + gy * oy + gz * oz) / den
        ox, oy, oz = ox + lam * rx, oy + lam * ry, oz + lam * rz
        # one step: W_q must fall by at least MOVE_STEP_SHARE of the fitted step's fall. A
        # step turns by |h omega|, and sin of the half angle to q' is 1/2-Lipschitz in the
        # angle: from d_q - |h omega| / 2 beyond r1_q the next orientation is outside the
        # support too (no check; the slack covers rounding)
        n0, n1, n2, n3 = q0, q1, q2, q3
        near = b_q > 0.0
        if (
            near
            or math.sqrt(max(1.0 - c * c, 0.0)) - 0.5 * h * math.sqrt(ox * ox + oy * oy + oz * oz)
            < mv[38] * (1.0 + 1e-9) + 1e-12
        ):
            n0, n1, n2, n3 = _rotate(h * ox, h * oy, h * oz, q0, q1, q2, q3)
            c1 = n0 * mv[3] + n1 * mv[4] + n2 * mv[5] + n3 * mv[6]
            near = near or _beta(math.sqrt(max(1.0 - c1 * c1, 0.0)), mv[37], mv[38])[0] > 0.0
        if near:
            z0, z1, z2, z3 = quat_w[i, 0], quat_w[i, 1], quat_w[i, 2], quat_w[i, 3]
            x0, x1, x2 = _chart_at(q_att, basis_att, z0, z1, z2, z3)
            v0 = _quad(p_quat, x0, x1, x2)
            m0, m1, m2, m3 = _rotate(h * wzx, h * wzy, h * wzz, z0, z1, z2, z3)
            m0, m1, m2 = _chart_at(q_att, basis_att, m0, m1, m2, m3)
            fall = v0 - _quad(p_quat, m0, m1, m2)
            bound = v0 - MOVE_STEP_SHARE * max(fall, 0.0)
            w1 = _w_quat(mv, q_att, basis_att, p_quat, n0, n1, n2, n3)
            if v0 > 0.0 and not (w1 <= bound and w1 < v0):
                # the pulled-back contraction xdot = -kappa x: omega_c = -2 kappa R(q*) x
                xn = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
                wn = math.sqrt(wzx * wzx + wzy * wzy + wzz * wzz)
                kap = max(0.5 * wn / max(xn, 1e-300), mv[40], _floor_rate(floor, 2, v0))
                t0 = -2.0 * kap * (r_att[0, 0] * x0 + r_att[0, 1] * x1 + r_att[0, 2] * x2)
                t1 = -2.0 * kap * (r_att[1, 0] * x0 + r_att[1, 1] * x1 + r_att[1, 2] * x2)
                t2 = -2.0 * kap * (r_att[2, 0] * x0 + r_att[2, 1] * x1 + r_att[2, 2] * x2)
                nd = (nx * t0 + ny * t1 + nz * t2) * (1.0 - cs)
                cx = t0 * cs + (ny * t2 - nz * t1) * sn + nx * nd
                cy = t1 * cs + (nz * t0 - nx * t2) * sn + ny * nd
                cz = t2 * cs + (nx * t1 - ny * t0) * sn + nz * nd
                lam = (gx * cx + gy * cy + gz * cz) / den
                cx, cy, cz = cx + lam * rx, cy + lam * ry, cz + lam * rz
                done = False
                w = 0.5
                for _ in range(MOVE_BLENDS + 1):
                    ux = (1.0 - w) * ox + w * cx
                    uy = (1.0 - w) * oy + w * cy
                    uz = (1.0 - w) * oz + w * cz
                    n0, n1, n2, n3 = _rotate(h * ux, h * uy, h * uz, q0, q1, q2, q3)
                    w1 = _w_quat(mv, q_att, basis_att, p_quat, n0, n1, n2, n3)
                    if w1 <= bound and w1 < v0:
                        done = True
                        break
                    w = 1.0 if w >= 1.0 - 0.5**MOVE_BLENDS else 1.0 - 0.5 * (1.0 - w)
                s = 0.5
                for _ in range(MOVE_HALVINGS):
                    if done:
                        break
                    ux, uy, uz = s * cx, s * cy, s * cz
                    n0, n1, n2, n3 = _rotate(h * ux, h * uy, h * uz, q0, q1, q2, q3)
                    done = _w_quat(mv, q_att, basis_att, p_quat, n0, n1, n2, n3) < v0
                    s *= 0.5
                if not done:
                    ux, uy, uz = 0.0, 0.0, 0.0
                ox, oy, oz = ux, uy, uz
        ang[i, 0], ang[i, 1], ang[i, 2] = ox, oy, oz


@numba.njit(cache=True)
def _serial(
    pos,
    quat,
    has_pos,
    has_quat,
    means_pos,
    frames,
    precision,
    log_norm,
    a_pos,
    p_att,
    a_quat,
    q_att,
    basis_att,
    r_att,
    p_pos,
    p_quat,
    floor,
    lin,
    ang,
    gam,
    want_gamma,
    want_chart,
    logs,
    moved,
    mv,
    pos_w,
    quat_w,
):  # pragma: no cover - compiled
    for i in range(pos.shape[0]):
        if moved:
            _moved_state(
                i,
                pos,
                quat,
                pos_w,
                quat_w,
                mv,
                has_pos,
                has_quat,
                means_pos,
                frames,
                precision,
                log_norm,
                a_pos,
                p_att,
                a_quat,
                q_att,
                basis_att,
                r_att,
                p_pos,
                p_quat,
                floor,
                lin,
                ang,
                gam,
                want_gamma,
                want_chart,
                logs,
            )
        else:
            _state(
                i,
                pos,
                quat,
                has_pos,
                has_quat,
                means_pos,
                frames,
                precision,
                log_norm,
                a_pos,
                p_att,
                a_quat,
                q_att,
                basis_att,
                r_att,
                p_pos,
                p_quat,
                floor,
                lin,
                ang,
                gam,
                want_gamma,
                want_chart,
                logs,
            )


@numba.njit(cache=True, parallel=True)
def _parallel(
    pos,
    quat,
    has_pos,
    has_quat,
    means_pos,
    frames,
    precision,
    log_norm,
    a_pos,
    p_att,
    a_quat,
    q_att,
    basis_att,
    r_att,
    p_pos,
    p_quat,
    floor,
    lin,
    ang,
    gam,
    want_gamma,
    want_chart,
    logs,
    moved,
    mv,
    pos_w,
    quat_w,
):  # pragma: no cover - compiled
    for i in numba.prange(pos.shape[0]):
        if moved:
            _moved_state(
                i,
                pos,
                quat,
                pos_w,
                quat_w,
                mv,
                has_pos,
                has_quat,
                means_pos,
                frames,
                precision,
                log_norm,
                a_pos,
                p_att,
                a_quat,
                q_att,
                basis_att,
                r_att,
                p_pos,
                p_quat,
                floor,
                lin,
                ang,
                gam,
                want_gamma,
                want_chart,
                logs,
            )
        else:
            _state(
                i,
                pos,
                quat,
                has_pos,
                has_quat,
                means_pos,
                frames,
                precision,
                log_norm,
                a_pos,
                p_att,
                a_quat,
                q_att,
                basis_att,
                r_att,
                p_pos,
                p_quat,
                floor,
                lin,
                ang,
                gam,
                want_gamma,
                want_chart,
                logs,
            )


@numba.njit(cache=True)
def _validate(pos, quat, tol):  # pragma: no cover - compiled
    qn = np.empty_like(quat)
    for i in range(pos.shape[0]):
        for j in range(3):
            if not math.isfinite(pos[i, j]):
                return False, qn
        n2 = 0.0
        for j in range(4):
            if not math.isfinite(quat[i, j]):
                return False, qn
            n2 += quat[i, j] * quat[i, j]
        n = math.sqrt(n2)
        if abs(n - 1.0) > tol:
            return False, qn
        for j in range(4):
            qn[i, j] = quat[i, j] / n
    return True, qn


def fast_states(pos, quat, tol: float):
    """Fast path of :func:`se3ds_gym.validation.check_pose_batch` for float64 ndarrays.

    Returns ``(pos (B, 3), quat (B, 4) normalised, single)`` when the inputs are float64 arrays of
    shapes ((3,), (4,)) or ((B, 3), (B, 4)), finite, with quaternion norms within ``tol`` of one,
    and None otherwise (the caller then runs ``check_pose_batch``, which raises the documented
    error). The checks are the same; only the cost differs (numpy calls on tiny arrays cost
    several microseconds each).
    """
    if type(pos) is not np.ndarray or type(quat) is not np.ndarray:
        return None
    if pos.dtype != np.float64 or quat.dtype != np.float64:
        return None
    if pos.shape == (3,) and quat.shape == (4,):
        p2, q2, single = pos.reshape(1, 3), quat.reshape(1, 4), True
    elif pos.ndim == 2 and pos.shape[1] == 3 and quat.shape == (pos.shape[0], 4):
        p2, q2, single = pos, quat, False
    else:
        return None
    p2 = np.ascontiguousarray(p2)
    ok, qn = _validate(p2, np.ascontiguousarray(q2), tol)
    if not ok:
        return None
    return p2, qn, single


def evaluate(
    arrays: dict,
    pos: np.ndarray,
    quat: np.ndarray,
    *,
    want_gamma: bool = False,
    want_chart: bool = False,
):
    """Twist (and optionally gamma) of a fitted model at a batch of states; with ``want_chart``
    the second output is the orientation's chart velocity ``xdot`` (1/s, :mod:`policies._chart`)
    instead of the angular velocity (not for a moved model: ValueError). A moved model's gamma
    is the learned gates' at the warped poses (:mod:`policies._move`).

    The batch is evaluated in chunks of :data:`CHUNK_STATES` states, so that the kernel's
    scratch (``2 K`` doubles per state) does not grow with the batch; every state is computed
    by the same compiled loop as in one call on the whole batch (the serial one below
    ``_PARALLEL_MIN_BATCH`` states, the parallel one above), so the results are identical.

    Parameters
    ----------
    arrays : dict
        The model's kernel arrays (``has_pos``, ``has_quat``, mixture arrays from
        :meth:`policies._mixture.Mixture.kernel_arrays`, ``a_pos`` (K, 3, 3), ``p_att`` (3,),
        ``a_quat`` (K, 3, 3), ``q_att`` (4,), ``basis_att`` (4, 3), ``r_att`` (3, 3), ``p_pos``,
        ``p_quat`` (3, 3), ``floor`` (4,): the constants of :mod:`policies._horizon`, zeros
        for no floor, ``moved`` (bool) and ``move`` (:data:`policies._move.MOVE_SIZE`,): the
        warp of a model moved to a new goal (:meth:`policies._move.Warp.pack`; the systems'
        ``p_att`` and ``q_att`` are then the learned goal's), zeros otherwise).
    pos : ndarray, shape (B, 3), float64, C-contiguous
    quat : ndarray, shape (B, 4), unit wxyz, float64, C-contiguous

    Returns
    -------
    lin_vel : ndarray, shape (B, 3)
    ang_vel : ndarray, shape (B, 3)
    gamma : ndarray, shape (B, K) or None
    """
    b = pos.shape[0]
    k = arrays["log_norm"].shape[0]
    lin = np.empty((b, 3))
    ang = np.empty((b, 3))
    gam = np.empty((b, k) if want_gamma else (1, k))
    fn = _parallel if b >= _PARALLEL_MIN_BATCH else _serial
    moved = bool(arrays["moved"])
    if moved and want_chart:
        raise ValueError("evaluate: a moved model's chart velocity is not computed here")
    rows = min(b, CHUNK_STATES) if moved else 1
    pos_w, quat_w = np.empty((rows, 3)), np.empty((rows, 4))
    if b <= CHUNK_STATES:  # one call (the arguments spelled out: the latency of one state)
        fn(
            pos, quat, arrays["has_pos"], arrays["has_quat"], arrays["means_pos"],
            arrays["frames"], arrays["precision"], arrays["log_norm"], arrays["a_pos"],
            arrays["p_att"], arrays["a_quat"], arrays["q_att"], arrays["basis_att"],
            arrays["r_att"], arrays["p_pos"], arrays["p_quat"], arrays["floor"], lin, ang, gam,
            want_gamma, bool(want_chart), np.empty((b, 2 * k)), moved, arrays["move"], pos_w,
            quat_w,
        )  # fmt: skip
        return lin, ang, (gam if want_gamma else None)
    model = (
        arrays["has_pos"], arrays["has_quat"], arrays["means_pos"], arrays["frames"],
        arrays["precision"], arrays["log_norm"], arrays["a_pos"], arrays["p_att"],
        arrays["a_quat"], arrays["q_att"], arrays["basis_att"], arrays["r_att"],
        arrays["p_pos"], arrays["p_quat"], arrays["floor"],
    )  # fmt: skip
    logs = np.empty((CHUNK_STATES, 2 * k))
    for s in range(0, b, CHUNK_STATES):
        e = min(s + CHUNK_STATES, b)
        g = gam[s:e] if want_gamma else gam
        w = e - s if moved else 1
        fn(
            pos[s:e], quat[s:e], *model, lin[s:e], ang[s:e], g, want_gamma, bool(want_chart),
            logs, moved, arrays["move"], pos_w[:w], quat_w[:w],
        )  # fmt: skip
    return lin, ang, (gam if want_gamma else None)


def checked_poses(pos, quat):
    """Validated pose batch ``(pos (B, 3), quat (B, 4), single)``, C-contiguous float64.

    The policies' boundary check of ``predict``: :func:`fast_states` when it applies, otherwise
    :func:`se3ds_gym.validation.check_pose_batch` (which raises the documented error).
    """
    fast = fast_states(pos, quat, QUAT_NORM_TOL)
    if fast is not None:
        return fast
    p, q, single = check_pose_batch(pos, quat)
    return np.ascontiguousarray(p), np.ascontiguousarray(q), single
