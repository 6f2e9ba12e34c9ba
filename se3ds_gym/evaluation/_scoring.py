"""How a reproduction is scored: the task's attractor, the tolerances, the metrics per episode.

The offline and the simulated reproductions (:func:`~se3ds_gym.evaluation.evaluate_offline`,
:func:`~se3ds_gym.evaluation.evaluate_sim`) are scored by the same function, against the demo
they started from.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation.results import EpisodeResult, Trajectory
from se3ds_gym.evaluation.scenarios import ScenarioStart
from se3ds_gym.metrics import (
    dtw_path,
    final_pos_error,
    final_quat_error,
    quat_error,
    quat_error_dtw,
    time_to_converge,
)
from se3ds_gym.preprocessing import demo_attractor

__all__ = ["Tolerances", "score_episode", "task_attractor"]


def task_attractor(demos: Sequence[Demonstration]) -> tuple[np.ndarray, np.ndarray]:
    """The task's goal pose: :func:`se3ds_gym.demo_attractor` of the demos.

    Returns
    -------
    pos_att : ndarray, shape (3,)
    quat_att : ndarray, shape (4,)
        wxyz, on the hemisphere of the first demo's end orientation.
    """
    return demo_attractor(demos)


@dataclass(frozen=True)
class Tolerances:
    """When a reproduction counts as converged to the attractor, or as diverged.

    Attributes
    ----------
    pos_fraction : float
        Convergence: position tolerance as a fraction of the demos' spatial extent.
    quat_rad : float
        Convergence: orientation tolerance in rad on the half-angle ``arccos(|q_att . q|)``
        (:func:`se3ds_gym.quat_half_angle_error`): a rotation of up to ``2 * quat_rad`` from
        the attractor counts as converged.
    diverge_factor : float
        Divergence: the trajectory went further from the attractor than this many spatial
        extents (or left the finite numbers).
    """

    pos_fraction: float = 0.02
    quat_rad: float = 0.05
    diverge_factor: float = 10.0

    def __post_init__(self) -> None:
        for name in ("pos_fraction", "quat_rad", "diverge_factor"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"Tolerances.{name} must be a finite number > 0, got {v}")


def score_episode(
    traj: Trajectory,
    demo: Demonstration,
    attractor: tuple[np.ndarray, np.ndarray],
    *,
    extent: float,
    tolerances: Tolerances,
) -> dict:
    """The metrics of one reproduction compared with its demo.

    Parameters
    ----------
    traj : Trajectory
    demo : Demonstration
        The reference (same unit and frame).
    attractor : (ndarray (3,), ndarray (4,))
        The task's goal pose (:func:`task_attractor`).
    extent : float
        The task's :func:`spatial_extent`, scale of the tolerances.
    tolerances : Tolerances

    Returns
    -------
    dict
        The :data:`EPISODE_METRICS` and ``diverged``. A trajectory with non-finite samples
        has diverged, and its DTW and final position error are ``inf``, its angle errors and
        convergence time NaN; one that goes further than ``tolerances.diverge_factor * extent``
        from the attractor has diverged too, and keeps its (finite) metrics. The time-aligned
        quaternion error uses the first ``min(N, M)`` samples of both when the lengths differ
        (an episode that ended early in simulation).
    """
    finite = bool(np.all(np.isfinite(traj.pos)) and np.all(np.isfinite(traj.quat)))
    if not finite:
        return {
            "dtw": math.inf,
            "quat_error": math.nan,
            "quat_error_dtw": math.nan,
            "final_pos_error": math.inf,
            "final_quat_error": math.nan,
            "time_to_converge": math.nan,
            "diverged": True,
        }
    n = min(len(traj.t), demo.n_samples)
    far = float(np.max(np.linalg.norm(traj.pos - attractor[0], axis=1)))
    dtw, path = dtw_path(demo.pos, traj.pos)
    return {
        "dtw": dtw,
        "quat_error": quat_error(demo.quat[:n], traj.quat[:n]),
        "quat_error_dtw": quat_error_dtw(demo.pos, demo.quat, traj.pos, traj.quat, path=path),
        "final_pos_error": final_pos_error(traj.pos, attractor[0]),
        "final_quat_error": final_quat_error(traj.quat, attractor[1]),
        "time_to_converge": time_to_converge(
            traj.t,
            traj.pos,
            traj.quat,
            *attractor,
            pos_tol=tolerances.pos_fraction * extent,
            quat_tol=tolerances.quat_rad,
        ),
        "diverged": far > tolerances.diverge_factor * extent,
    }


def mixing_weights(policy, traj: Trajectory):
    """The policy's ``gamma(pos, quat)`` along ``traj``, shape (N, K), or None when the policy
    has no mixing weights or the trajectory is not finite."""
    fn = getattr(policy, "gamma", None)
    if fn is None or not (np.all(np.isfinite(traj.pos)) and np.all(np.isfinite(traj.quat))):
        return None
    return np.asarray(fn(traj.pos, traj.quat), dtype=np.float64)


def demo_dt(d: Demonstration) -> float:
    """The demo's mean time step in s."""
    return d.duration / (d.n_samples - 1)


def episode_result(policy_name, task, mode, start: ScenarioStart, demo, traj, scores, **extra):
    """The :class:`EpisodeResult` of one scored reproduction of ``demo`` from ``start``."""
    return EpisodeResult(
        policy=policy_name,
        task=task,
        mode=mode,
        scenario=start.scenario,
        seed=start.seed,
        demo=start.demo,
        pos_unit=demo.pos_unit,
        n_ref_samples=int(demo.n_samples),
        perturb_step=start.perturb_step,
        trajectory=traj,
        **scores,
        **extra,
    )
