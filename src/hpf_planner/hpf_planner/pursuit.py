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
Obstacle cells get a zero direction. Only segments that could touch an obstacle are sampled:
one whose two ends are farther from every blocked cell (and the map edge) than it is long in
sum (a Euclidean distance transform of the blocked cells around the path) lies in free cells
and passes the sampled test, so it is clear without sampling.
"""

from __future__ import annotations

import math

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.workspace import Workspace
from scipy import ndimage
from scipy.spatial import cKDTree

from .navigation import MAP_CACHE, clamp_into_free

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
        room = _Clearance(ws, np.vstack([cells[near], path]), reach_m=float(dist[near].max()) + lookahead_m + h)
        from_cell, from_path = room.at(cells[near]), room.at(path)
        best = np.minimum(idx[near] + 1, last)
        todo = np.arange(near.size)  # the carrot is the FARTHEST clear one: from the look-ahead back, first found
        for k in range(k_max, 1, -1):
            if todo.size == 0:
                break
            target = np.minimum(idx[near[todo]] + k, last)
            seg = path[target] - cells[near[todo]]
            length = np.linalg.norm(seg, axis=1)
            # two balls free of blocked cells round the ends that together span the segment: clear
            check = np.flatnonzero(from_cell[todo] + from_path[target] <= length)
            clear = np.ones(todo.size, dtype=bool)
            if check.size:  # sampled at the spacing of the longest segment of this k over every near cell
                n_s = int(np.ceil(_longest(path, cells[near], idx[near], k, last) / (0.5 * h))) + 1
                clear[check] = room.segments_free(cells[near[todo[check]]], seg[check], from_cell[todo[check]],
                                                  from_path[target[check]], n_s)
            best[todo[clear]] = target[clear]
            todo = todo[~clear]
        ahead[near] = best
    vec = path[ahead] - cells
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    return np.where(norm > 1e-9, vec / np.maximum(norm, 1e-9), 0.0), dist, idx


def _longest(path: np.ndarray, cells: np.ndarray, idx: np.ndarray, k: int, last: int) -> float:
    """The longest segment from ``cells`` to their path point ``k`` ahead (the sample spacing of that k)."""
    return float(np.max(np.linalg.norm(path[np.minimum(idx + k, last)] - cells, axis=1)))


class _Clearance:
    """Lower bounds on the distance from points to any point of a blocked cell (an obstacle, or beyond the map).

    The Euclidean distance transform runs on the whole map (kept for the next plans on the same map), or on a
    large map on the box round ``points`` widened by ``reach_m`` (a blocked cell farther out cannot matter to a
    segment shorter than that; a bound from fewer blocked cells, never below the whole map's, so both show the
    same segments clear: the sampled rule decides the rest); a point's bound is its cell's
    centre distance less the half diagonals of its own and the blocked cell, so it holds anywhere in
    the cell. Zero or less: no claim.
    """

    #: Bisections of a segment whose ends' balls do not span it, before its samples are tested.
    LEVELS = 3

    #: Maps of at most this many cells get the transform of the whole map, kept for the next plans on the same map
    #: (``navigation.MAP_CACHE``; float64, 8 bytes a cell); larger ones that of the box round the points.
    WHOLE_MAP_CELLS = 1 << 22

    def __init__(self, ws: Workspace, points: np.ndarray, reach_m: float) -> None:
        grid = ws.grid
        self.ws = ws
        self.h = grid.resolution_m
        if ws.occupied.size <= self.WHOLE_MAP_CELLS:
            # the whole map with a ring of blocked cells round it (beyond the map: blocked): the distances to every
            # blocked cell, a bound at least as tight as the box's (whose blocked cells are only those in the box)
            self.lo = np.array([-1, -1])
            self.dist = MAP_CACHE.get(ws, ("clearance",), lambda: _clearance(ws))
            return
        rc = grid.cell_index(points)
        pad = int(math.ceil(reach_m / self.h)) + 2
        self.lo = rc.min(axis=0) - pad
        hi = rc.max(axis=0) + pad + 1
        shape = np.asarray(grid.shape)
        blocked = np.ones(tuple(hi - self.lo), dtype=bool)  # beyond the map: blocked
        src_lo, src_hi = np.maximum(self.lo, 0), np.minimum(hi, shape)
        dst = tuple(slice(a - b, c - b) for a, b, c in zip(src_lo, self.lo, src_hi))
        blocked[dst] = ws.occupied[tuple(slice(a, c) for a, c in zip(src_lo, src_hi))]
        self.dist = ndimage.distance_transform_edt(~blocked, sampling=self.h) - math.sqrt(2.0) * self.h

    def at(self, points: np.ndarray) -> np.ndarray:
        """The bound at world points (m, 2); -inf outside the box."""
        rc = self.ws.grid.cell_index(points) - self.lo
        ok = np.all((rc >= 0) & (rc < self.dist.shape), axis=1)
        out = np.full(points.shape[0], -np.inf)
        out[ok] = self.dist[rc[ok, 0], rc[ok, 1]]
        return out

    def segments_free(self, starts: np.ndarray, seg: np.ndarray, r_start: np.ndarray, r_end: np.ndarray,
                      samples: int) -> np.ndarray:
        """Whether each of ``samples`` evenly spaced points of the segments ``starts -> starts + seg`` is free.

        A segment whose bisection points' balls span each of its pieces is free (its samples too); the
        others are sampled.
        """
        length = np.linalg.norm(seg, axis=1)
        open_ = np.arange(starts.shape[0])  # segments not shown free yet
        r = np.stack([r_start, r_end], axis=1)  # bounds at the fractions 0, 1/2^level, ..., 1 of each open one
        for _ in range(self.LEVELS):
            pieces = r.shape[1] - 1
            mids = (2 * np.arange(pieces) + 1) / (2 * pieces)
            pts = starts[open_, None, :] + mids[None, :, None] * seg[open_, None, :]
            r_mid = self.at(pts.reshape(-1, 2)).reshape(open_.size, pieces)
            both = np.empty((open_.size, 2 * pieces + 1))
            both[:, 0::2], both[:, 1::2] = r, r_mid
            spanned = np.all(both[:, :-1] + both[:, 1:] > (length[open_] / (2 * pieces))[:, None], axis=1)
            open_, r = open_[~spanned], both[~spanned]
            if open_.size == 0:
                break
        known = np.ones(starts.shape[0], dtype=bool)
        known[open_] = False
        free = np.ones(starts.shape[0], dtype=bool)
        todo = np.flatnonzero(~known)
        if todo.size:
            free[todo] = _segments_free(self.ws, starts[todo], seg[todo], samples)
        return free


def _clearance(ws: Workspace) -> np.ndarray:
    """:class:`_Clearance`'s bound on the whole map padded by one blocked cell (array index + 1)."""
    blocked = np.pad(ws.occupied, 1, constant_values=True)
    h = ws.grid.resolution_m
    return ndimage.distance_transform_edt(~blocked, sampling=h) - math.sqrt(2.0) * h


def _segments_free(ws: Workspace, starts: np.ndarray, seg: np.ndarray, n_s: int) -> np.ndarray:
    """Whether each of ``n_s`` evenly spaced points of the segments ``starts -> starts + seg`` is in a free cell.

    Every eighth point first: a segment with one of those in a blocked cell is blocked without the rest.
    """
    frac = np.linspace(0.0, 1.0, n_s)
    free = _samples_free(ws, starts, seg, frac[::8])
    rest = np.flatnonzero(free)
    if rest.size and n_s > 1:
        free[rest] = _samples_free(ws, starts[rest], seg[rest], np.delete(frac, np.s_[::8]))
    return free


def _samples_free(ws: Workspace, starts: np.ndarray, seg: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Whether the points ``starts + f seg`` for every f of ``frac`` all lie in free cells of the map."""
    grid = ws.grid
    ny, nx = grid.shape
    samples = starts[:, None, :] + frac[None, :, None] * seg[:, None, :]
    rc = grid.cell_index(samples.reshape(-1, 2)).reshape(starts.shape[0], frac.size, 2)
    inside = (rc[..., 0] >= 0) & (rc[..., 0] < ny) & (rc[..., 1] >= 0) & (rc[..., 1] < nx)
    blocked = ~inside
    blocked[inside] = ws.occupied[rc[..., 0][inside], rc[..., 1][inside]]
    return ~np.any(blocked, axis=1)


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
    h = grid.resolution_m
    # the launch disc's bounding box with a margin of one cell (the wall test looks at the neighbours)
    lo = np.maximum(grid.cell_index((pts[0, :2] - radius_m)[None])[0] - 1, 0)
    hi = np.minimum(grid.cell_index((pts[0, :2] + radius_m)[None])[0] + 2, np.asarray(grid.shape))
    if np.any(hi <= lo):
        return field
    box = (slice(int(lo[0]), int(hi[0])), slice(int(lo[1]), int(hi[1])))
    xs, ys = (axis[part] for axis, part in zip(grid.axis_centres(), box[::-1]))
    centres = np.stack([np.tile(xs, ys.size), np.repeat(ys, xs.size)], axis=1)  # the box's cells, row-major
    r = np.linalg.norm(centres - pts[0, :2], axis=1)
    old = np.stack([field.direction[0][box].ravel(), field.direction[1][box].ravel()], axis=1)
    live = np.linalg.norm(old, axis=1) > 0
    sel = np.flatnonzero((r < radius_m) & live)
    if sel.size == 0:
        return field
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
    shape = (box[0].stop - box[0].start, box[1].stop - box[1].start)
    mask = ws.free[box] & live.reshape(shape)
    # the box's border cells are never in the disc: the wall test of every disc cell sees its real neighbours
    clamped = clamp_into_free(new.T.reshape(2, *shape), mask).reshape(2, -1).T
    keep = np.linalg.norm(clamped[sel], axis=1) > 0  # a pursuit straight into a blocked corner keeps the field's
    direction = field.direction.copy()
    for k in range(2):
        part = direction[k][box].ravel()
        part[sel] = np.where(keep, clamped[sel, k], old[sel, k])
        direction[k][box] = part.reshape(shape)
    return GuidanceField(grid, field.potential, direction, field.valid_from_s, field.template_index, field.goal_cell)
