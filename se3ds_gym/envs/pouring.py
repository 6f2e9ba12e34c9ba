"""Pouring: tip a held mug of small spheres so that they fall into a bowl on the table."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from se3ds_gym.envs._grip import QUAT_DOWN_CLOSING_Y_WXYZ, grip_closing_y
from se3ds_gym.envs._scene import TABLE_TOP_Z, ring_geoms
from se3ds_gym.envs.experts import Keyframe
from se3ds_gym.envs.twist_env import TwistPandaEnv
from se3ds_gym.quaternion import matrix_from_quat

__all__ = ["PouringEnv"]

# Mug (its body frame: origin at the bottom centre, z up, handle towards -x), m.
_CUP_R_IN = 0.028
_CUP_WALL = 0.004
_CUP_H = 0.085
_CUP_BOTTOM = 0.004
_CUP_MASS = 0.15
_HANDLE = (0.015, 0.008, 0.025)  # half sizes; the handle spans x in [-r_out - 0.03, -r_out]
_HANDLE_Z = 0.05
# Spheres, laid out in layers of four inside the mug at reset.
_N_PARTICLES = 16
_PARTICLE_R = 0.0055
_PARTICLE_MASS = 0.002
# Bowl on the table (fixed), m.
_BOWL_XY = np.array([-0.0, -0.16])
_BOWL_R_IN = 0.075
_BOWL_WALL = 0.01
_BOWL_FLOOR = 0.015  # thick, so that falling spheres (~2 m/s, 1 cm per physics step) stop
_BOWL_H = 0.05
_SUCCESS_FRACTION = 0.5

# The gripper points down with the fingers closing across the handle (along world y); tilting
# it about world +x by a positive angle turns the mug's opening towards -y (the bowl).
# The mug's frame in the grip-site frame: the fingertips hold the outer half of the handle,
# 5 mm below its top; the mug is then upright when the gripper points down.
_CUP_IN_EEF_POS = (0.0, _CUP_R_IN + _CUP_WALL + 0.02, _HANDLE_Z + _HANDLE[2] - 0.005)
_CUP_IN_EEF_QUAT = tuple(QUAT_DOWN_CLOSING_Y_WXYZ)  # a half-turn: its own inverse


class PouringEnv(TwistPandaEnv):
    """Pour the spheres of a held mug into a bowl: at least half of them must end in it.

    The gripper, pointing down, holds a mug (inner radius 2.8 cm, 8.5 cm tall) by its handle;
    the mug holds 16 spheres of radius 5.5 mm (MuJoCo free bodies, 2 g each). A bowl (inner
    radius 7.5 cm, 5 cm tall) stands at a fixed place on the table. Pouring means moving the
    mug over the bowl and turning it about the world x axis by about 115 degrees, so the task
    needs the orientation change, not only the position.

    The mug is held by a weld constraint between the gripper and the mug (the fingers are
    closed on the handle as well): a friction grasp on a rotating mug slips unless the
    squeeze is much larger than the Panda gripper's 20 N (MuJoCo soft contacts creep), and a
    slipping mug would make the demonstrations inconsistent. Its weight is compensated
    (MuJoCo ``gravcomp``), like a Franka with its payload configured; the spheres are not.

    Observation (``Dict``, float64)

    ================  =========================================  ======================
    key               meaning                                    Type (Unit)
    ================  =========================================  ======================
    eef_pos           grip-site position, world frame            (3,) (m)
    eef_quat          grip-site orientation, world, w x y z      (4,) (-)
    cup_pos           mug bottom centre, world frame             (3,) (m)
    cup_quat          mug orientation, world frame, w x y z      (4,) (-)
    particle_pos      sphere centres, world frame                (16, 3) (m)
    fraction_in_bowl  share of the spheres inside the bowl       (1,) (-)
    fraction_in_cup   share of the spheres inside the mug        (1,) (-)
    ================  =========================================  ======================

    Action: ``Box(6,)`` twist ``[v (m/s), omega (rad/s)]``, world frame, bounds 0.25 m/s and
    1.5 rad/s per component (clipped; see :class:`TwistPandaEnv`).

    Reward 1.0 and ``terminated`` when at least half of the spheres are inside the bowl
    (within its inner radius, between its floor and 1 cm above its rim), else 0.0. ``info``:
    ``is_success``, ``n_in_bowl``, ``n_in_cup``, ``n_spilled`` (neither in the mug nor in
    the bowl), ``cup_slip_m`` (distance of the mug from its grasp pose).

    Default initial pose: position uniform in a 6 cm cube (+-3 cm per axis) around
    ``nominal_eef_pos`` (about 28 cm from the bowl's centre, mug bottom 17 cm above the
    table); orientation ``nominal_eef_quat`` (pointing down, mug upright) rotated by a
    world-frame rotation vector with a uniformly random axis and an angle uniform in
    [0, 0.15] rad. The bowl is always at the same place.
    """

    nominal_eef_pos = (-0.06, 0.10, TABLE_TOP_Z + 0.17 + _CUP_IN_EEF_POS[2])
    nominal_eef_quat = tuple(QUAT_DOWN_CLOSING_Y_WXYZ)
    # Fingers on the 16 mm handle: 0.02 (1 - c) = 8 mm per finger.
    gripper_closure = 0.6
    held_body = "cup"
    held_pose_in_eef = (_CUP_IN_EEF_POS, _CUP_IN_EEF_QUAT)
    attached_bodies = tuple(f"particle{i}" for i in range(_N_PARTICLES))
    start_pos_halfwidth_m = 0.03
    start_rot_max_rad = 0.15
    default_camera = "frontview"

    # ------------------------------------------------------------------ scene
    def _scene_xml(self) -> str:
        r_out = _CUP_R_IN + _CUP_WALL
        hx, hy, hz = _HANDLE
        m = _CUP_MASS
        cup_inertia = (m * (3 * r_out**2 + _CUP_H**2) / 12,) * 2 + (m * r_out**2 / 2,)
        pm = _PARTICLE_MASS
        pi_ = 0.4 * pm * _PARTICLE_R**2
        particles = "\n".join(
            f'<body name="particle{i}" pos="0 0 {1.5 + 0.02 * i}"><freejoint/>'
            f'<inertial pos="0 0 0" mass="{pm}" diaginertia="{pi_} {pi_} {pi_}"/>'
            f'<geom type="sphere" size="{_PARTICLE_R}" group="1" rgba="0.95 0.75 0.1 1" '
            f'friction="0.3 0.005 0.0001"/></body>'
            for i in range(_N_PARTICLES)
        )
        bx, by = _BOWL_XY
        return f"""
<mujoco>
  <worldbody>
    <body name="cup" pos="0 0 1.3">
      <freejoint/>
      <inertial pos="0 0 {0.5 * _CUP_H}" mass="{m}"
                diaginertia="{cup_inertia[0]} {cup_inertia[1]} {cup_inertia[2]}"/>
      <geom name="cup_bottom" type="cylinder" size="{r_out} {0.5 * _CUP_BOTTOM}"
            pos="0 0 {0.5 * _CUP_BOTTOM}" group="1" rgba="0.2 0.45 0.8 1"/>
      {ring_geoms("cup_wall", _CUP_R_IN, _CUP_WALL, 0.0, _CUP_H, 16, "0.2 0.45 0.8 1")}
      <geom name="cup_handle" type="box" size="{hx} {hy} {hz}"
            pos="{-(r_out + hx)} 0 {_HANDLE_Z}" group="1" rgba="0.2 0.45 0.8 1"/>
    </body>
    {particles}
    <body name="bowl" pos="{bx} {by} {TABLE_TOP_Z}">
      <geom name="bowl_bottom" type="cylinder" size="{_BOWL_R_IN + _BOWL_WALL} {0.5 * _BOWL_FLOOR}"
            pos="0 0 {0.5 * _BOWL_FLOOR}" group="1" rgba="0.85 0.85 0.8 1"/>
      {ring_geoms("bowl_wall", _BOWL_R_IN, _BOWL_WALL, 0.0, _BOWL_H, 24, "0.85 0.85 0.8 1")}
    </body>
  </worldbody>
</mujoco>
"""

    def _task_observation_space(self):
        return {
            "cup_pos": self.position_space(3),
            "cup_quat": spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float64),
            "particle_pos": self.position_space(_N_PARTICLES, 3),
            "fraction_in_bowl": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float64),
            "fraction_in_cup": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float64),
        }

    def _setup_task(self) -> None:
        m = self.model
        self._cup_id = m.body("cup").id
        self._particle_ids = np.array([m.body(f"particle{i}").id for i in range(_N_PARTICLES)])

    # ------------------------------------------------------------------ episode
    def _reset_task(self) -> None:
        # The framework has put the mug in the gripper; fill it layer by layer.
        cup_pos, cup_quat = self.body_pose(self._cup_id)
        rot = matrix_from_quat(cup_quat)
        ring = _CUP_R_IN - _PARTICLE_R - 0.008
        for i, b in enumerate(self._particle_ids):
            layer, k = divmod(i, 4)
            a = 0.5 * np.pi * k + 0.25 * np.pi * (layer % 2)
            local = np.array(
                [
                    ring * np.cos(a),
                    ring * np.sin(a),
                    _CUP_BOTTOM + _PARTICLE_R + 0.001 + layer * (2 * _PARTICLE_R + 0.001),
                ]
            )
            self.set_free_body_pose(b, cup_pos + rot @ local, np.array([1.0, 0.0, 0.0, 0.0]))

    def _particle_state(self):
        """Sphere positions (16, 3) and masks (in the bowl, in the mug), once per state."""
        if getattr(self, "_particle_key", None) != self.state_key:
            self._particle_cache = self._compute_particle_state()
            self._particle_key = self.state_key
        return self._particle_cache

    def _compute_particle_state(self):
        p = self.data.xpos[self._particle_ids].copy()
        d_bowl = np.linalg.norm(p[:, :2] - _BOWL_XY, axis=1)
        z_rel = p[:, 2] - TABLE_TOP_Z
        in_bowl = (d_bowl < _BOWL_R_IN) & (z_rel > 0.0) & (z_rel < _BOWL_H + 0.01)
        cup_pos, cup_quat = self.body_pose(self._cup_id)
        local = (p - cup_pos) @ matrix_from_quat(cup_quat)
        in_cup = (np.linalg.norm(local[:, :2], axis=1) < _CUP_R_IN) & (
            (local[:, 2] > 0.0) & (local[:, 2] < _CUP_H)
        )
        return p, in_bowl, in_cup

    def _task_observation(self):
        p, in_bowl, in_cup = self._particle_state()
        cup_pos, cup_quat = self.body_pose(self._cup_id)
        return {
            "cup_pos": cup_pos,
            "cup_quat": cup_quat,
            "particle_pos": p.copy(),
            "fraction_in_bowl": np.array([in_bowl.mean()]),
            "fraction_in_cup": np.array([in_cup.mean()]),
        }

    def _evaluate(self):
        _, in_bowl, in_cup = self._particle_state()
        n_bowl, n_cup = int(in_bowl.sum()), int(in_cup.sum())
        cup_pos, _ = self.body_pose(self._cup_id)
        grasp_pos, _ = self.eef_to_world(*self.held_pose_in_eef)
        measures = {
            "n_in_bowl": n_bowl,
            "n_in_cup": n_cup,
            "n_spilled": _N_PARTICLES - n_bowl - n_cup,
            "cup_slip_m": float(np.linalg.norm(cup_pos - grasp_pos)),
        }
        return n_bowl >= _SUCCESS_FRACTION * _N_PARTICLES, measures

    # ------------------------------------------------------------------ expert
    def expert_keyframes(self):
        """Over the bowl's near rim with the mug upright, then turn it by 115 degrees."""
        # With the mug turned, its opening is ~3 cm on the -y side of the grip site.
        over = np.array([_BOWL_XY[0] - 0.052, _BOWL_XY[1] + 0.085, TABLE_TOP_Z + 0.20])
        return [
            Keyframe(1.6, over + np.array([0.0, 0.02, 0.02]), grip_closing_y(20.0)),
            Keyframe(2.5, over, grip_closing_y(75.0)),
            Keyframe(3.3, over + np.array([0.0, -0.01, -0.01]), grip_closing_y(115.0)),
        ]
