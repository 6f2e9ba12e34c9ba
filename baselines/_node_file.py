"""Model files of the NODE baseline: one table of learned state drives save and load.

:data:`LEARNED_ARRAYS` (the normalisation and the training curves) and :data:`LAYER_ARRAYS`
(``W{i}``, ``b{i}`` of each linear layer ``i``) are the arrays of the file; :data:`LEARNED_META`
the learned scalars of its header. :func:`save_policy` writes exactly these;
:func:`load_policy` accepts no other member, checks their shapes against the tables
(:func:`se3ds_gym.model_file.check_model_arrays`), restores exactly these and refuses a
normalisation that cannot describe a model (scales that are not positive, a non-unit attractor,
a non-positive time scale, an unknown unit). The layout is file version 1 (unchanged since the
first release).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from baselines._node_params import checked_params
from se3ds_gym.demonstration import POS_UNITS
from se3ds_gym.errors import ModelFileError
from se3ds_gym.model_file import (
    ArraySpec,
    check_model_arrays,
    expected_shapes,
    load_model_file,
    save_model_file,
)

__all__ = [
    "FILE_KIND",
    "FILE_VERSION",
    "LAYER_ARRAYS",
    "LEARNED_ARRAYS",
    "LEARNED_META",
    "load_policy",
    "save_policy",
]

FILE_KIND = "NODEPolicy"
FILE_VERSION = 1

#: Arrays held by the policy as the attribute ``name + "_"``.
LEARNED_ARRAYS: tuple[ArraySpec, ...] = (
    ArraySpec("pos_mean", (3,)),
    ArraySpec("pos_scale", (3,)),
    ArraySpec("quat_att", (4,)),
    ArraySpec("ori_mean", (3,)),
    ArraySpec("ori_std", (3,)),
    ArraySpec("loss_curve", (None,)),
    ArraySpec("eval_iters", (None,)),
    ArraySpec("eval_losses", (None,)),
)
#: Per linear layer ``i`` (``{i}`` formatted), the pair ``weights_[i]``; ``out`` / ``in`` are
#: the layer's output and input sizes.
LAYER_ARRAYS: tuple[ArraySpec, ...] = (
    ArraySpec("W{i}", ("out{i}", "in{i}")),
    ArraySpec("b{i}", ("out{i}",)),
)
#: Header entries: name -> type; the policy holds each as the attribute ``name + "_"``.
LEARNED_META: dict[str, type] = {
    "time_scale": float,
    "window": int,
    "n_params": int,
    "best_iter": int,
    "best_loss": float,
    "n_iter": int,
    "stopped_by_time": bool,
    "n_threads": int,
    "fit_time_s": float,
    "pos_unit": str,
    "frame": str,
}


#: The members a NODE model file may hold (the layer count is checked against the header).
_MEMBERS = re.compile("|".join([*(s.name for s in LEARNED_ARRAYS), r"W\d+", r"b\d+"]))
#: Largest ``|norm - 1|`` of the stored attractor quaternion.
_UNIT_TOL = 1e-6


def _layer_specs(n_layers: int) -> list[ArraySpec]:
    return [
        ArraySpec(s.name.format(i=i), tuple(e.format(i=i) for e in s.shape))
        for i in range(n_layers)
        for s in LAYER_ARRAYS
    ]


def save_policy(policy, path) -> Path:
    """Write a fitted :class:`baselines.NODEPolicy` to ``path`` (``.npz`` appended when
    missing); returns the path written."""
    arrays = {s.name: getattr(policy, s.name + "_") for s in LEARNED_ARRAYS}
    for i, (w, b) in enumerate(policy.weights_):
        arrays[f"W{i}"] = w
        arrays[f"b{i}"] = b
    params = policy.get_params()
    params["hidden_sizes"] = [int(h) for h in params["hidden_sizes"]]
    meta = {"params": params}
    for name, kind in LEARNED_META.items():
        meta[name] = kind(getattr(policy, name + "_"))
    return save_model_file(path, kind=FILE_KIND, version=FILE_VERSION, arrays=arrays, meta=meta)


def load_policy(cls, path):
    """Read a policy of class ``cls`` written by :func:`save_policy` (the errors are those of
    :meth:`baselines.NODEPolicy.load`)."""
    arrays, meta, _ = load_model_file(
        path, kind=FILE_KIND, versions=(FILE_VERSION,), members=_MEMBERS
    )
    try:
        params = dict(meta["params"])
        params["hidden_sizes"] = tuple(params["hidden_sizes"])
        policy = cls(**params)
        checked_params(policy)
        scalars = {name: kind(meta[name]) for name, kind in LEARNED_META.items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: bad NODEPolicy metadata ({exc})") from None
    sizes = [6 + int(policy.time_input), *policy.hidden_sizes, 6]
    n_layers = len(sizes) - 1
    dims = {f"in{i}": sizes[i] for i in range(n_layers)}
    dims.update({f"out{i}": sizes[i + 1] for i in range(n_layers)})
    specs = [*LEARNED_ARRAYS, *_layer_specs(n_layers)]
    check_model_arrays(path, arrays, expected_shapes(specs, dims))
    for s in LEARNED_ARRAYS:
        setattr(policy, s.name + "_", arrays[s.name])
    policy.weights_ = [(arrays[f"W{i}"], arrays[f"b{i}"]) for i in range(n_layers)]
    for name, value in scalars.items():
        setattr(policy, name + "_", value)
    n_stored = sum(w.size + b.size for w, b in policy.weights_)
    if n_stored != policy.n_params_:
        raise ModelFileError(
            f"{path}: n_params {policy.n_params_} does not match the stored weights ({n_stored})"
        )
    _check_loaded(policy, path)
    return policy


def _check_loaded(policy, path) -> None:
    """Refuse a loaded policy whose normalisation cannot describe a valid model."""
    for name in ("pos_scale", "ori_std"):
        v = getattr(policy, name + "_")
        if not np.all(v > 0):
            raise ModelFileError(
                f"{path}: {name} must be finite and > 0 on every axis (it divides the state), "
                f"got {v.tolist()}"
            )
    norm = float(np.linalg.norm(policy.quat_att_))
    if abs(norm - 1.0) > _UNIT_TOL:
        raise ModelFileError(
            f"{path}: quat_att must be a unit quaternion (w, x, y, z), got a norm of {norm:.6g}"
        )
    if not (np.isfinite(policy.time_scale_) and policy.time_scale_ > 0):
        raise ModelFileError(
            f"{path}: time_scale must be a finite number > 0, got {policy.time_scale_!r}"
        )
    if policy.window_ < 2:
        raise ModelFileError(f"{path}: window must be >= 2, got {policy.window_}")
    if policy.pos_unit_ not in POS_UNITS:
        raise ModelFileError(
            f"{path}: pos_unit must be one of {sorted(POS_UNITS)}, got {policy.pos_unit_!r}"
        )
