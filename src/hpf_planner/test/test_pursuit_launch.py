"""Pure pursuit of a path and the launch guidance: pursuit geometry, the blend, convergence from every cell, flights."""

from __future__ import annotations

import math

import numpy as np
import pytest
from drift_forecast.maps import DEMO_MAP_BOXES, default_demo_map, occupancy_from_boxes
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_planner.navigation import clamp_into_free, guidance_field, integrate_path, integrate_paths
from hpf_planner.pursuit import LAUNCH_RADIUS_M, launch_guidance, pure_pursuit_field, resample
from hpf_planner.solver import SolverOptions, solve_potential
from scipy import ndimage

GRID = GridSpec.square((0.0, 0.0), 5.0, (60, 60))


def _unit(field, points):
    return field.sample_direction(np.asarray(points, dtype=np.float64))


def test_resample_keeps_ends_and_spacing() -> None:
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    dense, s = resample(pts, 1.0)
    assert np.allclose(dense[0], pts[0]) and np.allclose(dense[-1], pts[-1])
    assert s[-1] == pytest.approx(20.0)
    assert np.allclose(np.diff(s), 1.0)


def test_pure_pursuit_points_at_the_carrot_ahead_on_a_straight_path() -> None:
    ws = Workspace.empty(GRID)
    path = np.array([[0.0, 150.0], [300.0, 150.0]])
    field = pure_pursuit_field(path, ws, lookahead_m=40.0)
    # on the path: straight along it; 40 m to the side of it: toward a point 40 m ahead (45 deg)
    on = _unit(field, [[102.5, 152.5]])[0]
    assert on[0] > 0.99
    side = _unit(field, [[102.5, 192.5]])[0]
    assert side[0] > 0 and side[1] < 0
    assert math.degrees(math.atan2(-side[1], side[0])) == pytest.approx(45.0, abs=8.0)


def test_clamp_into_free_removes_components_into_walls() -> None:
    occ = np.zeros(GRID.shape, dtype=bool)
    occ[:, 31:] = True  # a wall east of column 30
    ws = Workspace(GRID, occ)
    d = np.zeros((2, *GRID.shape))
    d[0] = math.cos(0.3)
    d[1] = math.sin(0.3)
    out = clamp_into_free(d, ws.free)
    # rows 0..58 (row 59's northern neighbour is the map edge): east component removed next to the wall
    assert np.allclose(out[:, :-1, 30], [[0.0], [1.0]])
    assert np.allclose(out[:, :-1, 10], d[:, :-1, 10])  # untouched away from walls and edges
    assert np.allclose(out[:, -1, 10], [1.0, 0.0])  # along the northern edge only the east component is left
    assert np.all(out[:, -1, 30] == 0.0)  # in the corner nothing is left
    assert np.all(out[:, occ] == 0.0)


def _ccw_case():
    occ = default_demo_map()
    ws = Workspace.from_occupancy(occ.grid, occ.data)
    drift = make_scenario("vortex:direction=ccw,strength=7", ws.grid)
    start, goal = (100.0, 100.0), (900.0, 900.0)
    sol = solve_potential(ws, drift, start, goal)
    field = guidance_field(ws, sol)
    path = integrate_path(field, ws, start, goal, drift=drift).points
    return ws, drift, start, goal, sol, field, path


def test_launch_guidance_blends_only_near_the_start_and_pursues_the_path_there() -> None:
    ws, _, start, _, _, field, path = _ccw_case()
    launched = launch_guidance(field, ws, path, radius_m=80.0, lookahead_m=40.0)
    x, y = ws.grid.cell_centres()
    r = np.hypot(x - start[0], y - start[1])
    same = np.all(np.isclose(launched.direction, field.direction), axis=0)
    assert np.all(same[r >= 80.0])  # beyond the radius: the field itself
    assert not np.all(same[r < 56.0])  # inside: changed
    assert np.allclose(launched.potential, field.potential)
    norms = np.linalg.norm(launched.direction, axis=0)
    live = np.linalg.norm(field.direction, axis=0) > 0
    assert np.allclose(norms[live], 1.0) and np.all(norms[~live] == 0.0)
    # 30 m to the north-east of the start (across the fan): steered toward the path, which leaves southward
    probe = np.array([[start[0] + 21.0, start[1] + 21.0]])
    d_field, d_launch = _unit(field, probe)[0], _unit(launched, probe)[0]
    dense, _ = resample(path, 5.0)
    k = int(np.argmin(np.linalg.norm(dense - probe, axis=1)))
    to_path = dense[min(k + 8, len(dense) - 1)] - probe[0]
    to_path /= np.linalg.norm(to_path)
    assert float(d_launch @ to_path) > 0.95
    assert float(d_field @ to_path) < float(d_launch @ to_path) - 0.3  # the fan pointed elsewhere
    assert launch_guidance(field, ws, path, radius_m=0.0) is field


def _small_ccw_case(n: int):
    """The ccw case on the demo map's boxes at n x n cells (1 km square), for the every-cell tests."""
    grid = GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n))
    ws = Workspace.from_occupancy(grid, occupancy_from_boxes(grid, DEMO_MAP_BOXES).data)
    drift = make_scenario("vortex:direction=ccw,strength=7", grid)
    start, goal = (100.0, 100.0), (900.0, 900.0)
    sol = solve_potential(ws, drift, start, goal)
    field = guidance_field(ws, sol)
    path = integrate_path(field, ws, start, goal, drift=drift).points
    return ws, start, goal, sol, field, launch_guidance(field, ws, path)


def _launch_paths(n: int):
    ws, start, goal, sol, field, launched = _small_ccw_case(n)
    labels, _ = ndimage.label(ws.free)
    mask = ws.free & sol.reachable
    assert np.array_equal(mask, labels == labels[sol.goal_index])
    pts = ws.grid.points()[mask.ravel()]  # ALL free cells, the launch disc and everything beyond it
    return pts, start, integrate_paths(launched, ws, pts, goal)


def test_launch_guidance_every_free_cell_still_reaches_the_goal() -> None:
    # 20 m cells (50 x 50): the launch disc (80 m) is 4 cells, the look-ahead 2. Every free cell's path reaches the
    # goal by the field: measured 21 fallback moves in 2,249 paths, at most 1 a path, all of them the obstacle guard
    # at box corners and none within the launch disc. The field reversed needs 831,116 (every path but 4).
    pts, start, results = _launch_paths(50)
    failures = [(p.tolist(), r.status) for p, r in zip(pts, results) if not r.reached]
    assert not failures, failures[:5]
    guards = np.array([r.guard_moves for r in results])
    assert guards.max() <= 1, (int(guards.max()), pts[int(np.argmax(guards))].tolist())
    assert guards.sum() <= 40, int(guards.sum())
    near = np.hypot(pts[:, 0] - start[0], pts[:, 1] - start[1]) < LAUNCH_RADIUS_M + 40.0
    assert guards[near].sum() == 0


@pytest.mark.xfail(strict=True, reason=(
    "known: on finer grids the integrator's stall rule (no new lowest V for 4 cells + 4 steps -> lowest-V neighbour) "
    "fires on the launch field, which pursues the planned path back past the start (uphill in V) from cells north "
    "of it: 28 moves at 64^2, 112 at 80^2, 8,314 (137 on one path) on the 200^2 demo map; with the rule off every "
    "path reaches with obstacle-guard moves only (<= 2 a path). Remove this marker when the integrator or the launch "
    "field no longer needs the fallback there."))
def test_launch_guidance_every_free_cell_reaches_without_the_stall_fallback_on_a_finer_grid() -> None:
    _, _, results = _launch_paths(64)
    assert all(r.reached for r in results)
    assert max(r.guard_moves for r in results) <= 2


def test_launch_guidance_flight_follows_the_plan_from_a_crossing_heading() -> None:
    """Closed loop (fixed-wing + hyper-state law): taking off 45 deg off the plan's direction, the launch field
    brings the vehicle onto the planned path; the bare field lets it fly the field line its heading picks."""
    from hpf_controller.control_law import ControllerConfig, HyperStateController
    from hpf_controller.models import FixedWingModel
    from hpf_controller.simulation import SimulationConfig, WindModel, path_deviation, simulate_closed_loop

    ws, drift, start, goal, _, field, path = _ccw_case()
    dense, _ = resample(path, 5.0)
    along = math.atan2(dense[3, 1] - start[1], dense[3, 0] - start[0])
    deviation = {}
    for name, f in (("field", field), ("launch", launch_guidance(field, ws, path))):
        ctl = HyperStateController(FixedWingModel(), ControllerConfig(cruise_speed_mps=15.0, target_altitude_m=100.0))
        r = simulate_closed_loop(ctl, f, (start[0], start[1], 100.0), along + math.radians(45.0),
                                 wind=WindModel([drift]), workspace=ws,
                                 config=SimulationConfig(goal_xy=goal, goal_radius_m=25.0, duration_s=300.0))
        assert r.status == "reached", (name, r.status)
        deviation[name] = float(np.mean(path_deviation(np.asarray(r.X)[:, :2], dense)))
    assert deviation["launch"] < 20.0, deviation
    assert deviation["launch"] < 0.5 * deviation["field"], deviation


def test_launch_guidance_bad_input() -> None:
    ws = Workspace.empty(GRID)
    sol = solve_potential(ws, None, (20.0, 20.0), (250.0, 250.0), SolverOptions(utility="harmonic"))
    field = guidance_field(ws, sol)
    path = np.array([[20.0, 20.0], [250.0, 250.0]])
    with pytest.raises(ValueError, match="radius_m"):
        launch_guidance(field, ws, path, radius_m=-1.0)
    with pytest.raises(ValueError, match="lookahead_m"):
        launch_guidance(field, ws, path, lookahead_m=0.0)
    with pytest.raises(ValueError, match="path"):
        launch_guidance(field, ws, path[:1])
    with pytest.raises(ValueError, match="path"):
        pure_pursuit_field(np.array([[0.0, 0.0], [np.nan, 1.0]]), ws, 10.0)
    other = Workspace.empty(GridSpec.square((0.0, 0.0), 5.0, (30, 30)))
    with pytest.raises(ValueError, match="grid"):
        launch_guidance(field, other, path)
