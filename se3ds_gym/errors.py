"""Exception hierarchy of se3ds-gym.

Every error raised at a public boundary is one of these (or a plain ``ValueError`` /
``TypeError`` raised by the ``check_*`` helpers), and its message names what was expected and
what arrived.

:class:`NotFittedError` derives from scikit-learn's, which is slow to import; it is created
on first access, so that importing the package does not import scikit-learn.
"""

from __future__ import annotations

__all__ = [
    "CertificateError",
    "DataFormatError",
    "ModelFileError",
    "NotFittedError",  # noqa: F822  (created on first access, see __getattr__)
    "SE3DSError",
    "SolverError",
]


class SE3DSError(Exception):
    """Base class of every se3ds-gym specific error."""


class DataFormatError(SE3DSError, ValueError):
    """A data file or a demonstration does not have the documented layout."""


class ModelFileError(SE3DSError, ValueError):
    """A saved model file is corrupt, foreign, or of an unsupported version."""


class CertificateError(SE3DSError, RuntimeError):
    """A fitted or moved model failed its sampled stability certificate (the message gives the
    reason)."""


class SolverError(SE3DSError, RuntimeError):
    """The convex program did not reach an optimal solution.

    Attributes
    ----------
    status : str
        The solver status reported by cvxpy (e.g. ``"infeasible"``).
    """

    def __init__(self, message: str, status: str) -> None:
        super().__init__(f"{message} (solver status: {status!r})")
        self.status = status


def _not_fitted_error() -> type:
    from sklearn.exceptions import NotFittedError as _SklearnNotFittedError

    class NotFittedError(SE3DSError, _SklearnNotFittedError):
        """A policy was used before ``fit`` (also a scikit-learn ``NotFittedError``)."""

    NotFittedError.__qualname__ = "NotFittedError"
    return NotFittedError


def __getattr__(name: str):
    if name == "NotFittedError":
        cls = _not_fitted_error()
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
