"""planner_node's 3-D core (``dimensions:=3``, issue 22), ROS-free: voxels, one drift template, goal and start in 3-D.

:class:`Replanner3D` has the interface of :class:`hpf_planner.replanner.Replanner` that the node drives
(inputs, timer, status, worker thread, :class:`~hpf_planner.replan_inputs.PlannerOutputs`; the handlers both share
are :class:`~hpf_planner.replan_inputs.ReplanInputs`'), over a 3-D plan
instead of the breakaway plan: the voxels of ``map_3d`` (:class:`hpf_common.workspace.VoxelMap`), one drift
template (a 3-D one resampled, a 2-D one grown with height over the terrain by the power law of
:func:`hpf_planner.plan_3d.drift_over_terrain`, as ``hpf-plan --dimensions 3`` does; none: still air), a goal
and a start ``(x, y, z)`` (the vehicle's odometry once it reports, ``start_m`` before), and
:func:`hpf_planner.plan_3d.plan_3d`. A newer request supersedes a running solve (its cancel callback); a plan
that cannot be made gives one ERROR status and the last good plan stays on the wire.

The climb limit of a fixed-wing (``max_flight_path_angle_rad``, ``climb_slope_envelope``) and the clearance margin
(``inflation_radius_m``, on cubic voxels) are :func:`~hpf_planner.plan_3d.plan_3d`'s.
Not in 3-D yet, refused with one ERROR status (:func:`unsupported_3d`): several templates (breakaway switching),
the clearance margin on layers of another thickness and ``planning_resolution_m``. The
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
from hpf_common.workspace import OccupancyMap, VoxelMap, Workspace

from .plan_3d import Plan3DResult, drift_over_terrain, launch_guidance_3d, plan_3d
from .plan_request import Log
from .planner_params import PlannerConfig
from .policies import PolicyCancelled
from .replan_inputs import PlannerOutputs, ReplanInputs

__all__ = ["Replanner3D", "unsupported_3d"]


def unsupported_3d(cfg: PlannerConfig, templates: int, workspace: Workspace | None = None) -> str:
    """Why a 3-D plan cannot be made with these parameters, this many templates and these voxels ('' when it can)."""
    if templates > 1:
        return (f"3-D plans with one drift template, {templates} received (no breakaway switching in 3-D yet);"
                " publish one template")
    if cfg.inflation_radius_m > 0 and workspace is not None and not workspace.isotropic:
        return (f"inflation_radius_m (the clearance margin) in 3-D needs cubic voxels, map_3d has"
                f" {list(workspace.grid.spacing_m)} m; set it to 0 or give the terrain a clearance_m instead")
    if cfg.planning_resolution_m > 0:
        return "planning_resolution_m is 2-D only; 3-D plans on the voxels of map_3d (set it to 0)"
    return ""


@dataclass(frozen=True, eq=False)
class _Request:
    generation: int
    voxels: VoxelMap
    workspace: Workspace
    template: DriftTemplate | None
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
    def lockstep(self) -> bool:
        """Whether the odometry stamps are the clock (``lockstep``: :mod:`hpf_planner.lockstep`)."""
        return self.config.lockstep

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
            if self.config.lockstep and self._ticks.plan_out(pending=self._pending is not None) is not None:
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
            if goal is None:
                self._set_status("WARN", "waiting for a goal on 'goal_pose' (x, y, z)")
                return
            start = self._start(ws.grid, cfg)
            if start is None:
                self._set_status("WARN", "waiting for uav/odom (or set the 'start_m' parameter to [x, y, z])")
                return
            templates = self._store.templates()
            why = unsupported_3d(cfg, len(templates), ws)
            if why:
                self._error(f"cannot plan in 3-D ({reason}), keeping the last plan: {why}")
                return
            self._generation += 1
            self._pending = _Request(self._generation, vm, ws, templates[0] if templates else None, start, goal,
                                     self.now(), cfg, reason, self._inputs_version())
            self._lock.notify()

    def _solve(self, req: _Request) -> None:
        t0 = time.perf_counter()
        cfg, vm = req.config, req.voxels
        self._set_status("OK", f"solving in 3-D ({req.reason})")
        drift = None
        if req.template is not None and cfg.solver.utility != "harmonic":
            drift = drift_over_terrain(req.template, vm.grid, vm.ground_m)
        result = plan_3d(req.workspace, drift, req.start, req.goal, ground_m=vm.ground_m, options=cfg.solver,
                         airspeed_mps=cfg.breakaway.airspeed_mps, target_radius_m=cfg.breakaway.target_radius_m,
                         max_flight_path_angle_rad=cfg.max_flight_path_angle_rad,
                         slope_envelope=cfg.climb_slope_envelope, inflation_radius_m=cfg.inflation_radius_m,
                         cancel=lambda: req.generation != self._generation)
        if req.generation != self._generation:
            raise PolicyCancelled("superseded")
        if not result.path.reached:
            raise ValueError(f"the path does not reach the goal ({result.path.status})")
        guidance = result.guidance
        if cfg.launch_radius_m > 0 and len(result.path.points) >= 2:
            guidance = launch_guidance_3d(guidance, req.workspace, result.path.points, radius_m=cfg.launch_radius_m,
                                          lookahead_m=cfg.launch_lookahead_m)
        with self._lock:
            self._made = (req, result, guidance)
        plan_json = result.to_json()
        times = result.pass_times_s(req.start_time_s)
        self._numbers = {
            "dimensions": 3, "solve_seconds": result.solution.seconds, "iterations": result.solution.iterations,
            "residual": result.solution.residual, "converged": result.solution.converged, "policies": 1,
            "cost_U": plan_json["cost_U"], "length_m": plan_json["length_m"],
            "flight_time_s": plan_json["flight_time_s"], "arrival_time_s": plan_json["flight_time_s"],
            "start_time_s": req.start_time_s, "min_clearance_m": plan_json["min_clearance_m"],
            "min_height_above_ground_m": plan_json["min_height_above_ground_m"],
            "max_altitude_m": plan_json["max_altitude_m"], "path_points": len(times), "last_error": "",
            "steepest_flight_path_angle_deg": plan_json["steepest_flight_path_angle_deg"],
            "inflation_radius_m": plan_json["inflation_radius_m"],
            "active_template": 0, "active_segment": 0, "templates": int(req.template is not None),
            "decode_seconds": self._numbers.get("decode_seconds", 0.0), "queue_seconds": t0 - req.created,
            "plan_seconds": time.perf_counter() - t0, "inputs_version": req.inputs_version,
        }
        self._publish_plan()
        converged = result.solution.converged
        self._set_status("OK" if converged else "WARN",
                         f"plan ready ({req.reason})" + ("" if converged else ", solver not converged"))

    # ---------------------------------------------------------------- outputs
    def _publish_plan(self) -> None:
        with self._lock:
            made = self._made
        if made is None:
            return
        req, result, guidance = made
        self._guidance_id = self._out.guidance(guidance, req.start_time_s)  # first: the controller waits for it
        points = result.path.points
        self._out.path(points, result.pass_times_s(req.start_time_s))
        self._out.breakaway_points(np.zeros((0, 3)), self.now())
        self._out.markers(guidance, points, points[0], req.goal, np.zeros((0, 3)), self.now())
