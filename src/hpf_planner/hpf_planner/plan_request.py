"""One plan request of the planner node, ROS-free: the inputs it was asked with, and the plan made from them.

:func:`make_plan` runs THE plan pipeline (:func:`hpf_planner.pipeline.plan_mission`) for a
:class:`PlanRequest`: the per-template policies (from the :class:`PolicyCache` when the inputs they
were solved for are unchanged: a template window re-plan solves nothing), the start policy's
guidance sent early (before the stitching, where the start is known to reach the goal under it),
the stitched plan, the launch pursuit of the first segment and every flown policy's field extended
into the clearance margin. :class:`MadePlan` carries it with the timings and the status values.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace

from .breakaway import BreakawayPlan, StartChoice
from .margin import MarginPlan, extend_into_margin
from .pipeline import plan_mission
from .plan_tracking import Flown
from .planner_params import PlannerConfig
from .policies import Policy, PolicyCancelled, PolicySolver
from .pursuit import launch_guidance
from .solver import TimeOptimalPotential

__all__ = ["MadePlan", "PlanRequest", "PolicyCache", "early_guidance", "launch_field", "make_plan"]


class Log(Protocol):
    """The logger the core writes to (the node's, or ``logging``'s)."""

    def debug(self, message: str) -> object: ...  # noqa: D102
    def info(self, message: str) -> object: ...  # noqa: D102
    def warning(self, message: str) -> object: ...  # noqa: D102
    def error(self, message: str) -> object: ...  # noqa: D102


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """One plan to make: the inputs as they were when it was asked for, and why."""

    generation: int
    ws: Workspace
    templates: Forecast
    start: np.ndarray
    goal: np.ndarray
    start_time_s: float
    config: PlannerConfig
    solve_key: tuple
    reason: str
    created: float = field(default_factory=time.perf_counter)
    inputs_version: tuple[int, int, int] = (0, 0, 0)


class PolicyCache:
    """The last policies solved and the inputs they were solved for (``solve_key`` and the margin's radius)."""

    def __init__(self) -> None:
        self._entry: tuple[tuple, list[Policy]] | None = None

    def get(self, key: tuple) -> list[Policy] | None:
        """The policies solved for ``key``, or None."""
        hit = self._entry
        return hit[1] if hit is not None and hit[0] == key else None

    def put(self, key: tuple, policies: list[Policy]) -> None:
        """Keep ``policies`` as the ones solved for ``key`` (replacing the last)."""
        self._entry = (key, list(policies))


@dataclass(frozen=True, eq=False)
class MadePlan:
    """A plan made for a request: what the vehicle flies, what was sent early, and when each step ended."""

    policies: list[Policy]
    plan: BreakawayPlan
    forecast: Forecast  # on the planning grid: the plan was made and timed with it
    margin: MarginPlan
    launch: GuidanceField | None  # the first segment's guidance with the launch pursuit (margin included)
    outgoing: dict[int, GuidanceField]  # per flown policy: its field extended into the margin
    early_sent: bool  # the start policy's guidance went out before the stitching
    t_start: float
    t_policies: float
    t_guidance: float
    t_stitched: float

    def values(self, req: PlanRequest, *, decode_seconds: object) -> dict[str, object]:
        """The status values of this plan (docs/planner_node.md, "Status values")."""
        policies, plan = self.policies, self.plan
        worst = max(policies, key=lambda p: p.solution.residual)
        return {
            "solve_seconds": max(p.seconds for p in policies),
            "iterations": max(p.solution.iterations for p in policies),
            "residual": worst.solution.residual,
            "converged": all(p.solution.converged for p in policies),
            "policies": len(policies),
            "breakaway_mode": plan.mode,
            "breakaway_points": len(plan.breakaway_indices),
            "cost_U": plan.cost_U,
            "length_m": plan.length_m,
            "start_time_s": plan.start_time_s,
            "arrival_time_s": plan.arrival_time_s,
            "flight_time_s": plan.flight_time_s,
            "wait_s": plan.wait_s,
            "airborne_s": plan.airborne_s,
            **{k: v for k, v in plan.extras.items()},
            "last_error": "",
            "decode_seconds": decode_seconds,
            "queue_seconds": self.t_start - req.created,
            "policies_seconds": self.t_policies - self.t_start,
            "stitch_seconds": self.t_stitched - self.t_policies,
            "guidance_seconds": self.t_guidance - self.t_policies,
            "guidance_early": self.early_sent,
            "inflation_radius_m": self.margin.radius_m,
            "inputs_version": req.inputs_version,
            "templates": len(req.templates),
        }

    def status(self, reason: str) -> tuple[str, str]:
        """(level, message): OK when every solve converged on the full margin, else WARN with why."""
        converged = all(p.solution.converged for p in self.policies)
        level = "OK" if converged and not self.margin.reduced else "WARN"
        notes = [] if converged else ["solver not converged"]
        notes += [self.margin.note] if self.margin.note else []
        return level, f"plan ready ({reason})" + "".join(f", {n}" for n in notes)


def launch_field(cfg: PlannerConfig, ws: Workspace, policies: list[Policy],
                 plan: BreakawayPlan) -> GuidanceField | None:
    """The first segment's guidance with pure pursuit of the path near the start (None: not needed).

    The harmonic potential's source is the start: there every direction is a field line, and a
    vehicle leaving with another heading than the path's flies another field line
    (``pursuit.launch_guidance``). The time-optimal field has no source there and is kept as it is.
    """
    pol = policies[plan.segments[0].policy]
    if cfg.launch_radius_m <= 0 or isinstance(pol.solution, TimeOptimalPotential) or len(plan.points) < 2:
        return None
    return launch_guidance(pol.field, ws, np.asarray(plan.points)[:, :2], radius_m=cfg.launch_radius_m,
                           lookahead_m=cfg.launch_lookahead_m)


def early_guidance(policies: list[Policy], choice: StartChoice, ws_map: Workspace,
                   margin: MarginPlan) -> GuidanceField | None:
    """The start policy's guidance to publish before the path is stitched (None: wait for the stitched plan).

    Only with several candidates, and only where the start is known to reach the goal under the chosen one
    (reachable in its solve, its path from the start traced to the goal by
    :func:`~hpf_planner.breakaway.start_policy`, a finite cost-to-go), so a plan that then fails does not replace
    the last good guidance. With one candidate (one template) :func:`~hpf_planner.breakaway.start_policy` has
    already traced the whole plan: the stitched guidance follows after the launch guidance alone, and an early
    raw field just before it would only be a second message on a depth-1 topic.
    """
    if not choice.scored:
        return None
    pol = policies[choice.index]
    cell = tuple(int(i) for i in np.clip(pol.field.grid.cell_index(choice.start_point[None])[0], 0,
                                         np.asarray(pol.field.grid.shape) - 1))
    reachable = pol.solution.reachable is None or bool(pol.solution.reachable[cell])
    if not reachable or not math.isfinite(choice.start_costs[choice.index]):  # (inf: the traced path did not arrive)
        return None
    if not np.all(np.isfinite(pol.cost.cost_at(choice.start_point[None]))):
        return None
    return extend_into_margin(pol.field, ws_map, margin.radius_m)


def make_plan(req: PlanRequest, pool: PolicySolver, cache: PolicyCache, *, flown: Flown | None, log: Log,
              solving: Callable[[], object], send_early: Callable[[GuidanceField, float], object],
              cancelled: Callable[[], bool]) -> MadePlan:
    """Make the plan ``req`` asks for (module docstring).

    ``flown`` is the plan flown when the request started: a re-plan on its very policies that starts on
    the policy being flown (a template window opening) sends nothing early, so the guidance on the wire
    keeps its launch pursuit until the stitched plan replaces it. ``solving()`` is called when the
    policies are solved (not taken from ``cache``), ``send_early(field, stamp_s)`` for the early guidance.
    Raises ``PolicyCancelled`` once ``cancelled()`` and ``ValueError`` for a plan that cannot be made.
    """
    cfg = req.config
    t_start = time.perf_counter()
    if cfg.dimensions != 2:
        raise ValueError("dimensions=3 needs a 3-D map, which nav_msgs/OccupancyGrid cannot carry; plan in 2-D")
    outgoing: dict[int, GuidanceField] = {}
    stamps: dict[str, float] = {}
    early_sent: list[bool] = [False]
    margin_of: list[MarginPlan] = []

    def cached(margin: MarginPlan) -> list[Policy] | None:
        margin_of.append(margin)
        hit = cache.get((*req.solve_key, margin.radius_m))
        if hit is None:
            solving()
        return hit

    def on_start(policies: list[Policy], choice: StartChoice) -> None:
        stamps["policies"] = time.perf_counter()
        cache.put((*req.solve_key, margin_of[0].radius_m), list(policies))
        # an early raw field of the policy being flown would only drop the pursuit near the start while the path
        # is stitched
        if flown is None or not flown.flies(policies, choice.index):
            early = early_guidance(policies, choice, req.ws, margin_of[0])
            if early is not None:
                outgoing[choice.index] = early
                send_early(early, choice.start_time_s)
                early_sent[0] = True
        stamps["guidance"] = time.perf_counter()

    planned = plan_mission(
        req.ws, req.templates, req.start, req.goal, solver=cfg.solver,
        breakaway=replace(cfg.breakaway, start_time_s=req.start_time_s), inflation_radius_m=cfg.inflation_radius_m,
        pool=pool, policies=cached, on_start=on_start, cancel=cancelled,
    )
    margin = planned.margin
    if margin.note:
        log.warning(margin.note)
    policies, plan = list(planned.multi.policies), planned.multi.plan
    t_stitched = time.perf_counter()
    t_policies = t_stitched if plan.mode == "optimal" else stamps.get("policies", t_stitched)
    if cancelled():
        raise PolicyCancelled("superseded")
    if not plan.reached:
        raise ValueError(f"the stitched path does not reach the goal ({plan.status})")
    launch = launch_field(cfg, margin.workspace, policies, plan)
    for seg in plan.segments:
        if seg.policy not in outgoing:
            outgoing[seg.policy] = extend_into_margin(policies[seg.policy].field, req.ws, margin.radius_m)
    return MadePlan(policies, plan, planned.forecast, margin,
                    None if launch is None else extend_into_margin(launch, req.ws, margin.radius_m), outgoing,
                    early_sent[0], t_start, t_policies, stamps.get("guidance", t_policies), t_stitched)
