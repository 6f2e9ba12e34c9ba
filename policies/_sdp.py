"""The convex programs (cvxpy): the Lyapunov matrix ``P`` and the linear systems ``A_k``.

Linear systems (both the position and the orientation system)
-------------------------------------------------------------
With states ``x_i`` (N, d) (``p - p*``, or chart coordinates), targets ``y_i`` (N, d) (velocities)
and gates ``gamma_ik`` (N, K), the prediction is ``yhat_i = sum_k gamma_ik A_k x_i = W^T z_i`` with
features ``z_i = gamma_i (x) x_i`` (Kd) and ``W = [A_1^T; ...; A_K^T]`` (Kd x d). The program is::

    minimise   (1/N) sum_i |W^T z_i - y_i|^2  +  rho (tr(G) / Kd) |W|_F^2
    subject to A_k^T P + P A_k <= -2 r P      for every k

and the objective depends on the data only through ``G = Z^T Z / N`` (Kd x Kd),
``H = Z^T Y / N`` (Kd x d) and ``tr(Y^T Y) / N``: ``tr(W^T G W) - 2 tr(W^T H) + const``. Its size
does not depend on N. The LMIs are imposed through an exact change of variables: with
``P = L L^T``, ``A_k = L^{-T} (-r I - S_k + Omega_k) L^T`` with ``S_k >= 0`` and ``Omega_k`` skew
describes exactly the matrices with ``A_k^T P + P A_k <= -2 r P`` (then
``A_k^T P + P A_k = -2 r P - 2 L S_k L^T``), so the program has one 3 x 3 PSD variable per
component and a quadratic objective in one stacked vector (fast to compile). States are divided by
their RMS ``s_x`` and time is measured in units of ``T`` (the mean demonstration duration), so the
variables are ``A_k T`` (dimensionless) and the program is well scaled for any unit or time
base; ``r T`` is the margin as given by the user. :func:`solve_linear_systems_per_sample` builds
the same program sample by sample (for the benchmark and the tests only).

The models also impose, for the demos' time step ``h``, that one explicit Euler step decreases
``V``: ``|I + h B_k|_2 <= 1 - r h / 2`` (a 6 x 6 LMI per component, convex in ``B_k``, hence
valid for every mixture of the systems and every step up to ``h``). It only binds for fast
rotating systems at coarse steps, so it is added lazily (solve, add the components that break
it, solve again), which costs nothing when it does not bind.

Lyapunov matrix
---------------
``P`` is learned (when asked) before the systems, from the demonstrated directions: a
fixed-size, evenly strided subsample of at most ``max_samples`` pairs ``(x_i, y_i)`` with unit
``xh_i, yh_i`` gives::

    minimise   mean_i max(0, xh_i^T P yh_i)     subject to  I <= P <= kappa I

i.e. the P under which the demonstrations decrease ``V = x^T P x`` most consistently, with a
bounded condition number. The systems are then fitted with ``P`` fixed.

Both programs check the solver status and raise :class:`se3ds_gym.SolverError` (carrying it)
unless it is optimal (``optimal_inaccurate`` is accepted with a warning, since the solution is
projected exactly onto the constraints and then certified); the systems are further certified
a posteriori (every ``A_k^T P + P A_k + r P`` must be negative definite, i.e. at least half the
margin holds) and a failed certificate raises too, so an unstable model is never returned.
"""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np

from se3ds_gym.errors import SolverError

__all__ = [
    "MAX_MARGIN_STEP",
    "LinearSystems",
    "learn_lyapunov",
    "moments",
    "solve_linear_systems",
    "solve_linear_systems_joint",
    "solve_linear_systems_per_sample",
]

#: ``stability_margin`` must stay below this times ``T / dt``: for a decay rate ``r``, one
#: explicit Euler step of ``h`` keeps ``|I + h B| <= 1 - r h / 2`` only while ``r h < 4 / 3``.
MAX_MARGIN_STEP = 4.0 / 3.0

_OK = ("optimal",)
_MAX_STEP_ROUNDS = 4
# Accepted with a warning: every solution is projected exactly onto the feasible set and the
# systems are certified a posteriori, so an inaccurate optimum is still a stable model (only
# its fit may be slightly worse). Seen with K >= 20 components on RoboTasks9.
_USABLE = ("optimal_inaccurate",)


def _solve(problem: cp.Problem, solver: str, what: str) -> str:
    try:
        problem.solve(solver=solver, ignore_dpp=True)  # no parameters: skip the DPP analysis
    except cp.error.SolverError as exc:
        raise SolverError(f"{what}: the solver {solver} failed ({exc})", "solver_error") from None
    status = str(problem.status)
    if status in _USABLE and all(v.value is not None for v in problem.variables()):
        warnings.warn(
            f"{what}: the solver {solver} reports {status!r}; the solution is projected onto "
            "the constraints and certified, so the model is stable but its fit may be "
            "slightly suboptimal",
            stacklevel=3,
        )
        return status
    if status not in _OK:
        raise SolverError(f"{what}: no optimal solution", status)
    return status


def moments(gamma: np.ndarray, x: np.ndarray, y: np.ndarray):
    """Sufficient statistics ``(G (Kd, Kd), H (Kd, d), c)`` of the least-squares objective."""
    n, d = x.shape
    k = gamma.shape[1]
    z = (gamma[:, :, None] * x[:, None, :]).reshape(n, k * d)
    return z.T @ z / n, z.T @ y / n, float(np.sum(y * y) / n)


class LinearSystems:
    """Solution of the linear-systems program.

    Attributes
    ----------
    a : ndarray, shape (K, d, d)
        ``A_k`` in 1/s.
    status : str
        The solver status.
    max_eig : float
        Largest eigenvalue of ``(A_k^T P + P A_k) T`` over k (dimensionless; ``<= -r T`` holds).
    objective : float
        Mean squared prediction error on the training data (target units squared).
    """

    def __init__(self, a, status, max_eig, objective):
        self.a, self.status, self.max_eig, self.objective = a, status, max_eig, objective


def _certify(a_n: np.ndarray, p: np.ndarray, margin, what: str) -> float:
    sym = np.swapaxes(a_n, 1, 2) @ p + p @ a_n
    margins = np.broadcast_to(np.asarray(margin, dtype=np.float64), (a_n.shape[0],))
    worst = float(
        max(np.linalg.eigvalsh(s + m * p).max() for s, m in zip(sym, margins, strict=True))
    )
    if not worst < 0.0:
        raise SolverError(
            f"{what}: the solution does not certify A_k^T P + P A_k <= -r P (largest eigenvalue "
            f"of A_k^T P + P A_k + r P is {worst:.3g})",
            "certificate_failed",
        )
    return float(max(np.linalg.eigvalsh(s).max() for s in sym))


def _step_norms(a_n: np.ndarray, p: np.ndarray, step: float) -> np.ndarray:
    """``|L^T (I + h A_k) L^{-T}|_2`` per component (< 1: an Euler step of h decreases V)."""
    ll = np.linalg.cholesky(p)
    l_it = np.linalg.inv(ll).T
    eye = np.eye(a_n.shape[1])
    return np.array([np.linalg.norm(ll.T @ (eye + step * a) @ l_it, 2) for a in a_n])


def _certify_step(a_n: np.ndarray, p: np.ndarray, step: float, what: str) -> float:
    """Largest step norm (see :func:`_step_norms`); raises unless it is < 1."""
    worst = float(_step_norms(a_n, p, step).max())
    if not worst < 1.0:
        raise SolverError(
            f"{what}: the solution does not certify that an Euler step of the demos' time step "
            f"decreases V (|I + h B_k| = {worst:.6g} >= 1)",
            "certificate_failed",
        )
    return worst


def _scales(x, y, time_scale):
    sx = float(np.sqrt(np.mean(np.sum(x * x, axis=1))))
    sx = sx if sx > 0 else 1.0
    # normalised states x / sx, normalised targets y T / sx (same unit), variables A T
    return sx, time_scale / sx


def _parametrisation(p: np.ndarray, margins: np.ndarray, k: int):
    """Affine map ``theta -> vec(W)`` whose image is exactly the feasible set.

    With ``P = L L^T``, ``A = L^{-T} B L^T`` gives ``A^T P + P A = L (B + B^T) L^T``, so
    ``A^T P + P A <= -2 r P`` iff ``B + B^T <= -2 r I`` iff ``B = -r I - S + Omega`` with
    ``S >= 0`` (3 x 3) and ``Omega`` skew. Per component ``theta`` holds ``vec(S)`` (d^2, row-major)
    and the d(d-1)/2 entries of ``Omega``. ``W = [A_1^T; ...]`` is flattened row-major.
    """
    d = p.shape[0]
    ll = np.linalg.cholesky(p)
    l_it = np.linalg.inv(ll).T  # L^{-T}
    n_om = d * (d - 1) // 2
    per = d * d + n_om
    cols = []
    for a in range(d):
        for b in range(d):
            e = np.zeros((d, d))
            e[a, b] = -1.0
            cols.append(l_it @ e @ ll.T)
    for a in range(d):
        for b in range(a + 1, d):
            e = np.zeros((d, d))
            e[a, b], e[b, a] = 1.0, -1.0
            cols.append(l_it @ e @ ll.T)
    # vec of A^T (row-major) for each basis element: (d*d, per)
    t_blk = np.stack([c.T.reshape(-1) for c in cols], axis=1)
    t = np.zeros((k * d * d, k * per))
    w0 = np.zeros(k * d * d)
    for j in range(k):
        t[j * d * d : (j + 1) * d * d, j * per : (j + 1) * per] = t_blk
        w0[j * d * d : (j + 1) * d * d] = (-margins[j] * np.eye(d)).T.reshape(-1)
    return t, w0, per


class _SystemsBlock:
    """One block's part of the program (objective in cvxpy, numeric decoding afterwards)."""

    def __init__(self, gamma, x, y, p, *, margin, ridge, time_scale, what, step_s=None):
        d = x.shape[1]
        k = gamma.shape[1]
        self.p, self.k, self.d, self.time_scale, self.what = p, k, d, time_scale, what
        self.step = None if step_s is None else float(step_s) / time_scale
        sx, self.sy = _scales(x, y, time_scale)
        g, h, c = moments(gamma, x / sx, y * self.sy)
        self.g, self.h, self.c = g, h, c
        lam = ridge * float(np.trace(g)) / (k * d)
        self.margins = np.broadcast_to(np.asarray(margin, dtype=np.float64), (k,))
        self.t, self.w0, per = _parametrisation(p, self.margins, k)
        # row-major vec(W) has index (j*d + a)*d + b; tr(W^T G W) = sum_b W[:, b]^T G W[:, b]
        idx = np.arange(k * d * d).reshape(k * d, d)
        quad = np.zeros((self.t.shape[1], self.t.shape[1]))
        lin = np.zeros(self.t.shape[1])
        gb = g + lam * np.eye(k * d)
        for b in range(d):
            tb = self.t[idx[:, b]]
            wb = self.w0[idx[:, b]]
            quad += tb.T @ gb @ tb
            lin += tb.T @ (gb @ wb - h[:, b])
        quad = 0.5 * (quad + quad.T)
        ev, vec = np.linalg.eigh(quad)
        root = (vec * np.sqrt(np.clip(ev, 0.0, None))).T
        self.s_vars = [cp.Variable((d, d), PSD=True) for _ in range(k)]
        self.n_om = per - d * d
        self.om = cp.Variable(k * self.n_om) if self.n_om else None
        pieces = []
        for j in range(k):
            pieces.append(cp.vec(self.s_vars[j], order="C"))
            if self.n_om:
                pieces.append(self.om[j * self.n_om : (j + 1) * self.n_om])
        theta = cp.hstack(pieces)
        self.objective = cp.sum_squares(root @ theta) + 2.0 * lin @ theta
        if self.step is not None:
            iu = np.triu_indices(d, 1)
            self._skew_map = np.zeros((d * d, self.n_om))  # om -> vec(Omega), row-major
            for i, (a, c) in enumerate(zip(*iu, strict=True)):
                self._skew_map[a * d + c, i], self._skew_map[c * d + a, i] = 1.0, -1.0

    def step_constraint(self, j: int):
        """One explicit Euler step of ``h`` decreases ``V`` too, for component ``j``.

        With ``M = L^T (I + h A) L^{-T} = I + h B``, ``(I + h A)^T P (I + h A) <= P`` iff
        ``|I + h B|_2 <= 1``; imposed with half the continuous margin,
        ``|I + h B|_2 <= 1 - r h / 2``. The norm is convex, so the decrease holds for every
        mixture of the systems and for every step up to ``h``.
        """
        d, r = self.d, float(self.margins[j])
        b = -r * np.eye(d) - self.s_vars[j]
        if self.n_om:
            om = self.om[j * self.n_om : (j + 1) * self.n_om]
            b = b + cp.reshape(self._skew_map @ om, (d, d), order="C")
        # |I + h B|_2 <= c  iff  (B + B^T) + h B^T B <= -kappa I, kappa = (1 - c^2) / h; with
        # B + B^T = -2 r I - 2 S:  h B^T B <= 2 S + (2 r - kappa) I, i.e. (Schur complement)
        # [[2 S + (2 r - kappa) I, sqrt(h) B^T], [sqrt(h) B, I]] >= 0. Divided by h, unlike
        # [[c I, I + h B], [.., c I]], which is nearly singular for small h (solver accuracy).
        h = self.step
        c = 1.0 - 0.5 * r * h
        kappa = (1.0 - c * c) / h
        top = 2.0 * self.s_vars[j] + (2.0 * r - kappa) * np.eye(d)
        off = np.sqrt(h) * b
        return cp.bmat([[top, off.T], [off, np.eye(d)]]) >> 0

    def step_violations(self) -> set[int]:
        """Components whose current solution breaks the step condition (with a tolerance
        between the imposed bound and 1)."""
        if self.step is None:
            return set()
        norms = _step_norms(self._systems()[1], self.p, self.step)
        return {j for j, n in enumerate(norms) if n > 1.0 - 0.25 * self.margins[j] * self.step}

    def _systems(self):
        k, d = self.k, self.d
        th = []
        for j in range(k):
            # exact feasibility: project each S onto the PSD cone (solver tolerance)
            sv = 0.5 * (self.s_vars[j].value + self.s_vars[j].value.T)
            ev_s, vec_s = np.linalg.eigh(sv)
            th.append(((vec_s * np.clip(ev_s, 0.0, None)) @ vec_s.T).reshape(-1))
            if self.n_om:
                th.append(self.om.value[j * self.n_om : (j + 1) * self.n_om])
        wv = (self.w0 + self.t @ np.concatenate(th)).reshape(k * d, d)
        return wv, np.stack([wv[j * d : (j + 1) * d, :].T for j in range(k)])

    def decode(self, status: str) -> LinearSystems:
        wv, a_n = self._systems()
        max_eig = _certify(a_n, self.p, self.margins, self.what)
        if self.step is not None:
            _certify_step(a_n, self.p, self.step, self.what)
        mse = float(np.trace(wv.T @ self.g @ wv) - 2.0 * np.sum(self.h * wv) + self.c)
        return LinearSystems(a_n / self.time_scale, status, max_eig, mse / self.sy**2)


def solve_linear_systems(
    gamma,
    x,
    y,
    p,
    *,
    margin,
    ridge: float,
    time_scale: float,
    solver: str,
    what: str = "linear systems",
    step_s: float | None = None,
) -> LinearSystems:
    """Fit ``A_k`` (see the module docstring) from moments; ``margin`` is ``r T`` (a float, or
    one value per component); with ``step_s`` (s) one explicit Euler step of that length (or
    shorter) also decreases ``V`` (:meth:`_SystemsBlock.step_constraint`).

    The LMIs are imposed through the exact parametrisation of :func:`_parametrisation`: one
    3 x 3 PSD variable and one skew matrix per component, so cvxpy's compile time stays small.
    """
    block = dict(margin=margin, ridge=ridge, time_scale=time_scale, what=what, step_s=step_s)
    return solve_linear_systems_joint([(gamma, x, y, p, block)], solver=solver, what=what)[0]


def solve_linear_systems_joint(blocks, *, solver: str, what: str) -> list[LinearSystems]:
    """Solve several independent blocks (e.g. position and orientation) as one program.

    ``blocks`` holds ``(gamma, x, y, p, options)`` tuples, ``options`` the keyword arguments
    ``margin``, ``ridge``, ``time_scale`` and ``what`` of :func:`solve_linear_systems`. The
    objective is the sum of the blocks' (independent) objectives, so the optimum of each block
    is the one it would have alone; one problem costs one compilation and one solver call.
    """
    parts = [_SystemsBlock(g, x, y, p, **opts) for g, x, y, p, opts in blocks]
    objective = cp.Minimize(sum(b.objective for b in parts))
    # The Euler-step conditions (blocks with a ``step_s``) are added lazily: solve, add the
    # conditions the solution breaks, solve again. Conditions that hold at the optimum of a
    # convex program do not change it, so the result is the optimum of the full program, and
    # when none binds (small time steps) it costs nothing.
    active: list[set[int]] = [set() for _ in parts]
    for _ in range(_MAX_STEP_ROUNDS):
        cons = [b.step_constraint(j) for b, act in zip(parts, active, strict=True) for j in act]
        status = _solve(cp.Problem(objective, cons), solver, what)
        grown = False
        for b, act in zip(parts, active, strict=True):
            new = b.step_violations() - act
            act |= new
            grown = grown or bool(new)
        if not grown:
            break
    else:
        for b, act in zip(parts, active, strict=True):
            act |= set(range(b.k)) if b.step is not None else set()
        cons = [b.step_constraint(j) for b, act in zip(parts, active, strict=True) for j in act]
        status = _solve(cp.Problem(objective, cons), solver, what)
    return [b.decode(status) for b in parts]


def solve_linear_systems_per_sample(
    gamma, x, y, p, *, margin: float, ridge: float, time_scale: float, solver: str
) -> LinearSystems:
    """The same program built sample by sample (cost grows with N). Benchmarks and tests only."""
    n, d = x.shape
    k = gamma.shape[1]
    sx, sy = _scales(x, y, time_scale)
    xn, yn = x / sx, y * sy
    g, _, _ = moments(gamma, xn, yn)
    lam = ridge * float(np.trace(g)) / (k * d)
    a = [cp.Variable((d, d)) for _ in range(k)]
    pred = sum(cp.multiply(gamma[:, [j]], xn @ a[j].T) for j in range(k))
    obj = cp.sum_squares(pred - yn) / n
    if lam > 0:
        obj = obj + lam * sum(cp.sum_squares(aj) for aj in a)
    cons = []
    for aj in a:
        m = aj.T @ p + p @ aj
        cons.append(0.5 * (m + m.T) + 2.0 * margin * p << 0)
    prob = cp.Problem(cp.Minimize(obj), cons)
    status = _solve(prob, solver, "linear systems (per sample)")
    a_n = np.stack([aj.value for aj in a])
    max_eig = _certify(a_n, p, margin, "linear systems (per sample)")
    pred_v = sum(gamma[:, [j]] * (xn @ a_n[j].T) for j in range(k))
    mse = float(np.mean(np.sum((pred_v - yn) ** 2, axis=1))) / sy**2
    return LinearSystems(a_n / time_scale, status, max_eig, mse)


def learn_lyapunov(
    x, y, *, max_condition: float, max_samples: int, solver: str, what: str = "Lyapunov matrix"
) -> tuple[np.ndarray, str, float]:
    """Learn ``P`` (d, d) from demonstrated pairs (see the module docstring).

    Returns
    -------
    p : ndarray, shape (d, d)
    status : str
    violation : float
        Fraction of the (subsampled, moving) pairs with ``x^T P y >= 0``.
    """
    nx = np.linalg.norm(x, axis=1)
    ny = np.linalg.norm(y, axis=1)
    keep = (nx > 1e-9 * max(nx.max(), 1e-300)) & (ny > 1e-9 * max(ny.max(), 1e-300))
    d = x.shape[1]
    if np.count_nonzero(keep) < d:
        return np.eye(d), "identity (no motion)", 0.0
    xs = x[keep] / nx[keep, None]
    ys = y[keep] / ny[keep, None]
    idx = np.unique(np.linspace(0, xs.shape[0] - 1, min(xs.shape[0], max_samples)).round())
    xs, ys = xs[idx.astype(int)], ys[idx.astype(int)]
    p = cp.Variable((d, d), symmetric=True)
    # c_i = xs_i^T P ys_i = (xs_i (x) ys_i) . vec(P)
    feat = (xs[:, :, None] * ys[:, None, :]).reshape(xs.shape[0], d * d)
    c = feat @ cp.vec(p, order="C")
    eye = np.eye(d)
    prob = cp.Problem(
        cp.Minimize(cp.sum(cp.pos(c)) / xs.shape[0]), [p >> eye, p << max_condition * eye]
    )
    status = _solve(prob, solver, what)
    pv = 0.5 * (p.value + p.value.T)
    # project onto the feasible set exactly (solver tolerance)
    ev, vec = np.linalg.eigh(pv)
    pv = (vec * np.clip(ev, 1.0, max_condition)) @ vec.T
    violation = float(np.mean(np.sum((xs @ pv) * ys, axis=1) >= 0.0))
    return pv, status, violation
