"""Single-pose orientation conversions with MuJoCo's C helpers (they run at every step)."""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["quat_wxyz_from_mat", "rotvec_from_quat_wxyz"]


def quat_wxyz_from_mat(mat9) -> np.ndarray:
    """Unit quaternion (4,) wxyz, ``w >= 0``, of a row-major rotation matrix (9,)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, mat9)
    return -q if q[0] < 0.0 else q


def rotvec_from_quat_wxyz(q) -> np.ndarray:
    """Rotation vector (3,) rad of one quaternion (4,) wxyz (the shorter rotation)."""
    out = np.empty(3)
    mujoco.mju_quat2Vel(out, q, 1.0)
    return out
