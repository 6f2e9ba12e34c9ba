"""From demonstrations to the NODE baseline's training data: preparation, the normalised 6-D
states (:mod:`baselines._node_state`) and the windows of :class:`baselines._node_torch.WindowData`.
"""

from __future__ import annotations

import warnings

import numpy as np

from baselines._node_params import ORI_STD_MIN, POS_SCALE_FLOOR, POS_SCALE_MIN_M, UNIFORM_DT_TOL
from baselines._node_state import log_coordinates, state_from_pose
from baselines._node_torch import WindowData
from se3ds_gym.demonstration import POS_UNITS
from se3ds_gym.preparation import PreparedDemos, prepare_demos

__all__ = ["training_data"]


def training_data(demos, params: dict) -> tuple[WindowData, dict, PreparedDemos]:
    """The training windows, the state normalisation and the prepared demos of a fit.

    Parameters
    ----------
    demos : list of Demonstration
        Validated demos (one unit and frame).
    params : dict
        Validated hyperparameters (:func:`baselines._node_params.checked_params`).

    Returns
    -------
    data : WindowData
        The demos' normalised states (float32) and time bases; ``data.window`` is the window
        length used (shortened, with a warning, to the shortest demo).
    norm : dict
        ``pos_mean``, ``pos_scale``, ``quat_att``, ``ori_mean``, ``ori_std``: the keyword
        arguments of :func:`baselines._node_state.state_from_pose`.
    prep : PreparedDemos
        :func:`se3ds_gym.prepare_demos` of ``demos`` with the policy's ``smoothing_window``
        and ``align_attractor``.

    Raises
    ------
    ValueError
        A demo that is not uniformly sampled.
    """
    periods = []
    for i, d in enumerate(demos):
        dt = d.dt
        spread = float(np.max(np.abs(dt - dt.mean())) / dt.mean())
        if spread > UNIFORM_DT_TOL:
            raise ValueError(
                f"demos[{i}] ({d.name!r}): NODEPolicy needs uniformly sampled demos, but its "
                f"sample periods vary by {100 * spread:.3g} % of their mean (tolerance "
                f"{100 * UNIFORM_DT_TOL:g} %); resample it first "
                "(se3ds_gym.resample(demo, dt=...))"
            )
        periods.append(float(d.duration / (d.n_samples - 1)))
    window = min(params["window"], min(d.n_samples for d in demos))
    if window < params["window"]:
        warnings.warn(
            f"NODEPolicy: window shortened from {params['window']} to {window} samples "
            "(the shortest demo)",
            UserWarning,
            stacklevel=3,
        )

    prep = prepare_demos(
        demos,
        smoothing_window=params["smoothing_window"],
        align_attractor=params["align_attractor"],
    )
    demos = list(prep.demos)

    # Normalisation of the state.
    pos_all = prep.pos
    pos_mean = pos_all.mean(axis=0)
    std = pos_all.std(axis=0)
    min_scale = POS_SCALE_MIN_M / POS_UNITS[prep.pos_unit]
    pos_scale = np.maximum(std, max(POS_SCALE_FLOOR * std.max(), min_scale))
    quat_att = prep.attractor_quat
    if params["ori_scale"] == "auto":
        u = np.concatenate([log_coordinates(d.quat, quat_att) for d in demos])
        ori_mean = np.zeros(3)
        ori_std = np.full(3, max(float(np.sqrt(np.mean(u**2))), ORI_STD_MIN))
    else:
        ori_mean = np.zeros(3)
        ori_std = np.full(3, 1.0 / float(params["ori_scale"]))
    time_scale = prep.time_scale
    norm = {
        "pos_mean": pos_mean,
        "pos_scale": pos_scale,
        "quat_att": quat_att,
        "ori_mean": ori_mean,
        "ori_std": ori_std,
    }
    states = [state_from_pose(d.pos, d.quat, **norm).astype(np.float32) for d in demos]
    period = np.asarray(periods)
    data = WindowData(
        states=states,
        period=period,
        tau0=[((d.t - d.t[0]) / time_scale).astype(np.float32) for d in demos],
        tau_rate=period / time_scale,
        window=window,
    )
    return data, norm, prep
