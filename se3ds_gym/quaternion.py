"""Unit-quaternion algebra, vectorised over leading batch dimensions.

Every quaternion here is **w, x, y, z** (scalar first), float64, shape ``(..., 4)``, using the
Hamilton product. ``q`` and ``-q`` are the same rotation. The x, y, z, w order of scipy and
robosuite is converted at that boundary only, with :func:`quat_wxyz_from_xyzw` and
:func:`quat_xyzw_from_wxyz`.

Functions trust their inputs (use :mod:`se3ds_gym.validation` at public boundaries).
"""

from __future__ import annotations

import numpy as np

from se3ds_gym.validation import real_array

__all__ = [
    "matrix_from_quat",
    "quat_canonical",
    "quat_conjugate",
    "quat_from_matrix",
    "quat_from_rotvec",
    "quat_make_continuous",
    "quat_multiply",
    "quat_normalize",
    "quat_wxyz_from_xyzw",
    "quat_xyzw_from_wxyz",
    "rotation_angle",
    "rotvec_from_quat",
]


def quat_multiply(q1, q2):
    """Hamilton product ``q1 * q2``.

    Parameters
    ----------
    q1, q2 : array_like, shape (..., 4)
        Quaternions wxyz (broadcast against each other).

    Returns
    -------
    ndarray, shape (..., 4)
        Rotation ``q2`` followed by ``q1`` when both act on vectors in the same frame.

    Examples
    --------
    Two quarter turns about the world x axis make a half turn:

    >>> import numpy as np
    >>> from se3ds_gym import quat_from_rotvec, quat_multiply, rotation_angle
    >>> q_x90 = quat_from_rotvec([np.pi / 2, 0.0, 0.0])  # wxyz
    >>> q_x90.round(4)
    array([0.7071, 0.7071, 0.    , 0.    ])
    >>> round(float(np.degrees(rotation_angle(quat_multiply(q_x90, q_x90)))), 6)
    180.0
    """
    q1 = real_array(q1, "q1")
    q2 = real_array(q2, "q2")
    w1, x1, y1, z1 = np.moveaxis(q1, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q2, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_conjugate(q):
    """Conjugate ``(w, -x, -y, -z)``; the inverse rotation for a unit quaternion."""
    q = real_array(q, "q")
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q):
    """Divide by the norm. Raises ``ValueError`` for a zero quaternion."""
    q = real_array(q, "q")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0.0):
        raise ValueError("quat_normalize: got a zero quaternion, which is not a rotation")
    return q / n


def quat_canonical(q):
    """The representative with ``w >= 0`` (ties at ``w == 0`` broken by the first nonzero of
    x, y, z being positive), so that ``q`` and ``-q`` map to the same array."""
    q = real_array(q, "q")
    w, x, y, z = np.moveaxis(q, -1, 0)
    key = np.where(w != 0, w, np.where(x != 0, x, np.where(y != 0, y, z)))
    return np.where((key < 0)[..., None], -q, q)


def quat_make_continuous(q, axis: int = -2):
    """Remove sign flips along a sequence: flip ``q[i]`` when ``q[i] . q[i-1] < 0``.

    Parameters
    ----------
    q : array_like, shape (..., N, 4)
        Quaternion sequence wxyz.
    axis : int
        Sequence axis (default: the one before the quaternion axis).

    Returns
    -------
    q_fixed : ndarray, same shape
        The first sample keeps its sign; every later sample is on the side of its predecessor.
    n_flips : int
        Number of sign changes that were removed (summed over batch dimensions).
    """
    q = np.moveaxis(real_array(q, "q"), axis, -2)
    if q.shape[-2] < 2:
        return np.moveaxis(q.copy(), -2, axis), 0
    dots = np.sum(q[..., 1:, :] * q[..., :-1, :], axis=-1)
    flip = dots < 0.0
    n_flips = int(np.count_nonzero(flip))
    sign = np.cumprod(np.where(flip, -1.0, 1.0), axis=-1)
    sign = np.concatenate([np.ones((*sign.shape[:-1], 1)), sign], axis=-1)
    return np.moveaxis(q * sign[..., None], -2, axis), n_flips


def quat_wxyz_from_xyzw(q_xyzw):
    """Reorder x, y, z, w (scipy, robosuite, MuJoCo's ``mju`` helpers excepted) to w, x, y, z.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> from se3ds_gym import quat_wxyz_from_xyzw
    >>> q_xyzw = Rotation.from_euler("z", 90, degrees=True).as_quat()  # scipy: x, y, z, w
    >>> quat_wxyz_from_xyzw(q_xyzw).round(4)
    array([0.7071, 0.    , 0.    , 0.7071])
    """
    q = real_array(q_xyzw, "q_xyzw")
    return q[..., [3, 0, 1, 2]]


def quat_xyzw_from_wxyz(q_wxyz):
    """Reorder w, x, y, z to x, y, z, w (scipy, robosuite)."""
    q = real_array(q_wxyz, "q_wxyz")
    return q[..., [1, 2, 3, 0]]


def matrix_from_quat(q):
    """Rotation matrix ``R`` (..., 3, 3) of unit quaternions (..., 4) wxyz.

    ``v_world = R v_body``.
    """
    q = real_array(q, "q")
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    r = np.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        axis=-1,
    )  # fmt: skip
    return r.reshape((*q.shape[:-1], 3, 3))


def quat_from_matrix(R):
    """Unit quaternion (..., 4) wxyz, canonical sign (``w >= 0``), of rotation matrices (..., 3, 3).

    Uses the largest of the four diagonal combinations (Shepperd's method) for accuracy at every
    angle, including rotations by pi.
    """
    R = real_array(R, "R")
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = np.stack([tr, m00, m11, m22], axis=-1)
    best = np.argmax(cands, axis=-1)
    out = np.empty((*R.shape[:-2], 4))
    # Case 0: w largest.
    s = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2.0
    q0 = np.stack(
        [0.25 * s, (R[..., 2, 1] - R[..., 1, 2]) / s, (R[..., 0, 2] - R[..., 2, 0]) / s,
         (R[..., 1, 0] - R[..., 0, 1]) / s], axis=-1)  # fmt: skip
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-300)) * 2.0
    q1 = np.stack(
        [(R[..., 2, 1] - R[..., 1, 2]) / s, 0.25 * s, (R[..., 0, 1] + R[..., 1, 0]) / s,
         (R[..., 0, 2] + R[..., 2, 0]) / s], axis=-1)  # fmt: skip
    s = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 1e-300)) * 2.0
    q2 = np.stack(
        [(R[..., 0, 2] - R[..., 2, 0]) / s, (R[..., 0, 1] + R[..., 1, 0]) / s, 0.25 * s,
         (R[..., 1, 2] + R[..., 2, 1]) / s], axis=-1)  # fmt: skip
    s = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 1e-300)) * 2.0
    q3 = np.stack(
        [(R[..., 1, 0] - R[..., 0, 1]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s,
         (R[..., 1, 2] + R[..., 2, 1]) / s, 0.25 * s], axis=-1)  # fmt: skip
    for k, qk in enumerate((q0, q1, q2, q3)):
        sel = best == k
        out[sel] = qk[sel]
    return quat_canonical(quat_normalize(out))


def quat_from_rotvec(rotvec):
    """Unit quaternion (..., 4) wxyz of rotation vectors (..., 3) (axis * angle, rad).

    Exact and finite at zero angle (uses ``sin(a/2)/a`` through ``np.sinc``).
    """
    r = real_array(rotvec, "rotvec")
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    # sin(angle/2)/angle = 0.5 * sinc(angle / (2 pi)) with numpy's normalised sinc.
    k = 0.5 * np.sinc(angle / (2.0 * np.pi))
    return np.concatenate([np.cos(0.5 * angle), k * r], axis=-1)


def rotvec_from_quat(q):
    """Rotation vector (..., 3) (axis * angle, rad, angle in [0, pi]) of unit quaternions wxyz.

    ``q`` and ``-q`` give the same vector (the shorter rotation). Finite and accurate at angle 0
    (series expansion) and at angle pi.
    """
    q = quat_canonical(q)
    w = q[..., :1]
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    # angle = 2 atan2(s, w); rotvec = v * angle / s.  For small s: angle/s = (2/w)(1 - s^2/(3w^2)).
    # Unit norm makes w ~ 1 wherever s is small, so the series branch never divides by ~0.
    small = s < 1e-8
    safe_s = np.where(small, 1.0, s)
    safe_w = np.where(small, w, 1.0)
    factor = np.where(
        small,
        2.0 / safe_w * (1.0 - s * s / (3.0 * safe_w * safe_w)),
        2.0 * np.arctan2(s, w) / safe_s,
    )
    return v * factor


def rotation_angle(q):
    """Rotation angle (...,) in rad, in [0, pi], of unit quaternions wxyz (sign-invariant)."""
    q = real_array(q, "q")
    s = np.linalg.norm(q[..., 1:], axis=-1)
    return 2.0 * np.arctan2(s, np.abs(q[..., 0]))
