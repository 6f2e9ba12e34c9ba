"""Pushes on the end effector during an episode: the sim "perturbation" scenario.

:class:`HandPush` is a ``gymnasium.Wrapper`` around any env of this package. At a chosen
control step (or one drawn from a window, seeded by ``reset(seed=...)``) it applies an
external wrench to the Panda hand (:meth:`TwistPandaEnv.set_hand_wrench`) for a number of
steps, optionally ending early once the hand has been pushed far enough, and then lets the
policy continue from where the push left the hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from se3ds_gym.envs.reference import quat_rotvec_world
from se3ds_gym.kinematics import integrate_pose
from se3ds_gym.validation import check_array

__all__ = ["PUSH_INFO_KEYS", "HandPush", "PushRecord"]

#: Keys :class:`HandPush` adds to ``info`` at every ``reset`` and ``step``.
PUSH_INFO_KEYS = (
    "push_active",
    "policy_paused",
    "push_start_step",
    "push_end_step",
    "push_force_world",
    "push_torque_world",
    "push_offset_m",
    "push_rotation_rad",
)

# Salt mixed into the reset seed for the start-step draw, so that it is independent of the
# env's own stream (which the same seed initialises).
_SEED_SALT = 0x9E3D


def _reached(value, previous, threshold) -> bool:
    """Whether ``|value|``, extrapolated by half of its last change, reaches ``threshold``:
    the push ends at the step nearest the threshold rather than the first one past it (the
    hand also coasts a little once the wrench is gone)."""
    if threshold is None:
        return False
    now = float(np.linalg.norm(value))
    change = max(now - float(np.linalg.norm(previous)), 0.0)
    return now + 0.5 * change >= threshold


@dataclass(frozen=True)
class PushRecord:
    """What a push did, for one episode (``HandPush.record`` once the push has ended).

    Attributes
    ----------
    start_step : int
        Index of the first ``step`` call (0-based, counted from ``reset``) with the wrench.
    end_step : int
        Index of the last one.
    n_steps : int
        ``end_step - start_step + 1``.
    stopped_early : bool
        Whether a ``stop_*`` threshold ended the push before ``duration_s``.
    offset_m : ndarray, shape (3,)
        Grip-site position at the end of the push minus the position the commanded twists
        alone would have reached from the pose at its start (m, world frame): how far the
        push moved the hand off the policy's own motion.
    rotation_rad : ndarray, shape (3,)
        The same for the orientation: rotation vector (rad, world frame) of
        ``q_end q_commanded^-1``.
    pos_start : ndarray, shape (3,)
        Grip-site position when the push began (m, world frame).
    pos_end : ndarray, shape (3,)
        Grip-site position when it ended.
    """

    start_step: int
    end_step: int
    n_steps: int
    stopped_early: bool
    offset_m: np.ndarray
    rotation_rad: np.ndarray
    pos_start: np.ndarray
    pos_end: np.ndarray


class HandPush(gym.Wrapper):
    """Push the Panda hand with a constant world-frame wrench during each episode.

    The wrench acts during the ``step`` calls ``start_step, start_step + 1, ...`` (counted
    from 0 after every ``reset``) for ``round(duration_s / dt)`` steps, or fewer when a
    ``stop_*`` threshold is reached first: after every step of the push the measured offset,
    extrapolated by half of its last change, is compared with it, so the push ends at the
    step nearest the threshold. The push also ends with the episode. The controller resists
    like a spring (BENCHMARKS.md gives its measured stiffness); beyond
    ``max_reference_error_m`` the twist-integrated reference is dragged along, so a force
    large enough to push the hand that far keeps moving it for as long as it acts, unless
    something blocks it.

    When the push ends the wrench is removed and, with ``reanchor=True``, the twist
    integration restarts from the measured pose
    (:meth:`~se3ds_gym.envs.twist_env.TwistPandaEnv.reset_reference_to_measured`): the
    policy continues from where the push left the hand instead of being pulled back to its
    old reference (the paper's "pushed away" scenario); with ``reanchor=False`` the hand
    springs back. Once re-anchored the hand overshoots briefly and settles near the offset
    recorded at the end of the push (BENCHMARKS.md: the transient and the final offsets).

    A zero wrench (both ``force_world`` and ``torque_world`` zero) leaves the env and the
    policy's actions untouched (no re-anchoring, no pause either): it is the control
    condition of an experiment, with the same bookkeeping and ``info`` keys (its
    ``push_offset_m`` is the controller's own tracking error over the window, about a
    millimetre).

    Parameters
    ----------
    env : gymnasium.Env
        An env of this package (a :class:`~se3ds_gym.envs.twist_env.TwistPandaEnv`
        underneath, possibly wrapped).
    force_world : array_like, shape (3,)
        Force on the hand, N, world frame.
    torque_world : array_like, shape (3,)
        Torque on the hand, N m, world frame.
    duration_s : float
        Longest time the wrench acts, s (> 0); rounded to whole control steps, at least one.
    start_step : int, optional
        ``step`` index (0-based) at which the push begins. Exactly one of ``start_step`` and
        ``start_window`` is given.
    start_window : tuple of int, optional
        ``(first, last)``: the start step is drawn uniformly from ``first ... last``
        (inclusive) at every ``reset``, from a generator reseeded by ``reset(seed=s)``
        (independently of the env's own stream); an unseeded first reset seeds it from the
        OS.
    stop_offset_m : float, optional
        End the push when the norm of ``info["push_offset_m"]`` reaches this (m).
    stop_rotation_rad : float, optional
        End the push when the norm of ``info["push_rotation_rad"]`` reaches this (rad).
    reanchor : bool
        Restart the twist integration from the measured pose when the push ends.
    pause_policy : bool
        While the push acts, execute a zero twist instead of the policy's action (still
        validated), as if the pusher held the arm: the hand then moves by the push alone,
        ``push_offset_m`` is its displacement from where the push began, and the policy
        reacts only once the push has ended, like a policy whose state jumps in the offline
        "perturbed" scenario. With False (default) the policy keeps acting during the push
        and may resist it.

    Attributes
    ----------
    record : PushRecord or None
        The push of the current episode once it has ended, else None.
    start_step_ : int
        Start step of the current episode's push (after ``reset``).

    Notes
    -----
    ``info`` gets, at every ``reset`` and ``step`` (:data:`PUSH_INFO_KEYS`):

    ``push_active`` (bool)
        This step was in the push (for a zero wrench: in its window).
    ``policy_paused`` (bool)
        This step executed a zero twist instead of the action (``pause_policy`` and a
        non-zero wrench): the step was the push's, not the policy's.
    ``push_start_step``, ``push_end_step`` (int)
        This episode's start step; the last step of the push once it has ended, else -1.
    ``push_force_world`` (3,) N, ``push_torque_world`` (3,) N m
        The wrench applied during this step (zeros outside the push).
    ``push_offset_m`` (3,) m, ``push_rotation_rad`` (3,) rad
        See :class:`PushRecord`: measured since the push began, frozen when it ends, zeros
        before it begins.

    To displace the hand by about ``X`` m along a unit vector ``u`` at step ``k``, use
    :meth:`by_offset` (``HandPush.by_offset(env, X * u, start_step=k)``: 120 N, at most 1 s,
    policy paused); BENCHMARKS.md lists the offsets it reaches in each task.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        force_world=(0.0, 0.0, 0.0),
        torque_world=(0.0, 0.0, 0.0),
        duration_s: float = 0.5,
        start_step: int | None = None,
        start_window: tuple[int, int] | None = None,
        stop_offset_m: float | None = None,
        stop_rotation_rad: float | None = None,
        reanchor: bool = True,
        pause_policy: bool = False,
    ):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "set_hand_wrench") or not hasattr(base, "dt"):
            raise TypeError(
                f"env: HandPush needs a se3ds_gym TwistPandaEnv underneath, got "
                f"{type(base).__name__}"
            )
        self._force = check_array(force_world, "force_world (N, world frame)", (3,))
        self._torque = check_array(torque_world, "torque_world (N m, world frame)", (3,))
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s: expected a finite time > 0 s, got {duration_s!r}")
        if (start_step is None) == (start_window is None):
            raise ValueError("give exactly one of start_step and start_window")
        if start_step is not None:
            if int(start_step) != start_step or start_step < 0:
                raise ValueError(f"start_step: expected an integer >= 0, got {start_step!r}")
            start_step = int(start_step)
        if start_window is not None:
            window = tuple(start_window)
            if (
                len(window) != 2
                or any(int(v) != v for v in window)
                or not 0 <= window[0] <= window[1]
            ):
                raise ValueError(
                    f"start_window: expected integers (first, last) with "
                    f"0 <= first <= last, got {start_window!r}"
                )
            start_window = (int(window[0]), int(window[1]))
        stops = (("stop_offset_m", stop_offset_m), ("stop_rotation_rad", stop_rotation_rad))
        for name, val in stops:
            if val is not None and not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name}: expected None or a finite value > 0, got {val!r}")
        self.force_world = self._force.copy()
        self.torque_world = self._torque.copy()
        self.duration_s = float(duration_s)
        self.start_step = start_step
        self.start_window = start_window
        self.stop_offset_m = stop_offset_m
        self.stop_rotation_rad = stop_rotation_rad
        self.reanchor = bool(reanchor)
        self.pause_policy = bool(pause_policy)
        self._n_push = max(1, round(self.duration_s / base.dt))
        self._is_zero = not (np.any(self._force) or np.any(self._torque))
        self._rng: np.random.Generator | None = None
        self.record: PushRecord | None = None
        self.start_step_ = -1
        self._k = 0
        self._end = -1
        self._active = False
        self._offset = np.zeros(3)
        self._rotation = np.zeros(3)

    @classmethod
    def by_offset(
        cls,
        env: gym.Env,
        offset_world_m,
        *,
        start_step: int | None = None,
        start_window: tuple[int, int] | None = None,
        force_n: float = 120.0,
        max_duration_s: float = 1.0,
        pause_policy: bool = True,
        reanchor: bool = True,
    ) -> HandPush:
        """A push that moves the hand by about ``offset_world_m`` and lets go.

        A force of ``force_n`` N along ``offset_world_m`` acts until the hand's offset
        (``info["push_offset_m"]``) reaches ``|offset_world_m|`` (the push ends at the step
        nearest it) or for at most ``max_duration_s``; by default the policy is paused
        meanwhile (``pause_policy``), so the offset is the hand's displacement from where
        the push began. A zero ``offset_world_m`` gives the zero (control) push.

        Parameters
        ----------
        env : gymnasium.Env
            As for :class:`HandPush`.
        offset_world_m : array_like, shape (3,)
            Wanted displacement of the grip site, m, world frame.
        start_step, start_window, pause_policy, reanchor
            As for :class:`HandPush`.
        force_n : float
            Force magnitude, N; above the ~60 N the controller holds at its 3 cm reference
            clamp, so that the hand keeps moving until the offset is reached.
        max_duration_s : float
            Longest push, s.
        """
        off = check_array(offset_world_m, "offset_world_m (m, world frame)", (3,))
        dist = float(np.linalg.norm(off))
        if not (math.isfinite(force_n) and force_n > 0.0):
            raise ValueError(f"force_n: expected a finite force > 0 N, got {force_n!r}")
        force = force_n * off / dist if dist > 0.0 else np.zeros(3)
        return cls(
            env,
            force_world=force,
            duration_s=max_duration_s,
            start_step=start_step,
            start_window=start_window,
            stop_offset_m=dist if dist > 0.0 else None,
            pause_policy=pause_policy,
            reanchor=reanchor,
        )

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if self.start_window is not None:
            if seed is not None:
                self._rng = np.random.default_rng([int(seed), _SEED_SALT])
            elif self._rng is None:
                self._rng = np.random.default_rng()
            lo, hi = self.start_window
            self.start_step_ = int(self._rng.integers(lo, hi + 1))
        else:
            self.start_step_ = self.start_step
        self._k = 0
        self._end = -1
        self._active = False
        self.record = None
        self._offset = np.zeros(3)
        self._rotation = np.zeros(3)
        self._add_info(info, False, False)
        return obs, info

    def step(self, action):
        base = self.env.unwrapped
        k = self._k
        if k == self.start_step_:
            self._begin(base)
        paused = self._active and self.pause_policy and not self._is_zero
        if paused:
            # Still reject a malformed action, then execute a zero twist instead.
            check_array(action, "action (twist [v (m/s), omega (rad/s)])", (6,))
            action = np.zeros(6)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._k += 1
        active = self._active
        if active:
            # Where the executed twist alone (clipped as the env clips it) takes the pose.
            a = np.clip(
                np.asarray(action, dtype=np.float64), base.action_space.low, base.action_space.high
            )
            self._p_cmd, self._q_cmd = integrate_pose(
                self._p_cmd, self._q_cmd, a[:3], a[3:], base.dt
            )
            pos, quat = base.eef_pose()
            prev_offset, prev_rotation = self._offset, self._rotation
            self._offset = pos - self._p_cmd
            self._rotation = quat_rotvec_world(quat, self._q_cmd)
            n_done = k - self.start_step_ + 1
            hit = _reached(self._offset, prev_offset, self.stop_offset_m) or _reached(
                self._rotation, prev_rotation, self.stop_rotation_rad
            )
            if hit or n_done >= self._n_push or terminated or truncated:
                self._finish(base, k, stopped_early=hit and n_done < self._n_push, pos=pos)
        self._add_info(info, active, paused)
        return obs, reward, terminated, truncated, info

    # ------------------------------------------------------------------ internals
    def _begin(self, base) -> None:
        self._p_cmd, self._q_cmd = base.eef_pose()
        self._pos_start = self._p_cmd.copy()
        if not self._is_zero:
            base.set_hand_wrench(self._force, self._torque)
        self._active = True

    def _finish(self, base, k, *, stopped_early, pos) -> None:
        if not self._is_zero:
            base.clear_hand_wrench()
            if self.reanchor:
                base.reset_reference_to_measured()
        self._active = False
        self._end = k
        self.record = PushRecord(
            start_step=self.start_step_,
            end_step=k,
            n_steps=k - self.start_step_ + 1,
            stopped_early=bool(stopped_early),
            offset_m=self._offset.copy(),
            rotation_rad=self._rotation.copy(),
            pos_start=self._pos_start,
            pos_end=pos.copy(),
        )

    def _add_info(self, info, active, paused) -> None:
        info["push_active"] = bool(active)
        info["policy_paused"] = bool(paused)
        info["push_start_step"] = int(self.start_step_)
        info["push_end_step"] = int(self._end)
        info["push_force_world"] = self._force.copy() if active else np.zeros(3)
        info["push_torque_world"] = self._torque.copy() if active else np.zeros(3)
        info["push_offset_m"] = self._offset.copy()
        info["push_rotation_rad"] = self._rotation.copy()
