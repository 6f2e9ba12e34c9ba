"""Independent numpy computations of a moved gated LPV model (``with_attractor``), for the tests.

The warp ``phi`` is written from its definition in :mod:`policies._move` with other primitives
(the half angle from ``rotvec_from_quat``), and
the moved twist is the fitted twist at ``phi(s)`` (:func:`policy_reference.twist_reference`)
solved through a finite-difference Jacobian of ``phi`` (no gradient formula, no
Sherman-Morrison).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from policy_reference import twist_reference

from se3ds_gym import quat_conjugate, quat_from_rotvec, quat_multiply, rotvec_from_quat


def _beta(d, inner, outer):
    u = np.clip((d - inner) / (outer - inner), 0.0, 1.0)
    return 1.0 - 3.0 * u**2 + 2.0 * u**3


def weights(warp, pos, quat):
    """``b_p``, ``b_q`` (B,) from the definition: ``beta(|p - p'|)`` and
    ``beta(sin(angle / 2))`` with the angle from ``rotvec_from_quat``."""
    b_p = np.zeros(len(pos))
    b_q = np.zeros(len(pos))
    if warp.has_pos:
        b_p = _beta(np.linalg.norm(pos - warp.goal_pos, axis=1), warp.pos_inner, warp.pos_outer)
    if warp.has_quat:
        rel = quat_multiply(quat_conjugate(warp.goal_quat), quat)
        half = 0.5 * np.linalg.norm(rotvec_from_quat(rel), axis=1)
        b_q = _beta(np.sin(half), warp.quat_inner, warp.quat_outer)
    return b_p, b_q


def phi(warp, pos, quat):
    """The warped poses ``(p - b_p delta, Exp(-b_q rho) q)``."""
    b_p, b_q = weights(warp, pos, quat)
    return pos - b_p[:, None] * warp.delta, quat_multiply(
        quat_from_rotvec(-b_q[:, None] * warp.rotvec), quat
    )


def jacobian(warp, pos, quat, h=None):
    """``Dphi`` (B, 6, 6) by central differences in ``(p, world rotation)`` coordinates."""
    if h is None:
        h = 1e-6 * max(1.0, float(np.abs(pos).max()))
    out = np.empty((len(pos), 6, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        pa, qa = phi(warp, pos + e[:3], quat_multiply(quat_from_rotvec(e[3:]), quat))
        pb, qb = phi(warp, pos - e[:3], quat_multiply(quat_from_rotvec(-e[3:]), quat))
        out[:, :3, j] = (pa - pb) / (2 * h)
        out[:, 3:, j] = rotvec_from_quat(quat_multiply(qa, quat_conjugate(qb))) / (2 * h)
    return out


def fitted_field(moved):
    """The fitted model's field as the moved model evaluates it: its systems at the fitted goal
    and the moved model's floor constants (a stand-in for :func:`twist_reference`)."""
    p0, q0 = moved._learned_goal()
    return SimpleNamespace(
        mixture_=moved.mixture_,
        A_pos_=moved.A_pos_,
        A_quat_=moved.A_quat_,
        P_pos_=moved.P_pos_,
        P_quat_=moved.P_quat_,
        attractor_pos_=p0,
        attractor_quat_=q0,
        floor_=moved.floor_,
    )


def moved_twist(moved, pos, quat):
    """``Dphi^{-1} f(phi(s))``: linear (B, 3) and angular (B, 3) velocity."""
    warp = moved.warp_
    pz, qz = phi(warp, pos, quat)
    lin, ang = twist_reference(fitted_field(moved), pz, qz)
    sd = np.linalg.solve(jacobian(warp, pos, quat), np.concatenate([lin, ang], axis=1))
    lin_s, ang_s = sd[:, :3], sd[:, 3:]
    if not warp.has_pos:
        lin_s = np.zeros_like(lin_s)
    if not warp.has_quat:
        ang_s = np.zeros_like(ang_s)
    return lin_s, ang_s


def lyapunov(moved, pos, quat):
    """``W = V o phi`` per block: ``(W_p, W_q)`` (B,) each (zeros for a block the model does
    not have)."""
    p0, q0 = moved._learned_goal()
    pz, qz = (pos, quat) if moved.warp_ is None else phi(moved.warp_, pos, quat)
    e = pz - p0
    w_p = np.einsum("bi,ij,bj->b", e, moved.P_pos_, e) if moved._HAS_POS else np.zeros(len(pos))
    w_q = np.zeros(len(pos))
    if moved._HAS_QUAT:
        rel = quat_multiply(quat_conjugate(q0), qz)
        x = 0.5 * rotvec_from_quat(rel)
        w_q = np.einsum("bi,ij,bj->b", x, moved.P_quat_, x)
    return w_p, w_q


def _floor_rate(floor, j, v):
    k, v_s = floor[j], floor[j + 1]
    if not k > 0 or not v > 0:
        return 0.0
    return 0.5 * (k * np.sqrt(v) if v >= v_s else k * v / np.sqrt(v_s)) / v


def _chart(q_att, q):
    rel = quat_multiply(quat_conjugate(q_att), q)
    return 0.5 * rotvec_from_quat(rel)


def checked_twist(moved, pos, quat, *, margin=1e-9):
    """The moved twist after the one-step check (:mod:`policies._move`, "Euler steps"), from its
    description: the pullback (:func:`moved_twist`), kept when one Euler step of ``h`` lowers
    each block's ``W`` by at least half the fitted step's fall of ``V`` at the warped pose,
    otherwise the first of the blends toward the pulled-back contraction (weights 1/2, 3/4,
    7/8, 15/16, 1) that does, then the contraction at halved speeds.

    Returns ``(lin, ang, which)``: ``which`` (B, 2) per block is -1 for the pullback kept, ``j``
    for candidate ``j`` (0-4 the blends, 5 and up the halvings), and -2 where a decision is
    within ``margin`` (relative) of its threshold (rounding may then decide either way).
    """
    warp = moved.warp_
    h, r = warp.step, warp.rate
    p0, q0 = moved._learned_goal()
    lin, ang = moved_twist(moved, pos, quat)
    pz, qz = phi(warp, pos, quat)
    lz, az = twist_reference(fitted_field(moved), pz, qz)
    jac = jacobian(warp, pos, quat)
    which = np.full((len(pos), 2), -1)
    blends = [0.5, 0.75, 0.875, 0.9375, 1.0]

    def w_p(x):
        return lyapunov(moved, x[None], quat[:1])[0][0]

    def w_q(q):
        return lyapunov(moved, pos[:1], q[None])[1][0]

    b_p, b_q = weights(warp, pos, quat)
    for i in range(len(pos)):
        if warp.has_pos:
            p1 = pos[i] + h * lin[i]
            if b_p[i] > 0 or weights(warp, p1[None], quat[i : i + 1])[0][0] > 0:
                e = pz[i] - p0
                v0 = e @ moved.P_pos_ @ e
                e1 = e + h * lz[i]
                fall = v0 - e1 @ moved.P_pos_ @ e1
                bound = v0 - 0.5 * max(fall, 0.0)

                def ok(u, bound=bound, v0=v0, i=i):
                    w1 = w_p(pos[i] + h * u)
                    return w1 <= bound and w1 < v0, min(abs(w1 - bound), abs(w1 - v0))

                good, gap = ok(lin[i])
                if gap <= margin * v0:
                    which[i, 0] = -2
                elif v0 > 0 and not good:
                    kap = max(
                        np.linalg.norm(lz[i]) / np.linalg.norm(e),
                        r,
                        _floor_rate(moved.floor_, 0, v0),
                    )
                    c = np.linalg.solve(jac[i, :3, :3], -kap * e)
                    cands = [(1 - w) * lin[i] + w * c for w in blends]
                    cands += [0.5 ** (j + 1) * c for j in range(60)]
                    for j, u in enumerate(cands):
                        good, gap = ok(u) if j < 5 else (w_p(pos[i] + h * u) < v0, 1.0)
                        if gap <= margin * v0:
                            which[i, 0] = -2
                            break
                        if good:
                            lin[i], which[i, 0] = u, j
                            break
        if warp.has_quat:
            q1 = quat_multiply(quat_from_rotvec(h * ang[i]), quat[i])
            if b_q[i] > 0 or weights(warp, pos[i : i + 1], q1[None])[1][0] > 0:
                x = _chart(q0, qz[i])
                v0 = x @ moved.P_quat_ @ x
                x1 = _chart(q0, quat_multiply(quat_from_rotvec(h * az[i]), qz[i]))
                fall = v0 - x1 @ moved.P_quat_ @ x1
                bound = v0 - 0.5 * max(fall, 0.0)

                def ok(u, bound=bound, v0=v0, i=i):
                    w1 = w_q(quat_multiply(quat_from_rotvec(h * u), quat[i]))
                    return w1 <= bound and w1 < v0, min(abs(w1 - bound), abs(w1 - v0))

                good, gap = ok(ang[i])
                if gap <= margin * v0:
                    which[i, 1] = -2
                elif v0 > 0 and not good:
                    xn = max(np.linalg.norm(x), 1e-300)
                    kap = max(0.5 * np.linalg.norm(az[i]) / xn, r, _floor_rate(moved.floor_, 2, v0))
                    from se3ds_gym.quaternion import matrix_from_quat

                    c = np.linalg.solve(jac[i, 3:, 3:], -2 * kap * matrix_from_quat(q0) @ x)
                    cands = [(1 - w) * ang[i] + w * c for w in blends]
                    cands += [0.5 ** (j + 1) * c for j in range(60)]
                    for j, u in enumerate(cands):
                        if j < 5:
                            good, gap = ok(u)
                        else:
                            good = w_q(quat_multiply(quat_from_rotvec(h * u), quat[i])) < v0
                            gap = 1.0
                        if gap <= margin * v0:
                            which[i, 1] = -2
                            break
                        if good:
                            ang[i], which[i, 1] = u, j
                            break
    return lin, ang, which
