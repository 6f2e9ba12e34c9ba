"""The coupled SE(3) LPV-DS (paper Sec. IV): one mixture over ``[p, log_{q*}(q)]`` gates both
the position and the orientation systems."""

from __future__ import annotations

from policies._base import GatedLPVDS

__all__ = ["SE3LPVDS"]


class SE3LPVDS(GatedLPVDS):
    """Globally asymptotically stable pose policy with position-orientation coupling.

    One mixture over the pose (component densities on ``[p - mu_p, log_{mu_q}(q)]``, mirrored at
    ``-mu_q``) gives ``gamma_k(p, q)``, which gates both systems::

        v     = sum_k gamma_k(p, q) A^p_k (p - p*)
        omega = R(q*) J_l(2x) 2 sum_k gamma_k(p, q) A^q_k x,     x = chart(q)

    so a position perturbation also holds the orientation in its current linear system (paper
    Fig. 3). Each block has its own Lyapunov function, ``V = (p - p*)^T P_p (p - p*) + x^T P_q x``
    decreases at rate at least ``2 r`` (see :mod:`policies._chart`), and with a
    ``convergence_horizon`` each block's velocity is corrected, only where it descends too
    slowly, so that every start in the demos' box scaled by 2 converges within that horizon.

    Parameters
    ----------
    n_components : int or sequence of int
        Number of mixture components K, or candidates among which BIC chooses.
    orientation_weight : float
        Weight of the orientation block against the position block in the clustering features
        (each block first divided by its RMS spread, so 1 weighs them equally).
    covariance_floor : float
        Smallest component standard deviation, as a fraction of each block's RMS spread
        (the position block's, and the clustering's).
    orientation_covariance_floor : float
        The same for the orientation block of the gating covariances. Larger than the
        position's by default: the gates then tolerate an orientation that lags its demos
        (which the orientation system must do wherever the demos first turn away from
        ``q*``), instead of handing the position to components that never saw that pose
        (BENCHMARKS.md, "Policies": lower DTW on RoboTasks9 and on the simulated datasets).
    stability_margin : float
        Guaranteed exponential rate ``r`` of ``V``, in units of 1 / (mean demo duration).
    convergence_horizon : float or None
        Guaranteed time to converge, in mean demo durations, from any start in the demos'
        bounding box scaled by 2 with any orientation, to within half a percent of the box's
        largest side and 0.01 rad (the tolerances of :func:`policies.check_convergence`): a
        minimal correction of the systems' velocity wherever they would bring ``sqrt(V)``
        closer to the attractor more slowly than at a constant speed (:mod:`policies._horizon`).
        None: the paper's model, whose guarantee is the margin's alone.
    position_lyapunov : {"learned", "identity"}
        Position ``P_p`` learned from the demonstrated directions or ``I``.
    orientation_lyapunov : {"identity", "learned"}
        Orientation ``P_q``.
    ridge : float
        Relative Tikhonov weight on the ``A_k``.
    background_weight : float
        Weight of an optional broad background component (the last one; 0, the default,
        disables it) whose systems are fixed to ``-I / (mean demo duration)``: it takes over
        everywhere beyond a few component widths from the demonstrations (the Gaussians' tails
        fall faster than its), which gives a known but slow return. Off by default: the
        nearest fitted systems extrapolate better (BENCHMARKS.md, "Scenarios").
    smoothing_window : float
        Savitzky-Golay window in s applied to the demos before the velocity targets are
        estimated (0: no smoothing); passed to :func:`se3ds_gym.prepare_demos`.
    align_attractor : bool
        Bring every demo to end exactly at the common attractor before fitting (a correction
        ramped linearly from zero at its first sample); passed to
        :func:`se3ds_gym.prepare_demos`.
    solver : str
        cvxpy solver name.
    random_state : int or None
        Seed of the mixture's k-means initialisation.

    Attributes
    ----------
    attractor_pos_ : ndarray, shape (3,)
        ``p*`` (demo units).
    attractor_quat_ : ndarray, shape (4,)
        ``q*`` (wxyz).
    mixture_ : policies._mixture.Mixture
        The pose mixture (K components over 6-D ``[p, tangent]``).
    n_components_ : int
        K, the background component included (the last one, when ``background_``).
    background_ : bool
        Whether the mixture has the background component.
    bic_ : dict of int to float
    A_pos_ : ndarray, shape (K, 3, 3)
        Position systems, 1/s.
    P_pos_ : ndarray, shape (3, 3)
    A_quat_ : ndarray, shape (K, 3, 3)
        Orientation systems in tangent coordinates, 1/s.
    P_quat_ : ndarray, shape (3, 3)
    solver_status_ : dict of str to str
    training_mse_ : dict of str to float
    n_params_ : int
    time_scale_ : float
        Mean demo duration in s (the unit of ``stability_margin`` and ``convergence_horizon``).
    floor_ : ndarray, shape (4,)
        The horizon floor's constants ``[k_pos, V_s_pos, k_quat, V_s_quat]`` (zeros: none).
    dt_ : float
        Median time step of the demos, s.
    pos_bounds_ : ndarray, shape (2, 3)
    pos_unit_, frame_ : str

    Examples
    --------
    Fit on the demos shipped for ``se3ds_gym/Pouring-v0`` (m, world frame) and check the
    certificate:

    >>> from policies import SE3LPVDS, check_stability
    >>> from se3ds_gym.envs import load_default_demos
    >>> demos = load_default_demos("se3ds_gym/Pouring-v0")
    >>> model = SE3LPVDS().fit(demos)  # raw demos: fit smooths and aligns them itself
    >>> v, omega = model.predict(demos[0].pos[0], demos[0].quat[0])  # m/s, rad/s
    >>> v.shape, omega.shape, model.gamma(demos[0].pos, demos[0].quat).shape[0]
    ((3,), (3,), 76)
    >>> check_stability(model).passed
    True
    """

    _HAS_POS = True
    _HAS_QUAT = True

    def __init__(
        self,
        n_components=(4, 6, 8, 10, 12),
        *,
        orientation_weight=1.0,
        covariance_floor=0.1,
        orientation_covariance_floor=0.5,
        stability_margin=0.1,
        convergence_horizon=8.0,
        position_lyapunov="learned",
        orientation_lyapunov="identity",
        ridge=1e-4,
        background_weight=0.0,
        smoothing_window=0.3,
        align_attractor=True,
        solver="CLARABEL",
        random_state=0,
    ):
        self.n_components = n_components
        self.orientation_weight = orientation_weight
        self.covariance_floor = covariance_floor
        self.orientation_covariance_floor = orientation_covariance_floor
        self.stability_margin = stability_margin
        self.convergence_horizon = convergence_horizon
        self.position_lyapunov = position_lyapunov
        self.orientation_lyapunov = orientation_lyapunov
        self.ridge = ridge
        self.background_weight = background_weight
        self.smoothing_window = smoothing_window
        self.align_attractor = align_attractor
        self.solver = solver
        self.random_state = random_state
