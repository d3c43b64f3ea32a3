"""Field lines of a guidance field traced on its grid: the planner's paths (eq. 1 / eq. 7), at numpy speed.

The rules are those of :func:`hpf_planner.navigation.integrate_paths` (midpoint (RK2) steps of the
bilinearly interpolated unit field; the obstacle guard that replaces a step into a blocked cell, or
across a blocked corner, or one after V stopped falling for four cells, by a move to the centre of
the lowest-potential free neighbour; the potential's source cell left along its own direction;
arrival in the goal cell or within the target radius with a clear last segment) and its launch fan
from the source (:func:`trace_path`, as :func:`navigation.integrate_path`). Two things make a path
a few hundred vectorised steps instead of thousands:

* Adaptive step. Where the chessboard distance d (cells) from the path's cell to the nearest
  blocked cell or the map edge leaves room, the step grows from ``step_m`` up to ``MAX_STEP_CELLS``
  cells but stays below ``(d - 1) h``, so no cell within its reach is blocked and it needs no
  guard. Its length is controlled by the turn of the field: with k1, k2 the unit directions at the
  step's start and midpoint, a step of length L is accepted when ``L |k2 - k1|`` (the gap between
  the Euler and the midpoint end points, about kappa L^2 / 2 on a field line of curvature kappa)
  is at most ``CURVE_TOLERANCE_CELLS`` cells, and redone at half length otherwise. Next to
  obstacles, the map edge, the goal and in sharp turns every step is ``step_m`` (half a cell by
  default) with the guard, as before.
* Output density. A long step is written as points every ``step_m`` along its chord (whose sag
  from the field line is at most a quarter of the tolerance), so the path has the point spacing of
  the fixed-step integrator and everything that walks along it (pass times, breakaway tests,
  progress, pursuit) sees the same path.

* Branch and bound over the launch fan. U (eq. 2) only grows along a path, by at least a bound on
  what is still to come (:func:`heading_bound`: where every wind of the template lies within 60 deg
  of one heading w0, a chord of length ds and displacement D costs at least 0.5 ((1 - eps) ds - D.w0),
  so the rest of a path at least that with D to the goal; scored by length, the distance to the
  goal), so a ray whose cost so far plus that bound exceeds the whole cost of a path that already
  arrived cannot be the one kept; it is dropped (at every arrival and every ``_Tracer.PRUNE_EVERY``
  steps after the first). The rays are compared by the cost of their steps' chords. The bound
  drops the rays that go round the other side of an obstacle as soon as the best one arrives
  (the re-plan benchmark at 256^2: 154 lockstep steps instead of 240).

With ``max_step_m = step_m`` the tracer is the fixed-step integrator (the same points to 1e-9 m,
test_streamline); with the adaptive step its paths stay within a third of a cell of that
integrator's and their length and U within 0.5 % (measured: 0.12 cells, 0.3 %). Paths from many
starts are traced together (vectorised over the paths); the 2-D field is held as complex numbers
``gx + i gy`` so one gather reads both components. 3-D grids are traced by
:func:`navigation.integrate_paths`. No rclpy here.
"""

from __future__ import annotations

import math

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from scipy import ndimage
from typing_extensions import Unpack

from .metrics import CALM_MPS, chord_costs
from .navigation import (
    LAUNCH_DIRECTIONS,
    MAP_CACHE,
    PLATEAU_TOL,
    STEP_FRACTION,
    PathOptions,
    PathResult,
    StepOptions,
    descent_neighbour_cells,
    integrate_path,
    integrate_paths,
    segments_clear,
)

__all__ = ["trace_path", "trace_paths", "MAX_STEP_CELLS", "CURVE_TOLERANCE_CELLS"]

#: Longest step in open space, cells.
MAX_STEP_CELLS = 4.0
#: Largest accepted gap between the Euler and the midpoint end of a long step, cells.
CURVE_TOLERANCE_CELLS = 0.025
#: Halvings of a long step whose turn is too sharp before it becomes a plain ``step_m`` step.
_MAX_HALVINGS = 3


def trace_path(guidance: GuidanceField, workspace: Workspace, start: object, goal: object, *,
               max_step_m: float | None = None, **options: Unpack[PathOptions]) -> PathResult:
    """Follow the guidance field from ``start`` to ``goal`` (:func:`navigation.integrate_path`'s contract).

    From the solve's source cell (V = 1) the path is launched along ``launch_directions`` rays of
    one cell as well, and the reached path with the lowest cost U (eq. 2 in ``drift``, the length
    without) is kept; base path and rays are traced in one batch.

    Parameters
    ----------
    guidance, workspace, start, goal, options
        As for :func:`navigation.integrate_path` (``target_radius_m``, ``step_m``, ``max_steps``, ``drift``,
        ``launch_directions``).
    max_step_m : float, optional
        Longest step in open space (default ``MAX_STEP_CELLS`` cells; ``step_m`` or less: fixed steps).

    Returns
    -------
    PathResult
    """
    target_radius_m, step_m = options.get("target_radius_m"), options.get("step_m")
    max_steps, drift = options.get("max_steps"), options.get("drift")
    launch_directions = options.get("launch_directions", LAUNCH_DIRECTIONS)
    cell = workspace.require_free("start", start)
    if isinstance(launch_directions, bool) or not isinstance(launch_directions, int | np.integer):
        raise ValueError(f"launch_directions must be an integer, got {launch_directions!r}")
    grid = workspace.grid
    if grid.ndim != 2:
        return integrate_path(guidance, workspace, start, goal, **options)
    p0 = np.asarray(start, dtype=np.float64).reshape(1, -1)
    if launch_directions <= 0 or float(guidance.potential[cell]) < 1.0:
        return trace_paths(guidance, workspace, p0, goal, target_radius_m=target_radius_m, step_m=step_m,
                           max_steps=max_steps, max_step_m=max_step_m)[0]
    h = workspace.resolution_m
    ang = 2 * np.pi * np.arange(launch_directions) / launch_directions
    centre = np.asarray(grid.origin) + (np.asarray(cell[::-1]) + 0.5) * h
    fan = centre + h * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    fan = fan[segments_clear(workspace, np.broadcast_to(p0, fan.shape), fan)]  # no launch through a corner
    batch = np.vstack([p0, fan])
    tracer, limit = _tracer(guidance, workspace, batch, goal, target_radius_m, step_m, max_steps, max_step_m)
    # a ray's path is scored from the start: its first segment, the start to the ray's end, counts
    bound = _Bound(drift, batch, np.concatenate([[0.0], _segment_costs(drift, np.repeat(p0, fan.shape[0], 0), fan)]),
                   grid)
    results = tracer.run(batch, limit, bound)
    base = results[0]
    if base.status == "unreachable":
        return base
    scores = np.where([r.reached for r in results], bound.total, np.inf)
    if not np.any(np.isfinite(scores)):
        return base
    k = int(np.argmin(scores))  # the first of equal scores: the base path before the rays, as before
    if k == 0:
        return base
    res = results[k]
    return PathResult(np.vstack([p0, res.points]), True, "reached", res.steps + 1, res.guard_moves)


def _segment_costs(drift: DriftTemplate | None, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cost U (eq. 2 in ``drift``; the length without) of each straight segment a[i] -> b[i]."""
    if a.shape[0] == 0:
        return np.zeros(0)
    if drift is None:
        return np.linalg.norm(b - a, axis=1)
    return chord_costs(a, b, drift)


class _Bound:
    """Branch and bound over the launch fan's paths, scored as :func:`navigation.integrate_path` scores them.

    U (eq. 2) only grows along a path (Fc >= 0), so a path whose cost so far exceeds the whole cost of
    one that arrived cannot be the lowest and is dropped. Each path's cost is summed over its steps'
    chords as it is traced (every ``_Tracer.PRUNE_EVERY`` steps); ``total`` is each path's cost, the
    last segment to the goal included: the score the fan's paths are compared by.
    """

    def __init__(self, drift: DriftTemplate | None, starts: np.ndarray, prefix: np.ndarray,
                 grid: GridSpec | None = None) -> None:
        self.drift = drift
        self.total = np.asarray(prefix, dtype=np.float64).copy()
        self.last = starts[:, 0] + 1j * starts[:, 1]
        self.seen = 0  # log entries summed so far
        # the cost still to come from a point is at least ``heading_bound``'s 0.5 ((1 - eps) |D| - D.w0) (D: to the
        # goal); without drift (scored by length) at least |D|; without a bound 0
        self.heading: tuple[complex, float] | None = (0j, -1.0) if drift is None else (
            heading_bound(drift, grid) if grid is not None else None)

    def add(self, log_id: list[np.ndarray], log_z: list[np.ndarray]) -> None:
        """Add the cost of every step logged since the last call (its chord: Fc at the midpoint times its length)."""
        if self.seen >= len(log_id):
            return
        a, who = [], []
        for ids, z in zip(log_id[self.seen:], log_z[self.seen:]):
            a.append(self.last[ids])
            who.append(ids)
            self.last[ids] = z
        za, zb = np.concatenate(a), np.concatenate(log_z[self.seen:])
        self.seen = len(log_id)
        cost = _segment_costs(self.drift, np.stack([za.real, za.imag], axis=1), np.stack([zb.real, zb.imag], axis=1))
        self.total += np.bincount(np.concatenate(who), weights=cost, minlength=self.total.size)

    def arrive(self, ids: np.ndarray, goal: complex) -> None:
        """The last segment of arrived paths: to the goal (written where the path ends short of it)."""
        gap = np.abs(self.last[ids] - goal) > 0
        if np.any(gap):
            a = self.last[ids[gap]]
            seg = _segment_costs(self.drift, np.stack([a.real, a.imag], axis=1),
                                 np.broadcast_to([goal.real, goal.imag], (a.size, 2)))
            self.total[ids[gap]] += seg

    def still_to_come(self, ids: np.ndarray, goal: complex) -> np.ndarray:
        """A lower bound on the cost of any path from the paths ``ids``' last points to ``goal`` (0 without one).

        With :func:`heading_bound`'s (w0, eps) every chord costs at least 0.5 ((1 - eps) length - D.w0) (D its
        displacement), so a path's rest at least 0.5 ((1 - eps) |D| - D.w0) with D to the goal (its length is
        at least |D|); scored by length (eps = -1, w0 = 0) at least |D|. Shrunk by 1e-6 for the sums' rounding.
        """
        if self.heading is None or ids.size == 0:
            return np.zeros(ids.size)
        w0, eps = self.heading
        d = goal - self.last[ids]
        lb = 0.5 * ((1.0 - eps) * np.abs(d) - (d.real * w0.real + d.imag * w0.imag))
        return np.maximum(lb, 0.0) * (1.0 - 1e-6)


def heading_bound(drift: DriftTemplate, grid: GridSpec) -> tuple[complex, float] | None:
    """(w0, eps) with |w/|w| - w0| <= eps for every wind ``drift.sample`` can return on ``grid``'s extent, or None.

    The sampled wind is a convex combination of the template's cell values (bilinear weights), zero outside its
    extent. When every cell value lies in the cone of half-angle theta <= 60 deg round the unit w0 (their mean's
    direction) and is not calm there (its speed times cos theta above ``CALM_MPS``), so does every combination,
    and eq. 3's Fc ds of a chord of length ds and displacement D, 0.5 (ds - D.w/|w|), is at least
    0.5 ((1 - eps) ds - D.w0) with eps = 2 sin(theta / 2) <= 1. None (no bound) where a wind can be calm, the
    cone is wider, the template is not 2-D or does not cover the grid's extent.
    """
    tg = drift.grid
    if tg.ndim != 2 or grid.ndim != 2:
        return None
    corners = np.array([grid.origin, grid.upper, [grid.origin[0], grid.upper[1]], [grid.upper[0], grid.origin[1]]],
                       dtype=np.float64)
    if not np.all(tg.contains(corners)):
        return None
    cx, cy = (np.asarray(c, dtype=np.float64).ravel() for c in drift.components)
    mx, my = float(cx.sum()), float(cy.sum())
    norm = math.hypot(mx, my)
    if not norm > 0:
        return None
    ux, uy = mx / norm, my / norm
    speed = np.sqrt(cx * cx + cy * cy)
    along = cx * ux + cy * uy
    if not float(speed.min()) > 0:
        return None
    cos_min = float(np.min(along / speed))
    if not (cos_min >= 0.5 and float(speed.min()) * cos_min > 2.0 * CALM_MPS):
        return None
    eps = math.sqrt(max(2.0 - 2.0 * cos_min, 0.0)) + 1e-9
    return (complex(ux, uy), eps) if eps < 1.0 else None


def _chord_points(a: np.ndarray, b: np.ndarray, k: np.ndarray) -> np.ndarray:
    """The points of chords a -> b split into ``k`` equal pieces (the pieces' ends, each chord's b exactly)."""
    if np.all(k == 1):
        return b.copy()
    seg = np.repeat(np.arange(b.size), k)
    first = np.repeat(np.cumsum(k) - k, k)
    frac = (np.arange(int(k.sum())) - first + 1) / np.repeat(k, k)
    pts = a[seg] + frac * (b - a)[seg]
    pts[np.cumsum(k) - 1] = b
    return pts


def trace_paths(guidance: GuidanceField, workspace: Workspace, starts: np.ndarray, goal: object, *,
                max_step_m: float | None = None, **options: Unpack[StepOptions]) -> list[PathResult]:
    """:func:`trace_path` without the launch fan, for many starts at once (:func:`navigation.integrate_paths`).

    Starts in obstacles or outside the map end at once with status ``"collision"``; starts whose free
    region does not join the goal's, with ``"unreachable"``. ``max_steps`` counts integration steps
    (a long step is one).
    """
    if workspace.grid.ndim != 2:
        return integrate_paths(guidance, workspace, starts, goal, **options)
    pts = np.asarray(starts, dtype=np.float64)
    tracer, limit = _tracer(guidance, workspace, pts, goal, options.get("target_radius_m"), options.get("step_m"),
                            options.get("max_steps"), max_step_m)
    return tracer.run(pts, limit)


def _tracer(guidance: GuidanceField, workspace: Workspace, pts: np.ndarray, goal: object,
            target_radius_m: float | None, step_m: float | None, max_steps: int | None,
            max_step_m: float | None) -> tuple["_Tracer", int]:
    """The checked inputs as a tracer and its step limit (``ValueError`` naming the parameter)."""
    grid = workspace.grid
    if guidance.grid != grid:
        raise ValueError(f"guidance grid {guidance.grid} differs from the workspace grid {grid}")
    workspace.require_free("goal", goal)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"starts must have shape (n, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise ValueError(f"starts contain non-finite values (row {bad}: {pts[bad].tolist()})")
    h = workspace.resolution_m
    radius = h * math.sqrt(2.0) if target_radius_m is None else _positive("target_radius_m", target_radius_m)
    step = h * STEP_FRACTION if step_m is None else _positive("step_m", step_m)
    longest = h * MAX_STEP_CELLS if max_step_m is None else _positive("max_step_m", max_step_m)
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer)
                                  or max_steps < 1):
        raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
    tracer = _Tracer(guidance, workspace, np.asarray(goal, dtype=np.float64).ravel(), radius, step, longest)
    limit = int(max_steps) if max_steps is not None else int(2 * tracer.n_free * max(h / step, 1.0)) + 100
    return tracer, limit


def _positive(name: str, value: object) -> float:
    """``value`` as a finite float > 0, or one ValueError naming the parameter."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


class _Tracer:
    """One field on one map: flat tables, the guard's descent rule and the step loop."""

    def __init__(self, guidance: GuidanceField, ws: Workspace, goal: np.ndarray, radius: float, step: float,
                 longest: float) -> None:
        grid = ws.grid
        self.ws = ws
        self.ny, self.nx = grid.shape
        self.h = ws.resolution_m
        self.ox, self.oy = float(grid.origin[0]), float(grid.origin[1])
        self.hi_x, self.hi_y = float(grid.upper[0]), float(grid.upper[1])
        self.free, self.n_free, cheb = MAP_CACHE.get(ws, ("tracer",), lambda: _map_tables(ws))
        self.free_flat = self.free.ravel()
        self.v = guidance.potential
        self.v_flat = self.v.ravel()
        self.g = (guidance.direction[0] + 1j * guidance.direction[1]).ravel()
        self.dx, self.dy = (1 if self.nx > 1 else 0), (self.nx if self.ny > 1 else 0)  # the next corner's offset
        # the cell arithmetic on (x, y) pairs: a point's coordinates as two float64 of its complex value
        self._origin = np.array([self.ox, self.oy])
        self._last = np.array([self.nx - 1.0, self.ny - 1.0])
        self._lowest = np.array([max(self.nx - 2, 0), max(self.ny - 2, 0)], dtype=np.int64)
        self._flat_of = np.array([1, self.nx], dtype=np.int64)  # (column, row) -> flat index
        self._corners = np.array([0, self.dx, self.dy, self.dy + self.dx], dtype=np.int64)
        self.goal = complex(goal[0], goal[1])
        self.goal_xy = goal
        gi, gj = (int(k) for k in np.clip(np.floor((goal - [self.ox, self.oy]) / self.h), 0,
                                          [self.nx - 1, self.ny - 1]))
        self.goal_flat = gj * self.nx + gi
        if guidance.goal_cell is not None and guidance.goal_cell != (gj, gi):
            raise ValueError(
                f"goal {goal.tolist()} is in cell {(gj, gi)}, but the guidance field leads to cell "
                f"{guidance.goal_cell} (the goal it was solved for): solve for this goal first")
        self.radius, self.step = radius, step
        self.longest = max(longest, step)
        self.stall_after = int(4 * max(self.h / step, 1.0)) + 4
        # a step may be long where no blocked cell (nor the map edge) is within its reach: chessboard distance
        self.room = cheb if self.longest > step else None
        self._fallback: np.ndarray | None = None
        self._labels: np.ndarray | None = None

    # ------------------------------------------------------------------ field and cells
    def sample(self, z: np.ndarray) -> np.ndarray:
        """Unit guidance (complex) at points z, bilinear with the edge half-cells clamped; 0 where it vanishes.

        Both axes at once on the points' (x, y) pairs, the four corners in one gather.
        """
        xy = _pairs(z)
        f = np.minimum(np.maximum((xy - self._origin) / self.h - 0.5, 0.0), self._last)
        low = np.minimum(f.astype(np.int64), self._lowest)
        t = f - low
        u = 1.0 - t
        g = self.g.take((low @ self._flat_of)[:, None] + self._corners)
        rows = g[:, 0::2] * u[:, :1] + g[:, 1::2] * t[:, :1]  # along x on the lower and the upper row
        d = rows[:, 0] * u[:, 1] + rows[:, 1] * t[:, 1]
        n = np.abs(d)
        out = d / np.maximum(n, 1e-12)
        vanish = ~(n > 1e-12)
        if np.count_nonzero(vanish):  # (count_nonzero: the cheapest test on a few paths' arrays)
            out[vanish] = 0.0
        return out

    def cells(self, z: np.ndarray) -> np.ndarray:
        """Cell (column, row) of points z, shape (n, 2) (unclipped: -1 or n outside)."""
        return np.floor((_pairs(z) - self._origin) / self.h).astype(np.int64)

    def inside(self, z: np.ndarray) -> np.ndarray:
        return (z.real >= self.ox) & (z.real <= self.hi_x) & (z.imag >= self.oy) & (z.imag <= self.hi_y)

    def descend(self, flat: np.ndarray) -> np.ndarray:
        """The guard's move from cells ``flat``: :func:`navigation.descent_neighbour_cells`'s rule (-1: none).

        Its first rule (the lowest axis neighbour lower by more than ``PLATEAU_TOL``) is read off the
        four neighbours here; only a cell without one (a plateau) needs the whole map's table.
        """
        nx, ny = self.nx, self.ny
        i, j = flat % nx, flat // nx
        own = self.v_flat[flat]
        best = np.full(flat.shape, -1, dtype=np.int64)
        best_v = own - PLATEAU_TOL
        for di, dj in ((0, -1), (0, 1), (-1, 0), (1, 0)):  # navigation's order: rows -1, +1, then columns
            ii, jj = i + di, j + dj
            ok = (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny)
            nb = np.where(ok, jj * nx + ii, 0)
            ok &= self.free_flat[nb]
            nv = np.where(ok, self.v_flat[nb], np.inf)
            better = nv < best_v
            best = np.where(better, nb, best)
            best_v = np.where(better, nv, best_v)
        best[flat == self.goal_flat] = -1
        # a cell at V >= 1 with no lower free neighbour is not the start cell: no move (a plateau needs V < 1)
        plateau = (best < 0) & (own < 1.0) & (flat != self.goal_flat)
        if np.any(plateau):
            if self._fallback is None:
                mask = self.free & (self.v < 1.0) | _start_cells(self.v, self.free)
                self._fallback = descent_neighbour_cells(self.v, mask, (self.goal_flat // nx, self.goal_flat % nx))
            best[plateau] = self._fallback[flat[plateau]]
        return best

    def connected(self, flat: np.ndarray) -> np.ndarray:
        """Whether the free cells ``flat`` join the goal's free region (face neighbours)."""
        if self._labels is None:
            self._labels = MAP_CACHE.get(self.ws, ("labels",), lambda: ndimage.label(self.free)[0].ravel())
        return self._labels[flat] == self._labels[self.goal_flat]

    def arrived(self, z: np.ndarray, flat: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """In the goal cell, or within the radius (``dist``: from the goal) with a clear straight segment to it."""
        out = flat == self.goal_flat
        check = dist <= self.radius
        if not np.count_nonzero(check):
            return out
        check &= ~out
        if np.count_nonzero(check):
            a = np.stack([z[check].real, z[check].imag], axis=1)
            out[check] = segments_clear(self.ws, a, np.broadcast_to(self.goal_xy, a.shape))
        return out

    # ------------------------------------------------------------------ the step loop
    #: Steps between two branch-and-bound passes over the launch fan (:class:`_Bound`), once a path arrived (and a
    #: pass at every arrival).
    PRUNE_EVERY = 16
    #: Branch and bound on (off: every ray is traced to its end, then the cheapest arrived one kept).
    PRUNE = True

    def run(self, pts: np.ndarray, limit: int, bound: _Bound | None = None) -> list[PathResult]:
        """Trace from every start; with ``bound``, drop paths that cannot be the cheapest (status ``"pruned"``).

        A dropped path's points are its start only. The running paths' state is held compacted (one entry per
        running path, in start order): point, cell, V there, lowest V so far, steps since it fell, next step
        length, step and guard counts; a path that ends leaves it, its counts written back.
        """
        n = pts.shape[0]
        nx = self.nx
        z = pts[:, 0] + 1j * pts[:, 1]
        cell = self.cells(z)
        ins = self.inside(z)
        flat = np.where(ins, np.minimum(np.maximum(cell[:, 1], 0), self.ny - 1) * nx
                        + np.minimum(np.maximum(cell[:, 0], 0), nx - 1), 0)
        status = np.zeros(n, dtype=np.int8)  # _STATUS: running, reached, collision, unreachable, stalled, pruned
        status[~ins | ~self.free_flat[flat]] = 2
        idx = np.flatnonzero(status == 0)
        if idx.size:
            status[idx[~self.connected(flat[idx])]] = 3
        steps = np.zeros(n, dtype=np.int64)
        guards = np.zeros(n, dtype=np.int64)
        log_id: list[np.ndarray] = []
        log_z: list[np.ndarray] = []
        log_len: list[np.ndarray] = []
        arrived: list[np.ndarray] = []  # arrived since the bound's last pass
        act = np.flatnonzero(status == 0)
        za, fa = z[act], flat[act]
        va = self.v_flat[fa]  # V in each path's cell
        state = [va.copy(), np.zeros(act.size, dtype=np.int64), np.full(act.size, self.step),
                 np.zeros(act.size, dtype=np.int64), np.zeros(act.size, dtype=np.int64)]
        # state: the lowest V so far, steps since it fell, the next step's proposed length, steps, guard moves
        dist = np.abs(za - self.goal)  # each path's distance to the goal, at the top of every step
        n_reached = 0

        def leave(keep: np.ndarray, code: int | None) -> None:
            nonlocal act, za, fa, va, dist
            gone = act[~keep]
            if code is not None:
                status[gone] = code
            steps[gone], guards[gone] = state[3][~keep], state[4][~keep]
            act, za, fa, va, dist = act[keep], za[keep], fa[keep], va[keep], dist[keep]
            state[:] = [x[keep] for x in state]

        for it in range(limit):
            if act.size == 0:
                break
            dist = np.abs(za - self.goal)
            done = self.arrived(za, fa, dist)
            n_done = int(np.count_nonzero(done))
            if n_done:
                arrived.append(act[done])
                n_reached += n_done
                leave(~done, 1)
            # the bound: once a path arrived, at every arrival and every PRUNE_EVERY steps (the rays' costs so far
            # grow between arrivals)
            if bound is not None and n_reached and self.PRUNE and (n_done or it % self.PRUNE_EVERY == 0
                                                                   or act.size == 0):
                keep = self._prune(bound, status, act, log_id, log_z, arrived)
                if np.count_nonzero(keep) < keep.size:
                    leave(keep, None)
            if act.size == 0:
                break
            best_v, since, span, n_steps, n_guards = state
            n_steps += 1
            z_new, f_new, ok, length, turn = self._step(za, fa, span, since, va, dist)
            if np.count_nonzero(ok) < ok.size:
                gi = np.flatnonzero(~ok)
                nxt = self.descend(fa[gi])
                stuck = nxt < 0
                mv, nc = gi[~stuck], nxt[~stuck]
                f_new[mv] = nc
                z_new[mv] = self.ox + (nc % nx + 0.5) * self.h + 1j * (self.oy + (nc // nx + 0.5) * self.h)
                length[mv] = self.step
                n_guards[mv] += 1
                if np.count_nonzero(stuck):
                    moving = np.ones(act.size, dtype=bool)
                    moving[gi[stuck]] = False
                    z_new, f_new, length, turn = z_new[moving], f_new[moving], length[moving], turn[moving]
                    leave(moving, 4)
                    best_v, since, span, n_steps, n_guards = state
            log_id.append(act)
            log_z.append(z_new)
            log_len.append(length)
            vv = self.v_flat[f_new]
            better = vv < best_v
            state[0] = np.minimum(vv, best_v)  # vv where better (V is never NaN)
            since = since + 1
            since[better] = 0
            state[1] = since
            # the next step: twice as long where this one turned by less than a quarter of the tolerance
            # (the gap grows with the square of the length), as long where it turned more (1 + grow: 2.0 or 1.0)
            grow = 4.0 * turn <= CURVE_TOLERANCE_CELLS * self.h
            state[2] = np.minimum(np.maximum(np.add(1.0, grow) * length, self.step), self.longest)
            za, fa, va = z_new, f_new, vv
        else:
            if act.size:
                done = self.arrived(za, fa, np.abs(za - self.goal))
                status[act[done]] = 1
                arrived.append(act[done])
        steps[act], guards[act] = state[3], state[4]
        if bound is not None:
            self._prune(bound, status, np.zeros(0, dtype=np.int64), log_id, log_z, arrived)
        return self._results(pts, status, steps, guards, log_id, log_z, log_len)

    def _prune(self, bound: _Bound, status: np.ndarray, act: np.ndarray, log_id: list[np.ndarray],
               log_z: list[np.ndarray], arrived: list[np.ndarray]) -> np.ndarray:
        """Bring the bound up to date, mark the running paths already dearer than an arrived one; the others."""
        bound.add(log_id, log_z)
        if arrived:
            bound.arrive(np.concatenate(arrived), self.goal)
            arrived.clear()
        reached = status == 1
        if act.size == 0 or not reached.any():
            return np.ones(act.size, dtype=bool)
        best = float(bound.total[reached].min())
        # U only grows, by at least the bound on what is still to come: these cannot end below best
        dear = bound.total[act] + bound.still_to_come(act, self.goal) > best * (1.0 + 1e-9) + 1e-12
        status[act[dear]] = 5
        return ~dear

    def _step(self, za: np.ndarray, fa: np.ndarray, span: np.ndarray, since: np.ndarray, va: np.ndarray,
              dist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One midpoint step of every active path: (new points, their cells, accepted, lengths, Euler gaps).

        ``va``: V in the paths' cells, ``dist``: their distances to the goal. A long step whose midpoint direction
        vanishes (a cell without guidance within reach) turns by at least its length, so it is halved down to a
        plain step like a sharp turn.
        """
        step, nx = self.step, self.nx
        k1 = self.sample(za)
        src = va >= 1.0  # the point source: leave along the cell's own direction, short steps
        n_src = np.count_nonzero(src)
        if self.room is not None:
            length = np.minimum(np.minimum(span, self.room[fa]), np.maximum(dist - self.radius, step))
            length = np.maximum(length, step)  # at least a plain step, a plain one from the source
            if n_src:
                length[src] = step
        else:
            length = np.full(za.shape, step)
        q = za + 0.5 * length * k1
        long_ = length > step
        if np.count_nonzero(long_) == long_.size:
            k2 = self.sample(q)
        else:
            k2 = np.where(self.inside(q), self.sample(q), 0.0)
        if n_src:
            k2[src] = self.g[fa[src]]
        gap = np.abs(k2 - k1)
        tol = CURVE_TOLERANCE_CELLS * self.h
        for _ in range(_MAX_HALVINGS):
            sharp = long_ & (length * gap > tol)
            if not np.count_nonzero(sharp):
                break
            length[sharp] = np.maximum(0.5 * length[sharp], step)
            q_s = za[sharp] + 0.5 * length[sharp] * k1[sharp]
            k2[sharp] = self.sample(q_s)
            gap[sharp] = np.abs(k2[sharp] - k1[sharp])
            long_ = length > step
        else:  # still too sharp after the halvings: a plain step there
            sharp = long_ & (length * gap > tol)
            if np.count_nonzero(sharp):
                length[sharp] = step
                q_s = za[sharp] + 0.5 * step * k1[sharp]
                k2[sharp] = np.where(self.inside(q_s), self.sample(q_s), 0.0)
                gap[sharp] = np.abs(k2[sharp] - k1[sharp])
                long_ = length > step
        turn = length * gap
        z_new = za + length * k2
        cell = self.cells(z_new)
        ok = (np.abs(k2) > 0.5) & (since <= self.stall_after)
        if np.count_nonzero(long_) == long_.size:  # no blocked cell nor the map edge within reach of any: no guard
            return z_new, cell @ self._flat_of, ok, length, turn
        ci, cj = cell[:, 0], cell[:, 1]
        oi, oj = fa % nx, fa // nx
        inside = self.inside(z_new) & (ci >= 0) & (ci < nx) & (cj >= 0) & (cj < self.ny)
        f_new = np.where(inside, cj * nx + ci, fa)
        ok &= inside
        # a plain step: at most one cell per axis, into a free cell, without cutting a blocked corner
        near = (np.abs(ci - oi) <= 1) & (np.abs(cj - oj) <= 1)
        corner_a = np.where(inside, oj * nx + np.minimum(np.maximum(ci, 0), nx - 1), fa)
        corner_b = np.where(inside, np.minimum(np.maximum(cj, 0), self.ny - 1) * nx + oi, fa)
        box = self.free_flat[f_new] & self.free_flat[corner_a] & self.free_flat[corner_b]
        ok &= long_ | (near & box)
        return z_new, f_new, ok, length, turn

    def _results(self, pts: np.ndarray, status: np.ndarray, steps: np.ndarray, guards: np.ndarray,
                 log_id: list[np.ndarray], log_z: list[np.ndarray], log_len: list[np.ndarray]) -> list[PathResult]:
        """Per path: the start, every step's end (a long step written every ``step`` along its chord)."""
        n = pts.shape[0]
        if log_id:
            ids = np.concatenate(log_id)
            zs = np.concatenate(log_z)
            ks = np.maximum(np.ceil(np.concatenate(log_len) / self.step - 1e-9), 1.0).astype(np.int64)
            order = np.argsort(ids, kind="stable")
            ids, zs, ks = ids[order], zs[order], ks[order]
            bounds = np.searchsorted(ids, np.arange(n + 1))
        else:
            ids = zs = np.zeros(0)
            ks = np.zeros(0, dtype=np.int64)
            bounds = np.zeros(n + 1, dtype=np.int64)
        names = {0: "max-steps", 1: "reached", 2: "collision", 3: "unreachable", 4: "stalled", 5: "pruned"}
        out = []
        for i in range(n):
            z0 = complex(pts[i, 0], pts[i, 1])
            if status[i] in (2, 3):
                out.append(PathResult(pts[i][None].copy(), False, names[int(status[i])], 0, 0))
                continue
            if status[i] == 5:  # a dropped ray: only its status is read (trace_path keeps an arrived path)
                out.append(PathResult(pts[i][None].copy(), False, "pruned", int(steps[i]), int(guards[i])))
                continue
            ends = zs[bounds[i]:bounds[i + 1]]
            k = ks[bounds[i]:bounds[i + 1]]
            path = _densify(z0, ends, k)
            if status[i] == 1 and abs(path[-1] - self.goal) > 0:
                path = np.append(path, self.goal)
            xy = np.stack([path.real, path.imag], axis=1)
            out.append(PathResult(xy, bool(status[i] == 1), names[int(status[i])], int(steps[i]), int(guards[i])))
        return out


def _map_tables(ws: Workspace) -> tuple[np.ndarray, int, np.ndarray]:
    """The tracer's tables of a map (kept in ``MAP_CACHE``): free cells, their count, each cell's room.

    The room for a step without guard: ``(d - 1) h`` shrunk by 1e-9, d the chessboard distance to a blocked cell or
    the map edge.
    """
    free = ws.free
    cheb = ndimage.distance_transform_cdt(np.pad(free, 1), metric="chessboard")[1:-1, 1:-1]
    return free, int(np.count_nonzero(free)), np.maximum(cheb.ravel() - 1.0, 0.0) * ws.resolution_m * (1.0 - 1e-9)


def _pairs(z: np.ndarray) -> np.ndarray:
    """The (x, y) = (real, imag) pairs of complex points, shape (n, 2): a view where ``z`` is contiguous."""
    return np.ascontiguousarray(z, dtype=np.complex128).view(np.float64).reshape(-1, 2)


def _densify(z0: complex, ends: np.ndarray, k: np.ndarray) -> np.ndarray:
    """The polyline z0, ends[0], ends[1], ... with every step split into ``k[m]`` pieces (:func:`_chord_points`)."""
    if ends.size == 0:
        return np.array([z0])
    prev = np.concatenate([[z0], ends[:-1]])
    return np.concatenate([[z0], _chord_points(prev, ends, k)])


def _start_cells(v: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Free cells at V = 1 that touch a lower free cell (the start cell), as navigation's guard sees them."""
    touch = np.zeros(v.shape, dtype=bool)
    pad_v = np.pad(v, 1, constant_values=np.inf)
    pad_f = np.pad(free, 1, constant_values=False)
    for dj, di in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        sl = (slice(1 + dj, pad_v.shape[0] - 1 + dj), slice(1 + di, pad_v.shape[1] - 1 + di))
        touch |= pad_f[sl] & (pad_v[sl] < 1.0)
    return free & (v >= 1.0) & touch
