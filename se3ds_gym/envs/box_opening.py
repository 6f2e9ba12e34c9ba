"""BoxOpening: lift the hinged lid of a box on the table by pushing under its front lip."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from se3ds_gym.envs._grip import grip_closing_x
from se3ds_gym.envs._scene import TABLE_TOP_Z
from se3ds_gym.envs.experts import Keyframe
from se3ds_gym.envs.twist_env import TwistPandaEnv

__all__ = ["BoxOpeningEnv"]

# Box geometry (m, world frame). The base is fixed on the table; the lid is hinged along the
# top of the base's far (+y) edge (axis -x, so a positive angle lifts the near edge) and
# overhangs the near (-y) face by _LIP.
_BOX_X = -0.06  # centre
_BOX_HALF_X = 0.09
_BASE_Y = (-0.06, 0.10)  # near face, far face
_BASE_TOP_Z = TABLE_TOP_Z + 0.13
_LID_THICK = 0.012
_LIP = 0.03
_LID_LEN = (_BASE_Y[1] - _BASE_Y[0]) + _LIP
_HINGE = np.array([_BOX_X, _BASE_Y[1], _BASE_TOP_Z])
_LID_MAX_RAD = 1.9
_LID_MASS = 0.2
_SUCCESS_RAD = np.deg2rad(60.0)

# The gripper points down with the fingers closing along world x, along the lid's lip (see
# QUAT_DOWN_CLOSING_X_WXYZ).
# Closed fingers extend ~14 mm from the grip site along the site's y axis.
_FINGER_HALF_THICK = 0.014


class BoxOpeningEnv(TwistPandaEnv):
    """Open a hinged box lid to at least 60 degrees with the closed gripper.

    A box (18 x 16 x 13 cm) stands at a fixed place on the table, its lid hinged along the top
    of the far (+y) edge and overhanging the near face by 3 cm. The closed gripper starts
    beside the box, pointing down and tilted towards it; the lid opens when the fingertips go
    under the lip and lift it along an arc around the hinge. The hand tilts back towards
    vertical (about 40 degrees) as the lid rises, so the path changes orientation as well as
    position.

    Observation (``Dict``, float64)

    ============  ===============================================  ==============
    key           meaning                                          Type (Unit)
    ============  ===============================================  ==============
    eef_pos       grip-site position, world frame                  (3,) (m)
    eef_quat      grip-site orientation, world frame, w x y z      (4,) (-)
    lid_angle     lid hinge angle, 0 closed, in [0, pi]            (1,) (rad)
    lid_edge_pos  middle of the lid's near edge, world frame       (3,) (m)
    ============  ===============================================  ==============

    Action: ``Box(6,)`` twist ``[v (m/s), omega (rad/s)]``, world frame, bounds 0.25 m/s and
    1.5 rad/s per component (clipped; see :class:`TwistPandaEnv`).

    Reward 1.0 and ``terminated`` when the lid angle reaches 60 degrees, else 0.0. ``info``:
    ``is_success``, ``lid_angle_deg``.

    Default initial pose: position uniform in a 6 cm cube (+-3 cm per axis) around
    ``nominal_eef_pos`` (15 cm from the lip, 4 cm above its underside); orientation
    ``nominal_eef_quat`` (pointing down, tilted 30 degrees towards the box) rotated by a
    world-frame rotation vector with a uniformly random axis and an angle uniform in
    [0, 0.15] rad. The box is always at the same place (the policies under test are not
    goal-conditioned).
    """

    nominal_eef_pos = (_BOX_X, _BASE_Y[0] - _LIP - 0.13, _BASE_TOP_Z + 0.04)
    nominal_eef_quat = tuple(grip_closing_x(30.0))
    gripper_closure = 1.0
    start_pos_halfwidth_m = 0.03
    start_rot_max_rad = 0.15
    default_camera = "frontview"

    # ------------------------------------------------------------------ scene
    def _scene_xml(self) -> str:
        by = 0.5 * (_BASE_Y[1] - _BASE_Y[0])
        bz = 0.5 * (_BASE_TOP_Z - TABLE_TOP_Z)
        cy = 0.5 * (_BASE_Y[0] + _BASE_Y[1])
        hx, ly, lz = _BOX_HALF_X, 0.5 * _LID_LEN, 0.5 * _LID_THICK
        # robosuite compiles with inertiagrouprange="0 0" (inertia from group-0 geoms only),
        # and group 0 is hidden in renders, so moving bodies declare their inertia.
        m = _LID_MASS
        ixx, iyy, izz = m / 3 * (ly**2 + lz**2), m / 3 * (hx**2 + lz**2), m / 3 * (hx**2 + ly**2)
        return f"""
<mujoco>
  <worldbody>
    <body name="box_base" pos="{_BOX_X} {cy} {TABLE_TOP_Z + bz}">
      <geom name="box_base_g" type="box" size="{hx} {by} {bz}" group="1"
            rgba="0.62 0.42 0.25 1"/>
      <body name="box_lid" pos="0 {by} {bz}">
        <joint name="box_lid_hinge" type="hinge" axis="-1 0 0" range="0 {_LID_MAX_RAD}"
               damping="0.02" armature="0.001"/>
        <inertial pos="0 {-ly} {lz}" mass="{m}" diaginertia="{ixx} {iyy} {izz}"/>
        <geom name="box_lid_g" type="box" pos="0 {-ly} {lz}" size="{hx} {ly} {lz}"
              group="1" rgba="0.80 0.58 0.36 1" friction="0.6 0.005 0.0001"/>
        <site name="box_lid_edge" pos="0 {-_LID_LEN} {lz}" size="0.005" group="1"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

    def _task_observation_space(self):
        return {
            "lid_angle": spaces.Box(0.0, np.pi, shape=(1,), dtype=np.float64),
            "lid_edge_pos": self.position_space(3),
        }

    def _setup_task(self) -> None:
        m = self.model
        self._lid_qadr = m.joint("box_lid_hinge").qposadr[0]
        self._lid_dadr = m.joint("box_lid_hinge").dofadr[0]
        self._edge_site = m.site("box_lid_edge").id

    # ------------------------------------------------------------------ episode
    def _reset_task(self) -> None:
        self.data.qpos[self._lid_qadr] = 0.0
        self.data.qvel[self._lid_dadr] = 0.0

    def _lid_angle(self) -> float:
        return float(self.data.qpos[self._lid_qadr])

    def _task_observation(self):
        return {
            "lid_angle": np.array([min(max(self._lid_angle(), 0.0), np.pi)]),
            "lid_edge_pos": self.data.site_xpos[self._edge_site].copy(),
        }

    def _evaluate(self):
        angle = self._lid_angle()
        return angle >= _SUCCESS_RAD, {"lid_angle_deg": float(np.rad2deg(angle))}

    # ------------------------------------------------------------------ expert
    def expert_keyframes(self):
        """Under the lip, then along an arc around the hinge to 80 degrees, tilting back."""
        tilt0 = 60.0
        # Grip site such that the fingers' upper face is just below the lip's underside.
        a = np.deg2rad(tilt0)
        up = _FINGER_HALF_THICK * np.array([0.0, np.cos(a), np.sin(a)])
        y_tip = _BASE_Y[0] - 0.012
        at_lip = np.array([_BOX_X, y_tip, _BASE_TOP_Z - 0.003]) - up
        below = at_lip + np.array([0.0, -0.04, -0.01])
        keys = [
            Keyframe(1.3, below, grip_closing_x(tilt0)),
            Keyframe(2.0, at_lip, grip_closing_x(tilt0)),
        ]
        rel = at_lip - _HINGE
        t = 2.0
        for deg in (20.0, 40.0, 60.0, 80.0):
            ph = np.deg2rad(deg)
            c, s = np.cos(ph), np.sin(ph)
            # Rotation about -x by ph: y -> y cos + z sin, z -> -y sin + z cos.
            p = _HINGE + np.array([0.0, c * rel[1] + s * rel[2], -s * rel[1] + c * rel[2]])
            t += 0.6
            keys.append(Keyframe(t, p, grip_closing_x(tilt0 - 0.5 * deg)))
        return keys
