"""Reading objects of an untrusted HDF5 file: only what the file itself stores, sizes checked first.

A demo file comes from anywhere, so its reader never lets HDF5 reach outside the file and never
allocates what the file only declares:

- every member is looked up as a link first, and only hard links are followed (a soft link can
  loop or point anywhere in the file, an external link opens another file);
- a dataset whose raw data lives in other files (external storage) or is assembled from other
  files (a virtual dataset) is refused;
- a dataset's declared size is checked before it is read: at most :data:`MAX_DATASET_BYTES`,
  and, uncompressed, no more than the bytes it has stored in the file (a compressed dataset may
  expand at most :data:`MAX_COMPRESSION_RATIO` times);
- attributes are read only when small (:data:`MAX_ATTRIBUTE_BYTES`) and scalar, and parsed by
  type: a string ``"False"`` is not truth-tested into ``True``.

Every refusal is a :class:`~se3ds_gym.errors.DataFormatError` naming the file and the object.
"""

from __future__ import annotations

import math
import numbers

import h5py
import numpy as np

from se3ds_gym.errors import DataFormatError

__all__ = [
    "MAX_ATTRIBUTE_BYTES",
    "MAX_COMPRESSION_RATIO",
    "MAX_DATASET_BYTES",
    "attr_bool",
    "attr_int",
    "attr_str",
    "child",
    "member_names",
    "read_dataset",
]

#: Largest dataset read from a demo file, bytes (256 MiB: about 8 million pose samples).
MAX_DATASET_BYTES = 1 << 28
#: Largest expansion of a compressed dataset (declared bytes over stored bytes).
MAX_COMPRESSION_RATIO = 1000
#: Largest attribute read from a demo file, bytes.
MAX_ATTRIBUTE_BYTES = 1 << 16

_TRUE = ("true", "1", "yes")
_FALSE = ("false", "0", "no")


def _where(group, name: str) -> str:
    base = group.name.rstrip("/")
    return f"{base}/{name}"


def member_names(path, group) -> list[str]:
    """Names of the members of ``group``, each checked to be a hard link (see :func:`child`)."""
    names = list(group.keys())
    for name in names:
        _check_hard_link(path, group, name)
    return names


def _check_hard_link(path, group, name: str) -> None:
    link = group.get(name, getlink=True)
    if link is None:
        return
    if not isinstance(link, h5py.HardLink):
        kind = type(link).__name__
        target = ""
        if isinstance(link, h5py.SoftLink):
            target = f" to {link.path!r}"
        elif isinstance(link, h5py.ExternalLink):
            target = f" to {link.filename!r}:{link.path!r}"
        raise DataFormatError(
            f"{path}: {_where(group, name)} is a {kind}{target}; links are refused (a demo file "
            "must store its data itself)"
        )


def child(path, group, name: str, kind: type, *, required: bool = True):
    """The member ``name`` of ``group`` when it is a hard link to an object of type ``kind``.

    Parameters
    ----------
    path : Path
        The file, for messages.
    group : h5py.Group
    name : str
        One path component (no ``/``).
    kind : {h5py.Group, h5py.Dataset}
    required : bool
        Raise when the member is missing; otherwise return None.

    Raises
    ------
    DataFormatError
        Missing (when required), a link of any kind but a hard link, or another object type.
    """
    _check_hard_link(path, group, name)
    obj = group.get(name)
    where = _where(group, name)
    if obj is None:
        if required:
            raise DataFormatError(f"{path}: missing {where}")
        return None
    if not isinstance(obj, kind):
        want = "group" if kind is h5py.Group else "dataset"
        got = type(obj).__name__.lower()
        raise DataFormatError(f"{path}: {where} must be a {want}, got a {got}")
    return obj


def read_dataset(path, dset, shape: tuple[int | None, ...] | None = None) -> np.ndarray:
    """Read a numeric dataset after checking where its data is stored and how large it is.

    Parameters
    ----------
    path : Path
    dset : h5py.Dataset
    shape : tuple of int or None, optional
        Expected shape (``None`` entries match any size), checked before reading.

    Raises
    ------
    DataFormatError
        External or virtual storage, a non-numeric dtype, a null dataspace, the wrong shape, or
        a declared size above :data:`MAX_DATASET_BYTES` or not backed by the bytes stored.
    """
    where = dset.name
    if dset.external:
        files = sorted({str(e[0]) for e in dset.external})
        raise DataFormatError(
            f"{path}: {where} keeps its data in external file(s) {files}; a demo file must "
            "store its data itself"
        )
    if dset.is_virtual:
        raise DataFormatError(
            f"{path}: {where} is a virtual dataset (data mapped from other files); a demo file "
            "must store its data itself"
        )
    dtype = dset.dtype
    if dtype.kind not in "fiub" or dtype.fields is not None or dtype.subdtype is not None:
        raise DataFormatError(f"{path}: {where} must hold numbers, got dtype {dtype}")
    if dset.shape is None:
        raise DataFormatError(f"{path}: {where} is empty (null dataspace)")
    got = tuple(int(s) for s in dset.shape)
    if shape is not None:
        ok = len(got) == len(shape) and all(
            s is None or s == g for s, g in zip(shape, got, strict=True)
        )
        if not ok:
            want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
            raise DataFormatError(f"{path}: {where}: expected shape {want}, got {got}")
    declared = math.prod(got) * dtype.itemsize
    if declared > MAX_DATASET_BYTES:
        raise DataFormatError(
            f"{path}: {where} declares shape {got} ({declared} bytes), more than the "
            f"{MAX_DATASET_BYTES} bytes a demo dataset may hold"
        )
    stored = int(dset.id.get_storage_size())
    n_filters = dset.id.get_create_plist().get_nfilters()
    allowed = stored * (MAX_COMPRESSION_RATIO if n_filters else 1)
    if declared > allowed:
        raise DataFormatError(
            f"{path}: {where} declares shape {got} ({declared} bytes) but stores {stored} bytes"
            + (" (compressed)" if n_filters else "")
        )
    return np.asarray(dset[()])


def _attr_raw(path, obj, key: str):
    if key not in obj.attrs:
        return None
    aid = obj.attrs.get_id(key)
    where = f"{obj.name} attribute {key!r}"
    if aid.get_storage_size() > MAX_ATTRIBUTE_BYTES:
        raise DataFormatError(
            f"{path}: {where} stores {aid.get_storage_size()} bytes (at most "
            f"{MAX_ATTRIBUTE_BYTES} allowed)"
        )
    if aid.shape not in ((), None):
        raise DataFormatError(f"{path}: {where} must be a scalar, got shape {aid.shape}")
    val = obj.attrs[key]
    if isinstance(val, np.ndarray) and val.ndim == 0:
        val = val[()]
    return val


def attr_str(path, obj, key: str, default: str | None = None) -> str | None:
    """A string attribute (UTF-8 bytes are decoded); ``default`` when absent."""
    val = _attr_raw(path, obj, key)
    if val is None:
        return default
    if isinstance(val, bytes | np.bytes_):
        try:
            val = bytes(val).decode("utf-8")
        except UnicodeDecodeError:
            raise DataFormatError(
                f"{path}: {obj.name} attribute {key!r} is not UTF-8 text"
            ) from None
    if not isinstance(val, str):
        raise DataFormatError(f"{path}: {obj.name} attribute {key!r} must be a string, got {val!r}")
    return val


def attr_int(path, obj, key: str, default: int | None = None) -> int | None:
    """An integer attribute (a float, bool or string is refused); ``default`` when absent."""
    val = _attr_raw(path, obj, key)
    if val is None:
        return default
    if isinstance(val, bool | np.bool_) or not isinstance(val, numbers.Integral):
        raise DataFormatError(
            f"{path}: {obj.name} attribute {key!r} must be an integer, got {val!r}"
        )
    return int(val)


def attr_bool(path, obj, key: str) -> bool | None:
    """A boolean attribute: a bool, the integers 0 / 1, or the strings true / false (any
    case); None when absent."""
    val = _attr_raw(path, obj, key)
    if val is None:
        return None
    if isinstance(val, bool | np.bool_):
        return bool(val)
    if isinstance(val, numbers.Integral) and int(val) in (0, 1):
        return bool(val)
    if isinstance(val, bytes | np.bytes_ | str):
        text = val.decode("utf-8", "replace") if isinstance(val, bytes | np.bytes_) else val
        if text.strip().lower() in _TRUE:
            return True
        if text.strip().lower() in _FALSE:
            return False
    raise DataFormatError(
        f"{path}: {obj.name} attribute {key!r} must be a boolean (true / false), got {val!r}"
    )
