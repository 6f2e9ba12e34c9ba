"""Errors of the evaluation harness (raised before any long work starts)."""

from __future__ import annotations

from se3ds_gym.errors import SE3DSError

__all__ = ["BadValueError", "EvaluationError", "UnknownNameError"]


class EvaluationError(SE3DSError, ValueError):
    """An evaluation cannot run as configured (missing data, unwritable output, ...)."""


class UnknownNameError(EvaluationError):
    """A policy, scenario, mode or env name that is not known; the message lists the valid ones."""


class BadValueError(EvaluationError):
    """A setting out of its range; the message is ``name`` then ``detail``.

    Attributes
    ----------
    name : str
        The setting, as the code that checked it names it (``"seeds"``).
    detail : str
        What was expected and what arrived (``": expected integers >= 0, got [-1]"``).
    """

    def __init__(self, name: str, detail: str) -> None:
        super().__init__(f"{name}{detail}")
        self.name = name
        self.detail = detail

    def renamed(self, name: str) -> BadValueError:
        """The same error naming the setting ``name`` (as the caller knows it: ``--seeds``)."""
        return type(self)(name, self.detail)
