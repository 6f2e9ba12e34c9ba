"""Frames of simulated episodes, for the report's filmstrips: which to render, and how.

A filmstrip shows what the robot did: a few frames of one simulated episode per policy and
task, rendered offscreen by the env itself (``render_mode="rgb_array"``; headless with EGL, or
OSMesa with ``MUJOCO_GL=osmesa``). It is cheap by design: one episode per unit of the run's
first seed (the unit's first simulated episode, demo 0), a few frames. Rendering only reads the
simulation's state, so the filmed episode is the scored one. When the env cannot render (no
OpenGL context, say), the error is kept instead of the frames and the unit goes on: the report
says why the filmstrip is missing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from se3ds_gym.evaluation.errors import BadValueError

__all__ = ["Film", "Filmstrip", "FrameRecorder"]

#: Largest frame the envs render by default (MuJoCo's offscreen buffer), pixels.
MAX_WIDTH, MAX_HEIGHT = 640, 480
#: Most frames of a filmstrip.
MAX_FRAMES = 12


@dataclass(frozen=True)
class Filmstrip:
    """Which frames the filmed episodes render.

    Attributes
    ----------
    frames : int
        Frames per episode (1 to :data:`MAX_FRAMES`), evenly spaced from the first observation
        to the last of the demo's duration (:meth:`steps`).
    width, height : int
        Frame size in pixels (at least 16, at most 640 x 480).
    camera : str
        The env's camera (``render_camera``); robosuite's ``agentview`` looks at the table
        from behind the robot's base, close enough to see the task's outcome.
    """

    frames: int = 5
    width: int = 256
    height: int = 192
    camera: str = "agentview"

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("frames", 1, MAX_FRAMES),
            ("width", 16, MAX_WIDTH),
            ("height", 16, MAX_HEIGHT),
        ):
            v = getattr(self, name)
            if not (type(v) is int and lo <= v <= hi):
                raise BadValueError(
                    f"Filmstrip.{name}", f": expected an integer in [{lo}, {hi}], got {v!r}"
                )
        if not (isinstance(self.camera, str) and self.camera):
            raise ValueError(f"Filmstrip.camera: expected a camera name, got {self.camera!r}")

    def describe(self) -> dict:
        """The settings, JSON-serialisable (the run's configuration)."""
        return {
            "frames": self.frames,
            "width": self.width,
            "height": self.height,
            "camera": self.camera,
        }

    def steps(self, n_samples: int) -> list[int]:
        """Observation indices to render in an episode of ``n_samples`` observations (0 is the
        one after ``reset``), increasing, at most :attr:`frames` of them."""
        k = np.linspace(0, max(n_samples - 1, 0), self.frames).round().astype(int)
        return sorted({int(i) for i in k})

    def render_kwargs(self) -> dict:
        """The ``gym.make`` arguments of an env that renders these frames."""
        return {
            "render_mode": "rgb_array",
            "render_width": self.width,
            "render_height": self.height,
            "render_camera": self.camera,
        }


class FrameRecorder:
    """``recorder(k, env)`` after the reset (``k = 0``) and after every step ``k``: renders
    the env at the chosen observation indices.

    Parameters
    ----------
    steps : sequence of int
        Observation indices to render.
    shape : (int, int)
        Expected ``(height, width)`` of a frame.

    Attributes
    ----------
    frames : list of ndarray, shape (height, width, 3), uint8
    rendered : list of int
        The observation index of each frame.
    error : str or None
        Why rendering stopped (``"ExceptionType: message"``); no frame is kept then.
    """

    def __init__(self, steps: Sequence[int], shape: tuple[int, int]):
        self.steps = frozenset(int(k) for k in steps)
        self.shape = (int(shape[0]), int(shape[1]), 3)
        self.frames: list[np.ndarray] = []
        self.rendered: list[int] = []
        self.error: str | None = None

    def __call__(self, k: int, env) -> None:
        if self.error is not None or k not in self.steps:
            return
        try:
            image = env.render()
        except Exception as exc:  # any GL or renderer failure: the filmstrip is optional
            self._fail(f"{type(exc).__name__}: {exc}")
            return
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.shape != self.shape:
            self._fail(
                f"the env rendered a {image.dtype} array of shape {image.shape}, expected uint8 "
                f"{self.shape}"
            )
            return
        self.frames.append(image.copy())
        self.rendered.append(int(k))

    def _fail(self, message: str) -> None:
        self.error = message
        self.frames, self.rendered = [], []

    def film(self, episode: int) -> Film:
        """What was recorded, as the :class:`Film` of the unit's episode ``episode``."""
        if self.error is not None or not self.frames:
            return Film(episode, (), None, self.error or "no frame was rendered")
        return Film(episode, tuple(self.rendered), np.stack(self.frames), None)


@dataclass(frozen=True, eq=False)
class Film:
    """The filmstrip of one unit.

    Attributes
    ----------
    episode : int
        Index of the filmed episode in the unit's episodes.
    steps : tuple of int
        Observation index of each frame, increasing (empty when ``frames`` is None).
    frames : ndarray, shape (F, height, width, 3), uint8, or None
        RGB frames; None when rendering failed.
    error : str or None
        Why there are no frames.
    """

    episode: int
    steps: tuple[int, ...]
    frames: np.ndarray | None
    error: str | None
