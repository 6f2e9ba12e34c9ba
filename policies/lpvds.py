"""Position-only LPV-DS (paper Sec. II-A): ``v = sum_k gamma_k(p) A_k (p - p*)``."""

from __future__ import annotations

from policies._base import GatedLPVDS

__all__ = ["LPVDS"]


class LPVDS(GatedLPVDS):
    """Globally asymptotically stable position policy: a GMM-gated mixture of linear systems.

    ``predict`` returns the linear velocity ``sum_k gamma_k(p) A_k (p - p*)`` and a **zero angular
    velocity** (orientation is not modelled). Stability: ``V = (p - p*)^T P (p - p*)`` with
    ``A_k^T P + P A_k <= -2 r P`` for every k, so ``V`` decays at least like ``exp(-2 r t)``.

    Parameters
    ----------
    n_components : int or sequence of int
        Number of mixture components K, or candidates among which BIC chooses.
    covariance_floor : float
        Smallest component standard deviation, as a fraction of the positions' RMS spread.
    stability_margin : float
        Guaranteed exponential rate ``r`` of ``V``, in units of 1 / (mean demo duration).
    position_lyapunov : {"learned", "identity"}
        ``P`` learned from the demonstrated directions (condition number <= 100) or ``I``.
    ridge : float
        Relative Tikhonov weight on the ``A_k`` (keeps poorly excited directions bounded).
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
        Seed of the mixture's k-means initialisation (reproducible model selection).

    Attributes
    ----------
    attractor_pos_ : ndarray, shape (3,)
        ``p*`` (demo units), the mean of the demos' end positions.
    attractor_quat_ : ndarray, shape (4,)
        Mean end orientation (wxyz); kept for reference, not used by this model.
    mixture_ : policies._mixture.Mixture
        The position mixture (K components).
    n_components_ : int
        K, the background component included (the last one, when ``background_``).
    background_ : bool
        Whether the mixture has the background component.
    bic_ : dict of int to float
        BIC of every candidate number of (data) components.
    A_pos_ : ndarray, shape (K, 3, 3)
        Linear systems, 1/s.
    P_pos_ : ndarray, shape (3, 3)
        Lyapunov matrix.
    solver_status_ : dict of str to str
        Solver status of each convex program.
    training_mse_ : dict of str to float
        Mean squared velocity error on the training targets ((demo unit / s)^2).
    n_params_ : int
        Learned degrees of freedom (mixture weights, means, covariances, ``A_k``, ``P``, ``p*``).
    time_scale_ : float
        Mean demo duration in s (the unit of ``stability_margin``).
    dt_ : float
        Median time step of the demos, s.
    pos_bounds_ : ndarray, shape (2, 3)
        Bounding box (min, max) of the demo positions.
    pos_unit_, frame_ : str
        The demos' position unit and frame.
    """

    _HAS_POS = True
    _HAS_QUAT = False

    def __init__(
        self,
        n_components=(4, 6, 8, 10, 12),
        *,
        covariance_floor=0.1,
        stability_margin=0.1,
        position_lyapunov="learned",
        ridge=1e-4,
        background_weight=0.0,
        smoothing_window=0.3,
        align_attractor=True,
        solver="CLARABEL",
        random_state=0,
    ):
        self.n_components = n_components
        self.covariance_floor = covariance_floor
        self.stability_margin = stability_margin
        self.position_lyapunov = position_lyapunov
        self.ridge = ridge
        self.background_weight = background_weight
        self.smoothing_window = smoothing_window
        self.align_attractor = align_attractor
        self.solver = solver
        self.random_state = random_state
