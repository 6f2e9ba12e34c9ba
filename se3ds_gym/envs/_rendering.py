"""Offscreen rendering of an env's scene, and the choice of the OpenGL backend.

MuJoCo picks its OpenGL backend (``MUJOCO_GL``) once, when it is imported; without a choice
it uses GLFW, which needs a display. The choice is made here, when a renderer is created, and
only if nobody made one: when ``MUJOCO_GL`` was unset at MuJoCo's import and there is no
display, the renderer gets an EGL context (as robosuite chooses on a headless machine). Set
``MUJOCO_GL`` yourself (``egl``, ``osmesa``, ``glfw``) to override.
"""

from __future__ import annotations

import os
import sys

import mujoco
import numpy as np

__all__ = ["OffscreenRenderer"]


def _headless_gl_context():
    """An EGL context class if MuJoCo's own choice would need a display it lacks, else None."""
    from mujoco.rendering.classic import gl_context

    chosen_at_import = getattr(gl_context, "_MUJOCO_GL", None)
    if chosen_at_import or not sys.platform.startswith("linux") or os.environ.get("DISPLAY"):
        return None
    from mujoco.egl import GLContext

    return GLContext


def _new_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    context = _headless_gl_context()
    if context is None:
        return mujoco.Renderer(model, height=height, width=width)
    # mujoco.Renderer creates its context from the module attribute; swap it for this call.
    from mujoco.rendering.classic import gl_context

    chosen = gl_context.GLContext
    gl_context.GLContext = context
    try:
        return mujoco.Renderer(model, height=height, width=width)
    finally:
        gl_context.GLContext = chosen


class OffscreenRenderer:
    """RGB images of the visual geoms of a scene from one named camera.

    Parameters
    ----------
    model : mujoco.MjModel
        The scene.
    height, width : int
        Image size in pixels (at most the model's offscreen buffer, 640 x 480 by default).
    camera : str
        Name of a camera of ``model``.
    """

    def __init__(self, model: mujoco.MjModel, height: int, width: int, camera: str):
        self._renderer = _new_renderer(model, height, width)
        self._camera = camera
        # robosuite keeps collision meshes in geom group 0 and visual ones in group 1.
        self._option = mujoco.MjvOption()
        self._option.geomgroup[0] = 0

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """Image of the state ``data``: uint8 array, shape (height, width, 3)."""
        self._renderer.update_scene(data, camera=self._camera, scene_option=self._option)
        return self._renderer.render().copy()

    def close(self) -> None:
        """Release the GL context."""
        self._renderer.close()
