"""Riemannian geometry of the unit 3-sphere S^3 (unit quaternions as points of R^4).

These are the operations of the paper (Eq. 3-6), written to be finite everywhere:

- ``s3_distance(p, q) = arccos(p . q)``, evaluated as ``atan2(|q - (p.q) p|, p.q)``;
- ``s3_log(p, q)``: tangent vector at ``p`` of length ``s3_distance(p, q)`` pointing along the
  geodesic to ``q`` (zero when ``q == p``);
- ``s3_exp(p, v) = p cos|v| + v sin|v| / |v|``;
- ``s3_parallel_transport(p, q, v)``: transport of ``v`` in ``T_p S^3`` to ``T_q S^3`` along
  the geodesic, in the stable closed form
  ``v - (u . v) ((1 - cos d) u + sin d p)`` with ``u = log_p(q) / d``, equal to the paper's
  ``v - (log_p(q) . v) / d^2 (log_p(q) + log_q(p))``;
- ``s3_frechet_mean``: the iterative Karcher mean.

Points are treated as points of the sphere: ``q`` and ``-q`` are distinct here (they are at
distance pi). Choose the sign before calling when a rotation (rather than a point) is meant.
At exactly antipodal points the geodesic direction is not unique; ``s3_log`` then returns the
direction ``p * (0, 1, 0, 0)`` scaled by pi, so results stay finite and deterministic.

All arrays are float64 with shape ``(..., 4)`` (wxyz) and broadcast over leading dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from se3ds_gym.quaternion import quat_multiply
from se3ds_gym.validation import real_array

__all__ = [
    "FrechetMeanResult",
    "s3_distance",
    "s3_exp",
    "s3_frechet_mean",
    "s3_interpolate",
    "s3_log",
    "s3_parallel_transport",
    "s3_tangent_basis",
]

_BASIS_PURE = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _dot(a, b):
    return np.sum(a * b, axis=-1, keepdims=True)


def s3_distance(p, q):
    """Geodesic distance (...,) in [0, pi] between points of S^3 (``arccos(p . q)``)."""
    p = real_array(p, "p")
    q = real_array(q, "q")
    c = _dot(p, q)
    s = np.linalg.norm(q - c * p, axis=-1, keepdims=True)
    return np.arctan2(s, c)[..., 0]


def s3_tangent_basis(p):
    """Orthonormal basis of ``T_p S^3``: the columns ``p * i``, ``p * j``, ``p * k``.

    Parameters
    ----------
    p : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4, 3)
        ``B`` with ``B^T B = I`` and ``B^T p = 0``. Coordinates ``B^T log_p(q)`` equal half the
        body-frame rotation vector of ``conj(p) * q`` (for ``p . q >= 0``).
    """
    p = real_array(p, "p")
    cols = quat_multiply(p[..., None, :], _BASIS_PURE)  # (..., 3, 4)
    return np.swapaxes(cols, -1, -2)


def s3_log(p, q):
    """Logarithmic map ``log_p(q)`` (..., 4), a tangent vector at ``p``.

    ``|log_p(q)| = s3_distance(p, q)`` and ``log_p(q) . p = 0``. Exactly zero for ``q == p``;
    finite for antipodal points (see the module docstring).

    Examples
    --------
    :func:`s3_exp` takes the tangent vector back; its norm is half the rotation angle:

    >>> import numpy as np
    >>> from se3ds_gym import quat_from_rotvec, s3_exp, s3_log
    >>> p = np.array([1.0, 0.0, 0.0, 0.0])
    >>> q = quat_from_rotvec([[0.0, 0.0, 0.5], [0.3, 0.0, 0.0]])  # (2, 4) wxyz
    >>> v = s3_log(p, q)  # (2, 4), tangent at p
    >>> np.linalg.norm(v, axis=-1).round(6)
    array([0.25, 0.15])
    >>> bool(np.allclose(s3_exp(p, v), q))
    True
    """
    p = real_array(p, "p")
    q = real_array(q, "q")
    p, q = np.broadcast_arrays(p, q)
    c = _dot(p, q)
    u = q - c * p
    # A second Gram-Schmidt pass keeps u tangent when q is close to +-p, where rounding in
    # the first pass is amplified by d / s below.
    u = u - _dot(u, p) * p
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    d = np.arctan2(s, c)
    # d / s -> 1 as s -> 0 with c > 0 (series: 1 + s^2/6 ...).
    tiny = s < 1e-12
    ratio = np.where(tiny, 1.0, d / np.where(tiny, 1.0, s))
    out = u * ratio
    antipodal = (tiny & (c < 0))[..., 0]
    if np.any(antipodal):
        fallback = np.pi * quat_multiply(p[antipodal], _BASIS_PURE[0])
        out[antipodal] = fallback
    return out


def s3_exp(p, v):
    """Exponential map ``exp_p(v)`` (..., 4) of a tangent vector ``v`` at ``p``.

    Exact at ``v = 0`` (``np.sinc`` is used for ``sin|v| / |v|``). The result is renormalised
    to remove rounding drift.
    """
    p = real_array(p, "p")
    v = real_array(v, "v")
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = p * np.cos(n) + v * np.sinc(n / np.pi)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def s3_parallel_transport(p, q, v):
    """Parallel transport of ``v`` in ``T_p S^3`` to ``T_q S^3`` along the geodesic ``p -> q``.

    Preserves inner products between transported tangent vectors; identity when ``q == p``.
    Antipodal ``p, q`` use the same fallback geodesic as :func:`s3_log`.
    """
    p = real_array(p, "p")
    q = real_array(q, "q")
    v = real_array(v, "v")
    lg = s3_log(p, q)
    d = np.linalg.norm(lg, axis=-1, keepdims=True)
    tiny = d < 1e-15
    u = np.where(tiny, 0.0, lg / np.where(tiny, 1.0, d))
    return v - _dot(u, v) * ((1.0 - np.cos(d)) * u + np.sin(d) * p)


def s3_interpolate(p, q, s):
    """Geodesic interpolation ``exp_p(s log_p(q))`` (slerp); ``s`` broadcasts as (..., 1)."""
    s = real_array(s, "s")
    return s3_exp(p, s[..., None] * s3_log(p, q))


@dataclass(frozen=True)
class FrechetMeanResult:
    """Result of :func:`s3_frechet_mean`.

    Attributes
    ----------
    mean : ndarray, shape (4,)
        The Frechet (Karcher) mean on S^3.
    n_iter : int
        Iterations used.
    converged : bool
        Whether the last step was shorter than the tolerance.
    step_norm : float
        Norm of the last tangent step (rad).
    """

    mean: np.ndarray
    n_iter: int
    converged: bool
    step_norm: float


def s3_frechet_mean(
    q, weights=None, *, tol: float = 1e-12, max_iter: int = 100, init=None
) -> FrechetMeanResult:
    """Frechet mean ``argmin_p sum_i w_i d(q_i, p)^2`` of points on S^3.

    Iterates ``p <- exp_p(sum_i w_i log_p(q_i))`` from ``init`` (default: the normalised
    weighted Euclidean mean, or the first point if that mean vanishes).

    Parameters
    ----------
    q : array_like, shape (N, 4)
        Points wxyz, N >= 1. For rotations, put them on one hemisphere first.
    weights : array_like, shape (N,), optional
        Nonnegative weights (normalised internally); uniform by default.
    tol : float
        Stop when the tangent step is shorter than this (rad).
    max_iter : int
        Iteration cap.
    init : array_like, shape (4,), optional
        Starting point.
    """
    q = real_array(q, "q")
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] == 0:
        raise ValueError(f"s3_frechet_mean: expected q of shape (N, 4) with N >= 1, got {q.shape}")
    if weights is None:
        w = np.full(q.shape[0], 1.0 / q.shape[0])
    else:
        w = real_array(weights, "weights")
        if w.shape != (q.shape[0],) or np.any(w < 0) or not np.isfinite(w).all() or w.sum() <= 0:
            raise ValueError(
                f"s3_frechet_mean: weights must be ({q.shape[0]},), finite, >= 0, not all zero"
            )
        w = w / w.sum()
    if init is None:
        m = w @ q
        n = np.linalg.norm(m)
        mu = m / n if n > 1e-9 else q[0] / np.linalg.norm(q[0])
    else:
        mu = real_array(init, "init")
        mu = mu / np.linalg.norm(mu)
    step_norm = np.inf
    for it in range(1, max_iter + 1):
        step = w @ s3_log(mu, q)
        step_norm = float(np.linalg.norm(step))
        mu = s3_exp(mu, step)
        if step_norm < tol:
            return FrechetMeanResult(mu, it, True, step_norm)
    return FrechetMeanResult(mu, max_iter, False, step_norm)
