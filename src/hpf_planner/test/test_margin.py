"""Clearance margin (hpf_planner.margin): the grown workspace, the start and radius it picks, guidance back out.

The fixed-wing test flies the paper's figure-12 workspace (the demo map, a random correlated
wind) from perturbed take-offs, with and without the margin, and compares the flown clearance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from drift_forecast.maps import load_workspace
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_planner.margin import extend_into_margin, free_graph, grow, plan_workspace
from hpf_planner.navigation import guidance_field, integrate_path, integrate_paths
from hpf_planner.plan_mode import solve_potential
from hpf_planner.solver import SolverOptions
from scipy import ndimage
from scipy.sparse import csgraph

DEMO_MAP = Path(__file__).resolve().parents[2] / "drift_forecast" / "config" / "maps" / "demo.yaml"


def _boxes() -> Workspace:
    """60 x 40 m at 1 m: two boxes 20 m tall, 10 m from the map's lower and upper edges, 14 m apart."""
    occ = np.zeros((40, 60), dtype=bool)
    occ[10:30, 15:25] = True
    occ[10:30, 39:45] = True
    return Workspace(GridSpec.square((0.0, 0.0), 1.0, occ.shape), occ)


def _sample(ws: Workspace, values: np.ndarray, pts: np.ndarray) -> np.ndarray:
    idx = np.clip(ws.grid.cell_index(pts), 0, np.asarray(ws.grid.shape) - 1)
    return values[tuple(idx.T)]


def test_grow_blocks_every_cell_nearer_than_the_radius_and_keeps_the_obstacles() -> None:
    ws = _boxes()
    clearance = ws.clearance_m()
    grown = grow(ws, 4.0)
    assert np.all(grown.occupied[ws.occupied])
    assert np.all(clearance[grown.free] >= 4.0)
    assert np.all(grown.occupied[ws.free & (clearance < 4.0)])
    assert grow(ws, 0.0) is ws
    with pytest.raises(ValueError, match="inflation radius"):
        grow(ws, -1.0)
    with pytest.raises(ValueError, match="inflation radius"):
        grow(ws, float("nan"))


def test_grow_keeps_a_goal_near_a_wall_reachable_and_relaxes_only_around_it() -> None:
    ws = _boxes()
    goal = (26.5, 20.5)  # 1.5 m from the first box's face, inside a 4 m margin
    grown = grow(ws, 4.0, keep=(goal,))
    cell = ws.require_free("goal", goal)
    assert grown.free[cell]
    labels, _ = ndimage.label(grown.free)
    assert np.sum(labels == labels[cell]) > 0.5 * grown.free.sum()  # joined to the open space, not an island
    relaxed = grown.free & (ws.clearance_m() < 4.0)
    centres = ws.grid.points()[relaxed.ravel()]
    reach = 3.0 + 1.0  # to the nearest cell clear of the margin (x = 29.5 m, 4.5 m from the box) + a cell
    assert relaxed.any() and np.all(np.linalg.norm(centres - np.array(goal), axis=1) <= reach + 1e-9)
    with pytest.raises(ValueError, match="inside an obstacle"):
        grow(ws, 4.0, keep=((20.5, 20.5),))


@pytest.mark.parametrize("corner", [(3.5, 3.5), (8.5, 8.5), (3.5, 96.5), (96.5, 50.5)])  # three corners, an edge
def test_a_start_or_goal_in_a_corner_keeps_the_whole_margin(corner: tuple[float, float]) -> None:
    """Near two walls the way out of the margin is longer than the radius: neither end shrinks the margin."""
    ws = Workspace.empty(GridSpec.square((0.0, 0.0), 1.0, (100, 100)))
    centre = (50.5, 50.5)
    for start, goal in ((corner, centre), (centre, corner)):
        mp = plan_workspace(ws, 20.0, start, goal)
        assert mp.radius_m == 20.0 and not mp.reduced, (start, goal, mp.radius_m)
        labels, _ = ndimage.label(mp.workspace.free)
        s_cell = mp.workspace.require_free("start", mp.start)
        assert labels[s_cell] == labels[mp.workspace.require_free("goal", goal)]
        if start == corner:  # moved out of the margin, about sqrt(2) radius away from a corner
            assert ws.clearance_m()[s_cell] >= 20.0
            assert np.linalg.norm(mp.start - np.array(start)) <= np.sqrt(2.0) * 20.0 + 2.0


def test_free_graph_joins_neighbours_at_their_distance_without_cutting_corners() -> None:
    occ = np.zeros((3, 3), dtype=bool)
    occ[1, 1] = True
    ws = Workspace(GridSpec.square((0.0, 0.0), 2.0, occ.shape), occ)
    g = free_graph(ws)
    assert g[0, 1] == 2.0 and g[0, 3] == 2.0  # axis neighbours
    assert g[0, 4] == 0 and g[1, 3] == 0 and g[1, 5] == 0  # the obstacle and the diagonals past it
    occ[1, 1] = False
    g = free_graph(Workspace(ws.grid, occ))
    assert g[0, 4] == pytest.approx(2.0 * np.sqrt(2.0))
    d = csgraph.dijkstra(g, directed=False, indices=0)
    assert d[8] == pytest.approx(4.0 * np.sqrt(2.0))
    occ3 = np.zeros((2, 2, 2), dtype=bool)
    g3 = free_graph(Workspace(GridSpec.square((0.0, 0.0, 0.0), 1.0, occ3.shape), occ3))
    assert g3.nnz == 8 * 7 // 2  # every pair of the 2x2x2 block, once (the solves read it undirected)
    assert g3[0, 7] == pytest.approx(np.sqrt(3.0))


def test_plan_workspace_moves_a_start_out_of_the_margin_and_shrinks_a_margin_that_closes_the_way() -> None:
    ws = _boxes()
    goal = (55.5, 20.5)
    mp = plan_workspace(ws, 4.0, (13.5, 20.5), goal)  # start 1.5 m from the first box
    assert mp.radius_m == 4.0 and not mp.reduced and mp.note == ""
    cell = mp.workspace.require_free("start", mp.start)
    assert ws.clearance_m()[cell] >= 4.0
    assert np.linalg.norm(mp.start - np.array([13.5, 20.5])) <= 4.0 + 2.0
    # a 14 m gap closes at a 7.5 m margin; from inside the enclosed area the route needs a smaller one
    occ = ws.occupied.copy()
    occ[0:10, 15:25] = True
    occ[30:40, 15:25] = True  # the first box now a wall with no way round it ...
    occ[18:22, 15:25] = False  # ... but a 4 m slot through it
    walled = Workspace(ws.grid, occ)
    mp = plan_workspace(walled, 8.0, (5.5, 20.5), goal)
    assert mp.reduced and mp.radius_m <= 2.0 and "closes every route" in mp.note
    labels, _ = ndimage.label(mp.workspace.free)
    assert labels[mp.workspace.require_free("start", mp.start)] == labels[mp.workspace.require_free("goal", goal)]
    assert plan_workspace(walled, 0.0, (5.5, 20.5), goal).workspace is walled
    with pytest.raises(ValueError, match="start .* inside an obstacle"):
        plan_workspace(ws, 4.0, (20.5, 20.5), goal)
    with pytest.raises(ValueError, match="goal .* outside the map"):
        plan_workspace(ws, 4.0, (5.5, 20.5), (80.0, 20.0))


def _margin_field(ws: Workspace, radius: float, start, goal, drift_spec: str = "none", utility: str = "paper"):
    mp = plan_workspace(ws, radius, start, goal)
    sol = solve_potential(mp.workspace, make_scenario(drift_spec, ws.grid), mp.start, goal,
                          SolverOptions(utility=utility, airspeed_mps=15.0))
    field = guidance_field(mp.workspace, sol)
    return mp, field, extend_into_margin(field, ws, mp.radius_m)


@pytest.mark.parametrize(("drift_spec", "utility"), [("none", "paper"), ("vortex:direction=cw,strength=5", "paper"),
                                                     ("vortex:direction=cw,strength=5", "time-optimal")])
def test_every_free_cell_margin_included_reaches_the_goal(drift_spec: str, utility: str) -> None:
    ws = _boxes()
    goal = (55.5, 20.5)
    mp, field, out = _margin_field(ws, 4.0, (5.5, 20.5), goal, drift_spec, utility)
    margin = ws.free & mp.workspace.occupied
    assert margin.sum() > 300
    dirs = np.linalg.norm(out.direction, axis=0)
    assert np.allclose(dirs[ws.free & (np.arange(ws.free.size).reshape(ws.free.shape) !=
                                       np.ravel_multi_index(out.goal_cell, ws.free.shape))], 1.0)
    assert np.all(out.direction[:, ws.occupied] == 0.0)
    assert np.array_equal(out.direction[:, mp.workspace.free], field.direction[:, mp.workspace.free])
    starts = ws.grid.points()[ws.free.ravel()]
    results = integrate_paths(out, ws, starts, goal)
    failures = [(s.tolist(), r.status) for s, r in zip(starts, results) if not r.reached]
    assert not failures, failures[:5]
    # by the field alone: no step replaced by the fallback (lowest-V neighbour), margin cells included (measured 0;
    # the field reversed needs thousands)
    assert sum(r.guard_moves for r in results) == 0, max(r.guard_moves for r in results)


@pytest.mark.parametrize("radius", [1.2, 1.5])
def test_a_margin_thinner_than_a_diagonal_step_still_guides_every_cell(radius: float) -> None:
    """A radius between one cell and a cell diagonal (1 m cells): margin cells whose nearest guided cell is a diagonal
    neighbour, farther than the radius, still get a unit direction (they had NaN) and every free cell reaches."""
    ws = _boxes()
    goal = (55.5, 20.5)
    mp, _, out = _margin_field(ws, radius, (5.5, 20.5), goal)
    margin = ws.free & mp.workspace.occupied
    assert margin.sum() > 100
    assert np.all(np.isfinite(out.direction))
    assert np.allclose(np.linalg.norm(out.direction, axis=0)[margin], 1.0)
    starts = ws.grid.points()[margin.ravel()]
    results = integrate_paths(out, ws, starts, goal)
    assert all(r.reached for r in results), [r.status for r in results if not r.reached][:5]


def test_margin_guidance_leads_away_from_a_face_and_has_no_local_minima() -> None:
    ws = _boxes()
    mp, field, out = _margin_field(ws, 4.0, (5.5, 20.5), (55.5, 20.5))
    # the margin beside the first box's west face (x 11..15 m, rows clear of its corners): -x leads away
    d = out.direction[:, 14:26, 11:15]
    assert np.all(d[0] <= 1e-12)  # never toward the face
    assert np.all(np.diff(d[0].mean(axis=0)) < 0)  # the deeper (the nearer the face), the more outward
    # every margin cell has a free neighbour (axis or diagonal) of lower potential
    v = np.where(ws.free, out.potential, np.inf)
    pad = np.pad(v, 1, constant_values=np.inf)
    lowest = np.full(v.shape, np.inf)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                lowest = np.minimum(lowest, pad[1 + dy:1 + dy + v.shape[0], 1 + dx:1 + dx + v.shape[1]])
    margin = ws.free & mp.workspace.occupied
    assert np.all(lowest[margin] < v[margin])
    assert np.all(v[margin] <= 1.0 + 1e-3)


def test_planned_path_keeps_the_margin_outside_the_goal_disc() -> None:
    ws = _boxes()
    goal = (55.5, 20.5)
    for radius in (0.0, 4.0):
        mp, field, _ = _margin_field(ws, radius, (5.5, 20.5), goal, "vortex:direction=ccw,strength=5")
        path = integrate_path(field, mp.workspace, mp.start, goal).points
        clearance = _sample(ws, ws.clearance_m(), path)
        far = np.linalg.norm(path - np.array(goal), axis=1) > radius + 1.0
        if radius == 0.0:
            base = clearance[far].min()
        else:
            assert clearance[far].min() >= radius
            assert clearance[far].min() > base


@pytest.mark.slow
def test_fixed_wing_keeps_its_distance_with_the_margin_and_grazes_without_it() -> None:
    """Figure 12's workspace, a 5 m/s random wind, 4 take-offs with perturbed heading and position."""
    from hpf_controller.control_law import ControllerConfig, HyperStateController
    from hpf_controller.models import FixedWingModel
    from hpf_controller.simulation import SimulationConfig, WindModel, simulate_closed_loop
    from hpf_planner.pursuit import launch_guidance

    ws = load_workspace(DEMO_MAP)
    drift = make_scenario("random:seed=7,scale=150,strength=5", ws.grid)
    start, goal = np.array([100.0, 100.0]), np.array([900.0, 900.0])
    ctl = HyperStateController(FixedWingModel(), ControllerConfig(cruise_speed_mps=15.0, target_altitude_m=100.0,
                                                                  min_air_speed_mps=12.0))
    clearance = ws.clearance_m()
    rng = np.random.default_rng(0)
    takeoffs = [(start + rng.uniform(-15.0, 15.0, 2), -0.87 + rng.uniform(-0.6, 0.6)) for _ in range(4)]
    flown = {}
    for radius in (0.0, 30.0):
        mp = plan_workspace(ws, radius, start, goal)
        sol = solve_potential(mp.workspace, drift, mp.start, goal)
        field = guidance_field(mp.workspace, sol)
        path = integrate_path(field, mp.workspace, mp.start, goal).points
        field = extend_into_margin(launch_guidance(field, mp.workspace, path), ws, mp.radius_m)
        worst = []
        for xy, heading in takeoffs:
            r = simulate_closed_loop(ctl, field, (xy[0], xy[1], 100.0), heading, wind=WindModel([drift]),
                                     workspace=ws, config=SimulationConfig(goal_xy=tuple(goal), goal_radius_m=25.0,
                                                                          duration_s=300.0, control_period_s=0.1))
            if radius > 0:
                assert r.status == "reached", (xy.tolist(), heading, r.status)
            worst.append(float(_sample(ws, clearance, r.X[:, :2]).min()))
        flown[radius] = worst
    assert min(flown[30.0]) >= 15.0  # half the margin: the overshoot of a turn stays inside it
    assert min(flown[0.0]) < 10.0  # without it some of the same take-offs pass a corner closer than 10 m
    assert min(flown[30.0]) > min(flown[0.0]) + 10.0
