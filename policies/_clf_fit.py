"""The fit of :class:`policies.CLFSE3DS`: its learned state from the demonstrations (the
WSAQF Lyapunov functions, the prior flows and the regression's samples, targets and kernel
scalars), before the certificate. The model is that of :mod:`policies.clf_se3ds`."""

from __future__ import annotations

import numpy as np

from policies._chart import chart, chart_velocity
from policies._clf_prior import fit_prior, prior_velocity
from policies._clf_wide import fit_wide
from policies._wsaqf import fit_wsaqf
from se3ds_gym.preparation import prepare_demos

__all__ = ["MAX_LYAPUNOV_SAMPLES", "fitted_state"]

#: Samples (strided over the demos) each WSAQF is fitted on.
MAX_LYAPUNOV_SAMPLES = 1000


def fitted_state(est, h: dict, demos) -> dict:
    """The learned state (attribute name -> value, without ``certificate_``) of the
    :class:`policies.CLFSE3DS` ``est`` with validated hyperparameters ``h`` fitted on ``demos``.

    Raises
    ------
    ValueError
        Empty input, mixed units or frames, or demos whose positions span no extent.
    se3ds_gym.SolverError
        The prior's convex programs failed.
    """
    prep = prepare_demos(
        demos, smoothing_window=est.smoothing_window, align_attractor=est.align_attractor
    )
    p_att, q_att = prep.attractor_pos, prep.attractor_quat
    e = prep.pos - p_att
    x = chart(q_att, prep.quat)
    xd = np.concatenate([chart_velocity(q_att, d.quat, d.t) for d in prep.demos])
    v = prep.lin_vel
    extent = float(np.linalg.norm(prep.pos.max(axis=0) - prep.pos.min(axis=0)))
    if extent <= 0:
        raise ValueError("demos: the positions span no extent (every sample at one point)")
    w = h["orientation_scale"] * extent
    bw = h["bandwidth"] * extent
    t_scale = prep.time_scale
    s_p = max(float(np.sqrt(np.mean(e**2))), 1e-12)
    s_q = max(float(np.sqrt(np.mean(x**2))), 1e-12)
    stride = max(1, int(np.ceil(len(e) / MAX_LYAPUNOV_SAMPLES)))
    fits = {}
    for name, yb, vb, sb in (("pos", e, v, s_p), ("quat", x, xd, s_q)):
        p0, p, mu, obj = fit_wsaqf(
            yb[::stride] / sb,
            vb[::stride] / sb,
            n_terms=h["n_terms"],
            max_iter=h["max_iter"],
            random_state=est.random_state,
        )
        fits[name] = ({"P0": p0, "P": p, "mu": mu}, obj)
    keep = np.unique(np.linspace(0, len(e) - 1, min(len(e), h["max_samples"])).round().astype(int))
    z_all = np.concatenate([e, w * x], axis=1)
    zd_all = np.concatenate([v, w * xd], axis=1)
    z, zd = z_all[keep], zd_all[keep]
    prior, fade, flat = None, 0.0, 0.0
    wide_z, wide_v, spacing, wide_prm = None, None, None, [0.0, 0.0, 0.0, 0.0]
    if est.prior != "none":
        prior = fit_prior(
            demos,
            smoothing_window=est.smoothing_window,
            align_attractor=est.align_attractor,
            random_state=est.random_state,
            attractor=(p_att, q_att),
        )
        pk, qk = np.ascontiguousarray(prep.pos[keep]), np.ascontiguousarray(prep.quat[keep])
        zd = zd - prior_velocity(prior, q_att, w, pk, qk)
        fade = h["residual_width"] * bw
        flat = h["residual_radius"] * bw
    if est.prior == "se3lpvds-wide":
        wide_prm = [h["prior_bandwidth"] * extent, h["agreement_power"]]
        wide_prm += [h["radius_spacing"], h["width_spacing"]]
        wide_z, wide_v, spacing, at_keep = fit_wide(
            prior, prep, z_all, zd_all, keep, q_att=q_att, w=w, bandwidth=wide_prm[0],
            power=wide_prm[1], n_samples=h["prior_samples"],
        )  # fmt: skip
        zd = zd - at_keep
    params = np.array(
        [
            w,
            bw,
            h["pull"] / t_scale,
            h["origin_radius"] * extent,
            h["speed_limit"] * max(float(np.linalg.norm(v, axis=1).max()), 1e-12),
            h["speed_limit"] * max(float(np.linalg.norm(xd, axis=1).max()), 1e-12),
            h["rate"] / t_scale,
            h["far_rate"] / t_scale,
            h["far_scale"] * bw,
            h["band_fraction"] * np.pi / 2.0,
            prep.dt,
            float(h["n_halvings"]),
            s_p,
            s_q,
            fade,
            flat,
            h["uphill_rate"] / t_scale,
            h["far_pull"] / t_scale,
            h["far_pull_radius"] * bw,
            float(est.correction == "joint"),
            *wide_prm,
        ]
    )
    state = {
        "attractor_pos_": p_att,
        "attractor_quat_": q_att,
        "samples_": np.ascontiguousarray(z),
        "velocities_": np.ascontiguousarray(zd),
        "prior_": prior,
        "wide_samples_": wide_z,
        "wide_values_": wide_v,
        "spacing_": spacing,
        "lyapunov_pos_": fits["pos"][0],
        "lyapunov_quat_": fits["quat"][0],
        "lyapunov_objective_": {"pos": fits["pos"][1], "quat": fits["quat"][1]},
        "params_": params,
        "time_scale_": t_scale,
        "dt_": prep.dt,
        "pos_bounds_": np.stack([prep.pos.min(axis=0), prep.pos.max(axis=0)]),
        "pos_unit_": prep.pos_unit,
        "frame_": prep.frame,
    }
    state["n_params_"] = int(
        state["samples_"].size + state["velocities_"].size
        + sum(a.size for b in ("lyapunov_pos_", "lyapunov_quat_") for a in state[b].values())
        + (0 if prior is None else prior.n_params_)
        + (0 if wide_z is None else wide_z.size + wide_v.size + spacing.size)
    )  # fmt: skip
    return state
