"""The field-line tracer (hpf_planner.streamline) against analytic field lines and the fixed-step integrator.

Tolerances, stated once:

* analytic field lines: a uniform field's path is the straight line to 1e-9 m; a point vortex's field
  lines are circles, and the traced path stays within ``CIRCLE_TOL_CELLS`` of its circle;
* against ``navigation.integrate_paths`` (half-cell midpoint steps, the reference the planner used
  before): with ``max_step_m = step_m`` the tracer IS that integrator (1e-9 m); with its adaptive steps
  every path ends the same way, stays within ``HAUSDORFF_TOL_CELLS`` of the reference path, and its
  length and cost U are within ``REL_TOL`` of the reference's;
* no point of any path is in an obstacle cell and no segment crosses one (corners included).

Measured on the two maps below: at most 0.12 cells apart, length within 0.14 %, U within 0.26 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.breakaway import BreakawayOptions, plan_breakaway
from hpf_planner.cost_to_go import ground_speed
from hpf_planner.metrics import segment_costs
from hpf_planner.navigation import (
    MAP_CACHE,
    MapCache,
    guidance_field,
    integrate_path,
    integrate_paths,
    map_digest,
    segments_clear,
)
from hpf_planner.policies import PolicySolver
from hpf_planner.solver import SolverOptions, solve_potential
from hpf_planner.streamline import trace_path, trace_paths
from scipy.spatial import cKDTree

from hpf_planner import streamline

#: A traced vortex path's largest distance from its circle, cells.
CIRCLE_TOL_CELLS = 0.05
#: Largest distance between a traced path and the fixed-step reference path (either way), cells.
HAUSDORFF_TOL_CELLS = 0.35
#: Relative length and cost difference to the fixed-step reference path.
REL_TOL = 0.005


def _hausdorff(a: np.ndarray, b: np.ndarray, spacing: float) -> float:
    """Symmetric Hausdorff distance between two polylines (their segments sampled every ``spacing``)."""
    def dense(p: np.ndarray) -> np.ndarray:
        seg = np.diff(p, axis=0)
        k = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / spacing).astype(int))
        out = [p[:1]] + [p0 + np.outer(np.arange(1, kk + 1) / kk, s) for p0, s, kk in zip(p[:-1], seg, k)]
        return np.vstack(out)
    da, db = dense(a), dense(b)
    return max(float(cKDTree(db).query(da)[0].max()), float(cKDTree(da).query(db)[0].max()))


def _length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


# --------------------------------------------------------------------------- analytic field lines
def test_uniform_field_is_traced_as_the_straight_line() -> None:
    grid = GridSpec.square((0.0, 0.0), 1.0, (80, 120))
    ws = Workspace.empty(grid)
    ang = math.radians(23.0)
    u = np.array([math.cos(ang), math.sin(ang)])
    x, y = grid.cell_centres()
    along = x * u[0] + y * u[1]
    potential = (along.max() - along) / (along.max() - along.min())
    field = GuidanceField(grid, potential, np.broadcast_to(u[:, None, None], (2, *grid.shape)).copy())
    start = np.array([5.3, 7.9])
    goal = start + 100.0 * u
    res = trace_path(field, ws, start, goal, launch_directions=0)
    assert res.reached and res.guard_moves == 0
    rel = res.points - start
    cross = rel[:, 0] * u[1] - rel[:, 1] * u[0]
    assert np.max(np.abs(cross)) <= 1e-9
    assert np.all(np.diff(rel @ u) > 0)  # always forward
    assert res.steps < 0.3 * 100.0 / 0.5  # long steps in open space (the fixed-step integrator takes 200)
    # written every half cell, as the fixed-step integrator writes it (the last segment: to the goal from within
    # the target radius)
    assert np.max(np.linalg.norm(np.diff(res.points[:-1], axis=0), axis=1)) <= 0.5 + 1e-9


@pytest.mark.parametrize("radius_m", [20.0, 60.0])
def test_point_vortex_field_lines_are_circles(radius_m: float) -> None:
    """A vortex round the map's corner (0, 0): unit tangential field, V falling with the angle."""
    grid = GridSpec.square((0.0, 0.0), 1.0, (100, 100))
    ws = Workspace.empty(grid)
    x, y = grid.cell_centres()
    r = np.hypot(x, y)
    direction = np.stack([-y / r, x / r])
    potential = 1.0 - np.arctan2(y, x) / (0.5 * math.pi)
    field = GuidanceField(grid, potential, direction)
    a0, a1 = math.radians(10.0), math.radians(80.0)
    start = radius_m * np.array([math.cos(a0), math.sin(a0)])
    goal = radius_m * np.array([math.cos(a1), math.sin(a1)])
    res = trace_path(field, ws, start, goal, launch_directions=0)
    assert res.reached and res.guard_moves == 0
    dev = np.abs(np.hypot(*res.points.T) - radius_m)
    assert dev.max() <= CIRCLE_TOL_CELLS
    ref = integrate_path(field, ws, start, goal, launch_directions=0)
    assert np.abs(np.hypot(*ref.points.T) - radius_m).max() <= CIRCLE_TOL_CELLS  # the reference meets it too
    assert _length(res.points) == pytest.approx(radius_m * (a1 - a0), rel=REL_TOL)


# --------------------------------------------------------------------------- against the fixed-step integrator
def _blocks(n: int) -> Workspace:
    grid = GridSpec.square((0.0, 0.0), 1.0, (n, n))
    occ = np.zeros(grid.shape, dtype=bool)
    a, b = int(0.4 * n), int(0.6 * n)
    occ[a:b, a:b] = True
    occ[int(0.15 * n):int(0.3 * n), int(0.55 * n):int(0.6 * n)] = True  # a second wall, for the guard
    return Workspace(grid, occ)


@pytest.fixture(scope="module")
def drift_field():
    """The re-plan benchmark's problem at 96^2 (a central block, one more wall, a uniform drift) solved."""
    ws = _blocks(96)
    n = ws.grid.shape[0]
    start, goal = np.array([0.1 * n + 0.5, 0.1 * n + 0.5]), np.array([0.9 * n + 0.5, 0.9 * n + 0.5])
    drift = DriftTemplate.from_uv(ws.grid, np.full(ws.grid.shape, 3.0), np.full(ws.grid.shape, 1.0),
                                  valid_from_s=0.0)
    sol = solve_potential(ws, drift, start, goal, SolverOptions())
    return ws, guidance_field(ws, sol), drift, start, goal


@pytest.fixture(scope="module")
def vortex_field():
    grid = GridSpec.square((0.0, 0.0), 2.0, (50, 50))
    x, y = grid.cell_centres()
    ws = Workspace(grid, (np.abs(x - 50) < 8) & (y > 50) & (y < 95))
    start, goal = np.array([15.0, 55.0]), np.array([85.0, 55.0])
    drift = make_scenario("vortex:direction=ccw,strength=6", grid, valid_from_s=0.0)
    sol = solve_potential(ws, drift, start, goal, SolverOptions())
    return ws, guidance_field(ws, sol), drift, start, goal


def _random_starts(ws: Workspace, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = ws.grid.points()[ws.free.ravel()]
    picked = pts[rng.choice(len(pts), count, replace=False)]
    return picked + rng.uniform(-0.4, 0.4, picked.shape) * ws.resolution_m


@pytest.mark.parametrize("case", ["drift_field", "vortex_field"])
def test_fixed_steps_reproduce_the_integrator(case: str, request) -> None:
    """``max_step_m = step_m``: the same rules, the same half-cell steps, the same paths (guards included)."""
    ws, field, drift, start, goal = request.getfixturevalue(case)
    starts = _random_starts(ws, 60, 3)
    h = ws.resolution_m
    ref = integrate_paths(field, ws, starts, goal)
    got = trace_paths(field, ws, starts, goal, max_step_m=0.5 * h)
    for a, b in zip(ref, got):
        assert a.status == b.status and a.steps == b.steps and a.guard_moves == b.guard_moves
        assert a.points.shape == b.points.shape and np.max(np.abs(a.points - b.points)) <= 1e-9
    a = integrate_path(field, ws, start, goal, drift=drift)
    b = trace_path(field, ws, start, goal, drift=drift, max_step_m=0.5 * h)
    assert a.points.shape == b.points.shape and np.max(np.abs(a.points - b.points)) <= 1e-9


@pytest.mark.parametrize("case", ["drift_field", "vortex_field"])
def test_adaptive_steps_stay_on_the_reference_paths(case: str, request) -> None:
    ws, field, drift, start, goal = request.getfixturevalue(case)
    h = ws.resolution_m
    starts = _random_starts(ws, 80, 5)
    ref = integrate_paths(field, ws, starts, goal)
    got = trace_paths(field, ws, starts, goal)
    # the point of it: fewer steps (here about half; 4-7x fewer from the start on the 256-512 benchmark maps;
    # in this coarse vortex with walls about 15 % fewer)
    assert sum(r.steps for r in got) < (0.6 if case == "drift_field" else 0.95) * sum(r.steps for r in ref)
    for p, a, b in zip(starts, ref, got):
        assert a.status == b.status, p
        if not a.reached:
            continue
        assert _hausdorff(a.points, b.points, 0.05 * h) <= HAUSDORFF_TOL_CELLS * h, p
        assert _length(b.points) == pytest.approx(_length(a.points), rel=REL_TOL, abs=0.5 * h)
        assert segment_costs(b.points, drift).sum() == pytest.approx(segment_costs(a.points, drift).sum(),
                                                                     rel=REL_TOL, abs=0.25 * h)
    # from the potential's source: the launch fan picks the same ray and the same route
    a = integrate_path(field, ws, start, goal, drift=drift)
    b = trace_path(field, ws, start, goal, drift=drift)
    assert a.reached and b.reached
    assert np.allclose(a.points[1], b.points[1])
    assert _hausdorff(a.points, b.points, 0.05 * h) <= HAUSDORFF_TOL_CELLS * h
    assert segment_costs(b.points, drift).sum() == pytest.approx(segment_costs(a.points, drift).sum(), rel=REL_TOL)


@pytest.mark.parametrize("case", ["drift_field", "vortex_field"])
def test_launch_fan_pruning_never_changes_the_chosen_path(case: str, request, monkeypatch) -> None:
    """Branch and bound drops only rays that cannot end below an arrived path: off, the same path comes out."""
    ws, field, drift, start, goal = request.getfixturevalue(case)
    pruned = [trace_path(field, ws, start, goal, drift=d) for d in (drift, None)]  # None: scored by length
    monkeypatch.setattr(streamline._Tracer, "PRUNE", False)  # every ray traced to its end
    full = [trace_path(field, ws, start, goal, drift=d) for d in (drift, None)]
    for a, b in zip(pruned, full):
        assert a.reached and b.reached
        assert np.array_equal(a.points, b.points) and a.steps == b.steps and a.guard_moves == b.guard_moves


def test_the_bound_on_the_cost_still_to_come_holds(drift_field) -> None:
    """heading_bound: every chord of random paths costs at least 0.5 ((1 - eps) ds - D.w0), so a path to the goal
    at least :meth:`_Bound.still_to_come`; none where the winds span more than 60 deg or can be calm."""
    ws, field, drift, start, goal = drift_field
    grid = ws.grid
    rng = np.random.default_rng(4)
    x, y = grid.cell_centres()
    angle = 0.4 + 0.35 * np.sin(x / 7.0) * np.cos(y / 5.0)  # within +-20 deg of a mean heading, speeds 1-4 m/s
    speed = 2.5 + 1.5 * np.sin(x / 3.0 + y / 11.0)
    cases = [drift, DriftTemplate.from_uv(grid, speed * np.cos(angle), speed * np.sin(angle), valid_from_s=0.0)]
    for tpl in cases:
        bound = streamline.heading_bound(tpl, grid)
        assert bound is not None
        w0, eps = bound
        lo, hi = np.asarray(grid.origin), np.asarray(grid.upper)
        a = rng.uniform(lo, hi, (5000, 2))
        b = np.clip(a + rng.normal(0.0, 3.0, a.shape), lo, hi)
        d = b - a
        least = 0.5 * ((1.0 - eps) * np.linalg.norm(d, axis=1) - (d[:, 0] * w0.real + d[:, 1] * w0.imag))
        assert np.all(streamline.chord_costs(a, b, tpl) >= least - 1e-12)
        # a traced path's cost from any of its points on is at least the bound there
        res = trace_paths(field, ws, a[:40], goal)
        tracker = streamline._Bound(tpl, a[:40], np.zeros(40), grid)
        for k, r in enumerate(res):
            if not r.reached:
                continue
            rest = np.cumsum(segment_costs(r.points, tpl)[::-1])[::-1]  # from point i to the goal
            tracker.last[k] = complex(*r.points[0])
            assert rest[0] >= tracker.still_to_come(np.array([k]), complex(*goal))[0]
    assert streamline.heading_bound(make_scenario("vortex:direction=ccw,strength=6", grid), grid) is None
    calm = DriftTemplate.from_uv(grid, np.zeros(grid.shape), np.zeros(grid.shape), valid_from_s=0.0)
    assert streamline.heading_bound(calm, grid) is None
    wide = DriftTemplate.from_uv(grid, np.where(x < 48, 3.0, -1.0), np.full(grid.shape, 1.0), valid_from_s=0.0)
    assert streamline.heading_bound(wide, grid) is None
    small = GridSpec.square((10.0, 10.0), 1.0, (20, 20))  # a template that does not cover the map: wind 0 outside
    part = DriftTemplate.from_uv(small, np.full(small.shape, 3.0), np.ones(small.shape), valid_from_s=0.0)
    assert streamline.heading_bound(part, grid) is None


# --------------------------------------------------------------------------- obstacles
def _random_blocks(n: int, fraction: float, seed: int) -> Workspace:
    grid = GridSpec.square((0.0, 0.0), 1.0, (n, n))
    rng = np.random.default_rng(seed)
    occ = rng.random(grid.shape) < fraction
    occ[:3, :3] = occ[-3:, -3:] = False
    return Workspace(grid, occ)


@pytest.mark.parametrize("seed", [1, 2])
def test_paths_never_enter_an_obstacle_cell(seed: int) -> None:
    """Random blocks (15 %, with diagonal gaps everywhere): every point free, every segment clear of corners."""
    ws = _random_blocks(48, 0.15, seed)
    start, goal = np.array([1.5, 1.5]), np.array([46.5, 46.5])
    sol = solve_potential(ws, None, start, goal, SolverOptions())
    field = guidance_field(ws, sol)
    reach = ws.free & (sol.reachable if sol.reachable is not None else True)
    pts = ws.grid.points()[reach.ravel()]
    results = trace_paths(field, ws, pts, goal) + [trace_path(field, ws, start, goal)]
    assert all(r.reached for r in results)
    for r in results:
        cells = ws.grid.cell_index(r.points)
        assert not np.any(ws.occupied[tuple(cells.T)])
        assert np.all(segments_clear(ws, r.points[:-1], r.points[1:]))


# --------------------------------------------------------------------------- the stitched plan and its times
def test_plan_times_match_the_fixed_step_integrator(vortex_field, monkeypatch) -> None:
    """A plan's arrival time, cost and length with the tracer vs with the half-cell integrator."""
    ws, _, drift, start, goal = vortex_field
    with PolicySolver(max_workers=1) as pool:
        policies = pool.solve(ws, [drift], start, goal, SolverOptions(), airspeed_mps=10.0)
    options = BreakawayOptions(airspeed_mps=10.0)
    new = plan_breakaway(ws, policies, start, goal, options)
    monkeypatch.setattr("hpf_planner.breakaway.trace_path", integrate_path)
    old = plan_breakaway(ws, policies, start, goal, options)
    assert new.reached and old.reached
    assert new.arrival_time_s == pytest.approx(old.arrival_time_s, rel=REL_TOL)
    assert new.cost_U == pytest.approx(old.cost_U, rel=REL_TOL)
    assert new.length_m == pytest.approx(old.length_m, rel=REL_TOL)


def test_uniform_wind_arrival_time_is_distance_over_ground_speed() -> None:
    """Open map, uniform wind: the plan flies the straight line at the Zermelo ground speed."""
    grid = GridSpec.square((0.0, 0.0), 2.0, (60, 80))
    ws = Workspace.empty(grid)
    wind = np.array([4.0, -2.0])
    drift = DriftTemplate.from_uv(grid, np.full(grid.shape, wind[0]), np.full(grid.shape, wind[1]),
                                  valid_from_s=0.0)
    start, goal = np.array([11.0, 13.0]), np.array([141.0, 97.0])
    with PolicySolver(max_workers=1) as pool:
        policies = pool.solve(ws, [drift], start, goal, SolverOptions(utility="harmonic"), airspeed_mps=12.0)
    plan = plan_breakaway(ws, policies, start, goal, BreakawayOptions(airspeed_mps=12.0))
    assert plan.reached
    d = goal - start
    g = ground_speed((d / np.linalg.norm(d))[:, None], wind[:, None], 12.0)[0]
    assert plan.length_m == pytest.approx(np.linalg.norm(d), rel=0.01)
    assert plan.arrival_time_s == pytest.approx(np.linalg.norm(d) / g, rel=0.01)


def test_bad_input_raises_like_the_integrator(drift_field) -> None:
    ws, field, _, start, goal = drift_field
    with pytest.raises(ValueError, match="start"):
        trace_path(field, ws, (45.5, 45.5), goal)  # inside the block
    with pytest.raises(ValueError, match="step_m"):
        trace_path(field, ws, start, goal, step_m=0.0)
    with pytest.raises(ValueError, match="max_step_m"):
        trace_path(field, ws, start, goal, max_step_m=-1.0)
    with pytest.raises(ValueError, match="max_steps"):
        trace_paths(field, ws, start[None], goal, max_steps=0)
    with pytest.raises(ValueError, match="non-finite"):
        trace_paths(field, ws, np.array([start, (math.nan, 1.0)]), goal)
    short = trace_path(field, ws, start + 3.0, goal, max_steps=3)
    assert short.status == "max-steps" and not short.reached and short.steps == 3


def test_the_map_cache_is_keyed_on_the_map() -> None:
    """MapCache: a value is made once per map (grid and obstacle cells) and name, again for a changed map."""
    grid = GridSpec.square((0.0, 0.0), 1.0, (30, 40))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[10:12, 5:30] = True
    ws_a = Workspace(grid, occ)
    occ[20, 20] = True
    ws_b = Workspace(grid, occ)
    made: list[str] = []
    cache = MapCache(entries=4)

    def get(ws: Workspace, tag: str) -> np.ndarray:
        return cache.get(ws, ("t",), lambda: made.append(tag) or np.array(ws.occupied.sum()))

    assert get(ws_a, "a") == 50 and get(ws_a, "a2") == 50 and made == ["a"]
    assert get(ws_b, "b") == 51 and made == ["a", "b"]  # one cell more: another map
    assert get(Workspace(grid, ws_a.occupied.copy()), "a3") == 50 and made == ["a", "b"]  # the same cells
    other = GridSpec.square((1.0, 0.0), 1.0, (30, 40))  # the same cells elsewhere: another map
    assert map_digest(Workspace(other, ws_a.occupied)) != map_digest(ws_a)
    assert cache.get(ws_a, ("u",), lambda: 7) == 7 and len(made) == 2


def test_the_tracer_follows_a_changed_map(drift_field) -> None:
    """The tracer's kept tables (room for long steps, free regions) are made again when the map changes: paths
    traced after another map equal those traced with nothing kept."""
    ws, field, drift, start, goal = drift_field
    occ = ws.occupied.copy()
    occ[20:24, 30:70] = True  # a wall the base map does not have
    ws_b = Workspace(ws.grid, occ)
    starts = _random_starts(ws_b, 40, 8)
    MAP_CACHE.clear()
    fresh = trace_paths(field, ws_b, starts, goal)
    MAP_CACHE.clear()
    on_a = trace_paths(field, ws, starts, goal)  # the tables of the base map kept
    after = trace_paths(field, ws_b, starts, goal)
    assert any(not np.array_equal(a.points, b.points) for a, b in zip(on_a, fresh))
    for a, b in zip(fresh, after):
        assert a.status == b.status and a.steps == b.steps and np.array_equal(a.points, b.points)
    assert all(not np.any(ws_b.occupied[tuple(ws_b.grid.cell_index(r.points).T)]) for r in after if r.reached)
