"""Held objects: the task's MJCF fragment with the grasp weld, and the weld's pose data."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from se3ds_gym.quaternion import matrix_from_quat, quat_multiply

__all__ = ["EEF_BODY_NAME", "GRASP_WELD_NAME", "scene_with_grasp_weld", "weld_pose_in_eef_body"]

#: Name of the weld equality that holds a task's ``held_body`` in the gripper.
GRASP_WELD_NAME = "se3ds_grasp"
#: The gripper body the weld attaches to.
EEF_BODY_NAME = "gripper0_right_eef"


def scene_with_grasp_weld(fragment_xml: str, held_body: str | None) -> str:
    """The task's MJCF fragment, plus a weld of ``held_body`` to the gripper if it is set.

    The held body is also declared gravity-compensated (``gravcomp="1"``): MuJoCo computes
    gravity compensation only if some body has it when the model is compiled
    (``mjModel.ngravcomp > 0``), so it is declared here and toggled at run time.
    """
    frag = ET.fromstring(fragment_xml)
    if held_body is not None:
        body = frag.find(f".//body[@name='{held_body}']")
        if body is None:
            raise ValueError(f"held_body {held_body!r} is not a body of the fragment")
        body.set("gravcomp", "1")
        eq = frag.find("equality")
        if eq is None:
            eq = ET.SubElement(frag, "equality")
        ET.SubElement(
            eq,
            "weld",
            name=GRASP_WELD_NAME,
            body1=EEF_BODY_NAME,
            body2=held_body,
            solref="0.01 1",
        )
    return ET.tostring(frag, encoding="unicode")


def weld_pose_in_eef_body(site_pos_in_body, site_quat_in_body, pos_in_site, quat_in_site):
    """Pose of the held body in the eef body's frame (the weld's ``eq_data``).

    Parameters
    ----------
    site_pos_in_body : array_like, shape (3,)
        Grip-site position in the eef body's frame, m.
    site_quat_in_body : array_like, shape (4,)
        Grip-site orientation in the eef body's frame, wxyz.
    pos_in_site : array_like, shape (3,)
        Held body's position in the grip-site frame, m.
    quat_in_site : array_like, shape (4,)
        Held body's orientation in the grip-site frame, wxyz.

    Returns
    -------
    pos : ndarray, shape (3,)
        m, eef body frame.
    quat : ndarray, shape (4,)
        wxyz, eef body frame.
    """
    pos = site_pos_in_body + matrix_from_quat(site_quat_in_body) @ np.asarray(pos_in_site)
    return pos, quat_multiply(site_quat_in_body, quat_in_site)
