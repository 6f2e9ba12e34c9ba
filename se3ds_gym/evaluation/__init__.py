"""The evaluation harness: the paper's scenarios, metrics per episode, tables and figures.

One harness scores every policy the same way (:func:`evaluate_offline`, :func:`evaluate_sim`,
and :func:`evaluate_heldout` for the leave-one-demo-out scenario, which refits per demo);
:func:`run_comparison` fits a set of policies on the same demos and evaluates them all (a
:class:`ComparisonConfig` checks what to run, once; :func:`plan_comparison`,
:func:`execute_plan` and :func:`assemble` are its steps, :func:`run_config` chains them), as
independent units (:mod:`~se3ds_gym.evaluation.units`) that an executor runs in this process,
in a local process pool or on a Ray cluster (:mod:`~se3ds_gym.evaluation.executors`), each
stored in the output folder as it finishes (:class:`UnitStore`: a locked folder, every unit
verified before it is used again);
:func:`write_report` writes the tables and figures. The command line is ``se3ds-eval``
(:mod:`se3ds_gym.evaluation.cli`). In simulation the ``perturbed`` scenario pushes the hand
with a :class:`SimPush` (:class:`WrenchPush`, :class:`CommandedPush`, or your own); the
``new-goal`` scenario moves each policy to the goals a goal env draws; a :class:`Filmstrip`
renders a few frames of one simulated episode per policy and task.

Everything public is importable from here; the scoring, the offline and simulated
reproductions and the pushes live in private modules (``_scoring``, ``_offline``, ``_sim``,
``_heldout``, ``_pushes``). A name's module is imported when the name is first used (PEP 562),
so that importing the package, or starting ``se3ds-eval``, does not load scipy, matplotlib
or numba: the command line takes its output folder's lock before it loads them. A new public
name is one entry in ``_EXPORTS``.
"""

from importlib import import_module

#: Each public name, by the module that defines it.
_EXPORTS = {
    "_files": ("StoredFileError",),
    "_film": ("Filmstrip",),
    "_heldout": ("evaluate_heldout",),
    "_lock": ("FolderInUseError",),
    "_offline": (
        "evaluate_offline",
        "fit_policy",
    ),
    "_pushes": (
        "CommandedPush",
        "SimPush",
        "WrenchPush",
    ),
    "_scoring": (
        "Tolerances",
        "score_episode",
        "task_attractor",
    ),
    "_sim": (
        "evaluate_sim",
        "run_sim_episode",
    ),
    "compare": (
        "ComparisonPlan",
        "Execution",
        "TaskSource",
        "assemble",
        "check_env_ids",
        "check_output_dir",
        "env_sources",
        "execute_plan",
        "places_hand",
        "plan_comparison",
        "registered_env_ids",
        "renders",
        "robotasks9_sources",
        "run_comparison",
        "run_config",
    ),
    "config": (
        "ComparisonConfig",
        "OutputFolder",
        "check_claimed",
        "check_modes",
        "claim_output_folder",
    ),
    "errors": (
        "BadValueError",
        "EvaluationError",
        "UnknownNameError",
    ),
    "executors": (
        "PoolExecutor",
        "RayExecutor",
        "SerialExecutor",
        "WorkerDiedError",
        "make_executor",
    ),
    "references": (
        "DataReference",
        "data_references",
    ),
    "registry": (
        "ENTRY_POINT_GROUP",
        "POLICY_REGISTRY",
        "PolicySpec",
        "check_policies",
        "parse_param_overrides",
        "resolve_policy",
        "stale_metadata_note",
    ),
    "report": (
        "format_summary_table",
        "write_report",
    ),
    "results": (
        "EPISODE_METRICS",
        "MODES",
        "Comparison",
        "EpisodeResult",
        "FitResult",
        "SummaryRow",
        "TaskScore",
        "Trajectory",
        "summarize",
        "task_scores",
    ),
    "scenarios": (
        "FITTED_SCENARIOS",
        "HELDOUT_SCENARIO",
        "NEW_GOAL_SCENARIO",
        "RESULT_SCENARIOS",
        "SCENARIOS",
        "UNMOVED_SCENARIO",
        "ScenarioConfig",
        "ScenarioStart",
        "check_scenarios",
        "scenario_start",
        "sim_scenarios",
        "spatial_extent",
    ),
    "unit_store": (
        "UnitStore",
        "load_comparison",
    ),
    "units": (
        "UnitFailure",
        "UnitKey",
        "UnitResult",
        "plan_units",
        "run_unit",
    ),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # the next lookup does not come here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
