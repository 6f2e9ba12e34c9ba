"""The arm's controller: robosuite's OSC configured for absolute world-frame pose goals."""

from __future__ import annotations

from se3ds_gym.envs._robosuite import load_composite_controller_config

__all__ = ["osc_pose_config"]


def osc_pose_config(kp: float) -> dict:
    """robosuite controller config of the Panda: ``OSC_POSE`` with absolute world-frame goals.

    Position and orientation are coupled (``uncouple_pos_ori=False``: decoupled, the position
    drifts during rotations), the stiffness is ``kp`` with critical damping, and robosuite's
    goal interpolation is off (the env leads the goal itself, see
    :mod:`se3ds_gym.envs.reference`).
    """
    cfg = load_composite_controller_config(robot="Panda")
    cfg["body_parts"]["right"].update(
        input_type="absolute",
        input_ref_frame="world",
        uncouple_pos_ori=False,
        kp=kp,
        damping_ratio=1.0,
        interpolation=None,
    )
    return cfg
