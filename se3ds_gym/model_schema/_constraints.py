"""Constraints on a whole member of a model file (after its elements passed their domain):
unit rows, a fixed sum, an ordered box, positive definite matrices."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from se3ds_gym.model_schema._domains import Violation, index_of

__all__ = ["Ordered", "PositiveDefinite", "SumsTo", "UnitNorm"]


@dataclass(frozen=True)
class UnitNorm:
    """Unit vectors along the last axis (``|norm - 1| <= tol``)."""

    tol: float = 1e-6
    what: str = "unit quaternions (w, x, y, z)"

    def check(self, a: np.ndarray, name: str) -> None:
        norm = np.linalg.norm(a, axis=-1)
        bad = np.abs(norm - 1.0) > self.tol
        if np.any(bad):
            at = f" at {index_of(bad)}" if bad.ndim else ""
            raise Violation(
                f"member {name!r} must hold {self.what} (|norm - 1| <= {self.tol:g}), got a "
                f"norm of {float(np.atleast_1d(norm)[np.atleast_1d(bad)][0]):.6g}{at}"
            )


@dataclass(frozen=True)
class SumsTo:
    """All elements sum to ``total`` (``numpy.isclose`` with ``rtol``, ``atol``)."""

    total: float = 1.0
    rtol: float = 1e-5
    atol: float = 1e-8

    def check(self, a: np.ndarray, name: str) -> None:
        s = float(np.sum(a))
        if not np.isclose(s, self.total, rtol=self.rtol, atol=self.atol):
            raise Violation(
                f"member {name!r} must sum to {self.total:g} (relative tolerance "
                f"{self.rtol:g}), got {s:.9g}"
            )


@dataclass(frozen=True)
class Ordered:
    """A box ``(2, ...)``: the lower corner first (``a[0] <= a[1]`` everywhere)."""

    def check(self, a: np.ndarray, name: str) -> None:
        bad = a[0] > a[1]
        if np.any(bad):
            lo, hi = a[0][bad][0], a[1][bad][0]
            raise Violation(
                f"member {name!r} must hold the lower corner first (row 0 <= row 1), got "
                f"{lo:.6g} > {hi:.6g} at {index_of(bad)} in rows 0 and 1"
            )


@dataclass(frozen=True)
class PositiveDefinite:
    """Symmetric (to ``sym_rtol`` of the largest entry) positive definite matrices on the last
    two axes (Cholesky), or positive semidefinite with ``semi=True`` (smallest eigenvalue of the
    symmetric part >= ``-sym_rtol`` times the largest entry)."""

    semi: bool = False
    sym_rtol: float = 1e-9

    def check(self, a: np.ndarray, name: str) -> None:
        mats = a.reshape(-1, a.shape[-2], a.shape[-1])
        lead = a.shape[:-2]
        for j, m in enumerate(mats):
            at = "" if not lead else "[" + ", ".join(map(str, np.unravel_index(j, lead))) + "]"
            scale = max(float(np.max(np.abs(m))), np.finfo(float).tiny)
            if float(np.max(np.abs(m - m.T))) > self.sym_rtol * scale:
                raise Violation(f"member {name!r}{at} is not symmetric")
            if self.semi:
                low = float(np.linalg.eigvalsh(0.5 * (m + m.T)).min())
                if low < -self.sym_rtol * scale:
                    raise Violation(
                        f"member {name!r}{at} is not positive semidefinite (smallest "
                        f"eigenvalue {low:.6g})"
                    )
                continue
            try:
                np.linalg.cholesky(m)
            except np.linalg.LinAlgError:
                raise Violation(
                    f"member {name!r}{at} is not positive definite (Cholesky failed)"
                ) from None
