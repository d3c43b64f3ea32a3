"""planner_node's 3-D core (``dimensions:=3``, issue 22), ROS-free: voxels, one drift template, goal and start in 3-D.

:class:`Replanner3D` has the interface of :class:`hpf_planner.replanner.Replanner` that the node drives
(inputs, timer, status, worker thread, :class:`~hpf_planner.replanner.PlannerOutputs`), over a 3-D plan
instead of the breakaway plan: the voxels of ``map_3d`` (:class:`hpf_common.workspace.VoxelMap`), one drift
template (a 3-D one resampled, a 2-D one grown with height over the terrain by the power law of
:func:`hpf_planner.plan_3d.drift_over_terrain`, as ``hpf-plan --dimensions 3`` does; none: still air), a goal
and a start ``(x, y, z)`` (the vehicle's odometry once it reports, ``start_m`` before), and
:func:`hpf_planner.plan_3d.plan_3d`. A newer request supersedes a running solve (its cancel callback); a plan
that cannot be made gives one ERROR status and the last good plan stays on the wire.

Not in 3-D yet, refused with one ERROR status (:func:`unsupported_3d`): several templates (breakaway switching),
the clearance margin (``inflation_radius_m``), ``planning_resolution_m``, the time-optimal utility and the
lockstep. The launch pursuit is not applied in 3-D (the guidance is the field's own).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from hpf_common.template import DriftTemplate
from hpf_common.workspace import OccupancyMap, VoxelMap, Workspace

from .plan_3d import Plan3DResult, drift_over_terrain, plan_3d
from .plan_request import Log
from .plan_worker import PlanWorker
from .planner_params import PlannerConfig
from .policies import PolicyCancelled, TemplateStore, check_coverage
from .replanner import PlannerOutputs

__all__ = ["Replanner3D", "unsupported_3d"]

_LOG = logging.getLogger(__name__)


def unsupported_3d(cfg: PlannerConfig, templates: int) -> str:
    """Why a 3-D plan cannot be made with these parameters and this many templates ('' when it can)."""
    if templates > 1:
        return (f"3-D plans with one drift template, {templates} received (no breakaway switching in 3-D yet);"
                " publish one template")
    if cfg.inflation_radius_m > 0:
        return ("inflation_radius_m (the clearance margin) is 2-D only; set it to 0 and give the terrain a"
                " clearance_m instead")
    if cfg.planning_resolution_m > 0:
        return "planning_resolution_m is 2-D only; 3-D plans on the voxels of map_3d (set it to 0)"
    if cfg.solver.utility == "time-optimal":
        return "utility 'time-optimal' is 2-D only; use paper, ground-speed or harmonic in 3-D"
    if cfg.lockstep:
        return "the deterministic lockstep is 2-D only; run dimensions 3 with lockstep false"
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


class Replanner3D(PlanWorker[_Request]):
    """The 3-D planner's inputs, requests and outputs (module docstring); arguments as ``Replanner``'s."""

    worker_name = "planner-solve-3d"

    def __init__(self, config: PlannerConfig, outputs: PlannerOutputs, *, clock: Callable[[], float],
                 logger: Log | None = None) -> None:
        self.config = config
        self._out, self._clock, self._log = outputs, clock, logger or _LOG
        self._lock = threading.Condition()
        self._voxels: VoxelMap | None = None
        self._ws: Workspace | None = None
        self._map_version = 0
        self._store = TemplateStore()
        self._goal: np.ndarray | None = None
        self._goal_version = 0
        self._odom: np.ndarray | None = None
        self._made: tuple[_Request, Plan3DResult] | None = None
        self._status: tuple[str, str] = ("WARN", "waiting for a 3-D map on 'map_3d' and a goal")
        self._numbers: dict[str, object] = {}
        self._init_worker()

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
        with self._lock:
            self._busy = False
            stopped = self._stop
        if not stopped:  # closed: the node's publishers are going
            self.publish_status()

    # ---------------------------------------------------------------- inputs
    def now(self) -> float:
        """The node's time."""
        return self._clock()

    def reject(self, what: str, exc: Exception) -> None:
        """An input that could not be used: one error line and an ERROR status; the last good plan stays."""
        self._error(f"rejected {what}: {exc}")

    def on_map(self, occ: OccupancyMap) -> None:
        """A 2-D map is not planned on in 3-D (the node does not subscribe to it): one ERROR."""
        self._error("a 2-D map on 'map' is not used with dimensions 3 (the voxels come on 'map_3d')")

    def on_map_3d(self, voxels: VoxelMap) -> None:
        """New voxels: plan on them."""
        with self._lock:
            self._voxels, self._ws = voxels, Workspace(voxels.grid, voxels.occupied)
            self._map_version += 1
        self.replan("new 3-D map")

    def on_template(self, template: DriftTemplate, *, decode_start: float) -> None:
        """A new or replaced drift template (decoded from ``time.perf_counter()`` ``decode_start`` on): re-plan."""
        try:
            if self._ws is not None:
                check_coverage(template, self._ws.grid)
        except ValueError as exc:
            self.reject("drift template", exc)
            return
        with self._lock:
            self._store.put(template)
        self._numbers["decode_seconds"] = time.perf_counter() - decode_start
        self.replan("new drift template")

    def on_goal(self, goal: np.ndarray, frame_id: str) -> None:
        """A goal (x, y, z): plan to it unless it is within ``goal_tolerance_m`` of the current one."""
        try:
            if frame_id != self.config.frame_id:
                raise ValueError(f"goal frame '{frame_id}' is not '{self.config.frame_id}'")
            if self._ws is not None:
                self._ws.require_free("goal", goal)
            elif not np.all(np.isfinite(goal)):
                raise ValueError(f"goal {goal.tolist()} is not finite")
        except ValueError as exc:
            self.reject("goal", exc)
            return
        if self._goal is not None and float(np.linalg.norm(goal - self._goal)) <= self.config.goal_tolerance_m:
            self._log.debug("goal re-sent: the same goal, no new solve")
            return
        self._goal = np.asarray(goal, dtype=np.float64)
        self._goal_version += 1
        self.replan("new goal")

    def on_odometry(self, position: np.ndarray, stamp_s: float, frame_id: str) -> None:
        """The vehicle at ``position`` (x, y, z); ``ValueError`` for one in another frame or not finite."""
        if frame_id not in (self.config.frame_id, "") or not np.all(np.isfinite(position)):
            raise ValueError(f"ignoring odometry in frame '{frame_id}' at {position.tolist()}")
        first = self._odom is None
        self._odom = np.asarray(position, dtype=np.float64)
        if first and self._made is None:
            self.replan("vehicle position known")

    def on_timer(self) -> None:
        """The node-clock tick: nothing to track (one template, no breakaway points)."""

    def _inputs_version(self) -> tuple[int, int, int]:
        return (self._map_version, self._store.version, self._goal_version)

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
            if self._odom is not None:  # the vehicle once it reports (off the map: from the nearest cell)
                half = 0.5 * np.asarray(ws.grid.spacing_m)
                start = np.clip(self._odom, np.asarray(ws.grid.origin) + half, np.asarray(ws.grid.upper) - half)
            elif cfg.start_m:
                start = np.asarray(cfg.start_m, dtype=np.float64)
            else:
                self._set_status("WARN", "waiting for uav/odom (or set the 'start_m' parameter to [x, y, z])")
                return
            templates = self._store.templates()
            why = unsupported_3d(cfg, len(templates))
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
                         cancel=lambda: req.generation != self._generation)
        if req.generation != self._generation:
            raise PolicyCancelled("superseded")
        if not result.path.reached:
            raise ValueError(f"the path does not reach the goal ({result.path.status})")
        with self._lock:
            self._made = (req, result)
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
            "active_template": 0, "active_segment": 0, "templates": int(req.template is not None),
            "decode_seconds": self._numbers.get("decode_seconds", 0.0), "queue_seconds": t0 - req.created,
            "plan_seconds": time.perf_counter() - t0, "inputs_version": req.inputs_version,
        }
        self._publish_plan()
        converged = result.solution.converged
        self._set_status("OK" if converged else "WARN",
                         f"plan ready ({req.reason})" + ("" if converged else ", solver not converged"))

    # ---------------------------------------------------------------- outputs
    def republish(self) -> None:
        """Put the current plan on the wire again (on activation: a plan made while inactive)."""
        self._publish_plan()

    def _publish_plan(self) -> None:
        with self._lock:
            made = self._made
        if made is None:
            return
        req, result = made
        self._out.guidance(result.guidance, req.start_time_s)  # first: the controller waits for it
        points = result.path.points
        self._out.path(points, result.pass_times_s(req.start_time_s))
        self._out.breakaway_points(np.zeros((0, 3)), self.now())
        self._out.markers(result.guidance, points, points[0], req.goal, np.zeros((0, 3)), self.now())

    def _error(self, text: str) -> None:
        self._log.error(text)
        self._set_status("ERROR", text)

    def _set_status(self, level: str, message: str) -> None:
        self._status = (level, message)
        if level == "ERROR":
            self._numbers["last_error"] = message
        self.publish_status()

    def publish_status(self) -> None:
        """Publish the status now (the node's 1 Hz timer; every event publishes it too)."""
        level, message = self._status
        values = dict(self._numbers)
        values.setdefault("last_error", "")
        values["dimensions"] = 3
        values["plan_up_to_date"] = bool(self._made is not None and not self._busy and self._pending is None
                                         and self._numbers.get("inputs_version") == self._inputs_version())
        values["templates_received"] = len(self._store)
        self._out.status(level, message, values, self.now())
