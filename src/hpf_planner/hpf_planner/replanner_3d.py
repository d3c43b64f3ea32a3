"""planner_node's 3-D core (``dimensions:=3``, issue 22), ROS-free: voxels, drift templates, goal and start in 3-D.

:class:`Replanner3D` has the interface of :class:`hpf_planner.replanner.Replanner` that the node drives
(inputs, timer, status, worker thread, :class:`~hpf_planner.replan_inputs.PlannerOutputs`; the handlers both share
are :class:`~hpf_planner.replan_inputs.ReplanInputs`'), over a 3-D plan: the voxels of ``map_3d``
(:class:`hpf_common.workspace.VoxelMap`), the drift templates (each a 3-D one resampled, a 2-D one grown with
height over the terrain by the power law of :func:`hpf_planner.plan_3d.drift_over_terrain`, as
``hpf-plan --dimensions 3`` does; none: still air), a goal and a start ``(x, y, z)`` (the vehicle's odometry once
it reports, ``start_m`` before), and :func:`hpf_planner.plan_3d.plan_3d`. A newer request supersedes a running
solve (its cancel callback); a plan
that cannot be made gives one ERROR status and the last good plan stays on the wire.

Several templates (cubic voxels): ``plan_3d``'s breakaway plan of section IV (one 3-D policy per template, the
path stitched at the breakaway points, ``breakaway_mode`` time-aware or paper from the request's time), flown as
the 2-D plans are: :class:`~hpf_planner.plan_tracking.PlanTracker` picks the active segment from the vehicle's
progress (or the clock), so passing a breakaway point republishes ``hpf/guidance`` with the next policy, and a
template window opening or closing re-plans from the vehicle (all policies solved again: no policy cache in 3-D).
The breakaway points go out on ``hpf/breakaway_points`` with their z.

The climb limit of a fixed-wing (``max_flight_path_angle_rad``, ``climb_slope_envelope``) and the clearance margin
(``inflation_radius_m``) are :func:`~hpf_planner.plan_3d.plan_3d`'s.
Not in 3-D yet, refused with one ERROR status (:func:`unsupported_3d`): several templates on layers of another
thickness or in the optimal breakaway mode, the clearance margin on layers of another thickness and
``planning_resolution_m``. The
deterministic lockstep works as in 2-D (each tick acknowledged; one that owes a plan once it is out). The
guidance on the wire has the launch pursuit of the path near its start (``launch_radius_m``,
``launch_lookahead_m``: :func:`hpf_planner.plan_3d.launch_guidance_3d`, as the 2-D plans have it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import OccupancyMap, VoxelMap, Workspace

from .plan_3d import Plan3DResult, drift_over_terrain, launch_guidance_3d, plan_3d
from .plan_request import Log
from .plan_tracking import PlanTracker
from .planner_params import PlannerConfig
from .policies import PolicyCancelled
from .replan_inputs import PlannerOutputs, ReplanInputs

__all__ = ["Replanner3D", "unsupported_3d"]


def unsupported_3d(cfg: PlannerConfig, templates: int, workspace: Workspace | None = None) -> str:
    """Why a 3-D plan cannot be made with these parameters, this many templates and these voxels ('' when it can)."""
    if templates > 1 and cfg.breakaway.mode == "optimal":
        return (f"the optimal breakaway mode is 2-D only, {templates} templates received; set breakaway_mode to"
                " time-aware or paper")
    if templates > 1 and workspace is not None and not workspace.isotropic:
        return (f"several drift templates in 3-D need cubic voxels (the breakaway logic's cost-to-go maps),"
                f" map_3d has {list(workspace.grid.spacing_m)} m; voxelise with vertical_resolution_m = resolution"
                " or publish one template")
    if cfg.planning_resolution_m > 0:
        return "planning_resolution_m is 2-D only; 3-D plans on the voxels of map_3d (set it to 0)"
    return ""


@dataclass(frozen=True, eq=False)
class _Request:
    generation: int
    voxels: VoxelMap
    workspace: Workspace
    templates: tuple[DriftTemplate, ...]
    start: np.ndarray
    goal: np.ndarray
    start_time_s: float
    config: PlannerConfig
    reason: str
    inputs_version: tuple[int, int, int]
    created: float = field(default_factory=time.perf_counter)


class Replanner3D(ReplanInputs[_Request]):
    """The 3-D planner's inputs, requests and outputs (module docstring); arguments as ``Replanner``'s."""

    worker_name = "planner-solve-3d"
    waiting_message = "waiting for a 3-D map on 'map_3d' and a goal"
    goal_wait = "waiting for a goal on 'goal_pose' (x, y, z)"
    start_wait = "waiting for uav/odom (or set the 'start_m' parameter to [x, y, z])"
    status_values = {"dimensions": 3}

    def __init__(self, config: PlannerConfig, outputs: PlannerOutputs, *, clock: Callable[[], float],
                 logger: Log | None = None) -> None:
        super().__init__(config, outputs, clock=clock, logger=logger)
        self._voxels: VoxelMap | None = None
        self._made: tuple[_Request, Plan3DResult, GuidanceField] | None = None

    @property
    def plan(self) -> Plan3DResult | None:
        """The plan on the wire (None before the first)."""
        return None if self._made is None else self._made[1]

    @property
    def pending(self) -> str | None:
        """The reason of the request waiting for the worker (None: none)."""
        return None if self._pending is None else self._pending.reason

    # ---------------------------------------------------------------- worker (PlanWorker)
    def close(self) -> None:
        """Stop the worker (a running solve is cancelled); nothing is published after."""
        self._stop_worker()
        self._join_worker()

    def _plan_done(self) -> None:
        """A request finished: acknowledge the tick that owed it, once nothing else is pending."""
        with self._lock:
            self._busy = False
            if self._stop:  # closed: the node's publishers are going
                return
            if self.config.lockstep and self._lockstep_ack_due():
                self._publish_ack()
            else:
                self.publish_status()

    # ---------------------------------------------------------------- inputs
    def on_map(self, occ: OccupancyMap) -> None:
        """A 2-D map is not planned on in 3-D (the node does not subscribe to it): one ERROR."""
        self._error("a 2-D map on 'map' is not used with dimensions 3 (the voxels come on 'map_3d')")

    def on_map_3d(self, voxels: VoxelMap) -> None:
        """New voxels: plan on them."""
        with self._lock:
            self._voxels, self._ws = voxels, Workspace(voxels.grid, voxels.occupied)
            self._map_version += 1
        self.replan("new 3-D map")

    def _goal_before_map(self, goal: np.ndarray) -> None:
        """A goal before the voxels: kept when finite (the plan waits for the map)."""
        if not np.all(np.isfinite(goal)):
            raise ValueError(f"goal {goal.tolist()} is not finite")

    # ---------------------------------------------------------------- planning
    def replan(self, reason: str) -> None:
        """Ask the worker for a plan with the current inputs (a running one is superseded), or say what is missing."""
        cfg = self.config
        with self._lock:
            vm, ws, goal = self._voxels, self._ws, self._goal
            if vm is None or ws is None:
                self._set_status("WARN", "waiting for a 3-D map on 'map_3d'" + (" (goal kept)" if goal is not None
                                                                                  else ""))
                return
            inputs = self._goal_and_start(ws.grid, cfg)
            if inputs is None:
                return
            goal, start = inputs
            templates = self._store.templates()
            why = unsupported_3d(cfg, len(templates), ws)
            if why:
                self._error(f"cannot plan in 3-D ({reason}), keeping the last plan: {why}")
                return
            self._generation += 1
            self._pending = _Request(self._generation, vm, ws, tuple(templates), start, goal, self.now(), cfg, reason,
                                     self._inputs_version())
            self._lock.notify()

    def _solve(self, req: _Request) -> None:
        t0 = time.perf_counter()
        cfg, vm = req.config, req.voxels
        self._set_status("OK", f"solving in 3-D ({req.reason})")
        drifts = [] if cfg.solver.utility == "harmonic" else [drift_over_terrain(t, vm.grid, vm.ground_m)
                                                                for t in req.templates]
        result = plan_3d(req.workspace, drifts[0] if len(drifts) == 1 else (drifts or None), req.start, req.goal,
                         ground_m=vm.ground_m, options=cfg.solver, airspeed_mps=cfg.breakaway.airspeed_mps,
                         target_radius_m=cfg.breakaway.target_radius_m,
                         max_flight_path_angle_rad=cfg.max_flight_path_angle_rad,
                         slope_envelope=cfg.climb_slope_envelope, inflation_radius_m=cfg.inflation_radius_m,
                         breakaway_mode=cfg.breakaway.mode, start_time_s=req.start_time_s, breakaway=cfg.breakaway,
                         cancel=lambda: req.generation != self._generation)
        if req.generation != self._generation:
            raise PolicyCancelled("superseded")
        if not result.path.reached:
            raise ValueError(f"the path does not reach the goal ({result.path.status})")
        guidance = result.guidance
        if cfg.launch_radius_m > 0 and len(result.path.points) >= 2:
            guidance = launch_guidance_3d(guidance, req.workspace, result.path.points, radius_m=cfg.launch_radius_m,
                                          lookahead_m=cfg.launch_lookahead_m)
        multi = result.multi
        with self._lock:
            self._made = (req, result, guidance)
            self._track = PlanTracker()
            if multi is not None:  # flown as the 2-D plans are: segment 0 with the launch pursuit, then each policy's
                outgoing = dict(enumerate(result.policy_guidance))
                self._track.adopt(list(multi.policies), multi.plan, Forecast(result.templates), guidance, outgoing,
                                  self.now())
        plan_json = result.to_json()
        times = result.pass_times_s(req.start_time_s)
        solutions = [result.solution] if multi is None else [p.solution for p in multi.policies]
        self._numbers = {
            "dimensions": 3, "solve_seconds": max(s.seconds for s in solutions),
            "iterations": max(s.iterations for s in solutions), "residual": max(s.residual for s in solutions),
            "converged": all(s.converged for s in solutions), "policies": len(solutions),
            "breakaway_mode": cfg.breakaway.mode, "breakaway_points": len(result.breakaway_points),
            "cost_U": plan_json["cost_U"], "length_m": plan_json["length_m"],
            "flight_time_s": plan_json["flight_time_s"],
            "arrival_time_s": plan_json.get("arrival_time_s", plan_json["flight_time_s"]),
            "wait_s": plan_json.get("wait_s", 0.0),
            "start_time_s": req.start_time_s, "min_clearance_m": plan_json["min_clearance_m"],
            "min_height_above_ground_m": plan_json["min_height_above_ground_m"],
            "max_altitude_m": plan_json["max_altitude_m"], "path_points": len(times), "last_error": "",
            "steepest_flight_path_angle_deg": plan_json["steepest_flight_path_angle_deg"],
            "inflation_radius_m": plan_json["inflation_radius_m"],
            "active_template": 0, "active_segment": 0, "templates": len(req.templates),
            "decode_seconds": self._numbers.get("decode_seconds", 0.0), "queue_seconds": t0 - req.created,
            "plan_seconds": time.perf_counter() - t0, "inputs_version": req.inputs_version,
        }
        self._publish_plan()
        converged = all(s.converged for s in solutions)
        self._set_status("OK" if converged else "WARN",
                         f"plan ready ({req.reason})" + ("" if converged else ", solver not converged"))

    def _publish_switch(self) -> None:
        """A breakaway switch: the next policy's guidance and the markers."""
        self._publish_guidance()
        self._publish_markers()

    # ---------------------------------------------------------------- outputs
    def _publish_plan(self) -> None:
        with self._lock:
            made, plan = self._made, self._track.plan
        if made is None:
            return
        req, result, guidance = made
        if plan is None:  # one template
            self._guidance_id = self._out.guidance(guidance, req.start_time_s)  # first: the controller waits for it
            points = result.path.points
            self._out.path(points, result.pass_times_s(req.start_time_s))
            self._out.breakaway_points(np.zeros((0, 3)), self.now())
            self._out.markers(guidance, points, points[0], req.goal, np.zeros((0, 3)), self.now())
            return
        self._publish_guidance()  # first: the controller waits for it
        self._out.path(plan.points, plan.pass_times_s)
        self._out.breakaway_points(plan.breakaway_points, self.now())
        self._publish_markers()

    def _publish_guidance(self) -> None:
        """The active segment's guidance (segment 0's with the launch pursuit), stamped when it becomes active."""
        with self._lock:
            guidance, stamp, segment, template = self._track.active_guidance(self.now())
        self._guidance_id = self._out.guidance(guidance, stamp)
        self._numbers["active_template"] = template
        self._numbers["active_segment"] = segment

    def _publish_markers(self) -> None:
        with self._lock:
            made, plan = self._made, self._track.plan
            field = None if plan is None else self._track.display_field()
        if made is None or plan is None or field is None:
            return
        self._out.markers(field, plan.points, plan.points[0], made[0].goal, plan.breakaway_points, self.now())
