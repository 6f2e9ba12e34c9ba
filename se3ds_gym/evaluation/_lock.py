"""One se3ds-eval at a time in an output folder: an exclusive lock on ``<out>/.se3ds-eval.lock``.

The lock is an ``flock`` on that file, so the kernel releases it when the process that holds
it ends, however it ends (also ``SIGKILL``): a lock file left by a dead process is taken over,
never waited for. While it holds the lock, a run keeps its pid, host, start time and command in
the file, so that a second run can say who is using the folder. On release the file is
removed (while still locked; a run that opened the old file in between sees that it is no
longer the one at the path and opens again).

The lock is re-entrant within a process (a caller that holds a folder can run a comparison
into it, which takes it again). It is advisory: it keeps se3ds-eval runs apart, not other
programs.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import stat
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

from se3ds_gym.evaluation.errors import EvaluationError

__all__ = ["LOCK_NAME", "FolderInUseError", "hold_output_folder"]

#: The lock file's name in the output folder.
LOCK_NAME = ".se3ds-eval.lock"

#: Folders locked by this process: real path -> [fd, depth].
_held: dict[str, list[int]] = {}
_guard = threading.Lock()


class FolderInUseError(EvaluationError):
    """Another se3ds-eval run holds the output folder's lock."""


def _holder(fd: int) -> str:
    try:
        raw = os.pread(fd, 1 << 16, 0)
        info = json.loads(raw.decode())
        return (
            f"pid {info['pid']} on {info['host']} since {info['started_utc']}: "
            f"{info.get('command') or '(no command line)'}"
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return "holder unknown: it has not written its details yet"


def _open_locked(path: Path, folder: Path) -> int:
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
    import fcntl

    while True:
        try:
            fd = os.open(path, flags, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise EvaluationError(f"{path} is a symbolic link; remove it") from None
            raise EvaluationError(
                f"output folder {folder} cannot be written ({exc.strerror}: {path})"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise FolderInUseError(
                f"{folder} is in use by another se3ds-eval run ({holder}); wait for it to end "
                "or choose another --out"
            ) from None
        except OSError as exc:
            os.close(fd)
            raise EvaluationError(f"cannot lock {path} ({exc.strerror})") from None
        # The file may have been removed (released) between our open and our lock.
        try:
            now = os.stat(path, follow_symlinks=False)
        except FileNotFoundError:
            os.close(fd)
            continue
        mine = os.fstat(fd)
        if (now.st_dev, now.st_ino) == (mine.st_dev, mine.st_ino) and stat.S_ISREG(now.st_mode):
            return fd
        os.close(fd)


@contextmanager
def hold_output_folder(folder, *, command: str | None = None) -> Iterator[Path]:
    """Hold the lock of output folder ``folder`` (created if missing) during the block.

    Raises
    ------
    FolderInUseError
        Another process holds it (the message says which).
    EvaluationError
        The folder cannot be created or written (a read-only folder, a file in its place).
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise EvaluationError(f"output folder {folder} cannot be written ({exc})") from None
    if not folder.is_dir():
        raise EvaluationError(f"output folder {folder} is not a folder")
    key = os.path.realpath(folder)
    with _guard:
        entry = _held.get(key)
        if entry is not None:
            entry[1] += 1
    if entry is None:
        path = folder / LOCK_NAME
        fd = _open_locked(path, folder)
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
            "command": command if command is not None else " ".join(sys.argv),
        }
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(info).encode(), 0)
        except OSError as exc:
            _release(path, fd)
            raise EvaluationError(
                f"output folder {folder} cannot be written ({exc.strerror}: {path})"
            ) from None
        with _guard:
            _held[key] = [fd, 1]
    try:
        yield folder
    finally:
        with _guard:
            entry = _held[key]
            entry[1] -= 1
            last = entry[1] == 0
            if last:
                del _held[key]
        if last:
            _release(folder / LOCK_NAME, entry[0])


def _release(path: Path, fd: int) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass  # a read-only folder: the kernel's lock still ends with the fd
    os.close(fd)
