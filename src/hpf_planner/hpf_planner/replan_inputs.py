"""The inputs and the status both replanners share (ROS-free): templates, goal, odometry, rejections, status.

:class:`ReplanInputs` is the base of :class:`~hpf_planner.replanner.Replanner` (2-D, breakaway plans) and
:class:`~hpf_planner.replanner_3d.Replanner3D` (3-D, one template) on top of the shared
:class:`~hpf_planner.plan_worker.PlanWorker`. It holds what both keep (the planning workspace, the map version,
the template store, the goal, the vehicle position, the status and its values) and the handlers that are the same
in both: a drift template, a goal (refused off the map, kept when within ``goal_tolerance_m`` of the current
one), an odometry (the first one, before any plan, asks for one), a rejected input, the status. The replanners
fill in the map (2-D grid or 3-D voxels), what a request is and how it is made (``replan``, ``_solve``), the plan
flown (``plan``, ``_publish_plan``) and, in 2-D, the lockstep (:attr:`lockstep`, ``_lockstep_tick``).

Outputs go through a :class:`PlannerOutputs` (the node encodes and publishes; a test records). No rclpy here.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import ClassVar, Protocol, TypeVar

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace

from .lockstep import Arrival, LockstepTicks, lockstep_values
from .plan_request import Log
from .plan_tracking import PlanTracker
from .plan_worker import PlanWorker
from .planner_params import PlannerConfig
from .policies import TemplateStore, check_coverage

__all__ = ["PlannerOutputs", "ReplanInputs"]

Request = TypeVar("Request")


class PlannerOutputs(Protocol):
    """Where the planner's outputs go (the node: codec + publishers)."""

    def guidance(self, field: GuidanceField, stamp_s: float) -> str:
        """Publish the active policy's guidance, active from ``stamp_s``; returns its digest (the lockstep's id)."""

    def path(self, points: np.ndarray, pass_times_s: np.ndarray) -> None:
        """Publish the stitched path with its pass times."""

    def breakaway_points(self, points: np.ndarray, stamp_s: float) -> None:
        """Publish the breakaway points."""

    def markers(self, field: GuidanceField, path: np.ndarray, start: np.ndarray, goal: np.ndarray | None,
                breakaway_points: np.ndarray, stamp_s: float) -> None:
        """Publish the display of the active guidance, the path and its points."""

    def status(self, level: str, message: str, values: dict[str, object], stamp_s: float) -> None:
        """Publish the status (``OK``, ``WARN`` or ``ERROR``, a message, named values)."""


class ReplanInputs(PlanWorker[Request]):
    """The inputs, status and outputs both replanners share (module docstring).

    Parameters
    ----------
    config : PlannerConfig
        The parameters (replaced as a whole on a change: assign :attr:`config`, then call :meth:`replan`).
    outputs : PlannerOutputs
        Where guidance, path, breakaway points, markers and status go.
    clock : callable
        The node's time, s (sim time under ``use_sim_time``).
    logger : Log, optional
        Default the logger of the subclass's module (``hpf_planner.replanner``, ``hpf_planner.replanner_3d``).

    Notes
    -----
    Inputs may arrive on any thread; one re-entrant lock guards the state. :meth:`start` runs the
    requests on a worker thread; without it, :meth:`solve_pending` runs the pending one in the caller.
    """

    #: the status before the first input
    waiting_message = "waiting for map, drift templates and a goal"
    #: what the status says while the goal, or the start, is missing
    goal_wait = "waiting for a goal on 'goal_pose'"
    start_wait = "waiting for uav/odom (or set the 'start_m' parameter)"
    #: values every status carries besides the plan's numbers
    status_values: ClassVar[Mapping[str, object]] = {}

    def __init__(self, config: PlannerConfig, outputs: PlannerOutputs, *, clock: Callable[[], float],
                 logger: Log | None = None) -> None:
        self.config = config
        self._out, self._clock = outputs, clock
        self._log: Log = logger or logging.getLogger(type(self).__module__)
        self._lock = threading.Condition()  # an RLock: a lockstep tick re-plans and publishes under it
        self._ws: Workspace | None = None  # the workspace planned on (None: no map yet)
        self._map_version = 0
        self._store = TemplateStore()
        self._goal: np.ndarray | None = None
        self._goal_version = 0
        self._odom: np.ndarray | None = None
        self._odom_stamp: float | None = None  # lockstep: the last odometry's stamp is the node's time
        self._ticks = LockstepTicks()  # lockstep: the ticks acknowledged and owed
        self._guidance_id = ""  # the digest of the guidance on the wire (the acknowledgement names it)
        self._status: tuple[str, str] = ("WARN", self.waiting_message)
        self._numbers: dict[str, object] = {}
        self._track = PlanTracker()  # the plan flown: its active segment, progress and window
        self._init_worker()  # the request waiting, a newer one supersedes a running one, busy while one runs

    # ---------------------------------------------------------------- what the replanners fill in
    @property
    def plan(self) -> object | None:
        """The plan being flown (None before the first)."""
        raise NotImplementedError

    @property
    def lockstep(self) -> bool:
        """Whether the odometry stamps are the clock and drive the ticks (``lockstep``: :mod:`hpf_planner.lockstep`)."""
        return self.config.lockstep

    @property
    def segment(self) -> int:
        """The index of the plan's segment being flown (0 with one template)."""
        return self._track.segment

    def replan(self, reason: str) -> None:
        """Ask the worker for a plan with the current inputs (a running one is superseded), or say what is missing."""
        raise NotImplementedError

    def _publish_guidance(self) -> None:
        """Put the active segment's guidance on the wire."""
        raise NotImplementedError

    def _tick(self, now: float) -> None:
        """Switch to the next segment at a breakaway point; re-plan when a template window opens or closes.

        :meth:`PlanTracker.tick` decides, under the lock: the worker swaps plan, segment and progress together, and
        a progress of the old plan must not land on the new one.
        """
        with self._lock:
            decision = self._track.tick(now, self._odom, self.config.replan_timing_error_s)
            if decision.replan:
                self.replan(decision.replan)
                return
            if not decision.switched or self._track.plan is None:
                return
            seg = self._track.plan.segments[self._track.segment]
        self._log.info(f"breakaway: switching to policy {seg.policy} (template {seg.template})")
        self._publish_switch()
        self.publish_status()

    def _publish_switch(self) -> None:
        """What a breakaway switch puts on the wire: the next policy's guidance."""
        self._publish_guidance()

    def _goal_and_start(self, grid: GridSpec, cfg: PlannerConfig) -> tuple[np.ndarray, np.ndarray] | None:
        """The goal and the start to plan with (under the lock), or None after the status said which is missing."""
        if self._goal is None:
            self._set_status("WARN", self.goal_wait)
            return None
        start = self._start(grid, cfg)
        if start is None:
            self._set_status("WARN", self.start_wait)
            return None
        return self._goal, start

    def _goal_before_map(self, goal: np.ndarray) -> None:
        """A goal that came before any map: ``ValueError`` to refuse it."""
        raise NotImplementedError

    def on_timer(self) -> None:
        """The node-clock tick, every ``TICK_PERIOD_S`` (not in the lockstep, where the odometry drives it)."""
        if not self.lockstep:
            self._tick(self.now())

    def _templates_planned(self) -> int:
        """How many templates the plan was made with (the acknowledgement says it: the controller waits for them)."""
        return len(self._store.templates())

    # ---------------------------------------------------------------- deterministic lockstep
    def _lockstep_tick(self, t: float) -> None:
        """A tick on the odometry stamped ``t`` (every TICK_PERIOD_S of stamps), acknowledged after its decisions.

        The acknowledgement (``hpf/status`` lockstep values) waits for any plan the tick owes: the simulator's
        clock, which moves only on the controller's commands, stays frozen until the plan is on the wire. A
        re-sent odometry (a controller that started after the acknowledgement went out) gets it again.
        """
        with self._lock:
            arrival = self._ticks.arrive(t)
            if arrival is Arrival.RESENT:
                # not while a plan is made: its early guidance may be on the wire, and the acknowledgement would name
                # it to a controller that waits (a tick acknowledged before the goal came), which would then fly it
                # until the next tick or not, as the re-send's wall time fell; the plan's end answers the re-send
                if self._pending is None and not self._busy:
                    self._publish_ack()
                return
            if arrival is Arrival.SKIP:
                return
            self._tick(t)  # the node-clock tick's decisions, before the acknowledgement
            if self._ticks.decided(t, planning=self._pending is not None or self._busy):
                self._publish_ack()

    def _lockstep_ack_due(self) -> bool:
        """A plan is out (lockstep): whether the tick is acknowledged now (after :meth:`PlanWorker._plan_done`).

        The tick that owed the plan, once nothing else is pending. A plan that no tick owed (its goal came after
        the tick was acknowledged) answers the re-sent odometry that waited for it: the tick's acknowledgement
        again, now naming the plan's guidance.
        """
        pending = self._pending is not None
        if self._ticks.plan_out(pending=pending) is not None:
            return True
        return not pending and self._ticks.owed_s is None and math.isfinite(self._ticks.acked_s)

    def _publish_ack(self) -> None:
        self._numbers.update(lockstep_values(self._ticks.acked_s, self._ticks.next_tick_s, self._guidance_id,
                                             self._templates_planned()))
        self.publish_status()

    def _publish_plan(self) -> None:
        raise NotImplementedError

    # ---------------------------------------------------------------- inputs
    def now(self) -> float:
        """The node's time; in the lockstep the stamp of the last odometry (the simulator's step)."""
        if self.lockstep and self._odom_stamp is not None:
            return self._odom_stamp
        return self._clock()

    def reject(self, what: str, exc: Exception) -> None:
        """An input that could not be used: one error line and an ERROR status; the last good plan stays."""
        self._error(f"rejected {what}: {exc}")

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
        """A goal (x, y[, z]): plan to it unless it is within ``goal_tolerance_m`` of the current one."""
        try:
            if frame_id != self.config.frame_id:
                raise ValueError(f"goal frame '{frame_id}' is not '{self.config.frame_id}'")
            if self._ws is None:
                self._goal_before_map(goal)
            else:
                self._ws.require_free("goal", goal)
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
        """The vehicle at ``position`` (x, y[, z]); ``ValueError`` for one in another frame or not finite."""
        if frame_id not in (self.config.frame_id, "") or not np.all(np.isfinite(position)):
            raise ValueError(f"ignoring odometry in frame '{frame_id}' at {position.tolist()}")
        first = self._odom is None
        self._odom = np.asarray(position, dtype=np.float64)
        if self.lockstep:
            self._odom_stamp = stamp_s
        if first and self.plan is None:
            self.replan("vehicle position known")
        if self.lockstep:
            self._lockstep_tick(stamp_s)

    def _start(self, grid: GridSpec, cfg: PlannerConfig) -> np.ndarray | None:
        """Where a plan starts: the vehicle once it reports (off the map: from the nearest cell), ``start_m`` before.

        None: neither is known yet.
        """
        if self._odom is not None:  # a re-plan in flight starts where the vehicle is
            half = 0.5 * np.asarray(grid.spacing_m)
            return np.clip(self._odom, np.asarray(grid.origin) + half, np.asarray(grid.upper) - half)
        return np.asarray(cfg.start_m, dtype=np.float64) if cfg.start_m else None

    def _inputs_version(self) -> tuple[int, int, int]:
        """Counts every input a plan depends on (map, templates, goal): a plan made with the current ones is current."""
        return (self._map_version, self._store.version, self._goal_version)

    # ---------------------------------------------------------------- outputs
    def republish(self) -> None:
        """Put the current plan on the wire again (on activation: a plan made while inactive)."""
        self._publish_plan()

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
        values.update(self.status_values)
        # is the published plan made with every input received so far, and nothing being planned (hpf-mission's
        # take-off waits for that, so the take-off heading is the final plan's)
        values["plan_up_to_date"] = bool(self.plan is not None and not self._busy and self._pending is None
                                         and self._numbers.get("inputs_version") == self._inputs_version())
        values["templates_received"] = len(self._store)
        self._out.status(level, message, values, self.now())
