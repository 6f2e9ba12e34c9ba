"""The output folder's record of a comparison: its plan, its demos and every finished unit.

Layout of ``<out>/units/`` (JSON and ``.npz`` read with ``allow_pickle=False``: nothing in it
runs code when it is loaded)::

    manifest.json          format, version, the run's configuration and command, the unit
                           keys in result order, the demos' metadata and SHA-256
    demos.npz              the demos every policy was fitted on: task<k>/demo<i>/{t,pos,quat}
    <unit id>.npz          a finished unit's arrays: metrics (episodes x EPISODE_METRICS),
                           e<j>/{t,pos,quat,gamma}
    <unit id>.json         its fit and the episodes' other fields (written last: a unit is
                           stored when its JSON is)
    <unit id>.error.json   a unit that raised: the error and its traceback

Every file is written to a temporary name in the same folder and moved into place with
``os.replace``, so a crash leaves either the whole file or none.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import uuid
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation.errors import EvaluationError
from se3ds_gym.evaluation.results import (
    EPISODE_METRICS,
    Comparison,
    EpisodeResult,
    FitResult,
    Trajectory,
)
from se3ds_gym.evaluation.units import UnitFailure, UnitKey, UnitResult

__all__ = [
    "STORE_FORMAT",
    "UnitStore",
    "assemble_comparison",
    "load_comparison",
    "stored_command",
]

#: ``format`` and ``version`` of ``manifest.json``.
STORE_FORMAT = ("se3ds-eval-units", 2)

_EPISODE_FIELDS = (
    "policy",
    "task",
    "mode",
    "scenario",
    "seed",
    "demo",
    "pos_unit",
    "n_ref_samples",
    "diverged",
    "success",
    "perturb_step",
    "n_clipped",
    "start_attempt",
)


def _atomic_write(path: Path, data: bytes) -> None:
    # A temporary name in the same folder (os.replace is atomic within a file system); open()
    # rather than mkstemp so that the file gets the umask's permissions, not 0600.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "xb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _json_bytes(doc) -> bytes:
    return json.dumps(doc, indent=1, allow_nan=False).encode()


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _opt_int(x):
    return None if x is None else int(x)


def _opt_bool(x):
    return None if x is None else bool(x)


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
    """The ``units/`` folder of an output folder (see the module docstring for its layout).

    Parameters
    ----------
    out_dir : str or Path
        The comparison's output folder; the store is ``out_dir / "units"``.
    """

    def __init__(self, out_dir) -> None:
        self.folder = Path(out_dir) / "units"
        self.manifest_path = self.folder / "manifest.json"
        self.demos_path = self.folder / "demos.npz"

    # ------------------------------------------------------------------ the plan
    def start(
        self,
        *,
        config: dict,
        keys: Sequence[UnitKey],
        demos: dict[str, list[Demonstration]],
        command: str | None,
        resume: bool,
    ) -> None:
        """Record a new run, or check that a resumed one is the stored run.

        A new run removes the units of an earlier run in the folder. A resumed run must have
        the same configuration, units and demos as the stored one.

        Raises
        ------
        EvaluationError
            ``resume`` without a stored run, or with a different one (the message says what
            differs).
        """
        demos_bytes = _npz_bytes(_demos_arrays(demos))
        manifest = {
            "format": STORE_FORMAT[0],
            "version": STORE_FORMAT[1],
            "command": command,
            "config": json.loads(json.dumps(config)),
            "units": [k.to_json() for k in keys],
            "demos": _demos_meta(demos),
            "demos_sha256": hashlib.sha256(
                b"".join(a.tobytes() for a in _demos_arrays(demos).values())
            ).hexdigest(),
        }
        if resume:
            old = self.load_manifest()
            for field, what in (
                ("config", "configuration"),
                ("units", "units"),
                ("demos_sha256", "demonstrations"),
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
                    raise EvaluationError(
                        f"--resume: {self.folder} holds a run with other {what}{diff}; give the "
                        "same arguments as the stored run, or a new --out without --resume"
                    )
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        for p in self.folder.iterdir():
            if p.suffix in (".json", ".npz") and p.is_file():
                p.unlink()
        _atomic_write(self.demos_path, demos_bytes)
        _atomic_write(self.manifest_path, _json_bytes(manifest))

    def load_manifest(self) -> dict:
        """The stored run's manifest (raises :class:`EvaluationError` if absent or foreign)."""
        if not self.manifest_path.is_file():
            raise EvaluationError(
                f"no stored evaluation in {self.folder.parent} ({self.manifest_path} not found)"
            )
        try:
            doc = json.loads(self.manifest_path.read_text())
        except json.JSONDecodeError as exc:
            raise EvaluationError(f"{self.manifest_path}: not valid JSON ({exc})") from None
        got = (doc.get("format"), doc.get("version"))
        if got != STORE_FORMAT:
            raise EvaluationError(
                f"{self.manifest_path}: expected format {STORE_FORMAT}, got {got}"
            )
        return doc

    def keys(self) -> list[UnitKey]:
        """The stored run's units, in result order."""
        return [UnitKey.from_json(d) for d in self.load_manifest()["units"]]

    def load_demos(self) -> dict[str, list[Demonstration]]:
        """The demos the stored run fitted on, by task (the arrays as they were)."""
        meta = self.load_manifest()["demos"]
        out = {}
        with np.load(self.demos_path, allow_pickle=False) as z:
            for k, task in enumerate(meta):
                demos = []
                for i, m in enumerate(task["demos"]):
                    p = f"task{k}/demo{i}/"
                    demos.append(
                        Demonstration(
                            t=z[p + "t"],
                            pos=z[p + "pos"],
                            quat=z[p + "quat"],
                            twist=z[p + "twist"] if p + "twist" in z.files else None,
                            pos_unit=m["pos_unit"],
                            frame=m["frame"],
                            name=m["name"],
                            success=m["success"],
                            corrections=tuple(m["corrections"]),
                        )
                    )
                out[task["task"]] = demos
        return out

    # ------------------------------------------------------------------ units
    def _paths(self, key: UnitKey) -> tuple[Path, Path, Path]:
        base = self.folder / key.id
        return base.with_suffix(".json"), base.with_suffix(".npz"), Path(f"{base}.error.json")

    def is_stored(self, key: UnitKey) -> bool:
        """Whether ``key`` finished and was stored."""
        js, npz, _ = self._paths(key)
        return js.is_file() and npz.is_file()

    def save(self, result: UnitResult) -> None:
        """Store a finished unit (arrays first, then the JSON that marks it stored)."""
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
        _atomic_write(npz, _npz_bytes(arrays))
        fit = result.fit
        doc = {
            "unit": result.key.to_json(),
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
                }
                for e in result.episodes
            ],
        }
        _atomic_write(js, _json_bytes(doc))
        err.unlink(missing_ok=True)

    def save_failure(self, failure: UnitFailure) -> None:
        """Record a unit that raised (it counts as missing for ``--resume``)."""
        _, _, err = self._paths(failure.key)
        doc = {
            "unit": failure.key.to_json(),
            "error": failure.error,
            "traceback": failure.traceback,
        }
        _atomic_write(err, _json_bytes(doc))

    def load(self, key: UnitKey) -> UnitResult:
        """A stored unit, as it was produced."""
        js, npz, _ = self._paths(key)
        doc = json.loads(js.read_text())
        if UnitKey.from_json(doc["unit"]) != key:
            raise EvaluationError(f"{js}: holds unit {doc['unit']}, expected {key.to_json()}")
        episodes = []
        with np.load(npz, allow_pickle=False) as z:
            metrics = z["metrics"]
            for j, row in enumerate(doc["episodes"]):
                p = f"e{j}/"
                episodes.append(
                    EpisodeResult(
                        **{f: row[f] for f in _EPISODE_FIELDS},
                        **{m: float(v) for m, v in zip(EPISODE_METRICS, metrics[j], strict=True)},
                        trajectory=Trajectory(z[p + "t"], z[p + "pos"], z[p + "quat"]),
                        gamma=z[p + "gamma"] if p + "gamma" in z.files else None,
                    )
                )
        return UnitResult(
            key, FitResult(**doc["fit"]), episodes, float(doc["elapsed_s"]), float(doc["cpu_s"])
        )

    def failures(self) -> list[UnitFailure]:
        """The recorded failures of units that are not stored, in result order."""
        out = []
        for key in self.keys():
            _, _, err = self._paths(key)
            if err.is_file() and not self.is_stored(key):
                doc = json.loads(err.read_text())
                out.append(UnitFailure(key, doc["error"], doc["traceback"]))
        return out


def assemble_comparison(
    results: Sequence[UnitResult], *, demos: dict, config: dict, failures: Sequence[UnitFailure]
) -> Comparison:
    """A :class:`Comparison` of unit results (given in result order)."""
    return Comparison(
        episodes=[e for r in results for e in r.episodes],
        fits=[r.fit for r in results],
        demos=demos,
        config=config,
        failures=[
            {"unit": str(f.key), "error": f.error, "traceback": f.traceback} for f in failures
        ],
    )


def load_comparison(out_dir) -> Comparison:
    """The comparison stored in an output folder's ``units/`` (no fit, no rollout).

    Units that are not stored (they raised, or the run was interrupted before them) are listed
    in ``Comparison.failures``.

    Raises
    ------
    EvaluationError
        No stored run in ``out_dir``.
    """
    store = UnitStore(out_dir)
    manifest = store.load_manifest()
    keys = store.keys()
    failed = {f.key: f for f in store.failures()}
    results, failures = [], []
    for key in keys:
        if store.is_stored(key):
            results.append(store.load(key))
        else:
            failures.append(
                failed.get(key) or UnitFailure(key, "not run (interrupted; use --resume)", "")
            )
    return assemble_comparison(
        results, demos=store.load_demos(), config=manifest["config"], failures=failures
    )


def stored_command(out_dir) -> str | None:
    """The command line of the run stored in ``out_dir``."""
    return UnitStore(out_dir).load_manifest().get("command")
