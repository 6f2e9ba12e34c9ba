"""Grip orientations of the tasks: the gripper pointing down, and tilted about world x.

The grip site's z axis is the approach direction and its x axis the direction in which the
fingers close. Every task works with the gripper pointing down (site z along world -z) and
tilts it about world x, which keeps the arm in comfortable postures.
"""

from __future__ import annotations

import numpy as np

from se3ds_gym.quaternion import quat_from_rotvec, quat_multiply

__all__ = [
    "QUAT_DOWN_CLOSING_X_WXYZ",
    "QUAT_DOWN_CLOSING_Y_WXYZ",
    "grip_closing_x",
    "grip_closing_y",
    "tilted_about_world_x",
]

#: Pointing down, fingers closing along world y (a half-turn about (x + y) / sqrt(2): site
#: x = world y, site y = world x). Pouring, BookShelving and PlateMoving hold an object with
#: it (handle, book, rim across y); tilting it about world +x by a positive angle points the
#: fingertips towards +y.
QUAT_DOWN_CLOSING_Y_WXYZ = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])

#: Pointing down, fingers closing along world x (a half-turn about x: site y = world -y).
#: BoxOpening pushes the closed fingers under the lid's lip, which runs along x: the fingers
#: lie side by side along the lip, and their thickness (along site y) stays in the y-z plane
#: of the tilt, where the expert places their upper face just below the lip. Tilting it about
#: world +x by a positive angle points the fingertips towards +y (towards the box).
QUAT_DOWN_CLOSING_X_WXYZ = np.array([0.0, 1.0, 0.0, 0.0])


def tilted_about_world_x(deg: float, quat_down_wxyz: np.ndarray) -> np.ndarray:
    """``quat_down_wxyz`` (4,) rotated by ``deg`` degrees about world +x: (4,) wxyz."""
    return quat_multiply(quat_from_rotvec(np.array([np.deg2rad(deg), 0.0, 0.0])), quat_down_wxyz)


def grip_closing_y(tilt_deg: float) -> np.ndarray:
    """:data:`QUAT_DOWN_CLOSING_Y_WXYZ` tilted by ``tilt_deg`` degrees about world +x: (4,)."""
    return tilted_about_world_x(tilt_deg, QUAT_DOWN_CLOSING_Y_WXYZ)


def grip_closing_x(tilt_deg: float) -> np.ndarray:
    """:data:`QUAT_DOWN_CLOSING_X_WXYZ` tilted by ``tilt_deg`` degrees about world +x: (4,)."""
    return tilted_about_world_x(tilt_deg, QUAT_DOWN_CLOSING_X_WXYZ)
