"""The robosuite side of every env: a Panda on robosuite's table with a task's MJCF objects.

:class:`SceneEnv` is a plain robosuite ``ManipulationEnv``: the robot, the arena and the
controller are robosuite's; the task's objects are written as an MJCF fragment (bodies,
equality constraints, contact exclusions, assets) and merged into the model XML before it is
compiled. It can be stepped on its own with robosuite's absolute OSC action (the benchmarks do
that); :class:`se3ds_gym.envs.twist_env.TwistPandaEnv` wraps it.

Physics settings that differ from robosuite's defaults (each measured, see BENCHMARKS.md):

- ``opt.density = opt.viscosity = 0`` (robosuite: air, 1.2 kg/m^3). The Panda model in
  robosuite 1.5.2 has placeholder link inertias (0.1 kg m^2 for links of 0.5-4 kg), so
  MuJoCo's inertia-box fluid model sees boxes of 0.6-2.4 m per side; at 1 rad/s about the
  gripper axis that drag is ~6 N m on joint 7 and the hand lags a rotation command by ~7 %.
- ``opt.timestep`` is a constructor argument (the envs use 5 ms instead of robosuite's 2 ms):
  robosuite runs its Python OSC at every physics step, so the step cost is proportional to
  the number of physics steps per control period.
- No robosuite observables: the gymnasium env reads its observation from ``MjData`` once per
  control step, while robosuite evaluates observables at every physics step.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from se3ds_gym.envs._robosuite import ManipulationEnv, ManipulationTask, TableArena

__all__ = [
    "ARENA_SIZE",
    "TABLE_FULL_SIZE",
    "TABLE_TOP_Z",
    "SceneEnv",
    "merge_mjcf",
    "ring_geoms",
    "set_arena_size",
]

#: Table size (x, y, thickness) in m and the height of its top surface (world z, m).
TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
TABLE_TOP_Z = 0.8

# MJCF sections a task fragment may contribute, merged into the compiled model in this order.
_SECTIONS = ("asset", "worldbody", "equality", "contact")


def merge_mjcf(xml: str, fragment: str) -> str:
    """Append the children of ``fragment``'s MJCF sections to those of ``xml``.

    Parameters
    ----------
    xml : str
        A complete MJCF model (``<mujoco>`` root).
    fragment : str
        A ``<mujoco>`` element whose ``asset``, ``worldbody``, ``equality`` and ``contact``
        children are copied into ``xml`` (sections missing in ``xml`` are created). Any other
        section raises ``ValueError``.
    """
    root = ET.fromstring(xml)
    frag = ET.fromstring(fragment)
    if frag.tag != "mujoco":
        raise ValueError(f"task MJCF fragment: expected a <mujoco> root, got <{frag.tag}>")
    for section in frag:
        if section.tag not in _SECTIONS:
            raise ValueError(
                f"task MJCF fragment: section <{section.tag}> is not supported; "
                f"expected one of {list(_SECTIONS)}"
            )
        target = root.find(section.tag)
        if target is None:
            target = ET.SubElement(root, section.tag)
        target.extend(list(section))
    return ET.tostring(root, encoding="unicode")


#: MuJoCo arena per MjData (constraints, contacts, stack). robosuite's base model asks for
#: nconmax = njmax = 5000, a 1.25 GB arena per env that these scenes use 0.3 MB of (Pouring,
#: 52 contacts); the virtual size made os.fork (async vector envs) fail with ENOMEM once a
#: process held a few envs.
ARENA_SIZE = "32M"


def set_arena_size(xml: str, memory: str = ARENA_SIZE) -> str:
    """Replace the ``<size>`` element's ``nconmax`` / ``njmax`` with ``memory`` (MJCF)."""
    root = ET.fromstring(xml)
    size = root.find("size")
    if size is None:
        size = ET.SubElement(root, "size")
    for legacy in ("nconmax", "njmax"):
        size.attrib.pop(legacy, None)
    size.set("memory", memory)
    return ET.tostring(root, encoding="unicode")


def ring_geoms(prefix, r_in, wall, z0, height, n, rgba, extra=""):
    """MJCF box geoms (group 1) approximating a cylindrical wall around the body's z axis.

    Parameters
    ----------
    prefix : str
        Geom names are ``prefix0 ... prefix{n-1}``; geom ``i`` is centred at angle
        ``2 pi i / n`` from the body's x axis.
    r_in, wall, z0, height : float
        Inner radius, wall thickness, bottom (body z) and height of the wall, m.
    n : int
        Number of boxes.
    rgba : str
        Colour, ``"r g b a"``.
    extra : str
        More attributes for every geom.
    """
    r_mid = r_in + 0.5 * wall
    half_w = r_mid * np.tan(np.pi / n) + 0.5 * wall * np.tan(np.pi / n) + 1e-4
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        out.append(
            f'<geom name="{prefix}{i}" type="box" size="{0.5 * wall} {half_w} {0.5 * height}" '
            f'pos="{r_mid * np.cos(a)} {r_mid * np.sin(a)} {z0 + 0.5 * height}" '
            f'euler="0 0 {a}" group="1" rgba="{rgba}" {extra}/>'
        )
    return "\n".join(out)


class SceneEnv(ManipulationEnv):
    """A single Panda at robosuite's table with the objects of one task.

    Parameters
    ----------
    scene_xml : str
        MJCF fragment of the task (see :func:`merge_mjcf`); world-frame positions in m.
    controller_config : dict
        robosuite composite controller configuration (``load_composite_controller_config``).
    physics_timestep : float
        MuJoCo time step in s; ``1 / control_freq`` must be an integer multiple of it.
    control_freq : int
        Control (policy) frequency in Hz.
    success_fn : callable, optional
        ``success_fn() -> bool``, used for robosuite's ``reward`` / ``_check_success``.
    reset_fn : callable, optional
        Called at the end of robosuite's ``_reset_internal`` (robot joints already set),
        to place the task's objects.
    """

    def __init__(
        self,
        *,
        scene_xml: str,
        controller_config: dict,
        physics_timestep: float,
        control_freq: int,
        success_fn: Callable[[], bool] | None = None,
        reset_fn: Callable[[], None] | None = None,
    ):
        n_sub = 1.0 / (control_freq * physics_timestep)
        if abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
            raise ValueError(
                f"physics_timestep: 1 / control_freq = {1.0 / control_freq:g} s must be an "
                f"integer multiple of it, got {physics_timestep:g} s"
            )
        self._scene_xml = scene_xml
        self._physics_timestep = float(physics_timestep)
        # The hooks are installed after robosuite's constructor, which already runs one reset.
        self._success_fn = None
        self._reset_fn = None
        super().__init__(
            robots="Panda",
            controller_configs=controller_config,
            initialization_noise=None,
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=False,
            control_freq=control_freq,
            horizon=10**9,
            ignore_done=True,
            hard_reset=False,
            renderer="mujoco",
        )
        self._success_fn = success_fn
        self._reset_fn = reset_fn

    # ---------------------------------------------------------------- model
    def _check_robot_configuration(self, robots):
        if list(robots) != ["Panda"]:
            raise ValueError(f"SceneEnv supports one Panda, got {robots!r}")

    def _load_model(self):
        super()._load_model()
        robot_model = self.robots[0].robot_model
        robot_model.set_base_xpos(robot_model.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
        arena = TableArena(
            table_full_size=TABLE_FULL_SIZE,
            table_offset=(0.0, 0.0, TABLE_TOP_Z),
        )
        arena.set_origin([0, 0, 0])
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[robot_model])

    def edit_model_xml(self, xml_str):
        return set_arena_size(merge_mjcf(super().edit_model_xml(xml_str), self._scene_xml))

    def _initialize_sim(self, xml_string=None):
        super()._initialize_sim(xml_string)
        opt = self.sim.model._model.opt
        opt.timestep = self._physics_timestep
        opt.density = 0.0
        opt.viscosity = 0.0
        self.model_timestep = self._physics_timestep

    def initialize_time(self, control_freq):
        super().initialize_time(control_freq)
        self.model_timestep = self._physics_timestep

    def _setup_observables(self):
        return OrderedDict()

    # ---------------------------------------------------------------- episode
    def _reset_internal(self):
        super()._reset_internal()
        if self._reset_fn is not None:
            self._reset_fn()

    def reward(self, action=None):
        return float(self._check_success())

    def _check_success(self):
        return bool(self._success_fn()) if self._success_fn is not None else False

    # ---------------------------------------------------------------- helpers
    @property
    def n_substeps(self) -> int:
        """Physics steps per control step."""
        return round(self.control_timestep / self.model_timestep)

    def robot_xml(self) -> str:
        """MJCF of the robot alone (arm, gripper, mount) at its world pose, for IK."""
        return self.robots[0].robot_model.get_xml()

    @property
    def eef_site_name(self) -> str:
        return self.robots[0].gripper["right"].important_sites["grip_site"]

    @property
    def gripper(self):
        return self.robots[0].gripper["right"]
