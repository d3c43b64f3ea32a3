"""Minimum flight time on the 8- or 16-connected grid graph with exact Zermelo edge times (Dijkstra).

The current-aware grid search of the seed paper's reference [8] (scipy's compiled Dijkstra), and the estimate
``T0`` whose ``exp(-T0/eps)`` scales the Varadhan solve (:mod:`.varadhan`) into float64's range.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from scipy.sparse.csgraph import dijkstra

from .zermelo import clear_for_offset, goal_cell, prepare_wind, workspace_parts, zermelo_ground_speed

__all__ = ["GridSearchResult", "zermelo_grid_search", "edge_graph", "OFFSETS_8", "OFFSETS_16"]

#: Offsets of the 8- and 16-connected grid graphs, (dx, dy) in cells.
OFFSETS_8 = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)]
OFFSETS_16 = OFFSETS_8 + [(2, 1), (-2, -1), (2, -1), (-2, 1), (1, 2), (-1, -2), (1, -2), (-1, 2)]


@dataclass(frozen=True, eq=False)
class GridSearchResult:
    """Result of :func:`zermelo_grid_search`: exact Zermelo edge times on a grid graph.

    Attributes
    ----------
    travel_time_s : ndarray
        Shortest flight time from each cell to the goal, s (inf in obstacles / unreachable).
    predecessor : ndarray
        Flat index of the next cell towards the goal (-9999 at the goal and unreachable cells).
    connectivity : int
        8 or 16.
    seconds : float
        Wall time (graph build + Dijkstra), s.
    goal_index : tuple of int
        Array index of the goal cell.
    """

    travel_time_s: np.ndarray
    predecessor: np.ndarray
    connectivity: int
    seconds: float
    goal_index: tuple[int, ...]

    def path_indices(self, start_index: tuple[int, int]) -> np.ndarray:
        """Cells (k, 2) in array order (row, col) from ``start_index`` to the goal; empty if unreachable."""
        ny, nx = self.travel_time_s.shape
        flat = int(start_index[0]) * nx + int(start_index[1])
        if not np.isfinite(self.travel_time_s.flat[flat]):
            return np.zeros((0, 2), dtype=np.int64)
        out = [flat]
        goal = self.goal_index[0] * nx + self.goal_index[1]
        while out[-1] != goal and len(out) <= ny * nx:
            out.append(int(self.predecessor[out[-1]]))
        arr = np.asarray(out, dtype=np.int64)
        return np.stack([arr // nx, arr % nx], axis=1)


def zermelo_grid_search(
    workspace: Any,
    drift: DriftTemplate | None,
    goal: Any,
    *,
    airspeed_mps: float = 15.0,
    connectivity: int = 16,
    wind_clip_ratio: float = 0.95,
) -> GridSearchResult:
    """Minimum flight time to ``goal`` on the 8- or 16-connected grid graph (Dijkstra).

    Edge time from cell a to b (displacement d, length L, unit e): ``L/2 (1/gs_a + 1/gs_b)``
    with the Zermelo ground speed ``gs = w.e + sqrt(va^2 - |w x e|^2)`` (exact for a wind
    constant on each half edge). Edges whose segment touches an obstacle are removed. This is
    the current-aware grid search of the seed paper's reference [8] (scipy's compiled
    Dijkstra), and the log-domain scaling of :func:`solve_time_optimal`.
    """
    t0 = time.perf_counter()
    grid, free = workspace_parts(workspace)
    if connectivity not in (8, 16):
        raise ValueError(f"connectivity must be 8 or 16, got {connectivity!r}")
    if not (np.isfinite(airspeed_mps) and airspeed_mps > 0):
        raise ValueError(f"airspeed_mps must be finite and > 0, got {airspeed_mps!r}")
    goal_rc = goal_cell(workspace, grid, free, goal)
    wind, _, _, _ = prepare_wind(drift, grid, free, float(airspeed_mps), wind_clip_ratio)
    times = edge_graph(grid, free, wind, float(airspeed_mps), OFFSETS_16 if connectivity == 16 else OFFSETS_8)
    ny, nx = grid.shape
    goal_flat = goal_rc[0] * nx + goal_rc[1]
    # dist from the goal in the transposed graph = time from each cell TO the goal
    dist, pred = dijkstra(times.T.tocsr(), directed=True, indices=goal_flat, return_predecessors=True)
    return GridSearchResult(
        travel_time_s=dist.reshape(grid.shape),
        predecessor=pred,
        connectivity=connectivity,
        seconds=time.perf_counter() - t0,
        goal_index=goal_rc,
    )


def edge_graph(
    grid: GridSpec, free: np.ndarray, wind: np.ndarray, va: float, offsets: list[tuple[int, int]]
) -> sp.csr_matrix:
    """Edge flight times (s) of the grid graph with ``offsets``: ``L/2 (1/gs_a + 1/gs_b)`` over clear segments.

    A sparse (cells x cells) matrix, row = from, column = to; an edge whose segment touches an obstacle, or that
    cannot be flown at either end (ground speed <= 0), is left out.
    """
    ny, nx = grid.shape
    dxm, dym = grid.spacing_m[0], grid.spacing_m[1]
    rows, cols = np.nonzero(free)
    src_all, dst_all, w_all = [], [], []
    for ox, oy in offsets:
        r2, c2 = rows + oy, cols + ox
        ok = (r2 >= 0) & (r2 < ny) & (c2 >= 0) & (c2 < nx)
        r1, c1, r2, c2 = rows[ok], cols[ok], r2[ok], c2[ok]
        clear = clear_for_offset(free, ox, oy)[r1, c1]
        r1, c1, r2, c2 = r1[clear], c1[clear], r2[clear], c2[clear]
        d = np.array([ox * dxm, oy * dym])
        length = float(np.hypot(*d))
        e = d / length
        gs_a = zermelo_ground_speed(np.stack([wind[0, r1, c1], wind[1, r1, c1]], axis=-1), e, va)
        gs_b = zermelo_ground_speed(np.stack([wind[0, r2, c2], wind[1, r2, c2]], axis=-1), e, va)
        t = 0.5 * length * (1.0 / gs_a + 1.0 / gs_b)
        good = np.isfinite(t) & (gs_a > 0) & (gs_b > 0)
        src_all.append(r1[good] * nx + c1[good])
        dst_all.append(r2[good] * nx + c2[good])
        w_all.append(t[good])
    src = np.concatenate(src_all)
    dst = np.concatenate(dst_all)
    wts = np.concatenate(w_all)
    return sp.csr_matrix((wts, (src, dst)), shape=(ny * nx, ny * nx))
