"""The paper's three evaluation scenarios, as seeded start poses and pushes per demonstration.

- ``initial``: start at each demo's first pose.
- ``unmodeled``: start away from the demonstrated starts: the demo's first pose displaced by a
  position offset of ``pos_offset_fraction`` times the demos' spatial extent (random direction)
  and a rotation of ``angle_offset_deg`` about a random axis (world frame).
- ``perturbed``: start at the demo's first pose; at ``perturb_at_fraction`` of the rollout the
  state is displaced by an offset of the same kind.
- ``heldout-demo`` (offline only): leave one demo out, fit the policy on the others, and
  reproduce the left-out demo from its first pose (:func:`se3ds_gym.evaluation.evaluate_heldout`).
  Reproducing the demos a policy was trained on rewards memorising; this one does not.
- ``new-goal`` (simulation only, goal-conditioned envs with place goals): start at each demo's
  first pose, with the episode's desired goal drawn by the env (seeded like every episode,
  :func:`se3ds_gym.evaluation.evaluate_sim`); the policy is moved to the hand pose the goal
  asks for (``with_attractor`` at ``env.unwrapped.goal_eef_pose(goal)``). Every policy also
  runs the same episodes not moved (``new-goal-unmoved``), the reference; a policy without
  ``with_attractor`` cannot take a goal and has only those.

Offsets are drawn from ``numpy.random.default_rng([seed, crc32(task), scenario, demo])``: they
depend only on the seed, the task name, the scenario and the demo's index, so every policy (and
the offline and simulated runs) sees the same start poses and pushes, and evaluating a subset
of the demos does not change the others' offsets.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.evaluation.errors import UnknownNameError
from se3ds_gym.quaternion import quat_from_rotvec, quat_multiply

__all__ = [
    "FITTED_SCENARIOS",
    "HELDOUT_SCENARIO",
    "NEW_GOAL_SCENARIO",
    "RESULT_SCENARIOS",
    "SCENARIOS",
    "UNMOVED_SCENARIO",
    "ScenarioConfig",
    "ScenarioStart",
    "check_fitted_scenarios",
    "check_scenarios",
    "scenario_start",
    "sim_scenarios",
    "spatial_extent",
]

#: The scenarios that evaluate one fitted policy (the paper's three, in the paper's order).
FITTED_SCENARIOS = ("initial", "unmodeled", "perturbed")
#: The leave-one-demo-out scenario: one fit per demo, offline only.
HELDOUT_SCENARIO = "heldout-demo"
#: The scenario that moves the policy to each episode's goal (simulation, place goals only).
NEW_GOAL_SCENARIO = "new-goal"
#: Its reference: the same episodes with the policy not moved (run with ``new-goal``, not
#: chosen on its own).
UNMOVED_SCENARIO = "new-goal-unmoved"
#: Every scenario name that can be chosen (an offset's seed depends on the scenario's index
#: here).
SCENARIOS = (*FITTED_SCENARIOS, HELDOUT_SCENARIO, NEW_GOAL_SCENARIO)
#: Every scenario an episode can have, in table order.
RESULT_SCENARIOS = (*SCENARIOS, UNMOVED_SCENARIO)


def check_scenarios(names: Sequence[str]) -> tuple[str, ...]:
    """Validate scenario names (in the given order, duplicates removed)."""
    names = tuple(dict.fromkeys(names))
    if not names:
        raise UnknownNameError(f"no scenario given; valid scenarios: {', '.join(SCENARIOS)}")
    bad = [n for n in names if n not in SCENARIOS]
    if bad:
        raise UnknownNameError(
            f"unknown scenario(s) {', '.join(map(repr, bad))}; valid scenarios: "
            f"{', '.join(SCENARIOS)}"
        )
    return names


def check_fitted_scenarios(
    names: Sequence[str], where: str, *, new_goal: bool = False
) -> tuple[str, ...]:
    """Validate names for an evaluation of one fitted policy (``heldout-demo`` refits, so it is
    refused with a pointer to :func:`se3ds_gym.evaluation.evaluate_heldout`; ``new-goal`` is
    refused unless ``new_goal``: it needs a simulated env)."""
    names = check_scenarios(names)
    valid = (*FITTED_SCENARIOS, NEW_GOAL_SCENARIO) if new_goal else FITTED_SCENARIOS
    if HELDOUT_SCENARIO in names:
        raise UnknownNameError(
            f"{where} evaluates one fitted policy; the {HELDOUT_SCENARIO!r} scenario refits it "
            f"per demo (use evaluate_heldout); valid scenarios here: {', '.join(valid)}"
        )
    if NEW_GOAL_SCENARIO in names and not new_goal:
        raise UnknownNameError(
            f"{where}: the {NEW_GOAL_SCENARIO!r} scenario takes its goals from a simulated env "
            f"(evaluate_sim); valid scenarios here: {', '.join(valid)}"
        )
    return names


def sim_scenarios(scenarios: Sequence[str], *, place_goal: bool, moves: bool) -> tuple[str, ...]:
    """The scenarios of a policy's simulated episodes on one task, in their order.

    ``heldout-demo`` is left out (offline only). ``new-goal`` becomes ``new-goal`` (when the
    policy can be moved to a goal, ``moves``) followed by its reference ``new-goal-unmoved``,
    on a task whose env has place goals (``place_goal``); on other tasks it is left out.
    """
    out: list[str] = []
    for sc in scenarios:
        if sc == HELDOUT_SCENARIO:
            continue
        if sc == NEW_GOAL_SCENARIO:
            if place_goal:
                out += [NEW_GOAL_SCENARIO, UNMOVED_SCENARIO] if moves else [UNMOVED_SCENARIO]
            continue
        out.append(sc)
    return tuple(out)


@dataclass(frozen=True)
class ScenarioConfig:
    """Sizes of the scenario offsets.

    Attributes
    ----------
    pos_offset_fraction : float
        Position offset as a fraction of :func:`spatial_extent` of the task's demos (>= 0).
    angle_offset_deg : float
        Rotation offset in degrees (the full rotation angle, in [0, 180]).
    perturb_at_fraction : float
        Where the ``perturbed`` push happens, as a fraction of the rollout, in (0, 1): at sample
        ``round(perturb_at_fraction * (n - 1))`` of an ``n``-sample rollout.
    """

    pos_offset_fraction: float = 0.2
    angle_offset_deg: float = 20.0
    perturb_at_fraction: float = 0.3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.pos_offset_fraction) and self.pos_offset_fraction >= 0):
            raise ValueError(
                f"pos_offset_fraction must be a finite number >= 0, got {self.pos_offset_fraction}"
            )
        if not 0.0 <= self.angle_offset_deg <= 180.0:
            raise ValueError(f"angle_offset_deg must be in [0, 180], got {self.angle_offset_deg}")
        if not 0.0 < self.perturb_at_fraction < 1.0:
            raise ValueError(
                f"perturb_at_fraction must be in (0, 1), got {self.perturb_at_fraction}"
            )

    def perturb_step(self, n_samples: int) -> int:
        """Sample index of the push in an ``n_samples`` rollout (at least 1)."""
        return max(1, round(self.perturb_at_fraction * (n_samples - 1)))


def spatial_extent(demos: Sequence[Demonstration]) -> float:
    """Diagonal of the axis-aligned bounding box of all demos' positions (position unit)."""
    pos = np.concatenate([d.pos for d in demos])
    return float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))


@dataclass(frozen=True)
class ScenarioStart:
    """The set-up of one scenario for one demo.

    Attributes
    ----------
    scenario : str
    seed : int
    demo : int
        Index of the demo in the task's list.
    pos0 : ndarray, shape (3,)
        Start position (demo unit, demo frame).
    quat0 : ndarray, shape (4,)
        Start orientation wxyz.
    perturb_step : int or None
        Sample index of the push (``perturbed`` only).
    perturb_pos : ndarray, shape (3,), or None
        Position offset of the push.
    perturb_quat : ndarray, shape (4,), or None
        World-frame rotation of the push (``q <- perturb_quat * q``), wxyz.
    """

    scenario: str
    seed: int
    demo: int
    pos0: np.ndarray
    quat0: np.ndarray
    perturb_step: int | None = None
    perturb_pos: np.ndarray | None = None
    perturb_quat: np.ndarray | None = None


def _offset(rng: np.random.Generator, length: float, angle_rad: float):
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return length * d, quat_from_rotvec(angle_rad * axis)


def scenario_start(
    demos: Sequence[Demonstration],
    demo: int,
    scenario: str,
    *,
    seed: int,
    task: str,
    config: ScenarioConfig | None = None,
    n_samples: int | None = None,
    extent: float | None = None,
    attempt: int = 0,
) -> ScenarioStart:
    """The start pose and push of ``scenario`` for ``demos[demo]``.

    Parameters
    ----------
    demos : sequence of Demonstration
        All demos of the task (their spatial extent sizes the position offsets).
    demo : int
        Index of the demo whose first pose is the reference.
    scenario : {"initial", "unmodeled", "perturbed", "heldout-demo", "new-goal", \
"new-goal-unmoved"}
        ``heldout-demo``, ``new-goal`` and ``new-goal-unmoved`` start at the demo's first pose,
        like ``initial``.
    seed : int
        Non-negative seed.
    task : str
        Task name (enters the seed).
    config : ScenarioConfig, optional
        Offset sizes (default ``ScenarioConfig()``).
    n_samples : int, optional
        Rollout length, to place the push (default: the demo's number of samples).
    extent : float, optional
        Precomputed :func:`spatial_extent` of ``demos``.
    attempt : int
        0 for the scenario's offset; ``k > 0`` draws another offset of the same size (used in
        simulation when the first start pose cannot be reached).
    """
    if scenario != UNMOVED_SCENARIO:
        check_scenarios([scenario])
    config = ScenarioConfig() if config is None else config
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    d = demos[demo]
    n = d.n_samples if n_samples is None else int(n_samples)
    if scenario in ("initial", HELDOUT_SCENARIO, NEW_GOAL_SCENARIO, UNMOVED_SCENARIO):
        return ScenarioStart(scenario, int(seed), demo, d.pos[0].copy(), d.quat[0].copy())
    key = [int(seed), zlib.crc32(task.encode()), SCENARIOS.index(scenario), int(demo)]
    rng = np.random.default_rng(key if attempt == 0 else [*key, int(attempt)])
    length = config.pos_offset_fraction * (spatial_extent(demos) if extent is None else extent)
    dpos, dquat = _offset(rng, length, np.deg2rad(config.angle_offset_deg))
    if scenario == "unmodeled":
        return ScenarioStart(
            scenario, int(seed), demo, d.pos[0] + dpos, quat_multiply(dquat, d.quat[0])
        )
    return ScenarioStart(
        scenario,
        int(seed),
        demo,
        d.pos[0].copy(),
        d.quat[0].copy(),
        perturb_step=config.perturb_step(n),
        perturb_pos=dpos,
        perturb_quat=dquat,
    )
