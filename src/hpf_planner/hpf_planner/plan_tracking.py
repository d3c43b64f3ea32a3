"""The plan being flown, ROS-free: its active segment, the vehicle's progress, template windows, timing re-plans.

A stitched plan (paper section IV) is a sequence of segments, each flown on one policy. The vehicle's
progress along the path (nearest path point, monotone) selects the segment: passing a breakaway point
makes the next policy the active one. Without odometry the segment follows the clock (each segment's
``start_time_s``). In the time-aware and optimal modes a template window opening or closing calls for
a re-stitch from the vehicle; in the optimal mode so does a vehicle off its planned pass times by more
than a bound (at most once per bound of time). :class:`PlanTracker` makes these decisions; its owner
re-plans and publishes (:class:`hpf_planner.replanner.Replanner`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.timeline import Forecast

from .breakaway import BreakawayPlan
from .policies import Policy

__all__ = ["Flown", "PlanTracker", "TickDecision"]


@dataclass(frozen=True, eq=False)
class Flown:
    """What is flown at one moment: the plan's policies, the plan and the active segment's index."""

    policies: list[Policy]
    plan: BreakawayPlan
    segment: int

    def flies(self, policies: list[Policy], index: int) -> bool:
        """True when ``policies`` are this plan's very policies and the active segment flies policy ``index``."""
        return (len(self.policies) == len(policies) and all(a is b for a, b in zip(self.policies, policies))
                and self.segment < len(self.plan.segments) and self.plan.segments[self.segment].policy == index)


@dataclass(frozen=True)
class TickDecision:
    """What a tick decided: a re-plan is due (its reason), or the active segment changed (publish its guidance)."""

    replan: str = ""
    switched: bool = False


class PlanTracker:
    """The plan flown, its active segment, the vehicle's progress along it and the template window it is in."""

    def __init__(self) -> None:
        self.policies: list[Policy] = []
        self.plan: BreakawayPlan | None = None
        self.segment = 0  # the active segment
        self.progress = 0  # index of the path point the vehicle has reached
        self.window = -1  # the forecast's template window the plan is in
        self.forecast = Forecast()  # the forecast the plan was made and timed with
        self.launch: GuidanceField | None = None  # segment 0's guidance with the launch pursuit
        self.outgoing: dict[int, GuidanceField] = {}  # per policy: the published field (margin included)
        self._timing_replan = -math.inf  # when the last timing re-plan was asked for (kept across plans)

    def adopt(self, policies: list[Policy], plan: BreakawayPlan, forecast: Forecast, launch: GuidanceField | None,
              outgoing: dict[int, GuidanceField], now: float) -> None:
        """Fly ``plan`` from its first segment on (made at ``now``, in the window of ``now``)."""
        self.policies, self.plan, self.segment, self.progress = policies, plan, 0, 0
        self.forecast, self.launch, self.outgoing = forecast, launch, outgoing
        self.window = forecast.index_at(now)

    def flown(self) -> Flown | None:
        """The plan and active segment now (None before the first plan)."""
        return None if self.plan is None else Flown(self.policies, self.plan, self.segment)

    def tick(self, now: float, odom: np.ndarray | None, timing_bound_s: float) -> TickDecision:
        """Decide at time ``now`` with the vehicle at ``odom`` (None: not reported yet).

        In this order: a template window that opened or closed (time-aware and optimal modes, several
        templates) is a re-plan; so is, in the optimal mode, a vehicle more than ``timing_bound_s`` off
        its pass times (0 = never); else the progress along the path (not during a planned wait, when
        the vehicle orbits near the path) or, without odometry, the clock selects the segment.
        """
        plan = self.plan
        if plan is None:
            return TickDecision()
        if plan.mode in ("time-aware", "optimal") and len(self.forecast) > 1:
            window = self.forecast.index_at(now)
            if window != self.window:
                self.window = window
                return TickDecision(replan=f"template window {window} began")
        late = self._off_timing(plan, now, odom, timing_bound_s)
        if late:
            return TickDecision(replan=late)
        seg = self.segment
        if odom is not None:
            if now >= plan.segments[0].start_time_s:  # not during a planned wait (a hold orbit near the path)
                self.progress = plan.progress(odom, self.progress)
            seg = max(seg, plan.segment_of(self.progress))
        elif seg + 1 < len(plan.segments) and now >= plan.segments[seg + 1].start_time_s:
            seg += 1
        if seg == self.segment:
            return TickDecision()
        self.segment = seg
        return TickDecision(switched=True)

    def _off_timing(self, plan: BreakawayPlan, now: float, odom: np.ndarray | None, bound: float) -> str:
        """Optimal mode: the re-plan's reason when the vehicle is off its planned pass times by more than the bound.

        Not during a planned wait (the hold orbit is not on the path) and at most once per bound of time.
        """
        if plan.mode != "optimal" or bound <= 0 or odom is None or self.progress <= 0:
            return ""
        seg = plan.segments[plan.segment_of(self.progress)]
        if now < seg.start_time_s:
            return ""
        late = now - float(plan.pass_times_s[self.progress])
        if abs(late) <= bound or now - self._timing_replan < bound:
            return ""
        self._timing_replan = now
        return f"{abs(late):.1f} s {'behind' if late > 0 else 'ahead of'} the planned pass times"

    def active_guidance(self, now: float) -> tuple[GuidanceField, float, int, int]:
        """The active segment's guidance, its stamp (when it is active), the segment's index and its template.

        A segment without a planned wait is active now, whatever its planned start (a vehicle ahead of its
        pass times must not hold for it); one after a planned wait from when its window opens.
        """
        assert self.plan is not None
        segment = self.segment
        seg = self.plan.segments[segment]
        guidance = self.launch if (segment == 0 and self.launch is not None) else \
            self.outgoing.get(seg.policy, self.policies[seg.policy].field)
        stamp = seg.start_time_s if seg.wait_s > 0 else min(seg.start_time_s, now)
        return guidance, stamp, segment, seg.template

    def display_field(self) -> GuidanceField:
        """The active segment's policy field as published (margin included, no launch pursuit): the markers'."""
        assert self.plan is not None
        pol = self.plan.segments[self.segment].policy
        return self.outgoing.get(pol, self.policies[pol].field)
