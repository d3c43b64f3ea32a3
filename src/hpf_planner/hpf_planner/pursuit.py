"""Pure pursuit of a planned path as a guidance field, and the launch from the potential's source.

Why the launch needs it. The harmonic potential has its source (V = 1) at the start cell, so
around the start every direction is a field line: ``-grad V`` fans out radially. The planned
path leaves along the best of the launch rays (``navigation.integrate_path``), but a vehicle
that takes off with another heading, or that needs a turn radius to come round, flies the
field line its heading picks and never meets the planned path again (on the paper's figure-7
vortex it crossed the vortex centre instead of riding the flow round the south-east side).
:func:`launch_guidance` therefore replaces the fan, within ``radius_m`` of the path's start, by
pure pursuit of the planned path; beyond that radius the field is unchanged, and the vehicle,
brought onto the planned path, follows the field line the path is.

Pure pursuit (vectorised): the path is resampled every cell; each cell centre finds its
nearest path point with a KD-tree (``scipy.spatial.cKDTree``) and points at the path point
``lookahead_m`` further along (clamped at the end). The carrot is limited by line of sight:
for cells within one look-ahead of the path it is the farthest path point, up to the
look-ahead, whose straight segment from the cell crosses no obstacle cell (sampled every
h/2; at least the next path point), so the chord does not cut the corner a path grazes.
Obstacle cells get a zero direction.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .guidance import GuidanceField
from .navigation import clamp_into_free
from .workspace import Workspace

__all__ = ["resample", "pursuit_directions", "pure_pursuit_field", "launch_guidance", "LAUNCH_RADIUS_M",
           "LAUNCH_LOOKAHEAD_M"]

#: Default launch radius: two turn radii of a 15 m/s fixed-wing banking 30 deg (v^2 / (g tan 30) = 39.7 m).
LAUNCH_RADIUS_M = 80.0
#: Default pure-pursuit look-ahead of the launch: one turn radius.
LAUNCH_LOOKAHEAD_M = 40.0


def resample(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` along a 2-D polyline (ends kept) and their arc lengths."""
    p = np.asarray(points, dtype=np.float64)[:, :2]
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    p = p[np.r_[True, seg > 1e-9]]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    n = max(int(np.ceil(s[-1] / spacing)), 1) + 1
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], axis=1), t


def _check_path(points: np.ndarray, lookahead_m: float) -> np.ndarray:
    if not (np.isfinite(lookahead_m) and lookahead_m > 0):
        raise ValueError(f"lookahead_m must be finite and > 0, got {lookahead_m}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] < 2 or pts.shape[1] < 2 or not np.all(np.isfinite(pts)):
        raise ValueError(f"path must be (n >= 2, 2) finite points, got shape {pts.shape}")
    return pts


def pursuit_directions(path: np.ndarray, ws: Workspace, cells: np.ndarray, lookahead_m: float) -> tuple[
        np.ndarray, np.ndarray, np.ndarray]:
    """Unit pursuit directions at world points ``cells`` (m, 2) toward a path resampled every cell.

    Returns (directions (m, 2), distance to the nearest path point (m,), its index in ``path``).
    ``path`` must already be resampled every ``ws.grid.resolution_m`` (:func:`resample`).
    """
    grid = ws.grid
    h = grid.resolution_m
    dist, idx = cKDTree(path).query(cells)
    idx = np.asarray(idx, dtype=np.int64)
    k_max = max(int(np.ceil(lookahead_m / h)), 1)
    last = path.shape[0] - 1
    ahead = np.minimum(idx + k_max, last)
    near = np.flatnonzero(dist <= lookahead_m)
    if np.any(ws.occupied) and near.size:
        ny, nx = grid.shape
        best = np.minimum(idx[near] + 1, last)
        for k in range(2, k_max + 1):
            target = np.minimum(idx[near] + k, last)
            seg = path[target] - cells[near]
            n_s = int(np.ceil(np.max(np.linalg.norm(seg, axis=1)) / (0.5 * h))) + 1
            frac = np.linspace(0.0, 1.0, n_s)
            samples = cells[near, None, :] + frac[None, :, None] * seg[:, None, :]
            rc = grid.cell_index(samples.reshape(-1, 2)).reshape(near.size, n_s, 2)
            inside = (rc[..., 0] >= 0) & (rc[..., 0] < ny) & (rc[..., 1] >= 0) & (rc[..., 1] < nx)
            blocked = ~inside
            blocked[inside] = ws.occupied[rc[..., 0][inside], rc[..., 1][inside]]
            best = np.where(~np.any(blocked, axis=1), target, best)
        ahead[near] = best
    vec = path[ahead] - cells
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    return np.where(norm > 1e-9, vec / np.maximum(norm, 1e-9), 0.0), dist, idx


def pure_pursuit_field(points: np.ndarray, ws: Workspace, lookahead_m: float) -> GuidanceField:
    """A guidance field on ``ws.grid`` whose direction at every cell pursues the path ``lookahead_m`` ahead.

    Parameters
    ----------
    points : ndarray
        (n, 2) planned path, start to goal, world metres.
    ws : Workspace
        Grid (2-D) and obstacles of the plan.
    lookahead_m : float
        Look-ahead distance along the path, m (> 0).

    The potential stored with the field is the remaining path length from the nearest point
    plus the distance to it (the controller does not use it).
    """
    if ws.grid.ndim != 2:
        raise ValueError(f"pure pursuit is 2-D, got a {ws.grid.ndim}-D grid")
    pts = _check_path(points, lookahead_m)
    grid = ws.grid
    path, s = resample(pts, grid.resolution_m)
    x, y = grid.cell_centres()
    cells = np.stack([x.ravel(), y.ravel()], axis=1)
    unit, dist, idx = pursuit_directions(path, ws, cells, lookahead_m)
    unit[ws.occupied.ravel()] = 0.0
    potential = (s[-1] - s[idx] + dist).reshape(grid.shape)
    return GuidanceField(grid, potential, unit.T.reshape(2, *grid.shape))


def launch_guidance(field: GuidanceField, ws: Workspace, path: np.ndarray, *, radius_m: float = LAUNCH_RADIUS_M,
                    lookahead_m: float = LAUNCH_LOOKAHEAD_M) -> GuidanceField:
    """``field`` with pure pursuit of ``path`` near the path's start (the potential's source).

    Within ``0.7 radius_m`` of ``path[0]`` the direction is the pursuit direction; between
    ``0.7 radius_m`` and ``radius_m`` it blends linearly into the field's own; beyond, and in
    cells where the field is zero (obstacles, cut-off cells, the goal), it is the field's.
    Components into blocked neighbours are removed as in :func:`navigation.guidance_field`.
    ``radius_m`` 0 returns ``field`` itself. 2-D grids only (3-D fields are returned unchanged).
    """
    if not (np.isfinite(radius_m) and radius_m >= 0):
        raise ValueError(f"radius_m must be finite and >= 0, got {radius_m}")
    pts = _check_path(path, lookahead_m)
    grid = field.grid
    if radius_m == 0 or grid.ndim != 2:
        return field
    if ws.grid != grid:
        raise ValueError("workspace grid does not match the guidance field's grid")
    x, y = grid.cell_centres()
    centres = np.stack([x.ravel(), y.ravel()], axis=1)
    r = np.linalg.norm(centres - pts[0, :2], axis=1)
    old = field.direction.reshape(2, -1).T
    live = np.linalg.norm(old, axis=1) > 0
    sel = np.flatnonzero((r < radius_m) & live)
    if sel.size == 0:
        return field
    h = grid.resolution_m
    dense, _ = resample(pts, h)
    # the part of the path that can be nearest to (or the carrot of) a cell of the launch disc
    out = np.flatnonzero(np.linalg.norm(dense - pts[0, :2], axis=1) > radius_m + lookahead_m)
    end = int(out[0]) if out.size else dense.shape[0] - 1
    dense = dense[: max(end + 1, 2)]
    unit, _, _ = pursuit_directions(dense, ws, centres[sel], lookahead_m)
    w = np.clip((radius_m - r[sel]) / (0.3 * radius_m), 0.0, 1.0)[:, None]
    mixed = w * unit + (1.0 - w) * old[sel]
    norm = np.linalg.norm(mixed, axis=1, keepdims=True)
    new = old.copy()
    new[sel] = np.where(norm > 1e-9, mixed / np.maximum(norm, 1e-9), old[sel])
    clamped = clamp_into_free(new.T.reshape(2, *grid.shape), ws.free & live.reshape(grid.shape)).reshape(2, -1).T
    keep = np.linalg.norm(clamped[sel], axis=1) > 0  # a pursuit straight into a blocked corner keeps the field's
    new[sel] = np.where(keep[:, None], clamped[sel], old[sel])
    direction = new.T.reshape(2, *grid.shape)
    return GuidanceField(grid, field.potential, direction, field.valid_from_s, field.template_index, field.goal_cell)
