"""PNG figures of a comparison (the paper's Fig. 3 and Fig. 4, and per-task reproductions).

Each function draws on a new :class:`matplotlib.figure.Figure` (no pyplot state, no display)
and writes one PNG to the path it is given.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import matplotlib.ticker as mticker
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from se3ds_gym.evaluation.results import Comparison, EpisodeResult, SummaryRow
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

_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _component_colours(k: int) -> list:
    """Distinct colours for ``k`` mixture components (tab10, or tab20 beyond 10)."""
    from matplotlib import colormaps

    cmap = colormaps["tab10" if k <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(k)]


_HATCHES = ("", "//", "..", "xx", "\\\\", "oo")
_QUAT_STYLES = ("-", "--", ":", "-.")


def _policies(episodes) -> list[str]:
    return list(dict.fromkeys(e.policy for e in episodes))


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=100)
    return path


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
    return _save(fig, Path(path))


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
                b.set_facecolor(_COLOURS[j % len(_COLOURS)])
                b.set_alpha(0.6)
                b.set_hatch(_HATCHES[j % len(_HATCHES)])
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
                facecolor=_COLOURS[j % len(_COLOURS)],
                alpha=0.6,
                hatch=_HATCHES[j % len(_HATCHES)],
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
    return _save(fig, Path(path))


def plot_cost(comparison: Comparison, path) -> Path:
    """Fig. 4 top: fit time and parameter count against the number of training samples.

    Filled markers: the fits evaluated in the comparison; open markers: the sweep's fits."""
    fig = Figure(figsize=(10, 3.8))
    ax_t, ax_p = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    policies = list(dict.fromkeys(f.policy for f in comparison.fits))
    for j, pol in enumerate(policies):
        c = _COLOURS[j % len(_COLOURS)]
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
    return _save(fig, Path(path))


def _select(episodes, **kw) -> list[EpisodeResult]:
    return [e for e in episodes if all(getattr(e, k) == v for k, v in kw.items())]


def _demo_box(demos, margin: float = 0.25):
    """A cube around the demos' bounding box, grown by ``margin`` extents: the 3-D views are
    limited to it so that a reproduction that runs away does not shrink the demos to a point.
    Returns ``(lo, hi)``, shape (3,) each."""
    pos = np.concatenate([d.pos for d in demos])
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    centre = (lo + hi) / 2
    half = np.max(hi - lo) / 2 + margin * float(np.linalg.norm(hi - lo))
    return centre - half, centre + half


def _set_box(ax, box) -> None:
    lo, hi = box
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])


def _in_box(p, box):
    """``p`` (N, 3) with the samples outside ``box`` set to NaN (3-D axes do not clip)."""
    lo, hi = box
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    return np.where(inside[:, None], p, np.nan)


def plot_task(comparison: Comparison, task: str, mode: str, path, *, demo: int = 0) -> Path:
    """Per task: demos (grey) and every policy's reproductions in 3-D, one column per
    scenario (first seed); below, the quaternion components of one demo (grey) and of each
    policy's reproduction of it, against time."""
    demos = comparison.demos[task]
    eps = _select(comparison.episodes, task=task, mode=mode)
    seed = min(e.seed for e in eps)
    eps = [e for e in eps if e.seed == seed]
    scenarios = [sc for sc in SCENARIOS if any(e.scenario == sc for e in eps)]
    policies = _policies(eps)
    unit = demos[0].pos_unit
    ncol = len(scenarios)
    fig = Figure(figsize=(4.6 * ncol, 8.5))
    box = _demo_box(demos)
    for c, sc in enumerate(scenarios):
        ax = fig.add_subplot(2, ncol, c + 1, projection="3d")
        for d in demos:
            ax.plot(*d.pos.T, color="0.6", lw=1.0)
            ax.scatter(*d.pos[0], color="0.4", s=8)
        n_div = 0
        for j, pol in enumerate(policies):
            col = _COLOURS[j % len(_COLOURS)]
            for e in _select(eps, scenario=sc, policy=pol):
                if e.diverged:
                    n_div += 1
                    continue
                p = _in_box(e.trajectory.pos, box)
                ax.plot(*p.T, color=col, lw=1.0, alpha=0.85)
                ax.scatter(*p[0], color=col, s=10, marker="^")
                if e.perturb_step is not None and e.perturb_step < len(p):
                    k = e.perturb_step
                    ax.plot(*p[k - 1 : k + 1].T, color="red", lw=2.0)
        ax.scatter(*demos[0].pos[-1], color="k", marker="*", s=60)
        _set_box(ax, box)
        ax.set_title(f"{sc}" + (f" ({n_div} diverged, not drawn)" if n_div else ""), fontsize=10)
        ax.set_xlabel(f"x ({unit})", fontsize=8)
        ax.set_ylabel(f"y ({unit})", fontsize=8)
        ax.set_zlabel(f"z ({unit})", fontsize=8)
        ax.tick_params(labelsize=7)

        axq = fig.add_subplot(2, ncol, ncol + c + 1)
        ref = demos[demo]
        for i in range(4):
            axq.plot(
                ref.t - ref.t[0], ref.quat[:, i], color="0.5", lw=2.5, ls=_QUAT_STYLES[i], alpha=0.7
            )
        for j, pol in enumerate(policies):
            col = _COLOURS[j % len(_COLOURS)]
            for e in _select(eps, scenario=sc, policy=pol, demo=demo):
                if not np.all(np.isfinite(e.trajectory.quat)):
                    continue
                q = e.trajectory.quat
                if q[0] @ ref.quat[0] < 0:  # plot on the demo's cover (same rotations)
                    q = -q
                for i in range(4):
                    axq.plot(e.trajectory.t, q[:, i], color=col, lw=1.0, ls=_QUAT_STYLES[i])
        axq.set_xlabel("t (s)")
        axq.set_ylabel(f"quaternion of demo {demo}")
        axq.grid(alpha=0.3)
        if c == 0:
            axq.legend(
                handles=[
                    *(
                        Patch(color=_COLOURS[j % len(_COLOURS)], label=p)
                        for j, p in enumerate(policies)
                    ),
                    Patch(color="0.5", label="demo"),
                    *(
                        axq.plot([], [], color="k", ls=_QUAT_STYLES[i], label=n)[0]
                        for i, n in enumerate("wxyz")
                    ),
                ],
                fontsize=7,
                ncol=2,
            )
    fig.suptitle(
        f"{task} ({mode}): demos (grey), reproductions (colour, triangle = start, red = push)",
        fontsize=11,
    )
    fig.subplots_adjust(wspace=0.25, hspace=0.3)
    return _save(fig, Path(path))


def plot_gamma(comparison: Comparison, task: str, mode: str, path, *, demo: int = 0):
    """Fig. 3: the perturbed reproduction of one demo and the mixing weights ``gamma_k(t)``
    along it, for each policy that exposes ``gamma``. Returns None when no episode has
    weights."""
    eps = [
        e
        for e in _select(comparison.episodes, task=task, mode=mode, scenario="perturbed", demo=demo)
        if e.gamma is not None and not e.diverged
    ]
    if not eps:
        return None
    seed = min(e.seed for e in eps)
    eps = [e for e in eps if e.seed == seed]
    ref = comparison.demos[task][demo]
    fig = Figure(figsize=(11, 3.8 * len(eps)))
    for r, e in enumerate(eps):
        g = e.gamma
        colours = _component_colours(g.shape[1])
        k_max = np.argmax(g, axis=1)
        # computed_zorder=False: draw in call order, so the push stays visible on top.
        ax = fig.add_subplot(len(eps), 2, 2 * r + 1, projection="3d", computed_zorder=False)
        ax.plot(*ref.pos.T, color="0.6", lw=2.0, label=f"demo {demo}")
        box = _demo_box(comparison.demos[task])
        p = _in_box(e.trajectory.pos, box)
        ax.plot(*p.T, color="0.2", lw=0.6)
        ax.scatter(*p[::5].T, c=[colours[k] for k in k_max[::5]], s=6, depthshade=False)
        if e.perturb_step is not None:
            k = e.perturb_step
            ax.plot(*p[k - 1 : k + 1].T, color="red", lw=3, marker="o", ms=4, label="push")
        ax.legend(fontsize=7, loc="upper left")
        _set_box(ax, box)
        ax.set_title(f"{e.policy}: perturbed reproduction (colour = argmax gamma)", fontsize=9)
        ax.tick_params(labelsize=7)
        axg = fig.add_subplot(len(eps), 2, 2 * r + 2)
        t = e.trajectory.t
        for k in range(g.shape[1]):
            axg.plot(t, g[:, k], color=colours[k], label=f"k={k}")
        if e.perturb_step is not None:
            axg.axvline(t[e.perturb_step], color="k", ls=":", label="push")
        axg.set_xlabel("t (s)")
        axg.set_ylabel("gamma_k")
        axg.set_ylim(-0.05, 1.05)
        axg.grid(alpha=0.3)
        axg.legend(fontsize=7, ncol=max(1, math.ceil(g.shape[1] / 6)))
    fig.suptitle(f"{task} ({mode}), demo {demo}: mixing weights under a push", fontsize=11)
    fig.subplots_adjust(wspace=0.25, hspace=0.3)
    return _save(fig, Path(path))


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
