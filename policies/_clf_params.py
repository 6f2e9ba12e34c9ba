"""Validation of :class:`policies.CLFSE3DS`'s hyperparameters (at the boundary, once)."""

from __future__ import annotations

import numbers

import numpy as np

from policies._clf_prior import PRIOR_OPTIONS

__all__ = ["CORRECTIONS", "check_hyperparameters"]

#: The Lyapunov corrections of :class:`policies.CLFSE3DS` (see its module docstring).
CORRECTIONS = ("joint", "blockwise")


def _positive(name, value, *, integer=False, allow_zero=False):
    bad = isinstance(value, bool) or not isinstance(value, numbers.Real)
    if integer:
        bad = bad or not isinstance(value, numbers.Integral)
    if bad or not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        kind = "an int" if integer else "a finite number"
        op = ">=" if allow_zero else ">"
        raise ValueError(f"{name}: expected {kind} {op} 0, got {value!r}")
    return int(value) if integer else float(value)


def check_hyperparameters(est) -> dict:
    """The validated hyperparameters of a :class:`policies.CLFSE3DS` ``est`` (never written
    back); raises ValueError naming the first invalid one."""
    h = {
        n: _positive(n, getattr(est, n))
        for n in (
            "bandwidth",
            "orientation_scale",
            "rate",
            "far_rate",
            "far_scale",
            "origin_radius",
            "speed_limit",
        )
    }
    h["pull"] = _positive("pull", est.pull, allow_zero=True)
    h["uphill_rate"] = _positive("uphill_rate", est.uphill_rate, allow_zero=True)
    h["far_pull"] = _positive("far_pull", est.far_pull, allow_zero=True)
    h["far_pull_radius"] = _positive("far_pull_radius", est.far_pull_radius)
    h["residual_width"] = _positive("residual_width", est.residual_width)
    h["residual_radius"] = _positive("residual_radius", est.residual_radius, allow_zero=True)
    if est.correction not in CORRECTIONS:
        raise ValueError(
            f'Invalid correction "{est.correction}". Must be one of {list(CORRECTIONS)}'
        )
    h["prior_bandwidth"] = _positive("prior_bandwidth", est.prior_bandwidth)
    h["prior_samples"] = _positive("prior_samples", est.prior_samples, integer=True)
    h["agreement_power"] = _positive("agreement_power", est.agreement_power, allow_zero=True)
    h["radius_spacing"] = _positive("radius_spacing", est.radius_spacing, allow_zero=True)
    h["width_spacing"] = _positive("width_spacing", est.width_spacing)
    if est.prior not in PRIOR_OPTIONS:
        raise ValueError(f'Invalid prior "{est.prior}". Must be one of {list(PRIOR_OPTIONS)}')
    for n in ("n_terms", "n_halvings"):
        h[n] = _positive(n, getattr(est, n), integer=True, allow_zero=True)
    for n in ("max_samples", "max_iter"):
        h[n] = _positive(n, getattr(est, n), integer=True)
    h["band_fraction"] = _positive("band_fraction", est.band_fraction)
    if h["band_fraction"] >= 1.0:
        raise ValueError(f"band_fraction: expected a number in (0, 1), got {est.band_fraction!r}")
    if not isinstance(est.certify, (bool, np.bool_)):
        raise ValueError(f"certify: expected a bool, got {est.certify!r}")
    if est.random_state is not None and (
        isinstance(est.random_state, bool) or not isinstance(est.random_state, numbers.Integral)
    ):
        raise ValueError(f"random_state: expected an int or None, got {est.random_state!r}")
    return h
