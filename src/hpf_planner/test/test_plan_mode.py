from __future__ import annotations

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.plan_mode import solve_potential as solve_either
from hpf_planner.solver import PotentialSolution, SolverOptions, TimeOptimalPotential, solve_potential

START, GOAL = (3.5, 3.5), (36.5, 36.5)


def _case() -> tuple[Workspace, DriftTemplate]:
    grid = GridSpec.square((0.0, 0.0), 1.0, (40, 40))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[10:30, 18:22] = True
    return Workspace(grid, occ), make_scenario("uniform:u=3,v=-2", grid)


@pytest.mark.parametrize("utility", ["paper", "ground-speed", "harmonic"])
def test_harmonic_utilities_are_the_solvers_own_solve(utility: str) -> None:
    ws, drift = _case()
    opts = SolverOptions(utility=utility)
    mine = solve_either(ws, drift, START, GOAL, opts)
    ref = solve_potential(ws, drift, START, GOAL, opts)
    np.testing.assert_array_equal(mine.potential, ref.potential)
    assert mine.iterations == ref.iterations and type(mine) is PotentialSolution and not hasattr(mine, "direction")


def test_time_optimal_is_the_zermelo_mode_and_the_harmonic_solver_refuses_it() -> None:
    ws, drift = _case()
    opts = SolverOptions(utility="time-optimal")
    sol = solve_either(ws, drift, START, GOAL, opts)
    assert isinstance(sol, TimeOptimalPotential) and sol.converged
    assert sol.direction.shape == (2, *ws.grid.shape)
    t = sol.travel_time_s
    assert t[sol.goal_index] == 0.0 and np.all(np.isfinite(t[ws.free])) and np.all(np.isinf(t[ws.occupied]))
    with pytest.raises(ValueError, match="plan_mode.solve_potential"):
        solve_potential(ws, drift, START, GOAL, opts)


def test_options_are_checked_before_the_choice() -> None:
    ws, drift = _case()
    with pytest.raises(ValueError, match="options must be SolverOptions"):
        solve_either(ws, drift, START, GOAL, {"utility": "time-optimal"})  # type: ignore[arg-type]
