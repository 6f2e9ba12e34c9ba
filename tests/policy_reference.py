"""Independent numpy/scipy computations of a fitted policy's gamma and twist (for the tests)."""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from se3ds_gym import quat_conjugate, quat_multiply, rotvec_from_quat, s3_log, s3_tangent_basis


def gamma_reference(model, pos, quat):
    """Posterior over all 2K components (each mirrored at -mu), pairs summed: scipy densities on
    [p - mu_p, B(m)^T log_m(q)] for m = mu and m = -mu, with the foundation's s3_log."""
    mix = model.mixture_
    k = mix.n_components
    logs = []
    for sign in [1.0, -1.0] if mix.has_quat else [1.0]:
        cols = []
        for j in range(k):
            parts = []
            if mix.has_pos:
                parts.append(pos - mix.means_pos[j])
            if mix.has_quat:
                m = sign * mix.means_quat[j]
                parts.append(s3_log(m, quat) @ s3_tangent_basis(m))
            z = np.concatenate(parts, axis=1)
            w = mix.weights[j] / (2.0 if mix.has_quat else 1.0)
            mvn = multivariate_normal(np.zeros(z.shape[1]), mix.covariances[j])
            cols.append(np.log(w) + mvn.logpdf(z))
        logs.append(np.stack(cols, axis=1))
    logs = np.concatenate(logs, axis=1)
    post = np.exp(logs - logsumexp(logs, axis=1, keepdims=True))
    return post[:, :k] + post[:, k:] if mix.has_quat else post


def floor_reference(y, u, p, k, v_s):
    """The horizon floor's correction written from its definition: the least change of ``u``
    (along ``grad V = 2 P y``) with ``grad V . u <= -phi(V)``."""
    v = np.einsum("bi,ij,bj->b", y, p, y)
    grad = 2.0 * y @ p
    phi = np.where(v >= v_s, k * np.sqrt(v), k * v / np.sqrt(v_s))
    excess = np.einsum("bi,bi->b", grad, u) + phi
    gg = np.einsum("bi,bi->b", grad, grad)
    step = np.where((excess > 0) & (gg > 0), excess / np.where(gg > 0, gg, 1.0), 0.0)
    return u - step[:, None] * grad


def twist_reference(model, pos, quat):
    """``v = sum gamma A_p (p - p*)``; ``omega`` from the chart velocity ``sum gamma A_q x`` by a
    central finite difference of ``q(x) = q* Exp(x)`` (no left Jacobian involved); each block's
    velocity corrected by the horizon floor (:func:`floor_reference`) when the model has one."""
    floor = getattr(model, "floor_", np.zeros(4))
    g = gamma_reference(model, pos, quat)
    lin = np.zeros((len(pos), 3))
    ang = np.zeros((len(pos), 3))
    if model.mixture_.has_pos:
        lin = np.einsum("bk,kij,bj->bi", g, model.A_pos_, pos - model.attractor_pos_)
        if floor[0] > 0:
            lin = floor_reference(pos - model.attractor_pos_, lin, model.P_pos_, *floor[:2])
    if model.mixture_.has_quat:
        qa = model.attractor_quat_
        qh = np.where((quat @ qa < 0)[:, None], -quat, quat)
        x = 0.5 * rotvec_from_quat(quat_multiply(quat_conjugate(qa), qh))
        xd = np.einsum("bk,kij,bj->bi", g, model.A_quat_, x)
        if floor[2] > 0:
            xd = floor_reference(x, xd, model.P_quat_, *floor[2:])
        h = 1e-6

        def q_of(xx):
            return quat_multiply(qa, _exp(xx))

        dq = quat_multiply(q_of(x + h * xd), quat_conjugate(q_of(x - h * xd)))
        ang = rotvec_from_quat(dq) / (2 * h)
    return lin, ang


def _exp(x):
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.concatenate([np.cos(n), np.sinc(n / np.pi) * x], axis=-1)
