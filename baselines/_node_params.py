"""Hyperparameters of the NODE baseline: presets, constants, validation, and the numpy MLP."""

from __future__ import annotations

import warnings
from numbers import Integral, Real

import numpy as np

from baselines._node_torch import ACTIVATIONS, ADAPTIVE_METHODS, FIXED_GRID_METHODS, SELECT_RULES
from se3ds_gym.preparation import check_align_attractor, check_smoothing_window

__all__ = [
    "DEPRECATED",
    "NODE_PRESETS",
    "ORI_SCALE_MAX",
    "ORI_SCALE_MIN",
    "ORI_STD_MIN",
    "POS_SCALE_FLOOR",
    "POS_SCALE_MIN_M",
    "UNIFORM_DT_TOL",
    "act_numpy",
    "checked_params",
    "random_state_of",
]

#: Default of a deprecated hyperparameter: not given.
DEPRECATED = "deprecated"
#: Relative spread of a demo's sample periods above which ``fit`` refuses it.
UNIFORM_DT_TOL = 1e-2
#: Per-axis position scales are floored at this fraction of the largest one ...
POS_SCALE_FLOOR = 0.1
#: ... and at this length in metres (1 mm), so that noise is never blown up.
POS_SCALE_MIN_M = 1e-3
#: ``ori_scale="auto"``: the log-map coordinates' RMS is floored at this value in rad (a half
#: rotation angle: 0.01 rad is 1.15 degrees of rotation).
ORI_STD_MIN = 0.01
#: Range of a numeric ``ori_scale`` (1/rad): the state's orientation part stays in a range
#: where the MLP's values are finite.
ORI_SCALE_MIN = 1e-6
ORI_SCALE_MAX = 1e6

#: Hyperparameter presets (``NODEPolicy.from_preset``). ``"default"`` is the signature's
#: defaults (sized for a CPU); ``"paper"`` is the configuration the baseline's authors ran.
NODE_PRESETS: dict[str, dict] = {
    "default": {},
    "paper": {
        "hidden_sizes": (1500, 1500, 1500),
        "activation": "elu",
        "time_input": True,
        "window": 20,
        "batch_size": None,
        "n_iter": 50_000,
        "lr": 1e-4,
        "lr_final": 1e-4,
        "method": "dopri5",
        "rtol": 1e-6,
        "atol": 1e-7,
        "ori_scale": 100.0,
        "select": "windows",
        "n_threads": None,
    },
}


def act_numpy(name: str, z: np.ndarray) -> np.ndarray:
    """The activation ``name`` (a key of ``ACTIVATIONS``) applied to ``z`` in numpy."""
    if name == "elu":
        return np.where(z > 0, z, np.expm1(np.minimum(z, 0.0)))
    if name == "tanh":
        return np.tanh(z)
    if name == "relu":
        return np.maximum(z, 0.0)
    if name == "softplus":
        return np.logaddexp(0.0, z)
    if name == "silu":
        return z / (1.0 + np.exp(-z))
    raise AssertionError(name)  # pragma: no cover - names are validated in fit / load


def checked_params(policy) -> dict:
    """Validated hyperparameters of ``policy`` (never written back onto it)."""

    def is_int(v):
        return isinstance(v, Integral) and not isinstance(v, bool)

    def is_pos(v):
        return isinstance(v, Real) and not isinstance(v, bool) and np.isfinite(v) and v > 0

    hs = policy.hidden_sizes
    if isinstance(hs, Integral) or not all(is_int(h) and h >= 1 for h in hs) or not hs:
        raise ValueError(f"hidden_sizes: expected a non-empty tuple of positive ints, got {hs!r}")
    if policy.activation not in ACTIVATIONS:
        raise ValueError(
            f'Invalid activation "{policy.activation}". Must be one of {tuple(ACTIVATIONS)}'
        )
    if policy.select not in SELECT_RULES:
        raise ValueError(f'Invalid select "{policy.select}". Must be one of {SELECT_RULES}')
    methods = ADAPTIVE_METHODS + FIXED_GRID_METHODS
    if policy.method not in methods:
        raise ValueError(f'Invalid method "{policy.method}". Must be one of {methods}')
    for name in ("window",):
        v = getattr(policy, name)
        if not (is_int(v) and v >= 2):
            raise ValueError(f"{name}: expected an int >= 2, got {v!r}")
    if policy.batch_size is not None and not (is_int(policy.batch_size) and policy.batch_size >= 1):
        raise ValueError(f"batch_size: expected an int >= 1 or None, got {policy.batch_size!r}")
    v = policy.n_iter
    if not (is_int(v) and v >= 0):
        raise ValueError(f"n_iter: expected an int >= 0, got {v!r}")
    random_state = random_state_of(policy)
    if not (is_int(policy.eval_every) and policy.eval_every >= 1):
        raise ValueError(f"eval_every: expected an int >= 1, got {policy.eval_every!r}")
    for name in ("lr", "lr_final", "rtol", "atol", "step_size"):
        v = getattr(policy, name)
        if not is_pos(v):
            raise ValueError(f"{name}: expected a finite number > 0, got {v!r}")
    if not (
        (isinstance(policy.ori_scale, str) and policy.ori_scale == "auto")
        or (is_pos(policy.ori_scale) and ORI_SCALE_MIN <= policy.ori_scale <= ORI_SCALE_MAX)
    ):
        raise ValueError(
            f'ori_scale: expected "auto" or a number in [{ORI_SCALE_MIN:g}, {ORI_SCALE_MAX:g}], '
            f"got {policy.ori_scale!r}"
        )
    if policy.max_time_s is not None and not is_pos(policy.max_time_s):
        raise ValueError(f"max_time_s: expected a number > 0 or None, got {policy.max_time_s!r}")
    if policy.n_threads is not None and not (is_int(policy.n_threads) and policy.n_threads >= 1):
        raise ValueError(f"n_threads: expected an int >= 1 or None, got {policy.n_threads!r}")
    for name in ("time_input", "progress"):
        v = getattr(policy, name)
        if not isinstance(v, bool | np.bool_):
            raise ValueError(f"{name}: expected a bool, got {v!r}")
    params = policy.get_params()
    del params["seed"]
    params["random_state"] = random_state
    params["hidden_sizes"] = tuple(int(h) for h in hs)
    params["time_input"] = bool(policy.time_input)
    params["progress"] = bool(policy.progress)
    params["smoothing_window"] = check_smoothing_window(policy.smoothing_window)
    params["align_attractor"] = check_align_attractor(policy.align_attractor)
    return params


def random_state_of(policy, *, warn: bool = True) -> int:
    """The seed of ``policy``: its ``random_state``, or its deprecated ``seed`` when that is
    given (with a ``FutureWarning`` when ``warn``).

    Raises
    ------
    ValueError
        A seed that is not an int >= 0, or both ``seed`` and a different non-default
        ``random_state``.
    """
    name, value = "random_state", policy.random_state
    if not (isinstance(policy.seed, str) and policy.seed == DEPRECATED):
        if warn:
            warnings.warn(
                f"{type(policy).__name__}(seed=...) is deprecated and will be removed in the "
                "next release; use random_state=... instead",
                FutureWarning,
                stacklevel=5,
            )
        if not (isinstance(value, Integral) and not isinstance(value, bool) and value == 0):
            if value != policy.seed:
                raise ValueError(
                    f"seed and random_state: give only random_state (seed is its deprecated "
                    f"name), got seed={policy.seed!r} and random_state={value!r}"
                )
        name, value = "seed", policy.seed
    if not (isinstance(value, Integral) and not isinstance(value, bool) and value >= 0):
        raise ValueError(f"{name}: expected an int >= 0, got {value!r}")
    return int(value)
