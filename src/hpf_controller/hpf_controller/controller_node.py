"""controller_node: the hyper-state law (eq. 15-18) following the planner's guidance, as a ROS 2 node.

Subscribes ``hpf/guidance`` (the active policy; the direction is interpolated bilinearly at
the vehicle), ``uav/odom`` and, for wind compensation, ``drift/templates`` (kept in a
:class:`~hpf_controller.simulation.WindModel`: the template that holds at the odometry's stamp by the
``drift_forecast.timeline.Forecast`` rule, the first one before the first stamp). Publishes
``uav/cmd`` (JointState: bounded controls and their rates) every ``1 / rate_hz`` of node time
(sim time with ``use_sim_time``) and ``uav/controller_status`` (diagnostics).

Failsafe (like an autopilot's offboard loss): when the odometry is older than ``timeout_s``,
or the guidance is lost (no publisher on ``hpf/guidance``: the planner latches its policy and
publishes it once, so its liveliness is what "fresh" means; with ``guidance_max_age_s`` > 0
also a message older than that), the node commands a level loiter at constant bank with trim
thrust, says so once in the log and on the diagnostic, and resumes when both are fresh.

Hold (``hold_for_window``): a guidance message's stamp is when its policy becomes active. One
stamped more than ``HOLD_MIN_S`` (1 s) ahead of the odometry's clock, with a drift template's
window opening before it, is a planned wait for that window: the node then flies a
wind-compensated orbit (``hpf_controller.hold``) through the point where the wait began, tangent
to the track there (``hold_radius_m``, cut to fit the free space, down to half of it), and leaves
it at that point on the pass nearest the stamp; where no such orbit fits, an orbit centred on
that point, left at the stamp; where none fits at all, no hold (a warning). A re-plan as the
window opens (a new stamp within a lap of the old one) keeps the orbit. A stamp more than
``max_hold_s`` ahead is taken for a clock mismatch: tracked at once, with a warning.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from drift_forecast.codec import (
    HEARTBEAT_QOS,
    heartbeat_from_msg,
    heartbeat_to_msg,
    occupancy_from_msg,
    template_from_msg,
)
from drift_forecast.liveness import HEARTBEAT_PERIOD_S, Beat, Liveness, new_instance_id
from drift_forecast.ros_node import ManagedNode, run_node
from hpf_planner.codec import guidance_digest, guidance_from_msg, lockstep_from_values, status_from_msg
from hpf_planner.guidance import GuidanceField
from hpf_planner.workspace import Workspace
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2

from .codec import command_to_msg, declare_parameters, odometry_from_msg, status_msg
from .control_law import ControllerConfig, HyperStateController, lambda_from_odometry, loiter_controls
from .failsafe import FailsafeLoiter, peak_wind_mps
from .hold import HOLD_MIN_S, HoldOrbit, hold_orbit
from .models import make_model
from .simulation import WindModel
from .state import ControlCommand, VehicleOdometry

LATCHED_1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TEMPLATES_QOS = QoSProfile(depth=32, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

PARAMS = {  # name: (default, description, range)
    "model": ("fixed_wing", "fixed_wing (eq. 5) | spherical (eq. 22)", None),
    "rate_hz": (50.0, "command rate, Hz (node time)", (1.0, 1000.0)),
    "cruise_speed_mps": (15.0, "cruise speed, m/s: the ground speed along the guidance (speed_reference ground) or "
                         "the airspeed (air)", (0.1, 100.0)),
    "speed_reference": ("ground", "ground: the paper's v_des = cruise x guidance | air: fly the cruise airspeed, "
                        "the wind gives the ground speed (the planner's Zermelo pass times; with wind_compensation)",
                        None),
    "target_altitude_m": (50.0, "altitude to climb to and hold, m", (-1e4, 1e5)),
    "hold_altitude": (True, "add the altitude-hold rate (False: level flight demand only)", None),
    "altitude_gain_per_s": (0.3, "k_h of the altitude hold, 1/s", (1e-4, 100.0)),
    "max_climb_rate_mps": (2.5, "largest climb/sink demand, m/s", (0.01, 100.0)),
    "gain_lambda": ([0.0], "diagonal K_lambda (3 values; [0] = the model's defaults)", None),
    "gain_u": ([0.0], "diagonal K_u (one per control; [0] = defaults)", None),
    "rate_limit": ([0.0], "K of eq. 17 per control, units/s ([0] = defaults)", None),
    "law": ("stabilised", "stabilised | paper (eq. 15 exactly)", None),
    "wind_compensation": (True, "aim the air velocity through the wind triangle (False: the paper's law)", None),
    "min_air_speed_mps": (0.0, "air demand floor with wind compensation, m/s (0 = from the model)", (0.0, 100.0)),
    "max_air_speed_mps": (0.0, "air demand ceiling with wind compensation, m/s (0 = 1.5 cruise)", (0.0, 200.0)),
    "timeout_s": (0.5, "odometry older than this (or guidance lost) -> loiter, s", (0.01, 60.0)),
    "planner_timeout_s": (0.5, "the planner counts as lost when its hpf/heartbeat is older than this, s of steady "
                          "wall time (0 = no heartbeat check: only a publisher on hpf/guidance counts, as DDS sees it)",
                          (0.0, 60.0)),
    "lockstep_planner_timeout_s": (3.0, "the same in the deterministic lockstep, s (the simulated vehicle does not "
                                   "move while it waits, so it flies nothing on a dead planner's guidance; a planner "
                                   "starved by a loaded machine must not change a deterministic flight)",
                                   (0.0, 60.0)),
    "heartbeat_period_s": (HEARTBEAT_PERIOD_S, "uav/controller_heartbeat period, s of steady wall time",
                           (0.01, 10.0)),
    "guidance_max_age_s": (0.0, "also loiter when the last guidance message is older, s (0 = off)", (0.0, 1e6)),
    "loiter_bank_rad": (0.35, "constant-bank loiter (without fresh odometry, or where no failsafe circle fits; "
                        "positive = right turn), rad", (-1.5, 1.5)),
    "failsafe_margin_m": (30.0, "the failsafe loiter's circle (wind-compensated, tracked on the ground) keeps this far "
                          "from obstacles and the map edge, m (the planner's inflation_radius)", (0.0, 1e4)),
    "loiter_airspeed_mps": (15.0, "loiter airspeed, m/s", (0.1, 100.0)),
    "hold_for_window": (True, "orbit until a guidance stamped in the future (a planned wait) becomes active", None),
    "hold_radius_m": (80.0, "radius of the hold orbit, m", (5.0, 1e5)),
    "hold_clockwise": (False, "hold orbit direction (False: counter-clockwise)", None),
    "max_hold_s": (600.0, "a guidance stamped further ahead than this is tracked at once (clock mismatch), s",
                   (0.0, 1e7)),
    "lockstep": (False, "deterministic lockstep: answer each uav/odom with the command stamped with its stamp, "
                 "once the planner has acknowledged it (hpf/status) and its guidance is in (not on the rate_hz "
                 "timer; rate_hz must be the simulator's odometry rate)", None),
    "frame_id": ("map", "world frame", None),
}


def build(v: dict) -> HyperStateController:
    """The controller from parameter values (core validation; ValueError names the value)."""
    def vec(name: str) -> tuple[float, ...] | None:
        x = tuple(float(a) for a in v[name])
        return None if x in ((), (0.0,)) else x

    config = ControllerConfig(
        cruise_speed_mps=v["cruise_speed_mps"], target_altitude_m=v["target_altitude_m"] if v["hold_altitude"]
        else None, altitude_gain_per_s=v["altitude_gain_per_s"], max_climb_rate_mps=v["max_climb_rate_mps"],
        gain_lambda=vec("gain_lambda"), gain_u=vec("gain_u"), rate_limit=vec("rate_limit"), law=v["law"],
        wind_compensation=v["wind_compensation"], min_air_speed_mps=v["min_air_speed_mps"] or None,
        max_air_speed_mps=v["max_air_speed_mps"] or None, speed_reference=v["speed_reference"])
    model = make_model(v["model"])
    loiter_controls(model, v["loiter_airspeed_mps"], v["loiter_bank_rad"])  # raises if it cannot trim
    return HyperStateController(model, config)


class ControllerNode(ManagedNode):
    """Publishes bounded controls at a fixed rate; loiters when its inputs go stale (a managed node)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("controller_node", **kwargs)
        self.values = declare_parameters(self, PARAMS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.start_managed()

    def configure_node(self) -> None:
        """Validate the parameters (the model must trim its loiter), make the state, topics and timers."""
        self._apply(build(self.values))
        self.u = self.loiter_u.copy()
        self.odom: VehicleOdometry | None = None
        self.odom_rx = self.guidance_rx = -np.inf
        self.guidance: GuidanceField | None = None
        self.hold: HoldOrbit | None = None  # the orbit for the current guidance, once a hold began
        self.held = False  # the hold for the current guidance is over (released)
        self._hold_stamp: float | None = None  # the guidance stamp the hold state belongs to
        self._hold_note = ""  # last hold warning (said once per guidance)
        self.wind = WindModel()
        self.mode = "start"
        # lockstep: a reader outside the barrier (a recorder) must not lose commands the writer dropped unacknowledged
        deep = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_cmd = self.create_publisher(JointState, "uav/cmd", deep if self.values["lockstep"] else RELIABLE_10)
        self.pub_status = self.create_publisher(DiagnosticArray, "uav/controller_status", RELIABLE_10)
        self.create_subscription(PointCloud2, "hpf/guidance", self._on_guidance, LATCHED_1)
        self.create_subscription(Odometry, "uav/odom", self._on_odom, RELIABLE_10)
        self.create_subscription(PointCloud2, "drift/templates", self._on_template, TEMPLATES_QOS)
        self.create_subscription(OccupancyGrid, "map", self._on_map, LATCHED_1)
        self.workspace: Workspace | None = None  # the failsafe loiter's geofence (else the guidance's free cells)
        self.failsafe: FailsafeLoiter | None = None  # the failsafe episode's orbit
        self._failsafe_note = ""
        # deterministic lockstep: the planner's acknowledgement (acked stamp, next tick, guidance digest) and the
        # digest of the guidance held; the stamp answered last and its command (re-sent for a re-sent odometry)
        self.lockstep = bool(self.values["lockstep"])
        self.ack: tuple[float, float, str, int] | None = None
        self.guidance_id = ""
        self._answered: tuple[float, Any] | None = None
        if self.lockstep:
            self.create_subscription(DiagnosticArray, "hpf/status", self._on_planner_status, RELIABLE_10)
        # liveness (docs/reliability.md): the planner's heartbeat on the steady clock, and the guidance it vouches for
        timeout = float(self.values["lockstep_planner_timeout_s" if self.values["lockstep"] else "planner_timeout_s"])
        self.planner = Liveness(timeout) if timeout > 0 else None
        self._steady = time.monotonic  # the liveness clock (a test replaces it)
        self.guidance_wall = -np.inf  # steady time the held guidance came in
        self._last_check = self._steady()
        self._planner_verdict = "no planner heartbeat"
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.planner is not None:
            self.create_subscription(DiagnosticStatus, "hpf/heartbeat", self._on_planner_beat, HEARTBEAT_QOS)
            self.create_timer(min(0.05, timeout / 4), self._check_planner, clock=steady)
        self.instance = new_instance_id()
        self._beats = 0
        self.pub_heartbeat = self.create_publisher(DiagnosticStatus, "uav/controller_heartbeat", HEARTBEAT_QOS)
        self.create_timer(float(self.values["heartbeat_period_s"]), self._heartbeat, clock=steady)
        self.reason = "waiting for guidance and odometry"
        self.create_timer(1.0 / self.values["rate_hz"], self._on_tick)
        self.create_timer(1.0, lambda: self._publish_status(self.reason))

    def _apply(self, ctl: HyperStateController) -> None:
        self.ctl = ctl
        self.loiter_u = loiter_controls(ctl.model, self.values["loiter_airspeed_mps"], self.values["loiter_bank_rad"])

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        values = dict(self.values)
        values.update({p.name: p.value for p in params if p.name in PARAMS})
        if values["model"] != self.values["model"] or values["rate_hz"] != self.values["rate_hz"]:
            return SetParametersResult(successful=False, reason="model and rate_hz are fixed at start")
        try:
            ctl = build(values)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = values
        if self.lifecycle_state in ("inactive", "active"):
            self._apply(ctl)
        return SetParametersResult(successful=True)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _reject(self, what: str, exc: Exception) -> None:
        self.get_logger().error(f"rejected {what}: {exc}", throttle_duration_sec=5.0)
        self._publish_status(f"rejected {what}: {exc}", level=1)

    def _on_guidance(self, msg: PointCloud2) -> None:
        try:
            self.guidance, self.guidance_rx = guidance_from_msg(msg, frame_id=self.values["frame_id"]), self._now()
            self.guidance_id, self.guidance_wall = guidance_digest(msg), self._steady()
            stamp = self.guidance.valid_from_s
            if stamp != self._hold_stamp and not self._same_wait(stamp):
                self.hold, self.held, self._hold_note = None, False, ""
            self._hold_stamp = stamp
        except ValueError as exc:
            self._reject("guidance", exc)
            return
        if self.lockstep:
            self._lockstep_answer()

    def _on_planner_status(self, msg: DiagnosticArray) -> None:
        """Deterministic lockstep: the planner's latest acknowledgement (statuses without one are skipped)."""
        try:
            ack = lockstep_from_values(status_from_msg(msg)[2])
        except (IndexError, AttributeError):
            return
        if ack is not None and (self.ack is None or ack[0] >= self.ack[0]):
            self.ack = ack
            self._lockstep_answer()

    # ---------------------------------------------------------------- liveness
    def _heartbeat(self) -> None:
        self._beats += 1
        self.pub_heartbeat.publish(heartbeat_to_msg(Beat("controller_node", self.instance, self.mode, self._beats)))

    def _on_planner_beat(self, msg: DiagnosticStatus) -> None:
        try:
            beat = heartbeat_from_msg(msg)
        except ValueError as exc:
            self._reject("planner heartbeat", exc)
            return
        if beat.node != "planner_node" or self.planner is None:
            return
        event = self.planner.beat(beat, self._steady())
        if event == "restarted":
            # whatever the lost planner published is not this one's: never follow it again
            self.guidance, self.guidance_id, self.hold, self.held = None, "", None, False
            self.get_logger().warning(f"planner restarted (instance {beat.instance}): dropped the old planner's "
                                      "guidance, waiting for the new one's")
        elif event == "back":
            self.get_logger().info(f"planner heartbeat back (instance {beat.instance})")
        if self.lockstep:
            self._lockstep_answer()

    def _planner_lost(self, now_wall: float) -> str:
        """Why the planner or its guidance cannot be followed ('' when they can), on the steady clock.

        Followed only while the heartbeat is fresh AND the guidance held is the live instance's: one its beat
        vouches for (digest) or one received since that instance was first heard. A check that itself ran late (an
        executor that stalled) keeps the last verdict: a silence nobody listened to is no evidence.
        """
        if self.planner is None:
            return ""
        stalled = now_wall - self._last_check > 0.5 * self.planner.timeout_s
        self._last_check = now_wall
        verdict = ""
        if not self.planner.check(now_wall):
            if stalled and self.planner.last is not None:
                return self._planner_verdict  # the beats that came meanwhile are still queued behind this check
            verdict = ("no planner heartbeat" if self.planner.last is None
                       else f"planner lost (no heartbeat for {self.planner.timeout_s:g} s)")
        elif self.guidance is not None and self.guidance_id != self.planner.output \
                and self.guidance_wall < self.planner.since:
            verdict = f"guidance not vouched for by the live planner (instance {self.planner.instance})"
        self._planner_verdict = verdict
        return verdict

    def _check_planner(self) -> None:
        """Steady-clock check: a lost planner is noticed within planner_timeout_s even while sim time stands still."""
        lost = self._planner_lost(self._steady())
        if self.lockstep:  # the answer to the odometry waiting for a lost planner's acknowledgement is the failsafe
            if self.odom is not None and lost \
                    and (self._answered is None or abs(self._answered[0] - self.odom.stamp_s) > 1e-9):
                self._answered = (self.odom.stamp_s, self._control(float(self.odom.stamp_s)))
        elif lost and self.mode != "loiter" and self.odom is not None:
            self._control(self._now())  # at once, not at the next tick of a sim clock that may be running slow

    def _lockstep_answer(self) -> None:
        """Answer the current odometry once the planner has acknowledged it and its guidance is the one held.

        The planner acknowledges every odometry stamped before its next tick; at a tick it acknowledges after
        its decisions (a breakaway switch, a re-plan: sim time stays frozen while a plan is computed) and names
        the guidance they published. So the command for each step is a function of the step's inputs only.
        """
        if self.odom is None:
            return
        t = float(self.odom.stamp_s)
        if self._answered is not None and abs(self._answered[0] - t) <= 1e-9:
            self.pub_cmd.publish(self._answered[1])  # a re-sent odometry: the same answer
            return
        if self._planner_lost(self._steady()):
            self._answered = (t, self._control(t))  # the failsafe answers at once: no acknowledgement will come
            return
        if self.ack is None or self.guidance is None or not self.ack[1] > t + 1e-9 or self.ack[2] != self.guidance_id:
            return
        if self.values["wind_compensation"] and len(self.wind.templates) < self.ack[3]:
            return  # the forecast the plan was made with is not all in yet
        msg = self._control(t)
        self._answered = (t, msg)

    def _same_wait(self, stamp: float | None) -> bool:
        """A new stamp within a lap of the one being held for: re-planned as the window opened, keep the orbit."""
        if self.hold is None or self.held or stamp is None or self._hold_stamp is None:
            return False
        return abs(stamp - self._hold_stamp) <= self.hold.period_s

    def _on_odom(self, msg: Odometry) -> None:
        try:
            self.odom, self.odom_rx = odometry_from_msg(msg, frame_id=self.values["frame_id"]), self._now()
        except ValueError as exc:
            self._reject("odometry", exc)
            return
        if self.lockstep:
            self._lockstep_answer()

    def _on_template(self, msg: PointCloud2) -> None:
        try:
            self.wind.add(template_from_msg(msg, frame_id=self.values["frame_id"]))
        except ValueError as exc:
            self._reject("drift template", exc)
            return
        if self.lockstep:
            self._lockstep_answer()

    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            occ = occupancy_from_msg(msg, frame_id=self.values["frame_id"])
            self.workspace = Workspace(occ.grid, occ.obstacle_mask())
        except ValueError as exc:
            self._reject("map", exc)

    def _failsafe_loiter(self) -> FailsafeLoiter | None:
        """The failsafe episode's wind-compensated orbit inside the map (chosen once per episode), or None."""
        if self.failsafe is not None:
            return self.failsafe
        assert self.odom is not None
        v = self.values
        ws = self.workspace
        if ws is None and self.guidance is not None and self.guidance.grid.ndim == 2:
            free = np.hypot(self.guidance.direction[0], self.guidance.direction[1]) > 0
            ws = Workspace(self.guidance.grid, ~free)
        try:
            if ws is None:
                raise ValueError("no map and no guidance to fence it")
            self.failsafe = FailsafeLoiter.choose(
                self.ctl.model, ws, self.odom.position, self._track_heading(), margin_m=v["failsafe_margin_m"],
                max_wind_mps=min(peak_wind_mps(self.wind), 0.95 * v["loiter_airspeed_mps"]),
                airspeed_mps=v["loiter_airspeed_mps"], clockwise=v["hold_clockwise"],
                wind=self.wind if self.wind.templates else None, time_s=float(self.odom.stamp_s))
        except ValueError as exc:
            note = f"no failsafe circle ({exc}): constant-bank loiter"
            if note != self._failsafe_note:
                self._failsafe_note = note
                self.get_logger().warning(note)
            return None
        o = self.failsafe.orbit
        self.get_logger().warning(f"failsafe loiter: radius {o.radius_m:.0f} m about ({o.centre[0]:.0f}, "
                                  f"{o.centre[1]:.0f}), {v['failsafe_margin_m']:g} m clear of obstacles and the edge")
        return self.failsafe

    def _stale(self, now: float) -> str:
        v = self.values
        if self.odom is None or now - self.odom_rx > v["timeout_s"]:
            return "odometry stale" if self.odom is not None else "no odometry"
        lost = self._planner_lost(self._steady())
        if lost:
            return lost
        if self.guidance is None:
            return "no guidance"
        if self.count_publishers("hpf/guidance") == 0:
            return "guidance lost (no publisher)"
        if v["guidance_max_age_s"] > 0 and now - self.guidance_rx > v["guidance_max_age_s"]:
            return "guidance stale"
        return ""

    def _track_heading(self) -> float:
        """Ground-track heading (ENU, rad); the body yaw while the vehicle barely moves (on the launcher)."""
        assert self.odom is not None
        vel = self.odom.velocity
        return float(np.arctan2(vel[1], vel[0])) if np.hypot(vel[0], vel[1]) > 1.0 else float(self.odom.yaw_rad)

    def _no_hold(self, note: str) -> float:
        """Track the current guidance now, without a hold (said once per guidance stamp)."""
        self.held = True
        if note != self._hold_note:
            self._hold_note = note
            self.get_logger().warning(note)
        return 0.0

    def _hold_ahead(self) -> float:
        """Seconds until the guidance's policy becomes active when the node should hold for it, else 0.

        Holds only for a planned wait: the stamp more than HOLD_MIN_S ahead of the odometry AND a drift
        template's window opening in between (a stamp ahead for another reason, e.g. a vehicle ahead of
        its planned pass times, is tracked at once).
        """
        assert self.odom is not None and self.guidance is not None
        v = self.values
        start = self.guidance.valid_from_s
        if not v["hold_for_window"] or start is None or self.held:
            return 0.0
        now = self.odom.stamp_s
        ahead = float(start) - now
        if self.hold is None:
            if ahead <= HOLD_MIN_S:
                return 0.0
            if not self.wind.timeline.next_change_after(now) <= float(start) + HOLD_MIN_S:
                return 0.0  # no template window opens before the stamp: nothing to hold for (checked again next tick)
            if ahead > v["max_hold_s"]:
                return self._no_hold(f"guidance stamped {ahead:.0f} s ahead of the odometry (over max_hold_s"
                                     f" {v['max_hold_s']:g}): tracking it now")
            if self.guidance.grid.ndim != 2:
                return self._no_hold("no hold orbit over a 3-D guidance field: tracking it now")
            try:
                self.hold = hold_orbit(self.guidance, self.odom.position, v["hold_radius_m"],
                                       heading_rad=self._track_heading(), clockwise=v["hold_clockwise"],
                                       speed_mps=v["cruise_speed_mps"])
            except ValueError as exc:
                return self._no_hold(f"no hold orbit ({exc}): tracking the guidance now")
            return ahead
        if self.hold.release(self.odom.position, self._track_heading(), ahead):
            self.held = True
            return 0.0
        return max(ahead, 1e-3)  # past the stamp, still on the way round to the fix

    def _on_tick(self) -> None:
        if not self.lockstep:  # lockstep: each command answers an odometry (_lockstep_answer)
            self._control(self._now())

    def _control(self, now: float) -> JointState:
        """One control step at ``now``: the command (published and returned)."""
        h = 1.0 / self.values["rate_hz"]
        stale = self._stale(now) if not self.lockstep else (
            self._planner_lost(self._steady()) or ("" if self.odom is not None and self.guidance is not None
                                                     else "no guidance"))
        ahead = 0.0
        loiter = None
        if stale and (self.mode != "loiter" or f"failsafe loiter: {stale}" != self.reason):
            self.mode, self.reason = "loiter", f"failsafe loiter: {stale}"  # said before the circle is chosen
            self.get_logger().warning(self.reason)
            self._publish_status(self.reason)
        if stale and self.odom is not None and "odometry" not in stale:  # the vehicle's state is known: a circle
            wind = self.wind.forecast(self.odom.stamp_s, self.odom.position)
            loiter = self._failsafe_loiter()
            if loiter is not None:
                lam = lambda_from_odometry(self.ctl.model, self.odom, wind)
                step = loiter.step(self.odom.position, lam, self.u, wind, h)
                self.u, u_dot = step.u, step.u_dot
        if stale and loiter is None:
            u_dot = (self.loiter_u - self.u) / h
            self.u = self.loiter_u.copy()
        elif not stale:
            self.failsafe, self._failsafe_note = None, ""
            assert self.odom is not None and self.guidance is not None
            pos = self.odom.position
            wind = self.wind.forecast(self.odom.stamp_s, pos)
            lam = lambda_from_odometry(self.ctl.model, self.odom, wind)
            ahead = self._hold_ahead()
            if ahead > 0:
                assert self.hold is not None
                direction = self.hold.direction(pos)
            else:
                direction = self.guidance.sample_direction(pos[None, : self.guidance.grid.ndim])[0][:2]
            step = self.ctl.step(pos, lam, self.u, direction, wind, h)
            self.u, u_dot = step.u, step.u_dot
        mode = "loiter" if stale else ("hold" if ahead > 0 else "tracking")
        if mode != self.mode or (stale and f"failsafe loiter: {stale}" != self.reason):
            if stale:
                text = f"failsafe loiter: {stale}"
                self.get_logger().warning(text)
            elif mode == "hold":
                assert self.hold is not None and self.guidance is not None
                o = self.hold
                sense = "clockwise" if o.clockwise else "counter-clockwise"
                text = (f"holding for the policy active at {self.guidance.valid_from_s:.1f} s: {sense} orbit of"
                        f" {o.radius_m:.0f} m about ({o.centre[0]:.0f}, {o.centre[1]:.0f})")
                text += (f", left at ({o.fix[0]:.0f}, {o.fix[1]:.0f})" if o.fix is not None else
                         ", centred on the hold point and left at the stamp (no orbit through it fits)")
                if o.reduced:
                    text += f" (radius cut from {self.values['hold_radius_m']:g} m to fit)"
                self.get_logger().info(text)
            else:
                text = "guidance and odometry fresh: tracking"
                self.get_logger().info(text)
            self.mode, self.reason = mode, text
            self._publish_status(text)
        msg = command_to_msg(ControlCommand(now, self.ctl.model.control_names, self.u, u_dot))
        self.pub_cmd.publish(msg)
        return msg

    def _publish_status(self, message: str, level: int | None = None) -> None:
        lvl = (1 if self.mode not in ("tracking", "hold") else 0) if level is None else level
        values = {"mode": self.mode, "u": np.array2string(self.u, precision=4), "law": self.values["law"],
                  "wind_compensation": self.values["wind_compensation"], "wind_templates": len(self.wind.templates)}
        if self.mode == "hold" and self.hold is not None and self.guidance is not None:
            values.update(hold_until_s=self.guidance.valid_from_s, hold_radius_m=self.hold.radius_m,
                          hold_centre_x=float(self.hold.centre[0]), hold_centre_y=float(self.hold.centre[1]))
            if self.hold.fix is not None:
                values.update(hold_fix_x=float(self.hold.fix[0]), hold_fix_y=float(self.hold.fix[1]))
        self.pub_status.publish(status_msg(self._now(), "controller", lvl, message, values))


def main(args: list[str] | None = None) -> None:
    """Run the controller until Ctrl-C."""
    run_node(ControllerNode, args, name="controller_node")


if __name__ == "__main__":
    main()
