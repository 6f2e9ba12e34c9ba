"""A pose policy that follows non-monotone demonstrations: an accurate regressor made stable by
a learned non-quadratic Lyapunov function (CLF-DM on R^3 x S^3), with a guaranteed time to
converge.

State and regressor
-------------------
``e = p - p*`` (demo units), ``x = chart(q)`` (:mod:`policies._chart`: ``|x| <= pi/2``,
``chart(q) = chart(-q)``) and ``z = [e, w x]`` with ``w`` in demo units per rad. The regressor is
a prior flow ``f0`` (:class:`policies.clf.prior.SE3LPVDSPrior`: an SE3LPVDS flow plus a wide
regression of what it misses; ``f0 = 0`` with ``prior=None``) plus a Gaussian-kernel
(Nadaraya-Watson) regression of the residual ``r_i = zd_i - f0(z_i)`` of the demonstrated
velocities ``zd_i`` at the samples ``z_i``, with a pull toward the local data::

    f(z) = f0(z) + a(d) sum_i w_i(z) (r_i + kappa (z_i - z))
                 + kappa_far b(d) sum_i w_i(z) (z_i - z),
    w_i ~ exp(-|z - z_i|^2 / (2 h^2)),
    a(d) = exp(-max(0, d - c_0)^2 / (2 c_r^2)),   b(d) = 1 - exp(-(d / c_f)^4 / 2)

(weights normalised, computed relative to the nearest sample so that they never underflow; ``d``
the distance to the nearest sample; without a prior ``a = 1``). On the demonstrations ``f``
reproduces them; a few bandwidths away it is the prior's flow, which carries a start's offset
along instead of pulling it onto the nearest demonstration; far away it heads back to the data.
The residual's reach ``c_0, c_r`` is at most a few local spacings between demonstrations (near
one it must not pull toward another that runs close by). Each block's speed is clipped to twice
the largest demonstrated speed. ``w``, ``h`` and the wide bandwidth are chosen from the demos
(:mod:`policies.clf.selection`); the other constants are in :mod:`policies.clf.fit`.

Lyapunov function and guarantee
-------------------------------
``V(p, q) = W_p(e / s_p) + W_q(x / s_q)``, one WSAQF per block (:mod:`policies.clf.lyapunov`,
fitted so that the demonstrations descend it), ``s`` the blocks' RMS spreads. A rate ``c``
(:mod:`policies.clf.guarantee`) is chosen so that ``V`` falling by ``c dt V`` at every Euler step
of the demos' step ``dt`` brings every start in the demos' box scaled by 2, with any
orientation, within 1 % of the extent and 0.05 rad of the goal in ``N dt`` seconds
(``certificate_.convergence_time_s``), at most ``convergence_horizon`` mean demo durations.

Twist
-----
With ``g_b = grad_b V`` and the contraction ``u_s = -k_s (e, x)``, ``k_s = (1 - sqrt(1 - 1.01
c dt)) / dt``:

1. Blend. ``f~ = (1 - beta) f + beta u_s`` with ``beta = 1`` at the attractor (a Gaussian of
   radius ``r0`` in ``z``) and at the rotations by pi (a smoothstep from ``|x| = 0.85 pi / 2`` to
   ``pi / 2``), so ``f~(0) = 0`` and near ``|x| = pi/2`` the orientation heads inward.
2. Correction. In the spread-scaled coordinates ``xi = (e / s_p, x / s_q)``, ``u_c`` is the
   closest velocity to ``f~`` along which the total ``V`` falls at ``c_c = 1.5 c``, closest in
   the metric ``N = I + b (I - f^ f^T)`` (``f^`` the unit flow):
   ``u_c = f~ - lam N^-1 g``, ``lam = max(0, g . f~ + c_c V) / (g . N^-1 g)`` (in ``xi``).
   ``b`` is :data:`policies.clf.fit.ALONG_FLOW` where ``f~`` descends ``V`` but too slowly, so
   that the flow is sped up along its own path rather than turned off it, and fades to 0 (the
   plain closest velocity) as ``f~`` turns level or uphill or is slow against the speed the
   rate needs (:mod:`policies.clf.kernel`). One block may climb its own ``W_b`` while the other
   descends faster, as a demonstration that moves away from the goal position while it turns
   toward the goal orientation does.
3. Step. The first of ``u_j = (1 - l_j) u_c + l_j u_s``, ``l_j = 0, 1/2, 3/4, 7/8, 15/16``, whose
   explicit Euler step (:func:`se3ds_gym.integrate_pose` at ``dt``) gives
   ``V' <= V - (1 + 1e-6) c dt V``; if none does, ``u_s`` itself.
4. Far field. Where ``max_j |z_j|`` exceeds ``1e6`` extents, ``u = -(v_far / |z|) z`` (computed
   in a scaled form: nothing in it overflows at any finite pose).

The twist is ``v = u_p``, ``omega = R(q*) J_l(2x) (2 u_q)`` (the chart velocity ``u_q``,
:func:`policies._chart.angular_velocity_from_chart_velocity`). The emitted twist is always one
of these, in every branch.

Stability and time argument
---------------------------
1. ``W_p``, ``W_q`` are positive definite, radially unbounded, C^1, convex, and shrink under
   contraction: ``W(t y) <= t^2 W(y)`` for ``0 <= t <= 1``, hence ``y . grad W >= 2 W``
   (:mod:`policies.clf.lyapunov`). So ``grad V != 0`` away from the attractor, where ``V > 0``.
2. One step of the contraction is exact and decreasing. ``e' = e - dt k_s e = (1 - kappa) e``
   with ``kappa = k_s dt``. Its angular velocity is ``omega = -2 k_s R(q*) x`` (``J_l(2x) x =
   x``), a rotation about the fixed world axis ``R(q*) x^``, and ``exp(omega dt) q* Exp(x) = q*
   Exp(-kappa x) Exp(x) = q* Exp((1 - kappa) x)``: the chart point is ``(1 - kappa) x``, on the
   same hemisphere. By 1, ``V' <= (1 - kappa)^2 V = (1 - 1.01 c dt) V``. (The far field is a
   contraction too, with ``t = 1 - dt v_far / |z|`` in ``(0, 1)``: ``V' <= t^2 V < V``.)
3. Every step within the far field's radius decreases ``V`` at the guaranteed rate: the
   emitted twist is a candidate that passed the check of step 3, or the contraction, which
   passes it by 2 (beyond the radius, ``V`` falls at every step, more slowly, until the pose is
   within it: a file cannot make ``dt v_far`` larger than twice the extent,
   :mod:`policies.clf.schema`). Hence, along the Euler rollout at ``dt``,
   ``V_n <= (1 - c dt)^n V_0`` from every pose within the radius, and from every start in the
   box the pose is within the tolerances after ``N`` steps (:mod:`policies.clf.guarantee`).
   ``V`` never rises, and no step can be smaller than the contraction's: nothing can stall the
   flow.
4. Continuous time. ``g . u_c <= -c_c V`` (``N^-1`` is positive definite, so ``lam`` is
   defined and the bound met with equality when it acts);
   ``g . u_s = -k_s (y_p . grad W_p + y_q . grad W_q)
   <= -2 k_s V <= -1.01 c V`` (``2 (1 - sqrt(1 - a)) >= a``); their convex combinations satisfy
   ``Vdot <= -c V`` too, and so does every velocity in the convex hull of nearby values (the
   Filippov solutions where the selection of step 3, the blend or the kernel's truncation
   switch): ``V`` decays exponentially at rate ``c`` in continuous time as well, wherever ``V``
   is differentiable.
5. Rotations by pi. ``W_q`` is not even, so ``V`` jumps across ``|x| = pi/2``, where the
   representative switches from ``x`` to ``-x``. There ``beta = 1``, and every candidate has
   ``x . u_q < 0`` (``x . u_s = -k_s |x|^2``, and the correction adds ``-lam s_q^2 x . g_q <= 0``
   by 1): a solution starting on the set enters the open ball at once, where the chart is a
   diffeomorphism and 4 applies. (The discrete argument 3 needs no continuity at all: it uses
   the value of ``V`` after the step, as computed.)
6. Both covers: every quantity is a function of ``chart(q) = chart(-q)``, so ``q`` and ``-q``
   have the same twist.

Hence ``(p*, +-q*)`` is globally asymptotically stable on R^3 x S^3, exponentially in ``V``,
for the continuous flow and for its Euler rollout at ``dt``, with the stated time.
:func:`policies.check_clf_certificate` samples poses and checks both bounds (``Vdot <= -c V``
and ``V' <= (1 - c dt) V``); ``fit`` refuses a model that fails, and ``load`` re-checks it.
"""

from __future__ import annotations

import numbers

import numpy as np
from sklearn.base import BaseEstimator, clone

from policies import _kernels
from policies.clf import kernel as _kernel
from policies.clf.file import file_schema, from_state, load_clf, save_clf
from policies.clf.fit import fitted_state
from policies.clf.guarantee import MAX_HORIZON
from policies.clf.lyapunov import WSAQF
from policies.clf.prior import SE3LPVDSPrior, flow_velocity
from se3ds_gym.errors import CertificateError
from se3ds_gym.preparation import check_align_attractor, check_smoothing_window
from se3ds_gym.validation import check_is_fitted

__all__ = ["CLFSE3DS", "MAX_HORIZON", "CertificateError"]

#: States per call of the compiled kernel in :meth:`CLFSE3DS.predict` (bounds its memory).
PREDICT_CHUNK = 65536


def _auto_or_positive(name, value):
    if isinstance(value, str) and value == "auto":
        return "auto"
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 < value < np.inf:
        raise ValueError(f'{name}: expected "auto" or a finite number > 0, got {value!r}')
    return float(value)


class CLFSE3DS(BaseEstimator):
    """Globally asymptotically stable pose policy that follows non-monotone demonstrations and
    converges within a guaranteed time.

    A kernel regression of what an SE3LPVDS flow misses near the demonstrated velocities (or,
    with ``prior=None``, of the velocities themselves), corrected wherever it would make a
    learned non-quadratic Lyapunov function fall too slowly (see :mod:`policies.clf.estimator`
    for the model and the proof). BENCHMARKS.md compares the variants and says how the fixed
    choices were made.

    Parameters
    ----------
    bandwidth : "auto" or float
        Narrow kernel width ``h``: ``"auto"`` from the demos' sampling
        (:func:`policies.clf.selection.narrow_bandwidth`), or a fraction of the demos' extent
        (bounding-box diagonal).
    orientation_scale : "auto" or float
        ``w`` in the kernel distance: ``"auto"`` by leave-one-demo-out cross-validation
        (:func:`policies.clf.selection.select_scales`), or demo extents per rad.
    prior : SE3LPVDSPrior or None
        The prior flow ``f0`` whose residual the kernel regression models (None: none; the
        regression alone, closest to the training demos and fastest, but a new start follows
        the nearest training demo).
    lyapunov : WSAQF
        The Lyapunov function of each block.
    convergence_horizon : float
        Guaranteed time to converge, in mean demo durations, from every start in the demos'
        box scaled by 2 with any orientation, to within 1 % of the extent and 0.05 rad
        (:mod:`policies.clf.guarantee`); at most :data:`MAX_HORIZON`. The stated time is
        ``certificate_.convergence_time_s``.
    max_samples : int
        Largest number of training samples the regression keeps (evenly strided).
    smoothing_window : float
        Savitzky-Golay window in s (:func:`se3ds_gym.prepare_demos`).
    align_attractor : bool
        Align the demos' ends to the common goal (:func:`se3ds_gym.prepare_demos`).
    certify : bool
        Run :func:`policies.check_clf_certificate` at the end of ``fit`` and refuse a failure.
    random_state : int or None
        Seed of the WSAQF initialisation and of the prior's mixture.

    Attributes
    ----------
    attractor_pos_ : ndarray, shape (3,)
    attractor_quat_ : ndarray, shape (4,)
        wxyz.
    samples_ : ndarray, shape (M, 6)
        Regression samples ``z_i = [p - p*, w chart(q)]``.
    targets_ : ndarray, shape (M, 6)
        Their regression targets (demo units / s): the demonstrated velocities ``zd_i``, minus
        the prior's ``f0(z_i)`` when there is one.
    flow_ : SE3LPVDS or None
        The prior's SE3LPVDS flow.
    wide_samples_ : ndarray, shape (Mw, 6) or None
        The wide regression's samples (None without it, as the next two).
    wide_values_ : ndarray, shape (Mw, 8) or None
        The SE3LPVDS residual at them and its blocks' squared norms.
    spacing_ : ndarray, shape (M,) or None
        Distance from each sample to the nearest sample of another demo (+inf with one demo).
    lyapunov_pos_, lyapunov_quat_ : WSAQFParams
        ``P0`` (3, 3), ``P`` (L, 3, 3), ``mu`` (L, 3) of each block's WSAQF.
    lyapunov_objective_ : dict of str to float
    scales_ : DataScales
        What the fit measured and chose (time scale, step, extent, ``w``, ``h``, wide bandwidth,
        spreads, speeds; :class:`policies.clf.fit.DataScales`).
    selection_ : Selection
        The cross-validation behind ``w`` and the wide bandwidth.
    guarantee_ : Guarantee
        The rates of ``V`` by level (1/s), its levels and the time they guarantee.
    move_ : GoalMove or None
        For a model moved by :meth:`with_attractor`, the move from the goal it was fitted for
        (:class:`policies.clf.move.GoalMove`); None otherwise.
    pos_bounds_ : ndarray, shape (2, 3)
    pos_unit_, frame_ : str
    certificate_ : CertificateReport or None
    n_params_ : int

    Examples
    --------
    Fit on the demos shipped for ``se3ds_gym/PlateMoving-v0`` (m, world frame), then move the
    fitted policy to a goal 2 cm further along x (re-certified):

    >>> import numpy as np
    >>> from policies import CLFSE3DS
    >>> from se3ds_gym.envs import load_default_demos
    >>> demos = load_default_demos("se3ds_gym/PlateMoving-v0")
    >>> model = CLFSE3DS().fit(demos)
    >>> v, omega = model.predict(demos[0].pos[0], demos[0].quat[0])  # m/s, rad/s
    >>> v.shape, omega.shape
    ((3,), (3,))
    >>> model.certificate_.convergence_time_s > 0
    True
    >>> goal_pos = model.attractor_pos_ + [0.02, 0.0, 0.0]
    >>> moved = model.with_attractor(goal_pos, model.attractor_quat_)
    >>> bool(np.allclose(moved.attractor_pos_, goal_pos))
    True
    >>> v, omega = moved.predict(goal_pos, model.attractor_quat_)  # at rest at the new goal
    >>> float(np.abs(np.concatenate([v, omega])).max()) < 1e-9
    True
    """

    _HAS_POS = True
    _HAS_QUAT = True

    def __init__(
        self,
        bandwidth="auto",
        *,
        orientation_scale="auto",
        prior=SE3LPVDSPrior(),  # noqa: B008 - a parameter object, cloned before any change
        lyapunov=WSAQF(),  # noqa: B008
        convergence_horizon=20.0,
        max_samples=3000,
        smoothing_window=0.3,
        align_attractor=True,
        certify=True,
        random_state=0,
    ):
        self.bandwidth = bandwidth
        self.orientation_scale = orientation_scale
        self.prior = prior
        self.lyapunov = lyapunov
        self.convergence_horizon = convergence_horizon
        self.max_samples = max_samples
        self.smoothing_window = smoothing_window
        self.align_attractor = align_attractor
        self.certify = certify
        self.random_state = random_state

    def set_params(self, **params):
        """scikit-learn's ``set_params``; a nested parameter (``prior__agreement_power``) is set
        on a copy of the parameter object, never on an object another estimator may share (the
        default's)."""
        for key in {k.split("__", 1)[0] for k in params if "__" in k}:
            if getattr(self, key, None) is not None:
                setattr(self, key, clone(getattr(self, key)))
        return super().set_params(**params)

    # ------------------------------------------------------------------ hyperparameters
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
        h = {
            "bandwidth": _auto_or_positive("bandwidth", self.bandwidth),
            "orientation_scale": _auto_or_positive("orientation_scale", self.orientation_scale),
            "smoothing_window": check_smoothing_window(self.smoothing_window),
            "align_attractor": check_align_attractor(self.align_attractor),
        }
        if self.prior is not None and not isinstance(self.prior, SE3LPVDSPrior):
            raise ValueError(f"prior: expected an SE3LPVDSPrior or None, got {self.prior!r}")
        h["prior"] = None if self.prior is None else self.prior.check_params()
        if not isinstance(self.lyapunov, WSAQF):
            raise ValueError(f"lyapunov: expected a WSAQF, got {self.lyapunov!r}")
        self.lyapunov.check_params()
        h["lyapunov"] = self.lyapunov
        ch = self.convergence_horizon
        if isinstance(ch, bool) or not isinstance(ch, numbers.Real) or not 0 < ch <= MAX_HORIZON:
            raise ValueError(
                f"convergence_horizon: expected a number in (0, {MAX_HORIZON:g}] (mean demo "
                f"durations), got {ch!r}"
            )
        h["convergence_horizon"] = float(ch)
        ms = self.max_samples
        if isinstance(ms, bool) or not isinstance(ms, numbers.Integral) or ms < 1:
            raise ValueError(f"max_samples: expected an int >= 1, got {ms!r}")
        h["max_samples"] = int(ms)
        if not isinstance(self.certify, (bool, np.bool_)):
            raise ValueError(f"certify: expected a bool, got {self.certify!r}")
        rs = self.random_state
        if rs is not None and (
            isinstance(rs, bool) or not isinstance(rs, numbers.Integral) or not 0 <= rs < 2**32
        ):
            raise ValueError(
                f"random_state: expected None or a seed, an int in [0, 2**32 - 1], got {rs!r}"
            )
        h["random_state"] = rs
        return h

    # ------------------------------------------------------------------ fit
    def fit(self, demos, y=None):
        """Fit the prior flow, the regression and the two Lyapunov functions, then certify the
        model.

        Parameters
        ----------
        demos : sequence of se3ds_gym.Demonstration
            One or more demonstrations in one position unit and one frame.
        y : None
            Ignored (scikit-learn convention).

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Empty input, mixed units or frames, invalid hyperparameters, or a horizon the
            demos' time step cannot follow.
        se3ds_gym.SolverError
            The prior's convex programs failed (:meth:`policies.SE3LPVDS.fit`).
        CertificateError
            The fitted model failed :func:`policies.check_clf_certificate` (with ``certify``);
            the estimator is left as it was.
        """
        h = self.check_params()
        state = fitted_state(h, demos)
        candidate = from_state(clone(self), state)
        report = None
        if self.certify:
            from policies.clf.certificate import check_clf_certificate

            report = check_clf_certificate(candidate)
            if not report.passed:
                raise CertificateError(f"{type(self).__name__}.fit: {report.reason}")
        state["certificate_"] = report
        from_state(self, state)
        return self

    # ------------------------------------------------------------------ evaluation
    def _check_fitted(self) -> None:
        check_is_fitted(self, ("_kernel",))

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
            Demo unit per second, world frame.
        ang_vel : ndarray, shape (3,) or (B, 3)
            rad/s, world frame.
        """
        self._check_fitted()
        p, q, single = _kernels.checked_poses(pos, quat)
        n = p.shape[0]
        if n <= PREDICT_CHUNK:
            lin, ang = self._twist(p, q)
        else:
            lin, ang = np.empty((n, 3)), np.empty((n, 3))
            for a in range(0, n, PREDICT_CHUNK):
                b = min(n, a + PREDICT_CHUNK)
                lin[a:b], ang[a:b] = self._twist(p[a:b], q[a:b])
        return (lin[0], ang[0]) if single else (lin, ang)

    def _twist(self, p, q):
        geo, lyap, tree, wide, scalars, move = self._kernel
        reg = None
        rp, rq = p, q
        if move is not None:
            rp, rq = _kernel.warp_poses(move, scalars.w, p, q)
            reg = (rp, rq, move.frame)
        prior = None
        if self.flow_ is not None:
            prior = flow_velocity(self.flow_, scalars.w, rp, rq)
        return _kernel.evaluate(geo, lyap, tree, wide, scalars, p, q, prior, reg)

    def with_attractor(self, pos, quat):
        """A new fitted model whose goal is the pose ``(pos, quat)``; this one is left as it is.

        The learned regression is kept where it was learned and bent smoothly into the new
        goal; the Lyapunov function, the correction and the time guarantee are centred on the
        new goal, and the moved model is certified again (:mod:`policies.clf.move` has the
        design and the stability argument). A model moved twice keeps the regression of the
        first fit (the second move replaces the first). How far a goal may move before the
        reproduction suffers: BENCHMARKS.md ("Moving the goal").

        Parameters
        ----------
        pos : array_like, shape (3,)
            New goal position, the demos' unit and frame.
        quat : array_like, shape (4,)
            New goal orientation, unit quaternion wxyz.

        Returns
        -------
        CLFSE3DS

        Raises
        ------
        ValueError
            A pose of the wrong shape, not finite or not a unit quaternion, or a goal outside
            the demos' box scaled by 2 (where the guarantee is stated).
        CertificateError
            The moved model failed its certificate (with ``certify``).
        """
        from policies.clf.move import goal_move, learned_goal
        from se3ds_gym.validation import check_array, check_quat_wxyz

        self._check_fitted()
        p_new = check_array(pos, "with_attractor: pos", (3,))
        q_new = check_quat_wxyz(
            check_array(quat, "with_attractor: quat", (4,)), "with_attractor: quat"
        )
        lo, hi = self.pos_bounds_
        centre, side = 0.5 * (lo + hi), hi - lo
        if np.any(np.abs(p_new - centre) > side * (1 + 1e-9)):
            raise ValueError(
                f"with_attractor: the goal {p_new.tolist()} lies outside the demos' box scaled "
                f"by 2 ({(centre - side).tolist()} to {(centre + side).tolist()})"
            )
        p0, q0 = self.attractor_pos_, self.attractor_quat_
        if self.move_ is not None:
            p0, q0 = learned_goal(p0, q0, self.move_)
        state = {k: getattr(self, k) for k in vars(self) if k.endswith("_")}
        state.update(
            attractor_pos_=p_new,
            attractor_quat_=q_new,
            move_=goal_move(p0, q0, p_new, q_new),
            certificate_=None,
        )
        from policies.clf.fit import count_params, moved_guarantee

        state["guarantee_"] = moved_guarantee(self.check_params(), state, self)
        state["n_params_"] = count_params(state)
        candidate = from_state(clone(self), state)
        if self.certify:
            from policies.clf.certificate import check_clf_certificate

            report = check_clf_certificate(candidate)
            if not report.passed:
                raise CertificateError(f"{type(self).__name__}.with_attractor: {report.reason}")
            candidate.certificate_ = report
        return candidate

    def lyapunov_value(self, pos, quat):
        """The certificate ``V`` at one or a batch of poses (same shapes as :meth:`predict`).

        Returns
        -------
        float or ndarray, shape (B,)
            ``V >= 0``, zero only at ``(p*, +-q*)``; ``V(p, q) = V(p, -q)``.
        """
        self._check_fitted()
        p, q, single = _kernels.checked_poses(pos, quat)
        geo, lyap, _, _, scalars, _ = self._kernel
        v = _kernel.lyapunov(geo, lyap, scalars, p, q)
        return float(v[0]) if single else v

    # ------------------------------------------------------------------ persistence
    def save(self, path):
        """Write the fitted model to a versioned, code-free ``.npz`` model file
        (:mod:`se3ds_gym.model_file`, kind ``CLFSE3DS``; layout in :mod:`policies.clf.file`)."""
        self._check_fitted()
        return save_clf(self, path)

    @classmethod
    def file_schema(cls):
        """The schema of this kind's model file (:mod:`se3ds_gym.model_schema`; layout in
        :mod:`policies.clf.file`)."""
        return file_schema(cls)

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save`: every value it holds is checked against
        :meth:`file_schema` before the model is built, then its twist must be finite on its
        demos' box scaled by 100 and its certificate is checked again.

        Raises
        ------
        FileNotFoundError
        se3ds_gym.ModelFileError
            Not a model file, another kind or version, a member or header field outside the
            schema (the message names it and the bound), a model whose twist is not finite, or
            one that fails its certificate.
        """
        return load_clf(cls, path)
