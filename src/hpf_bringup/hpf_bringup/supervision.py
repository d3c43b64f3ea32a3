"""The mission supervisor's decisions, ROS-free: when the goal goes out, and when the flight is over.

:class:`~hpf_bringup.mission_node.MissionSupervisor` (the ROS side) feeds these with what it recorded: the
planner's latest status (message and values), the templates seen, the odometry's stamps and positions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["GOAL_RESEND_S", "INPUTS_WAIT_S", "NO_PLAN_RESEND_S", "OutcomeWatch", "goal_due"]

#: Wall seconds the first goal waits for the planner to hold the map and the templates, once it listens.
INPUTS_WAIT_S = 10.0
#: Wall seconds between goals while the planner still says it waits for one.
GOAL_RESEND_S = 1.0
#: Wall seconds after which the goal goes again while there is no plan, whatever the planner says.
NO_PLAN_RESEND_S = 15.0


def goal_due(now_wall: float, message: str, values: Mapping[str, object], templates_seen: int,
             ready_wall: float | None, sent_wall: float | None) -> bool:
    """Whether the goal goes out (again) at ``now_wall``.

    The first time once the planner holds its inputs: its status ``message`` says it waits for a goal (so it has
    the map and a start) with ``templates_received`` at least the ``templates_seen`` by this mission. A goal sent
    before a late map or template would be refused, or planned in calm air and re-planned, and the flight would
    depend on DDS matching times. ``INPUTS_WAIT_S`` after the planner was ready (``ready_wall``) the goal goes
    anyway. Again (``sent_wall`` set) while the planner still waits for a goal or refused it, at most every
    ``GOAL_RESEND_S``, and every ``NO_PLAN_RESEND_S`` while there is no plan.
    """
    waiting = message.startswith("waiting for a goal") or message.startswith("rejected goal")
    if sent_wall is not None:
        since = now_wall - sent_wall
        return since > NO_PLAN_RESEND_S or (waiting and since > GOAL_RESEND_S)
    try:
        held = int(str(values.get("templates_received", "0")))
    except ValueError:
        held = 0
    has_inputs = message.startswith("waiting for a goal") and templates_seen > 0 and held >= templates_seen
    late = ready_wall is not None and now_wall - ready_wall > INPUTS_WAIT_S
    return has_inputs or late


@dataclass
class OutcomeWatch:
    """Reached or out of time, decided on EVERY odometry by its stamp (so not on how fast the mission runs)."""

    goal_xy: tuple[float, float]
    target_radius_m: float
    time_limit_s: float
    first_stamp_s: float | None = None
    outcome: str | None = None

    def odometry(self, stamp_s: float, x: float, y: float) -> str | None:
        """The outcome after one odometry at ``stamp_s`` at (x, y), or None while the flight goes on."""
        if self.outcome is not None:
            return self.outcome
        if self.first_stamp_s is None:
            self.first_stamp_s = stamp_s
        to_go = math.hypot(self.goal_xy[0] - x, self.goal_xy[1] - y)
        if to_go <= self.target_radius_m:
            self.outcome = "reached"
        elif stamp_s - self.first_stamp_s > self.time_limit_s:
            self.outcome = f"time limit: {self.time_limit_s:.0f} s of sim time passed, {to_go:.0f} m to go"
        return self.outcome
