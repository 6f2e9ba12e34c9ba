"""Boundary checks shared by every public function and estimator.

Each helper converts to float64, checks shape and finiteness, and raises ``ValueError`` naming
the argument, the expected shape and the actual one. Inside the package, data that passed these
checks is trusted. The checks of lists of demonstrations
(:func:`se3ds_gym.demonstration.check_demos`, :func:`~se3ds_gym.demonstration.check_motion`)
are beside the class they check, which uses these.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from se3ds_gym import errors

__all__ = [
    "QUAT_NORM_TOL",
    "check_array",
    "check_is_fitted",
    "check_pose_batch",
    "check_quat_wxyz",
    "real_array",
]

#: Largest deviation of a quaternion's norm from 1 that is renormalised instead of rejected.
QUAT_NORM_TOL = 1e-3


#: Array dtype kinds that are not real numbers, by what numpy would silently do with them as
#: float64 (read True as 1.0, drop imaginary parts, parse "1.5" or b"1.5", call float()).
_NOT_REAL = {
    "b": "booleans",
    "c": "complex numbers",
    "U": "strings",
    "S": "bytes",
    "O": "Python objects (an object array)",
    "V": "raw or structured records",
    "M": "datetimes",
    "m": "timedeltas",
}


def _not_real(x) -> str | None:
    """What ``x`` holds if it is not an array (or array-like) of real numbers, else None."""
    if isinstance(x, bytes | bytearray | memoryview):
        return "bytes"
    kind = getattr(getattr(x, "dtype", None), "kind", None)
    if kind is None and isinstance(x, list | tuple | complex | bool | str | np.generic):
        try:
            kind = np.asarray(x).dtype.kind
        except (TypeError, ValueError):
            kind = None  # ragged: refused by the float conversion
    return _NOT_REAL.get(kind) if isinstance(kind, str) else None


def real_array(x, name: str) -> np.ndarray:
    """``x`` as a float64 array (no copy when it is one), refusing what is not real numbers.

    The conversion of the math functions (:mod:`se3ds_gym.quaternion`, :mod:`se3ds_gym.s3`,
    :mod:`se3ds_gym.kinematics`): no shape or finiteness check (see :func:`check_array`).

    Raises
    ------
    ValueError
        Booleans, complex numbers, strings, bytes, object arrays, records, datetimes, or
        anything numpy cannot read as float64.
    """
    if type(x) is np.ndarray and x.dtype == np.float64:
        return x
    what = _not_real(x)
    if what is not None:
        raise ValueError(f"{name}: expected a numeric array of real numbers, got {what}")
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric array, got {type(x).__name__}") from exc


def check_array(x, name: str, shape: tuple[int | None, ...], *, allow_batch: bool = False):
    """Return ``x`` as a finite float64 array of the given trailing shape.

    Parameters
    ----------
    x : array_like
        Input.
    name : str
        Argument name used in error messages.
    shape : tuple of int or None
        Expected shape; ``None`` entries match any size. With ``allow_batch`` it is the shape of
        the trailing dimensions and any number of leading batch dimensions is accepted.
    allow_batch : bool
        Accept leading batch dimensions.

    Raises
    ------
    ValueError
        Wrong shape, not real numbers (booleans, complex numbers, strings, bytes, object
        arrays, records, datetimes), NaN or inf.
    """
    arr = real_array(x, name)
    want = "(..., " + ", ".join("N" if s is None else str(s) for s in shape) + ")"
    if not allow_batch:
        want = want.replace("..., ", "")
    nd = len(shape)
    ok = arr.ndim >= nd if allow_batch else arr.ndim == nd
    if ok:
        trailing = arr.shape[arr.ndim - nd :]
        ok = all(s is None or s == a for s, a in zip(shape, trailing, strict=True))
    if not ok:
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name}: contains {bad} non-finite value(s) (NaN or inf)")
    return arr


def check_quat_wxyz(q, name: str = "quat", *, tol: float = QUAT_NORM_TOL):
    """Return ``q`` (..., 4) wxyz as float64, renormalised if within ``tol`` of unit norm.

    Raises
    ------
    ValueError
        Wrong shape, non-finite, or a norm further than ``tol`` from 1 (the message gives the
        worst norm; a near-zero norm usually means the array is not a quaternion at all).
    """
    arr = check_array(q, name, (4,), allow_batch=True)
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    err = np.abs(norm - 1.0)
    if np.any(err > tol):
        worst = float(norm.reshape(-1)[np.argmax(err.reshape(-1))])
        raise ValueError(
            f"{name}: expected unit quaternions (w, x, y, z) with |norm - 1| <= {tol:g}, "
            f"got a norm of {worst:.6g}"
        )
    return arr / norm


def check_pose_batch(pos, quat, *, pos_name: str = "pos", quat_name: str = "quat"):
    """Validate one state ((3,), (4,)) or a batch ((B, 3), (B, 4)) of poses.

    Returns
    -------
    pos : ndarray, shape (B, 3)
    quat : ndarray, shape (B, 4), unit wxyz
    single : bool
        True when the input was a single state (callers squeeze their outputs back).
    """
    single = np.ndim(pos) == 1
    shape_p = (3,) if single else (None, 3)
    shape_q = (4,) if single else (None, 4)
    p = check_array(pos, pos_name, shape_p)
    q = check_array(quat, quat_name, shape_q)
    q = check_quat_wxyz(q, quat_name)
    if single:
        return p[None], q[None], True
    if p.shape[0] != q.shape[0]:
        raise ValueError(
            f"{pos_name} and {quat_name}: batch sizes differ ({p.shape[0]} vs {q.shape[0]})"
        )
    return p, q, False


def check_is_fitted(estimator, attributes: Sequence[str]) -> None:
    """Raise :class:`se3ds_gym.errors.NotFittedError` unless ``estimator`` has every one of
    ``attributes`` (the learned state its methods use), as set by its ``fit`` or ``load``.

    The one fitted-ness check of the package's estimators; the message names the class and
    how to fit it (``fit(demos)``, or ``Class.load(path)`` for a class that has ``load``).
    """
    if all(hasattr(estimator, a) for a in attributes):
        return
    cls = type(estimator).__name__
    how = "fit(demos)" + (
        f" or {cls}.load(path)" if callable(getattr(estimator, "load", None)) else ""
    )
    raise errors.NotFittedError(f"This {cls} instance is not fitted yet; call {how} first")
