"""The initial end-effector pose of an episode: the default distribution, the reset options,
and the checks of the requested pose (IK residual, the robot's contacts with the scene)."""

from __future__ import annotations

import mujoco
import numpy as np

from se3ds_gym.envs._ik import IKResult
from se3ds_gym.quaternion import quat_from_rotvec, quat_multiply
from se3ds_gym.validation import check_array, check_quat_wxyz

__all__ = [
    "IK_ACCEPT_M",
    "IK_ACCEPT_RAD",
    "UnreachablePoseError",
    "check_ik_reached",
    "check_reset_contacts",
    "ik_reached",
    "pose_from_reset_options",
    "sample_pose_around",
    "subtree_bodies",
]

#: Keys of ``reset(options=...)``.
RESET_OPTION_KEYS = ("eef_pos", "eef_quat")

# A reset pose counts as reached when IK gets this close (the contract allows 5 mm / 0.05 rad
# after settling; IK itself converges to 1e-4 m / 1e-3 rad when the pose is reachable).
IK_ACCEPT_M = 1e-3
IK_ACCEPT_RAD = 1e-2
# Penetration depth (m) between the robot (and what it holds) and the rest of the scene above
# which a requested initial pose is rejected.
RESET_PENETRATION_M = 2e-3


class UnreachablePoseError(ValueError):
    """A requested initial end-effector pose cannot be reached (IK residual or collision)."""


def ik_reached(ik: IKResult) -> bool:
    """Whether an IK result is within :data:`IK_ACCEPT_M` / :data:`IK_ACCEPT_RAD`."""
    return not (ik.pos_error_m > IK_ACCEPT_M or ik.rot_error_rad > IK_ACCEPT_RAD)


def check_ik_reached(ik: IKResult, pos0, quat0) -> None:
    """Raise :class:`UnreachablePoseError` unless IK reached ``pos0`` (m), ``quat0`` (wxyz)."""
    if not ik_reached(ik):
        raise UnreachablePoseError(
            f"initial pose eef_pos={np.round(pos0, 4).tolist()}, "
            f"eef_quat={np.round(quat0, 4).tolist()} is not reachable by the arm: IK "
            f"stopped {ik.pos_error_m * 1e3:.1f} mm / {ik.rot_error_rad:.3f} rad away "
            f"(accepted: {IK_ACCEPT_M * 1e3:g} mm / {IK_ACCEPT_RAD:g} rad)"
        )


def subtree_bodies(model: mujoco.MjModel, root_body: str) -> np.ndarray:
    """Ids of ``root_body`` and every body below it in the kinematic tree (sorted)."""
    first = model.body(root_body).id
    out = []
    for b in range(model.nbody):
        a = b
        while a not in (0, first):
            a = model.body_parentid[a]
        if a == first:
            out.append(b)
    return np.array(out)


def check_reset_contacts(
    model: mujoco.MjModel, data: mujoco.MjData, exempt_bodies: np.ndarray, pos0, quat0
) -> None:
    """Raise :class:`UnreachablePoseError` if an exempt body (the robot, what it holds) is more
    than ``RESET_PENETRATION_M`` into another body; ``pos0``, ``quat0`` name the pose in the
    message."""
    for i in range(data.ncon):
        con = data.contact[i]
        if con.dist > -RESET_PENETRATION_M:
            continue
        b1, b2 = model.geom_bodyid[con.geom1], model.geom_bodyid[con.geom2]
        e1, e2 = b1 in exempt_bodies, b2 in exempt_bodies
        if e1 == e2:
            continue
        robot_b, other_b = (b1, b2) if e1 else (b2, b1)
        raise UnreachablePoseError(
            f"initial pose eef_pos={np.round(pos0, 4).tolist()}, "
            f"eef_quat={np.round(quat0, 4).tolist()} puts {model.body(robot_b).name!r} "
            f"{-con.dist * 1e3:.1f} mm into {model.body(other_b).name!r}"
        )


def sample_pose_around(rng: np.random.Generator, pos, quat_wxyz, halfwidth_m, max_rot_rad):
    """A pose near ``pos`` (3,) m, ``quat_wxyz`` (4,): the position plus a uniform offset in a
    cube of half-width ``halfwidth_m``, the orientation rotated by a world-frame rotation
    vector with a uniformly random axis and an angle uniform in ``[0, max_rot_rad]``. Draws
    only from ``rng`` (3 uniform, 3 normal, 1 uniform, in that order)."""
    pos = np.asarray(pos) + rng.uniform(-halfwidth_m, halfwidth_m, size=3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0.0, max_rot_rad)
    return pos, quat_multiply(quat_from_rotvec(axis * angle), np.asarray(quat_wxyz))


def pose_from_reset_options(options, sample):
    """The initial pose ``(pos (3,) m, quat (4,) wxyz)`` of ``reset(options=...)``.

    ``options`` is None or a dict with the keys of :data:`RESET_OPTION_KEYS`; ``sample()``
    draws the default pose, which the given entries replace. It is called whenever the
    options are well formed (even if both entries are given), so the random stream does not
    depend on the options.
    """
    options = {} if options is None else options
    if not isinstance(options, dict):
        raise ValueError(f"options: expected a dict or None, got {type(options).__name__}")
    unknown = sorted(set(options) - set(RESET_OPTION_KEYS))
    if unknown:
        raise ValueError(
            f"options: unknown key(s) {unknown}; valid keys are {list(RESET_OPTION_KEYS)}"
        )
    pos, quat = sample()
    if "eef_pos" in options:
        pos = check_array(options["eef_pos"], "options['eef_pos'] (m, world frame)", (3,))
    if "eef_quat" in options:
        quat = check_quat_wxyz(
            check_array(options["eef_quat"], "options['eef_quat'] (wxyz)", (4,)),
            "options['eef_quat'] (wxyz)",
        )
    return np.array(pos, dtype=np.float64), np.array(quat, dtype=np.float64)
