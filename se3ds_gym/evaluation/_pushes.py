"""How the simulated ``perturbed`` scenario pushes the hand: one protocol, two pushes.

The sim loop (:func:`se3ds_gym.evaluation.run_sim_episode`) knows pushes only through
:class:`SimPush`: before an evaluation it asks the push whether it can act on the env
(:meth:`SimPush.check_env`); for each perturbed episode it asks for the env to step and for
the actions that replace the policy's at given steps (:meth:`SimPush.apply`). A push either
changes the env (:class:`WrenchPush` wraps it in an external-force wrapper) or the actions
(:class:`CommandedPush` replaces them by a displacing twist), or both.
"""

from __future__ import annotations

import math
import numbers
from typing import Protocol, runtime_checkable

import numpy as np

from se3ds_gym.evaluation.errors import BadValueError, EvaluationError
from se3ds_gym.evaluation.scenarios import ScenarioStart
from se3ds_gym.quaternion import rotvec_from_quat

__all__ = ["CommandedPush", "SimPush", "WrenchPush", "check_push"]


@runtime_checkable
class SimPush(Protocol):
    """What the sim loop needs of a push.

    Methods
    -------
    describe() -> dict
        The push's settings, JSON-serialisable, for ``results.json`` (with a ``"kind"``).
    check_env(env) -> None
        Raise :class:`EvaluationError` unless the push can act on ``env``; called once per
        evaluation, before any episode runs.
    apply(env, start) -> (env, actions)
        The push of one episode whose :class:`ScenarioStart` has a ``perturb_step``: the env
        to step for this episode (``env`` itself or a wrapper of it) and the actions that
        replace the policy's, ``{step index k: twist (6,) [v (m/s), omega (rad/s)]}``
        (``k`` counts ``env.step`` calls from 0; empty for none).
    """

    def describe(self) -> dict: ...

    def check_env(self, env) -> None: ...

    def apply(self, env, start: ScenarioStart) -> tuple[object, dict[int, np.ndarray]]: ...


def _check_positive(name: str, value, unit: str) -> None:
    if isinstance(value, bool) or not (
        isinstance(value, numbers.Real) and math.isfinite(value) and value > 0
    ):
        raise BadValueError(name, f": expected a finite number > 0 ({unit}), got {value!r}")


def check_push(push) -> SimPush:
    """``push`` if it implements :class:`SimPush`, else a ``TypeError`` naming what is missing."""
    if not isinstance(push, SimPush):
        missing = [m for m in ("describe", "check_env", "apply") if not hasattr(push, m)]
        raise TypeError(
            f"push: expected a SimPush (CommandedPush, WrenchPush, or an object with "
            f"describe, check_env and apply), got {type(push).__name__} without "
            f"{', '.join(missing)}"
        )
    return push


class CommandedPush:
    """Push the hand in simulation by commanding the displacement as a twist.

    During the push the policy's action is replaced by the constant twist that moves the end
    effector by the scenario's offset in ``duration_s`` (longer if the action space cannot
    reach that speed); the controller executes it, and the policy then has to recover from
    wherever the hand ended up. It stands in for an external-wrench push, and applies both
    the position and the rotation part of the scenario's offset.

    Parameters
    ----------
    duration_s : float
        Nominal duration of the push in s (> 0).
    """

    name = "commanded"

    def __init__(self, duration_s: float = 0.3):
        _check_positive("duration_s", duration_s, "s")
        self.duration_s = duration_s

    def describe(self) -> dict:
        """The push's settings for ``results.json``."""
        return {"kind": self.name, "duration_s": self.duration_s}

    def check_env(self, env) -> None:
        """Any env with a twist action can be pushed by a commanded twist: never raises."""

    def actions(self, dpos, dquat, dt: float, high: np.ndarray) -> np.ndarray:
        """The push's actions, shape (n, 6): a constant twist ``[v, omega]`` that moves by
        ``dpos`` and rotates by ``dquat`` (world frame) in ``n`` control periods of ``dt``."""
        twist = np.concatenate([np.asarray(dpos, float), rotvec_from_quat(dquat)])
        n = max(1, math.ceil(self.duration_s / dt - 1e-9))
        with np.errstate(divide="ignore", invalid="ignore"):
            need = np.nanmax(np.where(np.isfinite(high), np.abs(twist) / (n * dt) / high, 0.0))
        if need > 1.0:
            n = math.ceil(n * need)
        return np.tile(twist / (n * dt), (n, 1))

    def apply(self, env, start: ScenarioStart) -> tuple[object, dict[int, np.ndarray]]:
        """``env`` unchanged, and :meth:`actions` from the step before ``start.perturb_step``
        (so that the observation at ``perturb_step`` is the first one the push has moved)."""
        low = np.asarray(env.action_space.low, dtype=np.float64)
        high = np.asarray(env.action_space.high, dtype=np.float64)
        dt = float(env.unwrapped.dt)
        acts = self.actions(start.perturb_pos, start.perturb_quat, dt, np.maximum(-low, high))
        return env, {start.perturb_step - 1 + j: a for j, a in enumerate(acts)}


class WrenchPush:
    """Push the hand in simulation with an external force: the perturbation wrapper.

    Each ``perturbed`` episode runs inside :meth:`se3ds_gym.envs.HandPush.by_offset`: from
    the scenario's push step a force of ``force_n`` N along the scenario's position offset acts
    on the Panda hand until the hand has moved by the offset's length (or for at most
    ``max_duration_s``), the policy paused meanwhile; then the twist integration restarts from
    the pushed pose and the policy has to recover, as after a push on the real robot.

    Only the position part of the scenario's offset is applied: a torque on the hand also
    moves the grip site, by more than the offset and in other directions (BENCHMARKS.md), so
    the rotation part is left to :class:`CommandedPush` and to the offline scenario.

    Parameters
    ----------
    force_n : float
        Force magnitude, N; above the force the controller holds at its reference clamp
        (:class:`~se3ds_gym.envs.HandPush`), so that the hand keeps moving until the offset
        is reached.
    max_duration_s : float
        Longest push, s.
    """

    name = "wrench"

    def __init__(self, force_n: float = 120.0, max_duration_s: float = 1.0):
        _check_positive("force_n", force_n, "N")
        _check_positive("max_duration_s", max_duration_s, "s")
        self.force_n = float(force_n)
        self.duration_s = float(max_duration_s)

    def describe(self) -> dict:
        """The push's settings for ``results.json``."""
        return {"kind": self.name, "force_n": self.force_n, "max_duration_s": self.duration_s}

    def check_env(self, env) -> None:
        """Raise :class:`EvaluationError` unless ``env`` can be pushed by a wrench."""
        if not hasattr(env.unwrapped, "set_hand_wrench"):
            raise EvaluationError(
                f"the wrench push needs a se3ds_gym TwistPandaEnv, got "
                f"{type(env.unwrapped).__name__}; use CommandedPush (--push commanded)"
            )

    def apply(self, env, start: ScenarioStart) -> tuple[object, dict[int, np.ndarray]]:
        """``env`` wrapped in the :class:`~se3ds_gym.envs.HandPush` of this episode's start
        (the wrench acts from the step before ``start.perturb_step``), and no replaced
        actions."""
        from se3ds_gym.envs.perturbation import HandPush

        self.check_env(env)
        wrapped = HandPush.by_offset(
            env, start.perturb_pos, start_step=start.perturb_step - 1,
            force_n=self.force_n, max_duration_s=self.duration_s,
        )  # fmt: skip
        return wrapped, {}
