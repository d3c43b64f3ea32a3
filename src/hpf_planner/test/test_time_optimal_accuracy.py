"""Planned accuracy of the time-optimal mode against exact Zermelo optima (issue 23, second part).

In a uniform wind the Zermelo metric is one constant (Randers) norm, so the optimum around a wall end is the taut
string through the wall's corners, and its flight time is the sum of the segments' lengths over their ground speeds:
an exact reference for the path the mode PLANS (``navigation.integrate_path`` on the guidance it publishes), flown
time measured by ``metrics.path_metrics`` as in benchmarks/bench_path_quality.py.
"""

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.metrics import path_metrics
from hpf_planner.time_optimal import (
    auto_epsilon,
    min_epsilon,
    solve_time_optimal,
    time_optimal_guidance,
    zermelo_grid_search,
    zermelo_ground_speed,
)

from hpf_planner import navigation as nav

VA = 15.0


def _leg_time(v: np.ndarray, wind: tuple[float, float]) -> float:
    d = float(np.linalg.norm(v))
    return d / float(zermelo_ground_speed(np.asarray(wind, dtype=float), v / d, VA))


def _wall_end_case(wind: tuple[float, float]):
    # 600 m, 120 cells of 5 m; a 20 m wall x in [290, 310] from the bottom edge up to y = 400; start and goal on
    # either side of it, low down: the optimum goes over the wall's top end, through its corners (290, 400), (310, 400)
    n, size = 120, 600.0
    grid = GridSpec.square((0.0, 0.0), size / n, (n, n))
    x, y = grid.cell_centres()
    ws = Workspace(grid, (x > 290.0) & (x < 310.0) & (y < 400.0))
    drift = DriftTemplate.from_uv(grid, np.full(grid.shape, wind[0]), np.full(grid.shape, wind[1]))
    start, goal = np.array([100.0, 150.0]), np.array([500.0, 150.0])
    c1, c2 = np.array([290.0, 400.0]), np.array([310.0, 400.0])
    exact = _leg_time(c1 - start, wind) + _leg_time(c2 - c1, wind) + _leg_time(goal - c2, wind)
    return ws, drift, start, goal, exact


@pytest.mark.parametrize("wind", [(0.0, 0.0), (4.0, 0.0), (-6.0, 2.0), (3.0, -3.0)])
def test_planned_time_around_a_wall_end_is_near_the_exact_optimum_and_ahead_of_the_16_connected_search(wind):
    ws, drift, start, goal, exact = _wall_end_case(wind)
    sol = solve_time_optimal(ws, drift, tuple(goal))
    path = nav.integrate_path(time_optimal_guidance(ws, sol), ws, tuple(start), tuple(goal))
    assert path.reached
    planned = path_metrics(np.asarray(path.points), drift, ws, airspeed_mps=VA).flight_time_s
    search = zermelo_grid_search(ws, drift, tuple(goal), airspeed_mps=VA, connectivity=16)
    cells = search.path_indices(ws.require_free("start", tuple(start)))
    x, y = ws.grid.cell_centres()
    pts = np.vstack([start, np.stack([x[cells[1:-1, 0], cells[1:-1, 1]], y[cells[1:-1, 0], cells[1:-1, 1]]], 1), goal])
    searched = path_metrics(pts, drift, ws, airspeed_mps=VA).flight_time_s
    # measured: 1.012-1.016 x the exact optimum (the search 1.016-1.024); with the eps rule before the second part
    # of issue 23 (eps * va 1.4 cells here, 1.19 now) 1.015-1.020, over this bound in two of these four winds
    assert planned < 1.018 * exact
    assert planned < searched
    assert planned > 0.995 * exact  # the evaluator's time of a path in free space cannot beat the optimum


def test_diffusion_floor_is_one_cell_on_fine_maps_and_the_former_1_4_cells_on_coarse_ones():
    def cells(n: int) -> float:
        grid = GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n))
        return min_epsilon(grid, VA) * VA / grid.resolution_m

    assert cells(200) == pytest.approx(1.0)
    assert cells(400) == pytest.approx(1.0)
    assert cells(70) == pytest.approx(1.4)
    assert cells(40) == pytest.approx(1.4)
    assert 1.0 < cells(120) < cells(90) < 1.4


def test_eps_at_0_9_va_is_what_it_was_before_the_smaller_light_wind_eps():
    # the 0.9 va jet's planned ground track crosses the shear at the turn radius (benchmark jet-strong, 0.0251 1/m
    # against 1/r_min = 0.0252 at this eps; 0.0287 at 0.7 x): the rule keeps eps there and lowers it in lighter wind
    grid = GridSpec.square((0.0, 0.0), 5.0, (200, 200))
    before = lambda w: auto_epsilon(grid, VA, w, cells_at_200=1.0, wind_exponent=0.5)  # noqa: E731
    assert auto_epsilon(grid, VA, 0.9 * VA) == pytest.approx(before(0.9 * VA), rel=0.01)
    for w in (0.0, 6.0, 9.0):
        assert auto_epsilon(grid, VA, w) < 0.85 * before(w)
