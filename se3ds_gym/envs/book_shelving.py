"""BookShelving: turn a held book from lying flat to upright and lower it into a shelf slot."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from se3ds_gym.envs._grip import QUAT_DOWN_CLOSING_Y_WXYZ, grip_closing_y
from se3ds_gym.envs._scene import TABLE_TOP_Z
from se3ds_gym.envs.experts import Keyframe
from se3ds_gym.envs.twist_env import TwistPandaEnv
from se3ds_gym.quaternion import matrix_from_quat

__all__ = ["BookShelvingEnv"]

# Book (its body frame: origin at the centre; x along the width, y across the thickness,
# z along the height, spine side up), m.
_BOOK_HALF = (0.07, 0.015, 0.10)
_BOOK_MASS = 0.3
# Shelf on the table (fixed): a base board and three dividers across y; the slot between the
# first two is the target, the second slot holds another book. Its front (-y) face is open.
_SHELF_X = -0.05
_SLOT_Y = 0.12  # centre of the target slot
_SLOT_GAP = 0.055  # free space between the dividers (along y)
_SLOT_LEN = 0.20  # length of the dividers (along x)
_DIVIDER_THICK = 0.01
_DIVIDER_H = 0.12  # above the base board
_BASE_THICK = 0.015
_FLOOR_Z = TABLE_TOP_Z + _BASE_THICK  # top of the base board = floor of the slot
_UPRIGHT_MAX_RAD = np.deg2rad(15.0)
# Slack (m) on the slot bounds for contact penetration.
_SLOT_TOL = 0.003

# The book's frame in the grip-site frame (site z is the approach direction, site x the
# fingers' closing direction): the fingers hold the middle of the top edge, which is 25 mm
# above the fingertips' plane (below the hand); the book hangs upright when the gripper
# points down. The fingers' inner faces are 2 mm clear of the 30 mm thick book.
_BOOK_IN_EEF_POS = (0.0, 0.0, _BOOK_HALF[2] - 0.025)
# Book x = site y, book y = site x, book z = -site z.
_BOOK_IN_EEF_QUAT = tuple(QUAT_DOWN_CLOSING_Y_WXYZ)
_GRIPPER_CLOSURE = 1.0 - (_BOOK_HALF[1] + 0.002) / 0.02


class BookShelvingEnv(TwistPandaEnv):
    """Put a held book upright into a slot of a shelf on the table.

    The gripper holds a book (14 x 3 x 20 cm, 0.3 kg) by the middle of its top edge. At the
    start the gripper points sideways (towards +y, tilted 90 degrees from pointing down about
    the world x axis), so the book lies flat in front of the fingers, 20-30 cm above the
    table. A shelf stands at a fixed place on the table: a base board and three dividers
    across y, 12 cm tall and 20 cm long; the target slot between the first two is 5.5 cm wide
    (the book has 1.25 cm of play on either side), the second one holds another book. The
    book has to be turned upright (by about 90 degrees about the world x axis) while it is
    carried over the slot, then lowered into it.

    **Why a position-only policy cannot succeed.** A policy that commands only the linear
    velocity keeps the start orientation (the OSC holds it; the default start orientations
    are within 0.15 rad of the nominal one), so the book stays within about 9 degrees of
    lying flat: it is never within 15 degrees of upright, which success requires, and a flat
    book (14 x 20 cm footprint) cannot enter a 5.5 cm wide slot at all. The rotation is the
    task.

    The book is held by a weld constraint between the gripper and the book, with its weight
    compensated (as in :class:`~se3ds_gym.envs.pouring.PouringEnv`); the fingers are closed
    to 2 mm from its covers.

    Observation (``Dict``, float64)

    =========  ============================================  ==============
    key        meaning                                       Type (Unit)
    =========  ============================================  ==============
    eef_pos    grip-site position, world frame               (3,) (m)
    eef_quat   grip-site orientation, world, w x y z         (4,) (-)
    book_pos   book centre, world frame                      (3,) (m)
    book_quat  book orientation, world, w x y z (z: height)  (4,) (-)
    =========  ============================================  ==============

    Action: ``Box(6,)`` twist ``[v (m/s), omega (rad/s)]``, world frame, bounds 0.25 m/s and
    1.5 rad/s per component (clipped; see :class:`TwistPandaEnv`).

    Reward 1.0 and ``terminated`` when the book is in the slot and upright, else 0.0:
    *upright* means the book's height axis is within 15 degrees of world up (spine up); *in
    the slot* means the book's centre is below the top of the dividers (so its lower 40 % at
    least is between them) and above the slot's floor, and the book's centre is within
    ``(slot length - book width) / 2 = 3 cm`` of the slot's centre along x and within
    ``(slot width - book thickness) / 2 = 1.25 cm`` along y (both with 3 mm slack for
    contact penetration), so that its whole footprint is between the dividers. ``info``:
    ``is_success``, ``upright_deg`` (angle of the book's height axis, spine up, from world
    up: 180 upside down), ``in_slot``, ``slot_offset_m`` (book centre minus the slot's
    floor centre, (3,)).

    Default initial pose: position uniform in a 6 cm cube (+-3 cm per axis) around
    ``nominal_eef_pos``; orientation ``nominal_eef_quat`` (pointing towards +y, book flat)
    rotated by a world-frame rotation vector with a uniformly random axis and an angle
    uniform in [0, 0.15] rad. The shelf is always at the same place.
    """

    nominal_eef_pos = (_SHELF_X, -0.14, TABLE_TOP_Z + 0.26)
    nominal_eef_quat = tuple(grip_closing_y(90.0))
    gripper_closure = _GRIPPER_CLOSURE
    held_body = "book"
    held_pose_in_eef = (_BOOK_IN_EEF_POS, _BOOK_IN_EEF_QUAT)
    start_pos_halfwidth_m = 0.03
    start_rot_max_rad = 0.15
    default_camera = "frontview"
    nominal_ik_steps = 8

    # ------------------------------------------------------------------ scene
    def _scene_xml(self) -> str:
        hx, hy, hz = _BOOK_HALF
        m = _BOOK_MASS
        ixx, iyy, izz = m / 3 * (hy**2 + hz**2), m / 3 * (hx**2 + hz**2), m / 3 * (hx**2 + hy**2)
        # Dividers at the two sides of the target slot and beyond the second slot.
        pitch = _SLOT_GAP + _DIVIDER_THICK
        div_y = [_SLOT_Y - 0.5 * pitch, _SLOT_Y + 0.5 * pitch, _SLOT_Y + 1.5 * pitch]
        half_len = 0.5 * _SLOT_LEN
        y_lo, y_hi = div_y[0] - 0.5 * _DIVIDER_THICK, div_y[-1] + 0.5 * _DIVIDER_THICK
        dividers = "\n".join(
            f'<geom name="shelf_divider{i}" type="box" '
            f'size="{half_len} {0.5 * _DIVIDER_THICK} {0.5 * _DIVIDER_H}" '
            f'pos="{_SHELF_X} {y} {_FLOOR_Z + 0.5 * _DIVIDER_H}" group="1" '
            f'rgba="0.55 0.38 0.22 1"/>'
            for i, y in enumerate(div_y)
        )
        other_book = (
            f'<geom name="shelf_other_book" type="box" size="0.075 0.016 0.105" '
            f'pos="{_SHELF_X} {_SLOT_Y + pitch} {_FLOOR_Z + 0.105}" group="1" '
            f'rgba="0.15 0.35 0.25 1"/>'
        )
        return f"""
<mujoco>
  <worldbody>
    <body name="book" pos="0 0 1.4">
      <freejoint/>
      <inertial pos="0 0 0" mass="{m}" diaginertia="{ixx} {iyy} {izz}"/>
      <geom name="book_g" type="box" size="{hx} {hy} {hz}" group="1"
            rgba="0.70 0.15 0.12 1" friction="0.6 0.005 0.0001"/>
      <geom name="book_spine" type="box" size="{hx} {hy * 0.6} 0.002" pos="0 0 {hz}"
            group="1" rgba="0.95 0.9 0.8 1" contype="0" conaffinity="0"/>
    </body>
    <body name="shelf" pos="0 0 0">
      <geom name="shelf_base" type="box"
            size="{half_len} {0.5 * (y_hi - y_lo) + 0.02} {0.5 * _BASE_THICK}"
            pos="{_SHELF_X} {0.5 * (y_lo + y_hi)} {TABLE_TOP_Z + 0.5 * _BASE_THICK}"
            group="1" rgba="0.55 0.38 0.22 1"/>
      {dividers}
      {other_book}
    </body>
  </worldbody>
</mujoco>
"""

    def _task_observation_space(self):
        return {
            "book_pos": self.position_space(3),
            "book_quat": spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float64),
        }

    def _setup_task(self) -> None:
        self._book_id = self.model.body("book").id

    # ------------------------------------------------------------------ episode
    def _reset_task(self) -> None:
        pass  # the framework puts the book in the gripper; the shelf is fixed

    def _task_observation(self):
        pos, quat = self.body_pose(self._book_id)
        return {"book_pos": pos, "book_quat": quat}

    def _evaluate(self):
        pos, quat = self.body_pose(self._book_id)
        height_axis = matrix_from_quat(quat)[:, 2]
        upright = float(np.arccos(np.clip(height_axis[2], -1.0, 1.0)))  # pi: upside down
        off = pos - np.array([_SHELF_X, _SLOT_Y, _FLOOR_Z])
        in_slot = bool(
            abs(off[0]) <= 0.5 * _SLOT_LEN - _BOOK_HALF[0] + _SLOT_TOL
            and abs(off[1]) <= 0.5 * _SLOT_GAP - _BOOK_HALF[1] + _SLOT_TOL
            and 0.0 < off[2] <= _DIVIDER_H
        )
        measures = {
            "upright_deg": float(np.rad2deg(upright)),
            "in_slot": in_slot,
            "slot_offset_m": off,
        }
        return in_slot and upright <= _UPRIGHT_MAX_RAD, measures

    # ------------------------------------------------------------------ expert
    def expert_keyframes(self):
        """Turn the book upright while carrying it over the slot, then lower it in."""

        # Grip site above the slot's centre line such that the book's bottom is `clear` m
        # above the slot's floor once it is upright.
        def above(clear):
            drop = _BOOK_IN_EEF_POS[2] + _BOOK_HALF[2]  # grip site to the book's bottom
            return np.array([_SHELF_X, _SLOT_Y, _FLOOR_Z + clear + drop])

        return [
            Keyframe(
                1.2, above(_DIVIDER_H + 0.09) + np.array([0.0, -0.10, 0.0]), grip_closing_y(45.0)
            ),
            Keyframe(2.2, above(_DIVIDER_H + 0.03), grip_closing_y(0.0)),
            Keyframe(3.2, above(0.008), grip_closing_y(0.0)),
        ]
