"""controller_node: the hyper-state law (eq. 15-18) following the planner's guidance, as a ROS 2 node.

ROS glue around :class:`~hpf_controller.flight_modes.FlightModes` (tracking, the hold of a planned wait, the
failsafe loiter, the deterministic lockstep's answers: see that module). Subscribes ``hpf/guidance``,
``uav/odom``, ``drift/templates``, ``map``, ``map_3d`` (3-D voxels: the failsafe loiter's fence at the vehicle's
altitude without a 2-D map), ``hpf/heartbeat`` (the planner's liveness) and, in the lockstep,
``hpf/status`` (its acknowledgements). Publishes ``uav/cmd`` (JointState: bounded controls and their rates)
every ``1 / rate_hz`` of node time (sim time with ``use_sim_time``; in the lockstep one per odometry),
``uav/controller_status`` (diagnostics, 1 Hz and at each change) and ``uav/controller_heartbeat``.
"""

from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from drift_forecast.codec import (
    heartbeat_from_msg,
    heartbeat_to_msg,
)
from hpf_common.liveness import HEARTBEAT_PERIOD_S, Beat, new_instance_id
from hpf_common.ros.node import ManagedNode, core_property, run_node
from hpf_common.ros.params import declare_parameters
from hpf_common.ros.qos import lockstep_qos, qos
from hpf_planner.codec import guidance_digest, guidance_from_msg, lockstep_from_values, status_from_msg
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState, PointCloud2

from .codec import command_to_cdr, odometry_from_msg, status_msg
from .flight_modes import FlightConfig, FlightModes
from .parameters import controller_from_values, options_from_values
from .reporting import ros_say
from .state import ControlCommand
from .world_inputs import WorldInputs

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
    "max_flight_path_angle_rad": (0.26, "fixed-wing on a 3-D guidance: the demanded flight-path angle is clipped to "
                                  "+- this (and the climb rate to max_climb_rate_mps), rad", (0.01, 1.5)),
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
                          "from obstacles and the map edge, m (the planner's inflation_radius_m)", (0.0, 1e4)),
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


class ControllerNode(WorldInputs, ManagedNode):
    """Publishes bounded controls at a fixed rate; loiters when its inputs go stale (a managed node)."""

    mode, reason, u, loiter_u, ctl = map(core_property, ("mode", "reason", "u", "loiter_u", "ctl"))
    guidance, guidance_id, planner = map(core_property, ("guidance", "guidance_id", "planner"))
    hold, held, _hold_note = map(core_property, ("hold", "held", "hold_note"))

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("controller_node", **kwargs)
        self.values = declare_parameters(self, PARAMS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.start_managed()

    def configure_node(self) -> None:
        """Validate the parameters (the model must trim its loiter), make the core, topics and timers."""
        v = self.values
        lockstep = bool(v["lockstep"])
        timeout = float(v["lockstep_planner_timeout_s" if lockstep else "planner_timeout_s"])
        self._steady = time.monotonic  # the liveness clock (a test replaces it)
        self.core = FlightModes(controller_from_values(v), options_from_values(FlightConfig, v), lockstep=lockstep,
                                planner_timeout_s=timeout, wall_s=self._steady(),
                                guidance_publishers=lambda: self.count_publishers("hpf/guidance"),
                                say=ros_say(self.get_logger()), report=self._publish_status)
        # lockstep: a reader outside the barrier (a recorder) must not lose commands the writer dropped unacknowledged
        self.pub_cmd = self.create_publisher(JointState, "uav/cmd",
                                             lockstep_qos("uav/cmd") if lockstep else qos("uav/cmd"))
        self.pub_status = self.create_publisher(DiagnosticArray, "uav/controller_status", qos("uav/controller_status"))
        self.create_subscription(PointCloud2, "hpf/guidance", self._on_guidance, qos("hpf/guidance"))
        self.create_subscription(Odometry, "uav/odom", self._on_odom, qos("uav/odom"), raw=True)  # bytes: cdr
        self.subscribe_world()
        if lockstep:
            self.create_subscription(DiagnosticArray, "hpf/status", self._on_planner_status, qos("hpf/status"))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.core.planner is not None:
            self.create_subscription(DiagnosticStatus, "hpf/heartbeat", self._on_planner_beat, qos("hpf/heartbeat"))
            self.create_timer(min(0.05, timeout / 4), self._check_planner, clock=steady)
        self.instance = new_instance_id()
        self._beats = 0
        self.pub_heartbeat = self.create_publisher(DiagnosticStatus, "uav/controller_heartbeat",
                                                   qos("uav/controller_heartbeat"))
        self.create_timer(float(v["heartbeat_period_s"]), self._heartbeat, clock=steady)
        if not lockstep:  # the lockstep answers each odometry; the rate timer would fire for nothing every step
            self.create_timer(1.0 / v["rate_hz"], self._on_tick)
        self.create_timer(1.0, lambda: self.core.report_status(self.core.reason))

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        values = dict(self.values)
        values.update({p.name: p.value for p in params if p.name in PARAMS})
        if values["model"] != self.values["model"] or values["rate_hz"] != self.values["rate_hz"]:
            return SetParametersResult(successful=False, reason="model and rate_hz are fixed at start")
        try:
            ctl = controller_from_values(values)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = values
        if self.lifecycle_state in ("inactive", "active"):
            self.core.reconfigure(ctl, options_from_values(FlightConfig, values))
        return SetParametersResult(successful=True)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _send(self, cmd: ControlCommand | None) -> None:
        if cmd is not None:
            self.pub_cmd.publish(command_to_cdr(cmd))

    def _answer(self) -> None:
        """Deterministic lockstep: every input but the map may complete the answer to the current odometry."""
        if self.core.lockstep:
            self._send(self.core.lockstep_answer(self._steady()))

    def _reject(self, what: str, exc: Exception) -> None:
        self.get_logger().error(f"rejected {what}: {exc}", throttle_duration_sec=5.0)
        self.core.report_status(f"rejected {what}: {exc}", level=1)

    def _publish_status(self, message: str, level: int, values: dict[str, object]) -> None:
        self.pub_status.publish(status_msg(self._now(), "controller", level, message, values))

    def _on_guidance(self, msg: PointCloud2) -> None:
        try:
            field, digest = guidance_from_msg(msg, frame_id=self.values["frame_id"]), guidance_digest(msg)
        except ValueError as exc:
            self._reject("guidance", exc)
            return
        self.core.on_guidance(field, digest, self._now(), self._steady())
        self._answer()

    def _on_planner_status(self, msg: DiagnosticArray) -> None:
        """Deterministic lockstep: the planner's latest acknowledgement (statuses without one are skipped)."""
        try:
            ack = lockstep_from_values(status_from_msg(msg)[2])
        except (IndexError, AttributeError):
            return
        if self.core.on_planner_ack(ack):
            self._answer()

    def _heartbeat(self) -> None:
        self._beats += 1
        self.pub_heartbeat.publish(heartbeat_to_msg(Beat("controller_node", self.instance, self.mode, self._beats)))

    def _on_planner_beat(self, msg: DiagnosticStatus) -> None:
        try:
            beat = heartbeat_from_msg(msg)
        except ValueError as exc:
            self._reject("planner heartbeat", exc)
            return
        if self.core.on_planner_beat(beat, self._steady()):
            self._answer()

    def _check_planner(self) -> None:
        """Steady-clock check: a lost planner is noticed within planner_timeout_s even while sim time stands still."""
        self._send(self.core.check_planner(self._now(), self._steady()))

    def _on_odom(self, msg: bytes) -> None:
        try:
            odom = odometry_from_msg(msg, frame_id=self.values["frame_id"])
        except ValueError as exc:
            self._reject("odometry", exc)
            return
        self.core.on_odometry(odom, self._now())
        self._answer()

    def after_template(self) -> None:
        """A template may complete the lockstep answer."""
        self._answer()

    def _on_tick(self) -> None:
        self._send(self.core.tick(self._now(), self._steady()))

    def _hold_ahead(self) -> float:
        """The hold decision at the inputs held (in-process tests; with the options as ``values`` has them now)."""
        self.core.config = options_from_values(FlightConfig, self.values)
        return self.core.hold_ahead()


def main(args: list[str] | None = None) -> None:
    """Run the controller until Ctrl-C."""
    run_node(ControllerNode, args, name="controller_node")


if __name__ == "__main__":
    main()
