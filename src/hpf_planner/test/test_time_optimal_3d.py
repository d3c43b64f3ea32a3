"""The time-optimal mode on 3-D grids (hpf_planner.time_optimal.varadhan_3d): Selling in 3-D, the travel time
against Zermelo's closed form in a uniform wind, convergence from every free voxel, the refusals.

The plan-quality check against a 26-connected time search is in test_solver_3d.py (the same grids as the
harmonic 3-D tests).
"""

from __future__ import annotations

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.navigation import guidance_field, integrate_paths
from hpf_planner.solver import SolverOptions
from hpf_planner.time_optimal import (
    TimeOptimalOptions,
    selling_decomposition_3d,
    solve_time_optimal_3d,
    time_optimal_guidance_3d,
)

from hpf_planner import plan_mode

VA = 15.0


def _box(n: int = 24, h: float = 10.0) -> Workspace:
    grid = GridSpec((0.0, 0.0, 0.0), (h, h, h), (n // 2, n, n))
    return Workspace(grid, np.zeros(grid.shape, dtype=bool))


def _uniform(grid: GridSpec, wind: tuple[float, float, float]) -> DriftTemplate:
    return DriftTemplate(grid, np.stack([np.full(grid.shape, c) for c in wind]))


def _zermelo_time(grid: GridSpec, goal: np.ndarray, wind: np.ndarray) -> np.ndarray:
    """Closed form in a uniform wind: the straight line at ground speed ``w.e + sqrt(va^2 - |w|^2 + (w.e)^2)``."""
    d = np.stack([goal[k] - c for k, c in enumerate(grid.cell_centres())])
    r = np.sqrt(np.sum(d**2, axis=0))
    along = np.einsum("i,i...->...", wind, d / np.maximum(r, 1e-9))
    return r / (along + np.sqrt(VA**2 - wind @ wind + along**2))


def test_selling_3d_decomposition_is_exact_and_nonnegative():
    rng = np.random.default_rng(3)
    w = rng.normal(size=(500, 3))
    w *= (rng.uniform(0.0, 0.9, 500) * VA / np.linalg.norm(w, axis=1))[:, None]
    tensors = VA**2 * np.eye(3)[None] - w[:, :, None] * w[:, None, :]
    rho, off = selling_decomposition_3d(tensors)
    assert rho.shape == (500, 6) and off.shape == (500, 6, 3) and np.all(rho >= 0)
    rebuilt = np.einsum("nk,nki,nkj->nij", rho, off.astype(float), off.astype(float))
    np.testing.assert_allclose(rebuilt, tensors, atol=1e-9 * VA**2)
    with pytest.raises(ValueError, match=r"\(n, 3, 3\)"):
        selling_decomposition_3d(tensors[:, :2, :2])


@pytest.mark.parametrize(("wind", "low", "high"), [((0.0, 0.0, 0.0), -1.2, 1.0), ((3.0, 1.0, 0.0), -0.6, 1.3)])
def test_travel_time_in_a_uniform_wind_is_zermelos_within_about_one_eps(wind, low, high):
    """5-95 % of the cells more than 5 eps from the goal (off the boundary layer): T within [low, high] eps of the
    closed form (measured -0.98..+0.54 still air, -0.28..+0.96 at 0.21 va), and never below it by more."""
    ws = _box()
    grid = ws.grid
    goal = np.array([125.0, 125.0, 65.0])
    w = np.asarray(wind)
    sol = solve_time_optimal_3d(ws, _uniform(grid, wind), goal, TimeOptimalOptions(airspeed_mps=VA))
    exact = _zermelo_time(grid, goal, w)
    eps = sol.epsilon
    inner = np.zeros(grid.shape, dtype=bool)
    inner[1:-1, 1:-1, 1:-1] = True
    sel = inner & (exact > 5 * eps)
    bias = (sol.travel_time_s - exact)[sel] / eps
    lo, hi = np.percentile(bias, [5, 95])
    assert low <= lo and hi <= high, (lo, hi)
    assert sol.status == "ok" and sol.converged and sol.goal_index == (6, 12, 12)
    assert sol.travel_time_s[sol.goal_index] == 0.0 and np.all(np.isfinite(sol.travel_time_s))


def test_every_free_voxel_reaches_the_goal_in_a_shear_over_a_wall():
    """Convergence from every free cell: a wall with a gap low on one side, wind growing with height; every free
    voxel's path on the 3-D time-optimal guidance reaches the goal and none enters the wall."""
    grid = GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 10.0), (8, 20, 20))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[:, :, 10] = True
    occ[:3, 2:6, 10] = False  # a gap at the bottom, south
    ws = Workspace(grid, occ)
    z = grid.cell_centres()[2]
    drift = DriftTemplate(grid, np.stack([0.1 * z, np.full(grid.shape, 1.0), np.zeros(grid.shape)]))
    goal = (185.0, 150.0, 45.0)
    sol = plan_mode.solve_potential(ws, drift, (15.0, 150.0, 45.0), goal, SolverOptions(utility="time-optimal",
                                                                                       airspeed_mps=VA))
    field = guidance_field(ws, sol)
    starts = np.stack([c[ws.free] for c in grid.cell_centres()], axis=1)
    results = integrate_paths(field, ws, starts, goal)
    failed = [(s.tolist(), r.status) for s, r in zip(starts, results) if not r.reached]
    assert not failed, failed[:5]
    for r in results:  # no sample in the wall
        assert not np.any(occ[tuple(grid.cell_index(r.points)[:, k] for k in range(3))])


def test_the_guidance_descends_the_travel_time_everywhere():
    """Along the ground-track direction T decreases: in every reached cell off the goal a step of a third of a cell
    along the guidance lowers T (interpolated), in a diagonal wind with an updraft."""
    ws = _box(20)
    grid = ws.grid
    goal = np.array([105.0, 105.0, 45.0])
    sol = solve_time_optimal_3d(ws, _uniform(grid, (6.0, -2.0, 1.0)), goal, TimeOptimalOptions(airspeed_mps=VA))
    field = time_optimal_guidance_3d(ws, sol)
    norms = np.sqrt(np.sum(field.direction**2, axis=0))
    cells = np.argwhere(norms > 0)
    assert cells.shape[0] == ws.free.sum() - 1  # every free cell but the goal has a unit direction
    from scipy.interpolate import RegularGridInterpolator

    z, y, x = (np.arange(n) * 10.0 + 5.0 for n in grid.shape)
    travel = RegularGridInterpolator((z, y, x), sol.travel_time_s, bounds_error=False, fill_value=None)
    here = np.stack([x[cells[:, 2]], y[cells[:, 1]], z[cells[:, 0]]], axis=1)
    step = field.direction[:, cells[:, 0], cells[:, 1], cells[:, 2]].T * (10.0 / 3.0)
    away = np.linalg.norm(here - goal, axis=1) > 20.0
    before, after = travel(here[:, ::-1]), travel((here + step)[:, ::-1])
    assert np.all(after[away] < before[away]), int(np.sum(after[away] >= before[away]))


def test_refuses_a_2d_workspace_a_blocked_goal_and_an_underflowing_grid():
    with pytest.raises(ValueError, match="needs a 3-D workspace"):
        solve_time_optimal_3d(Workspace(GridSpec.square((0.0, 0.0), 10.0, (8, 8)), np.zeros((8, 8), bool)), None,
                              (5.0, 5.0))
    ws = _box(12)
    blocked = Workspace(ws.grid, np.ones(ws.grid.shape, dtype=bool))
    with pytest.raises(ValueError, match="goal"):
        solve_time_optimal_3d(blocked, None, (55.0, 55.0, 25.0))
    long = Workspace(GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 10.0), (2, 2, 400)), np.zeros((2, 2, 400), bool))
    with pytest.raises(ValueError, match="underflows"):  # 4 km in still air at eps = 0.05 s: T/eps ~ 5000
        solve_time_optimal_3d(long, None, (5.0, 5.0, 5.0), TimeOptimalOptions(airspeed_mps=VA, epsilon=0.05))


def test_a_2d_template_on_a_3d_grid_is_level_wind():
    ws = _box(12)
    grid2 = GridSpec.square((0.0, 0.0), 10.0, (12, 12))
    flat = DriftTemplate.from_uv(grid2, np.full(grid2.shape, 4.0), np.zeros(grid2.shape))
    level = _uniform(ws.grid, (4.0, 0.0, 0.0))
    a = solve_time_optimal_3d(ws, flat, (95.0, 55.0, 25.0), TimeOptimalOptions(airspeed_mps=VA))
    b = solve_time_optimal_3d(ws, level, (95.0, 55.0, 25.0), TimeOptimalOptions(airspeed_mps=VA))
    np.testing.assert_allclose(a.travel_time_s, b.travel_time_s, rtol=1e-12)
    assert np.all(a.wind_mps[2] == 0.0)
