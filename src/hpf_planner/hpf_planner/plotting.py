"""Figures like the paper's 7-12: obstacles, drift arrows, potential contours, the path, start and goal.

Uses matplotlib's Agg backend (no display needed). A figure's axes are about 640 pixels wide, so a map of more
than ``FIGURE_MAX_CELLS`` cells a side is drawn from a decimated field (:func:`figure_fields`): the potential
sampled at every ``step``-th cell centre (and the last), the obstacle masks pooled over ``step`` x ``step``
blocks (a block with a blocked cell is drawn blocked, so one-cell walls stay visible). Contours and images of a
1024^2 map cost a quarter of the full field's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .plan_3d import Plan3DResult
    from .planning import PlanResult

__all__ = ["plot_plan", "plan_figure", "plan_fields", "draw_plan_figure", "begin_plan_figure", "finish_plan_figure",
           "PlanFigure", "figure_fields", "FigureFields", "FIGURE_MAX_CELLS"]

#: Drift arrows per axis (subsampled grid).
ARROWS_PER_AXIS = 24
#: Most cells a side drawn; a larger map is decimated (module docstring).
FIGURE_MAX_CELLS = 1000


@dataclass(frozen=True, eq=False)
class FigureFields:
    """What a plan figure draws of its grid (2-D, array order: rows are y).

    Attributes
    ----------
    step : int
        Decimation step (1: the full field).
    x, y : ndarray
        Cell centres of the sampled columns and rows, m: every ``step``-th and the last.
    potential : numpy.ma.MaskedArray
        V at those centres, masked where that cell is blocked or in the clearance margin.
    occupied, margin : ndarray of bool
        Obstacles and margin cells pooled over ``step`` x ``step`` blocks (any cell of the block).
    extent : tuple of float
        ``(x0, x1, y0, y1)`` of the pooled images, m (the map's, or past it by the last partial block).
    """

    step: int
    x: np.ndarray
    y: np.ndarray
    potential: np.ma.MaskedArray
    occupied: np.ndarray
    margin: np.ndarray
    extent: tuple[float, float, float, float]


def figure_fields(x: np.ndarray, y: np.ndarray, potential: np.ndarray, occupied: np.ndarray, grown: np.ndarray,
                  *, max_cells: int = FIGURE_MAX_CELLS) -> FigureFields:
    """The fields of a figure from the full-resolution ones (centres ``x``, ``y``; arrays of shape (ny, nx)).

    ``grown`` is ``occupied`` with the clearance margin. ``step = ceil(max(nx, ny) / max_cells)``.
    """
    ny, nx = potential.shape
    step = max(1, int(math.ceil(max(nx, ny) / max_cells)))
    cols = _samples(nx, step)
    rows = _samples(ny, step)
    v = np.ma.masked_where(grown[np.ix_(rows, cols)], potential[np.ix_(rows, cols)])
    occ = _pooled(occupied, step)
    margin = _pooled(grown, step) & ~occ
    h_x = (x[-1] - x[0]) / (nx - 1) if nx > 1 else 1.0
    h_y = (y[-1] - y[0]) / (ny - 1) if ny > 1 else 1.0
    x0, y0 = x[0] - 0.5 * h_x, y[0] - 0.5 * h_y
    extent = (float(x0), float(x0 + occ.shape[1] * step * h_x), float(y0), float(y0 + occ.shape[0] * step * h_y))
    return FigureFields(step, x[cols], y[rows], v, occ, margin, extent)


def _samples(n: int, step: int) -> np.ndarray:
    """Every ``step``-th index of ``n`` and the last."""
    idx = np.arange(0, n, step)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def _pooled(mask: np.ndarray, step: int) -> np.ndarray:
    """``mask`` reduced by "any" over ``step`` x ``step`` blocks (the last partial block padded with False)."""
    if step == 1:
        return mask
    ny, nx = mask.shape
    by, bx = -(-ny // step), -(-nx // step)
    padded = np.zeros((by * step, bx * step), dtype=bool)
    padded[:ny, :nx] = mask
    return np.asarray(padded.reshape(by, step, bx, step).any(axis=(1, 3)))


@dataclass(frozen=True, eq=False)
class PlanFigure:
    """Everything ``plan.png`` draws of a 2-D plan, as plain arrays and strings.

    Picklable: another process can draw it (:mod:`hpf_planner.figure_worker`).

    Attributes
    ----------
    fields : FigureFields
        Potential contours and the obstacle and margin images.
    arrows : tuple of ndarray or None
        ``(x, y, u, v)`` of the drift arrows (NaN under obstacles); None where there is no drift to draw.
    lines : tuple of (ndarray, str, str)
        The path pieces: points (k, 2), colour, legend label.
    breakaway_points : ndarray
        (k, 2), drawn as diamonds (none for one template).
    start, goal : ndarray
        World points.
    title : str
        The axes' title.
    extent : tuple of float
        ``(x0, x1, y0, y1)`` of the axes, m: the map's.
    """

    fields: FigureFields
    arrows: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None
    lines: tuple[tuple[np.ndarray, str, str], ...]
    breakaway_points: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    title: str
    extent: tuple[float, float, float, float]


#: Colours of the stitched plan's pieces, by template index.
TEMPLATE_COLOURS = ("tab:red", "tab:purple", "tab:green", "tab:orange", "tab:brown", "tab:pink")


def plan_fields(workspace: Any, potential: np.ndarray) -> FigureFields:
    """:func:`plan_figure`'s fields of a 2-D plan without a clearance margin on ``workspace``, V = ``potential``.

    Known once the policy is solved, before its path: ``hpf-plan`` sends them to the figure worker then
    (:meth:`~hpf_planner.figure_worker.FigureWorker.begin`), and gives them to :func:`plan_figure` after the plan.
    """
    x, y = workspace.grid.axis_centres()[:2]
    return figure_fields(x, y, potential, workspace.occupied, workspace.occupied)


def plan_figure(result: "PlanResult", *, title: str | None = None, fields: FigureFields | None = None) -> PlanFigure:
    """What ``plan.png`` draws of a 2-D plan (or of the start's level of a plan on a 3-D grid).

    ``fields``: :func:`plan_fields` of the plan's workspace and potential, already made (else made here).
    """
    from .plot_parts import top_view_title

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
    shown = figure_fields(x, y, v, occ, grown) if fields is None else fields
    step = max(1, int(np.ceil(max(len(x), len(y)) / ARROWS_PER_AXIS)))
    xs, ys = np.meshgrid(x[::step], y[::step])
    hidden = occ[::step, ::step]
    us = np.where(hidden, np.nan, comps[0][::step, ::step])
    vs = np.where(hidden, np.nan, comps[1][::step, ::step])
    arrows = (xs, ys, us, vs) if np.any(np.nan_to_num(np.hypot(us, vs)) > 0) else None
    if result.multi is None:
        lines: tuple[tuple[np.ndarray, str, str], ...] = ((np.asarray(result.path.points), "tab:red", "path"),)
        bp = np.zeros((0, 2))
    else:  # the stitched sec. IV plan, one colour per template, and its breakaway points
        plan = result.multi.plan
        lines = tuple((np.asarray(plan.points[seg.start_index: seg.end_index + 1]),
                       TEMPLATE_COLOURS[seg.template % len(TEMPLATE_COLOURS)], f"template {seg.template}")
                      for seg in plan.segments)
        bp = np.asarray(plan.breakaway_points)
    return PlanFigure(shown, arrows, lines, bp, np.asarray(result.start), np.asarray(result.goal),
                      top_view_title(result, title), (float(extent[0]), float(extent[1]), float(extent[2]),
                                                      float(extent[3])))


def draw_plan_figure(figure: PlanFigure, path: str | Path) -> Path:
    """Write ``figure`` as a PNG (matplotlib's Agg backend): :func:`begin_plan_figure`, :func:`finish_plan_figure`."""
    return finish_plan_figure(begin_plan_figure(figure.fields), figure, path)


def begin_plan_figure(shown: FigureFields) -> tuple[Any, Any]:
    """The first part of a plan figure, ``(figure, axes)``: the obstacle and margin images and the contours of V.

    What depends on the policy alone (the path, arrows and title follow in :func:`finish_plan_figure`), so the
    figure worker can draw it while the plan is completed; the same calls in the same order as one draw.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 7.0), dpi=110)
    if np.any(shown.occupied):  # an empty (all-NaN) image draws nothing
        ax.imshow(np.where(shown.occupied, 1.0, np.nan), origin="lower", extent=shown.extent, cmap="Greys", vmin=0,
                  vmax=1.2, interpolation="nearest")
    if np.any(shown.margin):
        ax.imshow(np.where(shown.margin, 0.35, np.nan), origin="lower", extent=shown.extent, cmap="Greys", vmin=0,
                  vmax=1.2, interpolation="nearest")
    levels = np.linspace(0.0, 1.0, 21)[1:-1]
    ax.contour(shown.x, shown.y, shown.potential, levels=levels, colors="tab:blue", linewidths=0.6, alpha=0.7)
    return fig, ax


def finish_plan_figure(begun: tuple[Any, Any], figure: PlanFigure, path: str | Path) -> Path:
    """Draw the rest of ``figure`` on ``begun`` (the :func:`begin_plan_figure` of its fields), write the PNG, close it.

    The arrows, the path, the breakaway points, start, goal and the title; ``figure.fields`` is not read.
    """
    import matplotlib.pyplot as plt

    from .plot_parts import finish_top_view

    fig, ax = begun
    try:
        if figure.arrows is not None:
            ax.quiver(*figure.arrows, color="tab:green", alpha=0.75, width=0.003, label="drift (toward)")
        for points, colour, label in figure.lines:
            ax.plot(points[:, 0], points[:, 1], color=colour, linewidth=2.0, label=label)
        bp = figure.breakaway_points
        if len(bp):
            ax.plot(bp[:, 0], bp[:, 1], "D", color="k", markersize=7, label="breakaway point", zorder=6)
        finish_top_view(ax, figure.start, figure.goal, figure.title, figure.extent)
        out = Path(path)
        fig.savefig(out, bbox_inches="tight")
        return out
    finally:
        plt.close(fig)


def plot_plan(result: "PlanResult | Plan3DResult", path: str | Path, *, title: str | None = None) -> Path:
    """Write a PNG of a plan (2-D, or the start's level of a 3-D plan; a 3-D plan of :mod:`.plan_3d` as there)."""
    from .plan_3d import Plan3DResult

    if isinstance(result, Plan3DResult):
        from .plotting_3d import plot_plan_3d

        return plot_plan_3d(result, path, arrows_per_axis=ARROWS_PER_AXIS, title=title)
    return draw_plan_figure(plan_figure(result, title=title), path)
