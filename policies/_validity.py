"""What a loaded model file must describe beyond its schema: certified stable systems.

A model file is not trusted. Its schema (:meth:`policies._persistence.ModelFileMixin.file_schema`)
checks every value on its own (ranges, unit quaternions, symmetric positive definite covariances
and ``P``, an ordered box, weights summing to one, the hyperparameters); :func:`check_loaded_model`
then re-checks on the loaded systems what ``fit`` certified, and refuses the file
(:class:`se3ds_gym.ModelFileError` naming the member or field) otherwise:

- ``stability_margin`` is below ``4/3 T / dt``, as ``fit`` requires;
- per modelled block, the stability certificate holds for every component,
  ``A_k^T P + P A_k + r P < 0`` with ``r = stability_margin / T`` (half the margin the fit
  imposes, the tolerance of the fit's own certificate, see :mod:`policies._sdp`), and one
  explicit Euler step of ``dt`` decreases ``V`` (``|I + dt B_k|_2 < 1``).
"""

from __future__ import annotations

import numpy as np

from policies._sdp import MAX_MARGIN_STEP, _step_norms
from se3ds_gym.errors import ModelFileError
from se3ds_gym.model_schema import CheckedFile

__all__ = ["check_loaded_model"]


def check_loaded_model(model, checked: CheckedFile) -> None:
    """Refuse a :class:`policies._base.GatedLPVDS` loaded from ``checked`` (the file or
    component it was built from, for the path and the names) whose systems are not certified
    stable.

    Raises
    ------
    se3ds_gym.ModelFileError
        The first component that fails, by member name.
    """
    path = checked.path
    margin = model.check_params()["stability_margin"]
    step = model.dt_ / model.time_scale_
    if not margin < MAX_MARGIN_STEP / step:  # as the fit refuses it
        raise ModelFileError(
            f"{path}: the hyperparameter stability_margin = {margin:g} in "
            f"{checked.field_label('params')} must be < {MAX_MARGIN_STEP:.4g} T / dt = "
            f"{MAX_MARGIN_STEP / step:.4g} (T: {checked.field_label('time_scale')}, dt: "
            f"{checked.field_label('dt')}), the fastest decay one explicit Euler step can follow"
        )
    for block, suffix in (("position", "pos"), ("orientation", "quat")):
        if block not in model._blocks():
            continue
        p = getattr(model, f"P_{suffix}_")
        # time in units of T, as the fit certifies it
        a_n = getattr(model, f"A_{suffix}_") * model.time_scale_
        sym = np.swapaxes(a_n, 1, 2) @ p + p @ a_n
        name = checked.prefix + f"A_{suffix}"
        for k, s in enumerate(sym):
            worst = float(np.linalg.eigvalsh(s + margin * p).max())
            if not worst < 0.0:
                raise ModelFileError(
                    f"{path}: {name}[{k}] fails the stability certificate A^T P + P A <= -r P "
                    f"(r = stability_margin / T; largest eigenvalue of A^T P + P A + r P is "
                    f"{worst / model.time_scale_:.3g} 1/s, must be < 0)"
                )
        norms = _step_norms(a_n, p, step)
        if not np.all(norms < 1.0):
            k = int(np.argmax(norms))
            raise ModelFileError(
                f"{path}: {name}[{k}] fails the step certificate: one explicit Euler step of dt "
                f"does not decrease V (|I + dt B| = {norms[k]:.6g}, must be < 1)"
            )
