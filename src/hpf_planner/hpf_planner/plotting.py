"""Figures like the paper's 7-12: obstacles, drift arrows, potential contours, the path, start and goal.

Uses matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .planning import PlanResult

__all__ = ["plot_plan"]

#: Drift arrows per axis (subsampled grid).
ARROWS_PER_AXIS = 24


def plot_plan(result: "PlanResult", path: str | Path, *, title: str | None = None) -> Path:
    """Write a PNG of a plan (2-D, or the start's level of a 3-D plan)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ws = result.workspace
    grid = ws.grid
    v = result.solution.potential
    occ = ws.occupied
    grown = occ if result.margin is None else result.margin.workspace.occupied  # obstacles + clearance margin
    comps = result.drift.components if result.drift is not None else np.zeros((grid.ndim, *grid.shape))
    if grid.ndim == 3:
        level = result.solution.start_index[0]
        v, occ, grown, comps = v[level], occ[level], grown[level], comps[:2, level]
    x, y = grid.axis_centres()[:2]
    extent = (grid.origin[0], grid.upper[0], grid.origin[1], grid.upper[1])
    fig, ax = plt.subplots(figsize=(7.5, 7.0), dpi=110)
    ax.imshow(np.where(occ, 1.0, np.nan), origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1.2,
              interpolation="nearest")
    if np.any(grown & ~occ):
        ax.imshow(np.where(grown & ~occ, 0.35, np.nan), origin="lower", extent=extent, cmap="Greys", vmin=0,
                  vmax=1.2, interpolation="nearest")
    free_v = np.ma.masked_where(grown, v)
    levels = np.linspace(0.0, 1.0, 21)[1:-1]
    ax.contour(x, y, free_v, levels=levels, colors="tab:blue", linewidths=0.6, alpha=0.7)
    step = max(1, int(np.ceil(max(len(x), len(y)) / ARROWS_PER_AXIS)))
    xs, ys = np.meshgrid(x[::step], y[::step])
    hidden = occ[::step, ::step]
    us = np.where(hidden, np.nan, comps[0][::step, ::step])
    vs = np.where(hidden, np.nan, comps[1][::step, ::step])
    if np.any(np.nan_to_num(np.hypot(us, vs)) > 0):
        ax.quiver(xs, ys, us, vs, color="tab:green", alpha=0.75, width=0.003, label="drift (toward)")
    if result.multi is None:
        pts = result.path.points
        ax.plot(pts[:, 0], pts[:, 1], color="tab:red", linewidth=2.0, label="path")
    else:  # the stitched sec. IV plan, one colour per template, and its breakaway points
        plan = result.multi.plan
        colours = ("tab:red", "tab:purple", "tab:green", "tab:orange", "tab:brown", "tab:pink")
        for seg in plan.segments:
            piece = plan.points[seg.start_index: seg.end_index + 1]
            ax.plot(piece[:, 0], piece[:, 1], color=colours[seg.template % len(colours)], linewidth=2.0,
                    label=f"template {seg.template}")
        bp = plan.breakaway_points
        if len(bp):
            ax.plot(bp[:, 0], bp[:, 1], "D", color="k", markersize=7, label="breakaway point", zorder=6)
    ax.plot(*result.start[:2], marker="o", color="black", markersize=8, label="start")
    ax.plot(*result.goal[:2], marker="*", color="gold", markeredgecolor="black", markersize=14, label="goal")
    m = result.metrics
    time_txt = f"{m.flight_time_s:.0f} s" if np.isfinite(m.flight_time_s) else "impassable"
    ax.set_title(title or (
        f"{result.utility} utility, w={result.options.drift_weight:g}: L={m.length_m:.0f} m, "
        f"U={m.cost_U:.0f} m, T={time_txt}"
    ), fontsize=10)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    out = Path(path)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
