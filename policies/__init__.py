"""Stable SE(3) pose policies: LPV-DS, Quaternion-DS and the coupled SE(3) LPV-DS.

- :class:`LPVDS`: position only (paper Sec. II-A); ``predict`` returns zero angular velocity.
- :class:`QuaternionDS`: orientation only (Sec. III); ``predict`` returns zero linear velocity.
- :class:`SE3LPVDS`: the coupled model (Sec. IV), one mixture gating both systems.
- :class:`CLFSE3DS`: a kernel regression of the demonstrations (optionally of an SE3LPVDS
  flow's residual) made stable by a learned non-quadratic Lyapunov function (follows demos
  that move away from the goal and back).
- :class:`DecoupledSE3DS`: an LPVDS and a QuaternionDS side by side (paper Fig. 3's comparison).
- :func:`check_stability`, :func:`check_convergence`: numerical checks of a fitted model;
  :func:`check_clf_certificate` for :class:`CLFSE3DS`.

The orientation representation and the stability proof are in :mod:`policies._chart`.
"""

from policies.clf import (
    CLFSE3DS,
    WSAQF,
    CertificateError,
    CertificateReport,
    SE3LPVDSPrior,
    check_clf_certificate,
)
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
    "CLFSE3DS",
    "LPVDS",
    "SE3LPVDS",
    "WSAQF",
    "BlockStability",
    "CertificateError",
    "CertificateReport",
    "ConvergenceReport",
    "DecoupledSE3DS",
    "QuaternionDS",
    "SE3LPVDSPrior",
    "StabilityReport",
    "check_clf_certificate",
    "check_convergence",
    "check_stability",
]
