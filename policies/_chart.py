"""The orientation representation of the policies: 3-D tangent coordinates at the attractor.

Representation
--------------
Let ``q_att`` be the orientation attractor and ``B = [q_att*i, q_att*j, q_att*k]`` (4 x 3) the
orthonormal basis of ``T_{q_att} S^3`` (:func:`se3ds_gym.s3_tangent_basis`). A rotation is
represented by the point ``x`` of the closed ball ``|x| <= pi/2`` in R^3::

    s = +1 if q . q_att >= 0 else -1            # the representative on q_att's hemisphere
                                                  # (ties at q . q_att = 0: see _hemisphere)
    x = chart(q) = B^T log_{q_att}(s q)           # 3 coordinates, |x| = d(q_att, s q)

so that ``s q = q_att * Exp(x)`` with ``Exp(x) = (cos|x|, sin|x| x/|x|)``: ``x`` is half the
body-frame rotation vector of ``conj(q_att) * q``, ``|x|`` is the metric's quaternion error
``arccos(|q . q_att|)``, and ``chart(q) = chart(-q)`` (a function of the rotation, not of the
quaternion). The 4 x 4-matrix problem of the reference code (a 4 x 4 ``A`` acting on a vector
that lies in a 3-D subspace, with no projection back) does not arise: every matrix acts on
``R^3 = T_{q_att} S^3`` in these coordinates.

Dynamics and conversion to a twist
----------------------------------
The orientation system is ``xdot = f(x) = sum_k gamma_k(p, q) A_k x`` with ``A_k`` 3 x 3. It is
executed as the world-frame angular velocity that moves ``q`` along this chart velocity::

    omega_world = R(q_att) J_l(2 x) (2 xdot)

with ``J_l`` the left Jacobian of SO(3) at the rotation vector ``2x``
(:func:`angular_velocity_from_chart_velocity`; exact, not a finite difference). Training
targets are the chart velocities of the demonstrations, ``(x_{i+1} - x_i) / dt`` with both
points taken on the hemisphere of ``q_i`` (:func:`chart_velocity`).

Stability argument
------------------
Take ``V(q) = x^T P x`` with ``P = P^T > 0`` and ``x = chart(q)``. ``V`` is a function of the
rotation: ``chart(q) = chart(-q)`` everywhere, and on the boundary ``|x| = pi/2`` (rotations by
pi) the two representatives ``x`` and ``-x`` have the same ``V``. ``V = 0`` only at ``q = +-q_att``.

1. Interior (rotation angle below pi). The chart is a diffeomorphism of an open ball, and the
   twist above moves ``x`` exactly with ``xdot = f(x)``, so
   ``Vdot = x^T (sum_k gamma_k (A_k^T P + P A_k)) x``. The program constrains
   ``A_k^T P + P A_k <= -2 r P`` for every ``k`` (``r > 0``, the stability margin as a rate), and
   ``gamma_k >= 0, sum_k gamma_k = 1`` (a posterior), so ``Vdot <= -2 r V``: ``V`` decays at least
   like ``exp(-2 r t)``.
2. Both covers. ``gamma`` is computed over all 2K components (each mirrored at ``-mu_k``), which
   makes it sign-invariant (``gamma(p, q) = gamma(p, -q)``); ``x``, ``xdot`` and ``omega`` are
   too. A
   start at ``-q`` is the same state as a start at ``q`` and converges the same way.
3. The rotations by pi (``|x| = pi/2``). Any vector field on SO(3) with a single attractor must
   be discontinuous somewhere (SO(3) is compact; the basin of an asymptotically stable point is
   diffeomorphic to R^3); here it is this set, where the representative switches from ``x`` to
   ``-x``. Since ``gamma`` is the same at both, ``f(-x) = -f(x)``. With ``P = I`` (the default)
   ``x . f(x) <= -r |x|^2 < 0``: the angle strictly decreases and every solution leaves the set
   at once. With a learned ``P``, where ``x . f(x) > 0`` the flow can slide along the set; the
   sliding velocity is the tangential part ``f_t = f - (x^ . f) x^`` and
   ``x^T P f_t = x^T P f - (x^ . f) x^T P x^ < x^T P f < 0``, so ``V`` still strictly decreases
   along every Filippov solution.

Hence ``V`` is a strict Lyapunov function on all of SO(3) and every rotation converges to
``q_att`` (exponentially, at rate at least ``r`` in the ``P``-norm of ``x``). The same argument with
``x = p - p*`` gives the position part. The explicit Euler rollout keeps the decrease for time
steps that are small against ``1/|A_k|``; :func:`policies.check_stability` measures both the
continuous-time and the one-step decrease on sampled states.
"""

from __future__ import annotations

import numpy as np

from se3ds_gym.quaternion import matrix_from_quat
from se3ds_gym.s3 import s3_log, s3_tangent_basis

__all__ = [
    "angular_velocity_from_chart_velocity",
    "chart",
    "chart_velocity",
    "chart_velocity_from_angular_velocity",
    "left_jacobian",
    "quat_from_chart",
]


def _hemisphere(q_att, q):
    """``q`` with the sign that puts it on ``q_att``'s hemisphere (``q . q_att >= 0``).

    On the equator (``q . q_att == 0``, rotations by pi from ``q_att``) both signs qualify; the
    one whose first nonzero tangent coordinate ``B^T q`` is positive is taken, so the result is
    the same for ``q`` and ``-q`` everywhere.
    """
    q = np.asarray(q, dtype=np.float64)
    c = q @ q_att
    y = q @ s3_tangent_basis(q_att)
    y0, y1, y2 = np.moveaxis(y, -1, 0)
    key = np.where(y0 != 0, y0, np.where(y1 != 0, y1, y2))
    flip = (c < 0.0) | ((c == 0.0) & (key < 0.0))
    return np.where(flip[..., None], -q, q)


def chart(q_att, q):
    """Tangent coordinates (..., 3) at ``q_att`` of rotations ``q`` (..., 4) wxyz; ``|x| <= pi/2``.

    ``chart(q_att, q) == chart(q_att, -q)``.
    """
    return s3_log(q_att, _hemisphere(q_att, q)) @ s3_tangent_basis(q_att)


def quat_from_chart(q_att, x):
    """Inverse of :func:`chart`: the unit quaternion (..., 4) ``q_att * Exp(x)``."""
    x = np.asarray(x, dtype=np.float64)
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    v = np.sinc(n / np.pi) * x
    q = np.cos(n) * q_att + v @ s3_tangent_basis(q_att).T
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def chart_velocity(q_att, quat, t):
    """Forward-difference chart velocity (N, 3) in 1/s of one orientation sequence.

    Sample ``i`` gets ``(x_{i+1} - x_i) / (t_{i+1} - t_i)`` with both points on the hemisphere of
    ``q_i`` (so a sequence that passes a rotation by pi does not produce a jump); the last sample
    gets zero (a demonstration ends at rest).
    """
    quat = np.asarray(quat, dtype=np.float64)
    qc = _hemisphere(q_att, quat)
    nxt = np.where((np.sum(qc[:-1] * quat[1:], axis=1) < 0.0)[:, None], -quat[1:], quat[1:])
    basis = s3_tangent_basis(q_att)
    x0 = s3_log(q_att, qc[:-1]) @ basis
    x1 = s3_log(q_att, nxt) @ basis
    out = np.zeros((quat.shape[0], 3))
    out[:-1] = (x1 - x0) / np.diff(t)[:, None]
    return out


def _skew(r):
    k = np.zeros((*r.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = r[..., 2], -r[..., 1], r[..., 0]
    return k


def left_jacobian(rotvec):
    """Left Jacobian (..., 3, 3) of SO(3) at rotation vectors (..., 3) (rad).

    ``J_l(r) = I + (1 - cos a)/a^2 [r]x + (a - sin a)/a^3 [r]x^2`` with ``a = |r|``; series near 0.
    """
    r = np.asarray(rotvec, dtype=np.float64)
    a = np.linalg.norm(r, axis=-1)[..., None, None]
    small = a < 1e-4
    a_s = np.where(small, 1.0, a)
    c1 = np.where(small, 0.5 - a**2 / 24.0, (1.0 - np.cos(a_s)) / a_s**2)
    c2 = np.where(small, 1.0 / 6.0 - a**2 / 120.0, (a_s - np.sin(a_s)) / a_s**3)
    k = _skew(r)
    return np.eye(3) + c1 * k + c2 * (k @ k)


def angular_velocity_from_chart_velocity(q_att, x, xdot):
    """World-frame angular velocity (..., 3) rad/s that moves ``chart(q)`` with velocity ``xdot``.

    ``omega = R(q_att) J_l(2 x) (2 xdot)`` for chart points ``x`` (..., 3) and chart velocities
    ``xdot`` (..., 3) in 1/s.
    """
    w_att = (left_jacobian(2.0 * np.asarray(x)) @ (2.0 * np.asarray(xdot))[..., None])[..., 0]
    return w_att @ matrix_from_quat(q_att).T


def chart_velocity_from_angular_velocity(q_att, x, omega_world):
    """Inverse of :func:`angular_velocity_from_chart_velocity` (``J_l(2x)`` is invertible for
    ``|x| <= pi/2``)."""
    w_att = np.asarray(omega_world) @ matrix_from_quat(q_att)
    return 0.5 * np.linalg.solve(left_jacobian(2.0 * np.asarray(x)), w_att[..., None])[..., 0]
