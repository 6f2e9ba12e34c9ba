"""Write a comparison to an output folder: ``results.csv``, ``results.json``, ``report.md``,
``trajectories.npz`` and the PNG figures in ``figures/``."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from se3ds_gym.evaluation._files import write_file, writing_with
from se3ds_gym.evaluation._intervals import N_RESAMPLES
from se3ds_gym.evaluation._verdict import best_policy_sentence
from se3ds_gym.evaluation.figures import CANNOT_MOVE, GoalNote, summary_lines, write_figures
from se3ds_gym.evaluation.references import DataReference, data_references
from se3ds_gym.evaluation.results import Comparison, SummaryRow, TaskScore
from se3ds_gym.evaluation.scenarios import NEW_GOAL_SCENARIO, UNMOVED_SCENARIO

__all__ = ["format_summary_table", "write_report"]

#: The paper's figures (approx., from the authors' plotting script), RoboTasks9, cm.
PAPER_REFERENCE = (
    ("initial", 700, 900, 0.03, 0.045),
    ("unmodeled", 900, 1150, 0.05, 0.07),
    ("perturbed", 950, 1400, 0.085, 0.13),
)


def _f(x, spec=".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isnan(x):
        return "n/a"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return format(x, spec)


def _md_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(" --- " for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _ci(ci, spec: str, pct: bool = False) -> str:
    if ci is None:
        return "-"
    lo, hi = ci
    return f"{lo:.0%} - {hi:.0%}" if pct else f"{_f(lo, spec)} - {_f(hi, spec)}"


def cannot_move(comparison: Comparison) -> list[str]:
    """The policies of a run with the ``new-goal`` scenario that cannot take a goal."""
    ng = comparison.config.get("new_goal")
    if not ng:
        return []
    return [p["name"] for p in comparison.config["policies"] if p["name"] not in ng["policies"]]


def format_summary_table(rows: Sequence[SummaryRow], *, cannot_move: Sequence[str] = ()) -> str:
    """The paper's table in Markdown (one block per position unit and mode), with the 95 %
    intervals of the means when a row has several seeds, and a line saying so for each policy
    of ``cannot_move`` (no ``new-goal`` score)."""
    blocks = []
    keys = list(dict.fromkeys((r.pos_unit, r.mode) for r in rows))
    lines = summary_lines(rows, cannot_move)
    intervals = any(r.n_seeds > 1 for r in rows)
    for unit, mode in keys:
        rs = [r for r in lines if r.pos_unit == unit and r.mode == mode]
        sim = mode == "sim"
        head = [
            "scenario",
            "policy",
            "tasks",
            *(["success", "success 95% CI"] if sim and intervals else ["success"] if sim else []),
            f"DTW mean ({unit})",
            *(["DTW mean 95% CI"] if intervals else []),
            "DTW median",
            "DTW Q1 / Q3",
            f"DTW per sample ({unit})",
            "samples",
            "quat err mean (rad)",
            *(["quat err mean 95% CI"] if intervals else []),
            "quat err median",
            "quat err Q1 / Q3",
            "quat err on DTW path",
            "converged",
            "diverged",
        ]
        head += ["fit time (s)", "params"]
        body = []
        for r in rs:
            if isinstance(r, GoalNote):
                body.append([r.scenario, r.policy, "-", CANNOT_MOVE, *["-"] * (len(head) - 4)])
                continue
            success = []
            if sim:
                success = ["-" if r.success_rate is None else f"{r.success_rate:.0%}"]
                success += [_ci(r.success_rate_ci, "", pct=True)] if intervals else []
            row = [
                r.scenario,
                r.policy,
                str(r.n_tasks),
                *success,
                _f(r.dtw_mean),
                *([_ci(r.dtw_mean_ci, ".4g")] if intervals else []),
                _f(r.dtw_median),
                f"{_f(r.dtw_q1)} / {_f(r.dtw_q3)}",
                _f(r.dtw_per_sample_mean, ".3g"),
                _f(r.n_ref_samples, ".0f"),
                _f(r.quat_error_mean, ".3f"),
                *([_ci(r.quat_error_mean_ci, ".3f")] if intervals else []),
                _f(r.quat_error_median, ".3f"),
                f"{_f(r.quat_error_q1, '.3f')} / {_f(r.quat_error_q3, '.3f')}",
                _f(r.quat_error_dtw_median, ".3f"),
                f"{r.converged_fraction:.0%}",
                f"{r.n_diverged}/{r.n_episodes}",
            ]
            row += [_f(r.fit_time_s, ".3g"), _f(r.n_params, ".0f")]
            body.append(row)
        blocks.append(f"**{mode}** (positions in {unit})\n\n" + _md_table(head, body))
    return "\n\n".join(blocks)


def _task_table(scores: Sequence[TaskScore], units: dict) -> str:
    sim = any(s.mode == "sim" for s in scores)
    head = [
        "task",
        "mode",
        "scenario",
        "policy",
        "DTW",
        "samples",
        "DTW / sample",
        "quat err",
        "quat err DTW path",
        "final pos err",
        "final quat err",
        "t converge (s)",
        "converged",
        "diverged",
    ]
    if sim:
        head.append("success")
    body = []
    for s in scores:
        row = [
            s.task,
            s.mode,
            s.scenario,
            s.policy,
            f"{_f(s.dtw)} {units[s.task]}",
            _f(s.n_ref_samples, ".0f"),
            f"{_f(s.dtw_per_sample, '.3g')} {units[s.task]}",
            _f(s.quat_error, ".3f"),
            _f(s.quat_error_dtw, ".3f"),
            f"{_f(s.final_pos_error, '.3g')} {units[s.task]}",
            _f(s.final_quat_error, ".3f"),
            _f(s.time_to_converge, ".3g"),
            f"{s.converged_fraction:.0%}",
            f"{s.n_diverged}/{s.n_episodes}",
        ]
        if sim:
            row.append("-" if s.success_rate is None else f"{s.success_rate:.0%}")
        body.append(row)
    return _md_table(head, body)


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return None if not math.isfinite(x) else x
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _interval_sentence(rows: Sequence[SummaryRow]) -> str:
    seeds = max((r.n_seeds for r in rows), default=1)
    if seeds < 2:
        return (
            "One seed: the table has no intervals (give several `--seeds` for 95 % bootstrap "
            "intervals of its means)."
        )
    return (
        f"The 95 % intervals of the means (success, DTW, quaternion error) come from {seeds} "
        f"seeds: {N_RESAMPLES} stratified bootstrap resamples (per task, its seeds drawn with "
        "replacement, its score recomputed on their episodes; then the mean over tasks; "
        "percentile interval, as rliable reports). With few tasks the quartiles are over few "
        "points: the per-task table below has every task's score."
    )


def _goal_cells(s: TaskScore, unit: str) -> list[str]:
    return [
        f"{s.success_rate:.0%} ({s.n_episodes})" if s.success_rate is not None else "-",
        f"{_f(s.final_pos_error, '.3g')} {unit}",
        _f(s.final_quat_error, ".3f"),
    ]


def _new_goal_section(comparison, scores, units, unmovable) -> list[str]:
    """The new-goal scenario: per task, each policy moved and not moved."""
    ng = comparison.config.get("new_goal")
    if not ng:
        return []
    sim = {(s.task, s.policy, s.scenario): s for s in scores if s.mode == "sim"}
    tasks = [t for t in ng["tasks"] if any(k[0] == t for k in sim)]
    policies = [p["name"] for p in comparison.config["policies"]]
    body = []
    for t in tasks:
        for p in policies:
            moved, fixed = sim.get((t, p, NEW_GOAL_SCENARIO)), sim.get((t, p, UNMOVED_SCENARIO))
            if fixed is None:
                continue
            left = _goal_cells(moved, units[t]) if moved is not None else [CANNOT_MOVE, "-", "-"]
            body.append([t, p, *left, *_goal_cells(fixed, units[t])])
    return [
        "## Moving the goal (new-goal)",
        "",
        "Each episode starts at a demo's first pose with a desired goal the env draws at its "
        "reset (seeded by seed, task and demo like every episode; the class docstring of the "
        "env gives the distribution). The policy is moved to the hand pose that goal asks for "
        "(`with_attractor` at `env.unwrapped.goal_eef_pose(goal)`, from the task's geometry) "
        "and run; the same episodes are also run with the policy as fitted ('not moved'). "
        "Success is the env's for the drawn goal; the final errors are the hand's last pose to "
        "that goal pose (mean position error, median orientation error, rad). A policy without "
        f"`with_attractor` {CANNOT_MOVE}: it has only the 'not moved' episodes, and is not "
        "scored as a failure.",
        "",
        _md_table(
            [
                "task",
                "policy",
                "moved: success (episodes)",
                "moved: final pos err",
                "moved: final quat err",
                "not moved: success (episodes)",
                "not moved: final pos err",
                "not moved: final quat err",
            ],
            body,
        )
        if body
        else "(no new-goal episodes)",
        "",
    ]


def _csv_bytes(rows: list[dict]) -> bytes:
    f = io.StringIO(newline="")
    if rows:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return f.getvalue().encode()


def _seconds(x) -> str:
    return "unknown (killed)" if x is None else f"{x:.1f} s"


def _time_lines(comparison: Comparison, elapsed_s: float | None) -> list[str]:
    """The report's lines on time: the units' compute time and every run's wall time."""
    lines = []
    if comparison.unit_time_s is not None:
        n = len([f for f in comparison.fits])
        lines.append(
            f"Units' compute time: {comparison.unit_time_s:.1f} s (the sum of the {n} units' "
            f"wall-clock times, whichever run ran them; {comparison.unit_cpu_s:.1f} CPU s)."
        )
    if comparison.runs:
        parts, k = [], 0
        for r in comparison.runs:
            name = "first run" if not r["resume"] else f"resume {(k := k + 1)}"
            note = ", interrupted" if r.get("interrupted") else ""
            parts.append(f"{name} {_seconds(r['wall_s'])} ({r['units_run']} units run{note})")
        lines.append("Wall-clock time of each run: " + "; ".join(parts) + ".")
    elif elapsed_s is not None:
        lines.append(f"Wall-clock time: {elapsed_s:.1f} s")
    return lines


def write_report(
    comparison: Comparison,
    out_dir,
    *,
    command: str | None = None,
    elapsed_s: float | None = None,
    references: bool = True,
    writer: Callable[[Path, bytes], None] | None = None,
) -> dict[str, Path]:
    """Write every output file of a comparison into ``out_dir`` (created if needed).

    Files: ``results.csv`` (one row per episode), ``results.json`` (configuration, fits, task
    scores, the summary table, data references, the units that did not finish, the run
    times and every episode; non-finite numbers as ``null``), ``report.md``,
    ``trajectories.npz`` (every reproduction, keyed
    ``<policy>/<task>/<mode>/<scenario>/seed<s>/demo<i>/{t,pos,quat}``) and
    ``figures/*.png``. Each file is written whole to a temporary name in its folder and
    renamed into place, so a full disk or a read-only folder leaves no truncated file.

    Parameters
    ----------
    elapsed_s : float, optional
        The wall-clock time of the run (s), reported when ``comparison.runs`` is empty (a
        comparison that was not stored); ``comparison.runs`` has every run's.
    writer : callable, optional
        ``writer(path, data)`` writes each whole file (default: a temporary file and a rename;
        :meth:`UnitStore.output_writer` also records it in the store).

    Returns
    -------
    dict of str to Path

    Raises
    ------
    OSError
        A file could not be written (the files written before it are complete).
    """
    with writing_with(writer):
        return _write_report(comparison, Path(out_dir), command, elapsed_s, references)


def _write_report(comparison, out: Path, command, elapsed_s, references) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    rows = comparison.summary()
    scores = comparison.task_scores()
    refs: list[DataReference] = []
    if references:
        for task, demos in comparison.demos.items():
            refs += data_references(task, demos)
    units = {t: d[0].pos_unit for t, d in comparison.demos.items()}

    paths = {
        "csv": out / "results.csv",
        "json": out / "results.json",
        "report": out / "report.md",
        "trajectories": out / "trajectories.npz",
    }
    write_file(paths["csv"], _csv_bytes([e.row() for e in comparison.episodes]))
    runs = comparison.runs
    doc = {
        "config": comparison.config,
        "command": command,
        "elapsed_s": (
            sum(r["wall_s"] for r in runs if r["wall_s"] is not None) if runs else elapsed_s
        ),
        "runs": runs,
        "unit_time_s": comparison.unit_time_s,
        "unit_cpu_s": comparison.unit_cpu_s,
        "summary": [r.row() for r in rows],
        "task_scores": [s.row() for s in scores],
        "fits": [f.row() for f in comparison.fits],
        "data_references": [r.row() for r in refs],
        "failed_units": list(comparison.failures),
        "films": [
            {
                "policy": e.policy,
                "task": e.task,
                "scenario": e.scenario,
                "seed": e.seed,
                "demo": e.demo,
                "steps": list(f.steps),
                "error": f.error,
            }
            for f, e in comparison.films
        ],
        "episodes": [e.row() for e in comparison.episodes],
    }
    write_file(paths["json"], json.dumps(_json_safe(doc), indent=1).encode())
    arrays = {}
    for e in comparison.episodes:
        key = f"{e.policy}/{e.task}/{e.mode}/{e.scenario}/seed{e.seed}/demo{e.demo}"
        arrays[f"{key}/t"] = e.trajectory.t
        arrays[f"{key}/pos"] = e.trajectory.pos
        arrays[f"{key}/quat"] = e.trajectory.quat
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_file(paths["trajectories"], buf.getvalue())
    unmovable = cannot_move(comparison)
    figures = write_figures(comparison, fig_dir, cannot_move=unmovable)
    paths.update({f"figure: {k}": v for k, (v, _) in figures.items()})

    cfg = comparison.config
    md = ["# se3ds-gym evaluation report", ""]
    if command:
        md += [f"Command: `{command}`", ""]
    for line in _time_lines(comparison, elapsed_s):
        md += [line, ""]
    if comparison.failures:
        md += [
            f"**{len(comparison.failures)} unit(s) did not finish or could not be used**; their "
            "tasks and policies "
            "are missing from the tables below (`se3ds-eval --resume` runs them again):",
            "",
        ]
        md += [f"- `{f['unit']}`: {f['error']}" for f in comparison.failures]
        md += [""]
    sc = cfg.get("scenario_config", {})
    md += [
        "Setup: every policy is fitted on all demos of a task and reproduces each demo from "
        "the scenario's start; each reproduction is compared with the demo it started from. "
        f"Scenarios: {', '.join(cfg.get('scenarios', []))}; seeds {cfg.get('seeds')}; modes "
        f"{', '.join(cfg.get('modes', []))}. `unmodeled` starts "
        f"{sc.get('pos_offset_fraction', 0):.0%} of the demos' spatial extent and "
        f"{sc.get('angle_offset_deg', 0):g} degrees (random direction and axis, seeded) away "
        f"from the demo's first pose; `perturbed` pushes the state by an offset of the same "
        f"size at {sc.get('perturb_at_fraction', 0):.0%} of the rollout."
        + (
            " `heldout-demo` (offline only) fits the policy on all demos but one and "
            "reproduces the left-out demo from its first pose, once per demo."
            if "heldout-demo" in cfg.get("scenarios", [])
            else ""
        ),
        "",
    ]
    if cfg.get("push"):
        push = cfg["push"]
        if push["kind"] == "wrench":
            how = (
                f"In simulation the push is `wrench`: a {push['force_n']:g} N force on the hand "
                "(the `HandPush` wrapper) along the offset's position part until the hand has "
                f"moved that far (at most {push['max_duration_s']:g} s), the policy paused "
                "meanwhile; the rotation part of the offset is not applied in simulation. "
            )
        else:
            how = (
                f"In simulation the push is `{push['kind']}`: the policy's action is "
                f"replaced by the twist that moves the hand by the offset in "
                f"{push['duration_s']:g} s (longer if the action bounds require it). "
            )
        md += [
            how + "Simulated episodes last as long as their demo even after the env reports "
            "success; 'success' counts episodes in which the env reported it at some step.",
            "",
        ]
    md += ["Tasks:", ""]
    goal_tasks = (cfg.get("new_goal") or {}).get("tasks", [])
    md += [
        f"- {s['task']}: {s['n_demos']} demos from `{s['origin']}`"
        + (f", simulated by `{s['env_id']}`" if s["env_id"] else "")
        + (
            " (a goal env: the paper's scenarios at its plain goal, new-goal at the goals it draws)"
            if s["task"] in goal_tasks
            else ""
        )
        for s in cfg.get("sources", [])
    ]
    md += ["", "Policies:", ""]
    md += [
        f"- {p['name']}: `{p['target']}` {json.dumps(p['params']) if p['params'] else ''}"
        for p in cfg.get("policies", [])
    ]
    md += [
        "",
        "## The paper's table",
        "",
        "Per mode, scenario and policy: statistics across tasks of the task scores (a task's "
        "DTW score is the mean over its episodes, its quaternion-error score the median, as the "
        "RoboTasks9 authors define them). DTW is on positions, in the data's unit, not divided "
        "by length: a sum over the alignment of the reference demo's samples ('samples': their "
        "number, mean over tasks) with the reproduction's, so it grows with the sampling; 'DTW "
        "per sample' divides each episode's DTW by its reference's samples, which compares "
        "across differently sampled protocols; the quaternion error is `arccos(|q_ref . q|)` "
        "(half the rotation angle) "
        "averaged over time-aligned samples; 'on DTW path' averages it along the positions' "
        "DTW alignment instead. Converged: the episode ends within "
        f"{cfg.get('tolerances', {}).get('pos_fraction', 0):.0%} of the extent and "
        f"{cfg.get('tolerances', {}).get('quat_rad', 0):g} rad of the task's attractor and "
        "stays there. Diverged: left the finite numbers or went further than "
        f"{cfg.get('tolerances', {}).get('diverge_factor', 0):g} extents from the attractor. "
        "Fit time and parameters are means over the tasks' fits. " + _interval_sentence(rows),
        "",
        format_summary_table(rows, cannot_move=unmovable) if rows else "(no episodes)",
        "",
    ]
    verdict = best_policy_sentence(rows)
    if verdict:
        md += [verdict, ""]
    if any(r.pos_unit == "cm" for r in rows):
        md += [
            "For orientation, the paper's RoboTasks9 figures (nine tasks; approx., read from "
            "the authors' plotting script; their sampling and alignment are not known):",
            "",
            _md_table(
                [
                    "scenario",
                    "SE(3) LPV-DS DTW",
                    "NODE DTW",
                    "SE(3) LPV-DS quat err",
                    "NODE quat err",
                ],
                [[s, str(a), str(b), str(c), str(d)] for s, a, b, c, d in PAPER_REFERENCE],
            ),
            "",
        ]
    if refs:
        md += [
            "## Reference points from the data",
            "",
            "No learning: the best single demo (medoid) and the time-wise mean trajectory used "
            "as the reproduction of every demo of the task, scored like the `initial` "
            "scenario.",
            "",
            _md_table(
                ["task", "reference", "DTW", "quat err"],
                [
                    [r.task, r.reference, f"{_f(r.dtw)} {r.pos_unit}", _f(r.quat_error, ".3f")]
                    for r in refs
                ],
            ),
            "",
        ]
    md += _new_goal_section(comparison, scores, units, unmovable)
    md += ["## Per task", "", _task_table(scores, units) if scores else "(none)", ""]
    md += [
        "## Fits",
        "",
        _md_table(
            ["task", "policy", "demos", "samples", "fit time (s)", "params", "kind"],
            [
                [
                    f.task,
                    f.policy,
                    str(f.n_demos),
                    str(f.n_samples),
                    _f(f.fit_time_s, ".3g"),
                    str(f.n_params),
                    "sweep" if f.sweep else "evaluated",
                ]
                for f in comparison.fits
            ],
        ),
        "",
        "## Figures",
        "",
    ]
    for title, (p, caption) in figures.items():
        md += [f"### {title}", "", f"![{title}]({p.relative_to(out).as_posix()})", "", caption, ""]
    missing = [(f, e) for f, e in comparison.films if f.frames is None]
    if missing:
        md += ["Filmstrips not rendered (the env could not render offscreen):", ""]
        md += [f"- {e.task}, {e.policy}: {f.error}" for f, e in missing]
        md += [""]
    write_file(paths["report"], "\n".join(md).encode())
    return paths
