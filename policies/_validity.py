"""What a loaded model file must describe: a valid mixture and certified stable systems.

A model file is not trusted, so :func:`check_loaded_model` re-checks on the loaded arrays what
``fit`` guaranteed, and refuses the file (:class:`se3ds_gym.ModelFileError` naming the check)
otherwise:

- the hyperparameters in the header pass the estimator's own validation;
- ``time_scale`` and ``dt`` are finite and positive, ``pos_unit`` is a known unit;
- mixture weights are positive and sum to one, every covariance is symmetric positive definite
  (Cholesky), the quaternion means and the attractor are unit quaternions, ``pos_bounds`` is
  ordered;
- per modelled block, ``P`` is symmetric positive definite and the stability certificate holds
  for every component: ``A_k^T P + P A_k + r P < 0`` with ``r = stability_margin / T`` (half the
  margin the fit imposes, the tolerance of the fit's own certificate, see :mod:`policies._sdp`),
  and one explicit Euler step of ``dt`` decreases ``V`` (``|I + dt B_k|_2 < 1``).
"""

from __future__ import annotations

import numpy as np

from policies._sdp import _step_norms
from se3ds_gym.demonstration import POS_UNITS
from se3ds_gym.errors import ModelFileError

__all__ = ["check_loaded_model"]

#: Largest ``|norm - 1|`` of a stored unit quaternion (the fit stores them normalised).
UNIT_TOL = 1e-6
#: Relative asymmetry allowed in a stored symmetric matrix.
SYMMETRY_TOL = 1e-9


def _fail(path, what: str):
    raise ModelFileError(f"{path}: {what}")


def _spd(path, name: str, m: np.ndarray) -> None:
    scale = max(float(np.max(np.abs(m))), np.finfo(float).tiny)
    if float(np.max(np.abs(m - m.T))) > SYMMETRY_TOL * scale:
        _fail(path, f"{name} is not symmetric")
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        _fail(path, f"{name} is not positive definite (Cholesky failed)")


def _positive_scalar(path, name: str, value) -> None:
    if not (np.isfinite(value) and value > 0):
        _fail(path, f"{name} must be a finite number > 0, got {value!r}")


def _unit(path, name: str, q: np.ndarray) -> None:
    norm = np.linalg.norm(q, axis=-1)
    bad = np.abs(norm - 1.0) > UNIT_TOL
    if np.any(bad):
        worst = float(np.atleast_1d(norm)[np.argmax(np.atleast_1d(np.abs(norm - 1.0)))])
        _fail(path, f"{name} must be unit quaternions (w, x, y, z), got a norm of {worst:.6g}")


def check_loaded_model(model, path) -> None:
    """Refuse a loaded :class:`policies._base.GatedLPVDS` that is not a valid, stable model.

    Raises
    ------
    se3ds_gym.ModelFileError
        The first check (module docstring) that fails, by name.
    """
    try:
        h = model.check_params()
    except (TypeError, ValueError) as exc:
        _fail(path, f"invalid hyperparameters ({exc})")
    _positive_scalar(path, "time_scale", model.time_scale_)
    _positive_scalar(path, "dt", model.dt_)
    if model.pos_unit_ not in POS_UNITS:
        _fail(path, f"pos_unit must be one of {sorted(POS_UNITS)}, got {model.pos_unit_!r}")
    if not isinstance(model.n_components_, int) or model.n_components_ < 1:
        _fail(path, f"n_components must be >= 1, got {model.n_components_!r}")
    mix = model.mixture_
    if not np.isclose(np.sum(mix.weights), 1.0) or np.any(mix.weights <= 0):
        _fail(path, "mixture weights must be positive and sum to one")
    for k, cov in enumerate(mix.covariances):
        _spd(path, f"covariances[{k}]", cov)
    lo, hi = model.pos_bounds_
    if np.any(lo > hi):
        _fail(path, "pos_bounds must hold the lower corner first (lower <= upper)")
    _unit(path, "attractor_quat", model.attractor_quat_)
    if model._HAS_QUAT:
        _unit(path, "means_quat", mix.means_quat)
    margin = h["stability_margin"]
    step = model.dt_ / model.time_scale_
    for block, suffix in (("position", "pos"), ("orientation", "quat")):
        if block not in model._blocks():
            continue
        p = getattr(model, f"P_{suffix}_")
        _spd(path, f"P_{suffix}", p)
        # time in units of T, as the fit certifies it
        a_n = getattr(model, f"A_{suffix}_") * model.time_scale_
        sym = np.swapaxes(a_n, 1, 2) @ p + p @ a_n
        for k, s in enumerate(sym):
            worst = float(np.linalg.eigvalsh(s + margin * p).max())
            if not worst < 0.0:
                _fail(
                    path,
                    f"A_{suffix}[{k}] fails the stability certificate A^T P + P A <= -r P "
                    f"(r = stability_margin / T; largest eigenvalue of A^T P + P A + r P is "
                    f"{worst / model.time_scale_:.3g} 1/s, must be < 0)",
                )
        norms = _step_norms(a_n, p, step)
        if not np.all(norms < 1.0):
            k = int(np.argmax(norms))
            _fail(
                path,
                f"A_{suffix}[{k}] fails the step certificate: one explicit Euler step of dt "
                f"does not decrease V (|I + dt B| = {norms[k]:.6g}, must be < 1)",
            )
