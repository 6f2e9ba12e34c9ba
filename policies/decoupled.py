"""A decoupled pose policy: an LPVDS for position and a QuaternionDS for orientation, each with
its own mixture (the comparison of paper Fig. 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, clone

from policies import _kernels
from policies._persistence import FILE_VERSION
from policies.lpvds import LPVDS
from policies.quaternion_ds import QuaternionDS
from se3ds_gym.demonstration import check_demos
from se3ds_gym.model_file import load_model_file, save_model_file
from se3ds_gym.model_schema import CheckedFile, Component, Rule, Schema
from se3ds_gym.validation import check_is_fitted

__all__ = ["DecoupledSE3DS"]


def _same_demos(c: CheckedFile) -> str | None:
    """Both models were fitted on demos of one unit and frame."""
    pm, qm = c.parts["position"].meta, c.parts["orientation"].meta
    for name in ("pos_unit", "frame"):
        if pm[name] != qm[name]:
            return (
                f"header fields 'position.{name}' = {pm[name]!r} and 'orientation.{name}' = "
                f"{qm[name]!r} differ (both models are fitted on the same demos)"
            )
    return None


#: The file: an LPVDS file under ``position/`` (header ``position``) and a QuaternionDS file
#: under ``orientation/`` (header ``orientation``).
_SCHEMA = Schema(
    components=(
        Component("position/", "position", LPVDS.file_schema()),
        Component("orientation/", "orientation", QuaternionDS.file_schema()),
    ),
    rules=(Rule(_same_demos),),
)


class DecoupledSE3DS(BaseEstimator):
    """Position and orientation learned and executed independently.

    ``predict`` returns the position model's linear velocity and the orientation model's angular
    velocity; the orientation never sees the position (so a position perturbation does not change
    the orientation's motion), unlike :class:`policies.SE3LPVDS`.

    Parameters
    ----------
    position_model : LPVDS, optional
        Unfitted position estimator (cloned in ``fit``); ``LPVDS()`` by default.
    orientation_model : QuaternionDS, optional
        Unfitted orientation estimator (cloned in ``fit``); ``QuaternionDS()`` by default.

    Attributes
    ----------
    position_model_ : LPVDS
    orientation_model_ : QuaternionDS
    n_components_ : int
        ``K_p + K_q``, the number of columns of :meth:`gamma`.
    n_components_position_, n_components_orientation_ : int
    n_params_ : int
        Sum of both models' parameters.
    attractor_pos_ : ndarray, shape (3,)
    attractor_quat_ : ndarray, shape (4,)
    time_scale_, dt_ : float
        Mean demo duration and median time step, s.
    pos_bounds_ : ndarray, shape (2, 3)
    pos_unit_, frame_ : str
        Position unit and frame of the demos.
    solver_status_ : dict of str to str
        Both models' statuses, keys prefixed ``position/`` and ``orientation/``.
    move_ : tuple of (GoalMove or None)
        The position and the orientation model's moves from their fitted goals
        (:meth:`with_attractor`); ``(None, None)`` for a fitted model.
    """

    def __init__(self, position_model=None, orientation_model=None):
        self.position_model = position_model
        self.orientation_model = orientation_model

    def _models(self):
        pm = LPVDS() if self.position_model is None else self.position_model
        qm = QuaternionDS() if self.orientation_model is None else self.orientation_model
        if not isinstance(pm, LPVDS) or not isinstance(qm, QuaternionDS):
            raise ValueError(
                "DecoupledSE3DS: position_model must be an LPVDS and orientation_model a "
                f"QuaternionDS, got {type(pm).__name__} and {type(qm).__name__}"
            )
        return clone(pm), clone(qm)

    def check_params(self) -> dict:
        """Validate both models' hyperparameters without fitting; returns them by model name
        and raises ``ValueError`` naming a bad one."""
        pm, qm = self._models()
        return {"position_model": pm.check_params(), "orientation_model": qm.check_params()}

    def fit(self, demos, y=None):
        """Fit both models on the same demonstrations; returns ``self``.

        Both are fitted before either is stored, so a failed refit leaves the previous fit.
        """
        demos = check_demos(demos)
        pm, qm = self._models()
        pm = pm.fit(demos)
        qm = qm.fit(demos)
        self.position_model_ = pm
        self.orientation_model_ = qm
        self._finish()
        return self

    def _finish(self):
        pm, qm = self.position_model_, self.orientation_model_
        self.n_components_position_ = pm.n_components_
        self.n_components_orientation_ = qm.n_components_
        self.n_components_ = pm.n_components_ + qm.n_components_
        self.n_params_ = pm.n_params_ + qm.n_params_
        self.attractor_pos_ = pm.attractor_pos_
        self.attractor_quat_ = qm.attractor_quat_
        self.time_scale_ = pm.time_scale_
        self.dt_ = pm.dt_
        self.pos_bounds_ = pm.pos_bounds_
        self.pos_unit_ = pm.pos_unit_
        self.frame_ = pm.frame_
        self.move_ = (pm.move_, qm.move_)
        self.solver_status_ = {
            **{f"position/{k}": v for k, v in pm.solver_status_.items()},
            **{f"orientation/{k}": v for k, v in qm.solver_status_.items()},
        }

    def _check_fitted(self) -> None:
        check_is_fitted(self, ("n_params_",))

    def predict(self, pos, quat):
        """World-frame twist at one pose ((3,), (4,)) or a batch ((B, 3), (B, 4)) of poses.

        Returns ``(lin_vel (demo unit/s), ang_vel (rad/s))`` of the same leading shape.
        """
        self._check_fitted()
        n = pos.shape[0] if type(pos) is np.ndarray and pos.ndim == 2 else 0
        if n <= _kernels.CHUNK_STATES:
            lin, _ = self.position_model_.predict(pos, quat)
            _, ang = self.orientation_model_.predict(pos, quat)
            return lin, ang
        # A large batch (an array): each model's twist has a block of zeros as large as the
        # batch, so the batch goes to the models in chunks (after the whole of it is validated).
        _kernels.checked_poses(pos, quat)
        pos, quat = np.asarray(pos, dtype=np.float64), np.asarray(quat, dtype=np.float64)
        lin, ang = np.empty((n, 3)), np.empty((n, 3))
        for s in range(0, n, _kernels.CHUNK_STATES):
            e = min(s + _kernels.CHUNK_STATES, n)
            lin[s:e] = self.position_model_.predict(pos[s:e], quat[s:e])[0]
            ang[s:e] = self.orientation_model_.predict(pos[s:e], quat[s:e])[1]
        return lin, ang

    def gamma(self, pos, quat):
        """Mixing weights, shape (K_p + K_q,) or (B, K_p + K_q): the position mixture's K_p
        columns (summing to one) followed by the orientation mixture's K_q columns (summing to
        one)."""
        self._check_fitted()
        gp = self.position_model_.gamma(pos, quat)
        gq = self.orientation_model_.gamma(pos, quat)
        return np.concatenate([gp, gq], axis=-1)

    def with_attractor(self, pos, quat):
        """A new fitted model whose goal is the pose ``(pos, quat)``; this one is left as it is.

        Each model is moved by its own ``with_attractor`` (:meth:`policies.LPVDS.with_attractor`,
        :mod:`policies._move`): the position model's field warped in position only, the
        orientation model's in orientation only, each with its own guarantee at the new goal.

        Parameters
        ----------
        pos : array_like, shape (3,)
            New goal position, the demos' unit and frame.
        quat : array_like, shape (4,)
            New goal orientation, unit quaternion wxyz.

        Returns
        -------
        DecoupledSE3DS

        Raises
        ------
        ValueError, CertificateError
            As :meth:`policies.LPVDS.with_attractor` (a bad goal, named).
        """
        self._check_fitted()
        pm = self.position_model_.with_attractor(pos, quat)
        qm = self.orientation_model_.with_attractor(pos, quat)
        model = clone(self)
        model.position_model_ = pm
        model.orientation_model_ = qm
        model._finish()
        return model

    def save(self, path) -> Path:
        """Write both models to one versioned ``.npz`` model file; returns the path written."""
        self._check_fitted()
        arrays = {}
        meta = {}
        parts = (("position", self.position_model_), ("orientation", self.orientation_model_))
        for name, m in parts:
            part_arrays, meta[name] = m.file_contents()
            arrays.update({f"{name}/{k}": v for k, v in part_arrays.items()})
        return save_model_file(
            path, kind="DecoupledSE3DS", version=FILE_VERSION, arrays=arrays, meta=meta
        )

    @classmethod
    def file_schema(cls) -> Schema:
        """The schema of this kind's model file (:mod:`se3ds_gym.model_schema`): the
        :class:`LPVDS` file's members prefixed ``position/`` with its header under
        ``position``, the :class:`QuaternionDS` file's under ``orientation/`` and
        ``orientation``."""
        return _SCHEMA

    @classmethod
    def load(cls, path):
        """Read a file written by :meth:`save`; each model is checked like a stand-alone file
        (raises ``ModelFileError`` naming the member or header field otherwise)."""
        arrays, meta, _ = load_model_file(
            path, kind="DecoupledSE3DS", versions=(FILE_VERSION,), members=_SCHEMA.member_names()
        )
        checked = _SCHEMA.check(arrays, meta, path)
        pm = LPVDS.from_checked(checked.parts["position"])
        qm = QuaternionDS.from_checked(checked.parts["orientation"])
        model = cls(position_model=clone(pm), orientation_model=clone(qm))
        model.position_model_ = pm
        model.orientation_model_ = qm
        model._finish()
        return model
