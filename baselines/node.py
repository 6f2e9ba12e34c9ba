"""Neural-ODE (NODE) pose policy: an MLP vector field on a Euclidean 6-D pose state.

The baseline of the SE(3) LPV-DS paper (Auddy et al.'s NODE as run on RoboTasks9), with the
estimator contract of :mod:`policies`: hyperparameters in ``__init__``, ``fit(demos) -> self``,
learned state ending in ``_``, ``predict(pos, quat) -> (lin_vel, ang_vel)`` (world-frame twist),
``n_params_``, ``save`` / ``load``.

State, vector field and frame conversion: :mod:`baselines._node_state`; training:
:mod:`baselines._node_torch`.
"""

from __future__ import annotations

import time
import warnings
from numbers import Integral, Real
from pathlib import Path

import numpy as np
import torch
from sklearn.base import BaseEstimator

from baselines._node_state import log_coordinates, state_from_pose, twist_from_state_velocity
from baselines._node_torch import (
    ACTIVATIONS,
    ADAPTIVE_METHODS,
    FIXED_GRID_METHODS,
    SELECT_RULES,
    VectorField,
    WindowData,
    train_vector_field,
)
from se3ds_gym.demonstration import POS_UNITS
from se3ds_gym.errors import ModelFileError, NotFittedError
from se3ds_gym.model_file import check_model_arrays, load_model_file, save_model_file
from se3ds_gym.s3 import s3_frechet_mean
from se3ds_gym.validation import check_array, check_demos, check_pose_batch

__all__ = ["NODE_PRESETS", "NODEPolicy"]

_FILE_KIND = "NODEPolicy"
_FILE_VERSION = 1

#: Relative spread of a demo's sample periods above which ``fit`` refuses it.
_UNIFORM_DT_TOL = 1e-2
#: Per-axis position scales are floored at this fraction of the largest one ...
_POS_SCALE_FLOOR = 0.1
#: ... and at this length in metres (1 mm), so that noise is never blown up.
_POS_SCALE_MIN_M = 1e-3
#: ``ori_scale="auto"``: the log-map coordinates' RMS is floored at this value in rad (a half
#: rotation angle: 0.01 rad is 1.15 degrees of rotation).
_ORI_STD_MIN = 0.01

#: Hyperparameter presets (``NODEPolicy.from_preset``). ``"default"`` is the signature's
#: defaults (sized for a CPU); ``"paper"`` is the configuration the baseline's authors ran.
NODE_PRESETS: dict[str, dict] = {
    "default": {},
    "paper": {
        "hidden_sizes": (1500, 1500, 1500),
        "activation": "elu",
        "time_input": True,
        "window": 20,
        "batch_size": None,
        "n_iter": 50_000,
        "lr": 1e-4,
        "lr_final": 1e-4,
        "method": "dopri5",
        "rtol": 1e-6,
        "atol": 1e-7,
        "ori_scale": 100.0,
        "select": "windows",
        "n_threads": None,
    },
}


def _act_numpy(name: str, z: np.ndarray) -> np.ndarray:
    if name == "elu":
        return np.where(z > 0, z, np.expm1(np.minimum(z, 0.0)))
    if name == "tanh":
        return np.tanh(z)
    if name == "relu":
        return np.maximum(z, 0.0)
    if name == "softplus":
        return np.logaddexp(0.0, z)
    if name == "silu":
        return z / (1.0 + np.exp(-z))
    raise AssertionError(name)  # pragma: no cover - names are validated in fit / load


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
        number ``c`` is the factor itself (1/rad; the authors used 100).
    eval_every : int
        Iterations between evaluations of the all-demo loss that selects the kept weights.
    select : {"demos", "windows"}
        The selection loss. "demos": the mean over demos of the DTW distance, in the 6-D
        state, between each demo and the field integrated from its first sample for the demo's
        length (explicit Euler, one step per sample period, as :func:`se3ds_gym.rollout`
        does). "windows": the mean-squared state error of windows tiling every demo,
        integrated like the training windows. Training only sees windows, and the long horizon
        of a field trained on them swings widely between iterations (measured on openbox: a
        position DTW of 800 at one check, 1e7 a hundred iterations later), which "windows"
        does not see. (A mean-squared error of whole demos was tried and rejected: it prefers
        slow fields that hedge in time; it kept iteration 100 of 2500 on openbox, DTW 2293.)
    max_time_s : float or None
        Wall-time budget of the training loop in s; training stops early when it runs out
        (then the result depends on the machine's speed, not only on ``seed``).
    seed : int
        Seeds weight initialisation and window sampling. With a fixed thread count, the same
        seed gives the same loss curve and the same predictions.
    n_threads : int or None
        torch intra-op threads during ``fit`` (the caller's setting is restored afterwards);
        None uses the current ``torch.get_num_threads()``. A small network gains nothing from
        more threads, and on a shared, loaded machine several threads busy-wait on each other
        (measured here: 25 times slower with 2 threads than with 1).
    progress : bool
        Show a tqdm progress bar with the loss during ``fit``.

    Attributes
    ----------
    pos_mean_ : ndarray, shape (3,)
        Mean demo position (demo unit).
    pos_scale_ : ndarray, shape (3,)
        Per-axis position scale (demo unit): the standard deviation, floored at 0.1 times the
        largest one and at 1 mm.
    quat_att_ : ndarray, shape (4,)
        Attractor orientation wxyz: Frechet mean of the demos' final orientations.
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
    loss_curve_ : ndarray, shape (n_iter_,)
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
        seed: int = 0,
        n_threads: int | None = 1,
        progress: bool = True,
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
        self.seed = seed
        self.n_threads = n_threads
        self.progress = progress

    # ------------------------------------------------------------------ presets
    @classmethod
    def from_preset(cls, name: str = "default", **overrides) -> NODEPolicy:
        """A policy with the hyperparameters of ``NODE_PRESETS[name]``, then ``overrides``."""
        if name not in NODE_PRESETS:
            raise ValueError(f'Invalid preset "{name}". Must be one of {tuple(NODE_PRESETS)}')
        return cls(**{**NODE_PRESETS[name], **overrides})

    # ------------------------------------------------------------------ validation
    def _checked_params(self) -> dict:
        """Validated hyperparameters (never written back onto ``self``)."""

        def is_int(v):
            return isinstance(v, Integral) and not isinstance(v, bool)

        def is_pos(v):
            return isinstance(v, Real) and not isinstance(v, bool) and np.isfinite(v) and v > 0

        hs = self.hidden_sizes
        if isinstance(hs, Integral) or not all(is_int(h) and h >= 1 for h in hs) or not hs:
            raise ValueError(
                f"hidden_sizes: expected a non-empty tuple of positive ints, got {hs!r}"
            )
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f'Invalid activation "{self.activation}". Must be one of {tuple(ACTIVATIONS)}'
            )
        if self.select not in SELECT_RULES:
            raise ValueError(f'Invalid select "{self.select}". Must be one of {SELECT_RULES}')
        methods = ADAPTIVE_METHODS + FIXED_GRID_METHODS
        if self.method not in methods:
            raise ValueError(f'Invalid method "{self.method}". Must be one of {methods}')
        for name in ("window",):
            v = getattr(self, name)
            if not (is_int(v) and v >= 2):
                raise ValueError(f"{name}: expected an int >= 2, got {v!r}")
        if self.batch_size is not None and not (is_int(self.batch_size) and self.batch_size >= 1):
            raise ValueError(f"batch_size: expected an int >= 1 or None, got {self.batch_size!r}")
        for name in ("n_iter", "seed"):
            v = getattr(self, name)
            if not (is_int(v) and v >= 0):
                raise ValueError(f"{name}: expected an int >= 0, got {v!r}")
        if not (is_int(self.eval_every) and self.eval_every >= 1):
            raise ValueError(f"eval_every: expected an int >= 1, got {self.eval_every!r}")
        for name in ("lr", "lr_final", "rtol", "atol", "step_size"):
            v = getattr(self, name)
            if not is_pos(v):
                raise ValueError(f"{name}: expected a finite number > 0, got {v!r}")
        if not (self.ori_scale == "auto" or is_pos(self.ori_scale)):
            raise ValueError(f'ori_scale: expected "auto" or a number > 0, got {self.ori_scale!r}')
        if self.max_time_s is not None and not is_pos(self.max_time_s):
            raise ValueError(f"max_time_s: expected a number > 0 or None, got {self.max_time_s!r}")
        if self.n_threads is not None and not (is_int(self.n_threads) and self.n_threads >= 1):
            raise ValueError(f"n_threads: expected an int >= 1 or None, got {self.n_threads!r}")
        params = self.get_params()
        params["hidden_sizes"] = tuple(int(h) for h in hs)
        params["time_input"] = bool(self.time_input)
        params["progress"] = bool(self.progress)
        return params

    # ------------------------------------------------------------------ fit
    def fit(self, demos) -> NODEPolicy:
        """Fit the vector field to demonstrations.

        Parameters
        ----------
        demos : list of Demonstration
            One position unit and frame for all; each uniformly sampled (sample periods within
            1 % of their mean; use :func:`se3ds_gym.resample` first otherwise). Demos may have
            different sample periods.

        Returns
        -------
        self
        """
        t_fit = time.perf_counter()
        demos = check_demos(demos)
        params = self._checked_params()
        periods = []
        for i, d in enumerate(demos):
            dt = d.dt
            spread = float(np.max(np.abs(dt - dt.mean())) / dt.mean())
            if spread > _UNIFORM_DT_TOL:
                raise ValueError(
                    f"demos[{i}] ({d.name!r}): NODEPolicy needs uniformly sampled demos, but its "
                    f"sample periods vary by {100 * spread:.3g} % of their mean (tolerance "
                    f"{100 * _UNIFORM_DT_TOL:g} %); resample it first "
                    "(se3ds_gym.resample(demo, dt=...))"
                )
            periods.append(float(d.duration / (d.n_samples - 1)))
        window = min(params["window"], min(d.n_samples for d in demos))
        if window < params["window"]:
            warnings.warn(
                f"NODEPolicy: window shortened from {params['window']} to {window} samples "
                "(the shortest demo)",
                UserWarning,
                stacklevel=2,
            )

        # Normalisation of the state.
        pos_all = np.concatenate([d.pos for d in demos])
        pos_mean = pos_all.mean(axis=0)
        std = pos_all.std(axis=0)
        min_scale = _POS_SCALE_MIN_M / POS_UNITS[demos[0].pos_unit]
        pos_scale = np.maximum(std, max(_POS_SCALE_FLOOR * std.max(), min_scale))
        ends = np.stack([d.quat[-1] for d in demos])
        ends = np.where((ends @ ends[0] < 0)[:, None], -ends, ends)
        quat_att = s3_frechet_mean(ends).mean
        if params["ori_scale"] == "auto":
            u = np.concatenate([log_coordinates(d.quat, quat_att) for d in demos])
            ori_mean = np.zeros(3)
            ori_std = np.full(3, max(float(np.sqrt(np.mean(u**2))), _ORI_STD_MIN))
        else:
            ori_mean = np.zeros(3)
            ori_std = np.full(3, 1.0 / float(params["ori_scale"]))
        time_scale = float(np.mean([d.duration for d in demos]))
        norm = {
            "pos_mean": pos_mean,
            "pos_scale": pos_scale,
            "quat_att": quat_att,
            "ori_mean": ori_mean,
            "ori_std": ori_std,
        }
        states = [state_from_pose(d.pos, d.quat, **norm).astype(np.float32) for d in demos]
        period = np.asarray(periods)
        data = WindowData(
            states=states,
            period=period,
            tau0=[((d.t - d.t[0]) / time_scale).astype(np.float32) for d in demos],
            tau_rate=period / time_scale,
            window=window,
        )

        n_threads_before = torch.get_num_threads()
        if params["n_threads"] is not None:
            torch.set_num_threads(params["n_threads"])
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(params["seed"])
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
                rng=np.random.default_rng(params["seed"]),
                progress=params["progress"],
            )
        finally:
            torch.set_num_threads(n_threads_before)
        field.load_state_dict(result.best_state)

        self.pos_mean_ = pos_mean
        self.pos_scale_ = pos_scale
        self.quat_att_ = quat_att
        self.ori_mean_ = ori_mean
        self.ori_std_ = ori_std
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
        if not hasattr(self, "weights_"):
            raise NotFittedError(
                "This NODEPolicy instance is not fitted yet; call fit(demos) or "
                "NODEPolicy.load(path) first"
            )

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
                z = _act_numpy(self.activation, z)
        return z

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
        x = state_from_pose(p, q, **self._norm())
        xdot = self._state_velocity(x, tau)
        v, w = twist_from_state_velocity(
            x,
            xdot,
            pos_scale=self.pos_scale_,
            quat_att=self.quat_att_,
            ori_mean=self.ori_mean_,
            ori_std=self.ori_std_,
        )
        return (v[0], w[0]) if single else (v, w)

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> Path:
        """Write the fitted policy to a code-free ``.npz`` model file; returns its path."""
        self._check_fitted()
        arrays = {
            "pos_mean": self.pos_mean_,
            "pos_scale": self.pos_scale_,
            "quat_att": self.quat_att_,
            "ori_mean": self.ori_mean_,
            "ori_std": self.ori_std_,
            "loss_curve": self.loss_curve_,
            "eval_iters": self.eval_iters_,
            "eval_losses": self.eval_losses_,
        }
        for i, (w, b) in enumerate(self.weights_):
            arrays[f"W{i}"] = w
            arrays[f"b{i}"] = b
        params = self.get_params()
        params["hidden_sizes"] = [int(h) for h in params["hidden_sizes"]]
        meta = {
            "params": params,
            "time_scale": float(self.time_scale_),
            "window": int(self.window_),
            "n_params": int(self.n_params_),
            "best_iter": int(self.best_iter_),
            "best_loss": float(self.best_loss_),
            "n_iter": int(self.n_iter_),
            "stopped_by_time": bool(self.stopped_by_time_),
            "n_threads": int(self.n_threads_),
            "fit_time_s": float(self.fit_time_s_),
            "pos_unit": self.pos_unit_,
            "frame": self.frame_,
        }
        return save_model_file(path, kind=_FILE_KIND, version=_FILE_VERSION, arrays=arrays,
                               meta=meta)  # fmt: skip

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
        arrays, meta, _ = load_model_file(path, kind=_FILE_KIND, versions=(_FILE_VERSION,))
        try:
            params = dict(meta["params"])
            params["hidden_sizes"] = tuple(params["hidden_sizes"])
            policy = cls(**params)
            policy._checked_params()
            scalars = {k: meta[k] for k in ("time_scale", "window", "n_params",
                                            "best_iter", "best_loss", "n_iter",
                                            "stopped_by_time", "n_threads", "fit_time_s",
                                            "pos_unit", "frame")}  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelFileError(f"{path}: bad NODEPolicy metadata ({exc})") from None
        sizes = [6 + int(policy.time_input), *policy.hidden_sizes, 6]
        expected: dict[str, tuple] = {"pos_mean": (3,), "pos_scale": (3,), "quat_att": (4,),
                                      "ori_mean": (3,), "ori_std": (3,)}  # fmt: skip
        for name in ("loss_curve", "eval_iters", "eval_losses"):
            expected[name] = (None,)
        for i in range(len(sizes) - 1):
            expected[f"W{i}"] = (sizes[i + 1], sizes[i])
            expected[f"b{i}"] = (sizes[i + 1],)
        check_model_arrays(path, arrays, expected)
        policy.pos_mean_ = arrays["pos_mean"]
        policy.pos_scale_ = arrays["pos_scale"]
        policy.quat_att_ = arrays["quat_att"]
        policy.ori_mean_ = arrays["ori_mean"]
        policy.ori_std_ = arrays["ori_std"]
        policy.time_scale_ = float(scalars["time_scale"])
        policy.window_ = int(scalars["window"])
        policy.weights_ = [(arrays[f"W{i}"], arrays[f"b{i}"]) for i in range(len(sizes) - 1)]
        policy.n_params_ = int(scalars["n_params"])
        policy.loss_curve_ = arrays["loss_curve"]
        policy.eval_iters_ = arrays["eval_iters"]
        policy.eval_losses_ = arrays["eval_losses"]
        policy.best_iter_ = int(scalars["best_iter"])
        policy.best_loss_ = float(scalars["best_loss"])
        policy.n_iter_ = int(scalars["n_iter"])
        policy.stopped_by_time_ = bool(scalars["stopped_by_time"])
        policy.n_threads_ = int(scalars["n_threads"])
        policy.fit_time_s_ = float(scalars["fit_time_s"])
        policy.pos_unit_ = str(scalars["pos_unit"])
        policy.frame_ = str(scalars["frame"])
        n_stored = sum(w.size + b.size for w, b in policy.weights_)
        if n_stored != policy.n_params_:
            raise ModelFileError(
                f"{path}: n_params {policy.n_params_} does not match the stored weights "
                f"({n_stored})"
            )
        return policy
