"""What se3ds-eval owns in an output folder, and how it writes, replaces and deletes there.

The record (the manifest's ``files``: a path relative to the folder, with ``/``, to the
SHA-256 of the content se3ds-eval wrote there) says which files are the tool's: a file is its
own when it is a regular file, reached through real folders only, whose content has a
recorded hash. :class:`OwnedFiles` writes a file only after recording its hash (the record on
disk lists the old and the new hash until the next save, so a crash in between leaves
either content and both are the tool's), replaces only the tool's files, deletes only the
tool's files, and follows no symbolic link inside the folder. :meth:`OwnedFiles.in_the_way`
lists the files se3ds-eval did not write where it would write.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable, Sequence
from pathlib import Path

from se3ds_gym.evaluation._files import atomic_write, is_temp_name, regular_file_sha256, sha256
from se3ds_gym.evaluation.errors import EvaluationError

__all__ = ["FIGURES", "REPORT_FILES", "UNITS", "OwnedFiles", "entries", "kind", "listing", "lstat"]

#: The report's files in the output folder (its figures are in ``figures/``).
REPORT_FILES = ("results.csv", "results.json", "report.md", "trajectories.npz")
FIGURES = "figures"
UNITS = "units"


def kind(st: os.stat_result) -> str:
    """What an entry is, for messages."""
    if stat.S_ISLNK(st.st_mode):
        return "a symbolic link"
    if stat.S_ISDIR(st.st_mode):
        return "a folder"
    if stat.S_ISREG(st.st_mode):
        return "a file"
    return "not a regular file"


def lstat(path: Path) -> os.stat_result | None:
    """``os.lstat(path)``, or None when there is nothing there."""
    try:
        return os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None


def listing(names: Sequence[str], limit: int = 6) -> str:
    """The first ``limit`` names, and how many more."""
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def entries(folder: Path) -> list[str]:
    """The names in ``folder`` (none if it is not a folder)."""
    try:
        return sorted(os.listdir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return []


def real_dir(path: Path, *, create: bool) -> None:
    """Check that ``path`` is a folder and not a link to one (``create``: make it if missing)."""
    st = lstat(path)
    if st is None and create:
        try:
            path.mkdir()
        except OSError as exc:
            raise EvaluationError(f"cannot create {path}: {exc.strerror or exc}") from None
        st = lstat(path)
    if st is None or not stat.S_ISDIR(st.st_mode):
        what = "missing" if st is None else kind(st)
        raise EvaluationError(f"{path} is {what}, not a folder (a link is not followed)")


def write_raw(path: Path, data: bytes, out: Path) -> None:
    """:func:`atomic_write`, with an :class:`EvaluationError` that says what was kept."""
    try:
        atomic_write(path, data)
    except OSError as exc:
        raise EvaluationError(
            f"cannot write {path}: {exc.strerror or exc}; the units stored so far are kept "
            f"(continue with --resume, or --report-only {out} once it can be written)"
        ) from None


class OwnedFiles:
    """The files se3ds-eval wrote in output folder ``out``.

    Parameters
    ----------
    out : Path
        The output folder.
    record : dict of str to list of str
        The record (updated in place).
    save : callable
        Persists the record (saves the manifest that holds it).
    """

    def __init__(self, out: Path, record: dict, save: Callable[[], None]) -> None:
        self.out = Path(out)
        self.record = record
        self.save = save

    def rel(self, path) -> str:
        """``path`` relative to the output folder (links not resolved), with ``/``."""
        rel = Path(os.path.relpath(os.path.abspath(path), os.path.abspath(self.out)))
        if rel.parts[:1] == ("..",) or rel.is_absolute():
            raise EvaluationError(f"{path} is not inside the output folder {self.out}")
        return rel.as_posix()

    def inside(self, rel: str) -> bool:
        """Whether every folder on the way from the output folder to ``rel`` is a real folder
        (so that nothing reached through ``rel`` is outside it)."""
        folder = self.out
        for part in rel.split("/")[:-1]:
            folder = folder / part
            st = lstat(folder)
            if st is None or not stat.S_ISDIR(st.st_mode):
                return False
        return True

    def owned(self, rel: str) -> bool:
        """Whether the file at ``rel`` is a regular file inside the output folder whose content
        has a recorded hash."""
        return (
            rel in self.record
            and self.inside(rel)
            and regular_file_sha256(self.out / rel) in self.record[rel]
        )

    def write(self, files: dict[Path, bytes]) -> None:
        """Write whole files, their hashes recorded (and saved) before they are renamed into
        place; in memory each keeps only its new hash (saved with the next save)."""
        digests = {}
        for path, data in files.items():
            rel = self.rel(path)
            digests[rel] = sha256(data)
            old = [h for h in self.record.get(rel, []) if h != digests[rel]]
            self.record[rel] = [*old, digests[rel]]
        self.save()
        for path, data in files.items():
            write_raw(path, data, self.out)
        for rel, digest in digests.items():
            self.record[rel] = [digest]

    def delete(self, rel: str) -> bool:
        """Delete the file at ``rel`` if it is the tool's, and forget it; True if it was
        recorded."""
        if self.owned(rel):
            (self.out / rel).unlink()
        return self.record.pop(rel, None) is not None

    def writer(self) -> Callable[[Path, bytes], None]:
        """A writer of whole files (the report's) that records each, and refuses to replace a
        file se3ds-eval did not write."""

        def write(path: Path, data: bytes) -> None:
            rel = self.rel(path)
            folder = self.out
            for part in rel.split("/")[:-1]:
                folder = folder / part
                real_dir(folder, create=True)
            if lstat(self.out / rel) is not None and not self.owned(rel):
                raise EvaluationError(
                    f"{self.out / rel}: not written by se3ds-eval (or changed since): it is not "
                    "replaced; move it away, then run again"
                )
            self.write({self.out / rel: data})

        return write

    def in_the_way(self, unit_files: Sequence[str], *, report_only: bool) -> list[str]:
        """Entries se3ds-eval did not write where it writes: the report's files, any PNG in
        ``figures/`` (the figures' names depend on the run), ``units`` and ``figures`` if
        they are not real folders, and (unless ``report_only``) ``unit_files`` (names in
        ``units/``)."""
        blockers = []
        units_ok = True
        for name in (*REPORT_FILES, FIGURES, UNITS):
            st = lstat(self.out / name)
            if st is None:
                continue
            if name in (FIGURES, UNITS):
                if not stat.S_ISDIR(st.st_mode):
                    blockers.append(f"{name} ({kind(st)})")
                    units_ok = units_ok and name != UNITS
                elif name == FIGURES:
                    blockers += [
                        f"{FIGURES}/{n}"
                        for n in entries(self.out / FIGURES)
                        if n.endswith(".png") and not self.owned(f"{FIGURES}/{n}")
                    ]
            elif not self.owned(name):
                blockers.append(name)
        if report_only or not units_ok:
            return blockers
        return blockers + self.unit_files_in_the_way(unit_files)

    def unit_files_in_the_way(self, unit_files: Sequence[str]) -> list[str]:
        """The entries among ``unit_files`` (names in ``units/``) se3ds-eval did not write
        (none when ``units`` is not a real folder: :meth:`in_the_way` names it)."""
        st = lstat(self.out / UNITS)
        if st is None or not stat.S_ISDIR(st.st_mode):
            return []
        return [
            f"{UNITS}/{n}"
            for n in unit_files
            if lstat(self.out / UNITS / n) is not None and not self.owned(f"{UNITS}/{n}")
        ]

    def clear(self) -> None:
        """Delete every file of the record that is the tool's, and the temporary files that a
        killed run left (nothing else)."""
        for rel in list(self.record):
            self.delete(rel)
        for folder in (self.out, self.out / UNITS, self.out / FIGURES):
            st = lstat(folder)
            if st is None or not stat.S_ISDIR(st.st_mode):
                continue
            for n in entries(folder):
                if is_temp_name(n) and stat.S_ISREG(os.lstat(folder / n).st_mode):
                    (folder / n).unlink()
        try:
            (self.out / FIGURES).rmdir()  # only if empty
        except OSError:
            pass
