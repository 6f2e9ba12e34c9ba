"""The shared estimator behind LPVDS, QuaternionDS and SE3LPVDS: a mixture-gated LPV system.

A model has a position block, an orientation block, or both. The mixture (``policies._mixture``)
is fitted on the blocks the model has, and the same ``gamma_k`` gates each system it has::

    v     = sum_k gamma_k(p, q) A^p_k (p - p*)                  (demo units / s, world frame)
    xdot  = sum_k gamma_k(p, q) A^q_k x,   x = chart(q)          (1/s, see policies._chart)
    omega = R(q*) J_l(2x) (2 xdot)                               (rad/s, world frame)

Fitting (``fit``):

1. Preparation: :func:`se3ds_gym.prepare_demos` with the estimator's ``smoothing_window`` and
   ``align_attractor``, nothing else. It smooths each demonstration (Savitzky-Golay), brings
   the demos to end at their common attractor ``(p*, q*)`` (mean end position, Frechet mean
   end orientation) with a correction ramped from zero at the first sample, and gives the
   forward-difference velocity targets (zero at each demo's last sample: demos end at rest).
   Smoothing matters for orientation: RoboTasks9 orientations are held for several samples and
   then jump, so raw finite differences are mostly noise. Without alignment, demos that end
   at rest a little away from the mean orientation teach the systems near the attractor to
   stand still, and the approach to ``q*`` slows to the margin rate.
2. The orientation targets: forward differences of the chart coordinates
   (:func:`policies._chart.chart_velocity`) of the prepared demos.
3. The mixture, with K chosen by BIC (``policies._mixture``).
4. ``P`` (learned or the identity, per block) and the systems ``A_k`` (``policies._sdp``), with the
   margin ``A_k^T P + P A_k <= -2 r P``, ``r = stability_margin / T`` (``T`` the mean demo
   duration).

Moving the goal (``with_attractor``): :mod:`policies._move`. Saving and loading:
:mod:`policies._persistence`.
"""

from __future__ import annotations

import numbers

import cvxpy as cp
import numpy as np
from sklearn.base import BaseEstimator, clone

from policies import _kernels
from policies._chart import chart, chart_velocity, chart_velocity_from_angular_velocity
from policies._horizon import check_horizon, floor_constants
from policies._mixture import candidate_components, fit_mixture
from policies._move import (
    CERTIFY_STATES,
    MOVE_SIZE,
    build_warp,
    check_goal,
    goal_move,
    learned_goal,
)
from policies._persistence import ModelFileMixin
from policies._sdp import MAX_MARGIN_STEP, learn_lyapunov, solve_linear_systems_joint
from se3ds_gym.demonstration import check_demos, check_motion
from se3ds_gym.errors import CertificateError
from se3ds_gym.preparation import check_align_attractor, check_smoothing_window, prepare_demos
from se3ds_gym.quaternion import matrix_from_quat
from se3ds_gym.s3 import s3_tangent_basis
from se3ds_gym.validation import check_is_fitted

__all__ = ["GatedLPVDS"]

LYAPUNOV_OPTIONS = ("learned", "identity")
#: Largest condition number allowed for a learned P.
MAX_CONDITION = 100.0
#: Subsample sizes that keep the clustering and the P program independent of N.
MAX_CLUSTER_SAMPLES = 1000
MAX_LYAPUNOV_SAMPLES = 500
#: Rate (in 1 / mean demo duration) of the background component's fixed systems
#: ``A = -rate I``: far-away states return within a few demo durations.
BACKGROUND_MARGIN = 1.0


def _check_positive(name, value, *, allow_zero=False):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        op = ">=" if allow_zero else ">"
        raise ValueError(f"{name}: expected a number {op} 0, got {value!r}")
    return float(value)


def _check_option(name, value, options):
    if value not in options:
        raise ValueError(f'Invalid {name} "{value}". Must be one of {list(options)}')
    return value


def _check_solver(solver):
    installed = cp.installed_solvers()
    if not isinstance(solver, str) or solver.upper() not in installed:
        raise ValueError(f'Invalid solver "{solver}". Must be one of {installed}')
    return solver.upper()


class GatedLPVDS(ModelFileMixin, BaseEstimator):
    """Base class; use :class:`policies.LPVDS`, :class:`policies.QuaternionDS` or
    :class:`policies.SE3LPVDS`."""

    _HAS_POS = True
    _HAS_QUAT = True

    # ------------------------------------------------------------------ hyperparameters
    def _hyper(self) -> dict:
        """Validated hyperparameters (never written back onto the estimator)."""
        h = {
            "n_components": candidate_components(self.n_components),
            "covariance_floor": _check_positive("covariance_floor", self.covariance_floor),
            "stability_margin": _check_positive("stability_margin", self.stability_margin),
            "ridge": _check_positive("ridge", self.ridge, allow_zero=True),
            "smoothing_window": check_smoothing_window(self.smoothing_window),
            "solver": _check_solver(self.solver),
            "background_weight": _check_positive(
                "background_weight", self.background_weight, allow_zero=True
            ),
            "random_state": self.random_state,
            "align_attractor": check_align_attractor(self.align_attractor),
            "convergence_horizon": check_horizon(getattr(self, "convergence_horizon", None)),
        }
        rs = self.random_state
        if rs is not None and (
            isinstance(rs, bool) or not isinstance(rs, numbers.Integral) or not 0 <= rs < 2**32
        ):
            raise ValueError(
                f"random_state: expected None or a seed, an int in [0, 2**32 - 1], got {rs!r}"
            )
        if h["background_weight"] >= 1.0:
            raise ValueError(
                f"background_weight: expected a number in [0, 1), got {h['background_weight']!r}"
            )
        h["orientation_weight"] = 1.0
        h["orientation_covariance_floor"] = h["covariance_floor"]
        if self._HAS_POS and self._HAS_QUAT:
            h["orientation_weight"] = _check_positive("orientation_weight", self.orientation_weight)
            h["orientation_covariance_floor"] = _check_positive(
                "orientation_covariance_floor", self.orientation_covariance_floor
            )
        if self._HAS_POS:
            h["position_lyapunov"] = _check_option(
                "position_lyapunov", self.position_lyapunov, LYAPUNOV_OPTIONS
            )
        if self._HAS_QUAT:
            h["orientation_lyapunov"] = _check_option(
                "orientation_lyapunov", self.orientation_lyapunov, LYAPUNOV_OPTIONS
            )
        return h

    def check_params(self) -> dict:
        """Validate the hyperparameters without fitting (``fit`` does the same first).

        Returns
        -------
        dict
            The validated values (the estimator's attributes are left as given).

        Raises
        ------
        ValueError
            A hyperparameter out of range or of the wrong type (the message names it).
        """
        return self._hyper()

    # ------------------------------------------------------------------ fit
    def fit(self, demos, y=None):
        """Fit the mixture and the stable linear systems to demonstrations.

        Parameters
        ----------
        demos : sequence of se3ds_gym.Demonstration
            One or more demonstrations in one position unit and one frame, prepared by
            :func:`se3ds_gym.prepare_demos` with ``smoothing_window`` and ``align_attractor``
            (pass them unsmoothed: ``fit`` smooths them itself unless ``smoothing_window=0``).
            Their twists, if any, are not used (velocities are estimated from the prepared
            poses).
        y : None
            Ignored (scikit-learn convention).

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Empty input, mixed units or frames, a demo that does not move in the blocks the
            model learns (:func:`se3ds_gym.demonstration.check_motion`), invalid hyperparameters,
            a ``stability_margin`` the demos' time step cannot follow, or more components than
            the data supports.
        se3ds_gym.SolverError
            A convex program did not reach an optimal, certified solution (``.status`` holds
            the solver status).
        """
        demos = check_demos(demos)
        h = self._hyper()
        check_motion(demos, position=self._HAS_POS, orientation=self._HAS_QUAT)
        prep = prepare_demos(
            demos, smoothing_window=h["smoothing_window"], align_attractor=h["align_attractor"]
        )
        pos, quat, lin_t = prep.pos, prep.quat, prep.lin_vel
        p_att, q_att = prep.attractor_pos, prep.attractor_quat
        time_scale = prep.time_scale
        margin = h["stability_margin"]
        max_margin = MAX_MARGIN_STEP * time_scale / prep.dt
        if not margin < max_margin:
            raise ValueError(
                f"stability_margin: {margin:g} asks every system to decay at "
                f"{margin:g} / T = {margin / time_scale:.4g} 1/s (T = {time_scale:.4g} s, the "
                f"mean demo duration), faster than one explicit Euler step of the demos' time "
                f"step ({prep.dt:.4g} s) can follow; these demos allow stability_margin < "
                f"{MAX_MARGIN_STEP:.4g} T / dt = {max_margin:.4g}"
            )

        mixture, info = fit_mixture(
            pos if self._HAS_POS else None,
            quat if self._HAS_QUAT else None,
            q_att if self._HAS_QUAT else None,
            n_components=h["n_components"],
            orientation_weight=h["orientation_weight"],
            covariance_floor=h["covariance_floor"],
            orientation_covariance_floor=h["orientation_covariance_floor"],
            random_state=h["random_state"],
            max_samples=MAX_CLUSTER_SAMPLES,
            background_weight=h["background_weight"],
        )
        k = mixture.n_components
        has_bg = h["background_weight"] > 0
        # Learned state is computed into ``learned`` and assigned only once every step has
        # succeeded, so that a failed refit leaves the previous fit intact.
        learned = {
            "mixture_": mixture,
            "background_": bool(has_bg),
            "attractor_pos_": p_att,
            "attractor_quat_": q_att,
            "n_components_": k,
            "bic_": dict(zip(info["candidates"], info["bic"], strict=True)),
            "time_scale_": time_scale,
            "dt_": prep.dt,
            "pos_unit_": prep.pos_unit,
            "frame_": prep.frame,
            "pos_bounds_": np.stack([pos.min(axis=0), pos.max(axis=0)]),
            "move_": None,
            **self._initial_systems(k),
        }
        kernel = self._kernel_arrays(mixture, p_att, q_att, learned["A_pos_"], learned["A_quat_"])
        gamma = self._gamma_raw(pos, quat, kernel)
        status = {}
        training_mse = {}
        blocks = []
        if self._HAS_POS:
            blocks.append(("position", pos - p_att, lin_t))
        if self._HAS_QUAT:
            xd = np.concatenate([chart_velocity(q_att, d.quat, d.t) for d in prep.demos])
            blocks.append(("orientation", chart(q_att, quat), xd))
        program = []
        for name, x, y in blocks:
            p = np.eye(3)
            if h[f"{name}_lyapunov"] == "learned":
                p, status[f"{name}_lyapunov"], _ = learn_lyapunov(
                    x,
                    y,
                    max_condition=MAX_CONDITION,
                    max_samples=MAX_LYAPUNOV_SAMPLES,
                    solver=h["solver"],
                    what=f"{name} Lyapunov matrix",
                )
            g = gamma
            if has_bg:
                # the background system is fixed: a uniform return at the background rate
                a_bg = -(max(margin, BACKGROUND_MARGIN) / time_scale) * np.eye(3)
                y = y - gamma[:, -1:] * (x @ a_bg.T)
                g = gamma[:, :-1]
            opts = dict(
                margin=margin,
                ridge=h["ridge"],
                time_scale=time_scale,
                what=f"{name} systems",
                step_s=prep.dt,
            )
            program.append((name, p, (g, x, y, p, opts)))
        sols = solve_linear_systems_joint(
            [b for _, _, b in program], solver=h["solver"], what="linear systems"
        )
        for (name, p, _), sol in zip(program, sols, strict=True):
            a = np.empty((k, 3, 3))
            a[: sol.a.shape[0]] = sol.a
            if has_bg:
                a[-1] = -(max(margin, BACKGROUND_MARGIN) / time_scale) * np.eye(3)
            status[f"{name}_systems"] = sol.status
            training_mse[name] = sol.objective
            if name == "position":
                learned["A_pos_"], learned["P_pos_"] = a, p
            else:
                learned["A_quat_"], learned["P_quat_"] = a, p
        learned["solver_status_"] = status
        learned["training_mse_"] = training_mse
        if h["convergence_horizon"] is not None:  # raises here if the demos' step cannot follow
            floor_constants(
                h["convergence_horizon"] * time_scale,
                p_pos=learned["P_pos_"] if self._HAS_POS else None,
                p_quat=learned["P_quat_"] if self._HAS_QUAT else None,
                pos_bounds=learned["pos_bounds_"],
                attractor_pos=p_att,
                dt=prep.dt,
            )
        for attr, value in learned.items():
            setattr(self, attr, value)
        self.n_params_ = self._count_params()
        self._build_kernel()
        return self

    def _count_params(self) -> int:
        n = self.mixture_.n_params
        k = self.n_components_ - int(self.background_)  # the background's systems are fixed
        if self._HAS_POS:
            n += 3 + 9 * k + (6 if self._lyapunov_learned("position") else 0)
        if self._HAS_QUAT:
            n += 3 + 9 * k + (6 if self._lyapunov_learned("orientation") else 0)
        return n

    def _lyapunov_learned(self, block: str) -> bool:
        p = self.P_pos_ if block == "position" else self.P_quat_
        return not np.array_equal(p, np.eye(3))

    # ------------------------------------------------------------------ evaluation
    @classmethod
    def _kernel_arrays(
        cls, mixture, attractor_pos, attractor_quat, a_pos, a_quat, p_pos=None, p_quat=None,
        floor=None, warp=None,
    ) -> dict:  # fmt: skip
        """The arrays of :mod:`policies._kernels` for these parameters (``floor``: the
        constants of :mod:`policies._horizon`; None, the default, for no floor; ``warp``: the
        :class:`policies._move.Warp` of a moved model, whose ``attractor_*`` are then the
        learned goal; None for none)."""
        arrays = mixture.kernel_arrays()
        arrays.update(
            has_pos=bool(cls._HAS_POS),
            has_quat=bool(cls._HAS_QUAT),
            a_pos=np.ascontiguousarray(a_pos),
            p_att=np.ascontiguousarray(attractor_pos),
            a_quat=np.ascontiguousarray(a_quat),
            q_att=np.ascontiguousarray(attractor_quat),
            basis_att=np.ascontiguousarray(s3_tangent_basis(attractor_quat)),
            r_att=np.ascontiguousarray(matrix_from_quat(attractor_quat)),
            p_pos=np.ascontiguousarray(np.eye(3) if p_pos is None else p_pos, dtype=float),
            p_quat=np.ascontiguousarray(np.eye(3) if p_quat is None else p_quat, dtype=float),
            floor=np.zeros(4) if floor is None else np.ascontiguousarray(floor, dtype=float),
            moved=warp is not None,
            move=np.zeros(MOVE_SIZE) if warp is None else warp.pack(),
        )
        return arrays

    def _learned_goal(self):
        """``(p*, q*)``: the goal the systems were fitted for (the attractor, unless the model
        was moved by :meth:`with_attractor`)."""
        move = getattr(self, "move_", None)
        if move is None:
            return self.attractor_pos_, self.attractor_quat_
        return learned_goal(self.attractor_pos_, self.attractor_quat_, move)

    def _floor_constants(self, horizon) -> np.ndarray:
        """The floor's constants (:mod:`policies._horizon`) for ``horizon`` mean demo durations
        (None: no floor); for a moved model, those of the learned field for the warped starts
        (:mod:`policies._move`)."""
        move = getattr(self, "move_", None)
        return floor_constants(
            None if horizon is None else horizon * self.time_scale_,
            p_pos=self.P_pos_ if self._HAS_POS else None,
            p_quat=self.P_quat_ if self._HAS_QUAT else None,
            pos_bounds=self.pos_bounds_,
            attractor_pos=self._learned_goal()[0],
            dt=self.dt_,
            pos_shift=None if move is None or not self._HAS_POS else move.delta,
        )

    def _build_kernel(self) -> None:
        horizon = check_horizon(getattr(self, "convergence_horizon", None))
        move = getattr(self, "move_", None)
        self.move_ = move
        self.warp_ = None if move is None else build_warp(self, move)
        self.floor_ = self._floor_constants(horizon)
        p_att, q_att = self._learned_goal()
        self._kernel = self._kernel_arrays(
            self.mixture_, p_att, q_att, self.A_pos_, self.A_quat_, self.P_pos_, self.P_quat_,
            self.floor_, self.warp_,
        )  # fmt: skip

    def _gamma_raw(self, pos, quat, kernel=None):
        _, _, g = _kernels.evaluate(
            self._kernel if kernel is None else kernel,
            np.ascontiguousarray(pos),
            np.ascontiguousarray(quat),
            want_gamma=True,
        )
        return g

    def _check_fitted(self) -> None:
        check_is_fitted(self, ("_kernel", "n_params_"))

    def predict(self, pos, quat):
        """World-frame twist commanded at one or a batch of poses.

        Parameters
        ----------
        pos : array_like, shape (3,) or (B, 3)
            Positions in the training demos' unit and frame.
        quat : array_like, shape (4,) or (B, 4)
            Orientations, unit quaternions wxyz (``q`` and ``-q`` give the same twist).

        Returns
        -------
        lin_vel : ndarray, shape (3,) or (B, 3)
            Linear velocity, demo unit per second, world frame (zero for
            :class:`QuaternionDS`, which does not model position).
        ang_vel : ndarray, shape (3,) or (B, 3)
            Angular velocity, rad/s, world frame (zero for :class:`LPVDS`, which does not model
            orientation).
        """
        self._check_fitted()
        p, q, single = _kernels.checked_poses(pos, quat)
        lin, ang, _ = _kernels.evaluate(self._kernel, p, q)
        if single:
            return lin[0], ang[0]
        return lin, ang

    def predict_tangent(self, pos, quat):
        """The flow of :meth:`predict` in the coordinates it is defined in: the linear velocity
        and the velocity of the orientation's tangent coordinates ``x = chart(q)`` at ``q*``
        (:mod:`policies._chart`; ``omega = R(q*) J_l(2x) (2 xdot)``); for a moved model, at its
        new goal ``attractor_quat_``.

        Parameters
        ----------
        pos : array_like, shape (3,) or (B, 3)
        quat : array_like, shape (4,) or (B, 4)
            wxyz.

        Returns
        -------
        lin_vel : ndarray, shape (3,) or (B, 3)
            Demo unit per second, world frame (as :meth:`predict`).
        chart_vel : ndarray, shape (3,) or (B, 3)
            ``xdot``, 1/s (zero for :class:`LPVDS`).
        """
        self._check_fitted()
        p, q, single = _kernels.checked_poses(pos, quat)
        if self.warp_ is None:
            lin, xdot, _ = _kernels.evaluate(self._kernel, p, q, want_chart=True)
        else:  # the chart at the new goal
            lin, ang, _ = _kernels.evaluate(self._kernel, p, q)
            q_att = self.attractor_quat_
            xdot = chart_velocity_from_angular_velocity(q_att, chart(q_att, q), ang)
        if single:
            return lin[0], xdot[0]
        return lin, xdot

    def gamma(self, pos, quat):
        """Mixing weights of the K components (mirrored pairs summed) at one or a batch of poses.

        Parameters
        ----------
        pos : array_like, shape (3,) or (B, 3)
        quat : array_like, shape (4,) or (B, 4)
            wxyz.

        Returns
        -------
        ndarray, shape (K,) or (B, K)
            Nonnegative, each row sums to one.
        """
        self._check_fitted()
        p, q, single = _kernels.checked_poses(pos, quat)
        g = self._gamma_raw(p, q)
        return g[0] if single else g

    # ------------------------------------------------------------------ moving the goal
    def with_attractor(self, pos, quat):
        """A new fitted model whose goal is the pose ``(pos, quat)``; this one is left as it is.

        The learned field is carried to the new goal by a diffeomorphism of the state space
        that is the identity away from the goal (near the demos' starts, for a move small
        against the demos' reach), a rigid motion near it, and smooth in between: the moved
        field is the learned one pulled back, ``Dphi^{-1} f(phi(s))`` (:mod:`policies._move` has
        the design and the proof). So it is globally asymptotically stable at the new goal with
        the learned rate and, with a ``convergence_horizon``, every start in the demos' box
        scaled by 2, any orientation, is within the floor's tolerance of the new goal within
        the horizon (the floor's constants are computed again for the warped starts). The
        moved model is checked with :func:`policies.check_stability` (states in the box and in
        the warp's support) before it is returned. A model moved twice keeps the field of the
        fit (the second move replaces the first); moving back to the fitted goal gives the
        fitted model. Its file saves and loads like any other. How far a goal may move before
        the reproduction suffers: BENCHMARKS.md ("Moving the goal").

        A model without an orientation block keeps ``quat`` as its reference orientation
        (``attractor_quat_``, unused); one without a position block keeps ``pos``
        (``attractor_pos_``).

        Parameters
        ----------
        pos : array_like, shape (3,)
            New goal position, the demos' unit and frame.
        quat : array_like, shape (4,)
            New goal orientation, unit quaternion wxyz (``quat`` and ``-quat`` give the same
            model).

        Returns
        -------
        same class as self

        Raises
        ------
        ValueError
            A pose of the wrong shape, not finite or not a unit quaternion, a goal position
            outside the demos' box scaled by 2 about its centre (where the guarantee is
            stated), or a horizon the demos' step cannot guarantee from the warped starts.
        CertificateError
            The moved model failed :func:`policies.check_stability`.
        """
        import copy

        from policies.stability import check_stability

        self._check_fitted()
        p_new, q_new = check_goal(self.pos_bounds_, pos, quat)
        p0, q0 = self._learned_goal()
        move = goal_move(p0, q0, p_new, q_new)
        moved = clone(self)
        for name, value in vars(self).items():
            if name.endswith("_") and not name.startswith("_"):
                setattr(moved, name, copy.deepcopy(value))
        moved.attractor_pos_, moved.attractor_quat_ = p_new, q_new
        moved.move_ = move
        extent = float(np.linalg.norm(np.diff(self.pos_bounds_, axis=0)))
        if np.linalg.norm(move.delta) <= 1e-12 * extent and np.linalg.norm(move.rotvec) <= 1e-12:
            moved.move_ = None  # the fitted goal itself (up to rounding): the fitted model
            moved.attractor_pos_, moved.attractor_quat_ = p0.copy(), q0.copy()
        try:
            moved._build_kernel()
        except ValueError as exc:  # the horizon floor, from the warped starts
            raise ValueError(f"with_attractor: {exc}") from None
        if moved.move_ is not None:
            report = check_stability(moved, n_states=CERTIFY_STATES, random_state=0)
            if not report.passed:
                raise CertificateError(
                    f"{type(self).__name__}.with_attractor: the moved model fails "
                    f"check_stability ({report})"
                )
        return moved
