"""The prior flow of :class:`policies.CLFSE3DS`: an :class:`policies.SE3LPVDS` fitted to the same
demonstrations, evaluated in the regression's coordinates ``z = [p - p*, w chart(q)]``.

The kernel regression then models only what the prior misses (the demonstrated velocity minus
the prior's at each sample), and that residual fades with the distance to the samples, so that
away from the demonstrations the policy follows the prior's smooth, offset-preserving flow
instead of being pulled onto the nearest demonstration.
"""

from __future__ import annotations

import numpy as np

from policies import _kernels
from policies._chart import chart
from policies.se3_lpvds import SE3LPVDS

__all__ = [
    "PRIOR_OPTIONS",
    "check_prior_attractor",
    "fit_prior",
    "prior_arrays",
    "prior_flow",
    "prior_from_arrays",
    "prior_velocity",
]

PRIOR_OPTIONS = ("se3lpvds", "se3lpvds-wide", "none")
#: Prefix of the prior's arrays in the CLFSE3DS model file.
PREFIX = "prior_"


def fit_prior(demos, *, smoothing_window, align_attractor, random_state, attractor):
    """Fit the prior on ``demos`` with the preparation options of the CLFSE3DS fit.

    Raises
    ------
    ValueError
        The prior's attractor differs from ``attractor`` (``(p*, q*)``), which the prior must
        share for ``f(0) = 0``.
    """
    prior = SE3LPVDS(
        convergence_horizon=None,  # the CLF correction guarantees the rate of the whole policy
        smoothing_window=smoothing_window,
        align_attractor=align_attractor,
        random_state=random_state,
    ).fit(demos)
    check_prior_attractor(prior, *attractor)
    return prior


def check_prior_attractor(prior, p_att, q_att) -> None:
    """Raise ValueError unless the prior's attractor is ``(p_att, +-q_att)``."""
    if not (
        np.allclose(prior.attractor_pos_, p_att, rtol=0, atol=1e-9 * (1 + np.abs(p_att).max()))
        and abs(abs(float(prior.attractor_quat_ @ q_att)) - 1.0) < 1e-12
    ):
        raise ValueError("prior: its SE3LPVDS attractor differs from the model's attractor")


def prior_flow(prior, pos, quat):
    """The prior at contiguous float64 poses, as :func:`policies._clf_kernels.evaluate` takes it:
    ``(v (B, 3), gamma (B, K), A_quat (K, 3, 3))``."""
    lin, _, gamma = _kernels.evaluate(prior._kernel, pos, quat, want_gamma=True)
    return lin, gamma, prior._kernel["a_quat"]


def prior_velocity(prior, q_att, w, pos, quat):
    """The prior's velocity ``[v, w xdot]`` (B, 6) at contiguous float64 poses (``xdot`` the
    chart velocity about ``q_att``, 1/s; ``v`` in demo units / s)."""
    lin, gamma, a_quat = prior_flow(prior, pos, quat)
    xdot = np.einsum("bk,kij,bj->bi", gamma, a_quat, chart(q_att, quat))
    return np.ascontiguousarray(np.concatenate([lin, w * xdot], axis=1))


def prior_arrays(prior) -> tuple[dict, dict]:
    """The prior's model-file arrays (names prefixed) and header meta."""
    arrays = {PREFIX + k: v for k, v in prior._arrays().items()}
    return arrays, prior._meta()


def prior_from_arrays(arrays: dict, meta: dict, path):
    """The prior restored from the prefixed arrays of a CLFSE3DS file (validated like a
    stand-alone SE3LPVDS file)."""
    sub = {k[len(PREFIX) :]: v for k, v in arrays.items() if k.startswith(PREFIX)}
    return SE3LPVDS._from_arrays(sub, meta, path)
