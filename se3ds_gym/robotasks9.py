"""Loader for the RoboTasks9 benchmark (real kinesthetic Franka demonstrations).

Format (public repository ``sayantanauddy/clfd-snode``, ``datasets/robottasks/pos_ori/``, MIT
licence): one ``<task>.npy`` per task, float64 of shape ``(9 demos, 1000 samples, 7)`` with
columns ``px, py, pz, qw, qx, qy, qz``; positions in **centimetres** in the robot base frame,
quaternions scalar first. The files carry no timestamps.

A task file is read only after its ``.npy`` header has been checked: a plain numeric dtype, the
shape above, at most :data:`MAX_TASK_FILE_BYTES`, and as many data bytes as the header declares.
"""

from __future__ import annotations

import math
import numbers
from pathlib import Path

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.errors import DataFormatError

__all__ = ["MAX_TASK_FILE_BYTES", "ROBOTASKS9_TASKS", "load_robotasks9", "robotasks9_tasks"]

#: Largest task array read, bytes (256 MiB; a RoboTasks9 task is about 0.5 MB).
MAX_TASK_FILE_BYTES = 1 << 28

#: The nine tasks in the benchmark's order.
ROBOTASKS9_TASKS = (
    "openbox",
    "bottle2shelf",
    "platestandingtolying",
    "pouring",
    "matfolding",
    "obstaclerotate",
    "pan2stove",
    "scoop",
    "wineglass",
)


def robotasks9_tasks(path) -> list[str]:
    """Names of the tasks (``<task>.npy`` files) found in a RoboTasks9 folder, sorted in the
    benchmark's order (unknown names last, alphabetically)."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"RoboTasks9 folder not found: {path}")
    names = [p.stem for p in path.glob("*.npy")]
    order = {t: i for i, t in enumerate(ROBOTASKS9_TASKS)}
    return sorted(names, key=lambda n: (order.get(n, len(order)), n))


def _read_task_array(file: Path) -> np.ndarray:
    """The task array of ``file``, its header checked before the data is read."""
    if not file.is_file():
        kind = "a folder" if file.is_dir() else "not a regular file"
        raise DataFormatError(f"{file}: is {kind}, not a <task>.npy array file")
    with open(file, "rb") as fp:
        try:
            major, _ = np.lib.format.read_magic(fp)
            if major not in (1, 2):
                raise ValueError(f".npy format version {major} is not supported")
            read_header = (
                np.lib.format.read_array_header_1_0
                if major == 1
                else np.lib.format.read_array_header_2_0
            )
            shape, _, dtype = read_header(fp)
        except (ValueError, EOFError, SyntaxError) as exc:
            raise DataFormatError(f"{file}: not a plain numeric .npy array ({exc})") from None
        if dtype.hasobject or dtype.kind not in "fiu" or dtype.fields is not None:
            raise DataFormatError(
                f"{file}: not a plain numeric .npy array (expected a float or integer dtype, "
                f"got {dtype})"
            )
        if len(shape) == 3 and shape[0] == 0:
            raise DataFormatError(f"{file}: holds no demonstrations (shape {shape})")
        if len(shape) != 3 or shape[2] != 7 or shape[1] < 2:
            raise DataFormatError(
                f"{file}: expected shape (n_demos, n_samples >= 2, 7) with columns "
                f"px, py, pz, qw, qx, qy, qz; got {shape}"
            )
        declared = math.prod(shape) * dtype.itemsize
        if declared > MAX_TASK_FILE_BYTES:
            raise DataFormatError(
                f"{file}: declares shape {shape} ({declared} bytes), more than the "
                f"{MAX_TASK_FILE_BYTES} bytes a task file may hold"
            )
        stored = file.stat().st_size - fp.tell()
        if stored < declared:
            raise DataFormatError(
                f"{file}: declares shape {shape} ({declared} bytes) but holds {stored} data bytes"
            )
        fp.seek(0)
        try:
            return np.lib.format.read_array(fp, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise DataFormatError(f"{file}: unreadable .npy data ({exc})") from None


def _load_file(file: Path, task: str, sample_rate_hz: float) -> list[Demonstration]:
    arr = _read_task_array(file)
    t = np.arange(arr.shape[1]) / sample_rate_hz
    try:
        return [
            Demonstration(
                t=t,
                pos=arr[i, :, :3],
                quat=arr[i, :, 3:],
                pos_unit="cm",
                frame="robot_base",
                name=f"{task}/{i}",
            )
            for i in range(arr.shape[0])
        ]
    except DataFormatError as exc:
        raise DataFormatError(f"{file}: {exc}") from None


def _check_sample_rate(value) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"sample_rate_hz: expected a finite number > 0 (Hz), got {value!r}")
    return float(value)


def load_robotasks9(path, task: str | None = None, *, sample_rate_hz: float = 100.0):
    """Load RoboTasks9 demonstrations.

    Parameters
    ----------
    path : str or Path
        A folder holding ``<task>.npy`` files, or one such file.
    task : str, optional
        Task name (file stem) to load from a folder. If None, every task found is loaded.
    sample_rate_hz : float
        The files have no timestamps; sample ``i`` is given ``t = i / sample_rate_hz`` s. The
        upstream loaders assume either 60 Hz or a 10 s duration (100 Hz for 1000 samples); a
        fitted DS and its rollouts are invariant to this choice as long as the same time base
        is used to fit and to roll out.

    Returns
    -------
    list of Demonstration
        When ``task`` is given or ``path`` is a file.
    dict of str to list of Demonstration
        When ``path`` is a folder and ``task`` is None (keys in benchmark order).

    Raises
    ------
    FileNotFoundError
        Missing path, or a task that is not in the folder (the message lists those that are).
    ValueError
        ``sample_rate_hz`` not a finite number > 0.
    DataFormatError
        A file that is not a numeric ``.npy`` array of the documented shape, whose header
        declares more data than it holds or than :data:`MAX_TASK_FILE_BYTES`, a ``<task>.npy``
        that is a folder, or samples that are not valid poses (the message names the file).
    """
    sample_rate_hz = _check_sample_rate(sample_rate_hz)
    path = Path(path)
    if path.is_file():
        return _load_file(path, path.stem, sample_rate_hz)
    if not path.exists():
        raise FileNotFoundError(f"RoboTasks9 path not found: {path}")
    tasks = robotasks9_tasks(path)
    if task is not None:
        if task not in tasks:
            raise FileNotFoundError(
                f"task {task!r} not found in {path}; tasks there: {tasks or 'none'}"
            )
        return _load_file(path / f"{task}.npy", task, sample_rate_hz)
    if not tasks:
        raise FileNotFoundError(f"no RoboTasks9 <task>.npy files in {path}")
    return {name: _load_file(path / f"{name}.npy", name, sample_rate_hz) for name in tasks}
