"""Synthetic demonstrations for the policy tests (smooth, start and end at rest)."""

from __future__ import annotations

import numpy as np

from se3ds_gym import Demonstration, quat_from_rotvec, quat_multiply


def progress(n: int) -> np.ndarray:
    """Smooth progress 0 -> 1 with zero speed at both ends, shape (n,)."""
    u = np.linspace(0.0, 1.0, n)
    return u * u * (3.0 - 2.0 * u)


def synthetic_demos(
    n_demos: int = 4,
    n_samples: int = 200,
    dt: float = 0.05,
    seed: int = 0,
    *,
    pos_unit: str = "cm",
    angle: float = 1.2,
    flip_sign: bool = False,
) -> list[Demonstration]:
    """Demos that move along a curved path to a common end pose while rotating about a tilted
    axis by ``angle`` rad; starts differ slightly. ``flip_sign`` stores every other demo with
    negated quaternions (the same rotations on the other cover)."""
    rng = np.random.default_rng(seed)
    s = progress(n_samples)[:, None]
    t = dt * np.arange(n_samples)
    p_end = np.array([10.0, -5.0, 20.0])
    q_end = quat_from_rotvec(np.array([0.3, -0.2, 0.1]))
    demos = []
    for i in range(n_demos):
        p0 = p_end + np.array([30.0, 20.0, -10.0]) + rng.normal(scale=1.0, size=3)
        bump = np.array([0.0, 0.0, 8.0]) + rng.normal(scale=0.5, size=3)
        pos = p0 + s * (p_end - p0) + np.sin(np.pi * s) * bump
        axis = np.array([0.2, 0.3, 1.0]) + rng.normal(scale=0.05, size=3)
        axis /= np.linalg.norm(axis)
        rv = (1.0 - s) * angle * axis + np.sin(np.pi * s) * 0.15 * np.array([1.0, 0.0, 0.0])
        quat = quat_multiply(quat_from_rotvec(rv), q_end)
        if flip_sign and i % 2:
            quat = -quat
        demos.append(
            Demonstration(t=t, pos=pos, quat=quat, pos_unit=pos_unit, frame="world", name=f"s{i}")
        )
    return demos


def loop_demos(n_samples: int = 60, duration: float = 2.0) -> list[Demonstration]:
    """Two demos (cm) whose orientation loops 5.5 times around the goal while the position
    closes in: the rotation vector has norm ``0.5 (1 - s)^0.5`` and turns through
    ``pi + 11 pi s`` (the two demos in opposite senses), the position is ``20 (1 - s)^3`` cm
    along x. Few samples per turn: the motion is mostly tangential to the level sets of any
    Lyapunov function."""
    s = np.linspace(0.0, 1.0, n_samples)
    t = s * duration
    out = []
    for i, sense in enumerate((1.0, -1.0)):
        r = 0.5 * np.sqrt(1.0 - s)
        ang = np.pi + 11.0 * np.pi * s
        rv = np.stack([r * np.cos(ang), sense * r * np.sin(ang), 0.0 * s], axis=1)
        pos = np.stack([20.0 * (1.0 - s) ** 3, 0.0 * s, 0.0 * s], axis=1)
        out.append(
            Demonstration(t=t, pos=pos, quat=quat_from_rotvec(rv), pos_unit="cm", name=f"loop{i}")
        )
    return out
