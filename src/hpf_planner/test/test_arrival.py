"""Earliest arrival through the forecast's time: the forward arrival-time field and the ``optimal`` breakaway mode.

Analytic cases on straight corridors (exact on the grid graph), a wait that is truly optimal (a gale above
the airspeed), and the per-window policies: dense, every free cell's field line reaches its window's
target without the integrator's fallback.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace
from hpf_planner.arrival import arrival_field
from hpf_planner.breakaway import BreakawayOptions, plan_multi
from hpf_planner.navigation import integrate_paths
from hpf_planner.policies import PolicySolver
from hpf_planner.solver import SolverOptions

H = 10.0
GRID = GridSpec.square((0.0, 0.0), H, (40, 60))  # 600 m x 400 m
X, Y = GRID.cell_centres()
VA = 15.0
OPEN = Workspace.empty(GRID)
START, GOAL = np.array([55.0, 205.0]), np.array([555.0, 205.0])  # 500 m east along a grid row
TO = SolverOptions(utility="time-optimal", airspeed_mps=VA)


def _wind(u: float, v: float = 0.0, t: float = 0.0) -> DriftTemplate:
    return DriftTemplate.from_uv(GRID, np.full(GRID.shape, u), np.full(GRID.shape, v), valid_from_s=t)


@pytest.fixture(scope="module")
def pool():
    with PolicySolver(max_workers=1) as p:
        yield p


def test_uniform_tailwind_is_the_straight_line_at_airspeed_plus_wind() -> None:
    af = arrival_field(OPEN, Forecast([_wind(5.0)]), START, GOAL, start_time_s=2.0, airspeed_mps=VA)
    assert af.goal_arrival_s == pytest.approx(2.0 + 500.0 / 20.0, rel=1e-12)
    assert af.wait_s == pytest.approx(0.0) and len(af.ends) == 1
    # the field is causal and earliest: every reached cell no earlier than the straight flight at va + |w|
    d = np.hypot(X - START[0], Y - START[1])
    reached = np.isfinite(af.arrival_s)
    assert np.all(af.arrival_s[reached] >= 2.0 + d[reached] / 20.0 - 1e-9)


@pytest.mark.parametrize("t_switch", [10.0, 30.0])
def test_headwind_then_tailwind_flies_on_and_switches_at_the_stamp(t_switch: float) -> None:
    """Headwind 5 m/s until T1, tailwind 5 m/s after: flying on beats waiting (FIFO on a line)."""
    fc = Forecast([_wind(-5.0, t=0.0), _wind(5.0, t=t_switch)])
    af = arrival_field(OPEN, fc, START, GOAL, airspeed_mps=VA)
    # an edge started before T1 is flown in the headwind: the route is on the grid, so the crossing leg ends
    # on the first node at or after 10 m/s x T1
    flown = math.ceil(10.0 * t_switch / H) * H
    expected = flown / 10.0 + (500.0 - flown) / 20.0
    assert af.goal_arrival_s == pytest.approx(expected, rel=1e-9)
    assert af.goal_arrival_s < t_switch + 500.0 / 20.0  # waiting for the tailwind arrives later
    assert af.wait_s == pytest.approx(0.0)
    end0 = af.ends[0]
    assert end0.template == 0 and not end0.waits and end0.point[0] == pytest.approx(START[0] + flown)


def test_a_gale_above_the_airspeed_makes_waiting_optimal(pool) -> None:
    """A 20 m/s westward gale until 30 s: no edge with an eastward or a northward part can be flown (the gale's
    cross component is above the airspeed); the route holds at the start for the calm."""
    fc = Forecast([_wind(-20.0, 0.0, t=0.0), _wind(0.0, 0.0, t=30.0)])
    af = arrival_field(OPEN, fc, START, GOAL, airspeed_mps=VA)
    assert af.goal_arrival_s == pytest.approx(30.0 + 500.0 / VA, rel=1e-9)
    assert af.wait_s == pytest.approx(30.0) and af.ends[0].waits
    plan = plan_multi(OPEN, fc, START, GOAL, solver=TO, breakaway=BreakawayOptions(mode="optimal", airspeed_mps=VA),
                      pool=pool).plan
    assert plan.reached and [s.template for s in plan.segments] == [1]
    assert plan.segments[0].wait_s == pytest.approx(30.0) and plan.wait_s == pytest.approx(30.0)
    assert plan.arrival_time_s == pytest.approx(30.0 + 500.0 / VA, rel=0.02)
    assert plan.arrival_time_s == pytest.approx(plan.wait_s + plan.airborne_s)


def test_obstacles_are_never_crossed_and_unreachable_goals_are_reported() -> None:
    wall = Workspace(GRID, (np.abs(X - 300.0) < 15.0) & (Y < 350.0))
    af = arrival_field(wall, Forecast([_wind(0.0)]), START, GOAL, airspeed_mps=VA)
    assert np.all(np.isinf(af.arrival_s[wall.occupied]))
    cells = np.stack([af.route // GRID.shape[1], af.route % GRID.shape[1]], axis=1)
    assert not np.any(wall.occupied[cells[:, 0], cells[:, 1]])
    assert af.goal_arrival_s > 500.0 / VA  # the detour round the wall's end
    closed = Workspace(GRID, np.abs(X - 300.0) < 15.0)
    assert not arrival_field(closed, Forecast([_wind(0.0)]), START, GOAL, airspeed_mps=VA).reached
    with pytest.raises(ValueError, match="cannot be reached"):
        plan_multi(closed, [_wind(0.0)], START, GOAL, solver=TO, breakaway=BreakawayOptions(mode="optimal"))
    with pytest.raises(ValueError, match="goal"):
        arrival_field(wall, Forecast([_wind(0.0)]), START, np.array([300.0, 100.0]))


# --------------------------------------------------------------------------- the reversing vortex (figs. 15/16)
VGRID = GridSpec.square((0.0, 0.0), 10.0, (60, 60))
VX, VY = VGRID.cell_centres()
VWS = Workspace(VGRID, (np.abs(VX - 300.0) < 40.0) & (np.abs(VY - 300.0) < 40.0))
VSTART, VGOAL = np.array([85.0, 85.0]), np.array([515.0, 515.0])


@pytest.fixture(scope="module")
def vortex_plans(pool):
    fc = Forecast([make_scenario("vortex:direction=ccw,strength=7", VGRID, valid_from_s=0.0),
                   make_scenario("vortex:direction=cw,strength=7", VGRID, valid_from_s=25.0)])
    plans = {}
    for mode in ("paper", "time-aware", "optimal"):
        plans[mode] = plan_multi(VWS, fc, VSTART, VGOAL, solver=TO, pool=pool,
                                 breakaway=BreakawayOptions(mode=mode, airspeed_mps=VA))
    return fc, plans


def test_optimal_arrives_first_and_close_to_its_own_optimum(vortex_plans) -> None:
    _, plans = vortex_plans
    opt = plans["optimal"].plan
    assert opt.reached and len(opt.segments) == 2 and [s.template for s in opt.segments] == [0, 1]
    for mode in ("paper", "time-aware"):
        assert opt.arrival_time_s <= plans[mode].plan.arrival_time_s + 1e-9, mode
    # the stitched plan (dense policies toward the window end points, timed through the forecast) against the
    # arrival-time field's own optimum on the grid graph: within 3 %
    assert opt.arrival_time_s == pytest.approx(opt.extras["optimal_arrival_s"], rel=0.03)
    # honest times: the last pass time is the arrival, and each segment starts where the previous one ended
    assert opt.pass_times_s[-1] - opt.start_time_s == pytest.approx(opt.arrival_time_s)
    assert np.all(np.diff(opt.pass_times_s) >= 0)
    a, b = opt.segments
    assert b.start_index == a.end_index and b.start_time_s == pytest.approx(opt.pass_times_s[a.end_index])


def test_every_window_policy_reaches_its_target_from_every_free_cell(vortex_plans) -> None:
    """Dense guidance without local minima: the field itself carries every free cell, no fallback moves."""
    _, plans = vortex_plans
    multi = plans["optimal"]
    plan = multi.plan
    for seg in plan.segments:
        pol = multi.policies[seg.policy]
        target = plan.points[seg.end_index]
        free = VGRID.points()[VWS.free.ravel()]
        res = integrate_paths(pol.field, VWS, free, target, target_radius_m=2.0 * VGRID.resolution_m)
        assert all(r.reached for r in res), seg
        assert sum(r.guard_moves for r in res) == 0, seg


def test_a_replan_with_end_points_that_did_not_move_solves_nothing(vortex_plans, pool) -> None:
    fc, plans = vortex_plans
    again = plan_multi(VWS, fc, VSTART, VGOAL, solver=TO, pool=pool,
                       breakaway=BreakawayOptions(mode="optimal", airspeed_mps=VA))
    assert again.plan.extras["policies_reused"] == len(again.plan.segments)
    assert all(p is q for p, q in zip(again.policies, plans["optimal"].policies))


def test_hpf_plan_optimal_mode_writes_honest_times(tmp_path) -> None:
    """``hpf-plan --breakaway-mode optimal``: plan.json's arrival is its last pass time, waits included."""
    import json

    from hpf_planner.cli import main

    out = tmp_path / "o"
    rc = main(["--size", "600", "400", "--resolution", "10", "--drift", "uniform:u=-5", "--drift", "uniform:u=5",
               "--template-times", "0", "20", "--utility", "time-optimal", "--breakaway-mode", "optimal",
               "--start", "55", "205", "--goal", "555", "205", "--out", str(out), "-q", "--no-plot"])
    assert rc == 0
    data = json.loads((out / "plan.json").read_text())
    assert data["breakaway_mode"] == "optimal" and data["reached"] is True
    # 20 s in the headwind at 10 m/s (200 m), then 300 m at 20 m/s: 35 s, no wait
    assert data["arrival_time_s"] == pytest.approx(35.0, rel=0.03)
    assert data["arrival_time_s"] == pytest.approx(data["pass_times_s"][-1] - data["start_time_s"])
    assert data["wait_s"] == 0.0 and data["airborne_s"] == pytest.approx(data["arrival_time_s"])
    assert [s["template"] for s in data["segments"]] == [0, 1] and len(data["breakaway_points"]) == 1
