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

import matplotlib.ticker as mticker
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from se3ds_gym.evaluation._figure_style import HATCHES, policy_colour, save_png
from se3ds_gym.evaluation._trajectory_figures import plot_gamma, plot_task
from se3ds_gym.evaluation.results import Comparison, SummaryRow
from se3ds_gym.evaluation.scenarios import SCENARIOS

__all__ = [
    "CAPTIONS",
    "plot_boxplots",
    "plot_cost",
    "plot_gamma",
    "plot_summary_table",
    "plot_task",
    "write_figures",
]


def plot_summary_table(rows: Sequence[SummaryRow], path) -> Path:
    """The paper's table as an image (one line per mode, scenario and policy)."""
    head = [
        "mode",
        "scenario",
        "policy",
        "DTW mean",
        "DTW median",
        "DTW Q1-Q3",
        "quat mean",
        "quat median",
        "quat Q1-Q3",
        "fit s",
        "params",
    ]
    cells = [
        [
            r.mode,
            r.scenario,
            r.policy,
            f"{r.dtw_mean:.4g}",
            f"{r.dtw_median:.4g}",
            f"{r.dtw_q1:.4g}-{r.dtw_q3:.4g}",
            f"{r.quat_error_mean:.3f}",
            f"{r.quat_error_median:.3f}",
            f"{r.quat_error_q1:.3f}-{r.quat_error_q3:.3f}",
            f"{r.fit_time_s:.3g}",
            f"{r.n_params:.0f}",
        ]
        for r in rows
    ]
    fig = Figure(figsize=(13, 0.6 + 0.3 * (len(cells) + 1)))
    ax = fig.add_subplot()
    ax.axis("off")
    units = sorted({r.pos_unit for r in rows})
    ax.set_title(f"DTW ({'/'.join(units)}) and quaternion error (rad) across tasks", fontsize=10)
    table = ax.table(cellText=cells, colLabels=head, loc="center", cellLoc="center")
    table.auto_set_font_size(False)
    table.set_fontsize(8)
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
    scenarios = [sc for sc in SCENARIOS if any(s.scenario == sc for s in scores)]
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
            Patch(
                facecolor=policy_colour(j),
                alpha=0.6,
                hatch=HATCHES[j % len(HATCHES)],
                label=p,
            )
            for j, p in enumerate(policies)
        ],
        loc="lower center",
        bbox_to_anchor=(0.5, 0.92),
        ncol=len(policies),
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
    "table": "The paper's table as an image (the same numbers as the Markdown table above).",
    "box": "Fig. 4 bottom: per scenario and policy, the distribution over tasks of the task "
    "scores (boxes: quartiles; whiskers: extremes; dots: tasks). Lower is better.",
    "cost": "Fig. 4 top: fit time and parameter count against the number of training samples "
    "(filled: the evaluated fits, one per task; open and joined: the cost sweep).",
    "task": "Top: the task's demos (grey) and each policy's reproductions (colour; triangle: "
    "start, red segment: the push) per scenario, first seed; diverged reproductions are not "
    "drawn. Bottom: quaternion components (line style) of demo 0 (grey) and of each policy's "
    "reproduction of it against time.",
    "gamma": "Fig. 3: the perturbed reproduction of demo 0 (dark line, dots coloured by the "
    "dominant mixture component; red: the push) and the mixing weights gamma_k(t) along it; "
    "the dotted line marks the push.",
}


def write_figures(comparison: Comparison, folder) -> dict[str, tuple[Path, str]]:
    """All figures of a comparison into ``folder``; returns ``{title: (path, caption)}``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, tuple[Path, str]] = {}
    rows = comparison.summary()
    if rows:
        out["The paper's table"] = (
            plot_summary_table(rows, folder / "table.png"),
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
    return out
