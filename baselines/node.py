"""Neural-ODE (NODE) pose policy: an MLP vector field on a Euclidean 6-D pose state.

The baseline of the SE(3) LPV-DS paper (Auddy et al.'s NODE as run on RoboTasks9), with the
estimator contract of :mod:`policies`: hyperparameters in ``__init__``, ``fit(demos) -> self``,
learned state ending in ``_``, ``predict(pos, quat) -> (lin_vel, ang_vel)`` (world-frame twist),
``n_params_``, ``save`` / ``load``.

State, vector field and frame conversion: :mod:`baselines._node_state`; training:
:mod:`baselines._node_torch`; hyperparameter presets and validation:
:mod:`baselines._node_params`; model files: :mod:`baselines._node_file`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from sklearn.base import BaseEstimator

from baselines._node_data import training_data
from baselines._node_file import load_policy, save_policy
from baselines._node_params import (
    DEPRECATED,
    NODE_PRESETS,
    act_numpy,
    checked_params,
)
from baselines._node_state import state_from_pose, twist_from_state_velocity
from baselines._node_torch import VectorField, train_vector_field
from se3ds_gym.demonstration import check_demos, check_motion
from se3ds_gym.validation import check_array, check_is_fitted, check_pose_batch

__all__ = ["NODE_PRESETS", "PREDICT_CHUNK_BYTES", "NODEPolicy"]

#: Scratch memory of one chunk of :meth:`NODEPolicy.predict`, bytes: a batch is evaluated in
#: chunks of rows whose MLP activations fit in it, so that its memory does not grow with the
#: batch beyond the inputs and outputs.
PREDICT_CHUNK_BYTES = 16 << 20
#: Chunks are a multiple of this many rows (a BLAS computes every row of such blocks alike).
_CHUNK_ALIGN = 64


class NODEPolicy(BaseEstimator):
    """Neural-ODE pose policy (the paper's baseline).

    The pose ``(p, q)`` is mapped to a Euclidean state ``x = [(p - pos_mean_) / pos_scale_,
    (B^T log_{q_att_}(q) - ori_mean_) / ori_std_]`` (see :mod:`baselines._node_state`); an MLP
    ``f`` gives
    ``xdot = f(x)``; ``predict`` returns the world-frame twist of ``xdot``. ``f`` is trained by
    integrating it with ``torchdiffeq.odeint`` over random windows of ``window`` consecutive
    samples of the demos and minimising the mean-squared state error (Adam); the weights with
    the lowest loss over all demos are kept.

    Parameters
    ----------
    hidden_sizes : tuple of int
        Hidden layer widths of the MLP.
    activation : {"elu", "tanh", "relu", "softplus", "silu"}
    time_input : bool
        Append time to the MLP's input, as the baseline's authors did. The policy is then no
        longer reactive: :meth:`predict` needs ``t`` (s since the start of the motion).
    window : int
        Window length in samples (>= 2; shortened to the shortest demo if needed).
    batch_size : int or None
        Windows per iteration; None takes one window per demo, all starting at the same
        randomly drawn sample index, like the authors' minibatches.
    n_iter : int
        Adam iterations (>= 0).
    lr : float
        Initial learning rate.
    lr_final : float
        Learning rate at the last iteration, reached by cosine decay (equal to ``lr`` for a
        constant rate).
    method : str
        ``torchdiffeq`` solver: adaptive ("dopri5", "dopri8", "bosh3", "fehlberg2",
        "adaptive_heun") with ``rtol`` / ``atol``, or fixed grid ("euler", "midpoint", "rk4")
        with ``step_size``.
    rtol, atol : float
        Tolerances of adaptive solvers.
    step_size : float
        Step of fixed-grid solvers, in samples (1.0: one step per sample period).
    ori_scale : float or "auto"
        "auto" divides the log-map coordinates by their RMS over the demos (one factor for the
        three axes, floored at 0.01 rad; not centred, so the goal orientation stays at 0): the
        authors' isotropic scaling with the factor taken from the data instead of fixed. A
        number ``c`` in [1e-6, 1e6] is the factor itself (1/rad; the authors used 100).
    eval_every : int
        Iterations between evaluations of the all-demo loss that selects the kept weights.
    select : {"demos", "windows"}
        The selection loss. "demos": the mean over demos of the DTW distance, in the 6-D
        state, between each demo and the field integrated from its first sample for the demo's
        length (explicit Euler, one step per sample period, as :func:`se3ds_gym.rollout`
        does). "windows": the mean-squared state error of windows tiling every demo,
        integrated like the training windows. Training only sees windows, and the long horizon
        of a field trained on them can swing widely between iterations, which "windows" does
        not see (BENCHMARKS.md, "NODE baseline").
    max_time_s : float or None
        Wall-time budget of the training loop in s; training stops early when it runs out
        (then the result depends on the machine's speed, not only on ``random_state``).
    random_state : int
        Seeds weight initialisation and window sampling (>= 0). With a fixed thread count, the
        same seed gives the same loss curve and the same predictions.
    n_threads : int or None
        torch intra-op threads during ``fit`` (the caller's setting is restored afterwards);
        None uses the current ``torch.get_num_threads()``. A small network gains nothing from
        more threads, and on a shared, loaded machine several threads busy-wait on each other
        (BENCHMARKS.md, "NODE baseline").
    progress : bool
        Report progress with the loss on stderr during ``fit``: a tqdm bar on a terminal, a
        plain line at most every few seconds otherwise (a log file).
    smoothing_window : float
        Savitzky-Golay window in s applied to the demos before fitting (0: none); passed to
        :func:`se3ds_gym.prepare_demos`. Off by default: the baseline's authors train on the
        raw demos.
    align_attractor : bool
        Bring every demo to end exactly at the common goal pose before fitting (a correction
        ramped from zero at its first sample); passed to :func:`se3ds_gym.prepare_demos`.
        Off by default, as the authors ran it.
    seed : int, deprecated
        The former name of ``random_state``: accepted with a ``FutureWarning`` until the next
        release. Give one of the two.

    Attributes
    ----------
    pos_mean_ : ndarray, shape (3,)
        Mean demo position (demo unit).
    pos_scale_ : ndarray, shape (3,)
        Per-axis position scale (demo unit): the standard deviation, floored at 0.1 times the
        largest one and at 1 mm.
    quat_att_ : ndarray, shape (4,)
        Attractor orientation wxyz: the goal orientation of the prepared demos
        (:func:`se3ds_gym.demo_attractor`).
    ori_mean_, ori_std_ : ndarray, shape (3,)
        Normalisation of the log-map coordinates, in rad.
    time_scale_ : float
        Mean demo duration in s; time enters the MLP as ``t / time_scale_``.
    window_ : int
        Window length used.
    weights_ : list of (ndarray, ndarray)
        ``(W, b)`` of each linear layer, float32, ``W`` of shape (out, in).
    n_params_ : int
        Number of trainable parameters.
    loss_curve_ : ndarray, shape ``(n_iter_,)``
        Minibatch loss of each iteration.
    eval_iters_, eval_losses_ : ndarray, shape (M,)
        The selection loss (see ``select``) before training (iteration 0) and every
        ``eval_every`` iterations; inf where the integration overflowed.
    best_iter_ : int
        Iteration of the kept weights (0: the initial ones).
    best_loss_ : float
    n_iter_ : int
        Iterations run.
    stopped_by_time_ : bool
        Whether ``max_time_s`` ended training before ``n_iter``.
    fit_time_s_ : float
        Wall time of ``fit`` in s.
    n_threads_ : int
        torch threads used by ``fit``.
    pos_unit_ : str
        Position unit of the demos (and of ``predict``'s input and output).
    frame_ : str
        Frame of the demos.

    Examples
    --------
    A short fit (20 iterations; the default preset runs 2000) on the demos shipped for
    ``se3ds_gym/Pouring-v0``:

    >>> from baselines import NODEPolicy
    >>> from se3ds_gym.envs import load_default_demos
    >>> demos = load_default_demos("se3ds_gym/Pouring-v0")
    >>> node = NODEPolicy(n_iter=20, random_state=0, progress=False).fit(demos)
    >>> lin_vel, ang_vel = node.predict(demos[0].pos, demos[0].quat)  # m/s, rad/s
    >>> lin_vel.shape, ang_vel.shape, node.n_iter_
    ((76, 3), (76, 3), 20)
    """

    def __init__(
        self,
        hidden_sizes: tuple[int, ...] = (128, 128, 128),
        *,
        activation: str = "elu",
        time_input: bool = False,
        window: int = 20,
        batch_size: int | None = 64,
        n_iter: int = 2000,
        lr: float = 3e-3,
        lr_final: float = 3e-5,
        method: str = "dopri5",
        rtol: float = 1e-6,
        atol: float = 1e-7,
        step_size: float = 1.0,
        ori_scale: float | str = "auto",
        eval_every: int = 50,
        select: str = "demos",
        max_time_s: float | None = None,
        random_state: int = 0,
        n_threads: int | None = 1,
        progress: bool = True,
        smoothing_window: float = 0.0,
        align_attractor: bool = False,
        seed: int | str = DEPRECATED,
    ) -> None:
        self.hidden_sizes = hidden_sizes
        self.activation = activation
        self.time_input = time_input
        self.window = window
        self.batch_size = batch_size
        self.n_iter = n_iter
        self.lr = lr
        self.lr_final = lr_final
        self.method = method
        self.rtol = rtol
        self.atol = atol
        self.step_size = step_size
        self.ori_scale = ori_scale
        self.eval_every = eval_every
        self.select = select
        self.max_time_s = max_time_s
        self.random_state = random_state
        self.n_threads = n_threads
        self.progress = progress
        self.smoothing_window = smoothing_window
        self.align_attractor = align_attractor
        self.seed = seed

    # ------------------------------------------------------------------ presets
    @classmethod
    def from_preset(cls, name: str = "default", **overrides) -> NODEPolicy:
        """A policy with the hyperparameters of ``NODE_PRESETS[name]``, then ``overrides``."""
        if name not in NODE_PRESETS:
            raise ValueError(f'Invalid preset "{name}". Must be one of {tuple(NODE_PRESETS)}')
        return cls(**{**NODE_PRESETS[name], **overrides})

    # ------------------------------------------------------------------ validation
    def check_params(self) -> dict:
        """Validate the hyperparameters without fitting (``fit`` does the same first); returns
        the validated values and raises ``ValueError`` naming a bad one."""
        return self._checked_params()

    def _checked_params(self) -> dict:
        """Validated hyperparameters (never written back onto ``self``)."""
        return checked_params(self)

    # ------------------------------------------------------------------ fit
    def fit(self, demos) -> NODEPolicy:
        """Fit the vector field to demonstrations.

        Parameters
        ----------
        demos : list of Demonstration
            One position unit and frame for all; each uniformly sampled (sample periods within
            1 % of their mean; use :func:`se3ds_gym.resample` first otherwise). Demos may have
            different sample periods. They are prepared by :func:`se3ds_gym.prepare_demos` with
            ``smoothing_window`` and ``align_attractor`` (by default: used as they are).

        Returns
        -------
        self
        """
        t_fit = time.perf_counter()
        demos = check_demos(demos)
        params = self._checked_params()
        check_motion(demos)
        data, norm, prep = training_data(demos, params)
        window, time_scale = data.window, prep.time_scale
        demos = list(prep.demos)

        n_threads_before = torch.get_num_threads()
        if params["n_threads"] is not None:
            torch.set_num_threads(params["n_threads"])
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(params["random_state"])
                field = VectorField(params["hidden_sizes"], params["activation"],
                                    params["time_input"])  # fmt: skip
            n_threads_used = torch.get_num_threads()
            result = train_vector_field(
                field,
                data,
                n_iter=params["n_iter"],
                batch_size=params["batch_size"],
                lr=params["lr"],
                lr_final=params["lr_final"],
                method=params["method"],
                rtol=params["rtol"],
                atol=params["atol"],
                step_size=params["step_size"],
                eval_every=params["eval_every"],
                select=params["select"],
                max_time_s=params["max_time_s"],
                rng=np.random.default_rng(params["random_state"]),
                progress=params["progress"],
            )
        finally:
            torch.set_num_threads(n_threads_before)
        field.load_state_dict(result.best_state)

        self.pos_mean_ = norm["pos_mean"]
        self.pos_scale_ = norm["pos_scale"]
        self.quat_att_ = norm["quat_att"]
        self.ori_mean_ = norm["ori_mean"]
        self.ori_std_ = norm["ori_std"]
        self.time_scale_ = time_scale
        self.window_ = window
        self.weights_ = [
            (m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy())
            for m in field.linear_layers()
        ]
        self.n_params_ = int(sum(p.numel() for p in field.parameters()))
        self.loss_curve_ = result.loss_curve
        self.eval_iters_ = result.eval_iters
        self.eval_losses_ = result.eval_losses
        self.best_iter_ = result.best_iter
        self.best_loss_ = result.best_loss
        self.n_iter_ = result.n_iter
        self.stopped_by_time_ = result.stopped_by_time
        self.n_threads_ = n_threads_used
        self.pos_unit_ = demos[0].pos_unit
        self.frame_ = demos[0].frame
        self.fit_time_s_ = time.perf_counter() - t_fit
        return self

    # ------------------------------------------------------------------ predict
    def _check_fitted(self) -> None:
        check_is_fitted(self, ("weights_",))

    def _norm(self) -> dict:
        return {
            "pos_mean": self.pos_mean_,
            "pos_scale": self.pos_scale_,
            "quat_att": self.quat_att_,
            "ori_mean": self.ori_mean_,
            "ori_std": self.ori_std_,
        }

    def _state_velocity(self, x: np.ndarray, tau: np.ndarray | None) -> np.ndarray:
        """The MLP ``f(x)`` (B, 6) in float64 (numpy; no torch call on the hot path)."""
        z = x if tau is None else np.concatenate([x, tau[:, None]], axis=1)
        n = len(self.weights_)
        for i, (w, b) in enumerate(self.weights_):
            z = z @ w.T.astype(np.float64) + b
            if i < n - 1:
                z = act_numpy(self.activation, z)
        return z

    def _chunk_rows(self) -> int:
        """Rows per chunk of :meth:`predict`: the activations of the widest layer and their
        temporaries (about 4 arrays) in :data:`PREDICT_CHUNK_BYTES`."""
        width = max(w.shape[0] for w, _ in self.weights_) + 16  # + the pose and state columns
        rows = PREDICT_CHUNK_BYTES // (4 * 8 * width)
        return max(_CHUNK_ALIGN, rows // _CHUNK_ALIGN * _CHUNK_ALIGN)

    def _twist(self, p: np.ndarray, q: np.ndarray, tau: np.ndarray | None):
        """World-frame twist ``(v (B, 3), omega (B, 3))`` at validated poses."""
        x = state_from_pose(p, q, **self._norm())
        xdot = self._state_velocity(x, tau)
        return twist_from_state_velocity(
            x,
            xdot,
            pos_scale=self.pos_scale_,
            quat_att=self.quat_att_,
            ori_mean=self.ori_mean_,
            ori_std=self.ori_std_,
        )

    def predict(self, pos, quat, t=None):
        """World-frame twist of the policy at one pose or a batch of poses.

        Parameters
        ----------
        pos : array_like, shape (3,) or (B, 3)
            Position in ``pos_unit_``, in ``frame_``.
        quat : array_like, shape (4,) or (B, 4)
            Orientation, unit quaternion wxyz (either sign: ``q`` and ``-q`` give the same
            twist).
        t : float or array_like, shape (B,), optional
            Only with ``time_input=True``, where it is required: time in s since the start of
            the motion (the demos' ``t - t[0]``).

        Returns
        -------
        lin_vel : ndarray, shape (3,) or (B, 3)
            World-frame linear velocity, ``pos_unit_`` per s.
        ang_vel : ndarray, shape (3,) or (B, 3)
            World-frame angular velocity, rad/s.

        Notes
        -----
        A batch is evaluated in chunks of rows (a multiple of 64) sized to
        :data:`PREDICT_CHUNK_BYTES`, so the memory beyond the inputs and outputs does not grow
        with the batch. The rows are computed as in one call on the whole batch; the BLAS may
        round a row differently in the last bit where it splits a matrix product between
        threads, as it does between two whole batches of different sizes.
        """
        self._check_fitted()
        p, q, single = check_pose_batch(pos, quat)
        tau = None
        if self.time_input:
            if t is None:
                raise ValueError(
                    "t: this NODEPolicy was fitted with time_input=True, so predict needs t "
                    "(s since the start of the motion)"
                )
            if np.ndim(t) == 0:
                tt = np.full(p.shape[0], float(check_array(t, "t", ())))
            else:
                tt = check_array(t, "t", (p.shape[0],))
            tau = tt / self.time_scale_
        elif t is not None:
            raise ValueError("t: only used by a NODEPolicy fitted with time_input=True")
        n, rows = p.shape[0], self._chunk_rows()
        if n <= rows:
            v, w = self._twist(p, q, tau)
        else:  # in chunks: the activations of a whole batch would take ~ n * width * 32 bytes
            v, w = np.empty((n, 3)), np.empty((n, 3))
            starts = list(range(0, n, rows))
            if n - starts[-1] == 1:  # numpy multiplies a one-row matrix another way (gemv)
                starts.pop()
            for s, e in zip(starts, [*starts[1:], n], strict=True):
                v[s:e], w[s:e] = self._twist(p[s:e], q[s:e], None if tau is None else tau[s:e])
        return (v[0], w[0]) if single else (v, w)

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> Path:
        """Write the fitted policy to a code-free ``.npz`` model file; returns its path.

        The layout is the table of :mod:`baselines._node_file`.
        """
        self._check_fitted()
        return save_policy(self, path)

    @classmethod
    def load(cls, path) -> NODEPolicy:
        """Read a policy written by :meth:`save` (never executes code from the file).

        Raises
        ------
        FileNotFoundError
            Missing file.
        ModelFileError
            Not a NODEPolicy file, unsupported version, bad hyperparameters, or a missing or
            mis-shaped array.
        """
        return load_policy(cls, path)
