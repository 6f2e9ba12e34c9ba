"""After a model is built from a checked file: its twist must be finite far beyond its demos."""

from __future__ import annotations

import numpy as np

from se3ds_gym.errors import ModelFileError

__all__ = ["check_finite_predictions"]


def check_finite_predictions(
    predict,
    pos_bounds,
    path,
    *,
    scale: float = 100.0,
    n_states: int = 256,
    seed: int = 0,
    what: str = "the model",
) -> None:
    """Refuse a loaded model whose twist is not finite on a sample of the demos' box scaled by
    ``scale`` about its centre (with any orientation).

    Parameters
    ----------
    predict : callable
        ``predict(pos (B, 3), quat (B, 4) wxyz) -> (lin_vel (B, 3), ang_vel (B, 3))``.
    pos_bounds : ndarray, shape (2, 3)
        Lower and upper corner of the demos' positions (demo units).
    path : str or Path
        The file, for the message.
    scale : float
        Scale of the box about its centre.
    n_states : int
        Random states drawn (seeded with ``seed``), besides the centre and the 8 corners.
    what : str
        The model, for the message (e.g. a component's ``CheckedFile.where()``).

    Raises
    ------
    ModelFileError
        A non-finite twist, with the pose, or an arithmetic error raised by ``predict``.
    """
    lo, hi = np.asarray(pos_bounds, dtype=np.float64)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    half = np.maximum(half, 1e-3 * half.max()) if half.max() > 0 else np.ones(3)
    half = scale * half
    rng = np.random.default_rng(seed)
    signs = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)]) * 2.0 - 1.0
    pos = np.concatenate([centre[None], centre + signs * half,
                          centre + rng.uniform(-1.0, 1.0, (n_states, 3)) * half])  # fmt: skip
    quat = rng.normal(size=(pos.shape[0], 4))
    quat[0] = [1.0, 0.0, 0.0, 0.0]
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    with np.errstate(all="ignore"):
        try:
            lin, ang = predict(pos, quat)
        except ArithmeticError as exc:  # a compiled kernel's division by an underflowed value
            raise ModelFileError(
                f"{path}: {what} predicts a twist that cannot be computed on the demos' box "
                f"scaled by {scale:g} ({type(exc).__name__}: {exc}): the file holds values "
                "outside the range the model computes in"
            ) from None
    bad = ~(np.all(np.isfinite(lin), axis=1) & np.all(np.isfinite(ang), axis=1))
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ModelFileError(
            f"{path}: {what} predicts a twist that is not finite at pos {pos[i].tolist()} quat "
            f"{quat[i].round(6).tolist()} (in the demos' box scaled by {scale:g}): the file "
            "holds values outside the range the model computes in"
        )
