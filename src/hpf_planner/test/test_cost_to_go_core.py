"""Cost-to-go maps (eq. 2 with eq. 3, K = 1) against closed forms; point cost and ground speed tables."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.cost_to_go import MIN_GROUND_SPEED_FRACTION, cost_to_go, ground_speed, point_cost

H = 1.0
GRID = GridSpec.square((0.0, 0.0), H, (60, 80))
GOAL = np.array([55.3, 31.7])


def _radial_policy(grid: GridSpec, goal: np.ndarray, occupied: np.ndarray | None = None) -> GuidanceField:
    """V = distance to the goal: straight rays, the exact cost is Fc(ray) * distance for uniform drift."""
    x, y = grid.cell_centres()
    dist = np.hypot(x - goal[0], y - goal[1])
    d = np.stack([goal[0] - x, goal[1] - y]) / np.maximum(dist, 1e-12)
    if occupied is not None:
        d[:, occupied] = 0.0
    return GuidanceField(grid, dist, d)


@pytest.mark.parametrize(
    "name, direction, drift, expected",
    [
        ("tailwind", (1.0, 0.0), (5.0, 0.0), 0.0),
        ("headwind", (1.0, 0.0), (-5.0, 0.0), 1.0),
        ("crosswind", (1.0, 0.0), (0.0, 2.0), 0.5),
        ("no drift", (1.0, 0.0), (0.0, 0.0), 0.5),
        ("45 deg aiding", (1.0, 0.0), (1.0, 1.0), 0.5 * (1 - np.sqrt(0.5))),
        ("unnormalised direction", (3.0, 0.0), (-1.0, 0.0), 1.0),
    ],
)
def test_point_cost_eq3(name, direction, drift, expected) -> None:
    fc = point_cost(np.array(direction)[:, None], np.array(drift)[:, None])
    assert fc[0] == pytest.approx(expected, abs=1e-12), name


@pytest.mark.parametrize(
    "name, drift, expected",
    [
        ("tailwind", (4.0, 0.0), 14.0),
        ("headwind", (-4.0, 0.0), 6.0),
        ("crosswind", (0.0, 6.0), 8.0),  # crab: sqrt(10^2 - 6^2)
        ("crosswind above airspeed", (0.0, 12.0), MIN_GROUND_SPEED_FRACTION * 10.0),
        ("headwind above airspeed", (-12.0, 0.0), MIN_GROUND_SPEED_FRACTION * 10.0),
    ],
)
def test_zermelo_ground_speed(name, drift, expected) -> None:
    g = ground_speed(np.array([[1.0], [0.0]]), np.array(drift)[:, None], 10.0)
    assert g[0] == pytest.approx(expected, rel=1e-12), name


def test_ground_speed_rejects_bad_airspeed() -> None:
    with pytest.raises(ValueError, match="airspeed_mps"):
        ground_speed(np.ones((2, 1)), np.zeros((2, 1)), 0.0)


@pytest.mark.parametrize("substeps", [0, 6])
@pytest.mark.parametrize("u, v", [(3.0, 1.0), (-2.0, 0.5), (0.0, 0.0)])
def test_uniform_drift_straight_rays_match_closed_form(u: float, v: float, substeps: int) -> None:
    """Straight rays to the goal: U = Fc(ray) (|x - goal| - r), T = (|x - goal| - r) / g(ray), both schemes."""
    radius = 2.0
    ws = Workspace.empty(GRID)
    field = _radial_policy(GRID, GOAL)
    drift = DriftTemplate.from_uv(GRID, np.full(GRID.shape, u), np.full(GRID.shape, v))
    ctg = cost_to_go(ws, field, drift, GOAL, target_radius_m=radius, airspeed_mps=10.0, substeps=substeps)
    assert ctg.status == "ok" and ctg.reachable.all()
    dist = np.maximum(field.potential - radius, 0.0)
    exact_cost = point_cost(field.direction, drift.components) * dist
    exact_time = dist / ground_speed(field.direction, drift.components, 10.0)
    # the target boundary is resolved to about a cell (cost <= 1 per metre of path): 1.5 cells
    assert np.max(np.abs(ctg.length_m - dist)) <= 1.5 * H
    assert np.max(np.abs(ctg.cost - exact_cost)) <= 1.5 * H
    assert np.max(np.abs(ctg.time_s - exact_time)) <= 1.5 * H / (10.0 - np.hypot(u, v))
    assert np.all(ctg.cost >= 0) and np.all(ctg.cost[field.potential <= radius] == 0)


def test_error_does_not_grow_with_distance() -> None:
    """First-order scheme on straight rays: the error is a boundary (target-cell) term, not O(distance)."""
    ws = Workspace.empty(GRID)
    field = _radial_policy(GRID, GOAL)
    drift = DriftTemplate.from_uv(GRID, np.full(GRID.shape, 2.0), np.full(GRID.shape, -3.0))
    ctg = cost_to_go(ws, field, drift, GOAL, target_radius_m=2.0)
    exact = point_cost(field.direction, drift.components) * np.maximum(field.potential - 2.0, 0.0)
    far = field.potential > 40
    near = (field.potential > 5) & (field.potential < 15)
    assert np.max(np.abs(ctg.cost - exact)[far]) <= np.max(np.abs(ctg.cost - exact)[near]) + 0.25 * H


def test_cost_at_points_interpolates_and_is_inf_outside() -> None:
    ws = Workspace.empty(GRID)
    field = _radial_policy(GRID, GOAL)
    ctg = cost_to_go(ws, field, DriftTemplate.zeros(GRID), GOAL, target_radius_m=2.0, airspeed_mps=5.0)
    pts = np.array([[10.2, 20.7], [40.0, 40.0], [-5.0, 10.0]])
    got = ctg.cost_at(pts)
    assert got[:2] == pytest.approx(0.5 * (np.hypot(*(pts[:2] - GOAL).T) - 2.0), abs=1.0)
    assert np.isinf(got[2])
    assert ctg.time_at(pts[:1])[0] == pytest.approx((np.hypot(*(pts[0] - GOAL)) - 2.0) / 5.0, abs=0.3)


def test_cells_whose_policy_stalls_are_unreachable() -> None:
    """A free pocket sealed off by a wall with no direction (V flat) never reaches the target: U = inf."""
    occ = np.zeros(GRID.shape, dtype=bool)
    occ[:, 20] = True  # a wall from bottom to top: the left part cannot reach the goal
    ws = Workspace(GRID, occ)
    field = _radial_policy(GRID, GOAL, occ)
    x, _ = GRID.cell_centres()
    pot = np.where(x < 20, 2.0, field.potential)  # a flat V in the left part: no lower neighbour
    direction = np.where((x < 20)[None], 0.0, field.direction)
    field = GuidanceField(GRID, pot, direction)
    ctg = cost_to_go(ws, field, DriftTemplate.zeros(GRID), GOAL)
    assert ctg.status == "partial"
    assert np.all(np.isinf(ctg.cost[:, :20])) and not np.any(ctg.reachable[:, :20])
    assert np.all(np.isfinite(ctg.cost[:, 21:]))
    assert np.isinf(ctg.cost_at(np.array([[5.0, 5.0]]))[0])


def test_obstacle_cells_are_never_used_and_shadows_stall() -> None:
    """Rays that cross an obstacle are guarded: no obstacle cell carries a value.

    V = Euclidean distance is not harmonic: the cells in the obstacle's shadow have only
    obstacle cells below them (local minima of V in free space), so they are unreachable,
    while every cell whose ray misses the obstacle stays finite.
    """
    occ = np.zeros(GRID.shape, dtype=bool)
    occ[25:35, 30:40] = True
    ws = Workspace(GRID, occ)
    field = _radial_policy(GRID, GOAL, occ)
    ctg = cost_to_go(ws, field, DriftTemplate.zeros(GRID), GOAL)
    assert np.all(np.isinf(ctg.cost[occ]))
    assert np.all(np.isfinite(ctg.cost[:15])) and np.all(np.isfinite(ctg.cost[45:]))
    assert np.all(np.isfinite(ctg.cost[:, 41:]))
    assert np.isinf(ctg.cost[30, 28]) and ctg.status == "partial"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"airspeed_mps": -1.0}, "airspeed_mps"),
        ({"target_radius_m": -2.0}, "target_radius_m"),
    ],
)
def test_bad_options_raise(kwargs, match) -> None:
    ws = Workspace.empty(GRID)
    with pytest.raises(ValueError, match=match):
        cost_to_go(ws, _radial_policy(GRID, GOAL), DriftTemplate.zeros(GRID), GOAL, **kwargs)


def test_goal_in_obstacle_or_grid_mismatch_raise() -> None:
    occ = np.zeros(GRID.shape, dtype=bool)
    occ[31, 55] = True
    with pytest.raises(ValueError, match="goal"):
        cost_to_go(Workspace(GRID, occ), _radial_policy(GRID, GOAL), DriftTemplate.zeros(GRID), GOAL)
    other = GridSpec.square((0.0, 0.0), 2.0, (30, 40))
    with pytest.raises(ValueError, match="grid"):
        cost_to_go(Workspace.empty(other), _radial_policy(GRID, GOAL), DriftTemplate.zeros(GRID), GOAL)


def test_core_modules_import_without_rclpy() -> None:
    code = (
        "import sys; sys.modules['rclpy'] = None\n"
        "import hpf_planner.cost_to_go, hpf_planner.policies, hpf_planner.breakaway\n"
        "assert 'rclpy' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


# --------------------------------------------------------------------------- one-step characteristics
def _curved_policy():
    """A solved drift-aware policy round a block (curved field lines, obstacles, a wall of the map)."""
    from hpf_planner.navigation import guidance_field
    from hpf_planner.solver import SolverOptions, solve_potential

    grid = GridSpec.square((0.0, 0.0), 1.0, (96, 96))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[38:58, 38:58] = True
    ws = Workspace(grid, occ)
    start, goal = np.array([10.5, 10.5]), np.array([86.5, 86.5])
    drift = make_vortex(grid)
    sol = solve_potential(ws, drift, start, goal, SolverOptions())
    return ws, guidance_field(ws, sol), drift, goal


def make_vortex(grid: GridSpec) -> DriftTemplate:
    from drift_forecast.scenarios import make_scenario

    return make_scenario("vortex:direction=ccw,strength=6", grid, valid_from_s=0.0)


def test_one_step_characteristics_match_the_stepped_ones(monkeypatch) -> None:
    """Where the field is straight over a characteristic and nothing blocked is in reach, one midpoint step
    of its full length replaces the six half-cell steps: U, length and time agree to 0.1 % (median) and
    1 % (99th percentile), the same cells are reachable."""
    import hpf_planner.cost_to_go as ctg_mod

    ws, field, drift, goal = _curved_policy()
    fast = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    monkeypatch.setattr(ctg_mod, "STRAIGHT_TOLERANCE_CELLS", -1.0)  # no cell is straight: every one stepped
    stepped = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    assert np.array_equal(fast.reachable, stepped.reachable)
    ok = fast.reachable
    for a, b, scale in ((fast.cost, stepped.cost, 1.0), (fast.length_m, stepped.length_m, 1.0),
                        (fast.time_s, stepped.time_s, 1.0 / 15.0)):
        rel = np.abs(a[ok] - b[ok]) / np.maximum(b[ok], scale)
        assert np.median(rel) <= 1e-3 and np.quantile(rel, 0.99) <= 1e-2, (np.median(rel), np.quantile(rel, 0.99))


def test_the_kept_geometry_follows_the_map_and_the_goal() -> None:
    """The map's part of the cost-to-go (targets, movers, the one-step room; navigation.MAP_CACHE) is made again when
    the map or the goal changes: every map computed after another equals the map computed with nothing kept."""
    from hpf_planner.navigation import MAP_CACHE
    from hpf_planner.solver import SolverOptions, solve_potential

    from hpf_planner import navigation

    grid = GridSpec.square((0.0, 0.0), 1.0, (40, 48))
    occ_a = np.zeros(grid.shape, dtype=bool)
    occ_a[15:25, 18:28] = True
    occ_b = occ_a.copy()
    occ_b[30:33, 5:30] = True  # a wall more
    drift = DriftTemplate.from_uv(grid, np.full(grid.shape, 3.0), np.full(grid.shape, 1.0), valid_from_s=0.0)
    start = np.array([4.5, 4.5])
    cases = []
    for occ in (occ_a, occ_b):
        ws = Workspace(grid, occ)
        for goal in (np.array([43.5, 36.5]), np.array([40.5, 10.5])):
            field = navigation.guidance_field(ws, solve_potential(ws, drift, start, goal, SolverOptions()))
            cases.append((ws, field, goal))

    def run(ws: Workspace, field: GuidanceField, goal: np.ndarray):
        return cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)

    fresh = []
    for case in cases:
        MAP_CACHE.clear()
        fresh.append(run(*case))
    MAP_CACHE.clear()
    for k in (0, 1, 2, 3, 2, 0, 3, 1):
        got = run(*cases[k])
        for name in ("cost", "length_m", "time_s", "reachable"):
            assert np.array_equal(getattr(got, name), getattr(fresh[k], name)), (k, name)
    assert not np.array_equal(fresh[0].cost, fresh[2].cost) and not np.array_equal(fresh[0].cost, fresh[1].cost)


def test_a_plan_that_keeps_nothing_gives_the_same_cost_to_go() -> None:
    """Within ``MAP_CACHE.not_kept()`` (hpf-plan's one plan) no table is kept, and the cost-to-go is the same."""
    from hpf_planner.navigation import MAP_CACHE
    from hpf_planner.solver import SolverOptions, solve_potential

    from hpf_planner import navigation

    grid = GridSpec.square((0.0, 0.0), 1.0, (40, 48))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[15:25, 18:28] = True
    ws = Workspace(grid, occ)
    drift = DriftTemplate.from_uv(grid, np.full(grid.shape, 3.0), np.full(grid.shape, 1.0), valid_from_s=0.0)
    goal = np.array([43.5, 36.5])
    field = navigation.guidance_field(ws, solve_potential(ws, drift, np.array([4.5, 4.5]), goal, SolverOptions()))
    MAP_CACHE.clear()
    misses = MAP_CACHE.misses
    with MAP_CACHE.not_kept():
        alone = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
        assert MAP_CACHE.misses > misses and not MAP_CACHE._items  # made, not kept
    assert MAP_CACHE.keeps
    kept = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    assert MAP_CACHE._items  # kept outside
    again = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    for name in ("cost", "length_m", "time_s", "reachable"):
        assert np.array_equal(getattr(alone, name), getattr(kept, name)), name
        assert np.array_equal(getattr(again, name), getattr(kept, name)), name
