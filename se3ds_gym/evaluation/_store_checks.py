"""What a stored run's files must hold before any of it is used (see :mod:`.unit_store`).

Every check raises :class:`~se3ds_gym.evaluation._files.StoredFileError` naming the file and
what is wrong. The manifest must describe a run this package can produce (its configuration's
SHA-256, the units of that configuration, once each, the demos of its sources); a unit must be
the unit of that run (its key, the run's configuration and demos, thread count and package
version), with exactly the episodes the unit produces (:func:`~.units.episode_plan`), every
field of the type and range it has when the unit is stored, arrays of the shapes its
episodes give, and the filmstrip the run's configuration asks of it (frames of the configured
size, or why there are none).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.errors import DataFormatError
from se3ds_gym.evaluation._files import StoredFileError, sha256
from se3ds_gym.evaluation._film import MAX_FRAMES, MAX_HEIGHT, MAX_WIDTH, Film
from se3ds_gym.evaluation.results import (
    EPISODE_METRICS,
    MODES,
    EpisodeResult,
    FitResult,
    Trajectory,
)
from se3ds_gym.evaluation.scenarios import NEW_GOAL_SCENARIO, SCENARIOS, UNMOVED_SCENARIO
from se3ds_gym.evaluation.units import (
    UnitKey,
    UnitResult,
    episode_plan,
    film_episode,
    plan_keys,
)

__all__ = [
    "EPISODE_FIELDS",
    "DemoShape",
    "canonical_json",
    "check_manifest",
    "check_unit",
    "demo_member_allowed",
    "demos_digest",
    "demos_from_arrays",
    "parse_json",
    "unit_member_allowed",
]

#: The scalar fields of an episode stored in a unit's JSON (the metrics are in its ``.npz``).
EPISODE_FIELDS = (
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
    "desired_goal",
    "goal_pose",
)
#: Most entries of a stored desired goal.
MAX_GOAL_SIZE = 64
_HEX64 = re.compile(r"[0-9a-f]{64}")
_DEMO_MEMBER = re.compile(r"task([0-9]+)/demo([0-9]+)/(t|pos|quat|twist)")
_EPISODE_MEMBER = re.compile(r"e([0-9]+)/(t|pos|quat|gamma)")


@dataclass(frozen=True)
class DemoShape:
    """What a unit's episodes are checked against: a demo's sample count and position unit."""

    n_samples: int
    pos_unit: str


class _Invalid(Exception):
    """A check failed (turned into StoredFileError with the file's name)."""


def _want(ok: bool, message: str) -> None:
    if not ok:
        raise _Invalid(message)


def _is_int(x) -> bool:
    return type(x) is int


def _is_number(x) -> bool:
    return type(x) in (int, float)


def _nonneg_int(x, what: str) -> int:
    _want(_is_int(x) and x >= 0, f"{what}: expected an integer >= 0, got {x!r}")
    return x


def _nonneg_number(x, what: str) -> float:
    _want(
        _is_number(x) and math.isfinite(x) and x >= 0,
        f"{what}: expected a finite number >= 0, got {x!r}",
    )
    return float(x)


def _keys(d, expected: Sequence[str], what: str, *, others: bool = False) -> dict:
    """``d`` must be a JSON object with the ``expected`` keys (and, unless ``others``, no
    other)."""
    _want(isinstance(d, dict), f"{what}: expected a JSON object, got {type(d).__name__}")
    missing = [k for k in expected if k not in d]
    extra = [] if others else [k for k in d if k not in expected]
    _want(not missing, f"{what}: missing {', '.join(missing)}")
    _want(not extra, f"{what}: unexpected {', '.join(map(str, extra))}")
    return d


def _str_list(x, what: str) -> list[str]:
    _want(isinstance(x, list) and all(isinstance(v, str) for v in x), f"{what}: expected strings")
    return x


def canonical_json(x) -> bytes:
    """The bytes that :func:`demos_digest` and configuration digests hash."""
    return json.dumps(x, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def parse_json(path, data: bytes):
    """JSON of a stored file (no NaN or infinity: the store never writes them)."""

    def no_constant(name):
        raise ValueError(f"{name} is not allowed")

    try:
        return json.loads(data.decode(), parse_constant=no_constant)
    except RecursionError:
        raise StoredFileError(f"{path}: not valid JSON (nested too deeply)") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise StoredFileError(f"{path}: not valid JSON ({exc})") from None


# ------------------------------------------------------------------ the manifest
def _check_key(d, what: str) -> UnitKey:
    _keys(d, ("task", "policy", "seed", "sweep_samples"), what)
    _want(isinstance(d["task"], str) and isinstance(d["policy"], str), f"{what}: bad names")
    _nonneg_int(d["seed"], f"{what}: seed")
    n = d["sweep_samples"]
    _want(n is None or (_is_int(n) and n > 0), f"{what}: bad sweep_samples {n!r}")
    return UnitKey(d["task"], d["policy"], d["seed"], n)


def _check_config(c: dict) -> None:
    # The entries the checks of a unit use; others may come (its SHA-256 guards them all).
    _keys(
        c,
        (
            "sources",
            "policies",
            "scenarios",
            "seeds",
            "modes",
            "sim_demos",
            "cost_sizes",
            "threads",
            "new_goal",
            "filmstrip",
        ),
        "config",
        others=True,
    )
    _want(isinstance(c["sources"], list) and c["sources"], "config: no sources")
    for j, s in enumerate(c["sources"]):
        _keys(s, ("task", "env_id", "n_demos"), f"config: source {j}", others=True)
        _want(isinstance(s["task"], str), f"config: source {j}: bad task")
        _want(s["env_id"] is None or isinstance(s["env_id"], str), f"config: source {j}: env_id")
        _want(_is_int(s["n_demos"]) and s["n_demos"] >= 1, f"config: source {j}: n_demos")
    _want(isinstance(c["policies"], list) and c["policies"], "config: no policies")
    for j, p in enumerate(c["policies"]):
        _keys(p, ("name",), f"config: policy {j}", others=True)
        _want(isinstance(p["name"], str), f"config: policy {j}: bad name")
    bad = [s for s in _str_list(c["scenarios"], "config: scenarios") if s not in SCENARIOS]
    _want(not bad, f"config: unknown scenario(s) {bad}")
    bad = [m for m in _str_list(c["modes"], "config: modes") if m not in MODES]
    _want(not bad, f"config: unknown mode(s) {bad}")
    _want(isinstance(c["seeds"], list) and c["seeds"], "config: no seeds")
    for s in c["seeds"]:
        _nonneg_int(s, "config: seed")
    _want(isinstance(c["cost_sizes"], list), "config: cost_sizes")
    for n in c["cost_sizes"]:
        _want(_is_int(n) and n > 0, f"config: cost size {n!r}")
    _want(c["sim_demos"] is None or (_is_int(c["sim_demos"]) and c["sim_demos"] >= 1), "sim_demos")
    _want(_is_int(c["threads"]) and c["threads"] >= 1, f"config: threads {c['threads']!r}")
    tasks = [s["task"] for s in c["sources"]]
    names = [p["name"] for p in c["policies"]]
    ng = c["new_goal"]
    if NEW_GOAL_SCENARIO in c["scenarios"]:
        _keys(ng, ("tasks", "policies"), "config: new_goal")
        _want(
            set(_str_list(ng["tasks"], "config: new_goal: tasks")) <= set(tasks),
            "config: new_goal: tasks that are not sources",
        )
        _want(
            set(_str_list(ng["policies"], "config: new_goal: policies")) <= set(names),
            "config: new_goal: policies that are not the run's",
        )
    else:
        _want(ng is None, "config: new_goal without the new-goal scenario")
    film = c["filmstrip"]
    if film is not None:
        _keys(
            film, ("frames", "width", "height", "camera", "tasks"), "config: filmstrip", others=True
        )
        _want(isinstance(film["camera"], str), "config: filmstrip: camera")
        for name, hi in (("frames", MAX_FRAMES), ("width", MAX_WIDTH), ("height", MAX_HEIGHT)):
            _want(
                _is_int(film[name]) and 1 <= film[name] <= hi,
                f"config: filmstrip: {name} {film[name]!r}",
            )
        _want(
            set(_str_list(film["tasks"], "config: filmstrip: tasks")) <= set(tasks),
            "config: filmstrip: tasks that are not sources",
        )


def _check_demo_meta(m, what: str) -> None:
    _keys(m, ("name", "pos_unit", "frame", "success", "corrections"), what)
    _want(isinstance(m["name"], str) and isinstance(m["frame"], str), f"{what}: bad name/frame")
    _want(isinstance(m["pos_unit"], str), f"{what}: bad pos_unit")
    _want(m["success"] is None or isinstance(m["success"], bool), f"{what}: bad success")
    _str_list(m["corrections"], f"{what}: corrections")


def _check_files(files) -> None:
    _want(isinstance(files, dict), "files: expected a JSON object")
    for rel, hashes in files.items():
        parts = rel.split("/")
        _want(
            isinstance(rel, str) and rel and all(p not in ("", ".", "..") for p in parts),
            f"files: bad path {rel!r}",
        )
        _want(
            isinstance(hashes, list)
            and hashes
            and all(isinstance(h, str) and _HEX64.fullmatch(h) for h in hashes),
            f"files: bad SHA-256 list for {rel!r}",
        )


def _check_runs(runs) -> None:
    _want(isinstance(runs, list), "runs: expected a list")
    for j, r in enumerate(runs):
        what = f"runs: run {j}"
        _keys(r, ("command", "resume", "started_utc", "wall_s", "units_run", "interrupted"), what)
        _want(r["command"] is None or isinstance(r["command"], str), f"{what}: command")
        _want(isinstance(r["resume"], bool) and isinstance(r["interrupted"], bool), what)
        _want(isinstance(r["started_utc"], str), f"{what}: started_utc")
        if r["wall_s"] is not None:
            _nonneg_number(r["wall_s"], f"{what}: wall_s")
        _nonneg_int(r["units_run"], f"{what}: units_run")


MANIFEST_FIELDS = (
    "format",
    "version",
    "package_version",
    "command",
    "config",
    "config_sha256",
    "units",
    "demos",
    "demos_sha256",
    "files",
    "runs",
)


def check_manifest(path, doc, store_format: tuple[str, int]) -> dict:
    """``doc`` (a parsed ``manifest.json``) after every check; returns it."""
    try:
        _want(isinstance(doc, dict), "expected a JSON object")
        got = (doc.get("format"), doc.get("version"))
        _want(got == tuple(store_format), f"expected format {tuple(store_format)}, got {got}")
        _keys(doc, MANIFEST_FIELDS, "manifest")
        _want(isinstance(doc["package_version"], str), "bad package_version")
        _want(doc["command"] is None or isinstance(doc["command"], str), "bad command")
        _check_config(doc["config"])
        _want(
            sha256(canonical_json(doc["config"])) == doc["config_sha256"],
            "the configuration does not match its SHA-256 (config_sha256): it was edited",
        )
        _want(isinstance(doc["units"], list), "units: expected a list")
        keys = [_check_key(d, f"units: unit {j}") for j, d in enumerate(doc["units"])]
        ids = [k.id for k in keys]
        dup = sorted({str(k) for k, i in zip(keys, ids, strict=True) if ids.count(i) > 1})
        _want(not dup, f"units: {', '.join(dup)} appears twice")
        c = doc["config"]
        planned = plan_keys(
            [s["task"] for s in c["sources"]],
            [p["name"] for p in c["policies"]],
            c["seeds"],
            c["cost_sizes"],
        )
        _want(keys == planned, "units: not the units of the run's configuration")
        _want(isinstance(doc["demos"], list), "demos: expected a list")
        _want(len(doc["demos"]) == len(c["sources"]), "demos: not one entry per source")
        for s, d in zip(c["sources"], doc["demos"], strict=True):
            _keys(d, ("task", "demos"), f"demos of {s['task']!r}")
            _want(d["task"] == s["task"], f"demos: task {d['task']!r}, expected {s['task']!r}")
            _want(
                isinstance(d["demos"], list) and len(d["demos"]) == s["n_demos"],
                f"demos of {s['task']!r}: expected {s['n_demos']} demos",
            )
            for i, m in enumerate(d["demos"]):
                _check_demo_meta(m, f"demos of {s['task']!r}: demo {i}")
        _want(
            isinstance(doc["demos_sha256"], str) and _HEX64.fullmatch(doc["demos_sha256"]),
            "bad demos_sha256",
        )
        _check_files(doc["files"])
        _check_runs(doc["runs"])
    except _Invalid as exc:
        raise StoredFileError(f"{path}: {exc}") from None
    return doc


# ------------------------------------------------------------------ the demos
def demos_digest(arrays: Mapping[str, np.ndarray], meta) -> str:
    """SHA-256 of demos: their metadata and every array's name, dtype, shape and bytes."""
    import hashlib

    h = hashlib.sha256(canonical_json(meta))
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(canonical_json([name, a.dtype.str, list(a.shape)]))
        h.update(a.tobytes())
    return h.hexdigest()


def demo_member_allowed(meta) -> Callable[[str], bool]:
    """``allowed(name)`` for the members of ``demos.npz`` under the manifest's ``demos``."""
    counts = [len(task["demos"]) for task in meta]

    def allowed(name: str) -> bool:
        m = _DEMO_MEMBER.fullmatch(name)
        return bool(m) and int(m[1]) < len(counts) and int(m[2]) < counts[int(m[1])]

    return allowed


def demos_from_arrays(path, arrays: Mapping[str, np.ndarray], meta) -> dict:
    """The demos of ``demos.npz`` by task, after checking every array's shape."""
    out = {}
    try:
        for k, task in enumerate(meta):
            demos = []
            for i, m in enumerate(task["demos"]):
                p = f"task{k}/demo{i}/"
                for part in ("t", "pos", "quat"):
                    _want(p + part in arrays, f"member {p + part!r} missing")
                n = arrays[p + "t"].shape[0] if arrays[p + "t"].ndim == 1 else -1
                for part, shape in (
                    ("t", (n,)),
                    ("pos", (n, 3)),
                    ("quat", (n, 4)),
                    ("twist", (n, 6)),
                ):
                    a = arrays.get(p + part)
                    if a is None:
                        continue
                    _want(
                        a.dtype == np.float64 and a.shape == shape and n >= 0,
                        f"member {p + part!r}: {a.dtype} {a.shape}, expected float64 {shape}",
                    )
                try:
                    demos.append(
                        Demonstration(
                            t=arrays[p + "t"],
                            pos=arrays[p + "pos"],
                            quat=arrays[p + "quat"],
                            twist=arrays.get(p + "twist"),
                            pos_unit=m["pos_unit"],
                            frame=m["frame"],
                            name=m["name"],
                            success=m["success"],
                            corrections=tuple(m["corrections"]),
                        )
                    )
                except (DataFormatError, ValueError) as exc:
                    raise _Invalid(f"{task['task']} demo {i}: {exc}") from None
            out[task["task"]] = demos
    except _Invalid as exc:
        raise StoredFileError(f"{path}: {exc}") from None
    return out


# ------------------------------------------------------------------ a unit
#: Each metric's valid values: (lowest, highest, NaN allowed, +inf allowed).
_RANGES = {
    "dtw": (0.0, math.inf, False, True),
    "quat_error": (0.0, math.pi / 2 + 1e-9, True, False),
    "quat_error_dtw": (0.0, math.pi / 2 + 1e-9, True, False),
    "final_pos_error": (0.0, math.inf, False, True),
    "final_quat_error": (0.0, math.pi / 2 + 1e-9, True, False),
    "time_to_converge": (0.0, math.inf, True, False),
}


def _check_metrics(metrics: np.ndarray, n: int) -> None:
    _want(
        metrics.dtype == np.float64 and metrics.shape == (n, len(EPISODE_METRICS)),
        f"metrics: {metrics.dtype} {metrics.shape}, expected float64 {(n, len(EPISODE_METRICS))}",
    )
    for c, name in enumerate(EPISODE_METRICS):
        lo, hi, nan_ok, inf_ok = _RANGES[name]
        col = metrics[:, c]
        nan = np.isnan(col)
        with np.errstate(invalid="ignore"):
            ok = (nan & nan_ok) | ((col >= lo) & ((col <= hi) | (inf_ok & (col == np.inf))))
        if not ok.all():
            j = int(np.argmin(ok))
            raise _Invalid(
                f"episode {j}: {name} = {col[j]!r}, outside its range [{lo:g}, {hi:g}]"
                + (" or inf" if inf_ok else "")
                + (" or NaN" if nan_ok else "")
            )


def _check_row(row, j: int, key: UnitKey, planned, shape: DemoShape) -> None:
    what = f"episode {j}"
    _keys(row, EPISODE_FIELDS, what)
    _want(row["policy"] == key.policy, f"{what}: policy {row['policy']!r}, expected {key.policy!r}")
    _want(row["task"] == key.task, f"{what}: task {row['task']!r}, expected {key.task!r}")
    got = (row["mode"], row["scenario"], row["seed"], row["demo"])
    _want(
        got == planned and _is_int(row["seed"]) and _is_int(row["demo"]),
        f"{what}: (mode, scenario, seed, demo) = {got}, expected {planned} (the unit's episodes "
        "in their order)",
    )
    _want(row["pos_unit"] == shape.pos_unit, f"{what}: pos_unit {row['pos_unit']!r}")
    _want(
        row["n_ref_samples"] == shape.n_samples and _is_int(row["n_ref_samples"]),
        f"{what}: n_ref_samples {row['n_ref_samples']!r}, expected {shape.n_samples}",
    )
    _want(isinstance(row["diverged"], bool), f"{what}: diverged must be true or false")
    sim = row["mode"] == "sim"
    _want(
        isinstance(row["success"], bool) if sim else row["success"] is None,
        f"{what}: success {row['success']!r}",
    )
    if row["scenario"] == "perturbed":
        _nonneg_int(row["perturb_step"], f"{what}: perturb_step")
    else:
        _want(row["perturb_step"] is None, f"{what}: perturb_step {row['perturb_step']!r}")
    _nonneg_int(row["n_clipped"], f"{what}: n_clipped")
    _nonneg_int(row["start_attempt"], f"{what}: start_attempt")
    if not sim:
        _want(row["n_clipped"] == 0 and row["start_attempt"] == 0, f"{what}: offline counters")
    if row["scenario"] in (NEW_GOAL_SCENARIO, UNMOVED_SCENARIO):
        _finite_list(row["desired_goal"], f"{what}: desired_goal", None)
        _finite_list(row["goal_pose"], f"{what}: goal_pose", 7)
        q = np.array(row["goal_pose"][3:])
        _want(abs(float(q @ q) - 1.0) < 1e-6, f"{what}: goal_pose: not a unit quaternion")
    else:
        _want(
            row["desired_goal"] is None and row["goal_pose"] is None,
            f"{what}: a goal in the {row['scenario']!r} scenario",
        )


def _tuples(x):
    """A stored list (a goal) as the tuple the episode held; other values as they are."""
    return tuple(x) if isinstance(x, list) else x


def _finite_list(x, what: str, size: int | None) -> None:
    """A list of finite numbers, of ``size`` entries (or 1 to :data:`MAX_GOAL_SIZE`)."""
    ok = (
        isinstance(x, list)
        and (len(x) == size if size is not None else 1 <= len(x) <= MAX_GOAL_SIZE)
        and all(_is_number(v) and math.isfinite(v) for v in x)
    )
    _want(ok, f"{what}: expected {size or 'a list of'} finite numbers, got {x!r}")


def _trajectory(arrays, j: int, row, shape: DemoShape):
    p = f"e{j}/"
    for part in ("t", "pos", "quat"):
        _want(p + part in arrays, f"member {p + part!r} missing")
    t, pos, quat = arrays[p + "t"], arrays[p + "pos"], arrays[p + "quat"]
    n = t.shape[0] if t.ndim == 1 else -1
    _want(n >= 1, f"member {p}t: shape {t.shape}, expected (N,)")
    gamma = arrays.get(p + "gamma")
    expected = [(t, (n,)), (pos, (n, 3)), (quat, (n, 4))]
    if gamma is not None:
        expected.append((gamma, (n, gamma.shape[1] if gamma.ndim == 2 else -1)))
    for a, want in expected:
        _want(
            a.dtype == np.float64 and a.shape == want,
            f"episode {j}: an array is {a.dtype} {a.shape}, expected float64 {want}",
        )
    if row["mode"] == "offline":
        _want(n == shape.n_samples, f"episode {j}: {n} samples, expected {shape.n_samples}")
    return Trajectory(t, pos, quat), gamma


def unit_member_allowed(n_episodes: int, *, film: bool = False):
    """``allowed(name)`` for the members of a unit's ``.npz`` with ``n_episodes`` episodes
    (and, ``film``, a filmstrip's frames)."""

    def allowed(name: str) -> bool:
        if name == "metrics" or (film and name == "film"):
            return True
        m = _EPISODE_MEMBER.fullmatch(name)
        return bool(m) and int(m[1]) < n_episodes

    return allowed


def check_unit(
    doc,
    arrays: Mapping[str, np.ndarray] | None,
    *,
    key: UnitKey,
    run: dict,
    config: dict,
    shapes: Mapping[str, Sequence[DemoShape]],
    path,
) -> UnitResult | tuple[int, bool]:
    """Check a unit's JSON ``doc`` (then, when given, its arrays); returns the unit.

    With ``arrays=None`` only the JSON is checked and the number of its episodes and whether
    it has frames are returned (to check the ``.npz`` members against).
    """
    try:
        _keys(doc, ("unit", "run", "elapsed_s", "cpu_s", "fit", "episodes", "film"), "unit")
        _want(
            doc["unit"] == key.to_json(),
            f"holds unit {doc['unit']!r}, expected {key.to_json()}",
        )
        if doc["run"] != run:
            what = {
                "config_sha256": "configuration",
                "demos_sha256": "demonstrations",
                "threads": "thread count",
                "package_version": "package version",
            }
            got = doc["run"] if isinstance(doc["run"], dict) else {}
            diff = [what.get(k, k) for k in run if got.get(k) != run[k]] or ["fields"]
            raise _Invalid(f"produced by another run (other {', '.join(diff)})")
        elapsed = _nonneg_number(doc["elapsed_s"], "elapsed_s")
        cpu = _nonneg_number(doc["cpu_s"], "cpu_s")
        fit = _keys(
            doc["fit"],
            ("policy", "task", "n_demos", "n_samples", "fit_time_s", "n_params", "sweep"),
            "fit",
        )
        task_shapes = shapes[key.task]
        _want(fit["policy"] == key.policy and fit["task"] == key.task, "fit: another unit's")
        _want(fit["n_demos"] == len(task_shapes) and _is_int(fit["n_demos"]), "fit: n_demos")
        _nonneg_int(fit["n_samples"], "fit: n_samples")
        _nonneg_number(fit["fit_time_s"], "fit: fit_time_s")
        _nonneg_int(fit["n_params"], "fit: n_params")
        _want(fit["sweep"] is (key.sweep_samples is not None), "fit: sweep")
        source = next(s for s in config["sources"] if s["task"] == key.task)
        ng = config["new_goal"] or {"tasks": [], "policies": []}
        plan = episode_plan(
            key,
            scenarios=config["scenarios"],
            modes=config["modes"],
            n_demos=len(task_shapes),
            sim_demos=config["sim_demos"],
            simulated=source["env_id"] is not None,
            place_goal=key.task in ng["tasks"],
            moves=key.policy in ng["policies"],
        )
        rows = doc["episodes"]
        _want(
            isinstance(rows, list) and len(rows) == len(plan),
            f"{len(rows) if isinstance(rows, list) else rows!r} episodes, expected {len(plan)}",
        )
        for j, (row, planned) in enumerate(zip(rows, plan, strict=True)):
            _check_row(row, j, key, planned, task_shapes[planned[3]])
        film_doc = _check_film_doc(doc["film"], key, config, plan)
        has_frames = film_doc is not None and film_doc["error"] is None
        if arrays is None:
            return len(rows), has_frames
        _want("metrics" in arrays, "member 'metrics' missing")
        metrics = arrays["metrics"]
        _check_metrics(metrics, len(rows))
        episodes = []
        for j, row in enumerate(rows):
            traj, gamma = _trajectory(arrays, j, row, task_shapes[row["demo"]])
            episodes.append(
                EpisodeResult(
                    **{f: _tuples(row[f]) for f in EPISODE_FIELDS},
                    **{m: float(v) for m, v in zip(EPISODE_METRICS, metrics[j], strict=True)},
                    trajectory=traj,
                    gamma=gamma,
                )
            )
        film = _film(film_doc, arrays, config, episodes)
    except _Invalid as exc:
        raise StoredFileError(f"{path}: {exc}") from None
    return UnitResult(key, FitResult(**fit), episodes, elapsed, cpu, film)


def _check_film_doc(d, key: UnitKey, config: dict, plan) -> dict | None:
    """The unit's ``film`` entry: present exactly when the configuration films the unit."""
    film = config["filmstrip"]
    index = film_episode(plan)
    filmed = (
        film is not None
        and key.task in film["tasks"]
        and key.seed == config["seeds"][0]
        and index is not None
    )
    if not filmed:
        _want(d is None, "film: the run's configuration films no episode of this unit")
        return None
    _keys(d, ("episode", "steps", "error"), "film")
    _want(d["episode"] == index and _is_int(d["episode"]), f"film: episode {d['episode']!r}")
    steps = d["steps"]
    _want(
        isinstance(steps, list)
        and len(steps) <= film["frames"]
        and all(_is_int(k) and k >= 0 for k in steps)
        and all(a < b for a, b in pairwise(steps)),
        f"film: steps {steps!r}",
    )
    if d["error"] is None:
        _want(bool(steps), "film: no frame and no error")
    else:
        _want(isinstance(d["error"], str) and not steps, "film: an error with frames")
    return d


def _film(d: dict | None, arrays, config: dict, episodes) -> Film | None:
    if d is None:
        _want("film" not in arrays, "member 'film' in a unit without frames")
        return None
    if d["error"] is not None:
        _want("film" not in arrays, "member 'film' beside the film's error")
        return Film(d["episode"], (), None, d["error"])
    _want("film" in arrays, "member 'film' missing")
    frames = arrays["film"]
    shape = (len(d["steps"]), config["filmstrip"]["height"], config["filmstrip"]["width"], 3)
    _want(
        frames.dtype == np.uint8 and frames.shape == shape,
        f"member 'film': {frames.dtype} {frames.shape}, expected uint8 {shape}",
    )
    n_obs = len(episodes[d["episode"]].trajectory.t)
    _want(d["steps"][-1] < n_obs, f"film: step {d['steps'][-1]} beyond the episode's {n_obs}")
    return Film(d["episode"], tuple(d["steps"]), frames, None)
