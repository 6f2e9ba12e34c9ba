"""The output folder's record of a comparison: its plan, its demos, every finished unit, and
every file se3ds-eval wrote there.

Layout (JSON and ``.npz`` read with ``allow_pickle=False``: nothing in it runs code when it
is loaded)::

    <out>/units/manifest.json  format, version, package version, the run's configuration (with
                               its SHA-256) and command, the unit keys in result order, the
                               demos' metadata and SHA-256, the wall time of every run, and
                               the SHA-256 of every file se3ds-eval wrote in <out>
    <out>/units/demos.npz      the demos every policy was fitted on: task<k>/demo<i>/{t,pos,quat}
    <out>/units/<unit id>.npz  a finished unit's arrays: metrics (episodes x EPISODE_METRICS),
                               e<j>/{t,pos,quat,gamma}, and film (frames x height x width x
                               3, uint8) when the unit has a filmstrip
    <out>/units/<unit id>.json its run (configuration and demos SHA-256, threads, package
                               version), its fit, the episodes' other fields and its
                               filmstrip's (episode, frame steps, or why it has none)
    <out>/units/<unit id>.error.json   a unit that raised: the error and its traceback
    <out>/results.csv, ...     the report (:func:`~se3ds_gym.evaluation.write_report`)
    <out>/.se3ds-eval.lock     held while a run uses the folder (:mod:`._lock`)

Every file is written to a temporary name in its folder and renamed into place, and its
SHA-256 is recorded in the manifest before the rename: a file is the tool's when its content
has a recorded hash. So a unit is stored once both its files are in place with their recorded
content, and nothing else in the folder is ever deleted or replaced: ``overwrite`` deletes the
recorded files of the earlier run only, a new run refuses a folder that holds anything, and no
symbolic link in the folder is followed.

A stored unit is used only after it is verified (:mod:`._store_checks`): its files' content
hashes, its JSON schema and its arrays' declared sizes before they are read (as for model
files), the run it belongs to, and the episodes it must hold.
"""

from __future__ import annotations

import json
import stat
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation._files import (
    StoredFileError,
    npz_bytes,
    read_checked_npz,
    read_regular_file,
    sha256,
)
from se3ds_gym.evaluation._folder import (
    REPORT_FILES,
    OwnedFiles,
    entries,
    kind,
    listing,
    lstat,
    real_dir,
    write_raw,
)
from se3ds_gym.evaluation._lock import LOCK_NAME
from se3ds_gym.evaluation._store_checks import (
    DemoShape,
    canonical_json,
    check_manifest,
    check_unit,
    demo_member_allowed,
    demos_digest,
    demos_from_arrays,
    parse_json,
    unit_member_allowed,
)
from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.evaluation.results import EPISODE_METRICS, Comparison
from se3ds_gym.evaluation.units import UnitFailure, UnitKey, UnitResult

__all__ = [
    "REPORT_FILES",
    "STORE_FORMAT",
    "StoredFileError",
    "UnitStore",
    "assemble_comparison",
    "load_comparison",
    "run_manifest",
    "stored_command",
]

#: ``format`` and ``version`` of ``manifest.json``.
STORE_FORMAT = ("se3ds-eval-units", 4)
#: Largest JSON file the store reads (a unit's, the manifest), bytes.
MAX_JSON_BYTES = 64 << 20
#: Largest ``.npz`` file the store reads (a unit's arrays, the demos), bytes.
MAX_NPZ_BYTES = 1 << 30
#: Most arrays in a stored ``.npz``.
MAX_MEMBERS = 1 << 16


def _now_utc() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def _json_bytes(doc) -> bytes:
    return json.dumps(doc, indent=1, allow_nan=False).encode()


def _opt_int(x):
    return None if x is None else int(x)


def _opt_bool(x):
    return None if x is None else bool(x)


def _opt_floats(x):
    return None if x is None else [float(v) for v in x]


def _demos_arrays(demos: dict[str, list[Demonstration]]) -> dict[str, np.ndarray]:
    arrays = {}
    for k, task_demos in enumerate(demos.values()):
        for i, d in enumerate(task_demos):
            arrays[f"task{k}/demo{i}/t"] = d.t
            arrays[f"task{k}/demo{i}/pos"] = d.pos
            arrays[f"task{k}/demo{i}/quat"] = d.quat
            if d.twist is not None:
                arrays[f"task{k}/demo{i}/twist"] = d.twist
    return arrays


def _demos_meta(demos: dict[str, list[Demonstration]]) -> list[dict]:
    return [
        {
            "task": task,
            "demos": [
                {
                    "name": d.name,
                    "pos_unit": d.pos_unit,
                    "frame": d.frame,
                    "success": d.success,
                    "corrections": list(d.corrections),
                }
                for d in task_demos
            ],
        }
        for task, task_demos in demos.items()
    ]


class UnitStore:
    """The record of a comparison in an output folder (see the module docstring for its layout).

    Parameters
    ----------
    out_dir : str or Path
        The comparison's output folder; the store is ``out_dir / "units"``.
    """

    def __init__(self, out_dir) -> None:
        self.out = Path(out_dir)
        self.folder = self.out / "units"
        self.manifest_path = self.folder / "manifest.json"
        self.demos_path = self.folder / "demos.npz"
        self._manifest: dict | None = None
        self._shapes: dict[str, list[DemoShape]] | None = None

    # ------------------------------------------------------------------ the folder
    def _save_manifest(self) -> None:
        write_raw(self.manifest_path, _json_bytes(self._manifest), self.out)

    def _rel(self, path) -> str:
        return OwnedFiles(self.out, {}, lambda: None).rel(path)

    @property
    def _files(self) -> OwnedFiles:
        """The files the stored run wrote (its record is the manifest's)."""
        return OwnedFiles(self.out, self.load_manifest()["files"], self._save_manifest)

    def flush(self) -> None:
        """Save the record as it is in memory (each written file with its one hash)."""
        if self._manifest is not None:
            self._save_manifest()

    def output_writer(self) -> Callable[[Path, bytes], None]:
        """The writer of the report's files (see :func:`~se3ds_gym.evaluation.write_report`):
        records each, and refuses to replace a file se3ds-eval did not write."""
        return self._files.writer()

    @staticmethod
    def _unit_files(keys: Sequence[UnitKey]) -> list[str]:
        return [f"{k.id}{suffix}" for k in keys for suffix in (".json", ".npz", ".error.json")]

    def _has_manifest(self) -> bool:
        units = lstat(self.folder)
        return units is not None and stat.S_ISDIR(units.st_mode) and bool(lstat(self.manifest_path))

    def check_folder(self, *, resume: bool, overwrite: bool = False) -> None:
        """Check that a run may write into the folder (``resume``: continue the stored run, or
        rewrite its report); writes nothing.

        A new run needs an empty folder, or ``overwrite``: then it may replace the files of the
        earlier run, and no file se3ds-eval did not write may be where it writes (the report,
        ``units/demos.npz``; the units' files are the plan's: :meth:`check_plan`). A resumed
        run needs the stored run, and the report's files must be its own.

        Raises
        ------
        EvaluationError
            The message names what is in the way.
        """
        if resume:
            blockers = self._files.in_the_way([], report_only=True)
            if blockers:
                raise EvaluationError(
                    f"{self.out} holds files se3ds-eval did not write (or that changed since) "
                    f"where it writes the report: {listing(blockers)}; they are not replaced: "
                    "move them away, then run again"
                )
            return
        names = [n for n in entries(self.out) if n != LOCK_NAME]
        if not names:
            return
        manifest, why = None, ""
        if self._has_manifest():
            try:
                manifest = self.load_manifest()
            except EvaluationError as exc:
                why = str(exc)
        if not overwrite:
            if manifest is not None:
                stored = sum(self.is_stored(k) for k in self.keys())
                raise EvaluationError(
                    f"{self.out} already holds a run ({stored} of {len(manifest['units'])} "
                    f"units stored; {self.manifest_path}): continue it with --resume, replace "
                    "it with --overwrite (files se3ds-eval did not write are kept), or choose "
                    "another --out"
                )
            shown = []
            for n in names:
                st = lstat(self.out / n)
                shown.append(n if st is None or stat.S_ISREG(st.st_mode) else f"{n} ({kind(st)})")
            raise EvaluationError(
                f"{self.out} holds files se3ds-eval did not write: {listing(shown)}; choose an "
                "empty or new --out, or --overwrite to write beside them (they are kept)"
            )
        if why:
            raise EvaluationError(
                f"--overwrite: cannot tell which files in {self.out} se3ds-eval wrote, so none "
                f"is replaced ({why}); choose another --out, or empty this one yourself"
            )
        record = {} if manifest is None else manifest["files"]
        blockers = OwnedFiles(self.out, record, lambda: None).in_the_way(
            ["demos.npz"], report_only=False
        )
        if blockers:
            raise EvaluationError(
                f"--overwrite would replace files se3ds-eval did not write (or that changed "
                f"since) in {self.out}: {listing(blockers)}; they are kept: move them away or "
                "choose another --out"
            )

    def _clear_earlier_run(self) -> None:
        """Delete the files of the run in the folder (--overwrite), and only those."""
        record = self.load_manifest()["files"] if self._has_manifest() else {}
        OwnedFiles(self.out, record, lambda: None).clear()
        self._manifest = None

    # ------------------------------------------------------------------ the plan
    def check_plan(self, manifest: dict, *, resume: bool, overwrite: bool = False) -> None:
        """Check, after :meth:`check_folder`, what needs the plan; writes nothing.

        ``manifest`` is the plan's (:func:`run_manifest`). With ``overwrite``: no file
        se3ds-eval did not write is where the plan's units are stored. With ``resume``: the
        stored run is this one (same configuration, thread count included, units, demos and
        package version), and its demos pass verification.

        Raises
        ------
        EvaluationError
            The message says what is in the way, or what differs.
        """
        if overwrite:
            record = self.load_manifest()["files"] if self._has_manifest() else {}
            keys = [UnitKey.from_json(d) for d in manifest["units"]]
            blockers = OwnedFiles(self.out, record, lambda: None).unit_files_in_the_way(
                self._unit_files(keys)
            )
            if blockers:
                raise EvaluationError(
                    f"--overwrite would replace files se3ds-eval did not write (or that "
                    f"changed since) in {self.out}: {listing(blockers)}; they are kept: move "
                    "them away or choose another --out"
                )
        if not resume:
            return
        old = self.load_manifest()
        for field, what in (
            ("config", "configuration"),
            ("units", "units"),
            ("demos_sha256", "demonstrations"),
            ("package_version", "package version"),
        ):
            if old[field] != manifest[field]:
                diff = ""
                if field == "config":
                    keys_ = sorted(
                        k
                        for k in manifest["config"]
                        if old["config"].get(k) != manifest["config"].get(k)
                    )
                    diff = f" (differs in: {', '.join(keys_)})"
                elif field == "package_version":
                    diff = f" (se3ds-gym {old[field]}; this is {manifest[field]})"
                raise EvaluationError(
                    f"--resume: {self.folder} holds a run with other {what}{diff}; give the "
                    "same arguments as the stored run (with the same se3ds-gym), or a new "
                    "--out without --resume"
                )
        self.load_demos()

    def start(
        self,
        manifest: dict,
        *,
        demos: dict[str, list[Demonstration]],
        command: str | None,
        resume: bool,
        overwrite: bool = False,
    ) -> None:
        """Record a new run, or this run of the stored one (:meth:`finish_run` records its
        wall time); the folder and the plan are checked (:meth:`check_folder`,
        :meth:`check_plan` on this store, under the folder's lock).

        ``overwrite`` deletes the files of the earlier run first (only those).
        """
        run = {
            "command": command,
            "resume": resume,
            "started_utc": _now_utc(),
            "wall_s": None,
            "units_run": 0,
            "interrupted": False,
        }
        if resume:
            self._manifest["runs"].append(run)
            self._save_manifest()
            return
        if overwrite:
            self._clear_earlier_run()
        if not self.out.is_dir():  # --out itself may be a link the user made; nothing in it is
            raise EvaluationError(f"output folder {self.out} is not a folder")
        real_dir(self.folder, create=True)
        manifest = json.loads(json.dumps(manifest))
        self._manifest = manifest
        manifest["runs"].append(run)
        self._save_manifest()
        self._files.write({self.demos_path: npz_bytes(_demos_arrays(demos))})
        self._shapes = {
            task: [DemoShape(d.n_samples, d.pos_unit) for d in ds] for task, ds in demos.items()
        }

    def finish_run(self, *, wall_s: float, units_run: int, interrupted: bool = False) -> None:
        """Record the wall time of the run :meth:`start` recorded (s), and its units run."""
        self._manifest["runs"][-1].update(
            wall_s=float(wall_s), units_run=int(units_run), interrupted=bool(interrupted)
        )
        self._save_manifest()

    def load_manifest(self) -> dict:
        """The stored run's manifest, checked (raises :class:`EvaluationError` if absent,
        foreign or invalid)."""
        if self._manifest is not None:
            return self._manifest
        st = lstat(self.folder)
        if st is not None and not stat.S_ISDIR(st.st_mode):
            raise EvaluationError(
                f"no stored evaluation in {self.out} ({self.folder} is {kind(st)}, not a "
                "folder; a link is not followed)"
            )
        if st is None or lstat(self.manifest_path) is None:
            raise EvaluationError(
                f"no stored evaluation in {self.out} ({self.manifest_path} not found)"
            )
        data = read_regular_file(self.manifest_path, max_bytes=MAX_JSON_BYTES)
        doc = check_manifest(self.manifest_path, parse_json(self.manifest_path, data), STORE_FORMAT)
        self._manifest = doc
        return doc

    def keys(self) -> list[UnitKey]:
        """The stored run's units, in result order."""
        return [UnitKey.from_json(d) for d in self.load_manifest()["units"]]

    def runs(self) -> list[dict]:
        """The runs that wrote this store: command, start, wall time (s), units run."""
        return [dict(r) for r in self.load_manifest()["runs"]]

    def load_demos(self) -> dict[str, list[Demonstration]]:
        """The demos the stored run fitted on, by task (the arrays as they were), checked
        against the manifest's record and digest."""
        manifest = self.load_manifest()
        rel = self._rel(self.demos_path)
        data = read_regular_file(self.demos_path, max_bytes=MAX_NPZ_BYTES)
        if sha256(data) not in manifest["files"].get(rel, []):
            raise StoredFileError(
                f"{self.demos_path}: content differs from what was stored (SHA-256)"
            )
        meta = manifest["demos"]
        arrays = read_checked_npz(
            self.demos_path, data, max_members=MAX_MEMBERS, allowed=demo_member_allowed(meta)
        )
        if demos_digest(arrays, meta) != manifest["demos_sha256"]:
            raise StoredFileError(
                f"{self.demos_path}: does not hold the demos of the run (their SHA-256 is not "
                "the manifest's demos_sha256)"
            )
        demos = demos_from_arrays(self.demos_path, arrays, meta)
        self._shapes = {
            task: [DemoShape(d.n_samples, d.pos_unit) for d in ds] for task, ds in demos.items()
        }
        return demos

    # ------------------------------------------------------------------ units
    def _paths(self, key: UnitKey) -> tuple[Path, Path, Path]:
        base = self.folder / key.id
        return base.with_suffix(".json"), base.with_suffix(".npz"), Path(f"{base}.error.json")

    def is_stored(self, key: UnitKey) -> bool:
        """Whether ``key`` finished and was stored (its files recorded and in place; their
        content is checked by :meth:`load`)."""
        record = self.load_manifest()["files"]
        return all(self._rel(p) in record and lstat(p) is not None for p in self._paths(key)[:2])

    def _run_info(self) -> dict:
        m = self.load_manifest()
        return {
            "config_sha256": m["config_sha256"],
            "demos_sha256": m["demos_sha256"],
            "threads": m["config"]["threads"],
            "package_version": m["package_version"],
        }

    def save(self, result: UnitResult) -> None:
        """Store a finished unit (its hashes recorded, then its files written)."""
        js, npz, err = self._paths(result.key)
        arrays = {
            "metrics": np.array(
                [[getattr(e, m) for m in EPISODE_METRICS] for e in result.episodes],
                dtype=np.float64,
            ).reshape(len(result.episodes), len(EPISODE_METRICS))
        }
        for j, e in enumerate(result.episodes):
            arrays[f"e{j}/t"] = e.trajectory.t
            arrays[f"e{j}/pos"] = e.trajectory.pos
            arrays[f"e{j}/quat"] = e.trajectory.quat
            if e.gamma is not None:
                arrays[f"e{j}/gamma"] = e.gamma
        film = result.film
        if film is not None and film.frames is not None:
            arrays["film"] = film.frames
        fit = result.fit
        doc = {
            "unit": result.key.to_json(),
            "run": self._run_info(),
            "elapsed_s": float(result.elapsed_s),
            "cpu_s": float(result.cpu_s),
            "fit": {
                "policy": fit.policy,
                "task": fit.task,
                "n_demos": int(fit.n_demos),
                "n_samples": int(fit.n_samples),
                "fit_time_s": float(fit.fit_time_s),
                "n_params": int(fit.n_params),
                "sweep": bool(fit.sweep),
            },
            "episodes": [
                {
                    "policy": e.policy,
                    "task": e.task,
                    "mode": e.mode,
                    "scenario": e.scenario,
                    "seed": int(e.seed),
                    "demo": int(e.demo),
                    "pos_unit": e.pos_unit,
                    "n_ref_samples": int(e.n_ref_samples),
                    "diverged": bool(e.diverged),
                    "success": _opt_bool(e.success),
                    "perturb_step": _opt_int(e.perturb_step),
                    "n_clipped": int(e.n_clipped),
                    "start_attempt": int(e.start_attempt),
                    "desired_goal": _opt_floats(e.desired_goal),
                    "goal_pose": _opt_floats(e.goal_pose),
                }
                for e in result.episodes
            ],
            "film": None
            if film is None
            else {"episode": int(film.episode), "steps": list(film.steps), "error": film.error},
        }
        files = self._files
        files.write({npz: npz_bytes(arrays), js: _json_bytes(doc)})
        if files.delete(self._rel(err)):
            self._save_manifest()

    def save_failure(self, failure: UnitFailure) -> None:
        """Record a unit that raised (it counts as missing for ``--resume``)."""
        _, _, err = self._paths(failure.key)
        doc = {
            "unit": failure.key.to_json(),
            "error": failure.error,
            "traceback": failure.traceback,
        }
        self._files.write({err: _json_bytes(doc)})

    def _shape_table(self) -> dict[str, list[DemoShape]]:
        if self._shapes is None:
            self.load_demos()
        return self._shapes

    def load(self, key: UnitKey) -> UnitResult:
        """A stored unit, as it was produced, after every check.

        Raises
        ------
        StoredFileError
            The unit is not stored, or its files are not what was stored for it (the message
            names the file and the check that failed).
        """
        manifest = self.load_manifest()
        js, npz, _ = self._paths(key)
        files = {}
        for p in (js, npz):
            rel = self._rel(p)
            if rel not in manifest["files"]:
                raise StoredFileError(f"{p}: not stored")
            cap = MAX_JSON_BYTES if p is js else MAX_NPZ_BYTES
            files[p] = data = read_regular_file(p, max_bytes=cap)
            if sha256(data) not in manifest["files"][rel]:
                raise StoredFileError(f"{p}: content differs from what was stored (SHA-256)")
        checks = {
            "key": key,
            "run": self._run_info(),
            "config": manifest["config"],
            "shapes": self._shape_table(),
        }
        doc = parse_json(js, files[js])
        n_episodes, has_frames = check_unit(doc, None, path=js, **checks)
        arrays = read_checked_npz(
            npz,
            files[npz],
            max_members=MAX_MEMBERS,
            allowed=unit_member_allowed(n_episodes, film=has_frames),
        )
        return check_unit(doc, arrays, path=npz, **checks)

    def failures(self) -> list[UnitFailure]:
        """The recorded failures of units that are not stored, in result order."""
        files = self._files
        out = []
        for key in self.keys():
            _, _, err = self._paths(key)
            if self.is_stored(key) or not files.owned(self._rel(err)):
                continue
            try:
                doc = parse_json(err, read_regular_file(err, max_bytes=MAX_JSON_BYTES))
                error, tb = doc["error"], doc["traceback"]
                if doc["unit"] != key.to_json() or not (
                    isinstance(error, str) and isinstance(tb, str)
                ):
                    continue
            except (StoredFileError, KeyError, TypeError):
                continue
            out.append(UnitFailure(key, error, tb))
        return out


def run_manifest(
    *,
    config: dict,
    keys: Sequence[UnitKey],
    demos: dict[str, list[Demonstration]],
    command: str | None,
) -> dict:
    """The manifest of a run of these units (no run recorded yet; reads and writes nothing).

    ``config``: the run's configuration as stored (JSON types); ``demos``: by task.
    """
    from se3ds_gym import __version__

    config = json.loads(json.dumps(config))
    arrays, meta = _demos_arrays(demos), _demos_meta(demos)
    return {
        "format": STORE_FORMAT[0],
        "version": STORE_FORMAT[1],
        "package_version": __version__,
        "command": command,
        "config": config,
        "config_sha256": sha256(canonical_json(config)),
        "units": [k.to_json() for k in keys],
        "demos": meta,
        "demos_sha256": demos_digest(arrays, meta),
        "files": {},
        "runs": [],
    }


def assemble_comparison(
    results: Sequence[UnitResult],
    *,
    demos: dict,
    config: dict,
    failures: Sequence[UnitFailure],
    runs: Sequence[dict] = (),
) -> Comparison:
    """A :class:`Comparison` of unit results (given in result order).

    ``runs``: the runs that produced them (their wall times), as the store records them.
    """
    return Comparison(
        episodes=[e for r in results for e in r.episodes],
        films=[(r.film, r.episodes[r.film.episode]) for r in results if r.film is not None],
        fits=[r.fit for r in results],
        demos=demos,
        config=config,
        failures=[
            {"unit": str(f.key), "error": f.error, "traceback": f.traceback} for f in failures
        ],
        runs=[dict(r) for r in runs],
        unit_time_s=float(sum(r.elapsed_s for r in results)),
        unit_cpu_s=float(sum(r.cpu_s for r in results)),
    )


def stored_units(store: UnitStore) -> tuple[list[UnitResult], list[UnitFailure]]:
    """The store's units that pass every check, and a failure for each of the others (not
    run, raised, or stored but not usable), in result order."""
    failed = {f.key: f for f in store.failures()}
    results, failures = [], []
    for key in store.keys():
        if store.is_stored(key):
            try:
                results.append(store.load(key))
            except StoredFileError as exc:
                failures.append(UnitFailure(key, f"stored unit not used: {exc}", ""))
        else:
            failures.append(
                failed.get(key) or UnitFailure(key, "not run (interrupted; use --resume)", "")
            )
    return results, failures


def load_comparison(out_dir) -> Comparison:
    """The comparison stored in an output folder's ``units/`` (no fit, no rollout).

    Units that are not stored (they raised, or the run was interrupted before them) or whose
    stored files fail a check are listed in ``Comparison.failures``; the message of the latter
    starts with "stored unit not used" and names the check.

    Raises
    ------
    EvaluationError
        No stored run in ``out_dir``, or a manifest or demos file that fails a check.
    """
    store = UnitStore(out_dir)
    manifest = store.load_manifest()
    demos = store.load_demos()
    results, failures = stored_units(store)
    return assemble_comparison(
        results,
        demos=demos,
        config=manifest["config"],
        failures=failures,
        runs=manifest["runs"],
    )


def stored_command(out_dir) -> str | None:
    """The command line of the run stored in ``out_dir`` (its first run's)."""
    return UnitStore(out_dir).load_manifest().get("command")
