"""Errors of the evaluation harness (raised before any long work starts)."""

from __future__ import annotations

from se3ds_gym.errors import SE3DSError

__all__ = ["EvaluationError", "UnknownNameError"]


class EvaluationError(SE3DSError, ValueError):
    """An evaluation cannot run as configured (missing data, unwritable output, ...)."""


class UnknownNameError(EvaluationError):
    """A policy, scenario, mode or env name that is not known; the message lists the valid ones."""
