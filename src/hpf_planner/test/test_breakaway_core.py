"""Breakaway switching (paper section IV): figures 15/16, a constructed switch, both modes, windows, brute force."""

from __future__ import annotations

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace
from hpf_planner.breakaway import BreakawayOptions, plan_breakaway, plan_multi
from hpf_planner.metrics import path_metrics, segment_flight_times
from hpf_planner.navigation import integrate_path
from hpf_planner.policies import PolicySolver, TemplateStore, check_coverage
from hpf_planner.solver import SolverOptions

L = 100.0
N = 50
H = L / N
GRID = GridSpec.square((0.0, 0.0), H, (N, N))
X, Y = GRID.cell_centres()
SOLVER = SolverOptions(max_iterations=30, tolerance=1e-4)
AIRSPEED = 10.0


@pytest.fixture(scope="module")
def pool():
    with PolicySolver(max_workers=1) as p:
        yield p


def _free_on_path(ws: Workspace, points: np.ndarray) -> bool:
    cells = np.clip(ws.grid.cell_index(points), 0, np.asarray(ws.grid.shape) - 1)
    return not np.any(ws.occupied[tuple(cells.T)])


# --------------------------------------------------------------------------- figures 15 and 16
VORTEX_WS = Workspace(GRID, (np.abs(X - 50) < 8) & (Y > 50) & (Y < 95))  # a wall above the centre: pass below
VORTEX_START, VORTEX_GOAL = np.array([15.0, 55.0]), np.array([85.0, 55.0])


@pytest.fixture(scope="module")
def vortex_policies(pool):
    ccw = make_scenario("vortex:direction=ccw,strength=6", GRID, valid_from_s=0.0)
    cw = make_scenario("vortex:direction=cw,strength=6", GRID, valid_from_s=1e6)
    return pool.solve(VORTEX_WS, [ccw, cw], VORTEX_START, VORTEX_GOAL, SOLVER, airspeed_mps=AIRSPEED)


@pytest.mark.parametrize("mode", ["paper", "time-aware"])
def test_fig15_16_opposite_vortices_whole_path_on_first_template(vortex_policies, mode: str) -> None:
    """Below the centre a ccw vortex blows toward the goal and a cw one against it: Psi_1's path is kept."""
    plan = plan_breakaway(VORTEX_WS, vortex_policies, VORTEX_START, VORTEX_GOAL,
                          BreakawayOptions(mode=mode, airspeed_mps=AIRSPEED))
    assert plan.reached and plan.status == "reached"
    assert [s.template for s in plan.segments] == [0] and plan.breakaway_indices == ()
    assert plan.start_costs[0] < plan.start_costs[1]
    # the figure-15 observation: along Psi_1's path, proceeding on Psi_1 is always cheaper (up to a
    # cell of cost near the goal, where both policies end on the same short approach)
    u0 = vortex_policies[0].cost.cost_at(plan.points[1:])
    u1 = vortex_policies[1].cost.cost_at(plan.points[1:])
    assert np.all(u0 <= u1 + H)
    assert _free_on_path(VORTEX_WS, plan.points)
    assert np.linalg.norm(plan.points[-1] - VORTEX_GOAL) <= np.sqrt(2) * H + 1e-9
    assert plan.wait_s == 0.0 and np.all(np.diff(plan.pass_times_s) >= 0)
    m = path_metrics(plan.points, vortex_policies[0].template, VORTEX_WS, airspeed_mps=AIRSPEED)
    assert plan.cost_U == pytest.approx(m.cost_U, rel=1e-9)
    assert plan.length_m == pytest.approx(m.length_m, rel=1e-9)


def test_fig15_time_aware_must_leave_when_the_window_ends(pool) -> None:
    """Psi_2 from t = 5 s: the vehicle cannot finish on Psi_1 and switches where it passes t = 5 s.

    (At t = 3 s waiting for Psi_2 at the start arrives first, 11.9 s against 16.5 s, and the time-aware
    start choice, by arrival, takes it; at 5 s flying off on Psi_1 arrives first.)
    """
    ccw = make_scenario("vortex:direction=ccw,strength=6", GRID, valid_from_s=0.0)
    cw = make_scenario("vortex:direction=cw,strength=6", GRID, valid_from_s=5.0)
    policies = pool.solve(VORTEX_WS, [ccw, cw], VORTEX_START, VORTEX_GOAL, SOLVER, airspeed_mps=AIRSPEED)
    plan = plan_breakaway(VORTEX_WS, policies, VORTEX_START, VORTEX_GOAL, BreakawayOptions(airspeed_mps=AIRSPEED))
    assert [s.template for s in plan.segments] == [0, 1]
    k = plan.breakaway_indices[0]
    assert plan.pass_times_s[k] >= 5.0 > plan.pass_times_s[k - 1]
    assert plan.reached and _free_on_path(VORTEX_WS, plan.points)
    paper = plan_breakaway(VORTEX_WS, policies, VORTEX_START, VORTEX_GOAL, BreakawayOptions(mode="paper"))
    assert [s.template for s in paper.segments] == [0], "time-agnostic: no reason to leave Psi_1"


# --------------------------------------------------------------------------- a constructed switch
EMPTY = Workspace(GRID, np.abs(Y - 50.0) > 5.0)  # a corridor along y = 50: the paths are straight
LINE_START, LINE_GOAL = np.array([10.0, 50.0]), np.array([90.0, 50.0])
WIND = 5.0


def _along_track(tail_until_x: float | None, head_until_x: float | None, t: float) -> DriftTemplate:
    """Tailwind (+x) before x0 and headwind after (template A) or headwind before x0, tailwind after (B)."""
    if tail_until_x is not None:
        u = np.where(X < tail_until_x, WIND, -WIND)
    else:
        u = np.where(X < head_until_x, -WIND, WIND)
    return DriftTemplate.from_uv(GRID, u, np.zeros(GRID.shape), valid_from_s=t)


def _switch_policies(pool, t1: float):
    """A: free ride to x = 50 then a headwind (U_A(start) ~ 40); B: headwind to x = 60 then free (U_B(start) ~ 50).

    Along A's path U_B(x) ~ 60 - x drops below U_A(x) ~ 40 at x ~ 20: a breakaway there.
    """
    a = _along_track(50.0, None, 0.0)
    b = _along_track(None, 60.0, t1)
    return pool.solve(EMPTY, [a, b], LINE_START, LINE_GOAL, SOLVER, airspeed_mps=AIRSPEED)


def _switched(pool, t1: float, **options: object):
    """``_switch_policies(pool, t1)`` planned with 1 m of hysteresis: (policies, plan, k), the plan flying A then B.

    k is the index of its one breakaway point (A's segment ends there, B's starts).
    """
    policies = _switch_policies(pool, t1)
    opts = BreakawayOptions(airspeed_mps=AIRSPEED, hysteresis_m=1.0, hysteresis_fraction=0.0, **options)
    plan = plan_breakaway(EMPTY, policies, LINE_START, LINE_GOAL, opts)
    assert [s.template for s in plan.segments] == [0, 1]
    return policies, plan, plan.breakaway_indices[0]


def test_later_template_better_switches_at_a_breakaway_point_paper_mode(pool) -> None:
    policies, plan, k = _switched(pool, 1.0, mode="paper")  # A's segment, then B's
    assert plan.start_costs[0] < plan.start_costs[1], "step 5: the LOWEST cost policy at the start"
    beta = plan.breakaway_points
    assert beta.shape == (1, 2)
    # U_B(x) = 60 - x < U_A = 40 - margin(1)  =>  x > 21; first path point past it (a few cells of cost error)
    assert 21.0 - 3 * H <= beta[0, 0] <= 21.0 + 3 * H
    u0 = policies[0].cost.cost_at(plan.points)
    u1 = policies[1].cost.cost_at(plan.points)
    assert np.all(u1[1:k] >= u0[1:k] - 1.0 - 1e-9) and u1[k] < u0[k] - 1.0
    assert plan.reached and np.linalg.norm(plan.points[-1] - LINE_GOAL) <= np.sqrt(2) * H + 1e-9
    # the stitched cost never exceeds staying on the start policy (and is the segments' sum)
    assert plan.cost_U <= plan.start_costs[0] + 2 * H
    assert plan.cost_U == pytest.approx(sum(s.cost_U for s in plan.segments))
    seg = plan.segments
    assert seg[0].start_index == 0 and seg[0].end_index == seg[1].start_index == k
    assert seg[1].end_index == len(plan.points) - 1
    assert np.all(plan.point_template[:k] == 0) and np.all(plan.point_template[k:] == 1)


def test_time_aware_waits_for_the_later_window(pool) -> None:
    """B holds from t = 60 s: at the breakaway point the vehicle holds until T_B, then flies B."""
    policies, plan, k = _switched(pool, 60.0)  # A's segment, then B's
    arrive = plan.pass_times_s[k]
    assert arrive < 60.0
    assert plan.segments[1].start_time_s == pytest.approx(60.0)
    assert plan.segments[1].wait_s == pytest.approx(60.0 - arrive)
    assert plan.wait_s == pytest.approx(60.0 - arrive)
    assert plan.pass_times_s[k + 1] > 60.0
    # pass times: the Zermelo flight time along the path through A's wind (about 15 m/s with the tailwind)
    flown = segment_flight_times(plan.points[: k + 1], policies[0].template, airspeed_mps=AIRSPEED)
    assert arrive == pytest.approx(flown.sum(), rel=1e-6)
    assert plan.points[k, 0] - LINE_START[0] <= 15.0 * arrive + 1e-9


def test_time_aware_leaves_the_first_policy_when_its_window_closes(pool) -> None:
    """B from t = 0.4 s: A's window closes before the cost crossing; the plan is forced onto B."""
    _, plan, k = _switched(pool, 0.4)  # A's segment, then B's
    assert plan.pass_times_s[k] >= 0.4 > plan.pass_times_s[k - 1]
    assert plan.points[k, 0] < 21.0 - H, "forced before the cost crossing"
    assert plan.wait_s == 0.0


def test_time_aware_waits_at_the_start_for_a_better_future_template(pool) -> None:
    """The paper: 'had Psi_2 been the lower cost path, the agent will have to wait at the start point'.

    The time-aware start choice is by ARRIVAL (wait + flight through the forecast): it waits where the
    current template cannot be flown (a 12 m/s crosswind, above the 10 m/s airspeed, over the first
    20 m), and flies off at once where it can, even though U prefers the later template (U knows
    nothing of the wait: the issue's 74 s instead of 50 s).
    """
    good = _along_track(95.0, None, 5.0)  # tailwind all the way, from 5 s
    gale = DriftTemplate.from_uv(GRID, np.full(GRID.shape, -WIND), np.where(X < 30.0, 12.0, 0.0), valid_from_s=0.0)
    policies = pool.solve(EMPTY, [gale, good], LINE_START, LINE_GOAL, SOLVER, airspeed_mps=AIRSPEED)
    plan = plan_breakaway(EMPTY, policies, LINE_START, LINE_GOAL, BreakawayOptions(airspeed_mps=AIRSPEED))
    assert [s.template for s in plan.segments] == [1]
    assert plan.segments[0].wait_s == pytest.approx(5.0) and plan.pass_times_s[1] > 5.0
    assert plan.arrival_time_s == pytest.approx(plan.wait_s + plan.airborne_s)
    assert plan.arrival_time_s == pytest.approx(5.0 + 80.0 / 15.0, rel=0.05)
    paper = plan_breakaway(EMPTY, policies, LINE_START, LINE_GOAL, BreakawayOptions(mode="paper"))
    assert [s.template for s in paper.segments] == [1] and paper.wait_s == 0.0
    late = plan_breakaway(EMPTY, policies, LINE_START, LINE_GOAL,
                          BreakawayOptions(airspeed_mps=AIRSPEED, start_time_s=40.0))
    assert late.segments[0].template == 1 and late.wait_s == 0.0
    # a plain headwind can be flown: 5 s at 5 m/s, then the tailwind (55 m at 15 m/s) arrives at 8.7 s,
    # before the 10.3 s of waiting for the tailwind
    head = _along_track(None, 90.0, 0.0)
    flyable = pool.solve(EMPTY, [head, good], LINE_START, LINE_GOAL, SOLVER, airspeed_mps=AIRSPEED)
    fly = plan_breakaway(EMPTY, flyable, LINE_START, LINE_GOAL, BreakawayOptions(airspeed_mps=AIRSPEED))
    assert fly.start_costs[1] < fly.start_costs[0], "U prefers the later tailwind ..."
    assert fly.segments[0].template == 0 and fly.segments[0].wait_s == 0.0, "... the arrival does not"
    # (the stitching after the start is the time-aware mode's, unchanged: it breaks away to the tailwind's
    # lower U at once and holds there for its window; the optimal mode plans the 8.7 s, see test_arrival)
    assert fly.arrival_time_s == pytest.approx(fly.pass_times_s[-1] - fly.start_time_s)


# --------------------------------------------------------------------------- cost-to-go vs brute force
@pytest.mark.parametrize("which", [0, 1])
def test_cost_to_go_agrees_with_brute_force_path_integration(vortex_policies, which: int) -> None:
    """U_i and the travel time from the field vs integrate_path + path_metrics from 60 random free cells.

    Tolerance: |dU| <= 5 % of U + one cell of cost (target boundary, first-order interpolation);
    travel time within 10 % + one cell at the slowest ground speed (airspeed - vortex strength
    6 m/s). U is discontinuous across separatrices (neighbouring trajectories pass an obstacle or
    the start's source on different sides), where an interpolated U mixes both sides: at least
    90 % of the points must be within the tolerance and the median relative error below 10 % (at
    this coarse 2 m grid; about 3 % at 1 m, benchmarks/bench_replan.py).
    """
    pol = vortex_policies[which]
    rng = np.random.default_rng(7)
    free = np.flatnonzero(VORTEX_WS.free.ravel())
    pts = GRID.points()[rng.choice(free, 60, replace=False)]
    ok_u, ok_t, rel = [], [], []
    for p in pts:
        res = integrate_path(pol.field, VORTEX_WS, p, VORTEX_GOAL)
        assert res.reached, f"brute-force path from {p} did not arrive ({res.status})"
        m = path_metrics(res.points, pol.template, VORTEX_WS, airspeed_mps=AIRSPEED)
        u = pol.cost.cost_at(p[None])[0]
        t = pol.cost.time_at(p[None])[0]
        ok_u.append(abs(u - m.cost_U) <= 0.05 * m.cost_U + H)
        ok_t.append(abs(t - m.flight_time_s) <= 0.10 * m.flight_time_s + H / (AIRSPEED - 6.0))
        rel.append(abs(u - m.cost_U) / max(m.cost_U, H))
    assert np.mean(ok_u) >= 0.9, f"U within tolerance at {np.mean(ok_u):.0%} of the points"
    assert np.mean(ok_t) >= 0.9, f"time within tolerance at {np.mean(ok_t):.0%} of the points"
    assert np.median(rel) <= 0.10


# --------------------------------------------------------------------------- the solver pool and plan_multi
def test_process_pool_matches_in_process_and_warm_starts(pool) -> None:
    templates = [_along_track(50.0, None, 0.0), _along_track(None, 60.0, 1.0)]
    serial = pool.solve(EMPTY, templates, LINE_START, LINE_GOAL, SOLVER, airspeed_mps=AIRSPEED, warm_start=False)
    with PolicySolver(max_workers=2) as procs:
        parallel = procs.solve(EMPTY, templates, LINE_START, LINE_GOAL, SOLVER, airspeed_mps=AIRSPEED)
        again = procs.solve(EMPTY, templates, LINE_START, LINE_GOAL, SOLVER, airspeed_mps=AIRSPEED)
    for a, b, c in zip(serial, parallel, again):
        assert a.index == b.index
        assert np.allclose(a.solution.potential, b.solution.potential, atol=1e-9)
        assert np.allclose(a.cost.cost[a.cost.reachable], b.cost.cost[b.cost.reachable], atol=1e-9)
        assert c.solution.iterations <= b.solution.iterations, "warm start from the previous solution"


def test_plan_multi_gives_the_plan_json_keys(pool) -> None:
    templates = [_along_track(None, 60.0, 1.0), _along_track(50.0, None, 0.0)]  # out of order on purpose
    out = plan_multi(EMPTY, templates, LINE_START, LINE_GOAL, solver=SOLVER,
                     breakaway=BreakawayOptions(mode="paper", airspeed_mps=AIRSPEED), pool=pool)
    d = out.as_dict()
    for key in ("path", "length_m", "cost_U", "flight_time_s", "solve_seconds", "converged", "iterations",
                "segments", "breakaway_points"):
        assert key in d
    assert [s["template"] for s in d["segments"]] == [0, 1]
    assert d["segments"][0]["start_index"] == 0 and d["segments"][-1]["end_index"] == len(d["path"]) - 1
    assert len(d["breakaway_points"]) == 1


# --------------------------------------------------------------------------- inputs
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"mode": "greedy"}, "mode"),
        ({"airspeed_mps": 0.0}, "airspeed_mps"),
        ({"hysteresis_m": -1.0}, "hysteresis_m"),
        ({"hysteresis_fraction": 1.0}, "hysteresis_fraction"),
        ({"start_time_s": float("nan")}, "start_time_s"),
        ({"max_switches": -1}, "max_switches"),
    ],
)
def test_bad_options_raise(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        BreakawayOptions(**kwargs)


def test_bad_inputs_raise(vortex_policies) -> None:
    with pytest.raises(ValueError, match="start"):
        plan_breakaway(VORTEX_WS, vortex_policies, np.array([50.0, 70.0]), VORTEX_GOAL)
    with pytest.raises(ValueError, match="no policies"):
        plan_breakaway(VORTEX_WS, [], VORTEX_START, VORTEX_GOAL)
    with pytest.raises(ValueError, match="time order"):
        plan_breakaway(VORTEX_WS, vortex_policies[::-1], VORTEX_START, VORTEX_GOAL)
    a = DriftTemplate.zeros(GRID, valid_from_s=1.0)
    with pytest.raises(ValueError, match="valid from 1.0 s"):
        Forecast([a, a.with_time(1.0)])


def test_template_store_replaces_same_stamp_and_coverage_check() -> None:
    store = TemplateStore()
    assert store.put(DriftTemplate.zeros(GRID, valid_from_s=5.0, name="a"))
    assert store.put(DriftTemplate.zeros(GRID, valid_from_s=1.0, name="b"))
    assert not store.put(DriftTemplate.zeros(GRID, valid_from_s=5.0, name="c"))
    assert [t.name for t in store.templates()] == ["b", "c"] and len(store) == 2
    small = GridSpec.square((0.0, 0.0), H, (N // 2, N))
    check_coverage(DriftTemplate.zeros(GRID), GRID)
    with pytest.raises(ValueError, match="covers"):
        check_coverage(DriftTemplate.zeros(small), GRID)


# --------------------------------------------------------------------------- a one-template plan reads no cost map
def test_a_one_template_plan_computes_no_cost_map_and_is_the_eager_plan(pool) -> None:
    """With one candidate the start policy's path is traced for its start cost (plan_breakaway flies the same trace),
    so a lazy cost-to-go map (policies.LazyCostToGo, the in-process solves) is never computed; the plan is the same,
    point for point and cost for cost, as with the map computed first (the eager solve's policies)."""
    import pickle

    from hpf_planner.breakaway import start_policy
    from hpf_planner.cost_to_go import CostToGo
    from hpf_planner.margin import plan_workspace
    from hpf_planner.plan_request import early_guidance
    from hpf_planner.policies import LazyCostToGo, solve_policy

    tpl = make_scenario("vortex:direction=ccw,strength=6", GRID, valid_from_s=0.0)
    opts = BreakawayOptions(mode="time-aware", airspeed_mps=AIRSPEED)
    lazy = pool.solve(VORTEX_WS, [tpl], VORTEX_START, VORTEX_GOAL, SOLVER, airspeed_mps=AIRSPEED, warm_start=False)
    assert isinstance(lazy[0].cost, LazyCostToGo) and not lazy[0].cost.computed
    choice = start_policy(VORTEX_WS, lazy, VORTEX_START, VORTEX_GOAL, opts)
    assert not choice.scored and choice.index == 0 and 0 in choice.paths
    margin = plan_workspace(VORTEX_WS, 0.0, VORTEX_START, VORTEX_GOAL)
    assert early_guidance(lazy, choice, VORTEX_WS, margin) is None  # one candidate: the stitched plan follows at once
    plan = plan_breakaway(VORTEX_WS, lazy, VORTEX_START, VORTEX_GOAL, opts, start_choice=choice)
    assert plan.reached and not lazy[0].cost.computed

    eager = [solve_policy(VORTEX_WS, tpl, 0, VORTEX_START, VORTEX_GOAL, SOLVER, airspeed_mps=AIRSPEED)]
    assert isinstance(eager[0].cost, CostToGo)
    ref = plan_breakaway(VORTEX_WS, eager, VORTEX_START, VORTEX_GOAL, opts)
    np.testing.assert_array_equal(plan.points, ref.points)
    np.testing.assert_array_equal(plan.pass_times_s, ref.pass_times_s)
    assert plan.start_costs == ref.start_costs and choice.start_costs == plan.start_costs

    # read, the lazy map is the eager one; pickled (a worker's policy, a cache), it is the map itself
    np.testing.assert_array_equal(lazy[0].cost.cost, eager[0].cost.cost)
    assert lazy[0].cost.computed
    sent = pickle.loads(pickle.dumps(lazy[0]))
    assert isinstance(sent.cost, CostToGo)
    np.testing.assert_array_equal(sent.cost.cost_at(VORTEX_START[None]), eager[0].cost.cost_at(VORTEX_START[None]))
