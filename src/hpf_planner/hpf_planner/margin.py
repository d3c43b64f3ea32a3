"""Clearance margin: obstacles grown by an inflation radius for the solve, and guidance back out of the margin.

The harmonic field's streamlines run along obstacle faces and round their corners at any
distance, and the one that meets a face head-on splits there at a right angle. A fixed-wing
turns on a radius (15 m/s at the 0.7 rad bank limit: 27 m in still air, more over the ground in
a tailwind), so it can follow such a turn only with room to spare. As Nav2's inflation layer
does for a footprint, the planner can therefore solve on the workspace with every obstacle and
the map edge grown by ``radius_m`` (:func:`grow`): the field's walls, and every planned path,
keep at least that distance from the real ones. Near the goal the margin is relaxed just enough
that a goal close to a wall stays reachable; a start inside the margin is moved to the nearest
planned cell (:func:`plan_workspace`), and where the margin closes every route the radius is
halved until one opens (down to 0, the paper's field).

The margin's cells (free on the map, blocked for the solve) are not left without guidance:
:func:`extend_into_margin` gives each the direction of its geodesically nearest guided cell,
turned toward that cell in proportion to the cell's depth in the margin, so a vehicle that
overshoots a turn into the margin is led back out, never deeper toward the wall it came from.
The solve's guarantees hold on the grown workspace; the extension adds a potential that
rises with the distance from the guided cells, so the margin has no local minima either.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from hpf_common.guidance import GuidanceField
from hpf_common.workspace import Workspace
from scipy import ndimage
from scipy.sparse import csgraph

from .navigation import clamp_into_free

__all__ = ["MarginPlan", "grow", "plan_workspace", "extend_into_margin", "free_graph"]

#: Rise of the margin's potential per metre of distance from the nearest guided cell (V is in [0, 1]).
MARGIN_POTENTIAL_SLOPE = 1e-7


def _cell_m(ws: Workspace) -> float:
    """The thinnest cell size, m (the cell of a cubic grid; layers of another thickness: the thinner axis)."""
    return float(min(ws.spacing_m))


def _check_radius(radius_m: float) -> float:
    r = float(radius_m)
    if not (np.isfinite(r) and r >= 0):
        raise ValueError(f"inflation radius must be finite and >= 0 m, got {radius_m!r}")
    return r


def grow(ws: Workspace, radius_m: float, keep: tuple = ()) -> Workspace:
    """``ws`` with every free cell closer than ``radius_m`` to an obstacle or the map edge blocked.

    A point of ``keep`` (the goal) whose cell lies in the margin keeps free the cells within the
    geodesic distance (through the map's free cells, :func:`free_graph`) from it to the nearest
    cell clear of the margin, plus a cell: the least that joins it to the free space beyond, in a
    corner too. Real obstacles stay obstacles. ``radius_m`` 0 returns ``ws``.
    """
    r = _check_radius(radius_m)
    if r == 0:
        return ws
    clearance = ws.clearance_m()
    band = ws.free & (clearance < r)
    graph = None
    for point in keep:
        cell = ws.require_free("kept point", point)
        if not band[cell]:
            continue
        if graph is None:
            graph = free_graph(ws)
        dist = csgraph.dijkstra(graph, directed=False, indices=int(np.ravel_multi_index(cell, ws.grid.shape)))
        clear = (ws.free & ~band).ravel() & np.isfinite(dist)
        if np.any(clear):  # else the margin covers its whole region: nothing to join it to
            band &= ~(dist <= dist[clear].min() + _cell_m(ws)).reshape(ws.grid.shape)
    return Workspace(ws.grid, ws.occupied | band)


@functools.lru_cache(maxsize=4)
def free_graph(ws: Workspace) -> sp.csr_matrix:
    """Undirected graph of the free cells, every neighbour (axis and diagonal) joined at its distance, m.

    A diagonal edge needs every cell of the box it crosses free, so no edge cuts an obstacle's corner.
    Cached per workspace (immutable; compared by identity): a replan on the same map reuses it.
    """
    free = ws.free
    shape, ndim = free.shape, free.ndim
    cell = np.asarray(ws.spacing_m[::-1], dtype=np.float64)  # array order
    flat = np.arange(free.size).reshape(shape)
    rows, cols, weights = [], [], []
    offsets = [o for o in itertools.product((-1, 0, 1), repeat=ndim) if o > (0,) * ndim]  # one of each +-pair
    for off in offsets:
        def shifted(sub: tuple[int, ...], off: tuple[int, ...] = off) -> tuple[slice, ...]:
            """The cells at ``sub`` from every edge's source cell (the sources themselves at 0)."""
            return tuple(slice(max(0, -o) + s, n - max(0, o) + s) for o, s, n in zip(off, sub, shape))

        src, dst = shifted((0,) * ndim), shifted(off)
        ok = np.ones(free[src].shape, dtype=bool)
        for sub in itertools.product(*[(0, o) if o else (0,) for o in off]):  # the box: source, corners, target
            ok &= free[shifted(sub)]
        rows.append(flat[src][ok])
        cols.append(flat[dst][ok])
        # on cubic cells h |off| (as it always was); on layers of another thickness the step's own length
        length = cell[0] * float(np.linalg.norm(off)) if ws.isotropic else float(np.linalg.norm(np.multiply(off, cell)))
        weights.append(np.full(int(ok.sum()), length))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    return sp.csr_matrix((w, (r, c)), shape=(free.size, free.size))


@dataclass(frozen=True, eq=False)
class MarginPlan:
    """The workspace to solve on and the start to solve from (:func:`plan_workspace`).

    Attributes
    ----------
    workspace : Workspace
        The grown workspace (the map's own where ``radius_m`` is 0).
    radius_m : float
        The radius used: the one asked for, or less where that closed every route.
    requested_m : float
        The radius asked for.
    start : ndarray
        The start: the one given, or the centre of the nearest planned cell where it lay in the margin.
    """

    workspace: Workspace
    radius_m: float
    requested_m: float
    start: np.ndarray

    @property
    def reduced(self) -> bool:
        """Whether the margin had to shrink to join the start to the goal."""
        return self.radius_m < self.requested_m

    @property
    def note(self) -> str:
        """One line on what the margin did ("" when it kept the radius asked for)."""
        if not self.reduced:
            return ""
        return (f"inflation_radius_m = {self.requested_m:g} closes every route from the start to the goal; "
                f"planned with {self.radius_m:g} m")


def plan_workspace(ws: Workspace, radius_m: float, start: object, goal: object) -> MarginPlan:
    """The grown workspace and start for a solve from ``start`` to ``goal`` (both free on ``ws``).

    A start in the margin moves to the nearest cell (geodesic distance through the map's free
    cells) of the goal's component of the grown free space, when that cell is at most two cells
    farther than the nearest grown free cell of any component (so in a corner too). Where the
    start's component is not the goal's, or the nearest free space beyond the margin is another
    component, the radius is halved (down to a cell, then 0, the map itself) until it is.
    Raises ``ValueError`` (naming the point) when the start or the goal is not free on ``ws``.
    """
    r = _check_radius(radius_m)
    s_cell = ws.require_free("start", start)
    g_cell = ws.require_free("goal", goal)
    start_pt = np.asarray(start, dtype=np.float64).ravel()
    goal_pt = np.asarray(goal, dtype=np.float64).ravel()
    h = _cell_m(ws)
    dist = None
    radius = r
    while radius > 0:
        grown = grow(ws, radius, keep=(goal_pt,))
        labels, _ = ndimage.label(grown.free)
        if grown.free[s_cell]:
            if labels[s_cell] == labels[g_cell]:
                return MarginPlan(grown, radius, r, start_pt)
        else:
            if dist is None:
                index = int(np.ravel_multi_index(s_cell, ws.grid.shape))
                dist = csgraph.dijkstra(free_graph(ws), directed=False, indices=index)
            reach = dist[grown.free.ravel()].min(initial=np.inf)  # to the nearest free space beyond the margin
            target = (labels.ravel() == labels[g_cell]) & (dist <= reach + 2 * h)
            if np.isfinite(reach) and np.any(target):
                best = int(np.flatnonzero(target)[np.argmin(dist[target])])
                centre = ws.grid.points()[best]
                return MarginPlan(grown, radius, r, centre)
        radius = 0.0 if radius <= h else max(h, 0.5 * radius)
    return MarginPlan(ws, 0.0, r, start_pt)


def extend_into_margin(field: GuidanceField, ws: Workspace, radius_m: float, *, push: float = 1.0) -> GuidanceField:
    """``field`` (solved on a grown workspace) with guidance in every free cell of ``ws`` it leaves at zero.

    Each such cell (the margin, and pockets the margin cut off) takes the direction of its
    geodesically nearest guided cell plus ``push * depth / radius_m`` times the unit vector toward
    it (depth = the geodesic distance, m; toward the point of the shortest free path to it that lies
    up to ``radius_m`` on, so round a corner rather than through it), renormalised, without components into the
    map's obstacles. Its potential is the nearest guided cell's plus ``MARGIN_POTENTIAL_SLOPE``
    per metre of depth. Cells that cannot reach a guided cell through free space keep zero.
    """
    r = _check_radius(radius_m)
    if ws.grid != field.grid:
        raise ValueError("workspace grid does not match the guidance field's grid")
    if not (np.isfinite(push) and push >= 0):
        raise ValueError(f"push must be finite and >= 0, got {push!r}")
    if r == 0:
        return field
    ndim, shape = field.grid.ndim, field.grid.shape
    dirs = field.direction.reshape(ndim, -1)
    free = ws.free.ravel()
    live = (np.sqrt(np.sum(dirs * dirs, axis=0)) > 0) & free
    if field.goal_cell is not None:
        live[int(np.ravel_multi_index(field.goal_cell, shape))] = True
    todo = free & ~live
    if not np.any(todo) or not np.any(live):
        return field
    dist, pred, source = csgraph.dijkstra(free_graph(ws), directed=False, indices=np.flatnonzero(live),
                                          min_only=True, return_predecessors=True)
    cells = np.flatnonzero(todo & np.isfinite(dist))
    if cells.size == 0:
        return field
    src = source[cells]
    centres = field.grid.points()
    # toward the cell's ancestor on its shortest path to the source, up to a radius along it: the
    # source itself in open margin, a cell round the corner where the straight line to it is blocked
    ahead = cells.copy()
    for _ in range(max(1, int(np.ceil(r / _cell_m(ws))))):
        nxt = pred[ahead]
        step = (nxt >= 0) & (dist[cells] - dist[np.maximum(nxt, 0)] <= r + 1e-9)
        if not np.any(step):
            break
        ahead = np.where(step, nxt, ahead)
    # a radius under the first (diagonal) step leaves no cell ahead: then toward the first step's cell
    stay = ahead == cells
    ahead[stay] = pred[cells[stay]]
    toward = centres[ahead] - centres[cells]
    toward /= np.linalg.norm(toward, axis=1, keepdims=True)
    mixed = dirs[:, src].T + (push * dist[cells] / r)[:, None] * toward
    new = np.zeros_like(dirs)
    new[:, cells] = mixed.T
    new = clamp_into_free(new.reshape(ndim, *shape), ws.free).reshape(ndim, -1)
    empty = np.sqrt(np.sum(new[:, cells] ** 2, axis=0)) == 0
    new[:, cells[empty]] = toward[empty].T
    out = dirs.copy()
    out[:, cells] = new[:, cells]
    potential = field.potential.ravel().copy()
    potential[cells] = potential[src] + MARGIN_POTENTIAL_SLOPE * dist[cells]
    return GuidanceField(field.grid, potential.reshape(shape), out.reshape(ndim, *shape), field.valid_from_s,
                         field.template_index, field.goal_cell)
