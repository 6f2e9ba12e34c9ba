"""Composable preprocessing steps for demonstrations.

Each step takes demonstrations and returns new ones, so a pipeline is visible in the calling
code, e.g. (on the demos shipped for ``se3ds_gym/Pouring-v0``):

>>> from se3ds_gym import align_attractors, smooth_savgol, trim_stationary, with_velocities
>>> from se3ds_gym.envs import load_default_demos
>>> demos = load_default_demos("se3ds_gym/Pouring-v0")
>>> demos = [smooth_savgol(d) for d in demos]
>>> demos = align_attractors([trim_stationary(d) for d in demos])
>>> demos = [with_velocities(d) for d in demos]
>>> len(demos), demos[0].twist.shape[1]  # twist [v (m/s), omega (rad/s)] per sample
(6, 6)

The estimators' ``fit`` runs exactly one of these pipelines, :func:`se3ds_gym.prepare_demos`
(smoothing and alignment as the estimator's hyperparameters say), and nothing else.
:func:`demo_attractor` is the one definition of a task's goal pose.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.signal import savgol_filter

from se3ds_gym.demonstration import Demonstration, check_demos
from se3ds_gym.kinematics import angular_velocity_world
from se3ds_gym.quaternion import quat_conjugate, quat_multiply
from se3ds_gym.s3 import s3_exp, s3_frechet_mean, s3_interpolate, s3_log

__all__ = [
    "align_attractors",
    "demo_attractor",
    "finite_difference_twist",
    "resample",
    "smooth_savgol",
    "trim_stationary",
    "with_velocities",
]

_SCHEMES = ("forward", "central")


def finite_difference_twist(t, pos, quat, scheme: str = "forward"):
    """World-frame twist (N, 6) ``[v, omega]`` of a sampled pose trajectory.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Timestamps in s, strictly increasing.
    pos : ndarray, shape (N, 3)
        Positions (unit u); ``v`` is in u/s.
    quat : ndarray, shape (N, 4)
        Orientations wxyz; ``omega`` is world frame in rad/s.
    scheme : {"forward", "central"}
        ``"forward"``: sample i gets the constant twist that moves it to sample i + 1 in
        ``t[i+1] - t[i]``, so integrating it with :func:`se3ds_gym.kinematics.integrate_pose`
        reproduces the samples exactly; the last sample (no successor) gets zero twist, the
        state at which a demonstration ends at rest. ``"central"``: second-order differences
        over ``[i - 1, i + 1]``, one-sided at both ends.
    """
    if scheme not in _SCHEMES:
        raise ValueError(f'Invalid scheme "{scheme}". Must be one of {_SCHEMES}')
    n = t.shape[0]
    twist = np.zeros((n, 6))
    if scheme == "forward":
        dt = np.diff(t)
        twist[:-1, :3] = np.diff(pos, axis=0) / dt[:, None]
        twist[:-1, 3:] = angular_velocity_world(quat[:-1], quat[1:], dt)
        return twist
    if n == 2:
        return finite_difference_twist(t, pos, quat, "forward")
    twist[:, :3] = np.gradient(pos, t, axis=0, edge_order=1)
    lo = np.r_[0, np.arange(n - 2), n - 2]
    hi = np.r_[1, np.arange(2, n), n - 1]
    twist[:, 3:] = angular_velocity_world(quat[lo], quat[hi], t[hi] - t[lo])
    return twist


def with_velocities(demo: Demonstration, scheme: str = "forward") -> Demonstration:
    """``demo`` with ``twist`` replaced by :func:`finite_difference_twist` of its samples."""
    return demo.replace(twist=finite_difference_twist(demo.t, demo.pos, demo.quat, scheme))


def smooth_savgol(
    demo: Demonstration, window_length: int = 21, polyorder: int = 3
) -> Demonstration:
    """Savitzky-Golay smoothing of positions and orientations.

    Positions are filtered per axis. Orientations are filtered in the tangent space at the
    demo's Frechet mean orientation (``log``, filter, ``exp``), which keeps them on S^3 and is
    exact for the slowly rotating paths of demonstrations (tangent-space rotations below pi).
    ``twist`` is dropped (recompute it with :func:`with_velocities`). ``window_length`` is in
    samples, clipped to the largest odd number <= N.
    """
    n = demo.n_samples
    w = min(window_length, n if n % 2 else n - 1)
    if w <= polyorder:
        raise ValueError(
            f"smooth_savgol: window_length {w} (after clipping to N = {n}) must exceed "
            f"polyorder {polyorder}"
        )
    pos = savgol_filter(demo.pos, w, polyorder, axis=0, mode="interp")
    mu = s3_frechet_mean(demo.quat).mean
    tang = savgol_filter(s3_log(mu, demo.quat), w, polyorder, axis=0, mode="interp")
    tang -= (tang @ mu)[:, None] * mu  # stay in T_mu S^3
    return demo.replace(pos=pos, quat=s3_exp(mu, tang), twist=None)


def trim_stationary(
    demo: Demonstration, threshold_fraction: float = 0.02, min_samples: int = 2
) -> Demonstration:
    """Drop the stationary head and tail of a demonstration.

    A sample is stationary when both its linear and angular speeds (forward differences) are
    below ``threshold_fraction`` times the demo's peak linear and angular speeds. The threshold
    is relative so that it does not depend on the unit or the task. Leading and trailing runs
    of stationary samples are removed; the last removed head sample and the first removed tail
    sample are kept so the trimmed path starts and ends where the motion does. ``twist`` is
    sliced along with the samples.
    """
    if not 0.0 <= threshold_fraction < 1.0:
        raise ValueError(f"threshold_fraction must be in [0, 1), got {threshold_fraction}")
    tw = finite_difference_twist(demo.t, demo.pos, demo.quat, "forward")[:-1]
    lin = np.linalg.norm(tw[:, :3], axis=1)
    ang = np.linalg.norm(tw[:, 3:], axis=1)
    moving = (lin > threshold_fraction * lin.max()) | (ang > threshold_fraction * ang.max())
    if not np.any(moving):
        return demo
    first = int(np.argmax(moving))
    last = int(len(moving) - 1 - np.argmax(moving[::-1])) + 1  # sample index after last move
    if last - first + 1 < min_samples:
        return demo
    sl = slice(first, last + 1)
    return demo.replace(
        t=demo.t[sl],
        pos=demo.pos[sl],
        quat=demo.quat[sl],
        twist=None if demo.twist is None else demo.twist[sl],
    )


def resample(demo: Demonstration, n_samples: int | None = None, dt: float | None = None):
    """Resample at uniform times over ``[t[0], t[-1]]``: give exactly one of ``n_samples``
    (>= 2) or ``dt`` (s, > 0). Positions are interpolated linearly, orientations along
    geodesics (slerp). ``twist`` is dropped (recompute it)."""
    if (n_samples is None) == (dt is None):
        raise ValueError("resample: give exactly one of n_samples or dt")
    if dt is not None:
        if not dt > 0:
            raise ValueError(f"resample: dt must be > 0, got {dt}")
        n_samples = int(np.floor(demo.duration / dt + 1e-9)) + 1
        t_new = demo.t[0] + dt * np.arange(n_samples)
    else:
        if n_samples < 2:
            raise ValueError(f"resample: n_samples must be >= 2, got {n_samples}")
        t_new = np.linspace(demo.t[0], demo.t[-1], n_samples)
    idx = np.clip(np.searchsorted(demo.t, t_new, side="right") - 1, 0, demo.n_samples - 2)
    s = (t_new - demo.t[idx]) / (demo.t[idx + 1] - demo.t[idx])
    pos = demo.pos[idx] + s[:, None] * (demo.pos[idx + 1] - demo.pos[idx])
    quat = s3_interpolate(demo.quat[idx], demo.quat[idx + 1], s)
    return demo.replace(t=t_new, pos=pos, quat=quat, twist=None)


def demo_attractor(demos: Sequence[Demonstration]) -> tuple[np.ndarray, np.ndarray]:
    """The demonstrations' common goal pose: mean end position, Frechet mean end orientation.

    Parameters
    ----------
    demos : sequence of Demonstration
        One or more demonstrations (not re-validated).

    Returns
    -------
    pos_att : ndarray, shape (3,)
        Mean of the end positions, in the demos' unit and frame.
    quat_att : ndarray, shape (4,)
        wxyz: the Frechet mean (:func:`se3ds_gym.s3_frechet_mean`) of the end orientations
        after putting them on the hemisphere of the first demo's end orientation.
    """
    ends_q = _end_quats(demos)
    return np.mean([d.pos[-1] for d in demos], axis=0), s3_frechet_mean(ends_q).mean


def _end_quats(demos) -> np.ndarray:
    """End orientations (D, 4) wxyz, each on the hemisphere of the first one."""
    ends_q = np.stack([d.quat[-1] for d in demos])
    return np.where((ends_q @ ends_q[0] < 0)[:, None], -ends_q, ends_q)


def align_attractors(demos: Sequence[Demonstration], *, ramp: bool = False) -> list[Demonstration]:
    """Make all demonstrations end at one common pose.

    The common end pose is :func:`demo_attractor` (mean end position, Frechet mean end
    orientation on the hemisphere of the first demo's end orientation). Each demo is
    translated by ``p_att - p_end`` and its orientations are rotated in the world frame by
    ``r = q_att * conj(q_end)`` (``q <- r * q``).

    With ``ramp=True`` the correction grows linearly in time from zero at the first sample to
    the full correction at the last (translation ``s(t) (p_att - p_end)``, rotation
    ``r^s(t)``), so start poses are unchanged.

    Each demo keeps its own quaternion sign convention (a demo that ended on the other
    hemisphere ends at ``-q_att``, the same rotation). ``twist`` is dropped (recompute it).
    """
    demos = check_demos(demos)
    ends_q = _end_quats(demos)
    p_att, q_att = demo_attractor(demos)
    out = []
    for d, q_end in zip(demos, ends_q, strict=True):
        r = quat_multiply(q_att, quat_conjugate(q_end))
        if r[0] < 0:
            r = -r
        if ramp:
            s = (d.t - d.t[0]) / d.duration
        else:
            s = np.ones(d.n_samples)
        ident = np.array([1.0, 0.0, 0.0, 0.0])
        r_t = s3_interpolate(ident, r, s)
        quat = quat_multiply(r_t, d.quat)
        pos = d.pos + s[:, None] * (p_att - d.pos[-1])
        out.append(d.replace(pos=pos, quat=quat, twist=None))
    return out
