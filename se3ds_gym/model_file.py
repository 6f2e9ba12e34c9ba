"""A code-free, versioned file format for fitted models (policies and baselines).

A model file is a NumPy ``.npz`` archive (read with ``allow_pickle=False``, so loading never
executes code) holding:

- ``__header__``: UTF-8 JSON ``{"format": "se3ds-gym-model", "kind": <model class>,
  "version": <int>, "package_version": ..., "meta": {...}}`` stored as a uint8 array;
- one float or integer array per learned quantity, named by the model.

Loaders check the format, kind and version, and every array's presence, dtype kind and shape
(through the model's own ``expected`` table), and raise :class:`ModelFileError` naming what is
wrong.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from se3ds_gym.errors import ModelFileError

__all__ = [
    "MODEL_FORMAT",
    "ArraySpec",
    "check_model_arrays",
    "expected_shapes",
    "load_model_file",
    "save_model_file",
]

MODEL_FORMAT = "se3ds-gym-model"


def save_model_file(
    path, *, kind: str, version: int, arrays: Mapping[str, np.ndarray], meta: Mapping
) -> Path:
    """Write a model file (``.npz``; the suffix is added when missing).

    Parameters
    ----------
    path : str or Path
    kind : str
        Model class name, checked on load.
    version : int
        The model's file-format version, checked on load.
    arrays : mapping of str to ndarray
        Numeric arrays only (object arrays are refused).
    meta : mapping
        JSON-serialisable hyperparameters and scalars.
    """
    from se3ds_gym import __version__

    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    header = {
        "format": MODEL_FORMAT,
        "kind": kind,
        "version": int(version),
        "package_version": __version__,
        "meta": dict(meta),
    }
    out = {"__header__": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)}
    for name, arr in arrays.items():
        arr = np.asarray(arr)
        if arr.dtype.kind not in "fiub":
            raise TypeError(f"save_model_file: array {name!r} has non-numeric dtype {arr.dtype}")
        out[name] = arr
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **out)
    return path


def load_model_file(
    path, *, kind: str, versions: tuple[int, ...]
) -> tuple[dict[str, np.ndarray], dict, int]:
    """Read a model file written by :func:`save_model_file`.

    Returns
    -------
    arrays : dict of str to ndarray
    meta : dict
    version : int

    Raises
    ------
    FileNotFoundError
        Missing file.
    ModelFileError
        Not an npz archive, no or corrupt header, another format or model kind, or a version
        not in ``versions``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise ModelFileError(f"{path}: not a readable model file ({exc})") from None
    if "__header__" not in data:
        raise ModelFileError(f"{path}: no __header__ (not a {MODEL_FORMAT} file)")
    try:
        header = json.loads(data.pop("__header__").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{path}: corrupt header ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"{path}: not a {MODEL_FORMAT} file")
    if header.get("kind") != kind:
        raise ModelFileError(f"{path}: holds a {header.get('kind')!r} model, expected {kind!r}")
    version = header.get("version")
    if version not in versions:
        raise ModelFileError(
            f"{path}: {kind} file version {version!r} is not supported "
            f"(supported: {list(versions)})"
        )
    meta = header.get("meta")
    if not isinstance(meta, dict):
        raise ModelFileError(f"{path}: header meta must be a JSON object")
    return data, meta, int(version)


def check_model_arrays(path, arrays: Mapping[str, np.ndarray], expected: Mapping) -> None:
    """Check that ``arrays`` holds each name of ``expected`` with the given shape.

    ``expected`` maps names to shapes (tuples; ``None`` entries match any size). Raises
    :class:`ModelFileError` naming the first mismatch.
    """
    for name, shape in expected.items():
        if name not in arrays:
            raise ModelFileError(f"{path}: missing array {name!r}")
        a = arrays[name]
        ok = a.ndim == len(shape) and all(
            s is None or s == t for s, t in zip(shape, a.shape, strict=True)
        )
        if not ok or a.dtype.kind not in "fiub":
            raise ModelFileError(
                f"{path}: array {name!r} has shape {a.shape} and dtype {a.dtype}, expected "
                f"shape {tuple('*' if s is None else s for s in shape)}"
            )
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ModelFileError(f"{path}: array {name!r} contains non-finite values")


@dataclass(frozen=True)
class ArraySpec:
    """One array of a model's file layout: the row of a model's declarative state table.

    Attributes
    ----------
    name : str
        Array name in the file.
    shape : tuple of (int or str or None)
        An int is a fixed size, a str names a model dimension (e.g. ``"k"``, resolved by
        :func:`expected_shapes`), None matches any size.
    """

    name: str
    shape: tuple[int | str | None, ...]


def expected_shapes(specs: Iterable[ArraySpec], dims: Mapping[str, int]) -> dict[str, tuple]:
    """The ``expected`` table of :func:`check_model_arrays` for ``specs``, with each named
    dimension replaced by ``dims[name]``."""
    return {s.name: tuple(dims[e] if isinstance(e, str) else e for e in s.shape) for s in specs}
