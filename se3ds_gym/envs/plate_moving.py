"""PlateMoving: take a held plate out of a rack on edge and lay it flat on a target."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from se3ds_gym.envs._grip import grip_closing_y
from se3ds_gym.envs._scene import TABLE_TOP_Z, ring_geoms
from se3ds_gym.envs.experts import Keyframe
from se3ds_gym.envs.twist_env import TwistPandaEnv
from se3ds_gym.quaternion import matrix_from_quat

__all__ = ["PlateMovingEnv"]

# Plate (its body frame: origin at the centre of the floor's mid-plane, z the normal on the
# rim side): a flat floor with a low rim, m.
_PLATE_R = 0.09
_FLOOR_HALF_THICK = 0.004
_RIM_WALL = 0.006
_RIM_H = 0.02  # above the floor
_PLATE_MASS = 0.3
# Rack (fixed) on the +y side and target (a mark on the table) on the -y side, m.
_RACK_X = -0.05
_RACK_Y = 0.11  # centre line of the slot between the tines
_RACK_BASE_THICK = 0.01
_TINE_H = 0.06  # above the base
_TINE_HALF = 0.006
_TINE_GAP = 0.12  # between the tines' inner faces, along y
_RACK_CLEARANCE = 0.025  # plate's lowest point above the rack base at the nominal start
_TARGET_XY = np.array([-0.05, -0.17])
# Success and release thresholds.
_FLAT_MAX_RAD = np.deg2rad(15.0)
_TARGET_TOL_M = 0.03
_RELEASE_HEIGHT_M = 0.015  # the plate is let go when its lowest point is this low, and flat
_ON_TABLE_TOL_M = 0.005
_AT_REST_SPEED = 0.05  # m/s

# The fingers pinch the rim wall at the plate's +x edge, 2 mm clear of its faces: the grip
# site sits on the wall's mid-line, the fingertips (9 mm beyond the site along the approach
# axis, site z) 6 mm above the floor. Plate axes in the site frame: x = site x (the closing
# direction, towards the centre is -x), y = -site y, z = -site z (a half-turn about site x),
# so the plate lies flat, rim up, when the gripper points down.
_GRIP_IN_PLATE = np.array([_PLATE_R - 0.5 * _RIM_WALL, 0.0, _FLOOR_HALF_THICK + 0.006 + 0.009])
_PLATE_IN_EEF_POS = (-_GRIP_IN_PLATE[0], 0.0, _GRIP_IN_PLATE[2])
_PLATE_IN_EEF_QUAT = (0.0, 1.0, 0.0, 0.0)
_GRIPPER_CLOSURE = 1.0 - (0.5 * _RIM_WALL + 0.002) / 0.02


class PlateMovingEnv(TwistPandaEnv):
    """Take a plate standing on edge in a rack and lay it flat on a marked target.

    The plate (radius 9 cm, 8 mm floor, 2 cm high rim, 0.3 kg) starts standing on edge in a
    dish rack, held by the gripper at the top of its rim: the gripper points sideways (towards
    +y, tilted 90 degrees from pointing down about the world x axis) and its fingers pinch
    the rim wall. The rack's tines (6 cm tall) stand 12 cm apart on either side of the plate,
    so the plate has to be lifted out before it can be turned. The target, a green mark on
    the table 28 cm away, is where the plate must end lying flat: lifted, turned by 90
    degrees about the world x axis (the gripper ends pointing down) and lowered onto the
    mark. When the held plate is flat (rim up, normal within 15 degrees of vertical) and
    its lowest point is at most 1.5 cm above the table, the gripper lets it go (the grasp
    weld and the weight compensation are switched off, the fingers open) and it drops onto
    the table; the policy does not control the gripper.

    **Why a position-only policy cannot succeed.** A policy that commands only the linear
    velocity keeps the start orientation (the OSC holds it; default start orientations are
    within 0.1 rad of the nominal one): the plate stays within about 6 degrees of vertical,
    on edge. It is never released (release needs a flat plate) and never lies flat, which
    success requires. The 90-degree rotation is the task.

    Observation (``Dict``, float64)

    ==========  =========================================  ==============
    key         meaning                                    Type (Unit)
    ==========  =========================================  ==============
    eef_pos     grip-site position, world frame            (3,) (m)
    eef_quat    grip-site orientation, world, w x y z      (4,) (-)
    plate_pos   plate centre, world frame                  (3,) (m)
    plate_quat  plate orientation, world, w x y z          (4,) (-)
    released    1.0 once the gripper has let go, else 0.0  (1,) (-)
    ==========  =========================================  ==============

    Action: ``Box(6,)`` twist ``[v (m/s), omega (rad/s)]``, world frame, bounds 0.25 m/s and
    1.5 rad/s per component (clipped; see :class:`TwistPandaEnv`).

    Reward 1.0 and ``terminated`` when the plate lies flat on the table at the target, else
    0.0: released; resting on the table (its lowest point within 5 mm of the table top, speed
    under 5 cm/s); its normal within 15 degrees of vertical, rim up; its centre within 3 cm
    of the target's centre (horizontal distance). ``info``: ``is_success``, ``tilt_deg``
    (angle of the plate's normal, rim side, from world up: 180 upside down),
    ``target_dist_m``, ``released``, ``on_table``.

    Default initial pose: position uniform in a 4 cm cube (+-2 cm per axis) around
    ``nominal_eef_pos``; orientation ``nominal_eef_quat`` (pointing towards +y, plate on
    edge in the rack, 2.5 cm above its base) rotated by a world-frame rotation vector with a
    uniformly random axis and an angle uniform in [0, 0.1] rad; narrower than in the other
    tasks so that every default start is clear of the rack. The rack and the target are
    always at the same place.
    """

    # Grip site such that the plate's mid-plane is on the rack's centre line and its lowest
    # point _RACK_CLEARANCE above the rack base (the plate spans site z in [-5, 23] mm,
    # world y at this orientation).
    nominal_eef_pos = (
        _RACK_X,
        _RACK_Y - (_GRIP_IN_PLATE[2] - 0.5 * _RIM_H),
        TABLE_TOP_Z + _RACK_BASE_THICK + _RACK_CLEARANCE + _PLATE_R + _GRIP_IN_PLATE[0],
    )
    nominal_eef_quat = tuple(grip_closing_y(90.0))
    gripper_closure = _GRIPPER_CLOSURE
    held_body = "plate"
    held_pose_in_eef = (_PLATE_IN_EEF_POS, _PLATE_IN_EEF_QUAT)
    start_pos_halfwidth_m = 0.02
    start_rot_max_rad = 0.1
    default_camera = "frontview"
    nominal_ik_steps = 8

    # ------------------------------------------------------------------ scene
    def _scene_xml(self) -> str:
        m = _PLATE_MASS
        r, h = _PLATE_R, _FLOOR_HALF_THICK
        ixx = m * (3 * r**2 + (2 * h) ** 2) / 12
        izz = m * r**2 / 2
        rim = ring_geoms("plate_rim", r - _RIM_WALL, _RIM_WALL, h, _RIM_H, 16, "0.93 0.93 0.88 1")
        base_z = TABLE_TOP_Z + 0.5 * _RACK_BASE_THICK
        tine_z = TABLE_TOP_Z + _RACK_BASE_THICK + 0.5 * _TINE_H
        tines = "\n".join(
            f'<geom name="rack_tine{i}" type="box" size="{_TINE_HALF} {_TINE_HALF} '
            f'{0.5 * _TINE_H}" pos="{_RACK_X + dx} {_RACK_Y + dy} {tine_z}" group="1" '
            f'rgba="0.6 0.6 0.65 1"/>'
            for i, (dx, dy) in enumerate(
                (sx * 0.05, sy * (0.5 * _TINE_GAP + _TINE_HALF)) for sx in (-1, 1) for sy in (-1, 1)
            )
        )
        tx, ty = _TARGET_XY
        return f"""
<mujoco>
  <worldbody>
    <body name="plate" pos="0 0 1.4">
      <freejoint/>
      <inertial pos="0 0 0" mass="{m}" diaginertia="{ixx} {ixx} {izz}"/>
      <geom name="plate_floor" type="cylinder" size="{r} {h}" group="1"
            rgba="0.93 0.93 0.88 1" friction="0.8 0.005 0.0001" priority="1"
            solref="0.01 1"/>
      {rim}
    </body>
    <body name="rack" pos="0 0 0">
      <geom name="rack_base" type="box"
            size="0.09 {0.5 * _TINE_GAP + 0.03} {0.5 * _RACK_BASE_THICK}"
            pos="{_RACK_X} {_RACK_Y} {base_z}" group="1" rgba="0.6 0.6 0.65 1"/>
      {tines}
    </body>
    <body name="plate_target" pos="{tx} {ty} {TABLE_TOP_Z + 0.0005}">
      <geom name="plate_target_mark" type="cylinder" size="{_PLATE_R} 0.0005" group="1"
            rgba="0.2 0.75 0.3 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""

    def _task_observation_space(self):
        return {
            "plate_pos": self.position_space(3),
            "plate_quat": spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float64),
            "released": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float64),
        }

    def _setup_task(self) -> None:
        m = self.model
        self._plate_id = m.body("plate").id
        self._plate_dadr = m.jnt_dofadr[m.body_jntadr[self._plate_id]]
        self._released = False

    # ------------------------------------------------------------------ episode
    def _reset_task(self) -> None:
        self._released = False  # the framework has put the plate in the gripper again

    def _plate_geometry(self):
        """Plate centre (3,), angle of its normal (rim side) from world up (rad, pi when
        upside down), lowest point (m)."""
        pos, quat = self.body_pose(self._plate_id)
        nz = float(np.clip(matrix_from_quat(quat)[2, 2], -1.0, 1.0))
        tilt = float(np.arccos(nz))
        # Lowest point of the floor's bottom face or, upside down, of the rim's top edge.
        edge = _PLATE_R * np.sqrt(1.0 - nz * nz)
        lowest = pos[2] - edge + min(-_FLOOR_HALF_THICK * nz, (_FLOOR_HALF_THICK + _RIM_H) * nz)
        return pos, tilt, float(lowest)

    def _before_step(self) -> None:
        if self._released:
            return
        _, tilt, lowest = self._plate_geometry()
        if tilt <= _FLAT_MAX_RAD and lowest - TABLE_TOP_Z <= _RELEASE_HEIGHT_M:
            self._release()

    def _release(self) -> None:
        """Let go of the plate: weld and weight compensation off, fingers opening."""
        self.release_held_body()
        self._rs.gripper.current_action = np.array([1.0, -1.0])  # fully open
        self._released = True

    def _task_observation(self):
        pos, quat = self.body_pose(self._plate_id)
        return {
            "plate_pos": pos,
            "plate_quat": quat,
            "released": np.array([1.0 if self._released else 0.0]),
        }

    def _evaluate(self):
        pos, tilt, lowest = self._plate_geometry()
        speed = float(np.linalg.norm(self.data.qvel[self._plate_dadr : self._plate_dadr + 3]))
        on_table = (
            self._released and lowest - TABLE_TOP_Z <= _ON_TABLE_TOL_M and speed <= _AT_REST_SPEED
        )
        dist = float(np.linalg.norm(pos[:2] - _TARGET_XY))
        measures = {
            "tilt_deg": float(np.rad2deg(tilt)),
            "target_dist_m": dist,
            "released": self._released,
            "on_table": on_table,
        }
        return on_table and tilt <= _FLAT_MAX_RAD and dist <= _TARGET_TOL_M, measures

    # ------------------------------------------------------------------ expert
    def expert_keyframes(self):
        """Lift the plate out of the rack, turn it flat over the target, lower it."""
        start, _ = self.eef_pose()

        # Grip site with the plate flat (pointing down) and centred over the target, with the
        # plate's lowest point `clear` m above the table.
        def over(clear):
            lowest_below_site = _GRIP_IN_PLATE[2] + _FLOOR_HALF_THICK
            y = _TARGET_XY[1] + _GRIP_IN_PLATE[0]
            return np.array([_TARGET_XY[0], y, TABLE_TOP_Z + clear + lowest_below_site])

        lift = start + np.array([0.0, 0.0, _TINE_H + 0.02 - _RACK_CLEARANCE])
        return [
            Keyframe(0.9, lift, grip_closing_y(90.0)),
            Keyframe(
                2.0, 0.5 * (lift + over(0.10)) + np.array([0.0, 0.0, 0.04]), grip_closing_y(40.0)
            ),
            Keyframe(2.8, over(0.05), grip_closing_y(0.0)),
            Keyframe(3.6, over(0.003), grip_closing_y(0.0)),
        ]
