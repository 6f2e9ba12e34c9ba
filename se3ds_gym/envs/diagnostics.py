"""How faithfully an env executes a commanded twist (used by the tests and the benchmarks)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from se3ds_gym.envs.reference import quat_rotvec_world

__all__ = ["TrackingResult", "measure_twist_tracking"]


@dataclass(frozen=True)
class TrackingResult:
    """A constant twist held for some time, measured at the grip site.

    Attributes
    ----------
    commanded : ndarray, shape (6,)
        Commanded displacement ``[dp (m), drot (rad)]`` (twist times duration), world frame.
    achieved : ndarray, shape (6,)
        Measured displacement at the end of the command: position change (m) and rotation
        vector of ``q_end q_start^-1`` (rad), world frame.
    rel_error : float
        ``(achieved - commanded) / |commanded|`` along the commanded direction.
    cross_pos_m : float
        Largest position drift (m) off the commanded line at any step (for a pure rotation:
        the largest position change).
    cross_rot_rad : float
        Largest rotation drift (rad) off the commanded axis at any step (for a pure
        translation: the largest rotation).
    lag_s : float
        Steady-state lag: mean over the second half of the command of
        ``(commanded(t) - achieved(t)) / speed`` along the commanded direction, in s.
    """

    commanded: np.ndarray
    achieved: np.ndarray
    rel_error: float
    cross_pos_m: float
    cross_rot_rad: float
    lag_s: float


def measure_twist_tracking(env, twist, duration_s: float, *, seed=0, options=None):
    """Reset ``env``, hold ``twist`` for ``duration_s`` s and measure what the hand did.

    Parameters
    ----------
    env : gymnasium.Env
        A se3ds_gym env (wrapped or not).
    twist : array_like, shape (6,)
        ``[v (m/s), omega (rad/s)]``, world frame; either the linear or the angular part must
        be zero.
    duration_s : float
        Multiple of the env's control period.
    seed, options
        Passed to ``reset``.
    """
    twist = np.asarray(twist, dtype=np.float64)
    lin, ang = twist[:3], twist[3:]
    if np.any(lin) == np.any(ang):
        raise ValueError(f"twist: expected a pure translation or a pure rotation, got {twist}")
    obs, _ = env.reset(seed=seed, options=options)
    dt = env.unwrapped.dt
    n = round(duration_s / dt)
    p0, q0 = obs["eef_pos"], obs["eef_quat"]
    disp = np.empty((n, 6))
    for k in range(n):
        obs, *_ = env.step(twist)
        disp[k, :3] = obs["eef_pos"] - p0
        disp[k, 3:] = quat_rotvec_world(obs["eef_quat"], q0)
    commanded = twist * (n * dt)
    main = slice(0, 3) if np.any(lin) else slice(3, 6)
    other = slice(3, 6) if np.any(lin) else slice(0, 3)
    speed = float(np.linalg.norm(twist[main]))
    u = twist[main] / speed
    along = disp[:, main] @ u
    off_main = disp[:, main] - along[:, None] * u
    off_main_norm = np.linalg.norm(off_main, axis=1)
    other_norm = np.linalg.norm(disp[:, other], axis=1)
    t = dt * np.arange(1, n + 1)
    lag = float(np.mean((speed * t - along)[n // 2 :] / speed))
    cross_pos = float(np.max(off_main_norm if np.any(lin) else other_norm))
    cross_rot = float(np.max(other_norm if np.any(lin) else off_main_norm))
    return TrackingResult(
        commanded=commanded,
        achieved=disp[-1],
        rel_error=float((along[-1] - speed * n * dt) / (speed * n * dt)),
        cross_pos_m=cross_pos,
        cross_rot_rad=cross_rot,
        lag_s=lag,
    )
