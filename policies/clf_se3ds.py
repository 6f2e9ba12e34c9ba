"""A pose policy that follows non-monotone demonstrations: an accurate regressor made stable by
a learned non-quadratic Lyapunov function (CLF-DM on R^3 x S^3).

State and regressor
-------------------
``e = p - p*`` (demo units), ``x = chart(q)`` (:mod:`policies._chart`: ``|x| <= pi/2``,
``chart(q) = chart(-q)``) and ``z = [e, w x]`` with ``w`` in demo units per rad. The regressor is
a Gaussian-kernel (Nadaraya-Watson) regression of the demonstrated velocities ``zd_i`` on the
samples ``z_i``, with a pull toward the local data::

    f(z) = sum_i w_i(z) (zd_i + kappa (z_i - z)),   w_i ~ exp(-|z - z_i|^2 / (2 h^2))

(weights normalised, computed relative to the nearest sample so that they never underflow far
from the data). With a prior flow ``f0`` (``prior="se3lpvds"``: an :class:`policies.SE3LPVDS`
fitted to the same demonstrations, :mod:`policies._clf_prior`) the regression models only the
prior's residual, fades away from the samples, and a second pull brings states that are far
from every sample back toward them::

    f(z) = f0(z) + a(d) sum_i w_i(z) (r_i + kappa (z_i - z))
                 + kappa_far b(d) sum_i w_i(z) (z_i - z),            r_i = zd_i - f0(z_i),
    a(d) = exp(-max(0, d - c_0 h)^2 / (2 (c_r h)^2)),   b(d) = 1 - exp(-(d / (c_f h))^4 / 2),

``d`` the distance to the nearest sample, ``c_0``, ``c_r``, ``c_f`` = ``residual_radius``,
``residual_width``, ``far_pull_radius``, ``kappa_far`` = ``far_pull / T``. On the
demonstrations ``f`` reproduces them; a few bandwidths away it is the prior's flow, which
carries a start's offset along instead of pulling it onto the nearest demonstration; far away
(``d`` of the order of ``c_f h``) it heads back to the data (``prior="none"``: ``f0 = 0``,
``a = 1``). With ``prior="se3lpvds-wide"`` (:mod:`policies._clf_wide`) the prior is
``f0 = f_s + f_w``: ``f_s`` the SE3LPVDS flow and ``f_w`` a wide kernel regression (no pull)
of its residual, damped block by block where neighbouring demonstrations' residuals disagree; the
narrow regression models ``zd_i - f0(z_i)``, and its radius and fade width are also capped by
multiples of the local spacing between demonstrations (where they run close together, the
residual of one must not reach the other). Finally ``f`` is blended to ``-kappa z`` within
``r0`` of the attractor (so ``f(0) = 0``, whatever the prior) and each block's speed is clipped
to ``speed_limit`` times the largest demonstrated speed. The regressor needs no stability of
its own: the correction below applies to any continuous, bounded ``f`` with ``f(0) = 0``.

Lyapunov function and correction
--------------------------------
``V(p, q) = W_p(e / s_p) + W_q(x / s_q)``, one WSAQF per block (:mod:`policies._wsaqf`, fitted
to the demonstrations so that they descend it), ``s`` the blocks' RMS spreads. The velocity is
corrected minimally, with ``g_b = grad W_b`` and ``rho = c_V V``::

    (u_p, u_q) = (f_p, f_q) - lam (s_p^2 g_p, s_q^2 g_q),
    lam = max(0, g_p . f_p + g_q . f_q + rho) / (s_p^2 |g_p|^2 + s_q^2 |g_q|^2),

so that ``g_p . u_p + g_q . u_q <= -rho``: the closest velocity in the spread-scaled coordinates
``(e / s_p, x / s_q)`` along which the total ``V`` falls at rate ``c_V``. One block may climb
its own ``W_b`` while the other descends faster, as a demonstration that moves away from the goal
position while it turns toward the goal orientation does (``correction="joint"``, the default).
With ``correction="blockwise"`` each block is corrected on its own, ``u_b = f_b - max(0,
g_b . f_b + rho_b) / |g_b|^2 g_b`` with ``rho_b = c_b W_b``, so that ``g_b . u_b <= -rho_b``.

The guaranteed rate ``c(z)`` blends from ``rate / T`` near the data to ``far_rate / T`` beyond
``far_scale h`` (``T`` the mean demo duration). The required rate (``c_V`` of the whole velocity,
``c_b`` of a block's) is ``c`` where ``f`` already descends ``V`` (``W_b``) at rate ``c`` (``f``
is then left alone) and rises continuously to ``uphill_rate / T`` (when larger) as ``f`` turns
uphill, ``c_V = c + (c_up - c) clip(1 + grad V . f / (c V), 0, 1)``: a regressor that only
descends slowly is corrected gently, one that climbs is turned firmly (it would otherwise creep
along a level set at the guaranteed rate). In the band ``|x| > band_fraction * pi / 2`` both
corrections are blockwise, and the orientation velocity is instead the closest one to ``f_q``
with both ``g_q . u <= -rho_q`` and ``x . u <= -(c / 2) |x|^2``. Finally the velocity
``(u_p, u_q)`` is halved (at most ``n_halvings`` times) until one explicit Euler step of the
rollout (:func:`se3ds_gym.integrate_pose` at the demos' step ``dt_``) decreases ``V`` by at
least ``(s / 2) dt c V`` (``s`` the scale kept). The twist is ``v = s u_p``,
``omega = R(q*) J_l(2x) (2 s u_q)`` (the chart velocity ``s u_q``,
:func:`policies._chart.angular_velocity_from_chart_velocity`).

Stability argument
------------------
1. ``W_p``, ``W_q`` are positive definite, radially unbounded, C^1 and strictly increasing
   along rays (``y . grad W >= 2 y^T P0 y``, :mod:`policies._wsaqf`), so ``grad W != 0`` away
   from the origin: the correction is defined everywhere but at the attractor, where ``u = 0``.
2. The joint correction gives ``Vdot = g_p . u_p + g_q . u_q <= -rho <= -c V`` (if the sum
   at ``f`` is at most ``-rho`` then ``u = f``, otherwise it equals ``-rho``; ``c_V >= c``; the
   denominator is positive away from the attractor by 1). The blockwise one gives
   ``g_b . u_b <= -rho_b <= -c W_b`` in each block (in the same way), whose sum is again
   ``Vdot <= -c V``. The halving multiplies the velocity by ``s >= 2^-n``, so
   ``Vdot <= -c_min V`` with ``c_min = 2^-n min(rate, far_rate) / T > 0`` (also for the
   Filippov solutions where ``s``, the band or the correction switch, since every velocity in
   their convex hulls satisfies the bound and ``grad V`` is continuous): ``V`` decays
   exponentially, and so do ``|e|`` and ``|x|`` (the condition numbers of ``P0`` are bounded).
   Nothing here depends on the regressor beyond ``f(0) = 0`` and boundedness: the prior, the
   residual's fade and the far pull change only ``f``.
   So does the wide prior: ``f_w`` is bounded by the largest residual (an average of them
   times a factor in [0, 1]) and, like the narrow regression, continuous but for the kernel's
   truncation; the spacing-capped reach lies between a positive floor and the caps; and
   ``f_w(0)``, like the rest of ``f``, is blended away at the attractor, so ``f(0) = 0``.
3. Rotations by pi. ``W_q`` is not even, so ``V`` is not continuous on SO(3) across the set
   ``|x| = pi/2``, where the representative switches from ``x`` to ``-x``. In the band,
   ``d|x|/dt = x . u_q / |x| <= -(c s / 2) |x| < 0``: a solution starting in the open ball
   never reaches ``|x| = pi/2``, and one starting on it (the tie rule of the chart picks one
   representative) enters the open ball at once. The band's two constraints are always
   compatible: ``u = -k x`` satisfies ``g . u = -k x . g < 0`` (by 1) and ``x . u = -k |x|^2``,
   both below their bounds for ``k`` large. On the open ball the chart is a diffeomorphism onto
   the rotations by less than pi, and 2 applies.
4. Both covers: every quantity is a function of ``chart(q) = chart(-q)``, so ``q`` and ``-q``
   have the same twist.

Hence ``(p*, +-q*)`` is globally asymptotically stable on R^3 x S^3, exponentially in ``V``.
The discrete-time decrease (one Euler step at ``dt_``) is enforced by the halving where it can
be (up to ``n_halvings``); :func:`policies.check_clf_certificate` samples poses and checks both
the continuous-time rate and the one-step decrease, and ``fit`` refuses a model that fails.
"""

from __future__ import annotations

from sklearn.base import BaseEstimator

from policies import _clf_kernels, _kernels
from policies._clf_file import from_state as _from_state
from policies._clf_file import load_clf, save_clf
from policies._clf_fit import fitted_state
from policies._clf_params import check_hyperparameters
from policies._clf_prior import prior_flow
from se3ds_gym.errors import NotFittedError, SE3DSError

__all__ = ["CLFSE3DS", "CertificateError"]


class CertificateError(SE3DSError, RuntimeError):
    """A fitted model failed its sampled stability certificate (the message gives the reason)."""


class CLFSE3DS(BaseEstimator):
    """Globally asymptotically stable pose policy that follows non-monotone demonstrations.

    A kernel regression of what an SE3LPVDS flow misses near the demonstrated velocities (or,
    with ``prior="none"``, of the velocities themselves), corrected wherever it would make a
    learned non-quadratic Lyapunov function fall too slowly (see the module docstring for the
    model and the proof). BENCHMARKS.md compares the regressors and how the defaults were chosen.

    The default ``prior="se3lpvds-wide"`` adds to the SE3LPVDS flow a wide kernel regression of
    what it misses (bandwidth ``prior_bandwidth``), kept where neighbouring demonstrations agree
    on it and damped where they cancel (``agreement_power``): a start between or beside the
    demonstrations then follows their common correction of the prior. The narrow residual on
    top reaches no farther than ``radius_spacing`` (and fades within ``width_spacing``) local
    spacings between demonstrations, so that near one demonstration it does not pull toward
    another that runs close by.

    Parameters
    ----------
    bandwidth : float
        Kernel width ``h`` as a fraction of the demos' extent (bounding-box diagonal).
    orientation_scale : float
        ``w``: demo extents per rad of the chart coordinates in the kernel's distance.
    pull : float
        ``kappa`` in 1 / (mean demo duration): rate of the pull toward the local data.
    prior : {"se3lpvds", "se3lpvds-wide", "none"}
        The prior flow ``f0`` whose residual the kernel regression models.
    correction : {"joint", "blockwise"}
        Correct both blocks together so that the total ``V`` falls at the required rate, or
        each block so that its own ``W_b`` does (see the module docstring).
    prior_bandwidth : float
        Bandwidth of the wide prior's regression as a fraction of the extent
        (``prior="se3lpvds-wide"`` only, as are the next four).
    prior_samples : int
        Largest number of samples of the wide prior's regression (evenly strided).
    agreement_power : float
        Exponent of the wide regression's agreement factor (0: no damping).
    radius_spacing : float
        The residual is kept whole up to at most this many local spacings between demos.
    width_spacing : float
        The residual fades over at most this many local spacings between demos.
    residual_width : float
        ``c_r``: beyond ``residual_radius``, the residual fades over this many bandwidths
        (ignored without a prior; with ``prior="se3lpvds-wide"``, at most this many).
    residual_radius : float
        ``c_0``: the residual is kept whole up to this many bandwidths from the nearest sample
        (ignored without a prior; with ``prior="se3lpvds-wide"``, at most this many).
    far_pull : float
        ``kappa_far`` in 1 / (mean demo duration): the pull back toward the data far from it
        (0: none).
    far_pull_radius : float
        ``c_f``: the far pull takes over at about this many bandwidths from the nearest sample.
    n_terms : int
        Asymmetric terms ``L`` of each block's WSAQF.
    rate : float
        Guaranteed rate of ``V`` near the data, in 1 / (mean demo duration).
    far_rate : float
        The same beyond ``far_scale`` bandwidths from the nearest sample.
    uphill_rate : float
        The rate required of a regressor that points uphill, in 1 / (mean demo duration)
        (used where it exceeds the guaranteed rate).
    far_scale : float
    band_fraction : float
        The orientation band starts at ``band_fraction * pi / 2``; must be in (0, 1).
    origin_radius : float
        ``r0`` as a fraction of the extent.
    speed_limit : float
        Largest regressor speed per block, in multiples of the largest demonstrated speed.
    n_halvings : int
        Halvings of the velocity allowed to make one Euler step at ``dt_`` decrease ``V``.
    max_samples : int
        Largest number of training samples the regression keeps (evenly strided).
    max_iter : int
        L-BFGS iterations of each WSAQF fit.
    smoothing_window : float
        Savitzky-Golay window in s (:func:`se3ds_gym.prepare_demos`).
    align_attractor : bool
        Align the demos' ends to the common goal (:func:`se3ds_gym.prepare_demos`).
    certify : bool
        Run :func:`policies.check_clf_certificate` at the end of ``fit`` and refuse a failure.
    random_state : int or None
        Seed of the WSAQF initialisation and of the certificate's samples.

    Attributes
    ----------
    attractor_pos_ : ndarray, shape (3,)
    attractor_quat_ : ndarray, shape (4,)
        wxyz.
    samples_ : ndarray, shape (M, 6)
        Regression samples ``z_i = [p - p*, w chart(q)]``.
    velocities_ : ndarray, shape (M, 6)
        Their regression targets (demo units / s): the demonstrated velocities ``zd_i``, minus
        the prior's ``f0(z_i)`` when there is one.
    prior_ : SE3LPVDS or None
        The prior flow.
    wide_samples_ : ndarray, shape (Mw, 6) or None
        The wide prior's samples (``prior="se3lpvds-wide"``; None otherwise, as the next two).
    wide_values_ : ndarray, shape (Mw, 8) or None
        The SE3LPVDS residual at them and its blocks' squared norms.
    spacing_ : ndarray, shape (M,) or None
        Distance from each sample to the nearest sample of another demo (+inf with one demo).
    lyapunov_pos_, lyapunov_quat_ : dict of str to ndarray
        ``P0`` (3, 3), ``P`` (L, 3, 3), ``mu`` (L, 3) of each block's WSAQF.
    params_ : ndarray, shape (24,)
        The kernel's scalars (w, h, kappa, r0, speed limits, rates, far width, band, dt,
        halvings, block spreads, the residual's fade width ``c_r h`` (0: no fade) and radius
        ``c_0 h``, the uphill rate, ``kappa_far``, ``c_f h``, 1 for the joint correction (0 for
        the blockwise one), and the wide prior's bandwidth (0: none), agreement power, radius
        and width spacings).
    lyapunov_objective_ : dict of str to float
    time_scale_, dt_ : float
        Mean demo duration and median step, s.
    pos_bounds_ : ndarray, shape (2, 3)
    pos_unit_, frame_ : str
    certificate_ : CertificateReport or None
    n_params_ : int
    """

    _HAS_POS = True
    _HAS_QUAT = True

    def __init__(
        self,
        bandwidth=0.008,
        *,
        orientation_scale=3.0,
        pull=20.0,
        prior="se3lpvds-wide",
        correction="joint",
        prior_bandwidth=0.05,
        prior_samples=600,
        agreement_power=0.5,
        radius_spacing=0.1,
        width_spacing=0.5,
        residual_width=1.0,
        residual_radius=1.5,
        n_terms=3,
        rate=0.1,
        far_rate=0.1,
        uphill_rate=0.5,
        far_pull=50.0,
        far_pull_radius=20.0,
        far_scale=3.0,
        band_fraction=0.85,
        origin_radius=0.01,
        speed_limit=2.0,
        n_halvings=16,
        max_samples=3000,
        max_iter=200,
        smoothing_window=0.3,
        align_attractor=True,
        certify=True,
        random_state=0,
    ):
        self.bandwidth = bandwidth
        self.orientation_scale = orientation_scale
        self.pull = pull
        self.prior = prior
        self.correction = correction
        self.prior_bandwidth = prior_bandwidth
        self.prior_samples = prior_samples
        self.agreement_power = agreement_power
        self.radius_spacing = radius_spacing
        self.width_spacing = width_spacing
        self.residual_width = residual_width
        self.residual_radius = residual_radius
        self.n_terms = n_terms
        self.rate = rate
        self.far_rate = far_rate
        self.uphill_rate = uphill_rate
        self.far_pull = far_pull
        self.far_pull_radius = far_pull_radius
        self.far_scale = far_scale
        self.band_fraction = band_fraction
        self.origin_radius = origin_radius
        self.speed_limit = speed_limit
        self.n_halvings = n_halvings
        self.max_samples = max_samples
        self.max_iter = max_iter
        self.smoothing_window = smoothing_window
        self.align_attractor = align_attractor
        self.certify = certify
        self.random_state = random_state

    def _hyper(self) -> dict:
        return check_hyperparameters(self)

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
            Empty input, mixed units or frames, or invalid hyperparameters.
        se3ds_gym.SolverError
            The prior's convex programs failed (:meth:`policies.SE3LPVDS.fit`).
        CertificateError
            The fitted model failed :func:`policies.check_clf_certificate` (with ``certify``);
            the estimator is left as it was.
        """
        state = fitted_state(self, self._hyper(), demos)
        candidate = _from_state(type(self)(**self.get_params()), state)
        report = None
        if self.certify:
            from policies.clf_certificate import check_clf_certificate

            report = check_clf_certificate(candidate, random_state=self.random_state)
            if not report.passed:
                raise CertificateError(f"{type(self).__name__}.fit: {report.reason}")
        state["certificate_"] = report
        _from_state(self, state)
        return self

    # ------------------------------------------------------------------ evaluation
    def _check_fitted(self) -> None:
        if not hasattr(self, "_kernel"):
            raise NotFittedError(
                f"This {type(self).__name__} instance is not fitted yet; call fit(demos) first"
            )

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
        f0 = None if self.prior_ is None else prior_flow(self.prior_, p, q)
        lin, ang = _clf_kernels.evaluate(self._kernel, p, q, f0, self._wide_kernel)
        return (lin[0], ang[0]) if single else (lin, ang)

    def lyapunov(self, pos, quat):
        """The certificate ``V`` at one or a batch of poses (same shapes as :meth:`predict`).

        Returns
        -------
        float or ndarray, shape (B,)
            ``V >= 0``, zero only at ``(p*, +-q*)``; ``V(p, q) = V(p, -q)``.
        """
        self._check_fitted()
        p, q, single = _kernels.checked_poses(pos, quat)
        v = _clf_kernels.lyapunov(self._kernel, p, q)
        return float(v[0]) if single else v

    # ------------------------------------------------------------------ persistence
    def save(self, path):
        """Write the fitted model to a versioned, code-free ``.npz`` model file
        (:mod:`se3ds_gym.model_file`, kind ``CLFSE3DS``; layout in :mod:`policies._clf_file`)."""
        self._check_fitted()
        return save_clf(self, path)

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save` and re-check its certificate.

        Raises
        ------
        FileNotFoundError
        se3ds_gym.ModelFileError
            Not a model file, another kind or version, arrays of the wrong shape, or a model
            that fails its certificate.
        """
        return load_clf(cls, path)
