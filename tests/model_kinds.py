"""Every model kind with a model file, for the tests that run on all of them, and the edits that
turn a valid file into a hostile one.

:data:`KINDS` holds, per kind, how to fit a small model in a second or two; the ``model_files``
fixture (``conftest.py``) saves one of each, and :func:`kind_params` parametrizes the tests that
load many files of every kind. A new kind is one entry here.
:func:`issue_mutations` lists the deterministic edits of a file (every float member scaled by
1e300, and with one element set to 1e300; every numeric header field negated, and set to 1e300)
and :func:`read_file` / :func:`write_file` take a file apart and put it back together.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from policy_synthetic import synthetic_demos


@dataclass(frozen=True)
class Kind:
    """A model kind: its class (``load``, ``predict``) and a small fitted model of it; ``slow``:
    loading a valid file takes a large fraction of a second (the tests that load a hundred
    mutated files are marked slow for it)."""

    cls: Callable
    fit: Callable[[list], object]
    time_input: bool = False
    slow: bool = False


def _lpv(cls):
    return lambda demos: cls(n_components=2).fit(demos)


def _decoupled(demos):
    from policies import LPVDS, DecoupledSE3DS, QuaternionDS

    return DecoupledSE3DS(LPVDS(n_components=2), QuaternionDS(n_components=2)).fit(demos)


def _node(time_input):
    def fit(demos):
        from baselines import NODEPolicy

        return NODEPolicy(
            (8, 8), n_iter=3, eval_every=1, progress=False, method="rk4", time_input=time_input
        ).fit(demos)

    return fit


def _clf(moved):
    """A CLFSE3DS with every member: the prior flow and its wide regression (fixed bandwidths,
    no selection: fast); moved to a new goal (``move_delta``, ``move_rotvec``) with ``moved``."""

    def fit(demos):
        from policies import CLFSE3DS, SE3LPVDSPrior

        model = CLFSE3DS(orientation_scale=1.0, prior=SE3LPVDSPrior(wide_bandwidth=0.3)).fit(demos)
        if not moved:
            return model
        lo, hi = model.pos_bounds_
        goal = model.attractor_pos_ + 0.1 * (hi - lo)
        from se3ds_gym import quat_from_rotvec, quat_multiply

        turn = quat_from_rotvec(np.array([0.0, 0.2, 0.1]))
        return model.with_attractor(goal, quat_multiply(turn, model.attractor_quat_))

    return fit


def _kinds() -> dict[str, Kind]:
    from baselines import NODEPolicy
    from policies import CLFSE3DS, LPVDS, SE3LPVDS, DecoupledSE3DS, QuaternionDS

    return {
        # a load that passes the schema re-checks the sampled certificate
        "CLFSE3DS": Kind(CLFSE3DS, _clf(moved=False), slow=True),
        "CLFSE3DS-moved": Kind(CLFSE3DS, _clf(moved=True), slow=True),
        "SE3LPVDS": Kind(SE3LPVDS, _lpv(SE3LPVDS)),
        "LPVDS": Kind(LPVDS, _lpv(LPVDS)),
        "QuaternionDS": Kind(QuaternionDS, _lpv(QuaternionDS)),
        "DecoupledSE3DS": Kind(DecoupledSE3DS, _decoupled),
        "NODEPolicy": Kind(NODEPolicy, _node(False)),
        "NODEPolicy-time": Kind(NODEPolicy, _node(True), time_input=True),
    }


KINDS = _kinds()


def kind_params() -> list:
    """Every kind's name for ``pytest.mark.parametrize`` of the tests that load many files of
    each kind, marked slow for a slow kind."""
    import pytest

    return [pytest.param(n, marks=pytest.mark.slow) if KINDS[n].slow else n for n in sorted(KINDS)]


def fitting_demos():
    """The demos every kind is fitted on (cm, 3 demos of 60 samples)."""
    return synthetic_demos(n_demos=3, n_samples=60, seed=1)


# ---------------------------------------------------------------------------- files
def read_file(path) -> tuple[dict[str, np.ndarray], dict]:
    """The members and the parsed header of a model file."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, json.loads(arrays.pop("__header__").tobytes())


def write_file(path, arrays: dict, header: dict) -> None:
    """Write members and a header as a model file (stored, like ``save_model_file``)."""
    members = {"__header__": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)}
    members.update(arrays)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for k, v in members.items():
            out = io.BytesIO()
            np.lib.format.write_array(out, np.asarray(v), allow_pickle=False)
            zf.writestr(k + ".npy", out.getvalue())
    path.write_bytes(buf.getvalue())


def numeric_fields(obj, where=()) -> Iterator[tuple[tuple, float]]:
    """``(path, value)`` of every number (not boolean) in a JSON value, depth first."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from numeric_fields(v, (*where, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from numeric_fields(v, (*where, i))
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield where, obj


def field_paths(obj, where=()) -> Iterator[tuple]:
    """The path of every value in a JSON value (containers included), depth first."""
    if where:
        yield where
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from field_paths(v, (*where, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from field_paths(v, (*where, i))


def set_field(header: dict, where: tuple, value) -> dict:
    """A deep copy of ``header`` with ``header[where[0]][where[1]]... = value``."""
    out = json.loads(json.dumps(header))
    obj = out
    for k in where[:-1]:
        obj = obj[k]
    obj[where[-1]] = value
    return out


def issue_mutations(arrays: dict, header: dict) -> Iterator[tuple[str, dict, dict]]:
    """``(label, arrays, header)`` of every deterministic edit of a file: each float member
    scaled by 1e300 and with its first element set to 1e300; each numeric header field
    (``meta`` and below) negated and set to 1e300."""
    for name, a in arrays.items():
        if a.dtype.kind != "f":
            continue
        with np.errstate(over="ignore"):
            yield f"{name} x 1e300", {**arrays, name: a * 1e300}, header
            one = a.copy()
            one.reshape(-1)[:1] = 1e300
            yield f"{name}[0] = 1e300", {**arrays, name: one}, header
    for where, value in numeric_fields(header["meta"], ("meta",)):
        label = ".".join(map(str, where[1:]))
        yield f"{label} negated", arrays, set_field(header, where, -value)
        yield f"{label} = 1e300", arrays, set_field(header, where, 1e300)


def check_finite_everywhere(model, kind: Kind, rng: np.random.Generator) -> None:
    """A loaded model predicts finite twists on the box of its demos scaled by 1000, with any
    orientation (and any time up to 1000 mean demo durations)."""
    bounds = getattr(model, "pos_bounds_", None)
    if bounds is None:  # NODE: its normalisation
        bounds = np.stack([model.pos_mean_ - 3 * model.pos_scale_,
                           model.pos_mean_ + 3 * model.pos_scale_])  # fmt: skip
    centre, half = bounds.mean(axis=0), 0.5 * (bounds[1] - bounds[0]) + 1e-3
    pos = centre + 1000.0 * half * rng.uniform(-1.0, 1.0, (200, 3))
    quat = rng.normal(size=(200, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    kw = {"t": rng.uniform(0.0, 1000.0 * model.time_scale_, 200)} if kind.time_input else {}
    lin, ang = model.predict(pos, quat, **kw)
    assert np.all(np.isfinite(lin)) and np.all(np.isfinite(ang))
