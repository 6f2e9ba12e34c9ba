"""The prior flow of :class:`policies.CLFSE3DS` (``prior=SE3LPVDSPrior(...)``): an
:class:`policies.SE3LPVDS` fitted to the same demonstrations, plus a wide regression of what it
misses (:mod:`policies.clf.wide`), evaluated in the regression's coordinates
``z = [p - p*, w chart(q)]``.

The narrow kernel regression then models only what the prior misses (the demonstrated velocity
minus the prior's at each sample), and that residual fades with the distance to the samples, so
that away from the demonstrations the policy follows the prior's smooth, offset-preserving flow
instead of being pulled onto the nearest demonstration.
"""

from __future__ import annotations

import numbers

import numpy as np
from sklearn.base import BaseEstimator

from policies.se3_lpvds import SE3LPVDS

__all__ = ["SE3LPVDSPrior", "check_flow_attractor", "fit_flow", "flow_velocity"]


class SE3LPVDSPrior(BaseEstimator):
    """The prior flow of :class:`policies.CLFSE3DS`.

    An :class:`policies.SE3LPVDS` (without a convergence horizon: the CLF correction bounds the
    whole policy's time) fitted to the same demonstrations with the CLFSE3DS's preparation
    options and seed, plus, unless ``wide_bandwidth`` is None, a wide kernel regression of its
    residual, kept where neighbouring demonstrations agree on it and damped where they cancel
    (:mod:`policies.clf.wide`).

    Parameters
    ----------
    wide_bandwidth : "auto", float or None
        Bandwidth of the wide regression as a fraction of the demos' extent; ``"auto"`` chooses
        it (with the orientation scale, when that is ``"auto"``) by leave-one-demo-out
        cross-validation on the demos (:mod:`policies.clf.selection`); None: no wide regression.
    agreement_power : float
        Exponent of the wide regression's agreement factor (0: no damping).
    max_wide_samples : int
        Largest number of samples of the wide regression (evenly strided).
    """

    def __init__(self, *, wide_bandwidth="auto", agreement_power=0.5, max_wide_samples=600):
        self.wide_bandwidth = wide_bandwidth
        self.agreement_power = agreement_power
        self.max_wide_samples = max_wide_samples

    def check_params(self) -> dict:
        """The validated parameters; ValueError names an invalid one."""
        wb = self.wide_bandwidth
        if not (wb is None or wb == "auto"):
            if isinstance(wb, bool) or not isinstance(wb, numbers.Real) or not 0 < wb < np.inf:
                raise ValueError(
                    f'prior.wide_bandwidth: expected "auto", None or a finite number > 0 '
                    f"(a fraction of the demos' extent), got {wb!r}"
                )
            wb = float(wb)
        ap = self.agreement_power
        if isinstance(ap, bool) or not isinstance(ap, numbers.Real) or not 0 <= ap < np.inf:
            raise ValueError(f"prior.agreement_power: expected a finite number >= 0, got {ap!r}")
        ms = self.max_wide_samples
        if isinstance(ms, bool) or not isinstance(ms, numbers.Integral) or ms < 1:
            raise ValueError(f"prior.max_wide_samples: expected an int >= 1, got {ms!r}")
        return {"wide_bandwidth": wb, "agreement_power": float(ap), "max_wide_samples": int(ms)}


def fit_flow(demos, *, smoothing_window, align_attractor, random_state, attractor) -> SE3LPVDS:
    """The prior's SE3LPVDS, fitted on ``demos`` with the CLFSE3DS's preparation options.

    Raises
    ------
    ValueError
        Its attractor differs from ``attractor`` (``(p*, q*)``), which it must share for
        ``f(0) = 0``.
    """
    flow = SE3LPVDS(
        convergence_horizon=None,
        smoothing_window=smoothing_window,
        align_attractor=align_attractor,
        random_state=random_state,
    ).fit(demos)
    check_flow_attractor(flow, *attractor)
    return flow


def check_flow_attractor(flow, p_att, q_att) -> None:
    """Raise ValueError unless the flow's attractor is ``(p_att, +-q_att)``."""
    if not (
        np.allclose(flow.attractor_pos_, p_att, rtol=0, atol=1e-9 * (1 + np.abs(p_att).max()))
        and abs(abs(float(flow.attractor_quat_ @ q_att)) - 1.0) < 1e-12
    ):
        raise ValueError("prior: its SE3LPVDS attractor differs from the model's attractor")


def flow_velocity(flow, w: float, pos, quat) -> np.ndarray:
    """The flow's velocity ``[v, w xdot]`` (B, 6) at poses (B, 3), (B, 4) (``xdot`` the chart
    velocity about the shared attractor, :meth:`policies.SE3LPVDS.predict_tangent`)."""
    lin, xdot = flow.predict_tangent(pos, quat)
    out = np.empty((lin.shape[0], 6))
    out[:, :3] = lin
    out[:, 3:] = w * xdot
    return out
