"""The time-optimal mode behind the common interfaces: solve_potential, guidance, hpf-plan, breakaway."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_planner.breakaway import BreakawayOptions, plan_multi
from hpf_planner.metrics import path_metrics
from hpf_planner.navigation import guidance_field, integrate_path, integrate_paths
from hpf_planner.plan_mode import solve_potential
from hpf_planner.solver import SolverOptions

VA = 15.0


@pytest.fixture(scope="module")
def vortex_world() -> tuple[Workspace, object]:
    g = GridSpec.square((0.0, 0.0), 10.0, (60, 60))
    x, y = g.cell_centres()
    occ = (np.abs(x - 300.0) < 40.0) & (np.abs(y - 420.0) < 60.0)
    return Workspace(g, occ), make_scenario("vortex:direction=cw,strength=7", g)


def test_time_optimal_through_solve_potential(vortex_world) -> None:
    ws, drift = vortex_world
    start, goal = (50.0, 50.0), (550.0, 550.0)
    sol = solve_potential(ws, drift, start, goal, SolverOptions(utility="time-optimal", airspeed_mps=VA))
    assert sol.converged and sol.travel_time_s is not None and sol.direction is not None
    assert sol.potential[sol.goal_index] == pytest.approx(0.0, abs=1e-6)
    field = guidance_field(ws, sol)
    norms = np.linalg.norm(field.direction, axis=0)
    assert np.all(norms[~ws.free] == 0.0)
    assert np.allclose(norms[ws.free & sol.reachable & (norms > 0)], 1.0)
    # every free cell's path reaches the goal without entering an obstacle
    free = np.argwhere(ws.free & sol.reachable)
    cells = free[:: max(1, len(free) // 400)]
    starts = np.stack([ws.grid.axis_centres()[0][cells[:, 1]], ws.grid.axis_centres()[1][cells[:, 0]]], axis=1)
    results = integrate_paths(field, ws, starts, goal)
    assert all(r.reached for r in results), [r.status for r in results if not r.reached][:5]
    assert sum(r.guard_moves for r in results) == 0  # the field's own paths, not the fallback's (measured 0)
    for r in results:
        idx = ws.grid.cell_index(r.points)
        assert not np.any(ws.occupied[idx[:, 0], idx[:, 1]])


def test_time_optimal_flies_faster_than_the_paper_utility(vortex_world) -> None:
    ws, drift = vortex_world
    start, goal = (50.0, 50.0), (550.0, 550.0)
    times = {}
    for utility in ("time-optimal", "paper", "harmonic"):
        sol = solve_potential(ws, drift, start, goal, SolverOptions(utility=utility, airspeed_mps=VA))
        path = integrate_path(guidance_field(ws, sol), ws, start, goal, drift=drift)
        assert path.reached
        times[utility] = path_metrics(path.points, drift, ws, airspeed_mps=VA).flight_time_s
    assert times["time-optimal"] <= min(times["paper"], times["harmonic"]), times


def test_breakaway_cost_is_flight_time_in_time_optimal_mode(vortex_world) -> None:
    ws, _ = vortex_world
    g = ws.grid
    templates = [make_scenario("uniform:u=-6,v=-6", g, valid_from_s=0.0),  # headwind first
                 make_scenario("uniform:u=6,v=6", g, valid_from_s=20.0)]  # then a tailwind
    multi = plan_multi(ws, templates, (50.0, 50.0), (550.0, 550.0),
                       solver=SolverOptions(utility="time-optimal", airspeed_mps=VA),
                       breakaway=BreakawayOptions(mode="time-aware", airspeed_mps=VA))
    plan = multi.plan
    assert plan.reached
    for seg in plan.segments:  # with this mode each segment's cost IS its flight time
        assert seg.cost_U == pytest.approx(seg.flight_time_s, rel=1e-9)
    assert plan.cost_U == pytest.approx(sum(s.flight_time_s for s in plan.segments), rel=1e-9)


def test_hpf_plan_time_optimal(tmp_path: Path) -> None:
    out = tmp_path / "o"
    r = subprocess.run([sys.executable, "-m", "hpf_planner.cli", "--utility", "time-optimal", "--size", "400", "400",
                        "--resolution", "10", "--drift", "uniform:u=4,v=0", "--start", "50", "200", "--goal",
                        "350", "200", "--out", str(out), "--no-plot"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    data = json.loads((out / "plan.json").read_text())
    assert data["utility"] == "time-optimal" and data["reached"] is True
    # tailwind straight to the goal: ~300 m at 15 + 4 m/s
    assert data["flight_time_s"] == pytest.approx(300.0 / 19.0, rel=0.08)
