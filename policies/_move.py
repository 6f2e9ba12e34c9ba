"""Moving a fitted gated LPV system to a new goal (``with_attractor`` of :class:`policies.LPVDS`,
:class:`policies.QuaternionDS`, :class:`policies.SE3LPVDS` and :class:`policies.DecoupledSE3DS`).

Design
------
The learned field ``f`` (the mixture-gated systems and the horizon floor, globally
asymptotically stable at the learned goal ``(p*, q*)``) is carried to the new goal ``(p', q')``
by a diffeomorphism ``phi`` of the state space that maps the new goal onto the learned one, is
a rigid motion near the new goal and the identity away from it. The moved field is ``f``
pulled back by ``phi``::

    F(s) = Dphi(s)^{-1} f(phi(s)).

With ``delta = p' - p*`` and the world-frame rotation vector ``rho`` (``|rho| <= pi``) of
``q' = Exp(rho) q*``::

    d(p, q)^2 = |p - p'|^2 + w^2 (1 - (q . q')^2)             (distance to the new goal)
    b = beta(d):  1 for d <= r0,   0 for d >= r1,   1 - S((d - r0) / (r1 - r0)) between,
                  S(u) = 3 u^2 - 2 u^3
    phi(p, q) = (p - b delta,  Exp(-b rho) q).

``1 - (q . q')^2`` is ``sin^2`` of half the rotation angle between ``q`` and ``q'``: a smooth
function of the rotation (a model without a position block has ``d^2 = 1 - (q . q')^2``, one
without an orientation block ``d = |p - p'|``, and it moves only the blocks it has). ``beta`` is
C^1 with a Lipschitz derivative, ``|beta'| <= 1.5 / (r1 - r0)``, so ``b`` is C^1 on the whole
state space (``d`` is smooth where ``d > 0``, and ``b`` is constant near ``d = 0``). Inside the
flat top ``d <= r0`` the warp is the rigid motion ``(p - delta, Exp(-rho) q)``, which takes the
new goal to ``(p*, q*)``: the last part of every approach is the learned one, translated and
turned; beyond ``r1`` it is the identity: there the field is exactly the learned one.

The radii (:func:`build_warp`): ``w`` and the reach ``R`` come from the mixture (the largest
distance of a component mean to the learned goal, in position and in ``sin`` of the half
angle, ``w`` making the two equal); ``r0`` is :data:`FLAT_TOP` times the radius of the horizon
floor's tolerance set (:mod:`policies._horizon`) in this metric; ``r1`` is
:data:`SUPPORT` ``R`` or, for a large move, ``r0 + 1.5 M / (1 - kappa)`` with
``M = sqrt(|delta|^2 + (w |rho| / 2)^2)`` the move's size and ``kappa`` =
:data:`MIN_DETERMINANT`, whichever is larger. The demos' starts lie beyond ``R``, so a move
small enough for ``r1 = SUPPORT R`` leaves the field at the starts exactly as it was learned;
a larger move spreads the bend over a larger ball (BENCHMARKS.md, "Moving the goal", measures
what that costs).

Jacobian
--------
Take the coordinates ``(dp, dtheta)`` of a tangent vector at ``(p, q)``, ``dtheta`` the
world-frame rotation increment (``q -> Exp(dtheta) q``), in which a twist ``(v, omega)`` is the
velocity. All rotations ``Exp(-t rho)`` share one axis, so ``Exp(-(b + db) rho) =
Exp(-db rho) Exp(-b rho)`` and, with ``R_b`` the rotation matrix of ``Exp(-b rho)``::

    Dphi = D - u g^T,   D = diag(I, R_b),   u = (delta, rho),   g = (g_p, g_theta) = grad b,
    g_p = beta'(d) (p - p') / d,   g_theta = beta'(d) w^2 (q . q') R(q') y / (2 d),
    y = B(q')^T q                                  (the tangent coordinates of q at q', unscaled)

(``d (1 - (q . q')^2) = (q . q') (R(q') y) . dtheta``). ``D`` is a rotation that fixes ``u``
(``R_b rho = rho``), so ``det Dphi = 1 - g . u`` and, by Sherman-Morrison, the moved twist is::

    (v, omega) = (v_z, R_b^T omega_z) + lam (delta, rho),
    lam = (g_p . v_z + g_theta . R_b^T omega_z) / (1 - g . u),

with ``(v_z, omega_z) = f(phi(p, q))`` the learned model's twist at the warped pose. Bound:
``|(p - p') . delta| <= |p - p'| |delta|`` and ``w^2 |q . q'| |y| |rho| / 2 <=
w sin(a) w |rho| / 2`` (``a`` the half angle, ``|y| = sin a``), so by Cauchy-Schwarz
``|g . u| <= |beta'(d)| M <= 1.5 M / (r1 - r0) <= 1 - kappa``: ``det Dphi >= kappa > 0``
everywhere, and the pushforward amplifies no velocity by more than ``1 / kappa``.

``phi`` is a diffeomorphism
---------------------------
``phi`` is C^1 and, by the bound, a local diffeomorphism. With a position block it is the
identity where ``|p - p'| >= r1`` (there ``d >= r1``), hence proper; on SO(3) alone the space is
compact. The warps ``phi_t`` of the moves ``(t delta, t rho)``, ``t in [0, 1]``, with the same
radii, satisfy the same bound (``M`` scales with ``t``) and are the identity outside one compact
set: a proper homotopy of local diffeomorphisms with positive Jacobian from the identity. So
``deg phi = 1`` and, the Jacobian being positive, every point has exactly ``deg phi = 1``
preimage: ``phi`` is a bijection, and its inverse is C^1 (inverse function theorem).

Stability
---------
``Dphi F = f o phi``, so ``phi`` maps every solution of ``s' = F(s)`` onto a solution of
``z' = f(z)``. Each block's Lyapunov function of the learned model (:mod:`policies._chart`:
``V_p = (p - p*)^T P_p (p - p*)``, ``V_q = x^T P_q x`` with ``x = chart_{q*}(q)``) gives
``W = V o phi``, with ``dW/dt = dV/dt (phi(s)) <= -2 r W`` (the LMI margin) and, with a horizon,
``<= -psi(W)`` (the floor's rate, :mod:`policies._horizon`). ``W`` is continuous, zero only at
``(p', +-q')`` (``phi`` is a bijection and ``V`` is zero only at ``(p*, +-q*)``), and radially
unbounded (``W = V`` where ``|p - p'| >= r1``): the moved field is globally asymptotically stable
at the new goal, with the learned rate. The learned field is discontinuous only on the rotations
by pi from ``q*`` (point 3 of :mod:`policies._chart`); the moved one on the preimage of that set,
a C^1 surface, and a C^1 diffeomorphism maps Filippov solutions onto Filippov solutions (the
set-valued field transforms linearly through ``Dphi``), so the argument there carries over.
Both covers: ``b``, ``g`` and ``phi`` depend on ``q`` through ``(q . q')^2``, ``(q . q') y`` and
``Exp(-b rho) q``, so ``q`` and ``-q`` give the same twist.

Time to converge. A start in the demos' box scaled by 2 with any orientation is mapped to a
position ``p - b delta`` in the convex hull of that box and the box shifted by ``-delta``
(``b in [0, 1]``), any orientation; the floor's constants are computed for the largest ``V`` over
that set (its corners), so ``W`` falls into the floor's tolerance ``V <= V_tol`` within the
horizon. ``phi`` maps the flat top ``d <= r0`` onto the ball of radius ``r0`` about
``(p*, q*)`` in the same metric (rigidly), and, being a bijection, nothing else onto it; the
floor's tolerance set lies in that ball (``r0`` covers it), so a state with ``W <= V_tol`` lies in
the flat top, where ``p - p' = p_z - p*`` and ``chart_{q'}(q) = chart_{q*}(q_z)``: it is within
the same tolerance of the new goal. The moved model's guarantee is the learned one's, at the new
goal.

Euler steps. Where a step starts and ends in the flat top or beyond ``r1``, ``phi`` is a rigid
motion or the identity, and one explicit Euler step of ``F`` is exactly the image of one of
``f`` (``Exp(-rho) Exp(h R_b^T omega_z) q = Exp(h omega_z) Exp(-rho) q``): the learned model's
one-step certificate holds there. In between, the decrease of ``W`` over one step differs from
the learned one by a term of order ``h^2`` times the warp's curvature; ``with_attractor`` checks
the one-step decrease on states sampled in the whole support (:func:`policies.check_stability`
samples it for a moved model) and refuses a model that fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from policies._chart import chart, quat_from_chart
from policies._horizon import POS_TOL_FRACTION, QUAT_TOL
from se3ds_gym.quaternion import (
    matrix_from_quat,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    rotvec_from_quat,
)
from se3ds_gym.s3 import s3_tangent_basis
from se3ds_gym.validation import check_array, check_quat_wxyz

__all__ = [
    "FLAT_TOP",
    "MIN_DETERMINANT",
    "MIN_ORIENTATION_REACH",
    "MOVE_SIZE",
    "SUPPORT",
    "GoalMove",
    "Warp",
    "build_warp",
    "check_goal",
    "goal_move",
    "goal_outside",
    "learned_goal",
    "min_determinant_bound",
    "support_poses",
]

#: The warp's support ``r1``, in reaches ``R`` (the farthest component mean's distance to the
#: goal), unless the move needs a larger one.
SUPPORT = 0.75
#: Smallest Jacobian determinant of the warp (``1 - g . u >= MIN_DETERMINANT``): the pushforward
#: amplifies no velocity by more than ``1 / MIN_DETERMINANT``.
MIN_DETERMINANT = 0.5
#: The flat top ``r0``, in radii of the horizon floor's tolerance set.
FLAT_TOP = 2.0
#: Smallest orientation reach (``sin`` of the half angle) the metric's ``w`` is taken for: demos
#: that hardly turn do not make every small rotation count as a large distance.
MIN_ORIENTATION_REACH = math.sin(0.1)
#: Entries of :meth:`Warp.pack` (the kernel's array).
MOVE_SIZE = 38


class GoalMove(NamedTuple):
    """A model's move from the goal it was fitted for to its goal.

    Attributes
    ----------
    delta : ndarray, shape (3,)
        Translation of the goal, demo units, world frame.
    rotvec : ndarray, shape (3,)
        World-frame rotation vector (rad, norm at most pi) with ``q_goal = Exp(rotvec) q_fitted``.
    """

    delta: np.ndarray
    rotvec: np.ndarray


def goal_move(p_learned, q_learned, p_new, q_new) -> GoalMove:
    """The move from the learned goal to ``(p_new, q_new)`` (the shorter rotation)."""
    r = quat_multiply(np.asarray(q_new, float), quat_conjugate(np.asarray(q_learned, float)))
    return GoalMove(np.asarray(p_new, float) - p_learned, rotvec_from_quat(r))


def learned_goal(p_att, q_att, move: GoalMove):
    """The goal ``(p*, q*)`` a moved model was fitted for, from its goal and its move."""
    q = quat_multiply(quat_from_rotvec(-np.asarray(move.rotvec)), np.asarray(q_att, float))
    return np.asarray(p_att, float) - move.delta, q / np.linalg.norm(q)


@dataclass(frozen=True)
class Warp:
    """The warp ``phi`` of a moved model (module docstring).

    Attributes
    ----------
    goal_pos : ndarray, shape (3,)
    goal_quat : ndarray, shape (4,)
        The new goal ``(p', q')``.
    delta, rotvec : ndarray, shape (3,)
        The move of the blocks the model has (zero for a block it does not have).
    has_pos, has_quat : bool
    scale : float
        ``w``, demo units per unit of ``sin`` of the half angle.
    inner, outer : float
        ``r0`` and ``r1``, demo units (or ``sin`` of the half angle without a position block).
    """

    goal_pos: np.ndarray
    goal_quat: np.ndarray
    delta: np.ndarray
    rotvec: np.ndarray
    has_pos: bool
    has_quat: bool
    scale: float
    inner: float
    outer: float

    @property
    def size(self) -> float:
        """``M = sqrt(|delta|^2 + (w |rho| / 2)^2)``, the move's size in the metric."""
        return float(
            math.hypot(np.linalg.norm(self.delta), self.scale * np.linalg.norm(self.rotvec) / 2)
        )

    def distance(self, pos, quat):
        """``d`` (B,) to the new goal, ``c = q . q'`` (B,) and ``y = B(q')^T q`` (B, 3)."""
        d2 = np.zeros(len(pos))
        c = np.ones(len(pos))
        y = np.zeros((len(pos), 3))
        if self.has_pos:
            d2 = d2 + np.sum((pos - self.goal_pos) ** 2, axis=1)
        if self.has_quat:
            c = quat @ self.goal_quat
            y = quat @ s3_tangent_basis(self.goal_quat)
            d2 = d2 + self.scale**2 * np.maximum(1.0 - c * c, 0.0)
        return np.sqrt(d2), c, y

    def weight(self, pos, quat):
        """``b`` (B,) and its gradient ``(g_p (B, 3), g_theta (B, 3))`` at poses (B, 3), (B, 4)
        (``g_theta`` with respect to world-frame rotation increments)."""
        d, c, y = self.distance(pos, quat)
        width = self.outer - self.inner
        u = np.clip((d - self.inner) / width, 0.0, 1.0)
        b = 1.0 - u * u * (3.0 - 2.0 * u)
        slope = -6.0 * u * (1.0 - u) / width
        k = np.where(d > 0, slope / np.where(d > 0, d, 1.0), 0.0)
        g_p = k[:, None] * (pos - self.goal_pos) if self.has_pos else np.zeros((len(d), 3))
        g_t = np.zeros((len(d), 3))
        if self.has_quat:
            g_t = (0.5 * self.scale**2 * k * c)[:, None] * (y @ matrix_from_quat(self.goal_quat).T)
        return b, g_p, g_t

    def apply(self, pos, quat):
        """``phi``: the warped poses (B, 3), (B, 4) (where the learned field is evaluated)."""
        b = self.weight(pos, quat)[0]
        return (
            pos - b[:, None] * self.delta,
            quat_multiply(quat_from_rotvec(-b[:, None] * self.rotvec), quat),
        )

    def forward(self, pos, quat, lin, ang):
        """``Dphi`` applied to twists (B, 3), (B, 3) at poses (B, 3), (B, 4): the velocity of the
        warped pose, ``(v - delta (g . s), R_b omega - rho (g . s))``."""
        b, g_p, g_t = self.weight(pos, quat)
        rate = np.sum(g_p * lin, axis=1) + np.sum(g_t * ang, axis=1)
        r_b = matrix_from_quat(quat_from_rotvec(-b[:, None] * self.rotvec))
        return (
            lin - rate[:, None] * self.delta,
            np.einsum("bij,bj->bi", r_b, ang) - rate[:, None] * self.rotvec,
        )

    def pack(self) -> np.ndarray:
        """The kernel's array (:data:`MOVE_SIZE`,): ``p'`` (3), ``q'`` (4), ``B(q')`` (12, row
        major), ``R(q')`` (9), ``delta`` (3), ``rho`` (3), ``|rho|``, ``w``, ``r0``, ``r1``."""
        out = np.concatenate(
            [
                self.goal_pos,
                self.goal_quat,
                s3_tangent_basis(self.goal_quat).ravel(),
                matrix_from_quat(self.goal_quat).ravel(),
                self.delta,
                self.rotvec,
                [np.linalg.norm(self.rotvec), self.scale, self.inner, self.outer],
            ]
        )
        assert out.shape == (MOVE_SIZE,)
        return np.ascontiguousarray(out, dtype=np.float64)


def _reach(mixture, n_data, p_att, q_att, has_pos, has_quat):
    """The largest distance of a data component's mean to the learned goal: in position
    (demo units) and in ``sin`` of the half angle."""
    a = e = 0.0
    if has_pos:
        a = float(np.linalg.norm(mixture.means_pos[:n_data] - p_att, axis=1).max())
    if has_quat:
        x = chart(q_att, mixture.means_quat[:n_data])
        e = float(np.sin(np.linalg.norm(x, axis=1)).max())
    return a, max(e, MIN_ORIENTATION_REACH)


def build_warp(model, move: GoalMove) -> Warp:
    """The warp of ``model`` (a fitted :class:`policies._base.GatedLPVDS` whose
    ``attractor_pos_`` / ``attractor_quat_`` hold the new goal) for ``move``; a function of the
    fitted state and the move only, so a saved model rebuilds it exactly."""
    has_pos, has_quat = bool(model._HAS_POS), bool(model._HAS_QUAT)
    p_att, q_att = learned_goal(model.attractor_pos_, model.attractor_quat_, move)
    n_data = model.n_components_ - int(model.background_)
    a, e = _reach(model.mixture_, n_data, p_att, q_att, has_pos, has_quat)
    lo, hi = model.pos_bounds_
    side = float(np.max(hi - lo))
    if has_pos and has_quat:
        scale = max(a, 1e-12 * max(side, 1e-300)) / e
        reach = math.hypot(a, scale * e)
    elif has_pos:
        scale, reach = 1.0, max(a, 1e-12 * max(side, 1e-300))
    else:
        scale, reach = 1.0, e
    tol2 = (POS_TOL_FRACTION * side) ** 2 if has_pos else 0.0
    if has_quat:
        tol2 += (scale * math.sin(QUAT_TOL)) ** 2
    inner = FLAT_TOP * math.sqrt(tol2)
    delta = np.asarray(move.delta, float) * has_pos
    rotvec = np.asarray(move.rotvec, float) * has_quat
    size = math.hypot(float(np.linalg.norm(delta)), scale * float(np.linalg.norm(rotvec)) / 2)
    outer = max(SUPPORT * reach, inner + 1.5 * size / (1.0 - MIN_DETERMINANT), 2.0 * inner)
    return Warp(
        goal_pos=np.asarray(model.attractor_pos_, float),
        goal_quat=np.asarray(model.attractor_quat_, float),
        delta=delta,
        rotvec=rotvec,
        has_pos=has_pos,
        has_quat=has_quat,
        scale=float(scale),
        inner=float(inner),
        outer=float(outer),
    )


def check_goal(pos_bounds, pos, quat):
    """The new goal ``(pos (3,), quat (4,) unit)`` of ``with_attractor``, validated.

    Raises
    ------
    ValueError
        A wrong shape, a value that is not finite, a quaternion whose norm is not one, or a
        position outside the demos' box (``pos_bounds`` (2, 3)) scaled by 2 about its centre.
    """
    p = check_array(pos, "with_attractor: pos", (3,))
    q = check_quat_wxyz(check_array(quat, "with_attractor: quat", (4,)), "with_attractor: quat")
    problem = goal_outside(pos_bounds, p)
    if problem:
        raise ValueError(f"with_attractor: {problem}")
    return p, q


def goal_outside(pos_bounds, p) -> str | None:
    """None when ``p`` lies in the box ``pos_bounds`` scaled by 2 about its centre, else what
    is wrong."""
    lo, hi = np.asarray(pos_bounds, dtype=float)
    centre, side = 0.5 * (lo + hi), hi - lo
    if np.all(np.abs(p - centre) <= side * (1 + 1e-9)):
        return None
    return (
        f"the goal {np.asarray(p).tolist()} lies outside the demos' box scaled by 2 "
        f"({(centre - side).tolist()} to {(centre + side).tolist()})"
    )


def support_poses(warp: Warp, n: int, rng: np.random.Generator, pos, quat):
    """``n`` random poses (n, 3), (n, 4) in the warp's support: positions uniform in the ball
    of radius ``r1`` about ``p'`` and orientations ``q' Exp(x)`` with ``|x|`` uniform up to the
    half angle where ``w sin |x| = r1`` (both covers); for a block the warp does not move, the
    first ``n`` of ``pos`` / ``quat`` (the caller's samples of the whole box)."""
    pos_out, quat_out = np.array(pos[:n], dtype=float), np.array(quat[:n], dtype=float)
    n = pos_out.shape[0]
    if warp.has_pos:
        u = rng.normal(size=(n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        pos_out = warp.goal_pos + warp.outer * rng.uniform(0, 1, (n, 1)) ** (1 / 3) * u
    if warp.has_quat:
        top = math.asin(min(1.0, warp.outer / warp.scale))
        a = rng.normal(size=(n, 3))
        a *= (top * rng.uniform(0, 1, n) / np.linalg.norm(a, axis=1))[:, None]
        quat_out = quat_from_chart(warp.goal_quat, a)
        quat_out *= np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)[:, None]
    return pos_out, quat_out


def min_determinant_bound(warp: Warp) -> float:
    """The lower bound ``1 - 1.5 M / (r1 - r0)`` of ``det Dphi`` (module docstring)."""
    return 1.0 - 1.5 * warp.size / (warp.outer - warp.inner)
