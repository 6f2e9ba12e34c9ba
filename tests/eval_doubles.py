"""Test doubles for the evaluation harness: small policies with the estimator contract."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from se3ds_gym import NotFittedError
from se3ds_gym.demonstration import check_demos
from se3ds_gym.kinematics import integrate_pose
from se3ds_gym.preprocessing import finite_difference_twist
from se3ds_gym.quaternion import quat_conjugate, quat_multiply, rotvec_from_quat
from se3ds_gym.validation import check_pose_batch


class LinearPoseDS:
    """A globally stable linear pose DS with two scalar gains fitted by least squares.

    ``v = -a (p - p_att)``, ``omega = b rotvec(q_att conj(q))`` (world frame), with ``a, b > 0``
    fitted to the demos' forward-difference twists, and a two-component ``gamma`` (distance to
    the mean start and to the attractor) for the Fig. 3 plot.
    """

    def __init__(self, *, min_gain: float = 1e-3):
        self.min_gain = min_gain

    def fit(self, demos):
        demos = check_demos(demos)
        self.pos_att_ = np.mean([d.pos[-1] for d in demos], axis=0)
        q = demos[0].quat[-1]
        self.quat_att_ = q / np.linalg.norm(q)
        e, v, r, w = [], [], [], []
        for d in demos:
            tw = finite_difference_twist(d.t, d.pos, d.quat)[:-1]
            e.append(d.pos[:-1] - self.pos_att_)
            v.append(tw[:, :3])
            r.append(self._rot_err(d.quat[:-1]))
            w.append(tw[:, 3:])
        e, v, r, w = map(np.concatenate, (e, v, r, w))
        self.a_ = max(self.min_gain, -float(np.sum(e * v)) / float(np.sum(e * e)))
        self.b_ = max(self.min_gain, float(np.sum(r * w)) / max(float(np.sum(r * r)), 1e-12))
        self.centres_ = np.stack([np.mean([d.pos[0] for d in demos], axis=0), self.pos_att_])
        self.scale_ = max(float(np.linalg.norm(self.centres_[0] - self.centres_[1])), 1e-9)
        self.n_params_ = 2 + 3 + 4
        return self

    def _rot_err(self, quat):
        return rotvec_from_quat(quat_multiply(self.quat_att_, quat_conjugate(quat)))

    def _check(self, pos, quat):
        if not hasattr(self, "a_"):
            raise NotFittedError("LinearPoseDS is not fitted yet; call fit first")
        return check_pose_batch(pos, quat)

    def predict(self, pos, quat):
        p, q, single = self._check(pos, quat)
        v = -self.a_ * (p - self.pos_att_)
        w = self.b_ * self._rot_err(q)
        return (v[0], w[0]) if single else (v, w)

    def gamma(self, pos, quat):
        p, _, _ = self._check(pos, quat)
        d2 = np.sum((p[:, None, :] - self.centres_[None]) ** 2, axis=-1) / self.scale_**2
        g = np.exp(-(d2 - d2.min(axis=1, keepdims=True)))
        g /= g.sum(axis=1, keepdims=True)
        return g


class ExplodingDS(LinearPoseDS):
    """Diverges: the linear gain has the wrong sign (for the divergence handling)."""

    def predict(self, pos, quat):
        v, w = super().predict(pos, quat)
        return -50.0 * v, w


class NaNBeyond(LinearPoseDS):
    """Returns a NaN twist where coordinate ``axis`` exceeds ``limit`` (a policy that breaks
    down somewhere)."""

    def __init__(self, *, limit: float = np.inf, axis: int = 0, min_gain: float = 1e-3):
        super().__init__(min_gain=min_gain)
        self.limit = limit
        self.axis = axis

    def predict(self, pos, quat):
        v, w = super().predict(pos, quat)
        bad = np.atleast_2d(pos)[:, self.axis] > self.limit
        if np.ndim(v) == 1:
            return (np.full(3, np.nan), w) if bad[0] else (v, w)
        v = v.copy()
        v[bad] = np.nan
        return v, w


class ReplayPolicy:
    """Replays one demo: at the state nearest to demo sample i (by position) it returns the
    forward-difference twist to sample i + 1, so a rollout from the demo's start with the
    demo's time step reproduces it exactly (integrate_pose inverts the forward difference)."""

    def __init__(self, demo=None):
        self.demo = demo

    def fit(self, demos):
        d = self.demo if self.demo is not None else demos[0]
        self.pos_ = d.pos
        self.twist_ = finite_difference_twist(d.t, d.pos, d.quat)
        self.n_params_ = int(self.twist_.size)
        return self

    def predict(self, pos, quat):
        p, _, single = check_pose_batch(pos, quat)
        i = np.argmin(np.sum((p[:, None] - self.pos_[None]) ** 2, axis=-1), axis=1)
        tw = self.twist_[i]
        return (tw[0, :3], tw[0, 3:]) if single else (tw[:, :3], tw[:, 3:])


def synthetic_demos(n_demos=3, n_samples=40, dt=0.05, unit="m", seed=0):
    """Demos of a known stable system: positions and orientations decaying to a goal."""
    from se3ds_gym import Demonstration
    from se3ds_gym.quaternion import quat_from_rotvec

    rng = np.random.default_rng(seed)
    t = dt * np.arange(n_samples)
    goal_p = np.array([0.5, 0.0, 0.3])
    goal_r = np.array([0.0, 0.0, 0.3])
    demos = []
    for i in range(n_demos):
        p0 = goal_p + np.array([-0.3, 0.2, 0.2]) + 0.02 * rng.normal(size=3)
        r0 = goal_r + np.array([0.4, -0.2, 0.1]) + 0.02 * rng.normal(size=3)
        s = np.exp(-1.5 * t)[:, None]
        # Positions: a curved path (x decays faster than y, z) so the nearest-sample replay
        # is unambiguous.
        pos = goal_p + (p0 - goal_p) * np.concatenate([s**2, s, s], axis=1)
        quat = quat_from_rotvec(goal_r + (r0 - goal_r) * s)
        demos.append(
            Demonstration(
                t=t, pos=pos, quat=quat, pos_unit=unit, frame="world", name=f"synthetic/{i}"
            )
        )
    return demos


class FakeUnreachableError(ValueError):
    """Raised by :class:`KinematicPoseEnv` for start poses it declares unreachable."""


class KinematicPoseEnv(gym.Env):
    """A stand-in for the se3ds-gym envs: the commanded twist is integrated exactly.

    Dict observation ``eef_pos`` (3,) m and ``eef_quat`` (4,) wxyz; action ``[v, omega]``
    world frame, bounded by ``max_lin`` (m/s) and ``max_ang`` (rad/s); ``reset(options=
    {"eef_pos", "eef_quat"})``; ``dt`` control period in s; ``info["is_success"]`` when within
    ``goal_tol`` of ``goal_pos`` (and then ``terminated``); ``reset`` raises
    :class:`FakeUnreachableError` for starts above ``unreachable_above_z``.
    """

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(
        self,
        dt=0.05,
        max_lin=1.0,
        max_ang=2.0,
        goal_pos=(0.5, 0.0, 0.3),
        goal_tol=0.02,
        unreachable_above_z=np.inf,
    ):
        self.dt = dt
        self.unreachable_above_z = unreachable_above_z
        self.goal_pos = np.asarray(goal_pos, dtype=np.float64)
        self.goal_tol = goal_tol
        self.observation_space = spaces.Dict(
            {
                "eef_pos": spaces.Box(-np.inf, np.inf, (3,), np.float64),
                "eef_quat": spaces.Box(-1.0, 1.0, (4,), np.float64),
            }
        )
        hi = np.array([max_lin] * 3 + [max_ang] * 3)
        self.action_space = spaces.Box(-hi, hi, dtype=np.float64)

    def _obs(self):
        return {"eef_pos": self.pos.copy(), "eef_quat": self.quat.copy()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        self.pos = np.asarray(options.get("eef_pos", self.goal_pos), dtype=np.float64)
        if self.pos[2] > self.unreachable_above_z:
            raise FakeUnreachableError(f"start z = {self.pos[2]:.3f} m is out of reach")
        q = np.asarray(options.get("eef_quat", [1.0, 0, 0, 0]), dtype=np.float64)
        self.quat = q / np.linalg.norm(q)
        return self._obs(), {"is_success": False}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        self.pos, self.quat = integrate_pose(self.pos, self.quat, a[:3], a[3:], self.dt)
        ok = bool(np.linalg.norm(self.pos - self.goal_pos) < self.goal_tol)
        # Like the se3ds-gym envs: terminated on success.
        return self._obs(), float(ok), ok, False, {"is_success": ok}


class RecordingDS(LinearPoseDS):
    """Records the names of the demos of every ``fit`` (class-wide), to check training sets."""

    fitted_on: ClassVar[list[tuple[str, ...]]] = []

    def fit(self, demos):
        type(self).fitted_on.append(tuple(d.name for d in demos))
        return super().fit(demos)


class SlowFitDS(LinearPoseDS):
    """Takes a quarter of a second to fit, so that a run of several units lasts long enough to be
    interrupted half-way, however fast the machine.

    With the environment variables ``SE3DS_TEST_GATE`` (a file) and ``SE3DS_TEST_UNITS`` (a run's
    unit folder) set, a fit also waits while the gate file exists once a unit has been stored
    there (at most 120 s), and says so by creating ``<gate>.waiting``: a test can then interrupt
    the run half-way, in this wait, however slow the machine."""

    def fit(self, demos):
        time.sleep(0.25)
        gate, units = os.environ.get("SE3DS_TEST_GATE"), os.environ.get("SE3DS_TEST_UNITS")
        if gate and units and any(Path(units).glob("*__seed*.json")):
            Path(gate + ".waiting").touch()
            deadline = time.monotonic() + 120
            while Path(gate).exists() and time.monotonic() < deadline:
                time.sleep(0.01)
        return super().fit(demos)


class CountingDS(LinearPoseDS):
    """Counts calls to ``fit`` (class-wide), to check that bad input fails before any fit."""

    n_fits = 0

    def fit(self, demos):
        type(self).n_fits += 1
        return super().fit(demos)


class RaisingDS(LinearPoseDS):
    """Raises in ``fit`` on the demos of a task whose demo names start with ``task``."""

    def __init__(self, *, task: str = "", min_gain: float = 1e-3):
        super().__init__(min_gain=min_gain)
        self.task = task

    def fit(self, demos):
        if demos[0].name.startswith(self.task):
            raise ValueError(f"cannot fit the {self.task or 'any'} demos (test double)")
        return super().fit(demos)


class InterruptedFitDS(LinearPoseDS):
    """A fit during which Ctrl-C arrives and does not come out as a ``KeyboardInterrupt``.

    The fit sends SIGINT to its own process; the ``KeyboardInterrupt`` it raises then comes out
    as a ``SystemError`` caused by it (``how="chained"``: what a numba-compiled function that
    returns an array does when the interrupt lands in its call back into Python), or is dropped
    (``how="dropped"``: what happens to an exception in a ``__del__``), and the fit goes on.

    With the environment variable ``SE3DS_TEST_INTERRUPT`` set (a file), only a fit that finds
    the file interrupts, and deletes it: one fit of a run is interrupted, a resumed run
    completes."""

    def __init__(self, *, how: str = "chained", min_gain: float = 1e-3):
        super().__init__(min_gain=min_gain)
        self.how = how

    def fit(self, demos):
        flag = os.environ.get("SE3DS_TEST_INTERRUPT")
        if flag is None or _take(flag):
            try:
                signal.raise_signal(signal.SIGINT)  # the handler raises KeyboardInterrupt here
            except KeyboardInterrupt as exc:
                if self.how == "chained":
                    raise SystemError("fit returned a result with an exception set") from exc
        return super().fit(demos)


def _take(path: str) -> bool:
    """Delete ``path``; True if this call deleted it (one caller wins, across processes)."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        return False
    return True


def write_robotasks9(folder: Path, tasks=("alpha", "beta", "gamma"), *, seed: int = 0) -> Path:
    """A RoboTasks9-format folder of synthetic tasks (cm): 3 demos of 60 samples each."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, task in enumerate(tasks):
        demos = synthetic_demos(n_demos=3, n_samples=60, seed=seed + k)
        arr = np.stack([np.concatenate([100 * d.pos, d.quat], axis=1) for d in demos])
        np.save(folder / f"{task}.npy", arr)
    return folder


def _wait_for(condition, timeout_s: float = 120.0) -> bool:
    """Poll ``condition()`` until it holds (True) or ``timeout_s`` passes (False)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


class DyingDS(LinearPoseDS):
    """The process that fits the demos of ``task`` dies (SIGKILL) in ``fit``: a worker crash.

    ``gate`` (a folder), when given: the crash happens only while ``<gate>/die`` exists, and
    only once another unit is running, which then stays running until the dead process is
    gone, so that a unit is running in another worker when this one dies, whatever the speed
    of the machine. The first other fit to start is that witness: it creates
    ``<gate>/started``, the dying fit waits for it, writes its pid to ``<gate>/dead.pid`` and
    kills itself, and the witness waits until that process no longer exists (the parent
    reaped it).
    """

    def __init__(self, *, task: str = "", gate: str = "", min_gain: float = 1e-3):
        super().__init__(min_gain=min_gain)
        self.task = task
        self.gate = gate

    def fit(self, demos):
        gate = Path(self.gate) if self.gate else None
        dying = demos[0].name.startswith(self.task) and (gate is None or (gate / "die").exists())
        if dying:
            if gate is not None:
                _wait_for((gate / "started").exists)
                pid_file = gate / "dead.pid"
                pid_file.with_suffix(".tmp").write_text(str(os.getpid()))
                pid_file.with_suffix(".tmp").replace(pid_file)
            os.kill(os.getpid(), signal.SIGKILL)
        if gate is not None and (gate / "die").exists() and _create(gate / "started"):
            pid_file = gate / "dead.pid"
            _wait_for(lambda: pid_file.exists() and _gone(int(pid_file.read_text())))
        return super().fit(demos)


def _create(path: Path) -> bool:
    """Create ``path``; True if this call created it (one caller wins, across processes)."""
    try:
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


class MovableLinearDS(LinearPoseDS):
    """A :class:`LinearPoseDS` that can be moved to a new goal (``with_attractor``)."""

    def with_attractor(self, pos, quat):
        import copy

        moved = copy.deepcopy(self)
        moved.pos_att_ = np.asarray(pos, dtype=np.float64).copy()
        moved.quat_att_ = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
        return moved


#: The end orientation of :func:`synthetic_demos` (rotation vector, rad).
SYNTHETIC_GOAL_ROTVEC = (0.0, 0.0, 0.3)


class KinematicGoalEnv(KinematicPoseEnv):
    """A goal-conditioned stand-in (the ``GoalEnv`` observation) whose goal is where the hand
    must end: a place goal.

    Observation ``observation`` (7,) = ``eef_pos``, ``eef_quat`` (``observation_slices``),
    ``achieved_goal`` the hand position (3,) m, ``desired_goal`` (3,) m, drawn at every reset
    from ``np_random`` uniformly within ``goal_range`` m per axis of ``goal_pos`` (or given by
    ``options["desired_goal"]``); success within ``goal_tol`` of it. ``goal_eef_pose(g)`` is
    ``g`` with the orientation :func:`synthetic_demos` end at. ``render()`` (with
    ``render_mode="rgb_array"``) gives a uint8 image whose three channels hold
    ``round(100 (p + 1))`` of the hand position ``p``, so a frame says when it was taken, and
    whose second row starts with the camera's name (ASCII, red channel);
    ``fail_render=True`` makes it raise, as an env without an OpenGL context does.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 20}
    place_goal = True
    observation_slices: ClassVar[dict] = {"eef_pos": slice(0, 3), "eef_quat": slice(3, 7)}

    def __init__(
        self,
        dt=0.05,
        goal_range=0.06,
        render_mode=None,
        render_width=32,
        render_height=24,
        render_camera=None,
        fail_render=False,
        **kwargs,
    ):
        super().__init__(dt=dt, **kwargs)
        self.goal_range = goal_range
        self.render_mode = render_mode
        self.render_size = (render_height, render_width)
        self.render_camera = render_camera
        self.fail_render = fail_render
        box = spaces.Box(-np.inf, np.inf, (3,), np.float64)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, (7,), np.float64),
                "achieved_goal": box,
                "desired_goal": box,
            }
        )
        self.goal_space = box
        self.desired_goal = self.default_goal

    @property
    def default_goal(self):
        return self.goal_pos.copy()

    def goal_eef_pose(self, desired_goal):
        from se3ds_gym.quaternion import quat_from_rotvec

        return np.asarray(desired_goal, dtype=np.float64).copy(), quat_from_rotvec(
            np.array(SYNTHETIC_GOAL_ROTVEC)
        )

    def _goal_obs(self, obs):
        return {
            "observation": np.concatenate([obs["eef_pos"], obs["eef_quat"]]),
            "achieved_goal": obs["eef_pos"].copy(),
            "desired_goal": self.desired_goal.copy(),
        }

    def _success(self):
        return bool(np.linalg.norm(self.pos - self.desired_goal) < self.goal_tol)

    def reset(self, *, seed=None, options=None):
        options = dict(options or {})
        goal = options.pop("desired_goal", None)
        obs, _ = super().reset(seed=seed, options=options)
        if goal is None:
            goal = self.goal_pos + self.np_random.uniform(-self.goal_range, self.goal_range, 3)
        self.desired_goal = np.asarray(goal, dtype=np.float64).copy()
        return self._goal_obs(obs), {"is_success": self._success()}

    def step(self, action):
        obs, _, _, truncated, _ = super().step(action)
        ok = self._success()
        return self._goal_obs(obs), float(ok), ok, truncated, {"is_success": ok}

    def render(self):
        if self.render_mode != "rgb_array":
            raise ValueError("render_mode is not 'rgb_array'")
        if self.fail_render:
            raise RuntimeError("no OpenGL context (test double)")
        h, w = self.render_size
        code = np.clip(np.round(100.0 * (self.pos + 1.0)), 0, 255).astype(np.uint8)
        image = np.broadcast_to(code, (h, w, 3)).copy()
        name = np.frombuffer(str(self.render_camera).encode()[:w], dtype=np.uint8)
        image[1, : len(name), 0] = name
        return image
