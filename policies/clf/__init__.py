"""CLFSE3DS: a stable pose policy that follows non-monotone demonstrations and converges within a
guaranteed time (kernel regression on an SE3LPVDS prior, corrected on a learned non-quadratic
Lyapunov function).

Modules, one concept each: :mod:`~policies.clf.estimator` (the estimator, the model and its
proof), :mod:`~policies.clf.prior` (the prior flow), :mod:`~policies.clf.wide` (its wide
regression), :mod:`~policies.clf.lyapunov` (the WSAQF Lyapunov functions),
:mod:`~policies.clf.selection` (the choices made from the demos), :mod:`~policies.clf.guarantee`
(the rate and the time it bounds), :mod:`~policies.clf.kernel` (the compiled twist),
:mod:`~policies.clf.fit` (the learned state), :mod:`~policies.clf.file` (the model file),
:mod:`~policies.clf.schema` (its schema) and :mod:`~policies.clf.certificate` (the sampled
certificate).
"""

from policies.clf.certificate import CertificateReport, check_clf_certificate
from policies.clf.estimator import CLFSE3DS, CertificateError
from policies.clf.lyapunov import WSAQF
from policies.clf.prior import SE3LPVDSPrior

__all__ = [
    "CLFSE3DS",
    "WSAQF",
    "CertificateError",
    "CertificateReport",
    "SE3LPVDSPrior",
    "check_clf_certificate",
]
