"""A code-free, versioned file format for fitted models (policies and baselines).

A model file is a NumPy ``.npz`` archive (read with ``allow_pickle=False``, so loading never
executes code) holding:

- ``__header__``: UTF-8 JSON ``{"format": "se3ds-gym-model", "kind": <model class>,
  "version": <int>, "package_version": ..., "meta": {...}}`` stored as a uint8 array;
- one float or integer array per learned quantity, named by the model.

Loaders check the format, kind and version here, then every member and header value against
the kind's declared schema (:mod:`se3ds_gym.model_schema`), and raise :class:`ModelFileError`
naming what is wrong.

A model file is not trusted. Before any array is read, the archive's member headers and each
member's ``.npy`` header are checked: members are stored uncompressed (as :func:`save_model_file`
writes them), so nothing expands beyond the file's own size; every member declares a numeric
dtype and exactly the bytes it stores; no member exceeds :data:`MAX_MEMBER_BYTES`; and, when the
loader names the members its kind defines, no other member is accepted.
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from collections.abc import Collection, Mapping
from pathlib import Path

import numpy as np

from se3ds_gym.errors import ModelFileError

__all__ = [
    "MAX_MEMBER_BYTES",
    "MODEL_FORMAT",
    "load_model_file",
    "model_file_path",
    "save_model_file",
]

MODEL_FORMAT = "se3ds-gym-model"
#: Largest array a model file may hold, bytes (256 MiB).
MAX_MEMBER_BYTES = 1 << 28
#: Largest JSON header, bytes.
MAX_HEADER_BYTES = 1 << 20
#: Most members (arrays) a model file may hold.
MAX_MEMBERS = 1024
_HEADER = "__header__"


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


def model_file_path(path) -> Path:
    """The file :func:`load_model_file` reads for ``path``: ``path`` itself, or ``path`` with
    ``.npz`` appended (the name :func:`save_model_file` wrote) when only that exists.

    Raises
    ------
    FileNotFoundError
        Neither exists.
    """
    path = Path(path)
    if path.is_file():
        return path
    if path.suffix != ".npz":
        alt = path.with_name(path.name + ".npz")
        if alt.is_file():
            return alt
    if path.exists():
        raise ModelFileError(f"{path}: not a file")
    raise FileNotFoundError(f"model file not found: {path}")


def _allowed(members, name: str) -> bool:
    if members is None or name == _HEADER:
        return True
    if isinstance(members, re.Pattern):
        return members.fullmatch(name) is not None
    return name in members


def _checked_members(path: Path, zf: zipfile.ZipFile) -> list[tuple[str, zipfile.ZipInfo]]:
    """Check every member's zip and ``.npy`` headers; nothing is read beyond the headers."""
    infos = zf.infolist()
    if len(infos) > MAX_MEMBERS:
        raise ModelFileError(f"{path}: {len(infos)} members (at most {MAX_MEMBERS} allowed)")
    out, seen = [], set()
    for info in infos:
        name = info.filename
        if not name.endswith(".npy"):
            raise ModelFileError(f"{path}: member {name!r} is not a .npy array")
        key = name[: -len(".npy")]
        if key in seen:
            raise ModelFileError(f"{path}: member {name!r} appears twice")
        seen.add(key)
        if info.compress_type != zipfile.ZIP_STORED or info.flag_bits & 0x1:
            raise ModelFileError(
                f"{path}: member {key!r} is compressed or encrypted (model files store their "
                "arrays uncompressed)"
            )
        limit = MAX_HEADER_BYTES if key == _HEADER else MAX_MEMBER_BYTES
        with zf.open(info) as fp:
            try:
                major, _ = np.lib.format.read_magic(fp)
                if major not in (1, 2):
                    raise ValueError(f".npy format version {major} is not supported")
                if major == 1:
                    shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
                else:
                    shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
            except (ValueError, EOFError, SyntaxError) as exc:
                raise ModelFileError(
                    f"{path}: member {key!r} has a corrupt .npy header ({exc})"
                ) from None
            offset = fp.tell()
        if dtype.hasobject or dtype.kind not in "fiub" or dtype.fields is not None:
            raise ModelFileError(f"{path}: member {key!r} has non-numeric dtype {dtype}")
        if any(d < 0 for d in shape):
            raise ModelFileError(f"{path}: member {key!r} declares a negative shape {shape}")
        declared = math.prod(shape) * dtype.itemsize
        if declared > limit:
            raise ModelFileError(
                f"{path}: member {key!r} declares shape {shape} ({declared} bytes), more than "
                f"the {limit} bytes allowed"
            )
        if offset + declared != info.file_size:
            raise ModelFileError(
                f"{path}: member {key!r} declares shape {shape} ({declared} bytes) but stores "
                f"{info.file_size - offset} bytes"
            )
        out.append((key, info))
    return out


def _parse_header(
    path: Path, raw: np.ndarray, kind: str, versions, retired: Mapping[int, str]
) -> tuple[dict, int]:
    """The header's meta and version, after checking its format, kind and version."""
    try:
        if raw.ndim != 1 or raw.dtype != np.uint8:
            raise ValueError(f"expected a 1-D uint8 array, got {raw.dtype} {raw.shape}")
        header = json.loads(raw.tobytes().decode())
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ModelFileError(f"{path}: corrupt header ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"{path}: not a {MODEL_FORMAT} file")
    if header.get("kind") != kind:
        raise ModelFileError(f"{path}: holds a {header.get('kind')!r} model, expected {kind!r}")
    version = header.get("version")
    if type(version) is int and version in retired:
        raise ModelFileError(f"{path}: {retired[version]}")
    if isinstance(version, bool) or version not in versions:
        raise ModelFileError(
            f"{path}: {kind} file version {version!r} is not supported "
            f"(supported: {list(versions)})"
        )
    meta = header.get("meta")
    if not isinstance(meta, dict):
        raise ModelFileError(f"{path}: header meta must be a JSON object")
    return meta, int(version)


def load_model_file(
    path,
    *,
    kind: str,
    versions: tuple[int, ...],
    members: Collection[str] | re.Pattern | None = None,
    retired: Mapping[int, str] | None = None,
) -> tuple[dict[str, np.ndarray], dict, int]:
    """Read a model file written by :func:`save_model_file`.

    Parameters
    ----------
    path : str or Path
        The file, or the name given to :func:`save_model_file` (``.npz`` is then appended).
    kind : str
    versions : tuple of int
        Supported versions of this kind's file format.
    members : collection of str or compiled regex, optional
        Names of the arrays this kind defines (a regex must match a whole name); any other
        member is refused before anything is read.
    retired : mapping of int to str, optional
        Versions no longer read, each with what to tell the user (e.g. to refit the model);
        refused before any member is read.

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
        Not an npz archive, no or corrupt header, another format or model kind, a version not in
        ``versions`` (a retired one with its message), a member that is compressed, too large,
        not numeric, not backed by the bytes it declares, or not one of ``members`` (the message
        names the file and member).
    """
    path = model_file_path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            checked = dict(_checked_members(path, zf))
            if _HEADER not in checked:
                raise ModelFileError(f"{path}: no __header__ (not a {MODEL_FORMAT} file)")
            with zf.open(checked.pop(_HEADER)) as fp:
                raw = np.lib.format.read_array(fp, allow_pickle=False)
            meta, version = _parse_header(path, raw, kind, versions, retired or {})
            unexpected = [key for key in checked if not _allowed(members, key)]
            if unexpected:
                raise ModelFileError(
                    f"{path}: unexpected member {unexpected[0]!r} for a {kind} model file"
                )
            data = {}
            for key, info in checked.items():
                with zf.open(info) as fp:
                    data[key] = np.lib.format.read_array(fp, allow_pickle=False)
    except ModelFileError:
        raise
    except (
        ValueError,
        OSError,
        zipfile.BadZipFile,
        EOFError,
        RuntimeError,
        NotImplementedError,
    ) as exc:
        raise ModelFileError(f"{path}: not a readable model file ({exc})") from None
    return data, meta, int(version)
