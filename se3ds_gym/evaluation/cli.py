"""``se3ds-eval``: compare policies on the same demos and scenarios, write a report.

Examples::

    # The main job: both shipped sim datasets, offline and in simulation.
    se3ds-eval --env se3ds_gym/BoxOpening-v0 --env se3ds_gym/Pouring-v0 --out results/main

    # RoboTasks9 (all tasks in the folder, or --tasks openbox,pouring), offline.
    se3ds-eval --robotasks9 clfd-snode/datasets/robottasks/pos_ori --out results/robotasks9

    # The same, two units at a time; then on a Ray cluster; continue after a crash; redraw.
    se3ds-eval --robotasks9 DIR --out results/robotasks9 --workers 2
    se3ds-eval --robotasks9 DIR --out results/robotasks9 --ray-address auto
    se3ds-eval --robotasks9 DIR --out results/robotasks9 --resume
    se3ds-eval --report-only results/robotasks9

Every name, folder, env id, numeric option, policy parameter and the output folder are checked
before the first fit; a bad one exits with status 2 and ``se3ds-eval: error: ...``. So does a
run into an ``--out`` that another run is using, that holds a run (without ``--resume`` or
``--overwrite``) or files se3ds-eval did not write where it writes.

Exit status: 0 done; 1 some units raised or their stored files failed verification (the
others are in the report); 2 bad input, a folder that is not free, a file that cannot be
written; 128 + the signal when interrupted (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP: the finished
units are stored, ``--resume`` continues).
"""

from __future__ import annotations

import argparse
import math
import shlex
import signal
import sys
import time
from contextlib import ExitStack
from pathlib import Path

# Only light modules here: a run takes its output folder's lock before it imports the
# comparison, the scoring (scipy) and the report (matplotlib), so that a second run into a
# folder in use is refused at once.
from se3ds_gym.evaluation._film import Filmstrip
from se3ds_gym.evaluation._interrupts import signals_as_interrupts, watch_interrupts
from se3ds_gym.evaluation._pushes import CommandedPush, WrenchPush
from se3ds_gym.evaluation.config import ComparisonConfig, OutputFolder, claim_output_folder
from se3ds_gym.evaluation.errors import BadValueError, EvaluationError
from se3ds_gym.evaluation.executors import make_executor
from se3ds_gym.evaluation.registry import (
    POLICY_REGISTRY,
    check_policies,
    parse_param_overrides,
    stale_metadata_note,
)
from se3ds_gym.evaluation.scenarios import (
    FITTED_SCENARIOS,
    HELDOUT_SCENARIO,
    NEW_GOAL_SCENARIO,
    SCENARIOS,
    ScenarioConfig,
)

__all__ = ["build_parser", "main"]


def _csv(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def _ints(s: str) -> list[int]:
    try:
        return [int(x) for x in _csv(s)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="se3ds-eval",
        description="Fit policies on the same demonstrations, reproduce them in the paper's "
        "scenarios (offline and in simulation) and write results.csv, results.json, report.md "
        "and PNG figures into --out.",
    )
    src = p.add_argument_group("data")
    src.add_argument("--robotasks9", metavar="DIR", help="a RoboTasks9 folder (<task>.npy files)")
    src.add_argument(
        "--tasks",
        type=_csv,
        default=None,
        metavar="A,B",
        help="RoboTasks9 tasks to use (default: every task in the folder)",
    )
    src.add_argument(
        "--sample-rate-hz",
        type=float,
        default=100.0,
        help="time base given to the untimed RoboTasks9 samples",
    )
    src.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="ID[=HDF5]",
        help="a registered env id, with its shipped demos or the given HDF5 file (repeatable)",
    )
    ev = p.add_argument_group("evaluation")
    ev.add_argument(
        "--policies",
        type=_csv,
        default=["se3-lpvds", "node"],
        metavar="A,B",
        help="registered names or module:Class strings (default: se3-lpvds,node)",
    )
    ev.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="POLICY.KEY=VALUE",
        help="constructor argument of a policy, e.g. node.n_iter=500 (repeatable)",
    )
    ev.add_argument(
        "--scenarios",
        type=_csv,
        default=list(FITTED_SCENARIOS),
        metavar="A,B",
        help=f"subset of {','.join(SCENARIOS)} (default: {','.join(FITTED_SCENARIOS)}; "
        f"{HELDOUT_SCENARIO} refits each policy once per demo, offline only; "
        f"{NEW_GOAL_SCENARIO} moves each policy to the goal the env draws, in simulation, on "
        "se3ds_gym/BookShelvingGoal-v0 and se3ds_gym/PlateMovingGoal-v0)",
    )
    ev.add_argument(
        "--seeds", type=_ints, default=[0], metavar="0,1", help="scenario seeds (default: 0)"
    )
    ev.add_argument(
        "--modes",
        type=_csv,
        default=None,
        metavar="offline,sim",
        help="default: offline,sim with --env, offline otherwise",
    )
    ev.add_argument(
        "--sim-demos",
        type=int,
        default=None,
        metavar="N",
        help="in simulation, reproduce only the first N demos of each task",
    )
    ev.add_argument(
        "--pos-offset",
        type=float,
        default=ScenarioConfig.pos_offset_fraction,
        help="offset as a fraction of the demos' spatial extent",
    )
    ev.add_argument(
        "--angle-offset",
        type=float,
        default=ScenarioConfig.angle_offset_deg,
        help="rotation offset in degrees",
    )
    ev.add_argument(
        "--perturb-at",
        type=float,
        default=ScenarioConfig.perturb_at_fraction,
        help="push at this fraction of the rollout",
    )
    ev.add_argument(
        "--push",
        choices=("wrench", "commanded"),
        default="wrench",
        help="how the perturbed scenario pushes the hand in simulation: an external "
        "force (the HandPush wrapper; position offset only) or a commanded twist "
        "(position and rotation offset)",
    )
    ev.add_argument(
        "--push-duration",
        type=float,
        default=None,
        metavar="S",
        help="longest wrench push (default 1 s) / commanded push duration (default 0.3 s), s",
    )
    ev.add_argument(
        "--cost-sizes",
        type=_ints,
        default=[],
        metavar="300,1000",
        help="also fit every policy on the first task's demos resampled to these "
        "total sample counts (cost against data size)",
    )
    run = p.add_argument_group("execution")
    run.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="run N units (task x policy x seed) at a time in worker processes on this machine "
        "(default 1: in this process); with --ray-address local, the local Ray instance's CPUs",
    )
    run.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="run the units on a Ray cluster: 'auto' (the cluster this machine is part of), "
        "'ray://HOST:10001', 'HOST:6379', or 'local' (start one on this machine)",
    )
    run.add_argument(
        "--threads",
        "--torch-threads",
        dest="threads",
        type=int,
        default=1,
        metavar="N",
        help="torch, numba and BLAS threads of each unit (default 1; results depend on it)",
    )
    run.add_argument(
        "--resume",
        action="store_true",
        help="continue the run stored in --out: run only the units not stored there yet (and "
        "those whose stored files fail verification)",
    )
    run.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run stored in --out (only files se3ds-eval wrote are deleted)",
    )
    out = p.add_argument_group("output")
    out.add_argument(
        "--out", metavar="DIR", help="output folder (created; must be empty for a new run)"
    )
    out.add_argument(
        "--report-only",
        metavar="DIR",
        help="rewrite the tables, figures and report of the run stored in DIR (no fitting)",
    )
    out.add_argument(
        "--filmstrip",
        type=int,
        default=5,
        metavar="N",
        help="N frames of one simulated episode per policy and env, rendered offscreen, in "
        "figures/filmstrip_<task>.png (default 5; 0: none)",
    )
    out.add_argument("--no-progress", action="store_true", help="no progress bar")
    out.add_argument("--list-policies", action="store_true", help="list policies and exit")
    out.add_argument("--list-envs", action="store_true", help="list registered envs and exit")
    return p


#: The option of each setting that the checks name otherwise (:class:`BadValueError`).
_OPTION_OF = {
    "seeds": "--seeds",
    "sim_demos": "--sim-demos",
    "threads": "--threads",
    "cost_sizes": "--cost-sizes",
    "max_duration_s": "--push-duration",
    "duration_s": "--push-duration",
    "Filmstrip.frames": "--filmstrip",
}


def _check_options(args) -> None:
    """What only the command line has (before the output folder is locked); the values of
    the comparison are checked once, where they are used: :class:`ComparisonConfig` and the
    objects it holds, :func:`make_executor` (``--workers``)."""
    if not args.robotasks9 and not args.env:
        raise EvaluationError("nothing to evaluate: give --robotasks9 DIR and/or --env ID")
    if args.tasks and not args.robotasks9:
        raise EvaluationError("--tasks selects RoboTasks9 tasks; give --robotasks9 DIR too")
    if not args.out:
        raise EvaluationError("--out DIR is required")
    if args.filmstrip < 0:
        raise EvaluationError(
            f"--filmstrip: expected an integer >= 0 (0: none), got {args.filmstrip}"
        )
    # Checked here too because the loader's message names its argument, not the option.
    if not (math.isfinite(args.sample_rate_hz) and args.sample_rate_hz > 0):
        raise EvaluationError(
            f"--sample-rate-hz: expected a finite number > 0, got {args.sample_rate_hz}"
        )


def _sources(args) -> list:
    from se3ds_gym.evaluation.compare import env_sources, robotasks9_sources

    sources = []
    if args.robotasks9:
        sources += robotasks9_sources(
            args.robotasks9, args.tasks, sample_rate_hz=args.sample_rate_hz
        )
    if args.env:
        ids, files = [], []
        for item in args.env:
            env_id, _, file = item.partition("=")
            ids.append(env_id)
            files.append(file or None)
        sources += env_sources(ids, files)
    return sources


def _comparison_config(args, output: OutputFolder) -> ComparisonConfig:
    """The comparison the arguments ask for (the data loaded, every value checked)."""
    try:
        specs = check_policies(args.policies, parse_param_overrides(args.param))
        if args.push == "wrench":
            duration = 1.0 if args.push_duration is None else args.push_duration
            push = WrenchPush(max_duration_s=duration)
        else:
            push = CommandedPush(0.3 if args.push_duration is None else args.push_duration)
        scenario_config = ScenarioConfig(args.pos_offset, args.angle_offset, args.perturb_at)
        filmstrip = Filmstrip(frames=args.filmstrip) if args.filmstrip else None
        return ComparisonConfig(
            _sources(args),  # the slow part last: the objects above check themselves at once
            specs,
            args.scenarios,
            seeds=args.seeds,
            modes=args.modes or (["offline", "sim"] if args.env else ["offline"]),
            scenario_config=scenario_config,
            sim_demos=args.sim_demos,
            push=push,
            cost_sizes=args.cost_sizes,
            threads=args.threads,
            filmstrip=filmstrip,
            output=output,
        )
    except BadValueError as exc:
        raise exc.renamed(_OPTION_OF.get(exc.name, exc.name)) from None


def _error(exc) -> int:
    print(f"se3ds-eval: error: {exc}", file=sys.stderr)
    return 2


def _report(comparison, out, *, command, t0) -> int:
    """Write the report (through the store, which records each file); the exit status."""
    from se3ds_gym.evaluation.report import cannot_move, format_summary_table, write_report
    from se3ds_gym.evaluation.unit_store import UnitStore

    store = UnitStore(out)
    try:
        paths = write_report(comparison, out, command=command, writer=store.output_writer())
        store.flush()
    except OSError as exc:
        where = f": {exc.filename}" if exc.filename else ""
        return _error(
            f"cannot write the report into {out} ({exc.strerror or exc}{where}); the units are "
            f"stored: run se3ds-eval --report-only {out} once it can be written"
        )
    print(format_summary_table(comparison.summary(), cannot_move=cannot_move(comparison)))
    print(f"\nwrote {len(paths)} files to {out} ({time.perf_counter() - t0:.1f} s)")
    if comparison.failures:
        print(
            f"se3ds-eval: {len(comparison.failures)} unit(s) did not finish or could not be used:",
            file=sys.stderr,
        )
        for f in comparison.failures:
            print(f"  {f['unit']}: {f['error']}", file=sys.stderr)
        print(f"se3ds-eval: run them again with --resume --out {out}", file=sys.stderr)
        return 1
    return 0


def _report_only(folder) -> int:
    t0 = time.perf_counter()
    folder = Path(folder)
    if not folder.is_dir():  # not created by the lock: there is nothing to report
        return _error(f"no stored evaluation in {folder} (no such folder)")
    with claim_output_folder(OutputFolder(folder, resume=True)):
        from se3ds_gym.evaluation.unit_store import load_comparison, stored_command

        comparison = load_comparison(folder)
        command = stored_command(folder)
        return _report(comparison, folder, command=command, t0=t0)


def _interrupted(signum: int, out: Path | None, report_only: bool) -> int:
    name = signal.Signals(signum).name
    if report_only or out is None:
        again = "run --report-only again" if report_only else "nothing was run"
        print(f"\nse3ds-eval: interrupted ({name}); {again}", file=sys.stderr)
    else:
        print(
            f"\nse3ds-eval: interrupted ({name}); the finished units are stored in "
            f"{out / 'units'}; continue with the same arguments and --resume",
            file=sys.stderr,
        )
    return 128 + signum


def main(argv=None) -> int:
    """Run the eval script; returns the exit status.

    0: done; 1: some units raised or could not be used (the others are in the report); 2: bad
    input, an output folder that is in use or not free, a file that cannot be written;
    128 + the signal when interrupted by Ctrl-C (130), SIGTERM (143) or SIGHUP (129) (the
    finished units are stored; ``--resume`` continues).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list_policies:
        try:
            for name, spec in POLICY_REGISTRY.items():
                print(f"{name:18s} {spec.target:28s} {spec.description}")
            note = stale_metadata_note()
            if note:
                print(f"se3ds-eval: note: {note}", file=sys.stderr)
        except EvaluationError as exc:
            return _error(exc)
        return 0
    if args.list_envs:
        from se3ds_gym.evaluation.compare import registered_env_ids

        print("\n".join(registered_env_ids()) or "(no se3ds-gym env registered)")
        return 0
    with signals_as_interrupts() as received:
        try:
            if args.report_only:
                return _report_only(args.report_only)
            return _run(args, argv)
        except EvaluationError as exc:
            return _error(exc)
        except KeyboardInterrupt:
            out = None if args.report_only or not args.out else Path(args.out)
            return _interrupted(received() or signal.SIGINT, out, bool(args.report_only))


def _run(args, argv) -> int:
    command = "se3ds-eval " + shlex.join(sys.argv[1:] if argv is None else list(argv))
    with ExitStack() as stack:
        # The folder is held from before it is checked until the report is written: a second
        # run into it stops at once, before loading anything.
        try:
            _check_options(args)
            output = OutputFolder(
                args.out, resume=args.resume, overwrite=args.overwrite, command=command
            )
            out = stack.enter_context(claim_output_folder(output))
            from se3ds_gym.evaluation.compare import assemble, execute_plan, plan_comparison
            from se3ds_gym.evaluation.unit_store import stored_command

            plan = plan_comparison(_comparison_config(args, output))
            executor = make_executor(args.workers, args.ray_address, threads_per_job=args.threads)
        except (EvaluationError, ValueError) as exc:
            return _error(exc)
        # Ctrl-C while the report is written stops it too, and one that the code it landed in
        # dropped (a weakref callback does) is still an interrupt.
        t0 = time.perf_counter()
        with watch_interrupts() as interrupted:
            try:
                execution = execute_plan(plan, executor=executor, progress=not args.no_progress)
                comparison = assemble(plan, execution)
            except EvaluationError as exc:
                return _error(exc)
            status = _report(comparison, out, command=stored_command(out), t0=t0)
            if interrupted():
                raise KeyboardInterrupt
        return status


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
