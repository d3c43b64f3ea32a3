"""The supervisor's decisions without ROS: when the goal goes out, and when the flight is over."""

from __future__ import annotations

import pytest
from hpf_bringup.supervision import GOAL_RESEND_S, INPUTS_WAIT_S, NO_PLAN_RESEND_S, OutcomeWatch, goal_due

WAITING = "waiting for a goal on 'goal_pose'"


@pytest.mark.parametrize(("message", "held", "seen", "due"), [
    (WAITING, 2, 2, True),  # every template this mission has seen is in the planner
    (WAITING, 1, 2, False),  # one still on its way: a goal now would be planned without it
    (WAITING, 0, 0, False),  # no template seen yet
    ("waiting for a map on 'map'", 2, 2, False),  # not yet ready for a goal
    ("planning (new goal)", 2, 2, False),
])
def test_the_first_goal_waits_for_the_planners_inputs(message: str, held: int, seen: int, due: bool) -> None:
    assert goal_due(100.0, message, {"templates_received": str(held)}, seen, ready_wall=99.0, sent_wall=None) is due


def test_the_first_goal_goes_anyway_inputs_wait_s_after_the_planner_was_ready() -> None:
    assert not goal_due(100.0 + INPUTS_WAIT_S - 0.1, "", {}, 1, ready_wall=100.0, sent_wall=None)
    assert goal_due(100.0 + INPUTS_WAIT_S + 0.1, "", {}, 1, ready_wall=100.0, sent_wall=None)
    assert not goal_due(1e6, "", {}, 1, ready_wall=None, sent_wall=None)  # never ready: never


def test_a_goal_goes_again_only_while_the_planner_still_waits_or_refused_it() -> None:
    for message in (WAITING, "rejected goal: (5.0, 5.0) is in an obstacle"):
        assert not goal_due(10.0 + GOAL_RESEND_S - 0.1, message, {}, 1, ready_wall=0.0, sent_wall=10.0)
        assert goal_due(10.0 + GOAL_RESEND_S + 0.1, message, {}, 1, ready_wall=0.0, sent_wall=10.0)
    # taken ("planning", "solving"): no re-send until NO_PLAN_RESEND_S without a plan
    assert not goal_due(10.0 + NO_PLAN_RESEND_S - 0.1, "planning (new goal)", {}, 1, ready_wall=0.0, sent_wall=10.0)
    assert goal_due(10.0 + NO_PLAN_RESEND_S + 0.1, "solving 2 policies (new goal)", {}, 1, ready_wall=0.0,
                    sent_wall=10.0)


def test_a_status_with_an_odd_template_count_is_not_the_planners_inputs() -> None:
    assert not goal_due(1.0, WAITING, {"templates_received": "two"}, 1, ready_wall=0.5, sent_wall=None)


def test_outcome_is_decided_by_the_odometry_stamps_and_positions() -> None:
    watch = OutcomeWatch(goal_xy=(100.0, 0.0), target_radius_m=10.0, time_limit_s=60.0)
    assert watch.odometry(5.0, 0.0, 0.0) is None  # the first stamp starts the time limit
    assert watch.odometry(30.0, 89.0, 0.0) is None  # 11 m to go
    assert watch.odometry(30.02, 90.0, 0.0) == "reached"  # on the radius
    assert watch.odometry(99.0, 0.0, 0.0) == "reached"  # decided once: later samples change nothing
    late = OutcomeWatch(goal_xy=(100.0, 0.0), target_radius_m=10.0, time_limit_s=60.0)
    assert late.odometry(5.0, 0.0, 0.0) is None and late.odometry(65.0, 0.0, 0.0) is None  # exactly at the limit
    assert late.odometry(65.02, 3.0, 4.0) == "time limit: 60 s of sim time passed, 97 m to go"
