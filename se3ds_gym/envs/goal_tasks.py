"""The goal-conditioned variants of the four tasks (see :mod:`se3ds_gym.envs.goal`).

Each class is its plain task with a goal: the scene, the twist action, the physics, the initial
pose distribution and the ``info`` measures are the plain task's; the observation is
``GoalEnv``'s ``Dict`` and the reward, termination and ``info["is_success"]`` are decided on the
desired goal. The goals are drawn after the plain task's own draws, so a goal variant and its
plain task reset with one seed start in the same state.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from se3ds_gym.envs._grip import grip_closing_y
from se3ds_gym.envs._scene import TABLE_TOP_Z
from se3ds_gym.envs.book_shelving import (
    _BOOK_HALF,
    _DIVIDER_H,
    _FLOOR_Z,
    _SHELF_X,
    _SLOT_GAP,
    _SLOT_LEN,
    _SLOT_TOL,
    _SLOT_Y,
    _UPRIGHT_MAX_RAD,
    BookShelvingEnv,
)
from se3ds_gym.envs.box_opening import _SUCCESS_RAD, BoxOpeningEnv
from se3ds_gym.envs.goal import GoalEnv, GoalTaskMixin
from se3ds_gym.envs.plate_moving import (
    _FLAT_MAX_RAD,
    _FLOOR_HALF_THICK,
    _PLATE_IN_EEF_QUAT,
    _PLATE_R,
    _TARGET_TOL_M,
    _TARGET_XY,
    PlateMovingEnv,
)
from se3ds_gym.envs.pouring import _SUCCESS_FRACTION, PouringEnv
from se3ds_gym.quaternion import matrix_from_quat, quat_from_rotvec, quat_multiply

__all__ = ["BookShelvingGoalEnv", "BoxOpeningGoalEnv", "PlateMovingGoalEnv", "PouringGoalEnv"]

_B = BoxOpeningEnv.POSITION_BOUND_M


class BoxOpeningGoalEnv(GoalTaskMixin, BoxOpeningEnv, GoalEnv):
    """BoxOpening with a goal lid angle: open the lid to at least the desired angle.

    ==============  =================================================  ==============
    key             meaning                                            Type (Unit)
    ==============  =================================================  ==============
    observation     ``eef_pos``, ``eef_quat``, ``lid_angle``,          (11,) (m, -,
                    ``lid_edge_pos`` of :class:`BoxOpeningEnv`          rad, m)
    achieved_goal   lid hinge angle, in [0, pi]                        (1,) (rad)
    desired_goal    goal lid angle, in [0, pi]                         (1,) (rad)
    ==============  =================================================  ==============

    Success: achieved >= desired (the plain task: 60 degrees). Dense reward: minus
    ``max(desired - achieved, 0)`` (rad). Desired goal per episode: uniform in
    ``GOAL_RANGE_RAD`` (45 to 75 degrees, around the plain 60).
    """

    observation_keys = ("eef_pos", "eef_quat", "lid_angle", "lid_edge_pos")
    goal_space = spaces.Box(0.0, np.pi, shape=(1,), dtype=np.float64)
    GOAL_RANGE_RAD = (float(np.deg2rad(45.0)), float(np.deg2rad(75.0)))

    @property
    def default_goal(self) -> np.ndarray:
        return np.array([_SUCCESS_RAD])

    def _achieved_goal(self):
        return np.array([min(max(self._lid_angle(), 0.0), np.pi)])

    def _sample_goal(self, rng):
        return np.array([rng.uniform(*self.GOAL_RANGE_RAD)])

    def _goal_success(self, a, g):
        return a[..., 0] >= g[..., 0]

    def _goal_distance(self, a, g):
        return np.maximum(g[..., 0] - a[..., 0], 0.0)


class PouringGoalEnv(GoalTaskMixin, PouringEnv, GoalEnv):
    """Pouring with a goal share: pour at least the desired share of the spheres into the bowl.

    ==============  =================================================  ==============
    key             meaning                                            Type (Unit)
    ==============  =================================================  ==============
    observation     ``eef_pos``, ``eef_quat``, ``cup_pos``,            (64,) (m, -,
                    ``cup_quat``, ``particle_pos`` (16 x 3, row by     m, -, m, -, -)
                    row), ``fraction_in_bowl``, ``fraction_in_cup``
                    of :class:`PouringEnv`
    achieved_goal   share of the spheres inside the bowl, in [0, 1]    (1,) (-)
    desired_goal    goal share, in [0, 1]                              (1,) (-)
    ==============  =================================================  ==============

    Success: achieved >= desired (the plain task: 0.5). Dense reward: minus
    ``max(desired - achieved, 0)``. Desired goal per episode: uniform in ``GOAL_RANGE``
    (0.25 to 0.75, around the plain 0.5).
    """

    observation_keys = (
        "eef_pos",
        "eef_quat",
        "cup_pos",
        "cup_quat",
        "particle_pos",
        "fraction_in_bowl",
        "fraction_in_cup",
    )
    goal_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float64)
    GOAL_RANGE = (0.25, 0.75)

    @property
    def default_goal(self) -> np.ndarray:
        return np.array([_SUCCESS_FRACTION])

    def _achieved_goal(self):
        _, in_bowl, _ = self._particle_state()
        return np.array([in_bowl.mean()])

    def _sample_goal(self, rng):
        return np.array([rng.uniform(*self.GOAL_RANGE)])

    def _goal_success(self, a, g):
        return a[..., 0] >= g[..., 0]

    def _goal_distance(self, a, g):
        return np.maximum(g[..., 0] - a[..., 0], 0.0)


# Success box of the book's slot offset (m) and upright angle (rad) around the goal: below
# and above it (the plain task's slot bounds, with the book's centre resting on the floor as
# the goal height).
_BOOK_TOL_X = 0.5 * _SLOT_LEN - _BOOK_HALF[0] + _SLOT_TOL
_BOOK_TOL_Y = 0.5 * _SLOT_GAP - _BOOK_HALF[1] + _SLOT_TOL
_BOOK_BELOW = np.array([_BOOK_TOL_X, _BOOK_TOL_Y, _BOOK_HALF[2], _UPRIGHT_MAX_RAD])
_BOOK_ABOVE = np.array([_BOOK_TOL_X, _BOOK_TOL_Y, _DIVIDER_H - _BOOK_HALF[2], _UPRIGHT_MAX_RAD])


class BookShelvingGoalEnv(GoalTaskMixin, BookShelvingEnv, GoalEnv):
    """BookShelving with a goal pose of the book in the slot.

    ==============  =================================================  ==============
    key             meaning                                            Type (Unit)
    ==============  =================================================  ==============
    observation     ``eef_pos``, ``eef_quat``, ``book_pos``,           (14,) (m, -,
                    ``book_quat`` of :class:`BookShelvingEnv`          m, -)
    achieved_goal   book centre minus the slot's floor centre          (4,) (m, m, m,
                    (x, y, z, world axes), and the angle of the        rad)
                    book's height axis from world up, in [0, pi]
    desired_goal    the same quantities for the goal pose              (4,) (m, m, m,
                                                                       rad)
    goal_eef_pose   where the hand ends for ``g``: the grip site       (3,) (m), (4,)
    (g)             holding the book (``held_pose_in_eef``) with its   (-): world,
                    centre at the slot's floor centre + ``g[:3]`` +    wxyz
                    ``PLACE_CLEARANCE_M`` up, tilted by ``g[3]``
                    from upright about world x (towards its start
                    side); for ``default_goal`` the scripted
                    expert's last pose (the demos' end pose)
    ==============  =================================================  ==============

    Success, with ``d = achieved - desired``: ``|d_x| <= 3.3 cm``, ``|d_y| <= 1.55 cm``,
    ``-10 cm < d_z <= 2 cm`` and ``|d_angle| <= 15 degrees``; for the plain task's goal
    ``default_goal = (0, 0, 0.10, 0)`` (the book upright, resting on the slot's floor in its
    middle) that is the plain success rule (whole footprint between the dividers, centre
    between the floor and the dividers' top, upright within 15 degrees). Dense reward: minus
    the norm of how far each component lies outside its bound, the angle's counted as the arc
    (m) the top edge travels (times the book's half-height, 0.1 m). Desired goal per episode:
    the default with the x offset (along the slot) uniform in ``GOAL_OFFSET_X_RANGE_M``.
    """

    observation_keys = ("eef_pos", "eef_quat", "book_pos", "book_quat")
    goal_space = spaces.Box(
        np.array([-_B, -_B, -_B, 0.0]), np.array([_B, _B, _B, np.pi]), dtype=np.float64
    )
    GOAL_OFFSET_X_RANGE_M = (-0.02, 0.02)
    place_goal = True
    #: How far above the goal height the hand holds the book's centre (m): the book is held,
    #: not let go, and the scripted expert lowers it to 8 mm above the slot's floor.
    PLACE_CLEARANCE_M = 0.008

    @property
    def default_goal(self) -> np.ndarray:
        return np.array([0.0, 0.0, _BOOK_HALF[2], 0.0])

    def _goal_held_pose(self, g):
        # The upright book's frame is the world's (height axis up); a tilt about world x by
        # g[3] puts its height axis g[3] from up.
        floor_centre = np.array([_SHELF_X, _SLOT_Y, _FLOOR_Z])
        pos = floor_centre + g[:3] + np.array([0.0, 0.0, self.PLACE_CLEARANCE_M])
        return pos, quat_from_rotvec(np.array([g[3], 0.0, 0.0]))

    def _achieved_goal(self):
        _, measures = self.evaluation()
        _, quat = self.body_pose(self._book_id)
        # The plain task's upright angle, in rad (its measure is in degrees).
        upright = float(np.arccos(np.clip(matrix_from_quat(quat)[2, 2], -1.0, 1.0)))
        return np.append(measures["slot_offset_m"], upright)

    def _sample_goal(self, rng):
        goal = self.default_goal
        goal[0] = rng.uniform(*self.GOAL_OFFSET_X_RANGE_M)
        return goal

    def _goal_success(self, a, g):
        d = a - g
        return (
            (np.abs(d[..., 0]) <= _BOOK_ABOVE[0])
            & (np.abs(d[..., 1]) <= _BOOK_ABOVE[1])
            & (d[..., 2] > -_BOOK_BELOW[2])
            & (d[..., 2] <= _BOOK_ABOVE[2])
            & (np.abs(d[..., 3]) <= _BOOK_ABOVE[3])
        )

    def _goal_distance(self, a, g):
        d = a - g
        excess = np.maximum(np.maximum(-d - _BOOK_BELOW, d - _BOOK_ABOVE), 0.0)
        excess[..., 3] *= _BOOK_HALF[2]
        return np.linalg.norm(excess, axis=-1)


class PlateMovingGoalEnv(GoalTaskMixin, PlateMovingEnv, GoalEnv):
    """PlateMoving with a goal place on the table: lay the plate flat there.

    ==============  =================================================  ==============
    key             meaning                                            Type (Unit)
    ==============  =================================================  ==============
    observation     ``eef_pos``, ``eef_quat``, ``plate_pos``,          (15,) (m, -,
                    ``plate_quat``, ``released`` of                    m, -, -)
                    :class:`PlateMovingEnv`
    achieved_goal   plate centre x, y (world frame), and 1.0 when the  (3,) (m, m, -)
                    plate lies flat at rest on the table (released,
                    on the table, normal within 15 degrees of up)
                    else 0.0
    desired_goal    goal centre x, y, and 1.0 (lying flat there) or    (3,) (m, m, -)
                    0.0 (anywhere near it)
    goal_eef_pose   where the hand ends for ``g``: the grip site       (3,) (m), (4,)
    (g)             holding the plate (``held_pose_in_eef``) flat,     (-): world,
                    rim up, its centre over ``g[:2]`` and its lowest   wxyz
                    point ``PLACE_CLEARANCE_M`` above the table (the
                    release lets it drop from there); the same for
                    both flags; for ``default_goal`` the scripted
                    expert's last pose (the demos' end pose)
    ==============  =================================================  ==============

    Success: the centre within 3 cm of the goal's (horizontal distance) and achieved flag >=
    desired flag; for ``default_goal`` (the plain target, 1.0) that is the plain success
    rule. Dense reward: minus the norm of the horizontal distance beyond 3 cm and, when the
    goal asks for a plate lying flat and it is not, the plate's radius (0.09 m). Desired goal
    per episode: the plain target moved by a uniform offset in ``GOAL_OFFSET_RANGE_M`` per
    axis (x and y), flag 1.0; the green mark on the table is moved to it (it is not a
    collision geom).
    """

    observation_keys = ("eef_pos", "eef_quat", "plate_pos", "plate_quat", "released")
    goal_space = spaces.Box(np.array([-_B, -_B, 0.0]), np.array([_B, _B, 1.0]), dtype=np.float64)
    GOAL_OFFSET_RANGE_M = (-0.03, 0.03)
    place_goal = True
    #: Height of the plate's lowest point above the table where the hand ends (m): the
    #: scripted expert's last keyframe (the plate is let go on the way down, at 1.5 cm).
    PLACE_CLEARANCE_M = 0.003

    @property
    def default_goal(self) -> np.ndarray:
        return np.array([*_TARGET_XY, 1.0])

    def _goal_held_pose(self, g):
        # Flat and rim up in the yaw the grip holds it in when the gripper points down.
        z = TABLE_TOP_Z + self.PLACE_CLEARANCE_M + _FLOOR_HALF_THICK
        return np.array([g[0], g[1], z]), quat_multiply(grip_closing_y(0.0), _PLATE_IN_EEF_QUAT)

    def _setup_task(self) -> None:
        super()._setup_task()
        self._mark_id = self.model.body("plate_target").id

    def _achieved_goal(self):
        pos, tilt, _ = self._plate_geometry()
        _, measures = self.evaluation()
        flat_at_rest = measures["on_table"] and tilt <= _FLAT_MAX_RAD
        return np.array([pos[0], pos[1], 1.0 if flat_at_rest else 0.0])

    def _sample_goal(self, rng):
        offset = rng.uniform(*self.GOAL_OFFSET_RANGE_M, size=2)
        return np.array([*(_TARGET_XY + offset), 1.0])

    def _show_goal(self) -> None:
        self.model.body_pos[self._mark_id, :2] = self._desired_goal[:2]

    def _goal_success(self, a, g):
        dist = np.linalg.norm(a[..., :2] - g[..., :2], axis=-1)
        return (dist <= _TARGET_TOL_M) & (a[..., 2] >= g[..., 2])

    def _goal_distance(self, a, g):
        dist = np.linalg.norm(a[..., :2] - g[..., :2], axis=-1)
        not_flat = np.maximum(g[..., 2] - a[..., 2], 0.0)
        return np.hypot(np.maximum(dist - _TARGET_TOL_M, 0.0), _PLATE_R * not_flat)
