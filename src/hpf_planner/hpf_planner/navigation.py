"""Navigation from the potential: the guidance field -grad V and path integration (eq. 1 / eq. 7).

The guidance direction at a free cell is the unit vector of ``-grad V`` from central
differences, one-sided next to obstacles and the map edge, with every component that
would point into a blocked neighbour removed (the Neumann wall has zero normal
gradient). Where that leaves nothing (a corner), the direction to the steepest-descent
neighbour is used. Paths follow the bilinearly interpolated field with a midpoint
(RK2) rule; an obstacle guard replaces any step that would enter an occupied cell (or
cut its corner) by a move to the centre of the lowest-potential free neighbour, which
always exists for an exact solve (no local minima), so every path from a connected
free cell reaches the goal.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import math
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np
import scipy.sparse as sp
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from scipy import ndimage
from scipy.sparse import csgraph

from .metrics import segment_costs
from .solver import PotentialSolution, TimeOptimalPotential
from .walls import blocked_sides, clamp_into_free, drop_into_blocked, drop_toward_blocked

__all__ = [
    "guidance_field",
    "integrate_path",
    "integrate_paths",
    "PathResult",
    "descent_direction_cells",
    "descent_neighbour_cells",
    "goal_distance_cells",
    "clamp_into_free",
    "drop_into_blocked",
    "MapCache",
    "MAP_CACHE",
    "map_digest",
]

_LOG = logging.getLogger(__name__)

#: Rays of the launch fan from the source (start) cell.
LAUNCH_DIRECTIONS = 16
#: V differences below this count as equal (a plateau; V is in [0, 1]).
PLATEAU_TOL = 1e-9
#: Default step as a fraction of the cell size.
STEP_FRACTION = 0.5


_DIGESTS: dict[int, tuple[Any, str]] = {}  # id(occupied) -> (a weak reference to it, its digest)
_DIGEST_LOCK = threading.Lock()


def map_digest(ws: Workspace) -> str:
    """The identity of a map: its grid and a digest of its obstacle cells.

    A workspace's mask is a read-only copy, so the digest of one mask object is computed once (kept while the
    object lives); another object with the same cells gets the same digest.
    """
    occ = ws.occupied
    with _DIGEST_LOCK:
        hit = _DIGESTS.get(id(occ))
        if hit is not None and hit[0]() is occ and not occ.flags.writeable:
            return hit[1]
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((ws.grid, occ.shape)).encode())
    h.update(np.packbits(occ).tobytes())
    digest = h.hexdigest()
    with _DIGEST_LOCK:
        for key in [k for k, (ref, _) in _DIGESTS.items() if ref() is None]:
            del _DIGESTS[key]
        _DIGESTS[id(occ)] = (weakref.ref(occ), digest)
    return digest


class MapCache:
    """Values derived from a map alone (and fixed arguments), kept for the next plans on the same map.

    Keyed on :func:`map_digest` (grid and obstacle cells) and a name: a re-plan on the same map (a new template,
    a new start) reuses them, a changed map computes them again. The ``entries`` most recently used are kept. The
    values are shared: read-only arrays (``make``'s arrays are made read-only here).
    """

    def __init__(self, entries: int = 8) -> None:
        self.entries = int(entries)
        self._items: OrderedDict[tuple, Any] = OrderedDict()
        self._lock = threading.Lock()
        self.misses = 0
        self.keeps = True

    @contextmanager
    def not_kept(self) -> Iterator[None]:
        """Within: values made are not kept (values kept before are still read).

        For a one-shot plan such as ``hpf-plan``'s: there a kept table only holds memory that the plan's later
        stages then take fresh from the system.
        """
        saved, self.keeps = self.keeps, False
        try:
            yield
        finally:
            self.keeps = saved

    def get(self, ws: Workspace, name: tuple, make: Callable[[], Any]) -> Any:
        """The value ``make()`` made for this map and ``name`` (made now if not kept)."""
        key = (map_digest(ws), name)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = make()
        for part in value if isinstance(value, tuple) else (value,):
            if isinstance(part, np.ndarray):
                part.setflags(write=False)
        with self._lock:
            self.misses += 1
            if not self.keeps:
                return value
            self._items[key] = value
            while len(self._items) > self.entries:
                self._items.popitem(last=False)
        return value

    def clear(self) -> None:
        """Forget every kept value."""
        with self._lock:
            self._items.clear()


#: The planner's map-derived tables (the tracer's room and free regions, the launch pursuit's clearance).
MAP_CACHE = MapCache()


@dataclass(frozen=True, eq=False)
class PathResult:
    """An integrated path.

    Attributes
    ----------
    points : ndarray
        (n, ndim) world points from the start; ends at the goal when ``reached``.
    reached : bool
        Ended within the target radius.
    status : str
        ``"reached"``, ``"unreachable"`` (the start's free region does not join the goal's: no path
        through free space exists), ``"stalled"`` (no lower neighbour left, e.g. in cells the solve
        left out), ``"max-steps"`` or ``"collision"`` (the start itself is blocked).
    steps : int
        Integration steps taken.
    guard_moves : int
        Steps replaced by a steepest-descent neighbour move.
    """

    points: np.ndarray
    reached: bool
    status: str
    steps: int = 0
    guard_moves: int = 0


def _shift(a: np.ndarray, ax: int, offset: int, fill: float) -> np.ndarray:
    """Value of the neighbour at ``offset`` (+1 / -1) along ``ax``; ``fill`` beyond the edge."""
    out = np.full_like(a, fill)
    src = [slice(None)] * a.ndim
    dst = [slice(None)] * a.ndim
    if offset > 0:
        src[ax], dst[ax] = slice(1, None), slice(0, -1)
    else:
        src[ax], dst[ax] = slice(0, -1), slice(1, None)
    out[tuple(dst)] = a[tuple(src)]
    return out


def goal_distance_cells(mask: np.ndarray, goal_index: tuple[int, ...]) -> np.ndarray:
    """Breadth-first distance (in cells, axis moves) from every cell of ``mask`` to the goal; inf elsewhere."""
    flat = np.arange(mask.size).reshape(mask.shape)
    rows, cols = [], []
    for ax in range(mask.ndim):
        lo = [slice(None)] * mask.ndim
        hi = [slice(None)] * mask.ndim
        lo[ax] = slice(0, -1)
        hi[ax] = slice(1, None)
        both = mask[tuple(lo)] & mask[tuple(hi)]
        rows.append(flat[tuple(lo)][both])
        cols.append(flat[tuple(hi)][both])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = sp.csr_matrix((np.ones(r.size), (r, c)), shape=(mask.size, mask.size))
    goal_flat = int(np.ravel_multi_index(goal_index, mask.shape))
    dist = csgraph.shortest_path(graph, directed=False, unweighted=True, indices=goal_flat)
    return np.where(mask.ravel(), dist, np.inf).reshape(mask.shape)


def descent_neighbour_cells(v: np.ndarray, mask: np.ndarray, goal_index: tuple[int, ...]) -> np.ndarray:
    """Flat index of the axis neighbour every masked cell descends to; -1 at the goal and where none exists.

    Rules, in order: the lowest neighbour with V lower by more than ``PLATEAU_TOL``; else, on a
    plateau (a zero-flux dead end, where the exact V is constant), the neighbour within
    ``PLATEAU_TOL`` of V that is closest to the goal (breadth-first distance); else any lower one.
    """
    flat = np.arange(v.size).reshape(v.shape)
    dist = goal_distance_cells(mask, goal_index)
    vm = np.where(mask, v, np.inf)
    pick1 = np.full(v.shape, -1, dtype=np.int64)
    best1 = vm - PLATEAU_TOL
    pick2 = np.full(v.shape, -1, dtype=np.int64)
    best2 = dist.copy()
    pick3 = np.full(v.shape, -1, dtype=np.int64)
    best3 = vm.copy()
    for ax in range(v.ndim):
        for off in (-1, 1):
            nb_m = _shift(mask, ax, off, False) & mask
            nb_v = np.where(nb_m, _shift(v, ax, off, np.inf), np.inf)
            nb_d = np.where(nb_m, _shift(dist, ax, off, np.inf), np.inf)
            nb_i = _shift(flat, ax, off, -1)
            better1 = nb_v < best1
            best1 = np.where(better1, nb_v, best1)
            pick1 = np.where(better1, nb_i, pick1)
            better2 = (nb_v <= vm + PLATEAU_TOL) & (nb_d < best2)
            best2 = np.where(better2, nb_d, best2)
            pick2 = np.where(better2, nb_i, pick2)
            better3 = nb_v < best3
            best3 = np.where(better3, nb_v, best3)
            pick3 = np.where(better3, nb_i, pick3)
    pick = np.where(pick1 >= 0, pick1, np.where(pick2 >= 0, pick2, pick3))
    pick[~mask] = -1
    pick[goal_index] = -1
    return pick.ravel()


def descent_direction_cells(v: np.ndarray, mask: np.ndarray, goal_index: tuple[int, ...]) -> np.ndarray:
    """Unit direction (ndim, *shape), world order, from every masked cell to its descent neighbour (zero if none)."""
    pick = descent_neighbour_cells(v, mask, goal_index)
    direction = np.zeros((v.ndim, v.size))
    has = np.flatnonzero(pick >= 0)
    src = np.stack(np.unravel_index(has, v.shape), axis=1)
    dst = np.stack(np.unravel_index(pick[has], v.shape), axis=1)
    direction[:, has] = (dst - src)[:, ::-1].T
    return direction.reshape(v.ndim, *v.shape)


def guidance_field(
    workspace: Workspace,
    solution: PotentialSolution,
    *,
    valid_from_s: float | None = None,
    template_index: int = 0,
    weighting: str = "flux",
) -> GuidanceField:
    """The navigation policy: unit ``-grad V`` at every free, goal-connected cell (eq. 1).

    ``weighting="flux"`` (default) takes the direction of the cell's finite-volume current
    ``-Fu grad V`` (the mean of its face fluxes). Away from the Dirichlet cells that is the
    direction of ``-grad V`` (Fu is a scalar); at the start cell, where every direction is a
    streamline of the point source, it picks the direction most of the current leaves in,
    whereas the plain gradient (``"gradient"``) points to the steepest drop, i.e. to the
    LOW-conductance (headwind) side.

    Zero in obstacles, in cells cut off from the goal and at the goal cell. No component
    points into a blocked neighbour.
    """
    v = np.asarray(solution.potential, dtype=np.float64)
    if v.shape != workspace.grid.shape:
        raise ValueError(f"potential shape {v.shape} does not match workspace grid {workspace.grid.shape}")
    mask = workspace.free.copy()
    if solution.reachable is not None:
        mask &= solution.reachable
    if isinstance(solution, TimeOptimalPotential):  # the ground-track direction of the solve
        return GuidanceField(workspace.grid, np.where(np.isfinite(v), v, 1.0), np.where(mask, solution.direction, 0.0),
                             valid_from_s=valid_from_s, template_index=template_index, goal_cell=solution.goal_index)
    spacing = workspace.spacing_m  # (x, y[, z]): layers may differ in thickness from the horizontal cells
    h = min(spacing)
    ndim = v.ndim
    if weighting not in ("flux", "gradient"):
        raise ValueError(f"weighting must be 'flux' or 'gradient', got {weighting!r}")
    fu = np.asarray(solution.conductance, dtype=np.float64) if weighting == "flux" else np.ones(v.shape)
    if fu.shape != v.shape:
        raise ValueError(f"conductance shape {fu.shape} does not match the potential {v.shape}")
    direction = np.zeros((ndim, *v.shape))
    for ax in range(ndim):
        lo_blocked, hi_blocked = blocked_sides(mask, ax)
        v_lo, v_hi = _shift(v, ax, -1, 0.0), _shift(v, ax, 1, 0.0)
        f_lo, f_hi = _shift(fu, ax, -1, 1.0), _shift(fu, ax, 1, 1.0)
        # flux in the + direction through the lower and the upper face (0 through a closed face)
        s_ax = spacing[ndim - 1 - ax]
        flux_lo = np.where(lo_blocked, 0.0, 2 * fu * f_lo / (fu + f_lo) * (v_lo - v) / s_ax)
        flux_hi = np.where(hi_blocked, 0.0, 2 * fu * f_hi / (fu + f_hi) * (v - v_hi) / s_ax)
        direction[ndim - 1 - ax] = drop_toward_blocked(0.5 * (flux_lo + flux_hi), lo_blocked, hi_blocked)
    norm = np.sqrt(np.sum(direction * direction, axis=0))
    step = np.zeros(v.shape)  # largest |V difference| to an open neighbour: ~0 on a zero-flux plateau
    for ax in range(ndim):
        for off in (-1, 1):
            nb = _shift(mask, ax, off, False) & mask
            step = np.maximum(step, np.where(nb, np.abs(_shift(v, ax, off, 0.0) - v), 0.0))
    tiny = (norm * h <= PLATEAU_TOL) | (step <= PLATEAU_TOL)
    goal_flat = int(np.ravel_multi_index(solution.goal_index, v.shape))
    need = tiny & mask  # the plateau fallback is kept only in open cells other than the goal: computed only then
    need.reshape(-1)[goal_flat] = False
    fallback = descent_direction_cells(v, mask, solution.goal_index) if need.any() else np.zeros_like(direction)
    direction = np.where(tiny[None], fallback, direction / np.where(tiny, 1.0, norm)[None])
    direction[:, ~mask] = 0.0
    direction.reshape(ndim, -1)[:, goal_flat] = 0.0
    return GuidanceField(workspace.grid, np.where(mask, v, 1.0), direction, valid_from_s, template_index,
                         goal_cell=solution.goal_index)


class StepOptions(TypedDict, total=False):
    """The keyword options of :func:`integrate_paths` (and of ``streamline.trace_paths``), as there."""

    target_radius_m: float | None
    step_m: float | None
    max_steps: int | None


class PathOptions(StepOptions, total=False):
    """The keyword options of :func:`integrate_path` (and of ``streamline.trace_path``), as there."""

    drift: DriftTemplate | None
    launch_directions: int


def integrate_path(
    guidance: GuidanceField,
    workspace: Workspace,
    start: object,
    goal: object,
    *,
    target_radius_m: float | None = None,
    step_m: float | None = None,
    max_steps: int | None = None,
    drift: DriftTemplate | None = None,
    launch_directions: int = LAUNCH_DIRECTIONS,
) -> PathResult:
    """Follow the guidance field from ``start`` until within ``target_radius_m`` of ``goal``.

    From the solve's own start cell (the point source, V = 1) every direction is a streamline
    and neither the steepest drop (toward the low-conductance side) nor the largest outflow
    (which in a headwind leaves BACKWARD) is a good launch direction. There the path is
    launched along ``launch_directions`` rays of one cell and the reached path with the lowest
    cost U (eq. 2, in ``drift``; the shortest when ``drift`` is None) is kept, together with
    the path that follows the start cell's own direction.

    Parameters
    ----------
    guidance : GuidanceField
        From :func:`guidance_field`.
    workspace : Workspace
        Obstacles for the guard.
    start, goal : array_like
        World points in free space (any start, not only the solve's).
    target_radius_m : float, optional
        Default: one cell diagonal.
    step_m : float, optional
        Default: half a cell (of the thinnest axis on layers of another thickness).
    max_steps : int, optional
        Default: enough to visit every free cell twice.
    drift : DriftTemplate, optional
        Scores the launch fan by U; None scores by length.
    launch_directions : int
        Rays of the launch fan from the source cell (0 = none). 3-D grids use the 26
        neighbour directions whenever this is > 0.

    Returns
    -------
    PathResult
        Points (start ... goal) and a status.
    """
    cell = workspace.require_free("start", start)
    if isinstance(launch_directions, bool) or not isinstance(launch_directions, int | np.integer):
        raise ValueError(f"launch_directions must be an integer, got {launch_directions!r}")
    p0 = np.asarray(start, dtype=np.float64).reshape(1, -1)
    kw: dict[str, Any] = {"target_radius_m": target_radius_m, "step_m": step_m, "max_steps": max_steps}
    base = integrate_paths(guidance, workspace, p0, goal, **kw)[0]
    if launch_directions <= 0 or float(guidance.potential[cell]) < 1.0 or base.status == "unreachable":
        return base
    grid = workspace.grid
    spacing = np.asarray(grid.spacing_m)
    h = float(spacing.min())
    if grid.ndim == 2:
        ang = 2 * np.pi * np.arange(launch_directions) / launch_directions
        rays = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    else:  # toward the 26 neighbour centres
        offs = np.array([o for o in itertools.product((-1, 0, 1), repeat=3) if any(o)], dtype=np.float64) * spacing
        rays = offs / np.linalg.norm(offs, axis=1, keepdims=True)
    centre = np.asarray(grid.origin) + (np.asarray(cell[::-1]) + 0.5) * spacing
    fan = centre + h * rays
    fan = fan[segments_clear(workspace, np.broadcast_to(p0, fan.shape), fan)]  # no launch through a corner
    if fan.size == 0:
        return base
    best, best_score = base, (_score(base.points, drift) if base.reached else math.inf)
    for res in integrate_paths(guidance, workspace, fan, goal, **kw):
        if not res.reached:
            continue
        pts = np.vstack([p0, res.points])
        score = _score(pts, drift)
        if score < best_score:
            best = PathResult(pts, True, "reached", res.steps + 1, res.guard_moves)
            best_score = score
    return best


def _score(points: np.ndarray, drift: DriftTemplate | None) -> float:
    """Cost U of a path in ``drift`` (eq. 2), or its length without drift."""
    if drift is None:
        return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    return float(segment_costs(points, drift).sum())


def integrate_paths(
    guidance: GuidanceField,
    workspace: Workspace,
    starts: np.ndarray,
    goal: object,
    *,
    target_radius_m: float | None = None,
    step_m: float | None = None,
    max_steps: int | None = None,
) -> list[PathResult]:
    """:func:`integrate_path` for many starts at once (vectorised over the paths).

    Starts in obstacles or outside the map end at once with status ``"collision"``; starts whose free
    region does not join the goal's, with ``"unreachable"``. A goal outside the cell the field leads to
    (``guidance.goal_cell``, when recorded) raises ``ValueError``: the field cannot reach it.
    """
    grid = workspace.grid
    if guidance.grid != grid:
        raise ValueError(f"guidance grid {guidance.grid} differs from the workspace grid {grid}")
    workspace.require_free("goal", goal)
    pts = np.asarray(starts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != grid.ndim:
        raise ValueError(f"starts must have shape (n, {grid.ndim}), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise ValueError(f"starts contain non-finite values (row {bad}: {pts[bad].tolist()})")
    spacing = np.asarray(grid.spacing_m)
    h = float(spacing.min())  # steps of half the thinnest cell: a step moves at most one cell along every axis
    g = np.asarray(goal, dtype=np.float64).ravel()
    diagonal = h * math.sqrt(grid.ndim) if workspace.isotropic else float(np.linalg.norm(spacing))
    radius = diagonal if target_radius_m is None else _real("target_radius_m", target_radius_m)
    step = h * STEP_FRACTION if step_m is None else _real("step_m", step_m)
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"target_radius_m must be > 0, got {target_radius_m!r}")
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"step_m must be > 0, got {step_m!r}")
    free = workspace.free
    n_free = int(free.sum())
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer)):
        raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
    limit = int(max_steps) if max_steps is not None else int(2 * n_free * max(h / step, 1.0)) + 100
    if limit < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    v = guidance.potential
    shape = np.asarray(grid.shape)
    origin = np.asarray(grid.origin)
    free_flat = free.ravel()
    v_flat = v.ravel()
    dir_flat = guidance.direction.reshape(grid.ndim, -1)
    goal_cell = np.asarray(_cell(grid, g))
    if guidance.goal_cell is not None and tuple(goal_cell) != guidance.goal_cell:
        raise ValueError(
            f"goal {g.tolist()} is in cell {tuple(int(i) for i in goal_cell)}, but the guidance field leads to cell "
            f"{guidance.goal_cell} (the goal it was solved for): solve for this goal first"
        )
    next_cell = descent_neighbour_cells(v, free & (v < 1.0) | _start_cells(v, free), tuple(goal_cell))
    stall_after = int(4 * max(h / step, 1.0)) + 4

    def arrived(idx: np.ndarray) -> np.ndarray:
        """Arrived: in the goal cell, or within the radius with a clear straight segment to the goal (the last one)."""
        near = np.linalg.norm(p[idx] - g, axis=1) <= radius
        out = np.all(cell[idx] == goal_cell, axis=1)
        check = near & ~out
        if np.any(check):
            out[check] = segments_clear(workspace, p[idx[check]], np.broadcast_to(g, (int(check.sum()), g.size)))
        return out

    def cells_of(q: np.ndarray) -> np.ndarray:
        return np.clip(grid.cell_index(q), 0, shape - 1)

    n = pts.shape[0]
    p = pts.copy()
    inside = grid.contains(p)
    cell = cells_of(p)
    flat = np.ravel_multi_index(tuple(cell.T), grid.shape)
    status = np.array(["running"] * n, dtype=object)
    status[~inside | ~free_flat[flat]] = "collision"
    # free cells that no path through free space joins to the goal (face neighbours, as the steps move)
    labels, _ = ndimage.label(free)
    cut_off = (labels.ravel()[flat] != labels[tuple(goal_cell)]) & (status == "running")
    status[cut_off] = "unreachable"
    history: list[list[np.ndarray]] = [[p[i].copy()] for i in range(n)]
    best_v = v_flat[flat].copy()
    since_best = np.zeros(n, dtype=np.int64)
    steps = np.zeros(n, dtype=np.int64)
    guards = np.zeros(n, dtype=np.int64)
    for _ in range(limit):
        act = np.flatnonzero(status == "running")
        if act.size == 0:
            break
        done = arrived(act)
        status[act[done]] = "reached"
        act = act[~done]
        if act.size == 0:
            break
        steps[act] += 1
        pa = p[act]
        c_old = cell[act]
        k1 = guidance.sample_direction(pa)
        q = pa + 0.5 * step * k1
        k2 = np.where(grid.contains(q)[:, None], guidance.sample_direction(q), 0.0)
        # inside the source (V = 1, the start cell) every direction is a streamline of the point
        # source: leave along the cell's own outflow direction, not the interpolated field
        source = v_flat[np.ravel_multi_index(tuple(c_old.T), grid.shape)] >= 1.0
        if np.any(source):
            own = dir_flat[:, np.ravel_multi_index(tuple(c_old[source].T), grid.shape)].T
            k2[source] = own
        p_new = pa + step * k2
        c_new = cells_of(p_new)
        ok = (np.linalg.norm(k2, axis=1) > 0.5) & grid.contains(p_new) & (since_best[act] <= stall_after)
        ok &= np.all(np.abs(c_new - c_old) <= 1, axis=1)
        ok &= _box_free(c_old, c_new, free_flat, grid.shape)  # the new cell free, and no blocked corner cut
        guard = ~ok
        if np.any(guard):
            gi = np.flatnonzero(guard)
            nxt = next_cell[np.ravel_multi_index(tuple(c_old[gi].T), grid.shape)]
            stuck = nxt < 0
            status[act[gi[stuck]]] = "stalled"
            moving = gi[~stuck]
            nc = np.stack(np.unravel_index(nxt[~stuck], grid.shape), axis=1)
            c_new[moving] = nc
            p_new[moving] = origin + (nc[:, ::-1] + 0.5) * spacing
            guards[act[moving]] += 1
            keep = np.ones(act.size, dtype=bool)
            keep[gi[stuck]] = False
        else:
            keep = np.ones(act.size, dtype=bool)
        act_k = act[keep]
        p[act_k] = p_new[keep]
        cell[act_k] = c_new[keep]
        for i, row in zip(act_k, p_new[keep]):
            history[i].append(row.copy())
        vv = v_flat[np.ravel_multi_index(tuple(c_new[keep].T), grid.shape)]
        better = vv < best_v[act_k]
        best_v[act_k] = np.where(better, vv, best_v[act_k])
        since_best[act_k] = np.where(better, 0, since_best[act_k] + 1)
    else:
        act = np.flatnonzero(status == "running")
        status[act[arrived(act)]] = "reached"
    status[status == "running"] = "max-steps"
    results = []
    for i in range(n):
        path = np.asarray(history[i])
        if status[i] == "reached" and float(np.linalg.norm(path[-1] - g)) > 0:
            path = np.vstack([path, g[None]])
        results.append(PathResult(path, status[i] == "reached", str(status[i]), int(steps[i]), int(guards[i])))
    return results


def _real(name: str, value: object) -> float:
    """``value`` as a float, or one ValueError naming the parameter."""
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None


def _box_free(c_old: np.ndarray, c_new: np.ndarray, free_flat: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """For cell pairs (n, d) at most one apart per axis: whether every cell of the box between them is free.

    In 2-D the two corner cells of a diagonal move; in 3-D also the edge cells of a move along all three axes.
    """
    diff = c_new != c_old
    ok = np.ones(len(c_old), dtype=bool)
    for mask in itertools.product((False, True), repeat=c_old.shape[1]):
        sel = np.asarray(mask)
        mid = np.where(sel[None, :] & diff, c_new, c_old)
        ok &= free_flat[np.ravel_multi_index(tuple(mid.T), shape)]
    return ok


def segments_clear(workspace: Workspace, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether each straight segment a[i] -> b[i] stays in the map and crosses no obstacle cell, corners included.

    Sampled every h/16; every cell of the box between consecutive samples' cells (the cells themselves included)
    must be free, so a segment cannot slip diagonally between two blocked cells.
    """
    grid = workspace.grid
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.size == 0:
        return np.zeros(0, dtype=bool)
    h = min(grid.spacing_m)
    k = max(2, int(math.ceil(float(np.linalg.norm(b - a, axis=1).max()) / (h / 16.0))) + 1)
    t = np.linspace(0.0, 1.0, k)[None, :, None]
    pts = (a[:, None, :] * (1.0 - t) + b[:, None, :] * t).reshape(-1, grid.ndim)
    ok = grid.contains(pts).reshape(len(a), k).all(axis=1)
    cells = np.clip(grid.cell_index(pts), 0, np.asarray(grid.shape) - 1).reshape(len(a), k, grid.ndim)
    free_flat = workspace.free.ravel()
    c0 = cells[:, :-1].reshape(-1, grid.ndim)
    c1 = cells[:, 1:].reshape(-1, grid.ndim)
    near = np.all(np.abs(c1 - c0) <= 1, axis=1)
    ok &= near.reshape(len(a), k - 1).all(axis=1)
    ok &= _box_free(c0, np.where(near[:, None], c1, c0), free_flat, grid.shape).reshape(len(a), k - 1).all(axis=1)
    return ok


def _cell(grid: GridSpec, point: np.ndarray) -> tuple[int, ...]:
    idx = np.clip(grid.cell_index(point[None])[0], 0, np.asarray(grid.shape) - 1)
    return tuple(int(i) for i in idx)


def _start_cells(v: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Free cells at V = 1 that touch a lower free cell (the start cell); other V = 1 cells are cut off."""
    touch = np.zeros(v.shape, dtype=bool)
    for ax in range(v.ndim):
        for off in (-1, 1):
            touch |= _shift(free, ax, off, False) & (_shift(v, ax, off, np.inf) < 1.0)
    return free & (v >= 1.0) & touch
