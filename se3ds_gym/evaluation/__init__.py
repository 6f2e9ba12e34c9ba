"""The evaluation harness: the paper's scenarios, metrics per episode, tables and figures.

One harness scores every policy the same way (:func:`evaluate_offline`, :func:`evaluate_sim`,
and :func:`evaluate_heldout` for the leave-one-demo-out scenario, which refits per demo);
:func:`run_comparison` fits a set of policies on the same demos and evaluates them all, as
independent units (:mod:`~se3ds_gym.evaluation.units`) that an executor runs in this process,
in a local process pool or on a Ray cluster (:mod:`~se3ds_gym.evaluation.executors`), each
stored in the output folder as it finishes (:class:`UnitStore`: a locked folder, every unit
verified before it is used again);
:func:`write_report` writes the tables and figures. The command line is ``se3ds-eval``
(:mod:`se3ds_gym.evaluation.cli`). In simulation the ``perturbed`` scenario pushes the hand
with a :class:`SimPush` (:class:`WrenchPush`, :class:`CommandedPush`, or your own).

Everything public is importable from here; the scoring, the offline and simulated
reproductions and the pushes live in private modules (``_scoring``, ``_offline``, ``_sim``,
``_heldout``, ``_pushes``).
"""

from se3ds_gym.evaluation._files import StoredFileError
from se3ds_gym.evaluation._heldout import evaluate_heldout
from se3ds_gym.evaluation._lock import FolderInUseError
from se3ds_gym.evaluation._offline import evaluate_offline, fit_policy
from se3ds_gym.evaluation._pushes import CommandedPush, SimPush, WrenchPush
from se3ds_gym.evaluation._scoring import Tolerances, score_episode, task_attractor
from se3ds_gym.evaluation._sim import evaluate_sim, run_sim_episode
from se3ds_gym.evaluation.compare import (
    TaskSource,
    check_env_ids,
    check_modes,
    check_output_dir,
    env_sources,
    registered_env_ids,
    robotasks9_sources,
    run_comparison,
)
from se3ds_gym.evaluation.errors import EvaluationError, UnknownNameError
from se3ds_gym.evaluation.executors import (
    PoolExecutor,
    RayExecutor,
    SerialExecutor,
    WorkerDiedError,
    make_executor,
)
from se3ds_gym.evaluation.references import DataReference, data_references
from se3ds_gym.evaluation.registry import (
    POLICY_REGISTRY,
    PolicySpec,
    check_policies,
    parse_param_overrides,
    register_policy,
    resolve_policy,
)
from se3ds_gym.evaluation.report import format_summary_table, write_report
from se3ds_gym.evaluation.results import (
    EPISODE_METRICS,
    MODES,
    Comparison,
    EpisodeResult,
    FitResult,
    SummaryRow,
    TaskScore,
    Trajectory,
    summarize,
    task_scores,
)
from se3ds_gym.evaluation.scenarios import (
    FITTED_SCENARIOS,
    HELDOUT_SCENARIO,
    SCENARIOS,
    ScenarioConfig,
    ScenarioStart,
    check_scenarios,
    scenario_start,
    spatial_extent,
)
from se3ds_gym.evaluation.unit_store import UnitStore, load_comparison
from se3ds_gym.evaluation.units import UnitFailure, UnitKey, UnitResult, plan_units, run_unit

__all__ = [
    "EPISODE_METRICS",
    "FITTED_SCENARIOS",
    "HELDOUT_SCENARIO",
    "MODES",
    "POLICY_REGISTRY",
    "SCENARIOS",
    "CommandedPush",
    "Comparison",
    "DataReference",
    "EpisodeResult",
    "EvaluationError",
    "FitResult",
    "FolderInUseError",
    "PolicySpec",
    "PoolExecutor",
    "RayExecutor",
    "ScenarioConfig",
    "ScenarioStart",
    "SerialExecutor",
    "SimPush",
    "StoredFileError",
    "SummaryRow",
    "TaskScore",
    "TaskSource",
    "Tolerances",
    "Trajectory",
    "UnitFailure",
    "UnitKey",
    "UnitResult",
    "UnitStore",
    "UnknownNameError",
    "WorkerDiedError",
    "WrenchPush",
    "check_env_ids",
    "check_modes",
    "check_output_dir",
    "check_policies",
    "check_scenarios",
    "data_references",
    "env_sources",
    "evaluate_heldout",
    "evaluate_offline",
    "evaluate_sim",
    "fit_policy",
    "format_summary_table",
    "load_comparison",
    "make_executor",
    "parse_param_overrides",
    "plan_units",
    "register_policy",
    "registered_env_ids",
    "resolve_policy",
    "robotasks9_sources",
    "run_comparison",
    "run_sim_episode",
    "run_unit",
    "scenario_start",
    "score_episode",
    "spatial_extent",
    "summarize",
    "task_attractor",
    "task_scores",
    "write_report",
]
