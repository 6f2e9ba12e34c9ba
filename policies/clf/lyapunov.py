"""Weighted sums of asymmetric quadratic functions (WSAQF), the Lyapunov candidates of
:class:`policies.CLFSE3DS` (Khansari-Zadeh & Billard, "Learning control Lyapunov function to
ensure stability of dynamical system-based robot reaching motions", 2014), and
:class:`WSAQF`, the estimator's choice of them (``CLFSE3DS(lyapunov=WSAQF(n_terms=3))``).

In ``d`` dimensions, with ``L`` asymmetric terms::

    W(y)  = y^T P0 y + sum_l beta_l(y) a_l(y)^2,    a_l(y) = y^T P_l (y - mu_l),
    beta_l(y) = 1 if a_l(y) >= 0 else 0

with ``P0`` symmetric positive definite and every ``P_l`` symmetric positive semidefinite.

Properties (used by the stability proof of :mod:`policies.clf.estimator`):

- ``W(0) = 0`` and ``W(y) >= lambda_min(P0) |y|^2``: positive definite, radially unbounded.
- ``W`` is continuously differentiable: ``beta_l a_l^2`` has the derivative ``2 beta_l a_l
  grad a_l``, which vanishes where ``a_l`` changes sign.
- ``W`` increases strictly along every ray from the origin: ``grad a_l = P_l (2 y - mu_l)``, so
  ``y . grad a_l = a_l + y^T P_l y`` and ``y . grad W = 2 y^T P0 y + sum_l 2 beta_l a_l (a_l +
  y^T P_l y) >= 2 y^T P0 y > 0`` for ``y != 0``. In particular ``grad W`` vanishes only at the
  origin (no spurious critical points).
- ``W`` is convex: ``a_l`` is a convex quadratic (``P_l`` is PSD), ``max(0, a_l)`` is convex and
  nonnegative, and its square is convex (``s -> s^2`` is convex and increasing on ``s >= 0``).
  Its largest value over a box is therefore taken at a corner (:func:`max_over_box`).
- Contraction toward the origin shrinks ``W`` at least quadratically: ``W(t y) <= t^2 W(y)`` for
  ``0 <= t <= 1``. The quadratic term scales by ``t^2`` exactly; with ``A = y^T P_l y >= 0``,
  ``a_l(t y) = t (t A - y^T P_l mu_l) <= t (A - y^T P_l mu_l) = t a_l(y)``, so an active term
  (``a_l(y) >= 0``) gives ``0 <= max(0, a_l(t y)) <= t a_l(y)`` and an inactive one stays
  inactive. Hence also ``y . grad W(y) >= 2 W(y)`` (the derivative at ``t = 1``).

Fitting (:func:`fit_wsaqf`) minimises the criterion of the paper over the demonstrated
states ``y_i`` and velocities ``v_i``: the mean of ``psi_i^2`` where ``psi_i = cos(grad W(y_i),
v_i) > 0`` (the demonstration climbs ``W``) and of ``-w psi_i^2`` otherwise (``w = 1e-4``, a
slight reward for descending), by L-BFGS with the analytic gradient. The parametrisation keeps
the properties above for every parameter value: ``P_l = L_l L_l^T`` and ``P0 = d S / tr S`` with
``S = L_0 L_0^T + (tr(L_0 L_0^T) / MAX_CONDITION + eps) I``, so that the condition number of
``P0`` stays below ``MAX_CONDITION + 1``. The criterion depends only on the direction of
``grad W``, not on its scale, so unbounded asymmetric terms can drift to huge norms and far
centres (a ``W`` that spans many orders of magnitude over the demonstrations, whose steep walls
then throttle the corrected velocity): the fit keeps every entry of ``L_l`` within
``+-FACTOR_BOUND`` and every centre ``mu_l`` within the bounding box of the samples (``y`` is
normalised by the block's spread, so both bounds are in spread units).
"""

from __future__ import annotations

import itertools
import numbers
from typing import NamedTuple

import numpy as np
from scipy.optimize import Bounds, minimize
from sklearn.base import BaseEstimator

__all__ = [
    "MAX_CONDITION",
    "WSAQF",
    "WSAQFParams",
    "bound_over_ball",
    "fit_wsaqf",
    "max_over_box",
    "wsaqf_value_grad",
]

#: Bound on the condition number of ``P0`` (minus one), kept by the parametrisation.
MAX_CONDITION = 100.0
#: Largest absolute entry of an asymmetric term's factor ``L_l`` (box constraint of the fit).
FACTOR_BOUND = 2.0
_EPS = 1e-3
_DESCENT_REWARD = 1e-4


def wsaqf_value_grad(y, p0, p, mu):
    """``W`` (B,) and its gradient (B, d) at points ``y`` (B, d).

    ``p0`` (d, d), ``p`` (L, d, d) symmetric, ``mu`` (L, d).
    """
    v = np.einsum("bi,ij,bj->b", y, p0, y)
    g = 2.0 * y @ p0
    for pl, ml in zip(p, mu, strict=True):
        a = np.einsum("bi,ij,bj->b", y, pl, y - ml)
        act = np.where(a >= 0.0, a, 0.0)
        v = v + act * act
        g = g + (2.0 * act)[:, None] * ((2.0 * y - ml) @ pl)
    return v, g


def _unpack(theta, d, n_terms):
    tri = np.tril_indices(d)
    nt = len(tri[0])
    l0 = np.zeros((d, d))
    l0[tri] = theta[:nt]
    m = l0 @ l0.T
    s = m + (np.trace(m) / MAX_CONDITION + _EPS) * np.eye(d)
    tr_s = np.trace(s)
    p0 = d * s / tr_s
    ls, ps, mus = [], [], []
    i = nt
    for _ in range(n_terms):
        ll = np.zeros((d, d))
        ll[tri] = theta[i : i + nt]
        i += nt
        ls.append(ll)
        ps.append(ll @ ll.T)
        mus.append(theta[i : i + d].copy())
        i += d
    return l0, s, tr_s, p0, ls, ps, mus


def _objective(theta, y, u, n_terms):
    n, d = y.shape
    tri = np.tril_indices(d)
    l0, s, tr_s, p0, ls, ps, mus = _unpack(theta, d, n_terms)
    g = 2.0 * y @ p0
    cache = []
    for pl, ml in zip(ps, mus, strict=True):
        a = np.einsum("bi,ij,bj->b", y, pl, y - ml)
        act = (a >= 0.0).astype(float)
        m = 2.0 * y - ml
        pm = m @ pl
        g = g + (2.0 * act * a)[:, None] * pm
        cache.append((a, act, m, pm))
    gn = np.linalg.norm(g, axis=1) + 1e-12
    gu = np.sum(g * u, axis=1)
    psi = gu / gn
    value = float(np.where(psi > 0.0, psi**2, -_DESCENT_REWARD * psi**2).mean())
    dphi = np.where(psi > 0.0, 2.0 * psi, -2.0 * _DESCENT_REWARD * psi) / n
    r = dphi[:, None] * (u / gn[:, None] - (gu / gn**3)[:, None] * g)
    g0 = 2.0 * r.T @ y
    h = d / tr_s * (g0 - np.sum(g0 * s) / tr_s * np.eye(d))
    h = h + np.trace(h) / MAX_CONDITION * np.eye(d)
    grads = [((h + h.T) @ l0)[tri]]
    for pl, ml, ll, (a, act, m, pm) in zip(ps, mus, ls, cache, strict=True):
        c = 2.0 * act * np.sum(r * pm, axis=1)
        ba = (2.0 * act * a)[:, None]
        gl = (c[:, None] * y).T @ (y - ml) + (ba * r).T @ m
        grads.append(((gl + gl.T) @ ll)[tri])
        grads.append(-(c[:, None] * y + ba * r).sum(axis=0) @ pl)
    return value, np.concatenate(grads)


def _initial_theta(y, n_terms, rng):
    d = y.shape[1]
    tri = np.tril_indices(d)
    parts = [np.eye(d)[tri]]
    for _ in range(n_terms):
        parts.append(0.3 * np.eye(d)[tri])
        parts.append(0.5 * y[rng.integers(len(y))])
    return np.concatenate(parts)


def fit_wsaqf(y, velocity, *, n_terms: int, max_iter: int, random_state=None):
    """Fit a WSAQF to states ``y`` (N, d) and their velocities (N, d).

    Samples whose speed is below 1e-3 of the largest are ignored (they carry no direction).

    Returns
    -------
    p0 : ndarray, shape (d, d)
    p : ndarray, shape (n_terms, d, d)
    mu : ndarray, shape (n_terms, d)
    objective : float
        The final criterion (0: no sample climbs ``W``).
    """
    speed = np.linalg.norm(velocity, axis=1)
    keep = speed > 1e-3 * max(float(speed.max()), 1e-300)
    y_k = y[keep]
    u = velocity[keep] / speed[keep, None]
    d = y.shape[1]
    if len(y_k) == 0:
        return np.eye(d), np.zeros((n_terms, d, d)), np.zeros((n_terms, d)), 0.0
    theta0 = _initial_theta(y_k, n_terms, np.random.default_rng(random_state))
    nt = d * (d + 1) // 2
    lo = [-np.inf] * nt
    hi = [np.inf] * nt
    for _ in range(n_terms):
        lo += [-FACTOR_BOUND] * nt + list(y_k.min(axis=0))
        hi += [FACTOR_BOUND] * nt + list(y_k.max(axis=0))
    lo, hi = np.array(lo), np.array(hi)
    res = minimize(
        _objective,
        np.clip(theta0, lo, hi),
        args=(y_k, u, n_terms),
        jac=True,
        method="L-BFGS-B",
        bounds=Bounds(lo, hi),
        options={"maxiter": int(max_iter)},
    )
    _, _, _, p0, _, ps, mus = _unpack(res.x, d, n_terms)
    p = np.asarray(ps).reshape(n_terms, d, d)
    mu = np.asarray(mus).reshape(n_terms, d)
    return p0, 0.5 * (p + np.swapaxes(p, 1, 2)), mu, float(res.fun)


class WSAQFParams(NamedTuple):
    """One fitted WSAQF: ``p0`` (d, d) symmetric positive definite, ``p`` (L, d, d) symmetric
    positive semidefinite, ``mu`` (L, d)."""

    p0: np.ndarray
    p: np.ndarray
    mu: np.ndarray


def max_over_box(params: WSAQFParams, lo, hi) -> float:
    """The largest ``W`` over the box ``[lo, hi]`` (d,): ``W`` is convex, so it is the largest
    value at the box's ``2^d`` corners."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    corners = np.array(
        [np.where(np.array(c) > 0, hi, lo) for c in itertools.product((0, 1), repeat=len(lo))]
    )
    v, _ = wsaqf_value_grad(corners, *params)
    return float(v.max())


def bound_over_ball(params: WSAQFParams, radius: float) -> float:
    """An upper bound of ``W`` over the ball ``|y| <= radius``:
    ``lambda_max(P0) r^2 + sum_l (|P_l|_2 (r^2 + |mu_l| r))^2`` (``|a_l(y)| <= |P_l|_2 |y|
    (|y| + |mu_l|)``)."""
    r = float(radius)
    out = float(np.linalg.eigvalsh(params.p0).max()) * r * r
    for pl, ml in zip(params.p, params.mu, strict=True):
        out += (float(np.linalg.norm(pl, 2)) * (r * r + float(np.linalg.norm(ml)) * r)) ** 2
    return out


def _check_count(name, value, *, minimum):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name}: expected an int >= {minimum}, got {value!r}")
    return int(value)


class WSAQF(BaseEstimator):
    """The Lyapunov function of each block of :class:`policies.CLFSE3DS`: a WSAQF (module
    docstring) fitted to the block's demonstrated states and velocities.

    Parameters
    ----------
    n_terms : int
        Asymmetric terms ``L`` (0: a quadratic ``y^T P0 y``).
    max_iter : int
        L-BFGS iterations of each fit.
    """

    def __init__(self, n_terms=3, max_iter=200):
        self.n_terms = n_terms
        self.max_iter = max_iter

    def check_params(self) -> dict:
        """The validated parameters; ValueError names an invalid one."""
        return {
            "n_terms": _check_count("lyapunov.n_terms", self.n_terms, minimum=0),
            "max_iter": _check_count("lyapunov.max_iter", self.max_iter, minimum=1),
        }

    def fit_block(self, y, velocity, *, random_state=None) -> tuple[WSAQFParams, float]:
        """Fit to states ``y`` (N, 3) and velocities (N, 3) (spread units); returns the
        parameters and the final criterion (:func:`fit_wsaqf`)."""
        h = self.check_params()
        p0, p, mu, obj = fit_wsaqf(
            y, velocity, n_terms=h["n_terms"], max_iter=h["max_iter"], random_state=random_state
        )
        return WSAQFParams(p0, p, mu), obj
