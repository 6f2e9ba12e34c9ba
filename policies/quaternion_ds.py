"""Orientation-only Quaternion-DS (paper Sec. III) in 3-D tangent coordinates at the attractor.

The representation and its stability argument are in :mod:`policies._chart`.
"""

from __future__ import annotations

from policies._base import GatedLPVDS

__all__ = ["QuaternionDS"]


class QuaternionDS(GatedLPVDS):
    """Globally asymptotically stable orientation policy on SO(3).

    ``predict`` returns a **zero linear velocity** (position is not modelled) and the world-frame
    angular velocity ``R(q*) J_l(2x) 2 sum_k gamma_k(q) A_k x`` with ``x = chart(q)`` the 3-D
    tangent coordinates of ``q`` at ``q*`` (``|x|`` = half the rotation angle to ``q*``). The
    mixture lives on S^3 with every component mirrored at ``-mu_k``, so ``q`` and ``-q`` act the
    same. Stability: ``V = x^T P x`` with ``A_k^T P + P A_k <= -2 r P`` (argument in
    :mod:`policies._chart`).

    Parameters
    ----------
    n_components : int or sequence of int
        Number of mixture components K, or candidates among which BIC chooses.
    covariance_floor : float
        Smallest component standard deviation, as a fraction of the orientations' RMS spread
        in tangent coordinates.
    stability_margin : float
        Guaranteed exponential rate ``r`` of ``V``, in units of 1 / (mean demo duration).
    orientation_lyapunov : {"identity", "learned"}
        ``P = I`` (the rotation angle to ``q*`` then decreases monotonically) or ``P`` learned from
        the demonstrated directions.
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
    attractor_quat_ : ndarray, shape (4,)
        ``q*`` (wxyz), the Frechet mean of the demos' end orientations.
    attractor_pos_ : ndarray, shape (3,)
        Mean end position; kept for reference, not used by this model.
    mixture_ : policies._mixture.Mixture
        The orientation mixture (K components on S^3, mirrored at evaluation).
    n_components_ : int
        K, the background component included (the last one, when ``background_``).
    background_ : bool
        Whether the mixture has the background component.
    bic_ : dict of int to float
    A_quat_ : ndarray, shape (K, 3, 3)
        Linear systems in tangent coordinates, 1/s.
    P_quat_ : ndarray, shape (3, 3)
    solver_status_ : dict of str to str
    training_mse_ : dict of str to float
        Mean squared chart-velocity error ((1/s)^2).
    n_params_ : int
    time_scale_ : float
        Mean demo duration in s (the unit of ``stability_margin``).
    dt_ : float
        Median time step of the demos, s.
    pos_bounds_ : ndarray, shape (2, 3)
    pos_unit_, frame_ : str
    """

    _HAS_POS = False
    _HAS_QUAT = True

    def __init__(
        self,
        n_components=(4, 6, 8, 10, 12),
        *,
        covariance_floor=0.1,
        stability_margin=0.1,
        orientation_lyapunov="identity",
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
        self.orientation_lyapunov = orientation_lyapunov
        self.ridge = ridge
        self.background_weight = background_weight
        self.smoothing_window = smoothing_window
        self.align_attractor = align_attractor
        self.solver = solver
        self.random_state = random_state
