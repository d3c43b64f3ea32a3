"""Guidance and path integration: every free cell reaches the goal, vortex figures 7/11, uniform wind, metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.metrics import path_metrics, segment_costs, segment_flight_times
from hpf_planner.navigation import guidance_field, integrate_path, integrate_paths
from hpf_planner.plan_mode import solve_potential
from hpf_planner.solver import SolverOptions
from scipy import ndimage


def _maps() -> dict[str, tuple[Workspace, tuple[float, float], tuple[float, float]]]:
    out = {}
    g = GridSpec.square((0.0, 0.0), 1.0, (20, 20))
    out["open"] = (Workspace.empty(g), (1.5, 1.5), (17.5, 15.5))
    occ = np.zeros((21, 21), dtype=bool)
    occ[4, 0:17] = occ[8, 4:21] = occ[12, 0:17] = occ[16, 4:21] = True
    out["maze"] = (Workspace(GridSpec.square((0.0, 0.0), 1.0, occ.shape), occ), (0.5, 0.5), (20.5, 20.5))
    rng = np.random.default_rng(42)
    occ = rng.random((24, 24)) < 0.22
    occ[:3, :3] = occ[-3:, -3:] = False
    out["clutter"] = (Workspace(GridSpec.square((-12.0, -12.0), 1.0, occ.shape), occ), (-10.5, -10.5), (10.5, 10.5))
    occ = np.ones((9, 30), dtype=bool)
    occ[1:8, 1:6] = occ[1:8, 24:29] = False
    occ[4, 5:25] = False  # a one-cell corridor between two rooms
    out["corridor"] = (Workspace(GridSpec.square((0.0, 0.0), 2.0, occ.shape), occ), (3.0, 3.0), (55.0, 15.0))
    return out


MAPS = _maps()


def _assert_collision_free(ws: Workspace, points: np.ndarray) -> None:
    # dense samples along every segment stay out of obstacle cells
    t = np.linspace(0.0, 1.0, 9)[None, :, None]
    dense = (points[:-1, None, :] * (1 - t) + points[1:, None, :] * t).reshape(-1, points.shape[1])
    assert np.all(ws.grid.contains(dense))
    idx = np.clip(ws.grid.cell_index(dense), 0, np.asarray(ws.grid.shape) - 1)
    assert not ws.occupied[tuple(idx.T)].any()


#: The most fallback moves (``PathResult.guard_moves``: a step replaced by a move to the lowest-V neighbour) one
#: path of the every-free-cell tests may use, per map. On these maps every such move is the obstacle guard: a
#: half-cell RK2 step along the field that would enter a blocked cell or clip its corner where the field runs
#: along a wall (none is a stall). Measured over the cases below: open 0, maze 0 (time-optimal 2), corridor 1,
#: clutter 5 (22 % random blocks: a path passes a few diagonal gaps). With the field reversed the open map needs
#: 49,819 moves for its 400 cells and the clutter map 45,885 for 409 (100+ a path), so these bounds say that the
#: field, not the fallback, brings every cell to the goal.
GUARD_BOUND = {"open": 0, "maze": 2, "corridor": 1, "clutter": 6}
#: ... and at most this fraction of all steps (measured: clutter 2.9 %, the others <= 0.6 %).
GUARD_FRACTION = 0.04


def assert_field_reaches(results, max_guards: int, fraction: float = GUARD_FRACTION) -> None:
    """Every path reached the goal, each with at most ``max_guards`` fallback moves, all with <= ``fraction``."""
    failures = [(r.points[0].tolist(), r.status) for r in results if not r.reached]
    assert not failures, failures[:5]
    guards = np.array([r.guard_moves for r in results])
    worst = int(np.argmax(guards))
    assert guards[worst] <= max_guards, (guards[worst], results[worst].points[0].tolist(), int(guards.sum()))
    steps = sum(r.steps for r in results)
    assert guards.sum() <= fraction * steps, (int(guards.sum()), steps)


@pytest.mark.parametrize("name", sorted(MAPS))
@pytest.mark.parametrize(("drift_spec", "utility"), [
    ("none", "paper"),
    ("vortex:direction=cw,strength=5", "paper"),
    ("vortex:direction=cw,strength=5", "ground-speed"),
    ("uniform:u=-6,v=3", "ground-speed"),
    ("vortex:direction=cw,strength=5", "time-optimal"),
])
def test_navigation_every_free_cell_reaches_goal(name: str, drift_spec: str, utility: str) -> None:
    ws, start, goal = MAPS[name]
    drift = make_scenario(drift_spec, ws.grid)
    sol = solve_potential(ws, drift, start, goal, SolverOptions(utility=utility))
    field = guidance_field(ws, sol)
    mask = ws.free & sol.reachable
    labels, _ = ndimage.label(ws.free)
    assert np.array_equal(mask, labels == labels[sol.goal_index])  # every free cell joined to the goal starts a path
    starts = ws.grid.points()[mask.ravel()]
    results = integrate_paths(field, ws, starts, goal)
    assert_field_reaches(results, GUARD_BOUND[name])
    for r in results:
        _assert_collision_free(ws, r.points)
        assert np.linalg.norm(r.points[-1] - np.asarray(goal)) == 0.0


def test_navigation_guidance_never_points_into_obstacles() -> None:
    ws, start, goal = MAPS["clutter"]
    sol = solve_potential(ws, make_scenario("uniform:u=4,v=-3", ws.grid), start, goal)
    d = guidance_field(ws, sol).direction
    occ = ws.occupied
    # +x component next to an obstacle (or edge) on the +x side must not be positive, etc.
    blocked_px = np.ones_like(occ)
    blocked_px[:, :-1] = occ[:, 1:]
    blocked_mx = np.ones_like(occ)
    blocked_mx[:, 1:] = occ[:, :-1]
    blocked_py = np.ones_like(occ)
    blocked_py[:-1, :] = occ[1:, :]
    blocked_my = np.ones_like(occ)
    blocked_my[1:, :] = occ[:-1, :]
    assert np.all(d[0][blocked_px] <= 0) and np.all(d[0][blocked_mx] >= 0)
    assert np.all(d[1][blocked_py] <= 0) and np.all(d[1][blocked_my] >= 0)
    norm = np.linalg.norm(d, axis=0)
    mask = ws.free & sol.reachable
    mask[sol.goal_index] = False
    np.testing.assert_allclose(norm[mask], 1.0, atol=1e-12)
    assert np.all(norm[occ] == 0) and norm[sol.goal_index] == 0


VORTEX_GRID = GridSpec.square((0.0, 0.0), 1000.0 / 41, (41, 41))
V_START, V_GOAL = (100.0, 500.0), (900.0, 500.0)


def _plan(ws: Workspace, drift: DriftTemplate, opts: SolverOptions, start=V_START, goal=V_GOAL) -> np.ndarray:
    # the drift-ignoring baseline launches from the start by length, the drift-aware plan by U
    sol = solve_potential(ws, drift, start, goal, opts)
    scored_in = None if opts.utility == "harmonic" else drift
    res = integrate_path(guidance_field(ws, sol), ws, start, goal, drift=scored_in)
    assert res.reached
    return res.points


def test_navigation_vortex_figures_7_and_11_opposite_sides_and_lower_cost() -> None:
    ws = Workspace.empty(VORTEX_GRID)
    side = {}
    for direction in ("ccw", "cw"):
        drift = make_scenario(f"vortex:direction={direction},strength=6", VORTEX_GRID)
        aware = _plan(ws, drift, SolverOptions())
        plain = _plan(ws, drift, SolverOptions(utility="harmonic"))
        u_aware = path_metrics(aware, drift, ws, airspeed_mps=15.0).cost_U
        u_plain = path_metrics(plain, drift, ws, airspeed_mps=15.0).cost_U
        assert u_aware < 0.8 * u_plain, (direction, u_aware, u_plain)
        side[direction] = float(np.mean(aware[:, 1]) - 500.0)
    # ccw flows east south of the centre, cw north of it: each path rides the flow
    assert side["ccw"] < -10.0 and side["cw"] > 10.0


@pytest.mark.parametrize(
    "spec, utility, wall, slack",
    [
        ("uniform:u=8,v=0", "paper", False, 0.0),
        ("uniform:u=-6,v=0", "paper", False, 0.0),
        ("uniform:u=-6,v=0", "ground-speed", True, 0.0),
        # NOT no-worse (docs/planner.md): a uniform crosswind bends the drift-aware path downwind.
        # Measured here: ground-speed +1.2..+4.8 %, paper +1.9..+18 %. Bound the loss instead.
        ("uniform:u=6,v=3", "ground-speed", False, 0.02),
        ("uniform:u=0,v=8", "ground-speed", False, 0.06),
        ("uniform:u=6,v=3", "ground-speed", True, 0.02),
        ("uniform:u=0,v=8", "ground-speed", True, 0.02),
    ],
)
def test_navigation_uniform_drift_flight_time(spec: str, utility: str, wall: bool, slack: float) -> None:
    occ = np.zeros(VORTEX_GRID.shape, dtype=bool)
    if wall:
        occ[11:30, 18:23] = True
    ws = Workspace(VORTEX_GRID, occ)
    drift = make_scenario(spec, VORTEX_GRID)
    plain = path_metrics(_plan(ws, drift, SolverOptions(utility="harmonic")), drift, ws, airspeed_mps=15.0)
    aware = path_metrics(_plan(ws, drift, SolverOptions(utility=utility)), drift, ws, airspeed_mps=15.0)
    assert aware.flight_time_s <= plain.flight_time_s * (1.0 + slack) + 1e-9, (aware, plain)
    assert aware.impassable_segments == 0


@pytest.mark.parametrize("spec", ["uniform:u=8,v=0", "uniform:u=-6,v=0", "uniform:u=6,v=3", "uniform:u=0,v=8"])
@pytest.mark.parametrize("wall", [False, True])
def test_navigation_uniform_drift_flight_time_time_optimal(spec: str, wall: bool) -> None:
    # the time-optimal mode (beyond the paper) is no worse than the drift-ignoring path in every uniform drift,
    # crosswinds included, on a grid that resolves the block (82 cells of 12 m: it is 10 cells wide; on 41 cells its
    # eps * va boundary layer makes the walled headwind path 7.6 % slower, docs/time_optimal.md). In open air the
    # straight harmonic path IS the optimum: there "no worse" allows the scheme's 0.5 % discretisation error.
    grid = GridSpec.square((0.0, 0.0), 1000.0 / 82, (82, 82))
    x, y = grid.cell_centres()
    occ = ((y > 268) & (y < 731) & (x > 439) & (x < 560)) if wall else np.zeros(grid.shape, dtype=bool)
    ws = Workspace(grid, occ)
    drift = make_scenario(spec, grid)
    plain = path_metrics(_plan(ws, drift, SolverOptions(utility="harmonic")), drift, ws, airspeed_mps=15.0)
    aware = path_metrics(_plan(ws, drift, SolverOptions(utility="time-optimal")), drift, ws, airspeed_mps=15.0)
    slack = 0.0 if wall else 0.005
    assert aware.flight_time_s <= plain.flight_time_s * (1.0 + slack) + 1e-9, (aware, plain)
    assert aware.impassable_segments == 0 and aware.min_clearance_m > 0


def test_navigation_three_dimensional_paths() -> None:
    grid = GridSpec.square((0.0, 0.0, 0.0), 1.0, (5, 10, 10))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[:4, 3:7, 4:6] = True
    ws = Workspace(grid, occ)
    drift = make_scenario("uniform:u=2,v=1,w=0.5", grid)
    goal = (8.5, 5.5, 0.5)
    sol = solve_potential(ws, drift, (1.5, 5.5, 0.5), goal)
    field = guidance_field(ws, sol)
    starts = grid.points()[(ws.free & sol.reachable).ravel()]
    results = integrate_paths(field, ws, starts, goal)
    assert_field_reaches(results, 1)  # measured: 7 obstacle-guard moves in 468 paths, at most 1 a path
    for r in results:
        _assert_collision_free(ws, r.points)


def test_navigation_max_steps_and_bad_input() -> None:
    ws, start, goal = MAPS["maze"]
    sol = solve_potential(ws, None, start, goal)
    field = guidance_field(ws, sol)
    short = integrate_path(field, ws, start, goal, max_steps=3)
    assert short.status == "max-steps" and not short.reached and len(short.points) == 4
    with pytest.raises(ValueError, match="start"):
        integrate_path(field, ws, (4.5, 4.5), goal)  # inside a maze wall
    with pytest.raises(ValueError, match="goal"):
        integrate_path(field, ws, start, (99.0, 0.0))
    with pytest.raises(ValueError, match="step_m"):
        integrate_path(field, ws, start, goal, step_m=0.0)
    bad_options: list[tuple[dict, str]] = [
        ({"target_radius_m": "x"}, "target_radius_m"),
        ({"max_steps": float("nan")}, "max_steps"),
        ({"max_steps": 2.7}, "max_steps"),
        ({"launch_directions": 2.5}, "launch_directions"),
    ]
    for kw, name in bad_options:
        with pytest.raises(ValueError, match=name):
            integrate_path(field, ws, start, goal, **kw)
    with pytest.raises(ValueError, match=r"row 1: \[nan"):
        integrate_paths(field, ws, np.array([start, (math.nan, 1.0)]), goal)
    with pytest.raises(ValueError, match="non-finite points"):
        field.sample_direction(np.array([[math.nan, 1.0]]))


# ---------------------------------------------------------------- metrics against closed forms
def _straight(n: int = 11, length: float = 100.0) -> np.ndarray:
    return np.stack([np.linspace(0.0, length, n), np.full(n, 50.0)], axis=1)


@pytest.mark.parametrize(
    "u, v, va, expected_speed",
    [(5.0, 0.0, 15.0, 20.0), (-5.0, 0.0, 15.0, 10.0), (0.0, 9.0, 15.0, 12.0), (-15.0, 0.0, 15.0, 0.0),
     (0.0, 16.0, 15.0, 0.0), (3.0, 4.0, 13.0, 3.0 + math.sqrt(13.0**2 - 16.0))],
)
def test_navigation_zermelo_flight_time(u: float, v: float, va: float, expected_speed: float) -> None:
    grid = GridSpec.square((0.0, 0.0), 10.0, (10, 10))
    drift = DriftTemplate.from_uv(grid, np.full(grid.shape, u), np.full(grid.shape, v))
    t = segment_flight_times(_straight(), drift, airspeed_mps=va)
    if expected_speed <= 0:
        assert np.all(np.isinf(t))
    else:
        np.testing.assert_allclose(t, 10.0 / expected_speed, rtol=1e-12)
    m = path_metrics(_straight(), drift, Workspace.empty(grid), airspeed_mps=va)
    assert m.impassable_segments == (10 if expected_speed <= 0 else 0)
    assert (m.to_dict()["flight_time_s"] is None) == (expected_speed <= 0)


def test_navigation_cost_u_and_geometry() -> None:
    grid = GridSpec.square((0.0, 0.0), 10.0, (10, 10))
    ws = Workspace.empty(grid)
    tail = DriftTemplate.from_uv(grid, np.full(grid.shape, 4.0), np.zeros(grid.shape))
    head = DriftTemplate.from_uv(grid, np.full(grid.shape, -4.0), np.zeros(grid.shape))
    cross = DriftTemplate.from_uv(grid, np.zeros(grid.shape), np.full(grid.shape, 4.0))
    p = _straight()
    assert segment_costs(p, tail).sum() == pytest.approx(0.0, abs=1e-12)
    assert segment_costs(p, head).sum() == pytest.approx(100.0)
    assert segment_costs(p, cross).sum() == pytest.approx(50.0)
    assert segment_costs(p, None).sum() == pytest.approx(50.0)  # calm air: Fc = 1/2
    m = path_metrics(p, None, ws, airspeed_mps=10.0)
    assert m.length_m == pytest.approx(100.0) and m.flight_time_s == pytest.approx(10.0)
    assert m.total_turning_rad == 0.0 and m.min_clearance_m == pytest.approx(0.0)  # starts on the edge
    square = np.array([[20.0, 20.0], [60.0, 20.0], [60.0, 60.0], [20.0, 60.0]])
    ms = path_metrics(square, None, ws, airspeed_mps=10.0)
    assert ms.total_turning_rad == pytest.approx(math.pi)
    assert ms.max_curvature_per_m == pytest.approx((math.pi / 2) / 40.0)
    assert ms.min_clearance_m == pytest.approx(20.0)
    occ = np.zeros(grid.shape, dtype=bool)
    occ[4, 4] = True  # box [40, 50] x [40, 50]
    near = np.array([[10.0, 45.0], [35.0, 45.0], [35.0, 35.0]])
    assert path_metrics(near, None, Workspace(grid, occ), airspeed_mps=10.0).min_clearance_m == pytest.approx(5.0)


def _dense_collisions(ws: Workspace, points: np.ndarray, n: int = 401) -> int:
    """Segments of a path with a sample (n per segment) outside the map or in an obstacle cell."""
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    dense = points[:-1, None, :] * (1.0 - t) + points[1:, None, :] * t
    bad = 0
    for d in dense:
        idx = np.clip(ws.grid.cell_index(d), 0, np.asarray(ws.grid.shape) - 1)
        bad += int((~ws.grid.contains(d)).any() or ws.occupied[tuple(idx.T)].any())
    return bad


def test_navigation_last_segment_never_crosses_a_wall_to_the_goal() -> None:
    # the goal just behind a one-cell wall, within the default target radius of the start side: the path must go
    # round the wall, not finish with a straight segment through it; and off-centre starts next to a corner
    occ = np.zeros((6, 12), dtype=bool)
    occ[1, 0:9] = True
    ws = Workspace(GridSpec.square((0.0, 0.0), 1.0, occ.shape), occ)
    goal = (0.5, 0.9)
    sol = solve_potential(ws, None, (0.5, 2.1), goal)
    field = guidance_field(ws, sol)
    rng = np.random.default_rng(2)
    centres = ws.grid.points()[(ws.free & sol.reachable).ravel()]
    starts = np.vstack([centres, centres + rng.uniform(-0.45, 0.45, centres.shape)])
    results = integrate_paths(field, ws, starts, goal)
    assert_field_reaches(results, 1)  # measured: at most 1 a path (the start side of the wall's end)
    for res in results:
        assert _dense_collisions(ws, res.points) == 0, res.points[-3:]
    assert path_metrics(integrate_path(field, ws, (0.5, 2.1), goal).points, None, ws, airspeed_mps=10).length_m > 15


@pytest.mark.parametrize("radius_cells", [0.001, 0.05, 0.5])
@pytest.mark.parametrize("goal", [(10.5, 5.5), (10.9, 5.1)])
def test_navigation_small_target_radius_and_off_centre_goal(radius_cells: float, goal: tuple[float, float]) -> None:
    # inside the goal cell the field vanishes: the path must still end at the goal, whatever the radius
    occ = np.zeros((12, 12), dtype=bool)
    occ[2:10, 6] = True
    ws = Workspace(GridSpec.square((0.0, 0.0), 1.0, occ.shape), occ)
    sol = solve_potential(ws, None, (1.5, 5.5), goal)
    field = guidance_field(ws, sol)
    starts = ws.grid.points()[(ws.free & sol.reachable).ravel()]
    results = integrate_paths(field, ws, starts, goal, target_radius_m=radius_cells)
    assert_field_reaches(results, 1)  # measured: 8 moves in 136 paths, round the wall's ends
    for res in results:
        assert _dense_collisions(ws, res.points) == 0


def test_navigation_three_dimensional_steps_do_not_cut_edges() -> None:
    # a step that changes all three cell indices must not pass through an edge-adjacent blocked cell
    rng = np.random.default_rng(3)
    grid = GridSpec.square((0.0, 0.0, 0.0), 1.0, (6, 9, 9))
    drift = make_scenario("uniform:u=2,v=1,w=0.5", grid)
    checked = 0
    for _ in range(4):
        occ = rng.random(grid.shape) < 0.25
        ws = Workspace(grid, occ)
        free = np.argwhere(~occ)
        a, b = free[rng.integers(len(free))], free[rng.integers(len(free))]
        start, goal = tuple(a[::-1] + 0.5), tuple(b[::-1] + 0.5)
        try:
            sol = solve_potential(ws, drift, start, goal)
        except ValueError:
            continue  # start and goal in different components
        field = guidance_field(ws, sol)
        pts = ws.grid.points()[(ws.free & sol.reachable).ravel()]
        starts = np.vstack([pts, pts + rng.uniform(-0.49, 0.49, pts.shape)])
        results = integrate_paths(field, ws, starts, goal)
        # 25 % random blocks in 3-D: edge and corner gaps everywhere; measured at most 9 guard moves a path and
        # 5.5-7.2 % of the steps (the field reversed: the fallback does nearly every step)
        assert_field_reaches(results, 12, fraction=0.1)
        for res in results:
            assert _dense_collisions(ws, res.points, n=201) == 0
            checked += 1
    assert checked > 200


@pytest.mark.parametrize("start", [(5.5, 5.55), (5.5, 5.5), (5.6, 5.5)])
def test_navigation_launch_fan_does_not_squeeze_between_blocked_cells(start: tuple[float, float]) -> None:
    # the start cell's north and east neighbours are blocked and the goal lies to the north-east
    occ = np.zeros((12, 12), dtype=bool)
    occ[6, 5] = occ[5, 6] = True
    ws = Workspace(GridSpec.square((0.0, 0.0), 1.0, occ.shape), occ)
    sol = solve_potential(ws, None, start, (10.5, 10.5))
    res = integrate_path(guidance_field(ws, sol), ws, start, (10.5, 10.5))
    assert res.reached and _dense_collisions(ws, res.points, n=2001) == 0


def test_path_clearance_counts_the_segments() -> None:
    # a straight path through a box has clearance 0 although both its ends are 10 m clear
    occ = np.zeros((10, 10), dtype=bool)
    occ[4, 4] = True  # the box [40, 50] x [40, 50]
    ws = Workspace(GridSpec.square((0.0, 0.0), 10.0, occ.shape), occ)
    through = path_metrics(np.array([[10.0, 45.0], [90.0, 45.0]]), None, ws, airspeed_mps=15.0)
    above = path_metrics(np.array([[10.0, 55.0], [90.0, 55.0]]), None, ws, airspeed_mps=15.0)
    assert through.min_clearance_m == 0.0
    assert above.min_clearance_m == pytest.approx(5.0)


@pytest.mark.parametrize("boundary", ["neumann", "zero-utility"])
def test_navigation_unreachable_start_and_a_goal_the_field_does_not_lead_to(boundary: str) -> None:
    # a free pocket walled in on every side: its starts are "unreachable" (one clear status, the path is the start),
    # the other starts of the same call still reach the goal; a goal outside the field's goal cell is refused
    occ = np.zeros((20, 20), dtype=bool)
    occ[4:11, 4] = occ[4:11, 10] = occ[4, 4:11] = occ[10, 4:11] = True  # pocket: cells 5..9 x 5..9
    ws = Workspace(GridSpec.square((0.0, 0.0), 1.0, occ.shape), occ)
    goal = (17.5, 17.5)
    sol = solve_potential(ws, None, (1.5, 1.5), goal, SolverOptions(boundary=boundary))
    field = guidance_field(ws, sol)
    assert field.goal_cell == (17, 17)
    pocket = (7.5, 7.5)
    res = integrate_path(field, ws, pocket, goal)
    assert res.status == "unreachable" and not res.reached and len(res.points) == 1
    both = integrate_paths(field, ws, np.array([pocket, (15.5, 2.5), (6.2, 8.9)]), goal)
    assert [r.status for r in both] == ["unreachable", "reached", "unreachable"]
    assert _dense_collisions(ws, both[1].points) == 0
    with pytest.raises(ValueError, match=r"goal \[12.5, 17.5\] is in cell \(17, 12\).*leads to cell \(17, 17\)"):
        integrate_path(field, ws, (1.5, 1.5), (12.5, 17.5))
    # the same point of the goal cell elsewhere than its centre is the same goal
    assert integrate_path(field, ws, (1.5, 1.5), (17.9, 17.1)).reached


def test_guidance_field_goal_cell_is_checked() -> None:
    from hpf_common.guidance import GuidanceField

    grid = GridSpec.square((0.0, 0.0), 1.0, (4, 5))
    with pytest.raises(ValueError, match="goal_cell"):
        GuidanceField(grid, np.zeros(grid.shape), np.zeros((2, *grid.shape)), goal_cell=(4, 0))
    with pytest.raises(ValueError, match="goal_cell"):
        GuidanceField(grid, np.zeros(grid.shape), np.zeros((2, *grid.shape)), goal_cell=(1, 2, 3))
    assert GuidanceField(grid, np.zeros(grid.shape), np.zeros((2, *grid.shape)), goal_cell=(3, 4)).goal_cell == (3, 4)
