"""Time-varying forecasts: a scenario suite, the time-dependent reference and one flight evaluator.

Used by ``benchmarks/bench_time_varying.py`` (the table) and ``tests/test_time_reference.py``.

Suite (:func:`build_suite`)
    Six forecasts on a 1 km map (125 x 125 cells of 8 m by default), airspeed 15 m/s, each an ordered
    list of ``DriftTemplate`` with ``valid_from_s`` stamps plus a ``Workspace``, a start and a goal (cell
    centres). Winds stay below 0.6 x airspeed, except in the one gate of ``gate-wait`` (see there: with
    every wind below the airspeed no wait is ever strictly optimal).

Reference (:func:`time_dependent_reference`)
    A label-setting Dijkstra (heapq) on the 16-connected grid of free cells. Edge a -> b (length L,
    unit e) takes ``L/2 (1/gs_a + 1/gs_b)`` with the Zermelo ground speed
    ``gs = w.e + sqrt(va^2 - |w x e|^2)`` in the template that holds when the edge is STARTED (wind at
    the two cell centres); an edge whose straight segment touches an obstacle cell, or with
    ``gs <= 0`` (or no real root) at either end, is removed. At a node reached at L(a) the vehicle may
    leave at L(a) or wait until any later switch time T_k and leave then. The earliest arrival through
    an edge is then non-decreasing in the time one reaches its tail (FIFO), so label-setting gives the
    exact earliest arrival of this discretisation. Written here, independently of the planner (only
    the idea of the conservative segment-cell test is shared with ``hpf_planner.time_optimal``).

Evaluator (:func:`fly_legs`, :func:`fly_plan`)
    Kinematic Zermelo flight at airspeed va through the TRUE time-varying wind (``Forecast.sample`` at
    the current time): every step (dt 0.1 s, RK2 midpoint, steps cut at the switch times) the ground
    track is the active guidance field's unit direction at the position and the ground speed the Zermelo
    one along it (where the track cannot be held, heading along it and drifting: ``va e + w``). A leg with
    a hold first holds in place until its start time (a kinematic hold orbit). A leg ends at its
    breakaway point: within ``switch_radius_m`` of it, or at the closest approach once within
    ``capture_radius_m``; the last leg ends within ``target_radius_m`` of the goal, from where the remaining
    straight stretch is timed at the Zermelo ground speed (so every arrival is AT the goal point, as the
    reference's). No re-planning in flight: the plan is flown as it was made.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace

__all__ = [
    "AIRSPEED", "TVCase", "build_suite", "RefResult", "time_dependent_reference", "edge_times", "OFFSETS_16",
    "Leg", "Flight", "fly_legs", "fly_plan", "plan_legs", "uniform_field", "straight_field",
]

AIRSPEED = 15.0
#: Evaluator step, s.
DT_S = 0.1


# ============================================================================ suite


@dataclass
class TVCase:
    """One time-varying scenario."""

    name: str
    ws: Workspace
    templates: list[DriftTemplate]
    start: tuple[float, float]
    goal: tuple[float, float]
    note: str = ""

    @property
    def forecast(self) -> Forecast:
        return Forecast(self.templates)

    @property
    def max_wind(self) -> float:
        return float(max(np.max(t.speed) for t in self.templates))


def _boxes(grid: GridSpec, boxes: Sequence[tuple[float, float, float, float]]) -> np.ndarray:
    x, y = grid.cell_centres()
    occ = np.zeros(grid.shape, bool)
    for x0, x1, y0, y1 in boxes:
        occ |= (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    return occ


def _uniform(grid: GridSpec, u: float, v: float, t: float | None, name: str = "") -> DriftTemplate:
    return DriftTemplate.from_uv(grid, np.full(grid.shape, float(u)), np.full(grid.shape, float(v)),
                                 valid_from_s=t, name=name or f"uniform u={u:g} v={v:g}")


def _blob(grid: GridSpec, x0: float, x1: float, y0: float, y1: float, edge: float) -> np.ndarray:
    """1 inside the box, raised-cosine to 0 over ``edge`` m outside it."""
    x, y = grid.cell_centres()

    def ramp(d: np.ndarray) -> np.ndarray:
        s = np.clip(d / edge, 0.0, 1.0)
        return 0.5 * (1.0 + np.cos(np.pi * s))

    dx = np.maximum(np.maximum(x0 - x, x - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - y, y - y1), 0.0)
    return ramp(dx) * ramp(dy)


def build_suite(n: int = 125) -> list[TVCase]:
    """The six time-varying scenarios on an n x n grid of the 1 km square (n = 125: 8 m cells, centres 4 + 8 i).

    Starts and goals are cell centres at n = 125 (for other n they are snapped to the nearest centre).
    """
    h = 1000.0 / n
    grid = GridSpec.square((0.0, 0.0), h, (n, n))

    def centre(p: tuple[float, float]) -> tuple[float, float]:
        i = np.clip(np.floor(np.asarray(p) / h), 0, n - 1)
        return (float((i[0] + 0.5) * h), float((i[1] + 0.5) * h))

    cases: list[TVCase] = []
    # (1) a vortex that reverses its sense mid-flight, behind a wall with two gaps (path_quality's map)
    wall = [(490.0, 510.0, 0.0, 200.0), (490.0, 510.0, 280.0, 720.0), (490.0, 510.0, 800.0, 1000.0)]
    cases.append(TVCase(
        "vortex-reversing", Workspace(grid, _boxes(grid, wall)),
        [make_scenario("vortex:direction=ccw,strength=7", grid, valid_from_s=0.0),
         make_scenario("vortex:direction=cw,strength=7", grid, valid_from_s=20.0)],
        centre((148.0, 500.0)), centre((852.0, 500.0)),
        "Rankine vortex 7 m/s ccw, cw from 20 s; wall at x 490-510 with gaps at y 200-280 and 720-800",
    ))
    # (2) a headwind jet that appears after take-off on the straight line, a block north of the line
    calm = DriftTemplate.zeros(grid, valid_from_s=0.0, name="calm")
    cases.append(TVCase(
        "jet-appears", Workspace(grid, _boxes(grid, [(450.0, 550.0, 650.0, 850.0)])),
        [calm, make_scenario("jet:u=-8.5,v=0,width=300", grid, valid_from_s=12.0)],
        centre((100.0, 500.0)), centre((900.0, 500.0)),
        "calm, then from 12 s a westward 8.5 m/s jet 300 m wide on the straight line east; a block north of it",
    ))
    # (3) a tidal current turning E -> N -> W -> S (6 m/s) among islands
    islands = [(250.0, 350.0, 200.0, 420.0), (430.0, 570.0, 480.0, 560.0), (620.0, 760.0, 250.0, 330.0),
               (300.0, 380.0, 650.0, 820.0), (650.0, 720.0, 600.0, 760.0)]
    tide = [_uniform(grid, 6.0, 0.0, 0.0, "tide east"), _uniform(grid, 0.0, 6.0, 25.0, "tide north"),
            _uniform(grid, -6.0, 0.0, 50.0, "tide west"), _uniform(grid, 0.0, -6.0, 75.0, "tide south")]
    cases.append(TVCase(
        "tide-turning", Workspace(grid, _boxes(grid, islands)), tide,
        centre((100.0, 100.0)), centre((900.0, 900.0)),
        "uniform 6 m/s current toward E, N from 25 s, W from 50 s, S from 75 s; five islands",
    ))
    # (4) four templates: the time-dependent double gyre at four phases, three boxes
    gyre_boxes = [(300.0, 380.0, 300.0, 700.0), (620.0, 700.0, 150.0, 450.0), (620.0, 700.0, 600.0, 900.0)]
    gyres = [make_scenario(f"double-gyre:strength=7,epsilon=0.45,t={t:g}", grid, valid_from_s=float(s))
             for t, s in ((0.0, 0.0), (2.5, 20.0), (5.0, 40.0), (7.5, 60.0))]
    cases.append(TVCase(
        "gyre-four", Workspace(grid, _boxes(grid, gyre_boxes)), gyres,
        centre((100.0, 150.0)), centre((900.0, 850.0)),
        "double gyre 7 m/s, epsilon 0.45, model times 0 / 2.5 / 5 / 7.5 stamped 0 / 20 / 40 / 60 s; three boxes",
    ))
    # (5) waiting is truly optimal: the only gap of a wall is closed by a headwind above the airspeed until 35 s.
    # (With every wind below the airspeed a wait never pays: flying the same route on at once stays ahead of the
    # waiting vehicle all the way, so the optimum needs a place that cannot be crossed for a while.)
    gate = [(480.0, 520.0, 0.0, 440.0), (480.0, 520.0, 560.0, 1000.0)]
    blob = _blob(grid, 460.0, 540.0, 440.0, 560.0, 40.0)
    closed = DriftTemplate.from_uv(grid, -1.2 * AIRSPEED * blob, np.zeros(grid.shape), valid_from_s=0.0,
                                   name="gate closed: 18 m/s headwind in the gap")
    opened = DriftTemplate.from_uv(grid, 6.0 * blob, np.zeros(grid.shape), valid_from_s=35.0,
                                   name="gate open: 6 m/s tailwind in the gap")
    cases.append(TVCase(
        "gate-wait", Workspace(grid, _boxes(grid, gate)), [closed, opened],
        centre((100.0, 500.0)), centre((900.0, 500.0)),
        "wall at x 480-520, gap y 440-560 blown shut by an 18 m/s (1.2 va) headwind until 35 s, then a 6 m/s "
        "tailwind there; calm elsewhere",
    ))
    # (6) the first template's policy alone is optimal: the second template holds only after the arrival
    rng = np.random.default_rng(4)
    boxes: list[tuple[float, float, float, float]] = []
    while len(boxes) < 8:
        cx, cy = rng.uniform(150, 850, 2)
        w, hh = rng.uniform(40, 140, 2)
        if np.hypot(cx - 100, cy - 100) > 180 and np.hypot(cx - 900, cy - 900) > 180:
            boxes.append((cx - w / 2, cx + w / 2, cy - hh / 2, cy + hh / 2))
    cases.append(TVCase(
        "late-change", Workspace(grid, _boxes(grid, boxes)),
        [make_scenario("random:seed=4,scale=100,strength=7", grid, valid_from_s=0.0),
         make_scenario("random:seed=5,scale=100,strength=7", grid, valid_from_s=100.0)],
        centre((100.0, 100.0)), centre((900.0, 900.0)),
        "random divergence-free field (7 m/s, seed 4) with 8 boxes; another one (seed 5) from 100 s, after any "
        "sensible arrival: the first template's policy alone is optimal",
    ))
    return cases


# ============================================================================ reference

#: 16-connected offsets (dx, dy) in cells.
OFFSETS_16 = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1),
              (1, 2), (2, 1), (-1, 2), (-2, 1), (1, -2), (2, -1), (-1, -2), (-2, -1)]


def _touched(ox: int, oy: int) -> list[tuple[int, int]]:
    """(drow, dcol) of every cell the segment centre -> centre + (ox, oy) cells touches (borders: both sides)."""
    out: set[tuple[int, int]] = set()
    n = 8 * max(abs(ox), abs(oy))
    for s in np.linspace(0.0, 1.0, n + 1):
        for er in (-1e-7, 1e-7):
            for ec in (-1e-7, 1e-7):
                out.add((int(math.floor(s * oy + 0.5 + er)), int(math.floor(s * ox + 0.5 + ec))))
    return sorted(out)


def _clear(free: np.ndarray, ox: int, oy: int) -> np.ndarray:
    """(ny, nx) bool: the segment from the cell to cell + (ox, oy) stays on free cells inside the grid."""
    ny, nx = free.shape
    p = 3
    padded = np.pad(free, p, constant_values=False)
    ok = free.copy()
    for dr, dc in _touched(ox, oy):
        ok &= padded[p + dr: p + dr + ny, p + dc: p + dc + nx]
    return ok


def _gs(wx: np.ndarray, wy: np.ndarray, ex: float, ey: float, va: float) -> np.ndarray:
    """Zermelo ground speed along unit (ex, ey); nan where the track cannot be held or gs <= 0."""
    along = wx * ex + wy * ey
    cross = wx * ey - wy * ex
    disc = va * va - cross * cross
    gs = along + np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0.0) & (gs > 0.0), gs, np.nan)


def edge_times(ws: Workspace, template: DriftTemplate, va: float) -> np.ndarray:
    """(16, ny, nx) time of each 16-connected edge leaving each cell in ``template`` (inf: no edge)."""
    grid = ws.grid
    ny, nx = grid.shape
    hx, hy = grid.spacing_m[0], grid.spacing_m[1]
    free = ~np.asarray(ws.occupied, bool)
    u, v = template.on_grid(grid).components[:2]
    out = np.full((len(OFFSETS_16), ny, nx), np.inf)
    for k, (ox, oy) in enumerate(OFFSETS_16):
        dx, dy = ox * hx, oy * hy
        length = math.hypot(dx, dy)
        ex, ey = dx / length, dy / length
        gs_a = _gs(u, v, ex, ey, va)
        ub = np.zeros_like(u)
        vb = np.zeros_like(v)
        r0, r1 = max(0, -oy), min(ny, ny - oy)
        c0, c1 = max(0, -ox), min(nx, nx - ox)
        ub[r0:r1, c0:c1] = u[r0 + oy: r1 + oy, c0 + ox: c1 + ox]
        vb[r0:r1, c0:c1] = v[r0 + oy: r1 + oy, c0 + ox: c1 + ox]
        gs_b = _gs(ub, vb, ex, ey, va)
        t = 0.5 * length * (1.0 / gs_a + 1.0 / gs_b)
        inside = np.zeros((ny, nx), bool)
        inside[r0:r1, c0:c1] = True
        ok = inside & _clear(free, ox, oy) & np.isfinite(t)
        out[k][ok] = t[ok]
    return out


@dataclass
class RefResult:
    """The reference's answer.

    arrival_s : earliest arrival at the goal cell (inf: unreachable).
    cells : (k, 2) (row, col) of the path, start first; points : (k, 2) their centres (x, y).
    arrive_s, depart_s : (k,) when each path cell is reached and left (the goal: left = reached).
    wait_s : total wait; waits : [(cell index on the path, x, y, seconds)] of every wait.
    templates_used : template index of every edge (the one that holds at its departure).
    label_s : (ny, nx) earliest arrival of every cell (inf: not reached; only complete with ``full``).
    seconds : wall time of the search.
    """

    arrival_s: float
    cells: np.ndarray
    points: np.ndarray
    arrive_s: np.ndarray
    depart_s: np.ndarray
    wait_s: float
    waits: list[tuple[int, float, float, float]]
    templates_used: np.ndarray
    label_s: np.ndarray
    seconds: float

    @property
    def switches(self) -> int:
        """Changes of the template along the path (the reference's 'breakaways')."""
        tu = self.templates_used
        return int(np.count_nonzero(np.diff(tu))) if tu.size > 1 else 0


def time_dependent_reference(
    ws: Workspace, templates: Sequence[DriftTemplate] | Forecast, start: Sequence[float], goal: Sequence[float], *,
    airspeed_mps: float = AIRSPEED, start_time_s: float = 0.0, full: bool = False,
) -> RefResult:
    """Earliest arrival at ``goal``'s cell from ``start``'s cell leaving at ``start_time_s`` (module docstring).

    ``full``: settle every reachable cell (the whole arrival-time field) instead of stopping at the goal.
    """
    t0 = time.perf_counter()
    fc = templates if isinstance(templates, Forecast) else Forecast(list(templates))
    grid = ws.grid
    ny, nx = grid.shape
    nflat = ny * nx
    free = ~np.asarray(ws.occupied, bool)
    s_rc = tuple(int(i) for i in grid.cell_index(np.asarray(start, float)[None])[0])
    g_rc = tuple(int(i) for i in grid.cell_index(np.asarray(goal, float)[None])[0])
    for name, rc in (("start", s_rc), ("goal", g_rc)):
        if not (0 <= rc[0] < ny and 0 <= rc[1] < nx) or not free[rc]:
            raise ValueError(f"{name} {rc} is not a free cell")
    # per template, (nflat, 16) edge times; the neighbours' flat indices
    times = np.stack([edge_times(ws, t, airspeed_mps).reshape(len(OFFSETS_16), nflat).T for t in fc.templates])
    rr, cc = np.divmod(np.arange(nflat), nx)
    nb = np.empty((nflat, len(OFFSETS_16)), np.int64)
    for k, (ox, oy) in enumerate(OFFSETS_16):
        nb[:, k] = np.clip(rr + oy, 0, ny - 1) * nx + np.clip(cc + ox, 0, nx - 1)
    stamps = [float(s) for s in fc.starts if math.isfinite(s)]
    label = np.full(nflat, np.inf)
    pred = np.full(nflat, -1, np.int64)
    dep = np.full(nflat, np.nan)  # departure time from pred (wait included)
    done = np.zeros(nflat, bool)
    src = s_rc[0] * nx + s_rc[1]
    dst = g_rc[0] * nx + g_rc[1]
    label[src] = float(start_time_s)
    heap = [(float(start_time_s), src)]
    while heap:
        la, a = heapq.heappop(heap)
        if done[a]:
            continue
        done[a] = True
        if a == dst and not full:
            break
        departs = [la] + [s for s in stamps if s > la]
        best = None
        best_dep = None
        for td in departs:
            arr = td + times[fc.index_at(td), a]
            if best is None:
                best, best_dep = arr, np.full(arr.shape, td)
            else:
                better = arr < best
                best = np.where(better, arr, best)
                best_dep = np.where(better, td, best_dep)
        nbr = nb[a]
        improve = (best < label[nbr]) & ~done[nbr]
        for k in np.flatnonzero(improve):
            b = int(nbr[k])
            label[b] = best[k]
            pred[b] = a
            dep[b] = best_dep[k]
            heapq.heappush(heap, (float(best[k]), b))
    arrival = float(label[dst])
    path = [dst] if math.isfinite(arrival) else []
    while path and path[-1] != src:
        path.append(int(pred[path[-1]]))
    path.reverse()
    cells = np.array([divmod(p, nx) for p in path], dtype=np.int64).reshape(-1, 2)
    xs, ys = grid.cell_centres()
    points = np.stack([xs[cells[:, 0], cells[:, 1]], ys[cells[:, 0], cells[:, 1]]], axis=1) if path else \
        np.zeros((0, 2))
    arrive = label[path] if path else np.zeros(0)
    depart = np.append(dep[path[1:]], arrival) if path else np.zeros(0)
    waits = [(i, float(points[i, 0]), float(points[i, 1]), float(depart[i] - arrive[i]))
             for i in range(len(path) - 1) if depart[i] - arrive[i] > 1e-9]
    used = np.array([fc.index_at(depart[i]) for i in range(len(path) - 1)], dtype=np.int64)
    lab = label.reshape(grid.shape)
    if not full:
        lab = np.where(done.reshape(grid.shape), lab, np.inf)
    return RefResult(arrival, cells, points, arrive, depart, float(sum(w[3] for w in waits)), waits, used, lab,
                     time.perf_counter() - t0)


# ============================================================================ evaluator


@dataclass
class Leg:
    """One stretch of a flight: hold until ``hold_until_s``, then follow ``field`` until ``end`` (None: the goal)."""

    field: GuidanceField
    end: np.ndarray | None = None
    hold_until_s: float | None = None
    label: str = ""


@dataclass
class Flight:
    """What the evaluator measured."""

    arrival_s: float  # time at the goal (or when the flight ended)
    reached: bool
    status: str
    wait_s: float  # time held
    switches: int  # legs begun after the first
    airborne_s: float
    track: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))  # (n, 3): t, x, y
    stalled_s: float = 0.0  # airborne time in which the track could not be held (wind too strong against it)


def _ground_velocity(e: np.ndarray, w: np.ndarray, va: float) -> tuple[np.ndarray, bool]:
    """Ground velocity holding the track e (Zermelo) and True; where it cannot be held, heading along e:
    ``va e + w`` and False."""
    along = float(e @ w)
    cross = float(e[0] * w[1] - e[1] * w[0])
    disc = va * va - cross * cross
    if disc >= 0.0:
        gs = along + math.sqrt(disc)
        if gs > 0.0:
            return gs * e, True
    return va * e + w, False


def fly_legs(
    ws: Workspace, forecast: Forecast, legs: Sequence[Leg], start: Sequence[float], goal: Sequence[float], *,
    airspeed_mps: float = AIRSPEED, start_time_s: float = 0.0, dt_s: float = DT_S, time_limit_s: float = 600.0,
    switch_radius_m: float | None = None, capture_radius_m: float | None = None,
    target_radius_m: float | None = None, keep_track: bool = True,
) -> Flight:
    """Fly ``legs`` in turn from ``start`` through ``forecast`` (module docstring). Radii default to 1, 6 and
    sqrt(2) cells (the last = ``integrate_path``'s target radius)."""
    h = ws.grid.resolution_m
    r_sw = h if switch_radius_m is None else switch_radius_m
    r_cap = 6.0 * h if capture_radius_m is None else capture_radius_m
    r_goal = h * math.sqrt(2.0) if target_radius_m is None else target_radius_m
    va = float(airspeed_mps)
    goal_pt = np.asarray(goal, float)[:2]
    p = np.asarray(start, float)[:2].copy()
    t = float(start_time_s)
    t_end = t + time_limit_s
    occ = np.asarray(ws.occupied, bool)
    ny, nx = ws.grid.shape
    track = [(t, p[0], p[1])]
    waited = 0.0
    stalled = 0.0
    switches = 0

    def done(reached: bool, why: str) -> Flight:
        return Flight(t, reached, why, waited, switches, t - start_time_s - waited, np.array(track), stalled)

    def wind(pt: np.ndarray, tt: float) -> np.ndarray:
        return forecast.sample(pt[None], tt)[0][:2]

    def direction(f: GuidanceField, pt: np.ndarray) -> np.ndarray:
        return f.sample_direction(pt[None])[0][:2]

    status = "time limit"
    for k, leg in enumerate(legs):
        if k > 0:
            switches += 1
        if leg.hold_until_s is not None and leg.hold_until_s > t:
            waited += leg.hold_until_s - t
            t = float(leg.hold_until_s)
            track.append((t, p[0], p[1]))
        last = leg.end is None or k == len(legs) - 1
        target = goal_pt if last else np.asarray(leg.end, float)[:2]
        d_min = math.inf
        leg_done = False
        while t < t_end:
            d = float(np.linalg.norm(p - target))
            d_goal = float(np.linalg.norm(p - goal_pt))
            if d_goal <= r_goal:  # on any leg: a policy toward the goal may bring the vehicle there early
                d = d_goal
                e = (goal_pt - p) / d if d > 1e-12 else np.array([1.0, 0.0])
                v, _ = _ground_velocity(e, wind(p, t), va)
                gs = float(v @ e)
                if gs <= 0:
                    return done(False, "cannot close the goal")
                t += d / gs
                track.append((t, goal_pt[0], goal_pt[1]))
                return done(True, "reached")
            if not last and (d <= r_sw or (d_min <= r_cap and d > d_min + 1e-9)):
                leg_done = True
                break
            d_min = min(d_min, d)
            step = dt_s
            nxt = forecast.next_change_after(t)
            if nxt - t > 1e-9:
                step = min(step, nxt - t)
            e1 = direction(leg.field, p)
            if not np.any(e1):
                status = f"no guidance at ({p[0]:.0f}, {p[1]:.0f}) on leg {k}"
                return done(False, status)
            v1, held1 = _ground_velocity(e1, wind(p, t), va)
            pm = p + 0.5 * step * v1
            e2 = direction(leg.field, pm)
            if not np.any(e2):
                e2 = e1
            v2, held2 = _ground_velocity(e2, wind(pm, t + 0.5 * step), va)
            p = p + step * v2
            t += step
            if not (held1 and held2):
                stalled += step
            if keep_track:
                track.append((t, p[0], p[1]))
            r, c = ws.grid.cell_index(p[None])[0]
            if not (0 <= r < ny and 0 <= c < nx):
                return done(False, "left the map")
            if occ[r, c]:
                return done(False, f"hit an obstacle at ({p[0]:.0f}, {p[1]:.0f})")
        if not leg_done:
            break
    return done(False, status)


def _segment_policy(multi: Any, seg: Any) -> Any:
    """The policy a segment is flown on: ``policies[seg.policy]`` if the segment names one, else by template index."""
    pols = multi.policies
    if getattr(seg, "policy", None) is not None:
        return pols[int(seg.policy)]
    for p in pols:
        if p.index == seg.template:
            return p
    raise ValueError(f"no policy for template {seg.template}")


def plan_legs(multi: Any, ws: Workspace, *, launch: bool = True) -> list[Leg]:
    """The legs of a ``MultiPlan``: one per segment, ending at its breakaway point, holding where it waits.

    A segment of a harmonic-family policy (no time-optimal direction field) is flown on
    ``pursuit.launch_guidance`` over its own stretch of the planned path (pure pursuit of the path within
    80 m of the segment's first point, the field beyond). The planner node does this for the take-off segment
    and again after each re-plan from the vehicle; the evaluator does not re-plan, so it does it for every
    segment: every policy's potential has its source at the start, and a segment that begins near the start
    (after a hold there) would otherwise leave along an arbitrary ray of the source's fan.
    """
    from hpf_planner.pursuit import LAUNCH_LOOKAHEAD_M, LAUNCH_RADIUS_M, launch_guidance

    plan = multi.plan
    pts = np.asarray(plan.points, float)[:, :2]
    legs = []
    segs = list(plan.segments)
    for k, seg in enumerate(segs):
        pol = _segment_policy(multi, seg)
        fld = pol.field
        own = pts[min(seg.start_index, len(pts) - 1):]
        if launch and getattr(pol.solution, "direction", None) is None and len(own) >= 2:
            fld = launch_guidance(fld, ws, own, radius_m=LAUNCH_RADIUS_M, lookahead_m=LAUNCH_LOOKAHEAD_M)
        end = None if k == len(segs) - 1 else pts[min(seg.end_index, len(pts) - 1)]
        hold = float(seg.start_time_s) if float(getattr(seg, "wait_s", 0.0)) > 0 else None
        legs.append(Leg(fld, end, hold, f"segment {k} (template {seg.template})"))
    return legs


def fly_plan(multi: Any, case: TVCase, **kw: Any) -> Flight:
    """Fly a ``MultiPlan`` through the case's full time-varying forecast."""
    return fly_legs(case.ws, case.forecast, plan_legs(multi, case.ws), case.start, case.goal, **kw)


def uniform_field(grid: GridSpec, direction: Sequence[float]) -> GuidanceField:
    """A guidance field pointing along one unit direction everywhere."""
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    comps = np.stack([np.full(grid.shape, d[0]), np.full(grid.shape, d[1])])
    return GuidanceField(grid, np.zeros(grid.shape), comps)


def straight_field(grid: GridSpec, goal: Sequence[float]) -> GuidanceField:
    """A guidance field pointing at ``goal`` from every cell (zero at the goal's cell centre)."""
    x, y = grid.cell_centres()
    dx, dy = goal[0] - x, goal[1] - y
    r = np.hypot(dx, dy)
    comps = np.stack([np.where(r > 0, dx / np.maximum(r, 1e-12), 0.0), np.where(r > 0, dy / np.maximum(r, 1e-12), 0.0)])
    return GuidanceField(grid, r, comps)
