"""The fit of :class:`policies.CLFSE3DS`: its learned state from the demonstrations (the WSAQF
Lyapunov functions, the prior flow, the data-driven scales, the regression's samples and
targets), and the kernel's scalars derived from them. The model is that of
:mod:`policies.clf.estimator`; the constants below are its fixed design choices (how they were
chosen: BENCHMARKS.md, "CLFSE3DS").
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from policies._chart import chart, chart_velocity
from policies.clf.guarantee import Guarantee, bounds, choose_rates, guarantee
from policies.clf.kernel import Scalars
from policies.clf.lyapunov import wsaqf_value_grad
from policies.clf.prior import fit_flow, flow_velocity
from policies.clf.selection import narrow_bandwidth, orientation_scale, select_wide_bandwidth
from policies.clf.wide import fit_wide
from se3ds_gym.preparation import prepare_demos

__all__ = [
    "MAX_LYAPUNOV_SAMPLES",
    "DataScales",
    "count_params",
    "demo_rates",
    "fitted_state",
    "kernel_scalars",
    "level_bounds",
    "model_guarantee",
    "moved_guarantee",
]

#: Samples (strided over the demos) each WSAQF is fitted on.
MAX_LYAPUNOV_SAMPLES = 1000
#: Pull toward the local data, in 1 / (mean demo duration).
PULL = 20.0
#: Pull back toward the data far from it, in 1 / (mean demo duration), and the distance from the
#: nearest sample at which it takes over, in extents.
FAR_PULL = 50.0
FAR_PULL_RADIUS = 0.08
#: The narrow residual is kept whole up to this many bandwidths from the nearest sample and
#: fades over this many more (at most; with the wide term also at most ``RADIUS_SPACING`` /
#: ``WIDTH_SPACING`` local spacings between demos).
RESIDUAL_RADIUS = 1.5
RESIDUAL_WIDTH = 1.0
RADIUS_SPACING = 0.1
WIDTH_SPACING = 0.5
#: Radius of the blend into the contraction at the attractor, as a fraction of the extent.
ORIGIN_RADIUS = 0.01
#: Largest regressor speed per block, in multiples of the largest demonstrated speed.
SPEED_LIMIT = 2.0
#: The blend into the contraction starts at this fraction of pi / 2 (rotations by 153 degrees).
BAND_FRACTION = 0.85
#: The corrected flow is asked to make ``V`` fall this many times faster than the guarantee, so
#: that an Euler step of it usually meets the guarantee without a blend.
CORRECTION_MARGIN = 1.5
#: The contraction's decay per step, ``1 - (1 - kappa_s)^2``, is at least this many times
#: ``c dt``; its gain ``kappa_s / dt`` is at least ``PULL / T`` (a brisk return near the
#: attractor), but ``kappa_s`` at most ``CONTRACTION_STEP``.
SAFE_MARGIN = 1.01
#: How much more the correction weighs a change of the flow's direction than of its speed,
#: where the flow descends V too slowly (0: the closest velocity in the scaled coordinates).
ALONG_FLOW = 100.0
CONTRACTION_STEP = 0.5
#: Beyond this many extents from the attractor (in ``z``) the twist is the contraction at a
#: constant speed (every square in it would overflow far beyond).
FAR_RADIUS = 1e6


class DataScales(NamedTuple):
    """The scales a fit measures on the demonstrations (all > 0 but ``wide_h``).

    Attributes
    ----------
    time_scale : float
        ``T``, the mean demo duration (s).
    dt : float
        The demos' median step (s).
    extent : float
        The bounding box's diagonal (demo units).
    w : float
        Orientation scale, demo units per rad.
    h : float
        Narrow bandwidth (demo units, in ``z``).
    wide_h : float
        Wide bandwidth (demo units; 0: no wide regression).
    spread_pos, spread_quat : float
        RMS of ``p - p*`` (demo units) and of ``chart(q)`` (rad).
    speed_pos, speed_quat : float
        Largest demonstrated speed (demo units / s) and chart speed (1/s).
    """

    time_scale: float
    dt: float
    extent: float
    w: float
    h: float
    wide_h: float
    spread_pos: float
    spread_quat: float
    speed_pos: float
    speed_quat: float


def kernel_scalars(
    scales: DataScales, g: Guarantee, *, has_prior: bool, agreement_power: float
) -> Scalars:
    """The kernel's scalars from the measured scales, the guarantee and the constants above
    (the one place they are derived, at fit and at load)."""
    t, dt, h = scales.time_scale, scales.dt, scales.h
    return Scalars(
        w=scales.w,
        h=h,
        pull=PULL / t,
        origin_radius=ORIGIN_RADIUS * scales.extent,
        speed_pos=SPEED_LIMIT * scales.speed_pos,
        speed_quat=SPEED_LIMIT * scales.speed_quat,
        dt=dt,
        spread_pos=scales.spread_pos,
        spread_quat=scales.spread_quat,
        fade=RESIDUAL_WIDTH * h if has_prior else 0.0,
        flat=RESIDUAL_RADIUS * h if has_prior else 0.0,
        far_pull=FAR_PULL / t,
        far_pull_radius=FAR_PULL_RADIUS * scales.extent,
        wide_h=scales.wide_h,
        agreement_power=agreement_power,
        radius_spacing=RADIUS_SPACING,
        width_spacing=WIDTH_SPACING,
        band=BAND_FRACTION * 0.5 * math.pi,
        log_v_tol=g.log_v_tol,
        level_width=(g.log_v_max - g.log_v_tol) / len(g.rates),
        correction_margin=CORRECTION_MARGIN,
        safe_margin=SAFE_MARGIN,
        contraction=min(PULL / t, CONTRACTION_STEP / dt),
        along_flow=ALONG_FLOW,
        far_radius=FAR_RADIUS * scales.extent,
        far_speed=SPEED_LIMIT * scales.speed_pos,
    )


def level_bounds(scales: DataScales, lyap_pos, lyap_quat, pos_bounds, p_att):
    """``(ln V_tol, ln V_max)`` of a model (:func:`policies.clf.guarantee.bounds`; fit and
    load)."""
    v_tol, v_max = bounds(
        lyapunov_pos=lyap_pos,
        lyapunov_quat=lyap_quat,
        spread_pos=scales.spread_pos,
        spread_quat=scales.spread_quat,
        pos_bounds=pos_bounds,
        attractor_pos=p_att,
    )
    return math.log(v_tol), math.log(v_max)


def model_guarantee(h: dict, scales: DataScales, rates, levels) -> Guarantee:
    """The checked :class:`policies.clf.guarantee.Guarantee` of ``rates`` (fit and load)."""
    return guarantee(
        rates,
        log_v_tol=levels[0],
        log_v_max=levels[1],
        dt=scales.dt,
        horizon_s=h["convergence_horizon"] * scales.time_scale,
    )


def demo_rates(h: dict, scales: DataScales, lyap_pos, lyap_quat, levels, e, x, v, xd):
    """The rates by level chosen from the demonstrated samples (positions ``e`` and charts ``x``
    (N, 3), velocities ``v`` and chart velocities ``xd`` (N, 3);
    :func:`policies.clf.guarantee.choose_rates`)."""
    sp, sq = scales.spread_pos, scales.spread_quat
    vp, gp = wsaqf_value_grad(e / sp, *lyap_pos)
    vq, gq = wsaqf_value_grad(x / sq, *lyap_quat)
    val = vp + vq
    ok = val > 0
    gp, gq = gp / sp, gq / sq
    vdot = np.sum(gp * v, axis=1) + np.sum(gq * xd, axis=1)
    gmg = sp * sp * np.sum(gp * gp, axis=1) + sq * sq * np.sum(gq * gq, axis=1)
    val, vdot, gmg = val[ok], vdot[ok], gmg[ok]
    return choose_rates(
        np.log(val),
        -vdot / val,
        val * val / np.maximum(gmg, 1e-300),
        margin=CORRECTION_MARGIN,
        log_v_tol=levels[0],
        log_v_max=levels[1],
        horizon_s=h["convergence_horizon"] * scales.time_scale,
        dt=scales.dt,
        time_scale=scales.time_scale,
    )


def moved_guarantee(h: dict, state: dict, model) -> Guarantee:
    """The guarantee of a model moved to the goal in ``state`` (:mod:`policies.clf.move`): the
    levels of the new ``V`` and rates chosen from the model's samples for it."""
    from policies._chart import chart_velocity_from_angular_velocity
    from policies.clf.move import sample_motion

    p_att, q_att = state["attractor_pos_"], state["attractor_quat_"]
    scales = state["scales_"]
    levels = level_bounds(
        scales, state["lyapunov_pos_"], state["lyapunov_quat_"], state["pos_bounds_"], p_att
    )
    pos, quat, v, omega = sample_motion(model)
    x = chart(q_att, quat)
    xd = chart_velocity_from_angular_velocity(q_att, x, omega)
    rates = demo_rates(
        h, scales, state["lyapunov_pos_"], state["lyapunov_quat_"], levels, pos - p_att, x, v, xd
    )
    return model_guarantee(h, scales, rates, levels)


def fitted_state(h: dict, demos) -> dict:
    """The learned state (attribute name -> value, without ``certificate_``) of a
    :class:`policies.CLFSE3DS` with validated hyperparameters ``h`` fitted on ``demos``.

    Raises
    ------
    ValueError
        Demos whose positions span no extent, or a horizon the demos' step cannot follow.
    se3ds_gym.SolverError
        The prior's convex programs failed.
    """
    prep = prepare_demos(
        demos, smoothing_window=h["smoothing_window"], align_attractor=h["align_attractor"]
    )
    p_att, q_att = prep.attractor_pos, prep.attractor_quat
    e = prep.pos - p_att
    x = chart(q_att, prep.quat)
    xd = np.concatenate([chart_velocity(q_att, d.quat, d.t) for d in prep.demos])
    v = prep.lin_vel
    extent = float(np.linalg.norm(prep.pos.max(axis=0) - prep.pos.min(axis=0)))
    if not extent > 0:
        raise ValueError("demos: the positions span no extent (every sample at one point)")
    demo_id = np.repeat(np.arange(len(prep.n_samples)), prep.n_samples)
    s_p = max(float(np.sqrt(np.mean(e**2))), 1e-12 * extent)
    s_q = max(float(np.sqrt(np.mean(x**2))), 1e-12)
    # the Lyapunov functions
    stride = max(1, int(np.ceil(len(e) / MAX_LYAPUNOV_SAMPLES)))
    lyap, objective = {}, {}
    for name, yb, vb, sb in (("pos", e, v, s_p), ("quat", x, xd, s_q)):
        lyap[name], objective[name] = h["lyapunov"].fit_block(
            yb[::stride] / sb, vb[::stride] / sb, random_state=h["random_state"]
        )
    # the prior flow
    prior_h = h["prior"]
    flow = None
    if prior_h is not None:
        flow = fit_flow(
            demos, smoothing_window=h["smoothing_window"], align_attractor=h["align_attractor"],
            random_state=h["random_state"], attractor=(p_att, q_att),
        )  # fmt: skip
    # the orientation scale and the narrow regression's samples
    if h["orientation_scale"] == "auto":
        paths = [
            (np.linalg.norm(np.diff(d.pos, axis=0), axis=1).sum(),
             np.linalg.norm(np.diff(chart(q_att, d.quat), axis=0), axis=1).sum())
            for d in prep.demos
        ]  # fmt: skip
        w = orientation_scale(*zip(*paths, strict=True), extent=extent)
    else:
        w = h["orientation_scale"] * extent
    keep = np.unique(np.linspace(0, len(e) - 1, min(len(e), h["max_samples"])).round().astype(int))
    z_all = np.concatenate([e, w * x], axis=1)
    zd_all = np.concatenate([v, w * xd], axis=1)
    bw = (
        narrow_bandwidth(z_all[keep], demo_id[keep])
        if h["bandwidth"] == "auto"
        else h["bandwidth"] * extent
    )
    z, targets = z_all[keep], zd_all[keep]
    if flow is not None:
        targets = targets - flow_velocity(
            flow, w, np.ascontiguousarray(prep.pos[keep]), np.ascontiguousarray(prep.quat[keep])
        )
    # the wide regression of the flow's residual
    wide_z, wide_v, spacing, wide_h, sel = None, None, None, 0.0, None
    if prior_h is not None and prior_h["wide_bandwidth"] is not None:
        power = prior_h["agreement_power"]
        if prior_h["wide_bandwidth"] == "auto":
            n = len(e)
            sub = np.unique(np.linspace(0, n - 1, min(n, prior_h["max_wide_samples"])).round())
            sub = sub.astype(int)
            residual = zd_all[sub] - flow_velocity(
                flow, w, np.ascontiguousarray(prep.pos[sub]), np.ascontiguousarray(prep.quat[sub])
            )
            sel = select_wide_bandwidth(
                z_all[sub], residual, demo_id[sub], extent=extent, power=power
            )
            wide_h = sel.wide_bandwidth
        else:
            wide_h = prior_h["wide_bandwidth"] * extent
        wide_z, wide_v, spacing, at_keep = fit_wide(
            flow, prep, z_all, zd_all, keep, w=w, bandwidth=wide_h, power=power,
            n_samples=prior_h["max_wide_samples"],
            gains=(1.0, 1.0) if sel is None else tuple(sel.gains),
        )  # fmt: skip
        targets = targets - at_keep
    scales = DataScales(
        time_scale=float(prep.time_scale),
        dt=float(prep.dt),
        extent=extent,
        w=float(w),
        h=float(bw),
        wide_h=float(wide_h),
        spread_pos=s_p,
        spread_quat=s_q,
        speed_pos=max(float(np.linalg.norm(v, axis=1).max()), 1e-12 * extent / prep.time_scale),
        speed_quat=max(float(np.linalg.norm(xd, axis=1).max()), 1e-12 / prep.time_scale),
    )
    pos_bounds = np.stack([prep.pos.min(axis=0), prep.pos.max(axis=0)])
    levels = level_bounds(scales, lyap["pos"], lyap["quat"], pos_bounds, p_att)
    rates = demo_rates(h, scales, lyap["pos"], lyap["quat"], levels, e, x, v, xd)
    g = model_guarantee(h, scales, rates, levels)
    state = {
        "attractor_pos_": p_att,
        "attractor_quat_": q_att,
        "samples_": np.ascontiguousarray(z),
        "targets_": np.ascontiguousarray(targets),
        "flow_": flow,
        "wide_samples_": wide_z,
        "wide_values_": wide_v,
        "spacing_": spacing,
        "lyapunov_pos_": lyap["pos"],
        "lyapunov_quat_": lyap["quat"],
        "lyapunov_objective_": objective,
        "scales_": scales,
        "selection_": sel,
        "guarantee_": g,
        "pos_bounds_": pos_bounds,
        "move_": None,
        "pos_unit_": prep.pos_unit,
        "frame_": prep.frame,
    }
    state["n_params_"] = count_params(state)
    return state


def count_params(state: dict) -> int:
    """Learned numbers of a model: the samples and targets, the WSAQFs, the wide term's arrays,
    the prior flow's parameters and the measured scales."""
    n = state["samples_"].size + state["targets_"].size + len(DataScales._fields)
    n += sum(a.size for b in ("lyapunov_pos_", "lyapunov_quat_") for a in state[b])
    n += state["guarantee_"].rates.size
    if state["flow_"] is not None:
        n += state["flow_"].n_params_
    if state["wide_samples_"] is not None:
        n += state["wide_samples_"].size + state["wide_values_"].size + state["spacing_"].size
    if state.get("move_") is not None:
        n += 6
    return int(n)
