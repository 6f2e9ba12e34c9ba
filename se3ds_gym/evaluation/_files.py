"""Files of an output folder: atomic writes, reads that follow no link, checked ``.npz`` archives.

- :func:`atomic_write` writes to a temporary name in the target's folder and renames it into
  place, so that a crash, a full disk or a read-only folder leaves the whole old file or the
  whole new one, never a truncated one. :func:`write_file` is the writer that the report and
  its figures use; :func:`writing_with` replaces it for a block (the unit store's, which
  records every file it writes).
- :func:`read_regular_file` reads a file whole, after checking that it is a regular file
  (not a symbolic link, so nothing is read from outside the folder) no larger than a cap.
- :func:`read_checked_npz` reads an ``.npz`` archive only after checking every member's zip
  and ``.npy`` headers, as model files are checked (:mod:`se3ds_gym.model_file`): members are
  stored uncompressed, so nothing expands beyond the file's own size; each declares a numeric
  dtype, at most :data:`~se3ds_gym.model_file.MAX_MEMBER_BYTES` and exactly the bytes it
  stores. Nothing is unpickled.
"""

from __future__ import annotations

import errno
import hashlib
import io
import math
import os
import re
import stat
import uuid
import zipfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

import numpy as np

from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.model_file import MAX_MEMBER_BYTES

__all__ = [
    "StoredFileError",
    "atomic_write",
    "is_temp_name",
    "npz_bytes",
    "read_checked_npz",
    "read_regular_file",
    "regular_file_sha256",
    "sha256",
    "write_file",
    "writing_with",
]

#: Temporary names of :func:`atomic_write`: ``.<name>.<pid>.<32 hex digits>.tmp``.
_TEMP = re.compile(r"\..+\.[0-9]+\.[0-9a-f]{32}\.tmp")


class StoredFileError(EvaluationError):
    """A stored file is missing, a link, too large, corrupt or not what was stored."""


def sha256(data: bytes) -> str:
    """The SHA-256 of ``data``, hex."""
    return hashlib.sha256(data).hexdigest()


def is_temp_name(name: str) -> bool:
    """Whether ``name`` is a temporary name of :func:`atomic_write` (left by a killed run)."""
    return _TEMP.fullmatch(name) is not None


def atomic_write(path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    ``os.replace`` is atomic within a file system and replaces a symbolic link at ``path``
    rather than the file it points to. ``open(..., "xb")`` (not ``mkstemp``) gives the file the
    umask's permissions, and fails rather than follow a link at the temporary name.

    Raises
    ------
    OSError
        The write failed (full disk, read-only folder); the temporary file is removed and the
        file at ``path``, if any, is unchanged.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "xb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise


_writer: ContextVar[Callable[[Path, bytes], None]] = ContextVar("writer", default=atomic_write)


def write_file(path, data: bytes) -> None:
    """Write a whole file with the writer in effect (:func:`atomic_write` by default)."""
    _writer.get()(Path(path), data)


@contextmanager
def writing_with(writer: Callable[[Path, bytes], None] | None) -> Iterator[None]:
    """Make ``writer`` the one :func:`write_file` uses in the block (None: no change)."""
    if writer is None:
        yield
        return
    token = _writer.set(writer)
    try:
        yield
    finally:
        _writer.reset(token)


def regular_file_sha256(path) -> str | None:
    """SHA-256 (hex) of ``path`` if it is a regular file (not read through a link), else None."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            return None
        h = hashlib.sha256()
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def read_regular_file(path, *, max_bytes: int) -> bytes:
    """The content of ``path``, a regular file of at most ``max_bytes`` (not read through a link).

    Raises
    ------
    StoredFileError
        Missing, a symbolic link, not a regular file, larger than ``max_bytes``, unreadable.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise StoredFileError(f"{path}: not found") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise StoredFileError(f"{path}: a symbolic link (not followed)") from None
        raise StoredFileError(f"{path}: cannot be read ({exc.strerror})") from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise StoredFileError(f"{path}: not a regular file")
        if st.st_size > max_bytes:
            raise StoredFileError(f"{path}: {st.st_size} bytes, more than the {max_bytes} allowed")
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise StoredFileError(f"{path}: more than the {max_bytes} bytes allowed")
    return data


def _member_header(path: Path, key: str, zf: zipfile.ZipFile, info: zipfile.ZipInfo):
    with zf.open(info) as fp:
        try:
            major, _ = np.lib.format.read_magic(fp)
            if major not in (1, 2):
                raise ValueError(f".npy format version {major} is not supported")
            read = (
                np.lib.format.read_array_header_1_0
                if major == 1
                else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = read(fp)
        except (ValueError, EOFError, SyntaxError) as exc:
            raise StoredFileError(
                f"{path}: member {key!r} has a corrupt .npy header ({exc})"
            ) from None
        return shape, fortran, dtype, fp.tell()


def read_checked_npz(
    path, data: bytes, *, max_members: int, allowed: Callable[[str], bool]
) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` archive (``data``: its bytes), read after checking its headers.

    Parameters
    ----------
    path : str or Path
        For the messages.
    data : bytes
        The archive (already read, e.g. with :func:`read_regular_file`, and hash-checked).
    max_members : int
        Most members accepted.
    allowed : callable
        ``allowed(name)`` says whether a member name (without ``.npy``) may be there.

    Raises
    ------
    StoredFileError
        Not a zip archive; too many members; a member that is not ``.npy``, appears twice, is
        not allowed, is compressed or encrypted, has a corrupt header, a non-numeric dtype, a
        declared size over :data:`~se3ds_gym.model_file.MAX_MEMBER_BYTES` or other than the
        bytes it stores.
    """
    path = Path(path)
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError, EOFError) as exc:
        raise StoredFileError(f"{path}: not an .npz archive ({exc})") from None
    with zf:
        infos = zf.infolist()
        if len(infos) > max_members:
            raise StoredFileError(f"{path}: {len(infos)} members (at most {max_members} allowed)")
        checked = []
        seen: set[str] = set()
        for info in infos:
            name = info.filename
            if not name.endswith(".npy"):
                raise StoredFileError(f"{path}: member {name!r} is not a .npy array")
            key = name[: -len(".npy")]
            if key in seen:
                raise StoredFileError(f"{path}: member {key!r} appears twice")
            seen.add(key)
            if not allowed(key):
                raise StoredFileError(f"{path}: unexpected member {key!r}")
            if info.compress_type != zipfile.ZIP_STORED or info.flag_bits & 0x1:
                raise StoredFileError(
                    f"{path}: member {key!r} is compressed or encrypted (stored arrays are "
                    "uncompressed, so that none expands beyond the file's size)"
                )
            try:
                shape, _, dtype, offset = _member_header(path, key, zf, info)
            except (zipfile.BadZipFile, OSError, EOFError) as exc:
                raise StoredFileError(f"{path}: member {key!r} cannot be read ({exc})") from None
            if dtype.hasobject or dtype.kind not in "fiub" or dtype.fields is not None:
                raise StoredFileError(f"{path}: member {key!r} has non-numeric dtype {dtype}")
            if any(d < 0 for d in shape):
                raise StoredFileError(f"{path}: member {key!r} declares a negative shape {shape}")
            declared = math.prod(shape) * dtype.itemsize
            if declared > MAX_MEMBER_BYTES:
                raise StoredFileError(
                    f"{path}: member {key!r} declares shape {shape} ({declared} bytes), more "
                    f"than the {MAX_MEMBER_BYTES} bytes allowed"
                )
            if offset + declared != info.file_size:
                raise StoredFileError(
                    f"{path}: member {key!r} declares shape {shape} ({declared} bytes) but "
                    f"stores {info.file_size - offset} bytes"
                )
            checked.append((key, info))
        out = {}
        for key, info in checked:
            try:
                with zf.open(info) as fp:
                    out[key] = np.lib.format.read_array(fp, allow_pickle=False)
            except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
                raise StoredFileError(f"{path}: member {key!r} cannot be read ({exc})") from None
    return out


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An uncompressed ``.npz`` archive of ``arrays`` (what :func:`read_checked_npz` reads)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()
