"""The velocity corrections of :mod:`policies._clf_kernels` (numba, inlined there): the speed
clip, the projection onto one half-space ``g . u <= -rho`` and onto two, the joint projection of
both blocks onto the total decrease of ``V``, and the required rate.

The math is that of :mod:`policies.clf_se3ds` (see its docstring).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["clip_speed", "project", "project2", "project_joint", "required_rate"]


@numba.njit(cache=True, inline="always")
def clip_speed(vec, vmax):  # pragma: no cover - compiled
    nv = math.sqrt(vec[0] * vec[0] + vec[1] * vec[1] + vec[2] * vec[2])
    if nv > vmax:
        for j in range(3):
            vec[j] *= vmax / nv


@numba.njit(cache=True, inline="always")
def project(f, g, rho, u):  # pragma: no cover - compiled
    gf = g[0] * f[0] + g[1] * f[1] + g[2] * f[2]
    gg = g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
    lam = (gf + rho) / gg if (gg > 0.0 and gf + rho > 0.0) else 0.0
    for j in range(3):
        u[j] = f[j] - lam * g[j]


@numba.njit(cache=True, inline="always")
def required_rate(f, g, v, c, c_up):  # pragma: no cover - compiled
    """``rho / W``: ``c`` where ``f`` already descends ``W`` at rate ``c``, rising continuously
    to ``c_up`` (when larger) as ``f`` turns uphill."""
    if c_up <= c or v <= 0.0:
        return c
    t = -(g[0] * f[0] + g[1] * f[1] + g[2] * f[2]) / (c * v)
    return c + (c_up - c) * min(1.0, max(0.0, 1.0 - t))


@numba.njit(cache=True, inline="always")
def project_joint(fp, fq, gp, gq, sp, sq, v, c, c_up, up, uq):  # pragma: no cover - compiled
    """Closest ``(up, uq)`` to ``(fp, fq)`` in the spread-scaled coordinates ``(e / sp, x / sq)``
    with ``gp . up + gq . uq <= -c_V v``: the total ``V = v`` falls at the required rate
    ``c_V`` (:func:`required_rate` of the whole velocity, ``c <= c_V <= max(c, c_up)``).

    ``gp``, ``gq``: the gradients of ``V`` in ``e`` and ``x``. The correction is
    ``-lam (sp^2 gp, sq^2 gq)`` (the gradient of ``V`` in the scaled coordinates, mapped back),
    ``lam >= 0`` the smallest that meets the bound."""
    gf = 0.0
    gmg = 0.0
    for j in range(3):
        gf += gp[j] * fp[j] + gq[j] * fq[j]
        gmg += sp * sp * gp[j] * gp[j] + sq * sq * gq[j] * gq[j]
    cv = c
    if c_up > c and v > 0.0:
        cv = c + (c_up - c) * min(1.0, max(0.0, 1.0 + gf / (c * v)))
    r = gf + cv * v
    lam = r / gmg if (gmg > 0.0 and r > 0.0) else 0.0
    for j in range(3):
        up[j] = fp[j] - lam * sp * sp * gp[j]
        uq[j] = fq[j] - lam * sq * sq * gq[j]


@numba.njit(cache=True, inline="always")
def _feasible(u, a1, b1, a2, b2):  # pragma: no cover - compiled
    t = 1e-12 * (abs(b1) + abs(b2) + 1e-300)
    return (
        a1[0] * u[0] + a1[1] * u[1] + a1[2] * u[2] <= b1 + t
        and a2[0] * u[0] + a2[1] * u[1] + a2[2] * u[2] <= b2 + t
    )


@numba.njit(cache=True)
def project2(f, a1, b1, a2, b2, u, cand):  # pragma: no cover - compiled
    """Closest point to ``f`` with ``a1 . u <= b1`` and ``a2 . u <= b2`` (3-D); ``cand`` is
    scratch (3,)."""
    best = np.inf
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
