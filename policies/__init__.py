"""Stable SE(3) pose policies: LPV-DS, Quaternion-DS and the coupled SE(3) LPV-DS.

- :class:`LPVDS`: position only (paper Sec. II-A); ``predict`` returns zero angular velocity.
- :class:`QuaternionDS`: orientation only (Sec. III); ``predict`` returns zero linear velocity.
- :class:`SE3LPVDS`: the coupled model (Sec. IV), one mixture gating both systems.
- :class:`DecoupledSE3DS`: an LPVDS and a QuaternionDS side by side (paper Fig. 3's comparison).
- :func:`check_stability`, :func:`check_convergence`: numerical checks of a fitted model.

The orientation representation and the stability proof are in :mod:`policies._chart`.
"""

from policies.decoupled import DecoupledSE3DS
from policies.lpvds import LPVDS
from policies.quaternion_ds import QuaternionDS
from policies.se3_lpvds import SE3LPVDS
from policies.stability import (
    BlockStability,
    ConvergenceReport,
    StabilityReport,
    check_convergence,
    check_stability,
)

__all__ = [
    "LPVDS",
    "SE3LPVDS",
    "BlockStability",
    "ConvergenceReport",
    "DecoupledSE3DS",
    "QuaternionDS",
    "StabilityReport",
    "check_convergence",
    "check_stability",
]
