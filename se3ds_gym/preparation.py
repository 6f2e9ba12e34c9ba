"""The one preprocessing step every estimator's ``fit`` runs: :func:`prepare_demos`.

``prepare_demos`` smooths the demonstrations (optional), brings them to end at their common
goal pose (optional), and computes what the estimators learn from: the goal pose
(:func:`se3ds_gym.demo_attractor` of the prepared demos), the stacked samples and their
forward-difference velocity targets (:func:`se3ds_gym.finite_difference_twist`), and the time
scales. An estimator's ``smoothing_window`` and ``align_attractor`` hyperparameters are passed
through unchanged, so ``prepare_demos(demos, smoothing_window=..., align_attractor=...)`` shows
exactly what ``fit`` sees.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from se3ds_gym.demonstration import Demonstration, check_demos
from se3ds_gym.preprocessing import (
    align_attractors,
    demo_attractor,
    finite_difference_twist,
    smooth_savgol,
)

__all__ = ["PreparedDemos", "prepare_demos"]

#: Polynomial order of the Savitzky-Golay smoothing; windows of at most this many samples
#: leave a demo unsmoothed.
SMOOTHING_POLYORDER = 3


@dataclass(frozen=True)
class PreparedDemos:
    """Demonstrations as an estimator learns from them (the result of :func:`prepare_demos`).

    Attributes
    ----------
    demos : tuple of Demonstration
        The prepared demonstrations (smoothed and aligned as requested; ``twist`` dropped when
        either step ran, otherwise the input demos themselves).
    pos : ndarray, shape (N, 3)
        All samples' positions stacked in demo order, demo unit, ``frame``.
    quat : ndarray, shape (N, 4)
        All samples' orientations wxyz, each demo with its own sign convention.
    lin_vel : ndarray, shape (N, 3)
        Forward-difference linear velocity (demo unit/s, world frame): sample ``i`` gets
        ``(p_{i+1} - p_i) / (t_{i+1} - t_i)``, the last sample of each demo zero (demos end at
        rest).
    ang_vel : ndarray, shape (N, 3)
        Forward-difference angular velocity (rad/s, world frame), the same convention.
    n_samples : tuple of int
        Samples per demo (the stacked arrays split at their cumulative sums).
    attractor_pos : ndarray, shape (3,)
        Goal position, :func:`se3ds_gym.demo_attractor` of the prepared demos.
    attractor_quat : ndarray, shape (4,)
        Goal orientation wxyz, likewise.
    time_scale : float
        Mean demo duration in s.
    dt : float
        Median time step of the demos in s.
    pos_unit, frame : str
        The demos' common position unit and frame.
    smoothing_window : float
        The smoothing window used, s (0: none).
    align_attractor : bool
        Whether the demos were aligned to end at the attractor.
    """

    demos: tuple[Demonstration, ...]
    pos: np.ndarray
    quat: np.ndarray
    lin_vel: np.ndarray
    ang_vel: np.ndarray
    n_samples: tuple[int, ...]
    attractor_pos: np.ndarray
    attractor_quat: np.ndarray
    time_scale: float
    dt: float
    pos_unit: str
    frame: str
    smoothing_window: float
    align_attractor: bool


def check_smoothing_window(value) -> float:
    """``value`` as a float, or ``ValueError`` unless it is a finite number >= 0 (seconds)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value):
        raise ValueError(f"smoothing_window: expected a finite number, got {value!r}")
    if value < 0:
        raise ValueError(f"smoothing_window: expected a number >= 0, got {value!r}")
    return float(value)


def check_align_attractor(value) -> bool:
    """``value`` as a bool, or ``ValueError`` unless it is one."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"align_attractor: expected a bool, got {value!r}")
    return bool(value)


def _smoothed(demo: Demonstration, window_s: float) -> Demonstration:
    """Savitzky-Golay smoothing over ``window_s`` s: the window in samples is rounded at the
    demo's median step, clipped to the demo and made odd; a window of at most
    ``SMOOTHING_POLYORDER`` samples leaves the demo unchanged."""
    if window_s == 0:
        return demo
    w = round(window_s / float(np.median(demo.dt)))
    w = min(w, demo.n_samples if demo.n_samples % 2 else demo.n_samples - 1)
    if w % 2 == 0:
        w -= 1
    if w <= SMOOTHING_POLYORDER:
        return demo
    return smooth_savgol(demo, window_length=w, polyorder=SMOOTHING_POLYORDER)


def prepare_demos(
    demos: Sequence[Demonstration],
    *,
    smoothing_window: float = 0.0,
    align_attractor: bool = False,
) -> PreparedDemos:
    """Smooth and align demonstrations, and compute their goal pose and velocity targets.

    The steps, in order:

    1. With ``smoothing_window > 0``, each demo is smoothed by :func:`se3ds_gym.smooth_savgol`
       (cubic; positions per axis, orientations in a tangent space) over a window of
       ``smoothing_window`` s, in samples ``round(smoothing_window / median step)``, clipped to
       the demo and made odd (a window of 3 samples or fewer leaves the demo as it is).
    2. With ``align_attractor``, :func:`se3ds_gym.align_attractors` with ``ramp=True`` brings
       every demo to end exactly at the common goal pose, by a correction that grows linearly
       from zero at its first sample (start poses are unchanged).
    3. The goal pose is :func:`se3ds_gym.demo_attractor` of the demos so prepared; the
       velocity targets are their forward differences
       (:func:`se3ds_gym.finite_difference_twist`, zero at each demo's last sample).

    With the defaults nothing is changed: the demos are only stacked and differentiated.

    Parameters
    ----------
    demos : sequence of Demonstration
        One or more demonstrations in one position unit and one frame (their own ``twist``,
        if any, is not used).
    smoothing_window : float
        Smoothing window in s (0: no smoothing).
    align_attractor : bool
        Align the demos' ends to the common goal pose.

    Returns
    -------
    PreparedDemos

    Raises
    ------
    ValueError
        Empty input, mixed units or frames, or an invalid option.
    """
    demos = check_demos(demos)
    window = check_smoothing_window(smoothing_window)
    align = check_align_attractor(align_attractor)
    prepared = [_smoothed(d, window) for d in demos]
    if align:
        prepared = align_attractors(prepared, ramp=True)
    twist = np.concatenate([finite_difference_twist(d.t, d.pos, d.quat) for d in prepared])
    p_att, q_att = demo_attractor(prepared)
    return PreparedDemos(
        demos=tuple(prepared),
        pos=np.concatenate([d.pos for d in prepared]),
        quat=np.concatenate([d.quat for d in prepared]),
        lin_vel=np.ascontiguousarray(twist[:, :3]),
        ang_vel=np.ascontiguousarray(twist[:, 3:]),
        n_samples=tuple(d.n_samples for d in prepared),
        attractor_pos=p_att,
        attractor_quat=q_att,
        time_scale=float(np.mean([d.duration for d in prepared])),
        dt=float(np.median(np.concatenate([d.dt for d in demos]))),
        pos_unit=demos[0].pos_unit,
        frame=demos[0].frame,
        smoothing_window=window,
        align_attractor=align,
    )
