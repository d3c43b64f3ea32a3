"""The planner node's state machine without ROS: what is planned when, the segment flown, the lockstep's ticks.

:class:`Replanner` is driven here as the node drives it (map, templates, goal, odometry, timer ticks) on a
clock the test sets, with the worker's requests solved in the test's thread (``solve_pending``) and every
output recorded in the order it went out.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import OccupancyMap
from hpf_planner.lockstep import TICK_PERIOD_S, Arrival, LockstepTicks, lockstep_from_values, lockstep_values
from hpf_planner.planner_params import PlannerConfig, default_values
from hpf_planner.replanner import Replanner

if TYPE_CHECKING:
    from conftest import Recorder  # the shared test double (this folder's conftest.py)

GRID = GridSpec.square((0.0, 0.0), 2.0, (50, 50))
X, Y = GRID.cell_centres()
CORRIDOR = OccupancyMap(GRID, np.where(np.abs(Y - 50.0) > 5.0, 100, 0).astype(np.int8))  # along y = 50
START, GOAL = np.array([10.0, 50.0]), np.array([90.0, 50.0])


def _template(u: np.ndarray, valid_from_s: float) -> DriftTemplate:
    return DriftTemplate.from_uv(GRID, u, np.zeros(GRID.shape), valid_from_s=valid_from_s)


def _a(t: float = 0.0) -> DriftTemplate:
    """Tailwind (+x) to x = 50, headwind after."""
    return _template(np.where(X < 50.0, 5.0, -5.0), t)


def _b(t: float) -> DriftTemplate:
    """Headwind to x = 60, tailwind after: cheaper than A from x ~ 21 on (a breakaway point there)."""
    return _template(np.where(X < 60.0, -5.0, 5.0), t)


class Clock:
    """The node's clock, set by the test."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def make(recorder: type[Recorder]):
    """make(**parameters) -> (core, recorder, clock): a Replanner without its worker thread."""
    made: list[Replanner] = []

    def _make(**params: object) -> tuple[Replanner, Recorder, Clock]:
        values = {**default_values(), "workers": 1, "max_iterations": 30, "tolerance": 1e-4,
                  "cruise_airspeed_mps": 10.0, "start_m": [float(START[0]), float(START[1])], **params}
        rec, clock = recorder(), Clock()
        core = Replanner(PlannerConfig.from_values(values), rec, clock=clock)
        made.append(core)
        return core, rec, clock

    yield _make
    for core in made:
        core.close()


def _planned(core: Replanner, rec: Recorder, *templates: DriftTemplate, goal: np.ndarray = GOAL) -> None:
    """Map, templates and goal in; the plan they call for made."""
    core.on_map(CORRIDOR)
    for tpl in templates:
        core.on_template(tpl, decode_start=0.0)
    core.on_goal(goal, "map")
    assert core.pending is not None and core.pending.reason == "new goal"
    assert core.solve_pending()
    level, message, _ = rec.last_status()
    assert (level, message) == ("OK", "plan ready (new goal)"), message


# --------------------------------------------------------------------------- inputs and the requests they make
def test_a_goal_before_the_map_is_rejected_with_the_message_and_planned_once_the_map_is_in(make) -> None:
    core, rec, _ = make()
    core.on_goal(GOAL, "map")
    text = "rejected goal: no map yet: waiting for 'map' before planning to the goal"
    level, message, values = rec.last_status()
    assert (level, message, values["last_error"]) == ("ERROR", text, text)
    assert core.pending is None and not rec.guidances()
    core.on_map(CORRIDOR)  # the goal was kept: the map alone makes a request for it
    assert core.pending is not None and core.pending.reason == "new map"
    np.testing.assert_array_equal(core.pending.goal, GOAL)
    np.testing.assert_array_equal(core.pending.start, START)


@pytest.mark.parametrize(("goal", "frame", "why"), [
    ((90.0, 50.0), "odom", "goal frame 'odom' is not 'map'"),
    ((90.0, 90.0), "map", "goal"),  # in the wall of the corridor
])
def test_a_bad_goal_is_rejected_and_the_last_plan_stays(make, goal, frame, why) -> None:
    core, rec, _ = make()
    _planned(core, rec, _a())
    plan, n_out = core.plan, len(rec.guidances())
    core.on_goal(np.array(goal), frame)
    level, message, _ = rec.last_status()
    assert level == "ERROR" and message.startswith("rejected goal: ") and why in message
    assert core.pending is None and core.plan is plan and len(rec.guidances()) == n_out


def test_each_status_says_which_input_is_missing(make) -> None:
    core, rec, _ = make(start_m=[])
    core.on_template(_a(), decode_start=0.0)
    assert rec.last_status()[:2] == ("WARN", "waiting for a map on 'map'")
    core.on_map(CORRIDOR)
    assert rec.last_status()[:2] == ("WARN", "waiting for a goal on 'goal_pose'")
    core.on_goal(GOAL, "map")
    assert rec.last_status()[:2] == ("WARN", "waiting for uav/odom (or set the 'start_m' parameter)")
    assert core.pending is None
    core.on_odometry(np.array([12.0, 50.0]), 0.0, "map")
    assert core.pending is not None and core.pending.reason == "vehicle position known"
    np.testing.assert_array_equal(core.pending.start, [12.0, 50.0])
    with pytest.raises(ValueError, match="ignoring odometry in frame 'odom'"):
        core.on_odometry(np.array([12.0, 50.0]), 0.0, "odom")


def test_a_new_goal_plans_and_a_goal_within_the_tolerance_does_not(make) -> None:
    core, rec, clock = make(goal_tolerance_m=1.0)
    clock.t = 3.0
    _planned(core, rec, _a())
    # the solve's status first, the guidance before the path, then the plan's status
    kinds = rec.kinds()
    assert kinds.index("guidance") < kinds.index("path") < kinds.index("breaks")
    assert ("OK", "solving 1 policies (new goal)") in [(s[1], s[2]) for s in rec.statuses()]
    _, _, values = rec.last_status()
    assert values["plan_up_to_date"] is True and values["templates_received"] == 1 and values["policies"] == 1
    assert core.plan is not None and core.plan.start_time_s == pytest.approx(3.0)
    n = len(rec.events)
    core.on_goal(GOAL + [0.0, 0.9], "map")  # re-sent, within 1 m: no new solve, nothing published
    assert core.pending is None and len(rec.events) == n
    core.on_goal(np.array([70.0, 50.0]), "map")
    assert core.pending is not None and core.pending.reason == "new goal"
    core.publish_status()
    assert rec.last_status()[2]["plan_up_to_date"] is False  # a request is pending
    assert core.solve_pending()
    assert rec.last_status()[2]["plan_up_to_date"] is True
    assert np.linalg.norm(core.plan.points[-1] - [70.0, 50.0]) <= 2 * GRID.spacing_m[0]


def test_a_newer_request_supersedes_the_pending_one(make) -> None:
    core, rec, _ = make()
    core.on_map(CORRIDOR)
    core.on_goal(GOAL, "map")
    first = core.pending
    core.on_template(_a(), decode_start=0.0)
    assert core.pending is not first and core.pending.reason == "new drift template"
    assert core.pending.generation == first.generation + 1
    assert core.solve_pending() and not core.solve_pending()
    assert rec.last_status()[1] == "plan ready (new drift template)"


def test_a_new_template_replans_with_a_policy_for_each(make) -> None:
    core, rec, _ = make()
    _planned(core, rec, _a())
    core.on_template(_b(1.0), decode_start=0.0)
    assert core.pending is not None and core.pending.reason == "new drift template"
    assert len(core.pending.templates) == 2
    assert core.solve_pending()
    level, message, values = rec.last_status()
    assert message == "plan ready (new drift template)"
    assert values["policies"] == 2 and values["templates_received"] == 2 and values["templates"] == 2


def test_a_plan_that_cannot_be_made_keeps_the_last_one(make) -> None:
    core, rec, _ = make()
    _planned(core, rec, _a())
    plan = core.plan
    core.config = PlannerConfig.from_values({**default_values(), "dimensions": 3, "start_m": [*START, 30.0]})
    core.replan("parameters changed")
    assert core.solve_pending()
    level, message, values = rec.last_status()
    assert level == "ERROR" and message.startswith("planning failed (parameters changed), keeping the last plan: ")
    assert "dimensions=3" in message and values["last_error"] == message and core.plan is plan


# --------------------------------------------------------------------------- the plan flown
def test_the_active_segment_advances_at_the_breakaway_point(make) -> None:
    """Paper mode: A cheap first, B cheap from x ~ 21: passing beta_1 publishes B's guidance, not before."""
    core, rec, clock = make(breakaway_mode="paper", hysteresis_m=1.0, hysteresis_fraction=0.0)
    _planned(core, rec, _a(), _b(1.0))
    plan = core.plan
    assert [s.template for s in plan.segments] == [0, 1] and core.segment == 0
    assert rec.last_status()[2]["active_segment"] == 0
    k = plan.breakaway_indices[0]
    assert 15.0 <= plan.points[k, 0] <= 30.0
    first = rec.guidances()[-1][1]
    n = len(rec.guidances())
    clock.t = 1.0
    for p in plan.points[: k - 1]:  # up to just before beta_1: still on A
        core.on_odometry(p[:2].copy(), clock.t, "map")
        core.on_timer()
    assert core.segment == 0 and len(rec.guidances()) == n
    for p in plan.points[k - 1 : k + 2]:
        core.on_odometry(p[:2].copy(), clock.t, "map")
        core.on_timer()
    assert core.segment == 1 and len(rec.guidances()) == n + 1
    second = rec.guidances()[-1][1]
    assert not np.allclose(first.potential, second.potential), "the next policy's field"
    _, _, values = rec.last_status()
    assert values["active_segment"] == 1 and values["active_template"] == 1
    assert core.pending is None  # a switch re-plans nothing


def test_a_template_window_opening_restitches_on_the_solved_policies(make) -> None:
    """Time-aware: B from t = 50 s; at 49.9 s nothing, at 50 s a re-plan onto B without a solve."""
    core, rec, clock = make()
    _planned(core, rec, _a(), _b(50.0))
    assert core.plan.segments[0].template == 0 and core.plan.segments[-1].start_time_s >= 50.0  # flies A first
    clock.t = 49.9
    core.on_timer()
    assert core.pending is None
    clock.t = 50.0
    core.on_timer()
    assert core.pending is not None and core.pending.reason == "template window 1 began"
    n = len(rec.statuses())
    assert core.solve_pending()
    messages = [s[2] for s in rec.statuses()[n:]]
    assert not any(m.startswith("solving") for m in messages), "the window re-plan reuses the solved policies"
    _, message, values = rec.last_status()
    assert message == "plan ready (template window 1 began)"
    assert values["active_template"] == 1 and values["breakaway_points"] == 0
    clock.t = 50.1
    core.on_timer()
    assert core.pending is None  # the same window: no second re-plan


# --------------------------------------------------------------------------- deterministic lockstep
def _acks(rec: Recorder) -> list[tuple[float, float, str, int]]:
    return [a for a in (lockstep_from_values(s[3]) for s in rec.statuses()) if a is not None]


def test_lockstep_a_tick_owed_while_a_plan_is_computed_is_acknowledged_once_the_plan_is_out(make) -> None:
    core, rec, clock = make(lockstep=True)
    clock.t = 1e6  # the node's clock is not the lockstep's
    core.on_map(CORRIDOR)
    core.on_template(_a(), decode_start=0.0)
    core.on_goal(GOAL, "map")
    core.on_odometry(START.copy(), 0.0, "map")  # tick 0 owes the plan the first odometry asked for
    assert core.pending is not None and core.pending.start_time_s == 0.0
    core.on_odometry(START.copy(), 0.02, "map")  # still owed: nothing acknowledged
    assert _acks(rec) == []
    assert core.solve_pending()
    acks, digest = _acks(rec), f"digest-{len(rec.guidances())}"  # the guidance on the wire
    assert acks == [(0.0, TICK_PERIOD_S, digest, 1)]
    kinds = rec.kinds()
    ack_at = next(i for i, e in enumerate(rec.events) if e[0] == "status" and "lockstep_acked_s" in e[3])
    assert kinds.index("guidance") < kinds.index("path") < ack_at, "acknowledged after the plan is out"
    assert rec.statuses()[-1][4] == 0.02  # the lockstep's time: the last odometry stamp
    core.on_odometry(START.copy(), 0.02, "map")  # the same stamp re-sent: the same acknowledgement again
    assert _acks(rec)[-1] == acks[-1] and len(_acks(rec)) == 2
    core.on_odometry(START.copy(), 0.04, "map")  # between ticks: nothing
    assert len(_acks(rec)) == 2
    core.on_odometry(START.copy(), 0.1, "map")  # a tick that owes nothing: acknowledged at once
    assert _acks(rec)[-1] == (0.1, 0.1 + TICK_PERIOD_S, digest, 1) and core.pending is None
    core.on_timer()  # the node-clock timer does nothing in the lockstep
    assert core.pending is None and len(_acks(rec)) == 3


def test_lockstep_a_re_sent_odometry_is_not_acknowledged_while_a_plan_is_made(make) -> None:
    """The tick was acknowledged before the goal came (no guidance yet: the controller waits at it).

    The plan's early guidance goes out before the stitched one; an acknowledgement of the re-sent odometry in
    between would name it, and the controller would fly it until the next tick or not, as the re-send's wall
    time fell. The re-send gets nothing while the plan is made; the plan's end acknowledges the tick again,
    naming the guidance the plan ended with.
    """
    core, rec, clock = make(lockstep=True)
    core.on_map(CORRIDOR)
    core.on_template(_a(), decode_start=0.0)
    core.on_template(_b(10.0), decode_start=0.0)  # two candidates: the start policy's raw field goes out early
    core.on_odometry(START.copy(), 0.0, "map")  # no goal yet: acknowledged at once, naming no guidance
    assert core.pending is None and _acks(rec) == [(0.0, TICK_PERIOD_S, "", 0)]  # no plan: no templates
    core.on_goal(GOAL, "map")
    assert core.pending is not None
    sent = rec.guidance

    def guidance_then_re_send(field, stamp_s: float) -> str:
        digest = sent(field, stamp_s)
        core.on_odometry(START.copy(), 0.0, "map")  # the simulator re-sends the waiting odometry now
        return digest

    rec.guidance = guidance_then_re_send  # type: ignore[method-assign]
    assert core.solve_pending()
    rec.guidance = sent  # type: ignore[method-assign]
    assert len(rec.guidances()) == 2, "an early raw field, then the stitched one with its launch pursuit"
    final = f"digest-{len(rec.guidances())}"
    acks = _acks(rec)  # every status carries the last acknowledgement's values
    assert {a[2] for a in acks} == {"", final}, "the early guidance is never named"
    assert acks[-1] == (0.0, TICK_PERIOD_S, final, 2)
    first_final = next(i for i, e in enumerate(rec.events) if e[0] == "status" and e[3].get("guidance_digest") == final)
    assert rec.kinds().index("path") < first_final, "named once the plan is out"
    core.on_odometry(START.copy(), 0.0, "map")  # re-sent again: the same acknowledgement
    assert _acks(rec)[-1] == (0.0, TICK_PERIOD_S, final, 2)


@pytest.mark.parametrize(("stamps", "arrivals"), [
    ([0.0, 0.05, 0.1, 0.1, 0.15, 0.2], ["tick", "skip", "tick", "resent", "skip", "tick"]),
    ([0.3, 0.3, 0.35, 0.35], ["tick", "resent", "skip", "resent"]),
])
def test_lockstep_ticks_every_period_of_stamps(stamps, arrivals) -> None:
    ticks = LockstepTicks()
    got = []
    for t in stamps:
        arrival = ticks.arrive(t)
        got.append(arrival.value)
        if arrival is Arrival.TICK:
            assert ticks.decided(t, planning=False) and ticks.acked_s == t
    assert got == arrivals and ticks.next_tick_s == pytest.approx(ticks.acked_s + TICK_PERIOD_S)


def test_lockstep_an_owed_tick_waits_for_every_pending_plan() -> None:
    ticks = LockstepTicks()
    assert ticks.arrive(0.0) is Arrival.TICK and not ticks.decided(0.0, planning=True)
    assert ticks.arrive(0.2) is Arrival.SKIP, "no tick while one is owed"
    assert ticks.plan_out(pending=True) is None and ticks.owed_s == 0.0  # a newer request: still owed
    assert ticks.plan_out(pending=False) == 0.0 and ticks.owed_s is None
    assert (ticks.acked_s, ticks.next_tick_s) == (0.0, TICK_PERIOD_S)
    assert ticks.arrive(0.2) is Arrival.TICK


def test_lockstep_values_round_trip_exactly() -> None:
    values = lockstep_values(0.30000000000000004, 0.4, "abc", 3)
    assert values["lockstep_acked_s"] == "0.30000000000000004"
    assert lockstep_from_values(values) == (0.30000000000000004, 0.4, "abc", 3)
    assert lockstep_from_values({"lockstep_acked_s": "1.0"}) is None


def test_lockstep_values_are_the_codecs() -> None:
    codec = pytest.importorskip("hpf_planner.codec")
    for args in [(0.1, 0.2, "d", 1), (-1e-300, 1e300, "", 0)]:
        assert codec.lockstep_values(*args) == lockstep_values(*args)


def test_the_planner_core_imports_without_ros(imports_without_ros) -> None:
    imports_without_ros("hpf_planner.replanner", "hpf_planner.plan_request", "hpf_planner.plan_tracking",
                        "hpf_planner.lockstep", "hpf_planner.planner_params")
