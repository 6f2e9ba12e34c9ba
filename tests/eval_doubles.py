"""Test doubles for the evaluation harness: small policies with the estimator contract."""

from __future__ import annotations

import numpy as np

from se3ds_gym import NotFittedError
from se3ds_gym.preprocessing import finite_difference_twist
from se3ds_gym.quaternion import quat_conjugate, quat_multiply, rotvec_from_quat
from se3ds_gym.validation import check_demos, check_pose_batch


class LinearPoseDS:
    """A globally stable linear pose DS with two scalar gains fitted by least squares.

    ``v = -a (p - p_att)``, ``omega = b rotvec(q_att conj(q))`` (world frame), with ``a, b > 0``
    fitted to the demos' forward-difference twists, and a two-component ``gamma`` (distance to
    the mean start and to the attractor) for the Fig. 3 plot.
    """

    def __init__(self, *, min_gain: float = 1e-3):
        self.min_gain = min_gain

    def fit(self, demos):
        demos = check_demos(demos)
        self.pos_att_ = np.mean([d.pos[-1] for d in demos], axis=0)
        q = demos[0].quat[-1]
        self.quat_att_ = q / np.linalg.norm(q)
        e, v, r, w = [], [], [], []
        for d in demos:
            tw = finite_difference_twist(d.t, d.pos, d.quat)[:-1]
            e.append(d.pos[:-1] - self.pos_att_)
            v.append(tw[:, :3])
            r.append(self._rot_err(d.quat[:-1]))
            w.append(tw[:, 3:])
        e, v, r, w = map(np.concatenate, (e, v, r, w))
        self.a_ = max(self.min_gain, -float(np.sum(e * v)) / float(np.sum(e * e)))
        self.b_ = max(self.min_gain, float(np.sum(r * w)) / max(float(np.sum(r * r)), 1e-12))
        self.centres_ = np.stack([np.mean([d.pos[0] for d in demos], axis=0), self.pos_att_])
        self.scale_ = max(float(np.linalg.norm(self.centres_[0] - self.centres_[1])), 1e-9)
        self.n_params_ = 2 + 3 + 4
        return self

    def _rot_err(self, quat):
        return rotvec_from_quat(quat_multiply(self.quat_att_, quat_conjugate(quat)))

    def _check(self, pos, quat):
        if not hasattr(self, "a_"):
            raise NotFittedError("LinearPoseDS is not fitted yet; call fit first")
        return check_pose_batch(pos, quat)

    def predict(self, pos, quat):
        p, q, single = self._check(pos, quat)
        v = -self.a_ * (p - self.pos_att_)
        w = self.b_ * self._rot_err(q)
        return (v[0], w[0]) if single else (v, w)

    def gamma(self, pos, quat):
        p, _, _ = self._check(pos, quat)
        d2 = np.sum((p[:, None, :] - self.centres_[None]) ** 2, axis=-1) / self.scale_**2
        g = np.exp(-(d2 - d2.min(axis=1, keepdims=True)))
        g /= g.sum(axis=1, keepdims=True)
        return g


class ExplodingDS(LinearPoseDS):
    """Diverges: the linear gain has the wrong sign (for the divergence handling)."""

    def predict(self, pos, quat):
        v, w = super().predict(pos, quat)
        return -50.0 * v, w
