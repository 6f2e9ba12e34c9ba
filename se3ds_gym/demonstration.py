"""The demonstration data model: one timed end-effector pose trajectory."""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from se3ds_gym.errors import DataFormatError
from se3ds_gym.quaternion import quat_make_continuous
from se3ds_gym.validation import QUAT_NORM_TOL, check_array

__all__ = [
    "MIN_MOTION_M",
    "MIN_ROTATION_RAD",
    "POS_UNITS",
    "Demonstration",
    "DemonstrationWarning",
    "check_demos",
    "check_motion",
]

#: Supported position units and their size in metres.
POS_UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: A demonstration whose position stays within this distance of its start (m) ...
MIN_MOTION_M = 1e-4
#: ... and whose orientation stays within this angle of its start (rad) does not move.
MIN_ROTATION_RAD = 1e-3


class DemonstrationWarning(UserWarning):
    """A demonstration was corrected at construction (sign flips removed, renormalised)."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Demonstration:
    """A demonstrated end-effector pose trajectory, validated at construction.

    Parameters
    ----------
    t : array_like, shape (N,)
        Timestamps in s, strictly increasing, N >= 2.
    pos : array_like, shape (N, 3)
        End-effector position in ``frame``, in ``pos_unit``.
    quat : array_like, shape (N, 4)
        End-effector orientation in ``frame``, unit quaternions **w, x, y, z**. Norms within
        ``1e-3`` of one are renormalised; sign flips between consecutive samples are removed
        (``q[i]`` negated when ``q[i] . q[i-1] < 0``). Both corrections are listed in
        ``corrections`` and reported with a :class:`DemonstrationWarning`.
    pos_unit : {"m", "cm", "mm"}
        Length unit of ``pos`` (RoboTasks9 is in ``"cm"``, the simulated demos in ``"m"``).
    frame : str
        Name of the frame positions and orientations are expressed in (e.g. ``"world"``).
    twist : array_like, shape (N, 6), optional
        Recorded or commanded twist ``[v (pos_unit/s), omega (rad/s)]``, both in ``frame``.
    name : str
        Free-form identifier (task and index, file and group...).
    success : bool, optional
        Task success of the demonstration, if known.

    Attributes
    ----------
    corrections : tuple of str
        Human-readable list of what construction changed (empty when nothing was changed).

    Raises
    ------
    DataFormatError
        Wrong shapes, non-finite values, N < 2, non-increasing timestamps, non-unit quaternions
        or an unknown unit. The message names the field and what was expected.

    Examples
    --------
    A sign flip inside a demo is removed and reported:

    >>> import warnings
    >>> import numpy as np
    >>> from se3ds_gym import Demonstration, DemonstrationWarning
    >>> t = np.arange(3) * 0.05  # s
    >>> pos = np.zeros((3, 3))  # m
    >>> quat = np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0], [1.0, 0, 0, 0]])  # wxyz
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore", DemonstrationWarning)
    ...     demo = Demonstration(t, pos, quat, pos_unit="m")
    >>> demo.quat[:, 0]
    array([1., 1., 1.])
    >>> len(demo.corrections)
    1
    """

    t: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    pos_unit: str = "m"
    frame: str = "world"
    twist: np.ndarray | None = None
    name: str = ""
    success: bool | None = None
    corrections: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        label = f"Demonstration {self.name!r}" if self.name else "Demonstration"
        try:
            t = check_array(self.t, f"{label}.t", (None,))
            n = t.shape[0]
            pos = check_array(self.pos, f"{label}.pos", (n, 3))
            quat = check_array(self.quat, f"{label}.quat", (n, 4))
            twist = (
                None if self.twist is None else check_array(self.twist, f"{label}.twist", (n, 6))
            )
        except ValueError as exc:
            raise DataFormatError(str(exc)) from None
        if n < 2:
            raise DataFormatError(f"{label}: needs at least 2 samples, got {n}")
        dt = np.diff(t)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0))
            raise DataFormatError(
                f"{label}.t: timestamps must be strictly increasing; t[{i + 1}] = {t[i + 1]!r} "
                f"after t[{i}] = {t[i]!r}"
            )
        if self.pos_unit not in POS_UNITS:
            raise DataFormatError(
                f"{label}.pos_unit: expected one of {sorted(POS_UNITS)}, got {self.pos_unit!r}"
            )
        corrections = list(self.corrections)
        norm = np.linalg.norm(quat, axis=1)
        err = float(np.max(np.abs(norm - 1.0)))
        if err > QUAT_NORM_TOL:
            i = int(np.argmax(np.abs(norm - 1.0)))
            raise DataFormatError(
                f"{label}.quat: expected unit quaternions (w, x, y, z); sample {i} has norm "
                f"{norm[i]:.6g} (tolerance {QUAT_NORM_TOL:g})"
            )
        if err > 1e-12:
            quat = quat / norm[:, None]
            if err > 1e-9:
                corrections.append(f"renormalised quaternions (max |norm - 1| = {err:.3g})")
        quat, n_flips = quat_make_continuous(quat)
        if n_flips:
            corrections.append(f"removed {n_flips} quaternion sign flip(s)")
        new = tuple(corrections[len(self.corrections) :])
        if new:
            warnings.warn(f"{label}: " + "; ".join(new), DemonstrationWarning, stacklevel=3)
        object.__setattr__(self, "t", _readonly(t))
        object.__setattr__(self, "pos", _readonly(pos))
        object.__setattr__(self, "quat", _readonly(quat))
        object.__setattr__(self, "twist", None if twist is None else _readonly(twist))
        object.__setattr__(self, "corrections", tuple(corrections))
        if self.success is not None:
            object.__setattr__(self, "success", bool(self.success))

    # ------------------------------------------------------------------ derived quantities
    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` in s."""
        return float(self.t[-1] - self.t[0])

    @property
    def dt(self) -> np.ndarray:
        """Time steps (N - 1,) in s."""
        return np.diff(self.t)

    @property
    def lin_vel(self) -> np.ndarray | None:
        """Linear part (N, 3) of ``twist`` (pos_unit/s), or None."""
        return None if self.twist is None else self.twist[:, :3]

    @property
    def ang_vel(self) -> np.ndarray | None:
        """Angular part (N, 3) of ``twist`` (rad/s, world frame), or None."""
        return None if self.twist is None else self.twist[:, 3:]

    # ------------------------------------------------------------------ copies
    def replace(self, **changes) -> Demonstration:
        """A validated copy with some fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def to_unit(self, pos_unit: str) -> Demonstration:
        """The same demonstration with positions (and linear twist) expressed in ``pos_unit``."""
        if pos_unit not in POS_UNITS:
            raise ValueError(f"pos_unit: expected one of {sorted(POS_UNITS)}, got {pos_unit!r}")
        s = POS_UNITS[self.pos_unit] / POS_UNITS[pos_unit]
        twist = None
        if self.twist is not None:
            twist = np.concatenate([self.twist[:, :3] * s, self.twist[:, 3:]], axis=1)
        return self.replace(pos=self.pos * s, twist=twist, pos_unit=pos_unit)

    def __repr__(self) -> str:
        return (
            f"Demonstration(name={self.name!r}, n_samples={self.n_samples}, "
            f"duration={self.duration:.3g} s, pos_unit={self.pos_unit!r}, frame={self.frame!r}, "
            f"twist={'yes' if self.twist is not None else 'no'})"
        )


def check_demos(demos) -> list[Demonstration]:
    """Validate a list of demonstrations passed to ``fit``.

    Raises
    ------
    ValueError
        Empty input, an element that is not a ``Demonstration``, or demos whose position units
        or frames differ.
    """
    if isinstance(demos, Demonstration):
        demos = [demos]
    if not isinstance(demos, Sequence) or isinstance(demos, (str, bytes)):
        raise ValueError(f"demos: expected a list of Demonstration, got {type(demos).__name__}")
    demos = list(demos)
    if not demos:
        raise ValueError("demos: expected at least one Demonstration, got an empty list")
    for i, d in enumerate(demos):
        if not isinstance(d, Demonstration):
            raise ValueError(f"demos[{i}]: expected a Demonstration, got {type(d).__name__}")
    units = sorted({d.pos_unit for d in demos})
    if len(units) > 1:
        raise ValueError(
            f"demos: all demonstrations must share one position unit, got {units}; "
            "convert them first (Demonstration.to_unit)"
        )
    frames = sorted({d.frame for d in demos})
    if len(frames) > 1:
        raise ValueError(f"demos: all demonstrations must share one frame, got {frames}")
    return demos


def check_motion(
    demos: Sequence[Demonstration], *, position: bool = True, orientation: bool = True
) -> None:
    """Refuse demonstrations that do not move in any block a model learns.

    A demo moves in position when some sample is more than :data:`MIN_MOTION_M` from its first
    one, and in orientation when some sample is more than :data:`MIN_ROTATION_RAD` of rotation
    from its first one. A demo that moves in none of the learned blocks teaches nothing but
    zero velocities at one pose (a fit would look fine and mean nothing).

    Parameters
    ----------
    demos : sequence of Demonstration
        Already checked with :func:`check_demos`.
    position, orientation : bool
        The blocks the model learns.

    Raises
    ------
    ValueError
        A demo that does not move (the message gives how far it moved and the floors).
    """
    blocks = [b for b, on in (("position", position), ("orientation", orientation)) if on]
    for i, d in enumerate(demos):
        min_motion = MIN_MOTION_M / POS_UNITS[d.pos_unit]
        moved = float(np.max(np.linalg.norm(d.pos - d.pos[0], axis=1)))
        cos_half = float(np.min(np.abs(d.quat @ d.quat[0])))
        turned = 2.0 * float(np.arccos(np.clip(cos_half, 0.0, 1.0)))
        if (position and moved > min_motion) or (orientation and turned > MIN_ROTATION_RAD):
            continue
        parts = []
        if position:
            parts.append(
                f"its position stays within {moved:.3g} {d.pos_unit} of the start "
                f"(needs > {min_motion:g} {d.pos_unit})"
            )
        if orientation:
            parts.append(
                f"its orientation within {turned:.3g} rad (needs > {MIN_ROTATION_RAD:g} rad)"
            )
        raise ValueError(
            f"demos[{i}] ({d.name!r}) does not move in the learned {' or '.join(blocks)}: "
            + " and ".join(parts)
            + "; remove it or record a demonstration that moves"
        )
