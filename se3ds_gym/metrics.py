"""Trajectory metrics, as the RoboTasks9 baseline's authors define them.

Angles: a name with ``half_angle`` (and the quaternion errors below, as the authors define
them) is ``arccos(|q_ref . q|)``, half the relative rotation angle;
:func:`se3ds_gym.rotation_angle` and the scenarios' ``angle_offset_deg`` are full rotation
angles. ``2 * quat_half_angle_error(a, b)`` is the angle of the rotation from ``a`` to ``b``.

- :func:`quat_half_angle_error`: per sample ``arccos(|q_ref . q|)`` (rad).
- :func:`dtw_distance`: dynamic time warping on positions with Euclidean cost,
  ``D[i, j] = |a_i - b_j| + min(D[i-1, j], D[i, j-1], D[i-1, j-1])``, result ``D[n, m]`` (not
  divided by the length), in the positions' unit.
- :func:`quat_error`: mean over time-aligned samples of ``arccos(|q_ref . q|)`` (half the
  rotation angle, rad); ``q`` and ``-q`` score the same.
- :func:`quat_error_dtw`: the same angle averaged along the DTW alignment path of the positions,
  which does not penalise a reproduction that follows the path at a different speed.
- :func:`final_pos_error`, :func:`final_quat_error`: distance of a trajectory's last pose to an
  attractor (position unit; rad, with the quaternion error's ``arccos(|q_att . q|)``).
- :func:`time_to_converge`: the first time from which a trajectory stays within tolerances of
  the attractor.

Pure functions; DTW runs in a numba kernel (its speed: BENCHMARKS.md).
"""

from __future__ import annotations

import numba
import numpy as np

from se3ds_gym.validation import check_array, check_quat_wxyz

__all__ = [
    "dtw_distance",
    "dtw_path",
    "final_pos_error",
    "final_quat_error",
    "quat_error",
    "quat_error_dtw",
    "quat_half_angle_error",
    "time_to_converge",
]


@numba.njit(cache=True)
def _dtw_matrix(a, b):  # pragma: no cover - compiled
    n, m = a.shape[0], b.shape[0]
    d = np.full((n + 1, m + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = 0.0
            for k in range(a.shape[1]):
                diff = a[i - 1, k] - b[j - 1, k]
                c += diff * diff
            c = np.sqrt(c)
            best = d[i - 1, j]
            if d[i, j - 1] < best:
                best = d[i, j - 1]
            if d[i - 1, j - 1] < best:
                best = d[i - 1, j - 1]
            d[i, j] = c + best
    return d


@numba.njit(cache=True)
def _dtw_value(a, b):  # pragma: no cover - compiled
    n, m = a.shape[0], b.shape[0]
    prev = np.full(m + 1, np.inf)
    cur = np.full(m + 1, np.inf)
    prev[0] = 0.0
    for i in range(1, n + 1):
        cur[0] = np.inf
        for j in range(1, m + 1):
            c = 0.0
            for k in range(a.shape[1]):
                diff = a[i - 1, k] - b[j - 1, k]
                c += diff * diff
            c = np.sqrt(c)
            best = prev[j]
            if cur[j - 1] < best:
                best = cur[j - 1]
            if prev[j - 1] < best:
                best = prev[j - 1]
            cur[j] = c + best
        prev, cur = cur, prev
    return prev[m]


@numba.njit(cache=True)
def _backtrack(d):  # pragma: no cover - compiled
    i, j = d.shape[0] - 1, d.shape[1] - 1
    out = np.empty((i + j, 2), dtype=np.int64)
    n = 0
    while i > 0 and j > 0:
        out[n, 0] = i - 1
        out[n, 1] = j - 1
        n += 1
        diag, up, left = d[i - 1, j - 1], d[i - 1, j], d[i, j - 1]
        if diag <= up and diag <= left:
            i -= 1
            j -= 1
        elif up <= left:
            i -= 1
        else:
            j -= 1
    return out[:n][::-1].copy()


def _check_traj(a, name):
    a = check_array(a, name, (None, None))
    if a.shape[0] == 0:
        raise ValueError(f"{name}: expected at least one sample, got shape {a.shape}")
    return np.ascontiguousarray(a)


def dtw_distance(traj_ref, traj):
    """DTW distance between two position trajectories (unit of the positions).

    Parameters
    ----------
    traj_ref : array_like, shape (N, D)
    traj : array_like, shape (M, D)

    Examples
    --------
    A path traversed at another speed is at distance zero; a shifted one is not:

    >>> import numpy as np
    >>> from se3ds_gym import dtw_distance
    >>> a = np.linspace([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 11)  # (11, 3)
    >>> b = np.repeat(a, 2, axis=0)  # (22, 3): each sample twice
    >>> dtw_distance(a, b)
    0.0
    >>> round(dtw_distance(a, a + [0.0, 0.1, 0.0]), 6)  # 11 matched pairs, 0.1 apart
    1.1
    """
    a = _check_traj(traj_ref, "traj_ref")
    b = _check_traj(traj, "traj")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"traj_ref and traj: dimensions differ ({a.shape[1]} vs {b.shape[1]})")
    return float(_dtw_value(a, b))


def dtw_path(traj_ref, traj):
    """Optimal DTW alignment: ``(distance, path)`` with ``path`` (L, 2) int index pairs
    ``(i into traj_ref, j into traj)`` from ``(0, 0)`` to ``(N-1, M-1)``."""
    a = _check_traj(traj_ref, "traj_ref")
    b = _check_traj(traj, "traj")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"traj_ref and traj: dimensions differ ({a.shape[1]} vs {b.shape[1]})")
    d = _dtw_matrix(a, b)
    return float(d[-1, -1]), _backtrack(d)


def quat_half_angle_error(q_ref, q):
    """Half the angle of the rotation between ``q_ref`` and ``q``, per sample, in rad.

    ``arccos(|q_ref . q|)``, in [0, pi/2], the same for ``q`` and ``-q``; twice it is the
    full rotation angle (:func:`se3ds_gym.rotation_angle` of ``q q_ref^-1``).

    Parameters
    ----------
    q_ref, q : array_like, shape (..., 4)
        Unit quaternions wxyz (broadcast against each other).

    Returns
    -------
    ndarray, shape (...,)
    """
    q_ref = check_quat_wxyz(q_ref, "q_ref")
    q = check_quat_wxyz(q, "q")
    return np.arccos(np.clip(np.abs(np.sum(q_ref * q, axis=-1)), 0.0, 1.0))


def quat_error(q_ref, q):
    """Mean time-aligned quaternion error (rad) between two sequences of shape (N, 4)."""
    q_ref = check_quat_wxyz(q_ref, "q_ref")
    q = check_quat_wxyz(q, "q")
    if q_ref.ndim != 2 or q_ref.shape != q.shape:
        raise ValueError(
            f"q_ref and q: expected two (N, 4) sequences of equal length, got {q_ref.shape} "
            f"and {q.shape}"
        )
    return float(np.mean(quat_half_angle_error(q_ref, q)))


def quat_error_dtw(pos_ref, q_ref, pos, q, *, path=None):
    """Mean quaternion error (rad) along the DTW alignment path of the positions.

    Parameters
    ----------
    pos_ref : array_like, shape (N, 3)
    q_ref : array_like, shape (N, 4)
        Reference positions and orientations (wxyz).
    pos : array_like, shape (M, 3)
    q : array_like, shape (M, 4)
        Reproduction.
    path : array_like of int, shape (L, 2), optional
        The alignment of :func:`dtw_path` (``pos_ref``, ``pos``) if already computed.
    """
    q_ref = check_quat_wxyz(q_ref, "q_ref")
    q = check_quat_wxyz(q, "q")
    if q_ref.shape[0] != np.shape(pos_ref)[0] or q.shape[0] != np.shape(pos)[0]:
        raise ValueError("quat_error_dtw: each orientation sequence must match its positions")
    if path is None:
        _, path = dtw_path(pos_ref, pos)
    else:
        path = np.asarray(path)
        n, m = q_ref.shape[0], q.shape[0]
        if (
            path.ndim != 2
            or path.shape[1] != 2
            or not np.issubdtype(path.dtype, np.integer)
            or tuple(path[0]) != (0, 0)
            or tuple(path[-1]) != (n - 1, m - 1)
        ):
            raise ValueError(
                f"path: expected integer index pairs (L, 2) from (0, 0) to ({n - 1}, {m - 1})"
            )
    return float(np.mean(quat_half_angle_error(q_ref[path[:, 0]], q[path[:, 1]])))


def final_pos_error(pos, pos_att) -> float:
    """Distance ``|pos[-1] - pos_att|`` of a trajectory's last position to the attractor.

    Parameters
    ----------
    pos : array_like, shape (N, 3)
        Positions (any unit; the result is in the same unit).
    pos_att : array_like, shape (3,)
        Attractor position, same unit and frame.
    """
    pos = _check_traj(pos, "pos")
    pos_att = check_array(pos_att, "pos_att", (pos.shape[1],))
    return float(np.linalg.norm(pos[-1] - pos_att))


def final_quat_error(quat, quat_att) -> float:
    """``arccos(|quat_att . quat[-1]|)`` (rad) of a trajectory's last orientation.

    Parameters
    ----------
    quat : array_like, shape (N, 4)
        Orientations wxyz.
    quat_att : array_like, shape (4,)
        Attractor orientation wxyz (either sign).
    """
    quat = check_quat_wxyz(quat, "quat")
    if quat.ndim != 2 or quat.shape[0] == 0:
        raise ValueError(f"quat: expected shape (N, 4) with N >= 1, got {quat.shape}")
    q_att = check_quat_wxyz(check_array(quat_att, "quat_att", (4,)), "quat_att")
    return float(quat_half_angle_error(q_att, quat[-1]))


def time_to_converge(t, pos, quat, pos_att, quat_att, *, pos_tol: float, quat_tol: float):
    """First time from which the trajectory stays within tolerance of the attractor.

    Sample ``k`` is converged when ``|pos[k] - pos_att| <= pos_tol`` and
    ``arccos(|quat_att . quat[k]|) <= quat_tol``. The result is ``t[k] - t[0]`` for the
    smallest ``k`` such that every sample from ``k`` on is converged, or NaN when the last
    sample is not (the trajectory has not converged within its duration).

    Parameters
    ----------
    t : array_like, shape (N,)
        Times in s.
    pos : array_like, shape (N, 3)
        Positions.
    quat : array_like, shape (N, 4)
        Orientations wxyz.
    pos_att : array_like, shape (3,)
        Attractor position (unit of ``pos``).
    quat_att : array_like, shape (4,)
        Attractor orientation wxyz.
    pos_tol : float
        Position tolerance (unit of ``pos``, >= 0).
    quat_tol : float
        Orientation tolerance in rad (>= 0), on the half-angle ``arccos(|q_att . q|)``.

    Returns
    -------
    float
        Time in s, or NaN.
    """
    t = check_array(t, "t", (None,))
    pos = check_array(pos, "pos", (t.shape[0], 3))
    quat = check_quat_wxyz(check_array(quat, "quat", (t.shape[0], 4)), "quat")
    pos_att = check_array(pos_att, "pos_att", (3,))
    q_att = check_quat_wxyz(check_array(quat_att, "quat_att", (4,)), "quat_att")
    if t.shape[0] == 0:
        raise ValueError("t: expected at least one sample, got shape (0,)")
    for name, tol in (("pos_tol", pos_tol), ("quat_tol", quat_tol)):
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {tol}")
    ok = (np.linalg.norm(pos - pos_att, axis=1) <= pos_tol) & (
        quat_half_angle_error(q_att, quat) <= quat_tol
    )
    if not ok[-1]:
        return float("nan")
    bad = np.flatnonzero(~ok)
    k = 0 if bad.size == 0 else int(bad[-1]) + 1
    return float(t[k] - t[0])
