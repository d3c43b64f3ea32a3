"""planner_node: one policy per drift template, breakaway switching, guidance on ROS 2 (paper section IV).

Subscribes ``map``, ``drift/templates``, ``goal_pose``, ``uav/odom``; publishes
``hpf/guidance`` (the ACTIVE policy), ``hpf/path``, ``hpf/breakaway_points``,
``hpf/status`` and ``hpf/markers`` with the QoS of DESIGN.md section 5. Solving runs
in a worker thread over a persistent process pool (:class:`PolicySolver`); a newer
request supersedes a running one, and the last good outputs stay published.
See docs/planner_node.md.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from drift_forecast.codec import (
    HEARTBEAT_QOS,
    heartbeat_to_msg,
    occupancy_from_msg,
    stamp_to_seconds,
    template_from_msg,
)
from drift_forecast.liveness import HEARTBEAT_PERIOD_S, Beat, new_instance_id
from drift_forecast.maps import OccupancyMap
from drift_forecast.ros_node import ManagedNode, run_node
from drift_forecast.template import DriftTemplate
from drift_forecast.timeline import Forecast
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from . import codec
from .breakaway import BreakawayOptions, BreakawayPlan, StartChoice
from .guidance import GuidanceField
from .margin import MarginPlan, extend_into_margin
from .pipeline import plan_mission
from .policies import Policy, PolicyCancelled, PolicySolver, TemplateStore, check_coverage
from .pursuit import LAUNCH_LOOKAHEAD_M, LAUNCH_RADIUS_M, launch_guidance
from .solver import SolverOptions
from .workspace import Workspace

LATCHED_1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TEMPLATES_QOS = QoSProfile(
    depth=32, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
RELIABLE_1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


def _dbl(lo: float, hi: float) -> FloatingPointRange:
    return FloatingPointRange(from_value=lo, to_value=hi)


_SOLVER = SolverOptions()  # the solver's own defaults
_PARAMS: dict[str, tuple[object, str, object]] = {  # name: (default, description, range)
    "utility": (_SOLVER.utility, "Fu: paper (eq. 8) | ground-speed | harmonic | time-optimal (Zermelo)", None),
    "drift_weight": (_SOLVER.drift_weight,
                     "w in Fu = (1 - w cos)/2: 0 plain harmonic, 1 the paper (above 0.862: its monotone envelope)",
                     _dbl(0.0, 1.0)),
    "max_iterations": (_SOLVER.max_iterations, "outer conductance iterations per solve",
                       IntegerRange(from_value=1, to_value=100000)),
    "tolerance": (_SOLVER.tolerance, "relative nonlinear residual to stop at", _dbl(1e-14, 1.0)),
    "breakaway_mode": ("time-aware", "time-aware | paper (sec. IV exactly, time-agnostic) | optimal (earliest "
                       "arrival through the forecast's time)", None),
    "replan_timing_error": (5.0, "optimal mode: re-plan from the vehicle when it is this far off its planned pass "
                            "times, s (0 = never)", _dbl(0.0, 1e6)),
    "cruise_airspeed": (15.0, "airspeed for pass times and the ground-speed utility, m/s", _dbl(0.1, 500.0)),
    "target_radius": (0.0, "distance at which the target counts as reached, m (0 = one cell)", _dbl(0.0, 1e6)),
    "planning_resolution": (0.0, "planner cell size, m (0 = the map's)", _dbl(0.0, 1e6)),
    "unknown_is_obstacle": (True, "treat map cells of -1 as obstacles", None),
    "dimensions": (2, "2 (3-D needs a 3-D map: not on the wire yet, rejected)", IntegerRange(from_value=2, to_value=3)),
    "start": (Parameter.Type.DOUBLE_ARRAY, "[x, y] start until uav/odom reports the vehicle ([] = wait for it)", None),
    "hysteresis_m": (0.5, "absolute breakaway margin, cost units (m)", _dbl(0.0, 1e6)),
    "hysteresis_fraction": (0.02, "relative breakaway margin (fraction of U)", _dbl(0.0, 0.99)),
    "workers": (0, "solver processes (0 = one per template up to the cores)", IntegerRange(from_value=0, to_value=64)),
    "max_arrows": (40, "guidance arrows per axis in hpf/markers", IntegerRange(from_value=1, to_value=500)),
    "launch_radius": (LAUNCH_RADIUS_M, "around the plan's start the guidance pursues the planned path instead of the "
                      "potential source's fan of field lines, m (0 = off; harmonic-family utilities)", _dbl(0.0, 1e5)),
    "launch_lookahead": (LAUNCH_LOOKAHEAD_M, "pure-pursuit look-ahead along the path in the launch region, m",
                         _dbl(0.1, 1e5)),
    "inflation_radius": (0.0, "clearance margin: obstacles and the map edge grown by this much for the solve, m "
                         "(0 = off, the paper's field; the margin's cells are guided back out)", _dbl(0.0, 1e5)),
    "goal_tolerance_m": (1.0, "a goal_pose within this distance of the current goal is the same goal: no new solve "
                         "(a goal re-sent at 2 Hz must not restart a solve that takes longer), m", _dbl(0.0, 1e6)),
    "heartbeat_period_s": (HEARTBEAT_PERIOD_S, "hpf/heartbeat period, s of steady wall time (the controller's "
                           "planner_timeout_s is measured against it)", _dbl(0.01, 10.0)),
    "lockstep": (False, "deterministic lockstep: tick on uav/odom (every tick_period of its stamps) and acknowledge "
                 "each tick in hpf/status after its decisions and any plan they owe (no warm starts)", None),
    "frame_id": ("map", "world frame of every input and output", None),
}

#: The node's tick (breakaway switches, window and timing re-plans), s of node time (lockstep: of odometry stamps).
TICK_PERIOD_S = 0.1


@dataclass(frozen=True)
class PlannerConfig:
    """The node's parameters, validated by the core's own option classes."""

    solver: SolverOptions
    breakaway: BreakawayOptions
    planning_resolution: float
    unknown_is_obstacle: bool
    dimensions: int
    start: tuple[float, ...]
    workers: int
    max_arrows: int
    frame_id: str
    launch_radius_m: float = LAUNCH_RADIUS_M
    launch_lookahead_m: float = LAUNCH_LOOKAHEAD_M
    inflation_radius_m: float = 0.0
    replan_timing_error_s: float = 5.0
    goal_tolerance_m: float = 1.0
    lockstep: bool = False

    @classmethod
    def from_values(cls, v: dict[str, object]) -> "PlannerConfig":
        """Build and validate (``ValueError`` naming the parameter)."""
        start = tuple(float(x) for x in v["start"]) if v["start"] is not None else ()  # type: ignore[attr-defined]
        start = () if len(start) == 0 else start
        if start and (len(start) != 2 or not all(math.isfinite(x) for x in start)):
            raise ValueError(f"start must be [] or [x, y], got {list(start)}")
        radius = float(v["target_radius"])  # type: ignore[arg-type]
        return cls(
            solver=SolverOptions(
                utility=str(v["utility"]), drift_weight=float(v["drift_weight"]),  # type: ignore[arg-type]
                max_iterations=int(v["max_iterations"]), tolerance=float(v["tolerance"]),  # type: ignore[arg-type]
                airspeed_mps=float(v["cruise_airspeed"]),  # type: ignore[arg-type]
            ),
            breakaway=BreakawayOptions(
                mode=str(v["breakaway_mode"]), airspeed_mps=float(v["cruise_airspeed"]),  # type: ignore[arg-type]
                hysteresis_m=float(v["hysteresis_m"]),  # type: ignore[arg-type]
                hysteresis_fraction=float(v["hysteresis_fraction"]),  # type: ignore[arg-type]
                target_radius_m=radius if radius > 0 else None,
            ),
            planning_resolution=float(v["planning_resolution"]),  # type: ignore[arg-type]
            unknown_is_obstacle=bool(v["unknown_is_obstacle"]),
            dimensions=int(v["dimensions"]),  # type: ignore[call-overload]
            start=start,
            workers=int(v["workers"]),  # type: ignore[call-overload]
            max_arrows=int(v["max_arrows"]),  # type: ignore[call-overload]
            frame_id=str(v["frame_id"]),
            launch_radius_m=float(v["launch_radius"]),  # type: ignore[arg-type]
            launch_lookahead_m=float(v["launch_lookahead"]),  # type: ignore[arg-type]
            inflation_radius_m=float(v["inflation_radius"]),  # type: ignore[arg-type]
            replan_timing_error_s=float(v.get("replan_timing_error", 5.0)),  # type: ignore[arg-type]
            goal_tolerance_m=float(v.get("goal_tolerance_m", 1.0)),  # type: ignore[arg-type]
            lockstep=bool(v.get("lockstep", False)),
        )


@dataclass(frozen=True, eq=False)
class _Request:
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


class PlannerNode(ManagedNode):
    """Plans on every new goal, map or template; tracks breakaway points and template windows (a managed node).

    ``configure`` validates the parameters, starts the solver pool and the worker thread and subscribes;
    ``activate`` starts the heartbeat, the ticks and the publishing; ``cleanup`` stops the worker and the pool.
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__("planner_node", **kwargs)
        for name, (default, text, rng) in _PARAMS.items():
            desc = ParameterDescriptor(description=text)
            if isinstance(rng, FloatingPointRange):
                desc.floating_point_range = [rng]
            elif isinstance(rng, IntegerRange):
                desc.integer_range = [rng]
            self.declare_parameter(name, default, desc)
        self.config: PlannerConfig | None = None  # type: ignore[assignment]  # set by configure
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._after_set)
        self.start_managed()

    def configure_node(self) -> None:
        """Validate the parameters; make the topics, the solver pool and the worker thread."""
        self.config = PlannerConfig.from_values(self._values())
        fid = self.config.frame_id
        self._pub_guidance = self.create_publisher(PointCloud2, "hpf/guidance", LATCHED_1)
        self._pub_path = self.create_publisher(Path, "hpf/path", LATCHED_1)
        self._pub_breaks = self.create_publisher(PoseArray, "hpf/breakaway_points", LATCHED_1)
        self._pub_status = self.create_publisher(DiagnosticArray, "hpf/status", RELIABLE_10)
        self._pub_markers = self.create_publisher(MarkerArray, "hpf/markers", RELIABLE_1)
        # liveness that does not wait for DDS to drop a dead participant (~20 s): a beat every heartbeat_period_s of
        # steady time, naming this process's instance and the guidance on the wire (docs/reliability.md)
        self._pub_heartbeat = self.create_publisher(DiagnosticStatus, "hpf/heartbeat", HEARTBEAT_QOS)
        self.instance = new_instance_id()
        self._beats = 0
        self._lock = threading.Condition()
        self._ws: Workspace | None = None
        self._occ: OccupancyMap | None = None
        self._ws_key: tuple = ()
        self._map_version = 0
        self._store = TemplateStore()
        self._goal: np.ndarray | None = None
        self._odom: np.ndarray | None = None
        self._launch: GuidanceField | None = None  # segment 0's guidance with the launch pursuit
        self._outgoing: dict[int, GuidanceField] = {}  # per template: the published field (margin included)
        self._generation = 0
        self._pending: _Request | None = None
        self._cache: tuple[tuple, list[Policy]] | None = None
        self._plan: tuple[list[Policy], BreakawayPlan] | None = None
        self._segment = 0
        self._progress = 0
        self._window = -1
        self._forecast = Forecast()
        self._timing_replan = -math.inf
        self._status: tuple[str, str] = ("WARN", "waiting for map, drift templates and a goal")
        self._numbers: dict[str, object] = {}
        self._pool = PolicySolver(self.config.workers or None, warm_start=not self.config.lockstep)
        # deterministic lockstep: the odometry stamp (the node's time), the last acknowledged tick and the next one,
        # a tick whose acknowledgement waits for a plan, the worker's state and the digest of the guidance on the wire
        self._odom_stamp: float | None = None
        self._acked = -math.inf
        self._last_tick_stamp = -math.inf
        self._next_tick = -math.inf
        self._owed: float | None = None
        self._busy = False
        self._guidance_id = ""
        self._goal_version = 0
        self._stop = False
        group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(OccupancyGrid, "map", self._on_map, LATCHED_1, callback_group=group)
        self.create_subscription(PointCloud2, "drift/templates", self._on_template, TEMPLATES_QOS, callback_group=group)
        self.create_subscription(PoseStamped, "goal_pose", self._on_goal, RELIABLE_10, callback_group=group)
        self.create_subscription(Odometry, "uav/odom", self._on_odom, RELIABLE_10, callback_group=group)
        self.create_timer(TICK_PERIOD_S, self._on_tick, callback_group=group)
        self.create_timer(1.0, self._publish_status, callback_group=MutuallyExclusiveCallbackGroup())
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(float(self.get_parameter("heartbeat_period_s").value), self._heartbeat,
                          callback_group=MutuallyExclusiveCallbackGroup(), clock=steady)
        self._worker = threading.Thread(target=self._work, name="planner-solve", daemon=True)
        self._worker.start()
        self.get_logger().info(f"planner_node configured (frame '{fid}', mode {self.config.breakaway.mode}, instance "
                               f"{self.instance})")

    def activate_node(self) -> None:
        """Beat at once, and put the current plan (if one was made while inactive) on the wire."""
        self._heartbeat()
        if self._plan is not None:
            self._publish_plan()

    def release_node(self) -> None:
        """Stop the worker thread and the solver processes (cleanup, shutdown, destroy)."""
        if not hasattr(self, "_worker"):  # a configure that failed before it started them
            if hasattr(self, "_pool"):
                self._pool.close()
            return
        with self._lock:
            self._stop = True
            self._generation += 1
            self._lock.notify()
        self._pool.close()  # a running solve is cancelled with it
        self._worker.join(timeout=5.0)  # nothing publishes after the node is gone

    def _after_set(self, params: list[Parameter]) -> None:
        if self.lifecycle_state in ("inactive", "active"):
            self._replan("parameters changed")

    # ---------------------------------------------------------------- inputs
    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        values = self._values()
        values.update({p.name: p.value for p in params if p.name in _PARAMS})
        try:
            cfg = PlannerConfig.from_values(values)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self.config is None:  # unconfigured: configure reads them
            return SetParametersResult(successful=True)
        if cfg.frame_id != self.config.frame_id:
            return SetParametersResult(successful=False, reason="frame_id is read-only")
        self.config = cfg
        return SetParametersResult(successful=True)

    def _values(self) -> dict[str, object]:
        out: dict[str, object] = {}
        for name in _PARAMS:
            try:
                out[name] = self.get_parameter(name).value
            except ParameterUninitializedException:
                out[name] = None
        return out

    def _error(self, text: str) -> None:
        self.get_logger().error(text)
        self._set_status("ERROR", text)

    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            occ = occupancy_from_msg(msg, frame_id=self.config.frame_id)
            ws = self._workspace(occ, self.config)
        except ValueError as exc:
            self._error(f"rejected map: {exc}")
            return
        with self._lock:
            self._occ, self._map_version = occ, self._map_version + 1
            self._ws = ws
            self._ws_key = (self._map_version, self.config.unknown_is_obstacle, self.config.planning_resolution)
        self._replan("new map")

    @staticmethod
    def _workspace(occ: OccupancyMap, cfg: PlannerConfig) -> Workspace:
        ws = Workspace.from_occupancy(occ.grid, occ.data, unknown_is_obstacle=cfg.unknown_is_obstacle)
        return ws.resampled(cfg.planning_resolution) if cfg.planning_resolution > 0 else ws

    def _current_workspace(self, cfg: PlannerConfig) -> Workspace | None:
        """The map as the planner sees it under ``cfg`` (rebuilt when resolution or unknown handling changed)."""
        if self._occ is None:
            return None
        key = (self._map_version, cfg.unknown_is_obstacle, cfg.planning_resolution)
        if key != self._ws_key:
            self._ws, self._ws_key = self._workspace(self._occ, cfg), key
        return self._ws

    def _on_template(self, msg: PointCloud2) -> None:
        t0 = time.perf_counter()
        try:
            name = f"template@{stamp_to_seconds(msg.header.stamp):g}s"
            tpl = template_from_msg(msg, frame_id=self.config.frame_id, name=name)
            if self._ws is not None:
                check_coverage(tpl, self._ws.grid)
        except ValueError as exc:
            self._error(f"rejected drift template: {exc}")
            return
        with self._lock:
            self._store.put(tpl)
        self._numbers["decode_seconds"] = time.perf_counter() - t0
        self._replan("new drift template")

    def _on_goal(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        goal = np.array([p.x, p.y])
        try:
            if msg.header.frame_id != self.config.frame_id:
                raise ValueError(f"goal frame '{msg.header.frame_id}' is not '{self.config.frame_id}'")
            if self._ws is None:
                self._goal = goal if np.all(np.isfinite(goal)) else self._goal
                raise ValueError("no map yet: waiting for 'map' before planning to the goal")
            self._ws.require_free("goal", goal)
        except ValueError as exc:
            self._error(f"rejected goal: {exc}")
            return
        if self._goal is not None and float(np.hypot(*(goal - self._goal))) <= self.config.goal_tolerance_m:
            self.get_logger().debug("goal re-sent: the same goal, no new solve")
            return
        self._goal = goal
        self._goal_version += 1
        self._replan("new goal")

    def _on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        pos = np.array([p.x, p.y])
        if msg.header.frame_id not in (self.config.frame_id, "") or not np.all(np.isfinite(pos)):
            self.get_logger().error(f"ignoring odometry in frame '{msg.header.frame_id}' at {pos.tolist()}", once=True)
            return
        first = self._odom is None
        self._odom = pos
        if self.config.lockstep:
            self._odom_stamp = stamp_to_seconds(msg.header.stamp)
        if first and self._plan is None:
            self._replan("vehicle position known")
        if self.config.lockstep:
            self._lockstep_tick(float(self._odom_stamp))  # type: ignore[arg-type]

    # ---------------------------------------------------------------- deterministic lockstep
    def _lockstep_tick(self, t: float) -> None:
        """A tick on the odometry stamped t (every TICK_PERIOD_S of stamps), acknowledged after its decisions.

        The acknowledgement (``hpf/status`` lockstep values) waits for any plan the tick owes: the simulator's
        clock, which moves only on the controller's commands, stays frozen until the plan is on the wire.
        """
        with self._lock:
            resent, self._last_tick_stamp = abs(t - self._last_tick_stamp) <= 1e-9, t
            if t < self._next_tick - 1e-9:
                if resent and t >= self._acked - 1e-9 and self._owed is None:
                    # a re-sent odometry: someone waits (a controller that started after the acknowledgement went
                    # out): the same acknowledgement again
                    self._ack(self._acked)
                return
            if self._owed is not None:
                return  # still computing the plan an earlier tick owes
            self._tick(t)
            if self._pending is not None or self._busy:
                self._owed = t
            else:
                self._ack(t)

    def _ack(self, t: float) -> None:
        self._acked, self._next_tick = t, t + TICK_PERIOD_S
        self._numbers.update(codec.lockstep_values(self._acked, self._next_tick, self._guidance_id,
                                                    len(self._forecast)))
        self._publish_status()

    def _plan_done(self) -> None:
        """The worker finished a request: acknowledge the tick that owed it, once nothing else is pending."""
        with self._lock:
            self._busy = False
            if self.config.lockstep and self._owed is not None and self._pending is None:
                t, self._owed = self._owed, None
                self._ack(t)
            else:
                self._publish_status()  # plan_up_to_date may have turned true (the status timer needs a clock)

    def _send_guidance(self, msg: PointCloud2) -> None:
        self._guidance_id = codec.guidance_digest(msg)  # before publishing: a beat never vouches for an older one
        self._pub_guidance.publish(msg)
        self._heartbeat()

    def _heartbeat(self) -> None:
        """One beat: this instance, and the digest of the guidance on the wire ('' before the first)."""
        self._beats += 1
        self._pub_heartbeat.publish(heartbeat_to_msg(Beat("planner_node", self.instance, self._guidance_id,
                                                          self._beats)))

    # ---------------------------------------------------------------- planning
    def _now(self) -> float:
        """The node's time; in the lockstep the stamp of the last odometry (the simulator's step)."""
        if self.config.lockstep and self._odom_stamp is not None:
            return self._odom_stamp
        return self.get_clock().now().nanoseconds * 1e-9

    def _replan(self, reason: str) -> None:
        cfg = self.config
        with self._lock:
            try:
                ws = self._current_workspace(cfg)
            except ValueError as exc:
                self._error(f"cannot plan on the map with these parameters: {exc}")
                return
            goal = self._goal
            templates = self._store.forecast
            if ws is None:
                self._set_status("WARN", "waiting for a map on 'map'")
                return
            if self._odom is not None:  # the vehicle once it reports: a re-plan in flight starts where it is
                half = 0.5 * np.asarray(ws.grid.spacing_m[:2])  # (off the map: from the nearest cell)
                start = np.clip(self._odom, np.asarray(ws.grid.origin[:2]) + half, np.asarray(ws.grid.upper[:2]) - half)
            else:  # the parameter before that
                start = np.asarray(cfg.start) if cfg.start else None
            if goal is None:
                self._set_status("WARN", "waiting for a goal on 'goal_pose'")
                return
            if start is None:
                self._set_status("WARN", "waiting for uav/odom (or set the 'start' parameter)")
                return
            if not templates:
                templates = Forecast([DriftTemplate.zeros(ws.grid, valid_from_s=0.0, name="no drift")])
            key = (self._ws_key, self._store.version, tuple(goal), cfg.solver, cfg.breakaway.target_radius_m,
                   cfg.breakaway.airspeed_mps)
            self._generation += 1
            self._pending = _Request(self._generation, ws, templates, np.array(start), goal, self._now(), cfg, key,
                                     reason, inputs_version=self._inputs_version())
            self._lock.notify()

    def _work(self) -> None:
        while True:
            with self._lock:
                while self._pending is None and not self._stop:
                    self._lock.wait()
                if self._stop:
                    return
                req, self._pending = self._pending, None
                self._busy = True
            assert req is not None
            try:
                self._solve(req)
            except PolicyCancelled:
                self._plan_done()
                continue
            except ValueError as exc:
                self._error(f"planning failed ({req.reason}), keeping the last plan: {exc}")
            except Exception as exc:  # a bug must not kill the worker; report it like bad input
                self._error(f"planning crashed ({req.reason}): {type(exc).__name__}: {exc}")
            self._plan_done()

    def _solve(self, req: _Request) -> None:
        cfg = req.config
        t_start = time.perf_counter()
        if cfg.dimensions != 2:
            raise ValueError("dimensions=3 needs a 3-D map, which nav_msgs/OccupancyGrid cannot carry; plan in 2-D")
        outgoing: dict[int, GuidanceField] = {}
        with self._lock:
            prev, prev_segment = self._plan, self._segment
        stamps: dict[str, float] = {}
        early_sent: list[bool] = [False]

        margin_of: list[MarginPlan] = []

        def cached(margin: MarginPlan) -> list[Policy] | None:
            margin_of.append(margin)
            hit = self._cache
            if hit is not None and hit[0] == (*req.solve_key, margin.radius_m):
                return hit[1]
            self._set_status("OK", f"solving {len(req.templates)} policies ({req.reason})")
            return None

        def on_start(policies: list[Policy], choice: StartChoice) -> None:
            stamps["policies"] = time.perf_counter()
            self._cache = ((*req.solve_key, margin_of[0].radius_m), list(policies))
            # a re-plan on the same policies that starts on the policy being flown (a template window opening):
            # the guidance on the wire, with its launch pursuit, stays until the stitched plan; an early raw field
            # of the same policy would only drop the pursuit near the start while the path is stitched
            same = (prev is not None and len(prev[0]) == len(policies)
                    and all(a is b for a, b in zip(prev[0], policies)) and prev_segment < len(prev[1].segments)
                    and prev[1].segments[prev_segment].policy == choice.index)
            if not same:
                early_sent[0] = self._publish_guidance_early(policies, choice, req.ws, margin_of[0], outgoing)
            stamps["guidance"] = time.perf_counter()

        options = replace(cfg.breakaway, start_time_s=req.start_time_s)

        def cancelled() -> bool:
            return req.generation != self._generation

        planned = plan_mission(
            req.ws, req.templates, req.start, req.goal, solver=cfg.solver, breakaway=options,
            inflation_radius_m=cfg.inflation_radius_m, pool=self._pool, policies=cached,
            on_start=on_start, cancel=cancelled,
        )
        margin = planned.margin
        if margin.note:
            self.get_logger().warning(margin.note)
        policies, plan = list(planned.multi.policies), planned.multi.plan
        t_stitched = time.perf_counter()
        t_policies = stamps.get("policies", t_stitched)
        if plan.mode == "optimal":
            t_policies = t_stitched
        if cancelled():
            raise PolicyCancelled("superseded")
        if not plan.reached:
            raise ValueError(f"the stitched path does not reach the goal ({plan.status})")
        ws = margin.workspace
        launch = self._launch_field(cfg, ws, policies, plan)
        for seg in plan.segments:
            if seg.policy not in outgoing:
                outgoing[seg.policy] = extend_into_margin(policies[seg.policy].field, req.ws, margin.radius_m)
        with self._lock:
            self._plan, self._segment, self._progress = (policies, plan), 0, 0
            self._forecast = planned.forecast
            self._launch = None if launch is None else extend_into_margin(launch, req.ws, margin.radius_m)
            self._outgoing = outgoing
            self._window = planned.forecast.index_at(self._now())
        worst = max(policies, key=lambda p: p.solution.residual)
        self._numbers = {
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
            "decode_seconds": self._numbers.get("decode_seconds", 0.0),
            "queue_seconds": t_start - req.created,
            "policies_seconds": t_policies - t_start,
            "stitch_seconds": t_stitched - t_policies,
            "guidance_seconds": stamps.get("guidance", t_policies) - t_policies,
            "guidance_early": early_sent[0],
            "inflation_radius_m": margin.radius_m,
            "inputs_version": req.inputs_version,
            "templates": len(req.templates),
        }
        self._publish_plan(guidance=not early_sent[0] or launch is not None)
        self._numbers["publish_seconds"] = time.perf_counter() - t_stitched
        level = "OK" if self._numbers["converged"] and not margin.reduced else "WARN"
        notes = [] if self._numbers["converged"] else ["solver not converged"]
        notes += [margin.note] if margin.note else []
        self._set_status(level, f"plan ready ({req.reason})" + "".join(f", {n}" for n in notes))

    @staticmethod
    def _launch_field(cfg: PlannerConfig, ws: Workspace, policies: list[Policy],
                      plan: BreakawayPlan) -> GuidanceField | None:
        """The first segment's guidance with pure pursuit of the path near the start (None: not needed).

        The harmonic potential's source is the start: there every direction is a field line, and a
        vehicle leaving with another heading than the path's flies another field line
        (``pursuit.launch_guidance``). The time-optimal field has no source there and is kept as it is.
        """
        pol = policies[plan.segments[0].policy]
        if cfg.launch_radius_m <= 0 or pol.solution.direction is not None or len(plan.points) < 2:
            return None
        return launch_guidance(pol.field, ws, np.asarray(plan.points)[:, :2], radius_m=cfg.launch_radius_m,
                               lookahead_m=cfg.launch_lookahead_m)

    # ---------------------------------------------------------------- outputs
    def _publish_guidance_early(self, policies: list[Policy], choice: StartChoice, ws_map: Workspace,
                                margin: MarginPlan, outgoing: dict[int, GuidanceField]) -> bool:
        """Publish the start policy's guidance before the path is stitched (what the vehicle flies first).

        Only where the start is known to reach the goal under it (reachable in its solve, finite
        cost-to-go), so a plan that then fails does not replace the last good guidance.
        """
        pol = policies[choice.index]
        cell = tuple(int(i) for i in np.clip(pol.field.grid.cell_index(choice.start_point[None])[0], 0,
                                             np.asarray(pol.field.grid.shape) - 1))
        reachable = pol.solution.reachable is None or bool(pol.solution.reachable[cell])
        if choice.scored and not math.isfinite(choice.start_costs[choice.index]):
            return False
        if not reachable or not np.all(np.isfinite(pol.cost.cost_at(choice.start_point[None]))):
            return False
        outgoing[choice.index] = field_out = extend_into_margin(pol.field, ws_map, margin.radius_m)
        self._send_guidance(codec.guidance_to_msg(field_out, choice.start_time_s, frame_id=self.config.frame_id))
        return True

    def _publish_plan(self, *, guidance: bool = True) -> None:
        if self._plan is None:
            return
        policies, plan = self._plan
        fid = self.config.frame_id
        if guidance:
            self._publish_guidance(markers=False)  # first: the controller waits for it
        else:  # already on the wire (_publish_guidance_early): the same policy and stamp
            self._numbers["active_template"] = plan.segments[self._segment].template
            self._numbers["active_segment"] = self._segment
        self._pub_path.publish(codec.path_to_msg(plan.points, plan.pass_times_s, frame_id=fid))
        self._pub_breaks.publish(codec.poses_to_msg(plan.breakaway_points, stamp_s=self._now(), frame_id=fid))
        self._publish_markers()

    def _publish_guidance(self, *, markers: bool = True) -> None:
        with self._lock:  # one plan's fields: the worker replaces plan, launch and outgoing together
            assert self._plan is not None
            (policies, plan), segment, launch, outgoing = self._plan, self._segment, self._launch, self._outgoing
        seg = plan.segments[segment]
        guidance = launch if (segment == 0 and launch is not None) else \
            outgoing.get(seg.policy, policies[seg.policy].field)
        fid = self.config.frame_id
        # a segment without a planned wait is active now, whatever its planned start (a vehicle ahead of its pass
        # times must not hold for it); one after a planned wait from when its window opens
        stamp = seg.start_time_s if seg.wait_s > 0 else min(seg.start_time_s, self._now())
        self._send_guidance(codec.guidance_to_msg(guidance, stamp, frame_id=fid))
        self._numbers["active_template"] = seg.template
        self._numbers["active_segment"] = segment
        if markers:
            self._publish_markers()

    def _publish_markers(self) -> None:
        with self._lock:
            assert self._plan is not None
            (policies, plan), segment, outgoing = self._plan, self._segment, self._outgoing
        pol = plan.segments[segment].policy
        guidance = outgoing.get(pol, policies[pol].field)
        fid = self.config.frame_id
        self._pub_markers.publish(
            codec.markers_to_msg(guidance, plan.points, plan.points[0], self._goal, plan.breakaway_points,
                                 stamp_s=self._now(), frame_id=fid, max_arrows=self.config.max_arrows)
        )

    def _set_status(self, level: str, message: str) -> None:
        self._status = (level, message)
        if level == "ERROR":
            self._numbers["last_error"] = message
        self._publish_status()

    def _inputs_version(self) -> tuple[int, int, int]:
        """Counts every input a plan depends on (map, templates, goal): a plan made with the current ones is current."""
        return (self._map_version, self._store.version, self._goal_version)

    def _publish_status(self) -> None:
        level, message = self._status
        values = dict(self._numbers)
        values.setdefault("last_error", "")
        # is the published plan made with every input received so far, and nothing being planned (hpf-mission's
        # take-off waits for that, so the take-off heading is the final plan's)
        values["plan_up_to_date"] = bool(self._plan is not None and not self._busy and self._pending is None
                                         and self._numbers.get("inputs_version") == self._inputs_version())
        values["templates_received"] = len(self._store)
        self._pub_status.publish(codec.status_to_msg(level, message, values, stamp_s=self._now()))

    def _on_tick(self) -> None:
        """The node-clock tick (not in the lockstep, where the odometry drives :meth:`_tick`)."""
        if not self.config.lockstep:
            self._tick(self._now())

    def _tick(self, now: float) -> None:
        """Switch to the next segment at a breakaway point; re-stitch when a template window opens or closes.

        Under the lock: the worker swaps plan, segment and progress together, and a progress of the old
        plan must not land on the new one.
        """
        with self._lock:
            if self._plan is None:
                return
            policies, plan = self._plan
            if plan.mode in ("time-aware", "optimal") and len(self._forecast) > 1:
                window = self._forecast.index_at(now)
                if window != self._window:
                    self._window = window
                    self._replan(f"template window {window} began")
                    return
            if self._off_timing(plan, now):
                return
            seg = self._segment
            if self._odom is not None:
                if now >= plan.segments[0].start_time_s:  # not during a planned wait (a hold orbit near the path)
                    self._progress = plan.progress(self._odom, self._progress)
                seg = max(seg, plan.segment_of(self._progress))
            elif seg + 1 < len(plan.segments) and now >= plan.segments[seg + 1].start_time_s:
                seg += 1
            if seg == self._segment:
                return
            self._segment = seg
        self.get_logger().info(f"breakaway: switching to policy {plan.segments[seg].policy}"
                               f" (template {plan.segments[seg].template})")
        self._publish_guidance()
        self._publish_status()

    def _off_timing(self, plan: BreakawayPlan, now: float) -> bool:
        """Optimal mode: re-plan from the vehicle when it is off its planned pass times by more than the bound.

        Not during a planned wait (the hold orbit is not on the path) and at most once per bound of time.
        """
        bound = self.config.replan_timing_error_s
        if plan.mode != "optimal" or bound <= 0 or self._odom is None or self._progress <= 0:
            return False
        seg = plan.segments[plan.segment_of(self._progress)]
        if now < seg.start_time_s:
            return False
        late = now - float(plan.pass_times_s[self._progress])
        if abs(late) <= bound or now - self._timing_replan < bound:
            return False
        self._timing_replan = now
        self._replan(f"{abs(late):.1f} s {'behind' if late > 0 else 'ahead of'} the planned pass times")
        return True


def main(args: list[str] | None = None) -> None:
    """Run the planner node until Ctrl-C (two executor threads: the solve callbacks never block the subscriptions)."""
    run_node(PlannerNode, args, name="planner_node", threads=2)


if __name__ == "__main__":
    main()
