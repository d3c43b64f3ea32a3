"""Zermelo's problem on a grid: the wind a vehicle can fly, its ground speeds, the goal cell, clear segments.

Wind = velocity of the air mass, the direction it moves TOWARD, m/s, ENU. Where ``|w| >= va`` the vehicle cannot
hold position (the problem is not controllable): :func:`prepare_wind` clips the wind magnitude to
``wind_clip_ratio * va`` there and reports how much of the free space that touched.
"""

from __future__ import annotations

import functools
import itertools
import logging
from typing import Any

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate

__all__ = ["zermelo_ground_speed", "workspace_parts", "goal_cell", "prepare_wind", "clear_for_offset",
           "segment_clear", "segment_shifts", "wind_note"]

_LOG = logging.getLogger(__name__)


def zermelo_ground_speed(wind: np.ndarray, direction: np.ndarray, airspeed_mps: float) -> np.ndarray:
    """Ground speed along unit ``direction`` through ``wind`` (both (..., 2)): ``w.e + sqrt(va^2 - |w x e|^2)``.

    Negative or NaN means the direction cannot be flown (wind stronger than the airspeed).
    """
    along = np.sum(wind * direction, axis=-1)
    cross = wind[..., 0] * direction[..., 1] - wind[..., 1] * direction[..., 0]
    disc = airspeed_mps**2 - cross**2
    return np.where(disc >= 0, along + np.sqrt(np.maximum(disc, 0.0)), np.nan)


def workspace_parts(workspace: Any, ndim: int = 2) -> tuple[GridSpec, np.ndarray]:
    """The grid and the free mask of an ``ndim``-D workspace (``.grid``, ``.free``), checked."""
    grid = workspace.grid
    free = np.asarray(workspace.free, dtype=bool)
    if grid.ndim != ndim:
        raise ValueError(f"this time-optimal solve needs a {ndim}-D workspace, got a {grid.ndim}-D one"
                         + (" (3-D: solve_time_optimal_3d)" if ndim == 2 and grid.ndim == 3 else ""))
    if free.shape != grid.shape:
        raise ValueError(f"workspace.free shape {free.shape} does not match grid {grid.shape}")
    return grid, free


def goal_cell(workspace: Any, grid: GridSpec, free: np.ndarray, goal: Any) -> tuple[int, int]:
    """The free cell (row, col) of the point ``goal``; ValueError naming it when outside or blocked."""
    g = np.asarray(goal, dtype=np.float64).reshape(-1)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise ValueError(f"goal must be a finite (x, y) point, got {goal!r}")
    if hasattr(workspace, "require_free"):
        workspace.require_free("goal", g)
    if not bool(grid.contains(g[None])[0]):
        raise ValueError(f"goal {tuple(g)} is outside the grid {grid.origin}..{grid.upper}")
    idx = grid.cell_index(g[None])[0]
    r = int(np.clip(idx[0], 0, grid.shape[0] - 1))
    c = int(np.clip(idx[1], 0, grid.shape[1] - 1))
    if not free[r, c]:
        raise ValueError(f"goal {tuple(g)} lies in an obstacle cell ({r}, {c})")
    return r, c


def prepare_wind(
    drift: DriftTemplate | None, grid: GridSpec, free: np.ndarray, va: float, clip_ratio: float
) -> tuple[np.ndarray, float, float, float]:
    """Wind (ndim, ...) on the grid with the magnitude clipped; (wind, max ratio, uncontrollable, clipped).

    On a 3-D grid a template without a vertical component has w = 0.
    """
    ndim = grid.ndim
    if drift is None:
        return np.zeros((ndim, *grid.shape)), 0.0, 0.0, 0.0
    if not isinstance(drift, DriftTemplate):
        raise ValueError(f"drift must be a DriftTemplate or None, got {type(drift).__name__}")
    comps = drift.on_grid(grid).components[:ndim]
    wind = np.zeros((ndim, *grid.shape))
    wind[: len(comps)] = comps
    speed = np.hypot(wind[0], wind[1]) if ndim == 2 else np.sqrt(np.sum(wind**2, axis=0))
    nfree = max(int(free.sum()), 1)
    ratio = speed / va
    max_ratio = float(ratio[free].max()) if free.any() else 0.0
    uncontrollable = float(np.count_nonzero((ratio >= 1.0) & free)) / nfree
    over = ratio > clip_ratio
    clipped = float(np.count_nonzero(over & free)) / nfree
    scale = np.where(over, clip_ratio / np.maximum(ratio, 1e-300), 1.0)
    return wind * scale, max_ratio, uncontrollable, clipped


@functools.lru_cache(maxsize=512)
def segment_shifts(offset: tuple[int, ...], samples_per_cell: int = 4) -> tuple[tuple[int, ...], ...]:
    """Array shifts (..., drow, dcol) of the cells a segment from a cell centre to centre + ``offset`` touches.

    ``offset`` in cells, world order (x, y[, z]). Sampled ``samples_per_cell`` times per cell of the longest axis;
    conservative: a sample on a cell border counts the cells on every side (no edge or corner cutting).
    """
    o = np.asarray(offset[::-1], dtype=np.float64)  # array order
    shifts = set()
    for t in np.linspace(0.0, 1.0, samples_per_cell * max(int(np.max(np.abs(o))), 1) + 1):
        for side in itertools.product((-1e-9, 1e-9), repeat=o.size):
            shifts.add(tuple(int(v) for v in np.floor(t * o + 0.5 + np.asarray(side))))
    return tuple(sorted(shifts))


def clear_for_offset(free: np.ndarray, *offset: int, samples_per_cell: int = 4) -> np.ndarray:
    """Boolean ``free.shape``: the segment from each cell to cell + ``offset`` (cells, x, y[, z]) stays free."""
    if len(offset) != free.ndim:
        raise ValueError(f"offset {offset} has {len(offset)} components for a {free.ndim}-D mask")
    pad = max(abs(int(v)) for v in offset) + 1
    padded = np.pad(free, pad, constant_values=False)
    ok = free.copy()
    for shift in segment_shifts(tuple(int(v) for v in offset), samples_per_cell):
        ok &= padded[tuple(slice(pad + d, pad + d + n) for d, n in zip(shift, free.shape))]
    return ok


def segment_clear(free: np.ndarray, rows: np.ndarray, cols: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """True where the straight segment from cell (rows, cols) to (rows+dy, cols+dx) stays in free cells."""
    ok = np.zeros(rows.shape, dtype=bool)
    if rows.size == 0:
        return ok
    code = (np.asarray(dx, dtype=np.int64) + 512) * 1024 + (np.asarray(dy, dtype=np.int64) + 512)
    for value in np.unique(code):
        sel = code == value
        ox, oy = int(value // 1024) - 512, int(value % 1024) - 512
        ok[sel] = clear_for_offset(free, ox, oy)[rows[sel], cols[sel]]
    return ok


def wind_note(uncontrollable: float, clipped: float, max_ratio: float, clip_ratio: float) -> str | None:
    """What :func:`prepare_wind` did to the wind, in words, logged once (None: nothing)."""
    if uncontrollable > 0:
        note = (f"not controllable: |wind| >= airspeed in {100 * uncontrollable:.1f}% of free cells"
                f" (max |w|/va = {max_ratio:.2f}); wind clipped to {clip_ratio:.2f} va")
        _LOG.warning("time-optimal: %s", note)
        return note
    if clipped > 0:
        note = f"wind clipped to {clip_ratio:.2f} va in {100 * clipped:.1f}% of free cells"
        _LOG.info("time-optimal: %s", note)
        return note
    return None
