"""The planner node's state machine, ROS-free: what to plan when, which plan is flown, what goes out.

:class:`Replanner` holds the inputs (map, drift templates, goal, vehicle position) and decides when they
call for a plan: a new goal farther than ``goal_tolerance_m`` from the current one, a new map, a new or
replaced template, a parameter change, the first odometry before any plan, and the decisions of the plan
flown (:class:`~hpf_planner.plan_tracking.PlanTracker`: breakaway switches, template windows, timing). A
worker thread makes each request (:func:`~hpf_planner.plan_request.make_plan`); a newer request
supersedes a running one through the solver's cancel callback, and the last good outputs stay. In the
deterministic lockstep (:mod:`hpf_planner.lockstep`) the odometry stamps are the clock and each tick is
acknowledged once the plan it owes is out.

Outputs go through a :class:`PlannerOutputs` (the node encodes and publishes; a test records): the
active guidance (first, as soon as the start policy is known), the path, the breakaway points, the
markers and the status (level, message, values). No rclpy here.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import OccupancyMap, Workspace

from .breakaway import BreakawayPlan
from .plan_request import Log, PlanRequest, PolicyCache, make_plan
from .planner_params import PlannerConfig
from .policies import PolicySolver
from .replan_inputs import PlannerOutputs, ReplanInputs

# PlannerOutputs is hpf_planner.replan_inputs', offered here as well
__all__ = ["PlannerOutputs", "Replanner"]


class Replanner(ReplanInputs[PlanRequest]):
    """The planner's inputs, plan requests, plan tracking and outputs (module docstring).

    Arguments, threads and locking as :class:`~hpf_planner.replan_inputs.ReplanInputs`' (which also handles
    templates, goals, odometry and the status); this class adds the 2-D map, the requests, the lockstep and the
    plan flown.
    """

    def __init__(self, config: PlannerConfig, outputs: PlannerOutputs, *, clock: Callable[[], float],
                 logger: Log | None = None) -> None:
        super().__init__(config, outputs, clock=clock, logger=logger)
        self._occ: OccupancyMap | None = None
        self._ws_key: tuple = ()
        self._cache = PolicyCache()
        self._pool = PolicySolver(config.workers or None, warm_start=not config.lockstep)
        self._guidance_sent_at = 0.0  # time.perf_counter() when the last guidance was handed to the outputs

    # ---------------------------------------------------------------- state for callers
    @property
    def plan(self) -> BreakawayPlan | None:
        """The plan being flown (None before the first)."""
        return self._track.plan

    @property
    def pending(self) -> PlanRequest | None:
        """The request waiting for the worker (None: none)."""
        return self._pending

    # ---------------------------------------------------------------- worker (PlanWorker)
    def close(self) -> None:
        """Stop the worker and the solver processes (a running solve is cancelled); nothing is published after."""
        if self._worker is None:
            self._pool.close()
            return
        if not self._stop_worker():  # closed already (a configure that failed after a cleanup releases again)
            return
        self._pool.close()  # a running solve is cancelled with it
        self._join_worker()

    def _plan_done(self) -> None:
        """A request finished: acknowledge the tick that owed it, once nothing else is pending."""
        with self._lock:
            self._busy = False
            if self.config.lockstep and self._lockstep_ack_due():
                self._publish_ack()
            else:
                self.publish_status()  # plan_up_to_date may have turned true (the status timer needs a clock)

    # ---------------------------------------------------------------- inputs
    def on_map(self, occ: OccupancyMap) -> None:
        """A new map: plan on it."""
        try:
            ws = self._workspace(occ, self.config)
        except ValueError as exc:
            self.reject("map", exc)
            return
        with self._lock:
            self._occ, self._map_version = occ, self._map_version + 1
            self._ws = ws
            self._ws_key = (self._map_version, self.config.unknown_is_obstacle, self.config.planning_resolution_m)
        self.replan("new map")

    def _goal_before_map(self, goal: np.ndarray) -> None:
        """Keep a goal that came before the map (a finite one), and refuse it until the map comes."""
        self._goal = goal if np.all(np.isfinite(goal)) else self._goal
        raise ValueError("no map yet: waiting for 'map' before planning to the goal")

    @staticmethod
    def _workspace(occ: OccupancyMap, cfg: PlannerConfig) -> Workspace:
        ws = Workspace.from_occupancy(occ.grid, occ.data, unknown_is_obstacle=cfg.unknown_is_obstacle)
        return ws.resampled(cfg.planning_resolution_m) if cfg.planning_resolution_m > 0 else ws

    def _current_workspace(self, cfg: PlannerConfig) -> Workspace | None:
        """The map as the planner sees it under ``cfg`` (rebuilt when resolution or unknown handling changed)."""
        if self._occ is None:
            return None
        key = (self._map_version, cfg.unknown_is_obstacle, cfg.planning_resolution_m)
        if key != self._ws_key:
            self._ws, self._ws_key = self._workspace(self._occ, cfg), key
        return self._ws

    # ---------------------------------------------------------------- deterministic lockstep
    def _templates_planned(self) -> int:
        return len(self._track.forecast)

    # ---------------------------------------------------------------- planning
    def replan(self, reason: str) -> None:
        """Ask the worker for a plan with the current inputs (a running one is superseded), or say what is missing."""
        cfg = self.config
        with self._lock:
            try:
                ws = self._current_workspace(cfg)
            except ValueError as exc:
                self._error(f"cannot plan on the map with these parameters: {exc}")
                return
            templates = self._store.forecast
            if ws is None:
                self._set_status("WARN", "waiting for a map on 'map'")
                return
            inputs = self._goal_and_start(ws.grid, cfg)
            if inputs is None:
                return
            goal, start = inputs
            if not templates:
                templates = Forecast([DriftTemplate.zeros(ws.grid, valid_from_s=0.0, name="no drift")])
            key = (self._ws_key, self._store.version, tuple(goal), cfg.solver, cfg.breakaway.target_radius_m,
                   cfg.breakaway.airspeed_mps)
            self._generation += 1
            self._pending = PlanRequest(self._generation, ws, templates, np.array(start), goal, self.now(), cfg, key,
                                         reason, inputs_version=self._inputs_version())
            self._lock.notify()
            if self._status[1].startswith("waiting for"):  # the request is taken (a supervisor stops re-sending)
                self._set_status("OK", f"planning ({reason})")

    def _solve(self, req: PlanRequest) -> None:
        with self._lock:
            flown = self._track.flown()
        made = make_plan(
            req, self._pool, self._cache, flown=flown, log=self._log,
            solving=lambda: self._set_status("OK", f"solving {len(req.templates)} policies ({req.reason})"),
            send_early=self._send_guidance, cancelled=lambda: req.generation != self._generation,
        )
        with self._lock:
            self._track.adopt(made.policies, made.plan, made.forecast, made.launch, made.outgoing, self.now())
        self._numbers = made.values(req, decode_seconds=self._numbers.get("decode_seconds", 0.0))
        self._publish_plan(guidance=not made.early_sent or made.launch is not None)
        # the plan's first guidance left (early, or with the path): what a reader waits for from the request's start
        first_out = made.t_guidance if made.early_sent else self._guidance_sent_at
        self._numbers["guidance_out_seconds"] = first_out - made.t_start
        self._numbers["publish_seconds"] = time.perf_counter() - made.t_stitched
        self._set_status(*made.status(req.reason))

    # ---------------------------------------------------------------- outputs
    def _send_guidance(self, guidance: GuidanceField, stamp_s: float) -> None:
        self._guidance_id = self._out.guidance(guidance, stamp_s)
        self._guidance_sent_at = time.perf_counter()

    def _publish_plan(self, *, guidance: bool = True) -> None:
        plan = self._track.plan
        if plan is None:
            return
        if guidance:
            self._publish_guidance(markers=False)  # first: the controller waits for it
        else:  # already on the wire (sent early): the same policy and stamp
            self._numbers["active_template"] = plan.segments[self._track.segment].template
            self._numbers["active_segment"] = self._track.segment
        self._out.path(plan.points, plan.pass_times_s)
        self._out.breakaway_points(plan.breakaway_points, self.now())
        self._publish_markers()

    def _publish_guidance(self, *, markers: bool = True) -> None:
        with self._lock:  # one plan's fields: the worker replaces plan, launch and outgoing together
            guidance, stamp, segment, template = self._track.active_guidance(self.now())
        self._send_guidance(guidance, stamp)
        self._numbers["active_template"] = template
        self._numbers["active_segment"] = segment
        if markers:
            self._publish_markers()

    def _publish_markers(self) -> None:
        with self._lock:
            plan, guidance = self._track.plan, self._track.display_field()
        assert plan is not None
        self._out.markers(guidance, plan.points, plan.points[0], self._goal, plan.breakaway_points, self.now())
