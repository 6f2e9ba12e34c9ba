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
``q' = Exp(rho) q*``, each block is warped on its own::

    phi(p, q) = (p - b_p(p) delta,  Exp(-b_q(q) rho) q),
    b_p = beta(|p - p'|; r0_p, r1_p),     b_q = beta(sqrt(1 - (q . q')^2); r0_q, r1_q),
    beta(d; r0, r1) = 1 for d <= r0,   0 for d >= r1,   1 - S((d - r0) / (r1 - r0)) between,
    S(u) = 3 u^2 - 2 u^3.

``sqrt(1 - (q . q')^2)`` is ``sin`` of half the rotation angle between ``q`` and ``q'``, its
square a smooth function of the rotation. ``beta`` is C^1 with a Lipschitz derivative and
``|beta'| <= 1.5 / (r1 - r0)``; ``b_p`` and ``b_q`` are C^1 (constant near ``d = 0``, and the
distances are smooth where they are positive). A model without a position block has no
``b_p`` (and ``delta`` is not used), one without an orientation block no ``b_q``. Inside the
flat tops (``d <= r0``) the warp is the rigid motion ``(p - delta, Exp(-rho) q)``, which takes
the new goal to ``(p*, q*)``: the end of every approach is the learned one, translated and
turned; beyond ``r1`` it is the identity, and the field is the learned one (farther than one
step from ``r1``: the one-step check below looks one step on).

Each block warped by its own distance keeps the blocks' Lyapunov functions apart, as in the
fitted model (``W_p`` below depends on ``p`` only, ``W_q`` on ``q`` only): a fast position step
cannot raise the orientation's ``W_q``. (A single weight of a joint pose distance couples them:
measured, one Euler step of a fast position through the band raised ``W_q`` at 8 of 400 000
sampled states.)

The radii (:func:`build_warp`), per block: the reach ``R`` is the largest distance of a data
component's mean to the learned goal (in position, demo units; in ``sin`` of the half angle, at
least :data:`MIN_ORIENTATION_REACH`), ``r0`` is :data:`FLAT_TOP` times the horizon floor's
tolerance (:mod:`policies._horizon`: ``POS_TOL_FRACTION`` of the box's largest side,
``sin(QUAT_TOL)``), and ``r1`` is :data:`SUPPORT` ``R`` or, for a large move,
``r0 + 1.5 M / (1 - kappa)`` with ``M = |delta|`` (position) or ``|rho| / 2`` (orientation)
and ``kappa`` = :data:`MIN_DETERMINANT`, whichever is larger. The demos' starts lie about ``R``
from the goal, so a small move leaves the field at most starts as it was learned; a move the
bound makes larger spreads the bend over a larger ball (BENCHMARKS.md, "Moving the goal",
measures both).

Jacobian
--------
Take the coordinates ``(dp, dtheta)`` of a tangent vector at ``(p, q)``, ``dtheta`` the
world-frame rotation increment (``q -> Exp(dtheta) q``), in which a twist ``(v, omega)`` is the
velocity. All rotations ``Exp(-t rho)`` share one axis, so ``Exp(-(b + db) rho) =
Exp(-db rho) Exp(-b rho)`` and, with ``R_b`` the rotation matrix of ``Exp(-b_q rho)``::

    Dphi = diag(I - delta g_p^T,  R_b - rho g_q^T),
    g_p = grad b_p = beta'(d_p) (p - p') / d_p,
    g_q = grad b_q = beta'(d_q) (q . q') R(q') y / (2 d_q),      y = B(q')^T q

(``d (1 - (q . q')^2) = (q . q') (R(q') y) . dtheta``; ``|y| = d_q``, so ``|g_q| <= |beta'| / 2``).
``R_b`` fixes ``rho``, so ``R_b - rho g_q^T = R_b (I - rho g_q^T)``; the determinants are
``1 - g_p . delta`` and ``1 - g_q . rho``, and by Sherman-Morrison the moved twist is::

    v     = v_z + delta (g_p . v_z) / (1 - g_p . delta),
    omega = w_r + rho (g_q . w_r) / (1 - g_q . rho),      w_r = R_b^T omega_z,

with ``(v_z, omega_z) = f(phi(p, q))`` the learned model's twist at the warped pose. Bound:
``|g_p . delta| <= 1.5 |delta| / (r1_p - r0_p)`` and ``|g_q . rho| <= 1.5 (|rho| / 2) /
(r1_q - r0_q)``, both at most ``1 - kappa`` by the choice of ``r1``: each determinant is at
least ``kappa > 0`` everywhere, and the pushforward amplifies no velocity by more than
``1 / kappa``.

``phi`` is a diffeomorphism
---------------------------
``phi`` is a product of a map of R^3 and a map of SO(3). Position: ``p - b_p(p) delta = z``
means ``p = z + t delta`` with ``t = b_p(z + t delta)``; ``t -> b_p(z + t delta)`` has derivative
``g_p . delta``, at most ``1 - kappa`` in magnitude, so it is a contraction of ``[0, 1]`` and
has exactly one fixed point: every ``z`` has exactly one preimage. Orientation: ``Exp(-b_q(q)
rho) q = z`` means ``q = Exp(t rho) z`` with ``t = b_q(Exp(t rho) z)``, whose derivative in ``t``
is ``g_q . rho``: the same argument. So ``phi`` is a C^1 bijection with a Jacobian determinant of
at least ``kappa^2 > 0``; its inverse is C^1 (inverse function theorem).

Stability
---------
``Dphi F = f o phi``, so ``phi`` maps every solution of ``s' = F(s)`` onto a solution of
``z' = f(z)``. Each block's Lyapunov function of the learned model (:mod:`policies._chart`:
``V_p = (p - p*)^T P_p (p - p*)``, ``V_q = x^T P_q x`` with ``x = chart_{q*}(q)``) gives
``W_p(p) = V_p(p - b_p delta)`` and ``W_q(q) = V_q(Exp(-b_q rho) q)``, with
``dW/dt = dV/dt (phi(s)) <= -2 r W`` (the LMI margin) and, with a horizon, ``<= -psi(W)`` (the
floor's rate, :mod:`policies._horizon`). Each ``W`` is continuous, zero only at the new goal's
block (``phi`` is a bijection) and ``W_p`` is radially unbounded (``W_p = V_p`` where
``|p - p'| >= r1_p``): the moved field is globally asymptotically stable at the new goal, with
the learned rate. The learned field is discontinuous only on the rotations by pi from ``q*``
(point 3 of :mod:`policies._chart`); the moved one on the preimage of that set, a C^1 surface,
and a C^1 diffeomorphism maps Filippov solutions onto Filippov solutions (the set-valued field
transforms linearly through ``Dphi``), so the argument there carries over. Both covers: ``b_q``,
``g_q`` and ``phi`` depend on ``q`` through ``(q . q')^2``, ``(q . q') y`` and
``Exp(-b_q rho) q``, so ``q`` and ``-q`` give the same twist.

Time to converge. A start in the demos' box scaled by 2 is mapped to a position ``p - b_p
delta`` in the convex hull of that box and the box shifted by ``-delta`` (``b_p in [0, 1]``),
any orientation to some orientation; the floor's constants are computed for the largest ``V_p``
over that set (its corners; ``V_q`` is bounded over all rotations anyway), so each ``W`` falls
into the floor's tolerance ``V <= V_tol`` within the horizon. ``phi`` maps each flat top onto the
ball of radius ``r0`` about the learned goal's block (rigidly) and, being a bijection, nothing
else onto it; the floor's tolerance set lies in that ball (``r0`` covers the tolerance), so a
block with ``W <= V_tol`` lies in its flat top, where ``p - p' = p_z - p*`` and
``chart_{q'}(q) = chart_{q*}(q_z)``: it is within the same tolerance of the new goal. The moved
model's guarantee is the learned one's, at the new goal (the floor's position speed ``k`` is that
of the warped starts, larger when the new goal lies farther from the box's far corners).

Euler steps. Where a block's step starts and ends in its flat top or beyond its ``r1``, that
block's warp is a rigid motion or the identity, and the step is exactly the image of a step of
``f`` (``Exp(-rho) Exp(h R_b^T omega_z) q = Exp(h omega_z) Exp(-rho) q``): the learned model's
one-step decrease carries over. In the bands, the decrease of ``W`` over one step of ``h`` (the
demos' step) differs from the learned one by a term of order ``h^2`` times the warp's curvature
and that block's speed, which can exceed the learned decrease where the learned field runs
nearly along the level sets of ``V`` (measured on the BoxOpening sim demos, ``h / T = 1 %``: the
position's ``W`` rose over one step at 4 % of the states sampled in the support). So the kernel
checks each block's step wherever it starts or ends in the block's support: the pulled-back twist
is kept when one Euler step of ``h`` lowers ``W`` by at least
:data:`policies._kernels.MOVE_STEP_SHARE` (a half) of what the
learned model's step lowers ``V`` at the warped pose (and strictly); otherwise it is blended
toward the pulled-back contraction (``z' = -kappa (z - z*)``, ``Dphi^{-1}`` applied; weights
``1 - 2^-j`` of the contraction, ``j = 1 .. 4``, then the contraction) and the first candidate
that passes is emitted; failing all, the contraction at halved speeds until one lowers ``W``.
The contraction's rate ``kappa`` is at least the learned block's speed ratio, the margin's
``r`` and the floor's ``psi(V) / (2 V)``, so every blend keeps ``dW/dt <= -2 r W`` and
``<= -psi(W)`` (each candidate adds only descent to a twist that has them): the continuous-time
argument above holds for the emitted twist, and one explicit Euler step of ``h`` lowers ``W`` at
every state (only the halvings, a last resort, may trade the floor's rate for it).
:func:`policies.check_stability` samples the support for a moved model, and ``with_attractor``
refuses a model that fails it.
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
    "CERTIFY_STATES",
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

#: Random states (each in the box and in the warp's support, on both covers) of the check a
#: moved model passes in ``with_attractor`` and on load.
CERTIFY_STATES = 4000
#: Each block's warp support ``r1``, in reaches ``R`` (the farthest component mean's distance to
#: the goal), unless the move needs a larger one.
SUPPORT = 0.75
#: Smallest Jacobian determinant of each block's warp (``1 - g . u >= MIN_DETERMINANT``): the
#: pushforward amplifies no velocity by more than ``1 / MIN_DETERMINANT``.
MIN_DETERMINANT = 0.5
#: Each block's flat top ``r0``, in the horizon floor's tolerances.
FLAT_TOP = 2.0
#: Smallest orientation reach (``sin`` of the half angle): demos that hardly turn still get an
#: orientation warp of a useful size.
MIN_ORIENTATION_REACH = math.sin(0.1)
#: Entries of :meth:`Warp.pack` (the kernel's array).
MOVE_SIZE = 41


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
    pos_inner, pos_outer : float
        ``r0_p`` and ``r1_p``, demo units (unused without a position block).
    quat_inner, quat_outer : float
        ``r0_q`` and ``r1_q``, in ``sin`` of the half angle (unused without an orientation
        block).
    step : float
        ``h``, the demos' time step (s), of the one-step check.
    rate : float
        ``r``, the margin's rate (1/s), the slowest contraction the one-step check blends in.
    """

    goal_pos: np.ndarray
    goal_quat: np.ndarray
    delta: np.ndarray
    rotvec: np.ndarray
    has_pos: bool
    has_quat: bool
    pos_inner: float
    pos_outer: float
    quat_inner: float
    quat_outer: float
    step: float
    rate: float

    def weights(self, pos, quat):
        """``b_p``, ``b_q`` (B,) and their gradients ``g_p``, ``g_q`` (B, 3) at poses (B, 3),
        (B, 4) (``g_q`` with respect to world-frame rotation increments); ones and zeros for a
        block the warp does not move."""
        n = len(pos)
        b_p, b_q = np.ones(n), np.ones(n)
        g_p, g_q = np.zeros((n, 3)), np.zeros((n, 3))
        if self.has_pos:
            e = pos - self.goal_pos
            d = np.linalg.norm(e, axis=1)
            b_p, k = _profile(d, self.pos_inner, self.pos_outer)
            g_p = k[:, None] * e
        if self.has_quat:
            c = quat @ self.goal_quat
            y = quat @ s3_tangent_basis(self.goal_quat)
            d = np.sqrt(np.maximum(1.0 - c * c, 0.0))
            b_q, k = _profile(d, self.quat_inner, self.quat_outer)
            g_q = (0.5 * k * c)[:, None] * (y @ matrix_from_quat(self.goal_quat).T)
        return b_p, b_q, g_p, g_q

    def apply(self, pos, quat):
        """``phi``: the warped poses (B, 3), (B, 4) (where the learned field is evaluated)."""
        b_p, b_q, _, _ = self.weights(pos, quat)
        return (
            pos - b_p[:, None] * self.delta,
            quat_multiply(quat_from_rotvec(-b_q[:, None] * self.rotvec), quat),
        )

    def forward(self, pos, quat, lin, ang):
        """``Dphi`` applied to twists (B, 3), (B, 3) at poses (B, 3), (B, 4): the velocity of the
        warped pose, ``(v - delta (g_p . v), R_b omega - rho (g_q . omega))``."""
        _, b_q, g_p, g_q = self.weights(pos, quat)
        r_b = matrix_from_quat(quat_from_rotvec(-b_q[:, None] * self.rotvec))
        return (
            lin - np.sum(g_p * lin, axis=1)[:, None] * self.delta,
            np.einsum("bij,bj->bi", r_b, ang) - np.sum(g_q * ang, axis=1)[:, None] * self.rotvec,
        )

    def pack(self) -> np.ndarray:
        """The kernel's array (:data:`MOVE_SIZE`,): ``p'`` (3), ``q'`` (4), ``B(q')`` (12, row
        major), ``R(q')`` (9), ``delta`` (3), ``rho`` (3), ``|rho|``, ``r0_p``, ``r1_p``,
        ``r0_q``, ``r1_q`` (zeros for a block the warp does not move: the identity), ``h``,
        ``r``."""
        out = np.concatenate(
            [
                self.goal_pos,
                self.goal_quat,
                s3_tangent_basis(self.goal_quat).ravel(),
                matrix_from_quat(self.goal_quat).ravel(),
                self.delta,
                self.rotvec,
                [np.linalg.norm(self.rotvec)],
                [self.pos_inner, self.pos_outer] if self.has_pos else [0.0, 0.0],
                [self.quat_inner, self.quat_outer] if self.has_quat else [0.0, 0.0],
                [self.step, self.rate],
            ]
        )
        return np.ascontiguousarray(out, dtype=np.float64)


def _profile(d, inner, outer):
    """``beta(d)`` and ``beta'(d) / d`` (zero where ``beta'`` is)."""
    width = outer - inner
    u = np.clip((d - inner) / width, 0.0, 1.0)
    b = 1.0 - u * u * (3.0 - 2.0 * u)
    slope = -6.0 * u * (1.0 - u) / width
    return b, np.where(slope != 0.0, slope / np.where(d > 0, d, 1.0), 0.0)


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


def _radii(reach, tolerance, size):
    """``(r0, r1)`` of a block (module docstring)."""
    inner = FLAT_TOP * tolerance
    outer = max(SUPPORT * reach, inner + 1.5 * size / (1.0 - MIN_DETERMINANT), 2.0 * inner)
    return float(inner), float(outer)


def build_warp(model, move: GoalMove) -> Warp:
    """The warp of ``model`` (a fitted :class:`policies._base.GatedLPVDS` whose
    ``attractor_pos_`` / ``attractor_quat_`` hold the new goal) for ``move``; a function of the
    fitted state and the move only, so a saved model rebuilds it exactly."""
    has_pos, has_quat = bool(model._HAS_POS), bool(model._HAS_QUAT)
    p_att, q_att = learned_goal(model.attractor_pos_, model.attractor_quat_, move)
    n_data = model.n_components_ - int(model.background_)
    a, e = _reach(model.mixture_, n_data, p_att, q_att, has_pos, has_quat)
    lo, hi = model.pos_bounds_
    tol_p = POS_TOL_FRACTION * float(np.max(hi - lo))
    delta = np.asarray(move.delta, float) * has_pos
    rotvec = np.asarray(move.rotvec, float) * has_quat
    pos_r = _radii(max(a, tol_p), tol_p, float(np.linalg.norm(delta))) if has_pos else (0, 0)
    quat_r = (
        _radii(e, math.sin(QUAT_TOL), 0.5 * float(np.linalg.norm(rotvec))) if has_quat else (0, 0)
    )
    return Warp(
        goal_pos=np.asarray(model.attractor_pos_, float),
        goal_quat=np.asarray(model.attractor_quat_, float),
        delta=delta,
        rotvec=rotvec,
        has_pos=has_pos,
        has_quat=has_quat,
        pos_inner=float(pos_r[0]),
        pos_outer=float(pos_r[1]),
        quat_inner=float(quat_r[0]),
        quat_outer=float(quat_r[1]),
        step=float(model.dt_),
        rate=float(model.check_params()["stability_margin"] / model.time_scale_),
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
    of radius ``r1_p`` about ``p'`` and orientations ``q' Exp(x)`` with ``|x|`` uniform up to the
    half angle whose ``sin`` is ``r1_q`` (both covers); for a block the warp does not move, the
    first ``n`` of ``pos`` / ``quat`` (the caller's samples of the whole box)."""
    pos_out, quat_out = np.array(pos[:n], dtype=float), np.array(quat[:n], dtype=float)
    n = pos_out.shape[0]
    if warp.has_pos:
        u = rng.normal(size=(n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        pos_out = warp.goal_pos + warp.pos_outer * rng.uniform(0, 1, (n, 1)) ** (1 / 3) * u
    if warp.has_quat:
        top = math.asin(min(1.0, warp.quat_outer))
        a = rng.normal(size=(n, 3))
        a *= (top * rng.uniform(0, 1, n) / np.linalg.norm(a, axis=1))[:, None]
        quat_out = quat_from_chart(warp.goal_quat, a)
        quat_out *= np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)[:, None]
    return pos_out, quat_out


def min_determinant_bound(warp: Warp) -> float:
    """The lower bound of each block's ``det Dphi`` (module docstring): ``1 - 1.5 M /
    (r1 - r0)``, the smaller of the blocks'."""
    out = 1.0
    if warp.has_pos:
        size = float(np.linalg.norm(warp.delta))
        out = min(out, 1.0 - 1.5 * size / (warp.pos_outer - warp.pos_inner))
    if warp.has_quat:
        size = 0.5 * float(np.linalg.norm(warp.rotvec))
        out = min(out, 1.0 - 1.5 * size / (warp.quat_outer - warp.quat_inner))
    return out
