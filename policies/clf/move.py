"""Moving a fitted :class:`policies.CLFSE3DS` to a new goal
(:meth:`~policies.CLFSE3DS.with_attractor`).

Design
------
The learned regressor is kept where it was learned and bent smoothly into the new goal; the
Lyapunov function, the correction, the contraction and the time guarantee are centred on the new
goal. With the new goal ``(p', q')`` and the move from the goal the regression was learned for,
``delta = p' - p*`` and the world-frame rotation ``R = Exp(rotvec)`` with ``q' = R q*``, the
regression is evaluated at the warped pose::

    b(p, q) = exp(-d^2 / (2 r^2)),   d^2 = |p - p'|^2 + w^2 |chart_{q'}(q)|^2,
    p_r = p - b delta,   q_r = Exp(-b rotvec) q,

(:func:`policies.clf.kernel.warp_poses`), with the radius ``r = WARP_RADIUS D``, ``D`` the
:data:`REACH_QUANTILE` quantile of the samples' distances ``|z_i|`` to the learned goal (about
the demos' starts' distance): the warp spreads over the whole approach, whatever the move's
size, and at the demos' starts ``b`` is about ``exp(-1 / (2 WARP_RADIUS^2))`` (2 %), farther
away 0: there the field is the learned one. At the new goal ``b = 1``:
``p_r - p* = p - p'`` and ``conj(q*) q_r = conj(R q*) q = conj(q') q``, so the regression sees the
pose exactly as the learned goal saw it, and its velocity (linear velocity and chart velocity,
the same in both frames there) carries the learned approach into the new goal. In between it
blends smoothly.

Stability
---------
The stability argument of :mod:`policies.clf.estimator` needs nothing of the regressor but
continuity away from the kernel's truncation and boundedness (the blend at the attractor makes
``f(goal) = 0``); the warped regressor is a composition of the learned one with a smooth map,
so it qualifies. ``V`` is the fitted WSAQFs centred on the new goal (``W_p((p - p') / s_p) +
W_q(chart_{q'}(q) / s_q)``), which keeps every property the proof uses (positive definite,
convex, ``W(t y) <= t^2 W(y)``). Every step of the twist and the proof is then that of the
estimator with ``(p', q')`` for ``(p*, q*)``: the moved model is globally asymptotically stable at
the new goal, ``V`` falls by the guaranteed rate of its level at every Euler step at ``dt``, and
every start in the demos' box scaled by 2 converges within ``certificate_.convergence_time_s``.

The rates are chosen again for the new ``V`` from the model's own samples (their demonstrated
velocities are the regression's targets plus the prior flow there), with the same rule
(:func:`policies.clf.guarantee.choose_rates`), and the moved model is certified again.
"""

from __future__ import annotations

import numpy as np

from policies._chart import (
    angular_velocity_from_chart_velocity,
    quat_from_chart,
)
from policies._move import GoalMove, goal_move, learned_goal
from policies.clf.kernel import Geometry, Move, pack_warp
from se3ds_gym.quaternion import matrix_from_quat
from se3ds_gym.s3 import s3_tangent_basis

__all__ = ["MIN_REACH", "REACH_QUANTILE", "WARP_RADIUS", "GoalMove", "goal_move", "kernel_move"]

#: The warp's radius, in quantiles :data:`REACH_QUANTILE` of the samples' distances to the goal.
WARP_RADIUS = 0.35
REACH_QUANTILE = 0.9
#: Smallest reach, in extents.
MIN_REACH = 0.01


def geometry(p_att, q_att) -> Geometry:
    """The kernel's :class:`~policies.clf.kernel.Geometry` of a goal."""
    c = np.ascontiguousarray
    return Geometry(c(p_att), c(q_att), c(s3_tangent_basis(q_att)), c(matrix_from_quat(q_att)))


def kernel_move(p_att, q_att, move: GoalMove, samples, extent: float) -> Move:
    """The kernel's :class:`~policies.clf.kernel.Move` (the regression's frame and the warp's
    radius, module docstring); ``samples`` (M, 6) the regression's samples, ``extent`` the
    demos' (the radius is at least :data:`MIN_REACH` of it, for samples that crowd the goal)."""
    p0, q0 = learned_goal(p_att, q_att, move)
    reach = float(np.quantile(np.linalg.norm(samples, axis=1), REACH_QUANTILE))
    delta = np.ascontiguousarray(move.delta, dtype=float)
    rotvec = np.ascontiguousarray(move.rotvec, dtype=float)
    radius = WARP_RADIUS * max(reach, MIN_REACH * extent)
    packed = pack_warp(geometry(p_att, q_att), delta, rotvec, radius)
    return Move(geometry(p0, q0), delta, rotvec, radius, packed)


def sample_motion(model):
    """The demonstrated motion at the model's samples, for the new goal: positions relative to
    it, chart points about it, linear velocities and chart velocities about it, (M, 3) each."""
    from policies import _kdtree
    from policies.clf.prior import flow_velocity
    from policies.clf.wide import wide_flow

    s = model.scales_
    move = model.move_
    p0, q0 = (
        (model.attractor_pos_, model.attractor_quat_)
        if move is None
        else learned_goal(model.attractor_pos_, model.attractor_quat_, move)
    )
    z = model.samples_
    pos = z[:, :3] + p0
    quat = quat_from_chart(q0, z[:, 3:] / s.w)
    zd = model.targets_.copy()
    if model.flow_ is not None:
        zd += flow_velocity(model.flow_, s.w, np.ascontiguousarray(pos), np.ascontiguousarray(quat))
    if model.wide_samples_ is not None:
        tree = _kdtree.build(model.wide_samples_, model.wide_values_)
        zd += wide_flow(tree, s.wide_h, model.prior.agreement_power, z)
    omega = angular_velocity_from_chart_velocity(q0, z[:, 3:] / s.w, zd[:, 3:] / s.w)
    return pos, quat, zd[:, :3], omega
