"""The figure of a 3-D plan: the xy projection over the terrain height and the altitude profile of the path.

Top: the ground height of every column (the terrain's colour map), the potential's contours at the start's
layer, the drift arrows at that layer, the path's ground track, start, goal and the breakaway points (a plan of
several templates; the potential and the drift are the first segment's). Bottom: the path's altitude
against the distance flown along its ground track, the ground under it (filled), the climb limit's slope envelope
under it (a plan with one) and the grid's ceiling; the title names the climb limit and the steepest planned angle.
Matplotlib's Agg backend (no display needed). Drawn through :func:`hpf_planner.plotting.plot_plan` (which hands a
3-D plan here with its figure constants; this module imports nothing of it).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .plan_3d import Plan3DResult

__all__ = ["plot_plan_3d", "altitude_profile"]

#: Samples of the path per horizontal cell in the altitude profile.
PROFILE_SAMPLES_PER_CELL = 4


def altitude_profile(result: "Plan3DResult", *, heights_m: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance along the ground track m, altitude m, ground height under the path m), sampled along the path.

    ``heights_m``: another ``(ny, nx)`` surface than the ground (the slope envelope) for the third array.
    """
    from .plan_3d import height_above_ground_m

    pts = np.asarray(result.path.points, dtype=np.float64)
    h = min(result.workspace.grid.spacing_m[:2])
    if len(pts) > 1:
        seg = np.diff(pts, axis=0)
        counts = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) * PROFILE_SAMPLES_PER_CELL / h).astype(int))
        first = np.repeat(np.cumsum(counts) - counts, counts)
        frac = (np.arange(int(counts.sum())) - first) / np.repeat(counts, counts)
        pts = np.vstack([np.repeat(pts[:-1], counts, axis=0) + frac[:, None] * np.repeat(seg, counts, axis=0),
                         pts[-1:]])
    track = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts[:, :2], axis=0).T))])
    surface = result.ground_m if heights_m is None else heights_m
    ground = pts[:, 2] - height_above_ground_m(pts, result.workspace, surface)
    return track, pts[:, 2], ground


def plot_plan_3d(result: "Plan3DResult", path: str | Path, *, arrows_per_axis: int, title: str | None = None
                 ) -> Path:
    """Write a PNG of a 3-D plan (module docstring), ``arrows_per_axis`` drift arrows along each horizontal axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plot_parts import finish_top_view, top_view_title

    ws = result.workspace
    grid = ws.grid
    x, y = grid.axis_centres()[:2]
    extent = (grid.origin[0], grid.upper[0], grid.origin[1], grid.upper[1])
    fig, (top, side) = plt.subplots(2, 1, figsize=(7.5, 10.0), dpi=100, gridspec_kw={"height_ratios": [3, 1.3]})
    image = top.imshow(result.ground_m, origin="lower", extent=extent, cmap="terrain", interpolation="nearest",
                       vmin=grid.origin[2], vmax=max(float(np.max(result.ground_m)), grid.origin[2] + 1e-6) * 1.05)
    fig.colorbar(image, ax=top, shrink=0.8, label="ground height (m)")
    level = result.solution.start_index[0]
    v = np.ma.masked_where(ws.occupied[level], result.solution.potential[level])
    if v.count() > 3:
        top.contour(x, y, v, levels=np.linspace(0.0, 1.0, 21)[1:-1], colors="tab:blue", linewidths=0.5, alpha=0.6)
    if result.drift is not None:
        step = max(1, int(np.ceil(max(len(x), len(y)) / arrows_per_axis)))
        xs, ys = np.meshgrid(x[::step], y[::step])
        hidden = ws.occupied[level, ::step, ::step]
        us = np.where(hidden, np.nan, result.drift.components[0, level, ::step, ::step])
        vs = np.where(hidden, np.nan, result.drift.components[1, level, ::step, ::step])
        if np.any(np.nan_to_num(np.hypot(us, vs)) > 0):
            top.quiver(xs, ys, us, vs, color="tab:green", alpha=0.75, width=0.003,
                       label=f"drift at z={grid.axis_centres()[2][level]:.0f} m")
    pts = result.path.points
    top.plot(pts[:, 0], pts[:, 1], color="tab:red", linewidth=2.0, label="path (ground track)")
    breaks = result.breakaway_points
    if len(breaks):
        top.plot(breaks[:, 0], breaks[:, 1], linestyle="none", marker="D", color="magenta", markeredgecolor="black",
                 markersize=7, label="breakaway points")
    finish_top_view(top, result.start, result.goal, top_view_title(result, title, prefix="3-D, "), extent)
    track, altitude, ground = altitude_profile(result)
    side.fill_between(track, grid.origin[2], ground, color="sienna", alpha=0.6, label="ground under the path")
    if result.envelope_m is not None:
        side.plot(track, altitude_profile(result, heights_m=result.envelope_m)[2], color="sienna", linestyle=":",
                  linewidth=1.2, label="slope envelope (climb limit)")
    if result.climb_limit is not None:
        side.set_title(f"climb limit {np.degrees(result.climb_limit.max_flight_path_angle_rad):.1f} degrees, steepest"
                       f" planned {np.degrees(result.steepest_flight_path_angle_rad()):.1f}", fontsize=9)
    side.plot(track, altitude, color="tab:red", linewidth=2.0, label="path altitude")
    if len(breaks) and result.multi is not None:  # at their distance along the ground track
        along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts[:, :2], axis=0).T))])
        side.plot(along[list(result.multi.plan.breakaway_indices)], breaks[:, 2], linestyle="none", marker="D",
                  color="magenta", markeredgecolor="black", markersize=6, label="breakaway points")
    side.axhline(grid.upper[2], color="grey", linestyle="--", linewidth=0.8, label="ceiling")
    side.set_xlim(0.0, max(float(track[-1]), 1e-6))
    side.set_ylim(grid.origin[2], grid.upper[2] + 0.05 * (grid.upper[2] - grid.origin[2]))
    side.set_xlabel("distance along the ground track (m)")
    side.set_ylabel("altitude (m)")
    side.legend(loc="upper right", fontsize=8, framealpha=0.8)
    out = Path(path)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
