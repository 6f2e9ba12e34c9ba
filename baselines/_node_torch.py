"""Torch side of the NODE baseline: the MLP vector field and its training on trajectory windows.

Training follows the baseline's authors: ``torchdiffeq.odeint`` integrates the vector field from
the first sample of random windows of consecutive demo samples, and the mean-squared error
between the integrated and the demonstrated states is minimised with Adam.

Windows of different demos may have different sample periods ``h`` (s), so the ODE is
integrated in the sample index ``s``: ``dx/ds = h f(x)`` (``h f(x, tau)`` with time input), whose
solution at ``s = 0, 1, ..., L - 1`` is the solution of ``dx/dt = f(x)`` at the window's sample
times. One solver call then serves a whole batch of windows.
"""

from __future__ import annotations

import copy
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torchdiffeq import odeint
from tqdm.auto import tqdm

from se3ds_gym.metrics import dtw_distance

__all__ = [
    "ACTIVATIONS",
    "ADAPTIVE_METHODS",
    "FIXED_GRID_METHODS",
    "LOG_INTERVAL_S",
    "SELECT_RULES",
    "TrainResult",
    "VectorField",
    "WindowData",
    "train_vector_field",
]

ACTIVATIONS = {"elu": nn.ELU, "tanh": nn.Tanh, "relu": nn.ReLU, "softplus": nn.Softplus,
               "silu": nn.SiLU}  # fmt: skip
ADAPTIVE_METHODS = ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun")
FIXED_GRID_METHODS = ("euler", "midpoint", "rk4")
SELECT_RULES = ("demos", "windows")
#: Least time in s between two progress lines when stderr is not a terminal (a log file).
LOG_INTERVAL_S = 10.0


class _Progress:
    """Training progress on stderr: a tqdm bar on a terminal; elsewhere (a log file, a pipe) a
    plain line at most every :data:`LOG_INTERVAL_S` s and one at the end, never carriage
    returns."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.stream = sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        tty = bool(isatty()) if callable(isatty) else False
        self.enabled = enabled
        self.total = total
        self.done = 0
        self.postfix = ""
        self.bar = None
        if enabled and tty:
            self.bar = tqdm(total=total, desc="NODE fit", leave=False, file=self.stream)
        self.t0 = self.last = time.perf_counter()

    def set_postfix(self, **values: str) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in values.items())
        if self.bar is not None:
            self.bar.set_postfix(**values)

    def update(self) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
        elif self.enabled and time.perf_counter() - self.last >= LOG_INTERVAL_S:
            self._line()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.enabled:
            self._line()

    def _line(self) -> None:
        self.last = time.perf_counter()
        text = f"NODE fit: {self.done}/{self.total} iterations, {self.last - self.t0:.1f} s"
        self.stream.write(text + (f", {self.postfix}" if self.postfix else "") + "\n")
        self.stream.flush()


class VectorField(nn.Module):
    """MLP ``f(x)`` (or ``f(x, tau)`` with ``time_input``) from 6-D states to state velocities.

    Parameters
    ----------
    hidden_sizes : tuple of int
        Width of each hidden layer.
    activation : str
        A key of :data:`ACTIVATIONS`.
    time_input : bool
        Append a scalar normalised time ``tau`` to the input.
    dim : int
        State dimension.
    """

    def __init__(self, hidden_sizes, activation: str, time_input: bool, dim: int = 6) -> None:
        super().__init__()
        self.time_input = bool(time_input)
        sizes = [dim + int(self.time_input), *hidden_sizes, dim]
        layers: list[nn.Module] = []
        for i in range(len(sizes) - 1):
            layers.append(nn.Linear(sizes[i], sizes[i + 1]))
            if i < len(sizes) - 2:
                layers.append(ACTIVATIONS[activation]())
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor, tau: torch.Tensor | None = None) -> torch.Tensor:
        if self.time_input:
            x = torch.cat([x, tau], dim=-1)
        return self.net(x)

    def linear_layers(self) -> list[nn.Linear]:
        return [m for m in self.net if isinstance(m, nn.Linear)]


@dataclass(frozen=True)
class WindowData:
    """Demonstrations as state sequences, ready to be cut into windows.

    Attributes
    ----------
    states : list of ndarray, shape (N_d, 6)
        State sequence of each demo (float32).
    period : ndarray, shape (n_demos,)
        Sample period of each demo in s.
    tau0 : list of ndarray, shape (N_d,)
        Normalised time of each sample (time since the demo's start / time scale).
    tau_rate : ndarray, shape (n_demos,)
        ``period / time scale``: increase of ``tau`` per sample.
    window : int
        Window length L in samples (<= the shortest demo).
    """

    states: list[np.ndarray]
    period: np.ndarray
    tau0: list[np.ndarray]
    tau_rate: np.ndarray
    window: int

    def starts(self) -> tuple[np.ndarray, np.ndarray]:
        """All ``(demo, start)`` pairs of full windows."""
        demo = np.concatenate(
            [np.full(s.shape[0] - self.window + 1, d) for d, s in enumerate(self.states)]
        )
        start = np.concatenate([np.arange(s.shape[0] - self.window + 1) for s in self.states])
        return demo, start

    def tiling(self) -> tuple[np.ndarray, np.ndarray]:
        """Windows that cover every sample of every demo (consecutive windows share one
        sample; the last one ends at the demo's last sample)."""
        demo, start = [], []
        step = max(self.window - 1, 1)
        for d, s in enumerate(self.states):
            last = s.shape[0] - self.window
            st = np.unique(np.r_[np.arange(0, last + 1, step), last])
            demo.append(np.full(st.shape[0], d))
            start.append(st)
        return np.concatenate(demo), np.concatenate(start)

    def whole(self):
        """Whole demos, zero-padded to the longest: targets (N_max, D, 6), sample periods,
        start times and time rates (D, 1), as tensors."""
        n_max = max(s.shape[0] for s in self.states)
        tgt = np.zeros((n_max, len(self.states), self.states[0].shape[1]), np.float32)
        for d, s in enumerate(self.states):
            tgt[: s.shape[0], d] = s
        col = np.ones((len(self.states), 1), np.float32)
        return (
            torch.from_numpy(tgt),
            torch.from_numpy(self.period[:, None].astype(np.float32)),
            torch.from_numpy(0.0 * col),
            torch.from_numpy(self.tau_rate[:, None].astype(np.float32)),
        )

    def batch(self, demo: np.ndarray, start: np.ndarray):
        """Targets (L, B, 6), sample periods (B, 1) and start times (B, 1) as tensors."""
        idx = np.arange(self.window)
        tgt = np.stack([self.states[d][s + idx] for d, s in zip(demo, start, strict=True)], 1)
        h = self.period[demo][:, None]
        tau = np.array([self.tau0[d][s] for d, s in zip(demo, start, strict=True)])[:, None]
        rate = self.tau_rate[demo][:, None]
        as_t = torch.from_numpy
        return (
            as_t(np.ascontiguousarray(tgt)),
            as_t(h.astype(np.float32)),
            as_t(tau.astype(np.float32)),
            as_t(rate.astype(np.float32)),
        )


def _integrate(field, x0, h, tau, rate, n, *, method, rtol, atol, step_size):
    """States (n, B, 6) at sample indices 0..n-1 of the ODE ``dx/ds = h f(x, tau + rate s)``."""

    def rhs(s, x):
        return h * field(x, tau + rate * s if field.time_input else None)

    s_grid = torch.arange(n, dtype=x0.dtype)
    if method in FIXED_GRID_METHODS:
        return odeint(rhs, x0, s_grid, method=method, options={"step_size": step_size})
    return odeint(rhs, x0, s_grid, method=method, rtol=rtol, atol=atol)


def _finite_or_inf(loss: torch.Tensor) -> float:
    value = float(loss)
    return value if np.isfinite(value) else float("inf")


@dataclass
class TrainResult:
    """Outcome of :func:`train_vector_field`.

    Attributes
    ----------
    best_state : dict
        ``state_dict`` of the field with the lowest evaluation loss.
    loss_curve : ndarray, shape (n_iter,)
        Training (minibatch) loss of each iteration.
    eval_iters : ndarray, shape (M,)
        Iterations after which the evaluation loss was computed (0 = before training).
    eval_losses : ndarray, shape (M,)
        The all-demo selection loss (inf where the integration overflowed).
    best_iter : int
    best_loss : float
    n_iter : int
        Iterations run (fewer than asked when the time budget ran out).
    stopped_by_time : bool
    """

    best_state: dict
    loss_curve: np.ndarray
    eval_iters: np.ndarray
    eval_losses: np.ndarray
    best_iter: int
    best_loss: float
    n_iter: int
    stopped_by_time: bool


def train_vector_field(
    field: VectorField,
    data: WindowData,
    *,
    n_iter: int,
    batch_size: int | None,
    lr: float,
    lr_final: float,
    method: str,
    rtol: float,
    atol: float,
    step_size: float,
    eval_every: int,
    select: str,
    max_time_s: float | None,
    rng: np.random.Generator,
    progress: bool,
    on_eval: Callable[[int, VectorField], None] | None = None,
) -> TrainResult:
    """Adam on the mean-squared trajectory error of random windows; keep the best weights.

    Each iteration draws ``batch_size`` windows uniformly from all full windows of all demos
    (with ``rng``); with ``batch_size=None`` it takes one window per demo, all starting at one
    random sample index (drawn over the shortest demo), as the baseline's authors did. The
    learning rate decays from ``lr`` to ``lr_final`` along a cosine over the iterations (or over
    ``max_time_s``, whichever runs out first).

    Every ``eval_every`` iterations (and before the first and after the last) an all-demo loss
    is computed without gradients, and the weights with the lowest one are returned. With
    ``select="demos"`` it is the mean over demos of the DTW distance (Euclidean cost in the
    6-D state) between each demo and the field integrated from its first sample for its
    length (explicit Euler, one step per sample period: the kinematic rollout protocol that
    scores policies); with ``select="windows"`` it is the mean-squared state error of windows
    tiling every demo, integrated like the training windows. (A minibatch loss is a poor
    selection rule here: windows at rest near the goal have almost zero loss whatever the
    weights.)
    ``on_eval(iteration, field)``, if given, is called after each evaluation.
    """
    opt = torch.optim.Adam(field.parameters(), lr=lr)
    all_demo, all_start = data.starts()
    kw = {"method": method, "rtol": rtol, "atol": atol, "step_size": step_size}
    if select == "windows":
        eval_batch = data.batch(*data.tiling())

        def eval_loss() -> float:
            tgt, h, tau, rate = eval_batch
            with torch.no_grad():
                pred = _integrate(field, tgt[0], h, tau, rate, data.window, **kw)
            return _finite_or_inf(torch.mean((pred - tgt) ** 2))

    elif select == "demos":
        whole = data.whole()
        euler = {"method": "euler", "rtol": rtol, "atol": atol, "step_size": 1.0}
        lengths = [s.shape[0] for s in data.states]

        def eval_loss() -> float:
            tgt, h, tau, rate = whole
            with torch.no_grad():
                pred = _integrate(field, tgt[0], h, tau, rate, tgt.shape[0], **euler).numpy()
            if not np.all(np.isfinite(pred)):
                return float("inf")
            pred = pred.astype(np.float64)
            return float(np.mean([dtw_distance(data.states[d], pred[:n, d])
                                  for d, n in enumerate(lengths)]))  # fmt: skip

    else:  # pragma: no cover - validated by the policy
        raise ValueError(f'Invalid select "{select}". Must be one of {SELECT_RULES}')

    best_loss = eval_loss()
    best_iter = 0
    best_state = copy.deepcopy(field.state_dict())
    eval_iters, eval_losses = [0], [best_loss]
    losses = np.full(n_iter, np.nan)
    t_start = time.perf_counter()
    stopped_by_time = False
    done = 0
    bar = _Progress(n_iter, progress)
    try:
        for it in range(1, n_iter + 1):
            if batch_size is None:
                n_demos = len(data.states)
                s0 = rng.integers(0, min(s.shape[0] for s in data.states) - data.window + 1)
                tgt, h, tau, rate = data.batch(np.arange(n_demos), np.full(n_demos, s0))
            else:
                pick = rng.integers(0, all_demo.shape[0], size=batch_size)
                tgt, h, tau, rate = data.batch(all_demo[pick], all_start[pick])
            frac = (it - 1) / max(n_iter - 1, 1)
            if max_time_s is not None:
                frac = max(frac, (time.perf_counter() - t_start) / max_time_s)
            lr_now = lr_final + 0.5 * (lr - lr_final) * (1.0 + np.cos(np.pi * min(frac, 1.0)))
            for group in opt.param_groups:
                group["lr"] = lr_now
            opt.zero_grad()
            pred = _integrate(field, tgt[0], h, tau, rate, data.window, **kw)
            loss = torch.mean((pred - tgt) ** 2)
            loss.backward()
            opt.step()
            losses[it - 1] = float(loss.detach())
            done = it
            out_of_time = max_time_s is not None and time.perf_counter() - t_start > max_time_s
            if it % eval_every == 0 or it == n_iter or out_of_time:
                ev = eval_loss()
                eval_iters.append(it)
                eval_losses.append(ev)
                if ev < best_loss:
                    best_loss, best_iter = ev, it
                    best_state = copy.deepcopy(field.state_dict())
                if on_eval is not None:
                    on_eval(it, field)
                bar.set_postfix(loss=f"{losses[it - 1]:.3g}", eval=f"{ev:.3g}",
                                best=f"{best_loss:.3g}")  # fmt: skip
            bar.update()
            if out_of_time:
                stopped_by_time = it < n_iter
                break
    finally:
        bar.close()
    return TrainResult(
        best_state=best_state,
        loss_curve=losses[:done],
        eval_iters=np.asarray(eval_iters, dtype=np.int64),
        eval_losses=np.asarray(eval_losses),
        best_iter=best_iter,
        best_loss=best_loss,
        n_iter=done,
        stopped_by_time=stopped_by_time,
    )
