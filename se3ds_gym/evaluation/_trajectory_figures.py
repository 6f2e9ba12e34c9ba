"""Per-task figures of a comparison: the reproductions in 3-D, the mixing weights under a push,
and the filmstrips of simulated episodes.

Each function draws on a new :class:`matplotlib.figure.Figure` (no pyplot state, no display)
and writes one PNG to the path it is given. The 3-D views are limited to a box around the
demos, so that a reproduction that runs away does not shrink the demos to a point.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from se3ds_gym.evaluation._figure_style import policy_colour, save_png
from se3ds_gym.evaluation.results import Comparison, EpisodeResult
from se3ds_gym.evaluation.scenarios import RESULT_SCENARIOS
from se3ds_gym.preprocessing import demo_attractor

__all__ = ["plot_filmstrip", "plot_gamma", "plot_task"]

_QUAT_STYLES = ("-", "--", ":", "-.")


def _component_colours(k: int) -> list:
    """Distinct colours for ``k`` mixture components (tab10, or tab20 beyond 10)."""
    from matplotlib import colormaps

    cmap = colormaps["tab10" if k <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(k)]


def _policies(episodes) -> list[str]:
    return list(dict.fromkeys(e.policy for e in episodes))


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
    scenarios = [sc for sc in RESULT_SCENARIOS if any(e.scenario == sc for e in eps)]
    policies = _policies(eps)
    unit = demos[0].pos_unit
    ncol = len(scenarios)
    fig = Figure(figsize=(4.6 * ncol + 2.0, 8.5))
    box = _demo_box(demos)
    goal = demo_attractor(demos)[0]
    drawn: set[str] = set()
    for c, sc in enumerate(scenarios):
        ax = fig.add_subplot(2, ncol, c + 1, projection="3d")
        for d in demos:
            ax.plot(*d.pos.T, color="0.6", lw=1.0)
            ax.scatter(*d.pos[0], color="0.4", s=8)
        n_div = 0
        goals = {}
        for j, pol in enumerate(policies):
            col = policy_colour(j)
            for e in _select(eps, scenario=sc, policy=pol):
                if e.goal_pose is not None:
                    goals[e.demo] = e.goal_pose[:3]
                if e.diverged:
                    n_div += 1
                    continue
                p = _in_box(e.trajectory.pos, box)
                ax.plot(*p.T, color=col, lw=1.0, alpha=0.85)
                ax.scatter(*p[0], color=col, s=10, marker="^")
                if e.perturb_step is not None and e.perturb_step < len(p):
                    k = e.perturb_step
                    ax.plot(*p[k - 1 : k + 1].T, color="red", lw=2.0)
                    drawn.add("push")
        if goals:
            ax.scatter(*np.array(list(goals.values())).T, color="k", marker="x", s=30)
            drawn.add("goals")
        ax.scatter(*goal, color="k", marker="*", s=60)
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
            col = policy_colour(j)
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
                    *(Patch(color=policy_colour(j), label=p) for j, p in enumerate(policies)),
                    Patch(color="0.5", label="demo"),
                    *(
                        axq.plot([], [], color="k", ls=_QUAT_STYLES[i], label=n)[0]
                        for i, n in enumerate("wxyz")
                    ),
                ],
                fontsize=7,
                ncol=2,
            )
    fig.suptitle(f"{task} ({mode}): demos (grey) and reproductions (colour)", fontsize=11)
    fig.legend(
        handles=_marker_legend(policies, drawn),
        fontsize=8,
        loc="upper left",
        bbox_to_anchor=(1.0 - 1.95 / fig.get_figwidth(), 0.92),
        title="3-D views",
        title_fontsize=8,
    )
    fig.subplots_adjust(wspace=0.25, hspace=0.3, right=1.0 - 2.0 / fig.get_figwidth())
    return save_png(fig, path)


def _marker_legend(policies, drawn: set[str]) -> list:
    """The legend of the 3-D views: every line and marker they draw."""
    handles = [
        Line2D([], [], color="0.6", lw=1.0, label="demos"),
        Line2D([], [], color="0.4", marker="o", ms=3, ls="none", label="a demo's start"),
        *(Line2D([], [], color=policy_colour(j), lw=1.0, label=p) for j, p in enumerate(policies)),
        Line2D([], [], color="0.3", marker="^", ms=4, ls="none", label="a reproduction's start"),
        Line2D([], [], color="k", marker="*", ms=8, ls="none", label="goal (demos' mean end)"),
    ]
    if "push" in drawn:
        handles.append(Line2D([], [], color="red", lw=2.0, label="push"))
    if "goals" in drawn:
        handles.append(
            Line2D([], [], color="k", marker="x", ms=5, ls="none", label="an episode's new goal")
        )
    return handles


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
    return save_png(fig, path)


def plot_filmstrip(comparison: Comparison, task: str, path):
    """Frames of one simulated episode per policy of ``task`` (one row each, left to right in
    time; :attr:`Comparison.films`). Returns None when no policy's frames were rendered."""
    films = [(f, e) for f, e in comparison.films if e.task == task and f.frames is not None]
    if not films:
        return None
    n_frames = max(len(f.steps) for f, _ in films)
    height, width = films[0][0].frames.shape[1:3]
    col = 2.2  # inches per frame
    rows = len(films)
    fig = Figure(figsize=(col * n_frames + 1.4, 0.5 + (col * height / width + 0.3) * rows))
    for r, (f, e) in enumerate(films):
        for c, (k, frame) in enumerate(zip(f.steps, f.frames, strict=True)):
            ax = fig.add_subplot(rows, n_frames, r * n_frames + c + 1)
            ax.imshow(frame)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"t = {e.trajectory.t[k]:.2f} s", fontsize=8)
            if c == 0:
                outcome = {True: "success", False: "no success", None: ""}[e.success]
                ax.set_ylabel(
                    f"{e.policy}\n{e.scenario}, demo {e.demo}, seed {e.seed}\n{outcome}",
                    fontsize=8,
                )
    fig.suptitle(f"{task}: one simulated episode per policy", fontsize=10)
    fig.subplots_adjust(wspace=0.04, hspace=0.25, left=0.12, right=0.99, bottom=0.02, top=0.88)
    return save_png(fig, path)
