"""PNG figures of a comparison (the paper's Fig. 3 and Fig. 4, and per-task reproductions).

Each function draws on a new :class:`matplotlib.figure.Figure` (no pyplot state, no display)
and writes one PNG to the path it is given. This module has the figures across tasks (the
table, the task scores, the cost) and :func:`write_figures`; the per-task figures
(:func:`plot_task`, :func:`plot_gamma`) are drawn by :mod:`._trajectory_figures`.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import matplotlib.ticker as mticker
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from se3ds_gym.evaluation._figure_style import HATCHES, policy_colour, save_png
from se3ds_gym.evaluation._trajectory_figures import plot_filmstrip, plot_gamma, plot_task
from se3ds_gym.evaluation.results import Comparison, SummaryRow
from se3ds_gym.evaluation.scenarios import NEW_GOAL_SCENARIO, RESULT_SCENARIOS, UNMOVED_SCENARIO

__all__ = [
    "CANNOT_MOVE",
    "CAPTIONS",
    "GoalNote",
    "plot_boxplots",
    "plot_cost",
    "plot_filmstrip",
    "plot_gamma",
    "plot_summary_table",
    "plot_task",
    "summary_lines",
    "write_figures",
]

#: What the tables say in place of a new-goal score for a policy that cannot take a goal.
CANNOT_MOVE = "cannot take a goal"


class GoalNote(NamedTuple):
    """A line of the paper's table for a policy that cannot take a goal: no ``new-goal``
    score, only its ``new-goal-unmoved`` reference."""

    mode: str
    scenario: str
    policy: str
    pos_unit: str


def summary_lines(
    rows: Sequence[SummaryRow], cannot_move: Sequence[str] = ()
) -> list[SummaryRow | GoalNote]:
    """The table's lines: ``rows``, with a :class:`GoalNote` in the ``new-goal`` place of
    each policy of ``cannot_move`` that has ``new-goal-unmoved`` episodes."""
    out: list[SummaryRow | GoalNote] = []
    pending = [r for r in rows if r.scenario == UNMOVED_SCENARIO and r.policy in cannot_move]
    for r in rows:
        if r.scenario == UNMOVED_SCENARIO:
            out += [
                GoalNote(p.mode, NEW_GOAL_SCENARIO, p.policy, p.pos_unit)
                for p in pending
                if (p.mode, p.pos_unit) == (r.mode, r.pos_unit)
            ]
            pending = [p for p in pending if (p.mode, p.pos_unit) != (r.mode, r.pos_unit)]
        out.append(r)
    return out


def _with_ci(value: float, ci, spec: str) -> str:
    text = format(value, spec)
    return text if ci is None else f"{text} [{format(ci[0], spec)}, {format(ci[1], spec)}]"


def _success_cell(r: SummaryRow) -> str:
    if r.success_rate is None:
        return "-"
    if r.success_rate_ci is None:
        return f"{r.success_rate:.0%}"
    lo, hi = r.success_rate_ci
    return f"{r.success_rate:.0%} [{lo:.0%}, {hi:.0%}]"


def plot_summary_table(
    rows: Sequence[SummaryRow], path, *, cannot_move: Sequence[str] = ()
) -> Path:
    """The paper's table as an image (one line per mode, scenario and policy): the means
    with their 95 % intervals when there are several seeds, and the success in simulation."""
    head = [
        "mode",
        "scenario",
        "policy",
        "success",
        "DTW mean",
        "DTW median",
        "DTW Q1-Q3",
        "quat mean",
        "quat median",
        "quat Q1-Q3",
        "fit s",
        "params",
    ]
    cells = []
    for r in summary_lines(rows, cannot_move):
        if isinstance(r, GoalNote):
            cells.append([r.mode, r.scenario, r.policy, CANNOT_MOVE, *["-"] * (len(head) - 4)])
            continue
        cells.append(
            [
                r.mode,
                r.scenario,
                r.policy,
                _success_cell(r),
                _with_ci(r.dtw_mean, r.dtw_mean_ci, ".4g"),
                f"{r.dtw_median:.4g}",
                f"{r.dtw_q1:.4g}-{r.dtw_q3:.4g}",
                _with_ci(r.quat_error_mean, r.quat_error_mean_ci, ".3f"),
                f"{r.quat_error_median:.3f}",
                f"{r.quat_error_q1:.3f}-{r.quat_error_q3:.3f}",
                f"{r.fit_time_s:.3g}",
                f"{r.n_params:.0f}",
            ]
        )
    fig = Figure(figsize=(16, 1.0 + 0.3 * (len(cells) + 1)))
    ax = fig.add_subplot()
    ax.axis("off")
    units = sorted({r.pos_unit for r in rows})
    seeds = max((r.n_seeds for r in rows), default=1)
    ax.set_title(
        f"Success (simulation), DTW ({'/'.join(units)}) and quaternion error (rad) across "
        f"tasks; {seeds} seed(s)"
        + ("; [95 % stratified bootstrap interval]" if seeds > 1 else "; one seed: no interval"),
        fontsize=10,
    )
    table = ax.table(cellText=cells, colLabels=head, loc="center", cellLoc="center")
    table.auto_set_font_size(False)
    table.set_fontsize(8)
    table.auto_set_column_width(list(range(len(head))))
    table.scale(1.0, 1.3)
    return save_png(fig, path)


def plot_boxplots(comparison: Comparison, mode: str, unit: str, path) -> Path:
    """Fig. 4 bottom: task scores per scenario and policy, DTW (left) and quaternion error
    (right); boxes span the quartiles, whiskers the extremes, dots are the tasks."""
    scores = [
        s
        for s in comparison.task_scores()
        if s.mode == mode and comparison.demos[s.task][0].pos_unit == unit
    ]
    policies = list(dict.fromkeys(s.policy for s in scores))
    scenarios = [sc for sc in RESULT_SCENARIOS if any(s.scenario == sc for s in scores)]
    fig = Figure(figsize=(11, 4))
    width = 0.8 / max(1, len(policies))
    for k, (metric, label) in enumerate(
        (("dtw", f"DTW ({unit})"), ("quat_error", "quaternion error (rad)"))
    ):
        ax = fig.add_subplot(1, 2, k + 1)
        for j, pol in enumerate(policies):
            data, pos = [], []
            for i, sc in enumerate(scenarios):
                v = [getattr(s, metric) for s in scores if s.policy == pol and s.scenario == sc]
                v = [x for x in v if np.isfinite(x)]
                if v:
                    data.append(v)
                    pos.append(i + (j - (len(policies) - 1) / 2) * width)
            if not data:
                continue
            bp = ax.boxplot(
                data,
                positions=pos,
                widths=width * 0.9,
                whis=(0, 100),
                patch_artist=True,
                manage_ticks=False,
            )
            for b in bp["boxes"]:
                b.set_facecolor(policy_colour(j))
                b.set_alpha(0.6)
                b.set_hatch(HATCHES[j % len(HATCHES)])
            for p, v in zip(pos, data, strict=True):
                ax.plot([p] * len(v), v, "k.", ms=4)
        ax.set_xticks(range(len(scenarios)), scenarios)
        ax.set_ylabel(label)
        vals = [getattr(s, metric) for s in scores]
        vals = [v for v in vals if np.isfinite(v) and v > 0]
        if vals and max(vals) / min(vals) > 100:
            ax.set_yscale("log")
        ax.grid(axis="y", alpha=0.3, which="both")
    fig.legend(
        handles=[
            *(
                Patch(
                    facecolor=policy_colour(j),
                    alpha=0.6,
                    hatch=HATCHES[j % len(HATCHES)],
                    label=p,
                )
                for j, p in enumerate(policies)
            ),
            Line2D([], [], color="k", marker=".", ls="none", label="a task's score"),
        ],
        loc="lower center",
        bbox_to_anchor=(0.5, 0.92),
        ncol=len(policies) + 1,
        frameon=False,
    )
    n_tasks = len({s.task for s in scores})
    fig.suptitle(
        f"{mode}: task scores over {n_tasks} task(s) (boxes: quartiles, whiskers: extremes, "
        "dots: tasks)",
        y=1.04,
        fontsize=10,
    )
    return save_png(fig, path)


def plot_cost(comparison: Comparison, path) -> Path:
    """Fig. 4 top: fit time and parameter count against the number of training samples.

    Filled markers: the fits evaluated in the comparison; open markers: the sweep's fits."""
    fig = Figure(figsize=(10, 3.8))
    ax_t, ax_p = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    policies = list(dict.fromkeys(f.policy for f in comparison.fits))
    for j, pol in enumerate(policies):
        c = policy_colour(j)
        for sweep in (False, True):
            fs = sorted(
                (f for f in comparison.fits if f.policy == pol and f.sweep == sweep),
                key=lambda f: f.n_samples,
            )
            if not fs:
                continue
            x = [f.n_samples for f in fs]
            kw = {"color": c, "marker": "o", "mfc": "none" if sweep else c}
            ls = "-" if sweep else "none"
            lab = f"{pol} ({'sweep' if sweep else 'tasks'})"
            ax_t.plot(x, [f.fit_time_s for f in fs], ls=ls, label=lab, **kw)
            ax_p.plot(x, [f.n_params for f in fs], ls=ls, label=lab, **kw)
    sizes = sorted({f.n_samples for f in comparison.fits})
    for ax, lab in ((ax_t, "fit time (s)"), (ax_p, "parameters")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        if 0 < len(sizes) <= 8:
            # Tick the sample counts themselves: log-scale minor labels overlap when they
            # span less than a decade.
            ax.xaxis.set_major_locator(mticker.FixedLocator(sizes))
            ax.xaxis.set_major_formatter(mticker.FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_locator(mticker.NullLocator())
        ax.set_xlabel("training samples")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, which="both")
    ax_t.legend(fontsize=8)
    fig.suptitle("cost against data size", fontsize=10)
    fig.subplots_adjust(wspace=0.25, hspace=0.3)
    return save_png(fig, path)


#: One-line captions of the figures, by kind (used in report.md).
CAPTIONS = {
    "table": "The paper's table as an image (the same numbers as the Markdown table above): "
    "success in simulation, and the means with their 95 % stratified bootstrap intervals "
    "when there are several seeds.",
    "box": "Fig. 4 bottom: per scenario and policy, the distribution over tasks of the task "
    "scores (boxes: quartiles; whiskers: extremes; dots: tasks). Lower is better.",
    "cost": "Fig. 4 top: fit time and parameter count against the number of training samples "
    "(filled: the evaluated fits, one per task; open and joined: the cost sweep).",
    "task": "Top: the task's demos (grey) and each policy's reproductions (colour) per "
    "scenario, first seed; the legend names every marker (the star is the task's goal, the "
    "demos' mean end position; crosses are the goals of the new-goal episodes); diverged "
    "reproductions are not drawn. Bottom: quaternion components (line style) of demo 0 "
    "(grey) and of each policy's reproduction of it against time.",
    "gamma": "Fig. 3: the perturbed reproduction of demo 0 (dark line, dots coloured by the "
    "dominant mixture component; red: the push) and the mixing weights gamma_k(t) along it; "
    "the dotted line marks the push.",
    "filmstrip": "What the robot did: frames of one simulated episode per policy (its first "
    "simulated episode in the first seed, demo 0), rendered offscreen by the env; the row "
    "says the scenario and whether the env reported success.",
}


def write_figures(
    comparison: Comparison, folder, *, cannot_move: Sequence[str] = ()
) -> dict[str, tuple[Path, str]]:
    """All figures of a comparison into ``folder``; returns ``{title: (path, caption)}``.

    ``cannot_move``: the policies that cannot take a goal (the table says so)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, tuple[Path, str]] = {}
    rows = comparison.summary()
    if rows:
        out["The paper's table"] = (
            plot_summary_table(rows, folder / "table.png", cannot_move=cannot_move),
            CAPTIONS["table"],
        )
    by_mode_unit = defaultdict(set)
    for e in comparison.episodes:
        by_mode_unit[(e.mode, e.pos_unit)].add(e.task)
    for (mode, unit), _tasks in sorted(by_mode_unit.items()):
        out[f"Task scores, {mode} ({unit})"] = (
            plot_boxplots(comparison, mode, unit, folder / f"box_{mode}_{unit}.png"),
            CAPTIONS["box"],
        )
    if comparison.fits:
        out["Cost against data size"] = (
            plot_cost(comparison, folder / "cost.png"),
            CAPTIONS["cost"],
        )
    for task in comparison.demos:
        for mode in dict.fromkeys(e.mode for e in comparison.episodes if e.task == task):
            out[f"{task} ({mode}): reproductions"] = (
                plot_task(comparison, task, mode, folder / f"task_{task}_{mode}.png"),
                CAPTIONS["task"],
            )
            g = plot_gamma(comparison, task, mode, folder / f"gamma_{task}_{mode}.png")
            if g is not None:
                out[f"{task} ({mode}): mixing weights under a push"] = (g, CAPTIONS["gamma"])
    for task in dict.fromkeys(e.task for _, e in comparison.films):
        f = plot_filmstrip(comparison, task, folder / f"filmstrip_{task}.png")
        if f is not None:
            out[f"{task}: filmstrip"] = (f, CAPTIONS["filmstrip"])
    return out
