"""Model files of the NODE baseline: one schema of learned state drives save and load.

:data:`LEARNED_ARRAYS` (the normalisation and the training curves) and :data:`LAYER_ARRAYS`
(``W{i}``, ``b{i}`` of each linear layer ``i``, float32) are the file's members, rows of its
schema (:mod:`se3ds_gym.model_schema`: dtype, shape, value range); :data:`LEARNED_META` the
learned header fields (type and range); the header's ``params`` are the hyperparameters,
checked by :func:`baselines._node_params.checked_params`. :func:`save_policy` writes exactly
these; :func:`load_policy` checks the file against the schema before anything is built
(the layer sizes ``s0 .. sL`` follow from the hyperparameters), restores exactly these and
refuses a policy whose twist is not finite on its demos' box scaled by 100
(:func:`se3ds_gym.model_schema.check_finite_predictions`; the box is ``pos_mean_ +- 3
pos_scale_``, the demos' spread, and times up to 100 mean demo durations). The layout is file
version 2; version 1 (the first release's) named the hyperparameter ``random_state``
``seed`` and loads as it did.
"""

from __future__ import annotations

import functools
import math
import re
from pathlib import Path

import numpy as np

from baselines._node_params import ORI_SCALE_MAX, ORI_SCALE_MIN, checked_params, random_state_of
from se3ds_gym.model_file import load_model_file, save_model_file
from se3ds_gym.model_schema import (
    DURATION,
    MAX_TIME_S,
    POS_UNIT,
    POSITION,
    POSITION_LIMIT,
    Bool,
    CheckedFile,
    Field,
    Int,
    Member,
    Real,
    Rule,
    Schema,
    Text,
    UnitNorm,
    Validated,
    check_finite_predictions,
)

__all__ = [
    "FILE_KIND",
    "FILE_VERSION",
    "FILE_VERSIONS",
    "LAYER_ARRAYS",
    "LEARNED_ARRAYS",
    "LEARNED_META",
    "file_schema",
    "load_policy",
    "save_policy",
]

FILE_KIND = "NODEPolicy"
FILE_VERSION = 2
#: The versions :func:`load_policy` reads: 1 is 2 with ``params.seed`` for
#: ``params.random_state``.
FILE_VERSIONS = (1, 2)
#: Largest absolute weight or bias a file may hold (training moves weights by at most the
#: learning rate per iteration, from an initialisation of order 1).
WEIGHT_LIMIT = 1e4
#: Smallest per-axis position scale (demo units); the fit floors it at 1 mm.
POS_SCALE_MIN = 1e-6
#: Widest layer and most layers a file may declare.
MAX_WIDTH = 1 << 16
MAX_LAYERS = 64

_FLOAT32 = "float32"
_WEIGHT = Real(ge=-WEIGHT_LIMIT, le=WEIGHT_LIMIT)

#: Arrays held by the policy as the attribute ``name + "_"``.
LEARNED_ARRAYS: tuple[Member, ...] = (
    Member("pos_mean", (3,), POSITION),
    Member("pos_scale", (3,), Real(ge=POS_SCALE_MIN, le=POSITION_LIMIT)),
    Member("quat_att", (4,), Real(), (UnitNorm(),)),
    Member("ori_mean", (3,), Real(ge=-math.pi / 2, le=math.pi / 2)),
    Member("ori_std", (3,), Real(ge=1.0 / ORI_SCALE_MAX, le=1.0 / ORI_SCALE_MIN)),
    Member("loss_curve", ("n_iter",), Real(ge=0.0, le=math.inf, nan=True)),
    Member("eval_iters", ("n_eval",), Int(ge=0)),
    Member("eval_losses", ("n_eval",), Real(ge=0.0, le=math.inf)),
)
#: Per linear layer ``i`` (``{i}`` / ``{j}`` formatted with ``i`` and ``i + 1``), the pair
#: ``weights_[i]``; ``s{i}`` is the size of the layer's input, ``s{i + 1}`` of its output.
LAYER_ARRAYS: tuple[Member, ...] = (
    Member("W{i}", ("s{j}", "s{i}"), _WEIGHT, dtype=_FLOAT32),
    Member("b{i}", ("s{j}",), _WEIGHT, dtype=_FLOAT32),
)
#: Header fields: the policy holds each as the attribute ``name + "_"``.
LEARNED_META: tuple[Field, ...] = (
    Field("time_scale", DURATION),
    Field("window", Int(ge=2, le=10**9)),
    Field("n_params", Int(ge=1)),
    Field("best_iter", Int(ge=0)),
    Field("best_loss", Real(ge=0.0, le=math.inf)),
    Field("n_iter", Int(ge=0, le=10**9), dim="n_iter"),
    Field("stopped_by_time", Bool()),
    Field("n_threads", Int(ge=1, le=1 << 16)),
    Field("fit_time_s", Real(ge=0.0, le=MAX_TIME_S)),
    Field("pos_unit", POS_UNIT),
    Field("frame", Text()),
)
_ENCODE = {"time_scale": float, "best_loss": float, "fit_time_s": float,
           "stopped_by_time": bool, "pos_unit": str, "frame": str}  # fmt: skip

#: The members a NODE model file may hold (the layer count is checked against the header).
_MEMBERS = re.compile("|".join([*(s.name for s in LEARNED_ARRAYS), r"W\d+", r"b\d+"]))


def _hyperparameters(cls) -> Validated:
    def check(params):
        if not isinstance(params, dict):
            raise TypeError(f"expected a JSON object, got {type(params).__name__}")
        params = dict(params)
        if "seed" in params:  # version 1's name, renamed before this check
            raise ValueError("seed: not a hyperparameter of this file version (random_state is)")
        if isinstance(params.get("hidden_sizes"), list):
            params["hidden_sizes"] = tuple(params["hidden_sizes"])
        hs = params.get("hidden_sizes")
        if isinstance(hs, tuple) and len(hs) >= MAX_LAYERS:
            raise ValueError(f"hidden_sizes: at most {MAX_LAYERS - 1} layers, got {len(hs)}")
        checked_params(cls(**params))
        if max(hs) > MAX_WIDTH:
            raise ValueError(f"hidden_sizes: layers of at most {MAX_WIDTH}, got {max(hs)}")
        return params

    return Validated(check, f"valid {cls.__name__} hyperparameters")


def _training_record(c: CheckedFile) -> str | None:
    """The training curves agree with the header's iteration counts."""
    it, loss = c.arrays["eval_iters"], c.arrays["eval_losses"]
    n_iter, best = c.meta["n_iter"], c.meta["best_iter"]
    if it[0] != 0 or np.any(np.diff(it) <= 0) or it[-1] > n_iter:
        return (
            f"{c.member_label('eval_iters')} must increase strictly from 0 to at most "
            f"{c.field_label('n_iter')} = {n_iter}, got {it.tolist()[:8]}"
        )
    first_min = int(np.argmin(loss))
    if best != it[first_min] or c.meta["best_loss"] != loss[first_min]:
        return (
            f"{c.field_label('best_iter')} = {best} and {c.field_label('best_loss')} = "
            f"{c.meta['best_loss']!r} must be the iteration and value of the lowest "
            f"{c.member_label('eval_losses')} ({int(it[first_min])}, {float(loss[first_min])!r})"
        )
    return None


def _parameter_count(c: CheckedFile) -> str | None:
    stored = sum(a.size for name, a in c.arrays.items() if re.fullmatch(r"[Wb]\d+", name))
    if stored != c.meta["n_params"]:
        return (
            f"{c.field_label('n_params')} = {c.meta['n_params']} does not match the stored "
            f"weights ({stored})"
        )
    return None


@functools.cache
def _header(cls) -> Schema:
    return Schema(fields=(Field("params", _hyperparameters(cls)), *LEARNED_META))


@functools.cache
def file_schema(cls, n_layers: int) -> Schema:
    """The schema of a file of ``cls`` (:class:`baselines.NODEPolicy`) with ``n_layers``
    linear layers (layer sizes ``s0 .. s{n_layers}``, given per file by the header)."""
    layers = [
        Member(
            m.name.format(i=i),
            tuple(e.format(i=i, j=i + 1) for e in m.shape),
            m.values,
            dtype=m.dtype,
        )
        for i in range(n_layers)
        for m in LAYER_ARRAYS
    ]
    return Schema(
        members=(*LEARNED_ARRAYS, *layers),
        fields=_header(cls).fields,
        dims={"n_eval": Int(ge=1, le=10**9)}
        | {f"s{i}": Int(ge=1, le=MAX_WIDTH) for i in range(n_layers + 1)},
        rules=(Rule(_training_record), Rule(_parameter_count)),
    )


def save_policy(policy, path) -> Path:
    """Write a fitted :class:`baselines.NODEPolicy` to ``path`` (``.npz`` appended when
    missing); returns the path written."""
    arrays = {s.name: getattr(policy, s.name + "_") for s in LEARNED_ARRAYS}
    for i, (w, b) in enumerate(policy.weights_):
        arrays[f"W{i}"] = w
        arrays[f"b{i}"] = b
    params = policy.get_params()
    del params["seed"]
    params["random_state"] = random_state_of(policy, warn=False)
    params["hidden_sizes"] = [int(h) for h in params["hidden_sizes"]]
    meta = {"params": params}
    for f in LEARNED_META:
        meta[f.name] = _ENCODE.get(f.name, int)(getattr(policy, f.name + "_"))
    return save_model_file(path, kind=FILE_KIND, version=FILE_VERSION, arrays=arrays, meta=meta)


def load_policy(cls, path):
    """Read a policy of class ``cls`` written by :func:`save_policy` (the errors are those of
    :meth:`baselines.NODEPolicy.load`)."""
    arrays, meta, version = load_model_file(
        path, kind=FILE_KIND, versions=FILE_VERSIONS, members=_MEMBERS
    )
    if version == 1 and isinstance(meta.get("params"), dict) and "seed" in meta["params"]:
        params = dict(meta["params"])
        params["random_state"] = params.pop("seed")
        meta = {**meta, "params": params}
    shell = cls(**_header(cls).check_meta(meta, path)["params"])
    sizes = [6 + int(shell.time_input), *shell.hidden_sizes, 6]
    n_layers = len(sizes) - 1
    checked = file_schema(cls, n_layers).check(
        arrays, meta, path, dims={f"s{i}": s for i, s in enumerate(sizes)}
    )
    policy = cls(**checked.meta["params"])
    for s in LEARNED_ARRAYS:
        setattr(policy, s.name + "_", checked.arrays[s.name])
    policy.weights_ = [(checked.arrays[f"W{i}"], checked.arrays[f"b{i}"]) for i in range(n_layers)]
    for f in LEARNED_META:
        setattr(policy, f.name + "_", checked.meta[f.name])
    _check_finite(policy, path)
    return policy


def _check_finite(policy, path) -> None:
    """The twist is finite on the demos' box (``pos_mean_ +- 3 pos_scale_``) scaled by 100,
    at times up to 100 mean demo durations."""
    box = np.stack([policy.pos_mean_ - 3.0 * policy.pos_scale_,
                    policy.pos_mean_ + 3.0 * policy.pos_scale_])  # fmt: skip
    if not policy.time_input:
        check_finite_predictions(policy.predict, box, path)
        return
    rng = np.random.default_rng(0)

    def predict(pos, quat):
        t = rng.uniform(0.0, 100.0 * policy.time_scale_, pos.shape[0])
        return policy.predict(pos, quat, t=t)

    check_finite_predictions(predict, box, path)
