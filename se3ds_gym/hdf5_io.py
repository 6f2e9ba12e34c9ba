"""HDF5 demonstration datasets in the robomimic layout.

Layout (``format_version`` 1)::

    /data                       attrs: format="se3ds-gym-demos", format_version=1,
                                       quat_order="wxyz", pos_unit, frame, twist_frame="world",
                                       total (number of samples), env_id (optional),
                                       env_args (JSON string, optional)
    /data/demo_<i>              attrs: num_samples, name, success (optional)
    /data/demo_<i>/t            (N,)   timestamps, s
    /data/demo_<i>/obs/eef_pos  (N, 3) end-effector position, pos_unit, in frame
    /data/demo_<i>/obs/eef_quat (N, 4) end-effector orientation, quat_order (w, x, y, z)
    /data/demo_<i>/obs/<key>    (N, ...) optional task observations
    /data/demo_<i>/actions      (N, 6) optional commanded twist [v (pos_unit/s), omega (rad/s)]

Demos are numbered from 0 and read back in numeric order. A file that declares
``quat_order="xyzw"`` (robomimic's own ``robot0_eef_quat`` order) is converted to wxyz on read.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import h5py
import numpy as np

from se3ds_gym._hdf5_guard import (
    attr_bool,
    attr_int,
    attr_str,
    child,
    member_names,
    read_dataset,
)
from se3ds_gym.demonstration import Demonstration, check_demos
from se3ds_gym.errors import DataFormatError
from se3ds_gym.quaternion import quat_wxyz_from_xyzw

__all__ = ["HDF5_FORMAT", "HDF5_FORMAT_VERSION", "load_demos_hdf5", "save_demos_hdf5"]

HDF5_FORMAT = "se3ds-gym-demos"
HDF5_FORMAT_VERSION = 1
_DEMO_RE = re.compile(r"^demo_(\d+)$")


def save_demos_hdf5(
    path,
    demos: Sequence[Demonstration],
    *,
    extra_obs: Sequence[Mapping[str, np.ndarray]] | None = None,
    env_id: str | None = None,
    env_args: Mapping | None = None,
) -> Path:
    """Write demonstrations to ``path`` (overwritten) in the layout of the module docstring.

    Parameters
    ----------
    path : str or Path
        Output file.
    demos : sequence of Demonstration
        Must share one position unit and frame. Their ``twist`` is written as ``actions``.
    extra_obs : sequence of mapping, optional
        Per demo, additional observation arrays with N rows (e.g. object poses).
    env_id : str, optional
        Gymnasium id of the env that produced the demos.
    env_args : mapping, optional
        JSON-serialisable description of the env configuration (stored as robomimic does).
    """
    demos = check_demos(demos)
    if extra_obs is not None and len(extra_obs) != len(demos):
        raise ValueError(
            f"extra_obs: expected one mapping per demo ({len(demos)}), got {len(extra_obs)}"
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        g = f.create_group("data")
        g.attrs["format"] = HDF5_FORMAT
        g.attrs["format_version"] = HDF5_FORMAT_VERSION
        g.attrs["quat_order"] = "wxyz"
        g.attrs["pos_unit"] = demos[0].pos_unit
        g.attrs["frame"] = demos[0].frame
        g.attrs["twist_frame"] = "world"
        g.attrs["total"] = int(sum(d.n_samples for d in demos))
        if env_id is not None:
            g.attrs["env_id"] = env_id
        if env_args is not None:
            g.attrs["env_args"] = json.dumps(dict(env_args), sort_keys=True)
        for i, d in enumerate(demos):
            dg = g.create_group(f"demo_{i}")
            dg.attrs["num_samples"] = d.n_samples
            dg.attrs["name"] = d.name
            if d.success is not None:
                dg.attrs["success"] = bool(d.success)
            dg.create_dataset("t", data=d.t)
            og = dg.create_group("obs")
            og.create_dataset("eef_pos", data=d.pos)
            og.create_dataset("eef_quat", data=d.quat)
            if extra_obs is not None:
                for key, val in extra_obs[i].items():
                    val = np.asarray(val)
                    if key in ("eef_pos", "eef_quat") or val.shape[:1] != (d.n_samples,):
                        raise ValueError(
                            f"extra_obs[{i}][{key!r}]: expected a new key with "
                            f"{d.n_samples} rows, got shape {val.shape}"
                        )
                    og.create_dataset(key, data=val)
            if d.twist is not None:
                dg.create_dataset("actions", data=d.twist)
    return path


def load_demos_hdf5(path, *, with_extra_obs: bool = False):
    """Read demonstrations written by :func:`save_demos_hdf5`.

    The file is not trusted: only data stored inside it is read (links, external storage and
    virtual datasets are refused), declared sizes are checked before anything is read, and
    attributes are parsed by type (see :mod:`se3ds_gym._hdf5_guard`).

    Returns
    -------
    demos : list of Demonstration
    extra_obs : list of dict, only with ``with_extra_obs=True``
        Per demo, the observation arrays other than ``eef_pos`` / ``eef_quat``.

    Raises
    ------
    FileNotFoundError
        Missing file.
    DataFormatError
        Not an HDF5 file, a foreign layout, an unsupported ``format_version`` or quaternion
        order, a link or data stored outside the file, a size the file does not back, or arrays
        of the wrong shape (the message names the file and the object).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"demo dataset not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DataFormatError(f"{path}: not a readable HDF5 file ({exc})") from None
    try:
        with f:
            demos, extras = _read_demos(path, f, with_extra_obs)
    except DataFormatError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
        # HDF5 reports a corrupt structure (bad object headers, B-trees, heaps) this way.
        raise DataFormatError(
            f"{path}: corrupt HDF5 content ({type(exc).__name__}: {exc})"
        ) from None
    return (demos, extras) if with_extra_obs else demos


def _read_demos(path: Path, f, with_extra_obs: bool):
    g = child(path, f, "data", h5py.Group, required=False)
    if g is None:
        raise DataFormatError(f"{path}: no /data group (not a robomimic-layout dataset)")
    fmt = attr_str(path, g, "format")
    if fmt != HDF5_FORMAT:
        raise DataFormatError(f"{path}: /data format is {fmt!r}, expected {HDF5_FORMAT!r}")
    version = attr_int(path, g, "format_version", -1)
    if version != HDF5_FORMAT_VERSION:
        raise DataFormatError(
            f"{path}: format_version {version} is not supported (this reader knows "
            f"{HDF5_FORMAT_VERSION})"
        )
    order = attr_str(path, g, "quat_order")
    if order not in ("wxyz", "xyzw"):
        raise DataFormatError(f"{path}: quat_order must be 'wxyz' or 'xyzw', got {order!r}")
    pos_unit = attr_str(path, g, "pos_unit")
    frame = attr_str(path, g, "frame")
    keys = sorted(
        (k for k in member_names(path, g) if _DEMO_RE.match(k)),
        key=lambda k: int(_DEMO_RE.match(k).group(1)),
    )
    if not keys:
        raise DataFormatError(f"{path}: /data holds no demo_<i> groups")
    demos, extras = [], []
    for k in keys:
        dg = child(path, g, k, h5py.Group)
        og = child(path, dg, "obs", h5py.Group)
        t = read_dataset(path, child(path, dg, "t", h5py.Dataset), (None,))
        n = t.shape[0]
        pos = read_dataset(path, child(path, og, "eef_pos", h5py.Dataset), (n, 3))
        quat = read_dataset(path, child(path, og, "eef_quat", h5py.Dataset), (n, 4))
        actions = child(path, dg, "actions", h5py.Dataset, required=False)
        twist = None if actions is None else read_dataset(path, actions, (n, 6))
        num_samples = attr_int(path, dg, "num_samples")
        if num_samples is not None and num_samples != n:
            raise DataFormatError(
                f"{path}: /data/{k} attribute num_samples is {num_samples} but t has {n} samples"
            )
        if order == "xyzw":
            quat = quat_wxyz_from_xyzw(quat)
        try:
            demos.append(
                Demonstration(
                    t=t,
                    pos=pos,
                    quat=quat,
                    pos_unit=pos_unit,
                    frame=frame,
                    twist=twist,
                    name=attr_str(path, dg, "name", "") or f"{path.stem}/{k}",
                    success=attr_bool(path, dg, "success"),
                )
            )
        except DataFormatError as exc:
            raise DataFormatError(f"{path}: /data/{k}: {exc}") from None
        if with_extra_obs:
            extra = {}
            for name in member_names(path, og):
                if name in ("eef_pos", "eef_quat"):
                    continue
                arr = read_dataset(path, child(path, og, name, h5py.Dataset))
                if arr.shape[:1] != (n,):
                    raise DataFormatError(
                        f"{path}: /data/{k}/obs/{name} must have {n} rows, got shape {arr.shape}"
                    )
                extra[name] = arr
            extras.append(extra)
    return demos, extras
