"""mavlink_bridge_node: the simulated UAV for a ground station (``gcs``), or ``uav/cmd`` to an autopilot (``offboard``).

Thin: parameters -> :class:`~hpf_controller.mavlink.BridgeConfig` -> a
:class:`~hpf_controller.mavlink.MavlinkLink` whose worker thread does all MAVLink
I/O. ROS callbacks only hand data over (thread-safe setters); what the worker produces
for ROS (``uav/odom`` in offboard, log lines) comes back through a guard condition, so
a blocked socket never stalls the executor. See ``docs/mavlink.md``.

Topics: subscribes ``uav/odom`` (gcs) and ``uav/cmd`` (both); publishes ``uav/odom``
(offboard) and ``mavlink/status`` (diagnostic_msgs/DiagnosticArray, 1 Hz and on every
link change). Services (offboard): ``mavlink/arm`` (std_srvs/SetBool: arm / disarm) and
``mavlink/set_offboard`` (std_srvs/Trigger), each answered with the autopilot's ACK.
Offboard command loss (:class:`~hpf_controller.mavlink.CommandLoss`): its hold and
OFFBOARD requests wait for their ACKs in a callback group of their own. MAVLink 2 signing
(``signing_key_file``, ``signing_link_id``): the key file is read and checked by the core
(:func:`~hpf_controller.mavlink.load_key_file`); a bad one ends the node with its reason.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hpf_common.ros.node import ManagedNode, run_node
from hpf_common.ros.params import Param, declare_parameters
from hpf_common.ros.qos import qos
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from . import codec
from . import mavlink as ml

#: Parameters changeable at run time; everything else is read-only (it shapes the connection).
DYNAMIC = ("max_thrust_n", "cmd_timeout_s", "odom_timeout_s", "command_timeout_s", "cmd_loss_timeout_s",
           "cmd_loss_action", "cmd_loss_loiter_radius_m", "resume_offboard")
_RANGES: dict[str, tuple[float, float]] = {
    "system_id": (-1, 255),
    "component_id": (-1, 255),
    "target_system": (-1, 255),
    "target_component": (-1, 255),
    "heartbeat_rate_hz": (0.1, 100.0),
    "telemetry_rate_hz": (0.1, 100.0),
    "setpoint_rate_hz": (10.0, 100.0),
    "home_latitude_deg": (-89.9, 89.9),
    "home_longitude_deg": (-180.0, 180.0),
    "max_thrust_n": (1e-3, 1e5),
    "cmd_loss_loiter_radius_m": (0.0, 1e4),
    "signing_link_id": (0, 255),
}
_TEXT = {
    "mode": "gcs (the bridge is the vehicle) | offboard (the bridge is a companion computer)",
    "connection": "pymavlink connection string ('' = udpout:127.0.0.1:14550 in gcs, udpin:0.0.0.0:14540 offboard)",
    "system_id": "our MAVLink system id (-1 = 1)",
    "component_id": "our component id (-1 = 1 autopilot in gcs, 191 onboard computer in offboard)",
    "target_system": "the peer's system id (-1 = any in gcs, 1 in offboard; 0 = any)",
    "target_component": "the peer's component id (-1 = any in gcs, 1 in offboard; 0 = any)",
    "heartbeat_rate_hz": "HEARTBEAT rate, Hz",
    "telemetry_rate_hz": "gcs: ATTITUDE/LOCAL_POSITION_NED/GLOBAL_POSITION_INT/VFR_HUD/SYS_STATUS rate, Hz",
    "setpoint_rate_hz": "offboard: SET_ATTITUDE_TARGET rate, Hz (>= 10; PX4 leaves offboard below 2 Hz)",
    "home_latitude_deg": "latitude of the map origin, deg WGS-84",
    "home_longitude_deg": "longitude of the map origin, deg WGS-84",
    "home_altitude_m": "altitude of the map origin, m AMSL",
    "max_thrust_n": "thrust that is 100 % throttle (gcs VFR_HUD) / 1.0 (offboard SET_ATTITUDE_TARGET), N",
    "link_timeout_s": "link down after this long without the peer's HEARTBEAT, s",
    "cmd_timeout_s": "offboard: stop setpoints when uav/cmd is older than this, s",
    "odom_timeout_s": "gcs: stale uav/odom -> STANDBY, disarmed, no telemetry, s",
    "command_timeout_s": "offboard: deadline for the COMMAND_ACK of arm / set_offboard / the loss hold, s",
    "cmd_loss_timeout_s": "offboard: uav/cmd older than this is a loss (>= cmd_timeout_s; PX4 COM_OF_LOSS_T), s",
    "cmd_loss_action": "offboard: on a loss, hold (DO_REPOSITION at the current position) | none (autopilot failsafe)",
    "cmd_loss_loiter_radius_m": "offboard: loiter radius of the loss hold, m (0 = the autopilot's default)",
    "resume_offboard": "offboard: re-request OFFBOARD when uav/cmd is back after a loss",
    "signing_key_file": "MAVLink 2 signing: absolute path of the key file (64 hex digits, mode 0600 or stricter;"
                        " '' = signing off)",
    "signing_link_id": "MAVLink 2 signing: our link id in every signature, 0..255",
}


#: The node's parameters: one per :class:`~hpf_controller.mavlink.BridgeConfig` field, its default the field's.
PARAMS: dict[str, Param] = {
    f.name: Param(getattr(ml.BridgeConfig(), f.name), _TEXT[f.name], _RANGES.get(f.name),
                  read_only=f.name not in DYNAMIC)
    for f in dataclasses.fields(ml.BridgeConfig)
}


class MavlinkBridgeNode(ManagedNode):
    """ROS side of the MAVLink bridge (a managed node).

    ``configure`` checks the parameters and the signing key file; ``activate`` opens the MAVLink link and
    ``deactivate`` closes it.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("mavlink_bridge_node", **kwargs)
        declare_parameters(self, PARAMS)
        self.add_on_set_parameters_callback(self._on_set)
        self.link: ml.MavlinkLink | None = None
        self.start_managed()

    def configure_node(self) -> None:
        """Validate the parameters (and the signing key file); make the topics, services and the MAVLink side."""
        self.cfg = self._config({})  # ValueError: configure fails with its reason (autostart: the node exits, 2)
        self._events: collections.deque[Any] = collections.deque(maxlen=256)
        self._wake = self.create_guard_condition(self._drain)
        self._status_pub = self.create_publisher(DiagnosticArray, "mavlink/status", qos("mavlink/status"))
        self._link_cfg = self.cfg.link()
        self.create_subscription(JointState, "uav/cmd", self._on_cmd, qos("uav/cmd"))
        self._bad_input = ""
        if self.cfg.mode == "gcs":
            self.telemetry = ml.GcsTelemetry(self.cfg.telemetry(), self._uptime_ms)
            self.create_subscription(Odometry, "uav/odom", self._on_odom, qos("uav/odom"))
        else:
            self.setpoints = ml.SetpointStream(max_thrust_n=self.cfg.max_thrust_n, cmd_timeout_s=self.cfg.cmd_timeout_s,
                                               target=lambda: self._live_link().target, uptime_ms=self._uptime_ms)
            self.assembler = ml.AutopilotOdometry(self.cfg.telemetry().home)
            self.loss = ml.CommandLoss(self.cfg.loss(), self.assembler.position)
            self._loss_work: collections.deque[ml.HoldRequest | ml.ResumeRequest] = collections.deque()
            # its own group: a hold waiting for its ACK blocks neither the topics nor the services
            self._loss_wake = self.create_guard_condition(self._on_loss_work, MutuallyExclusiveCallbackGroup())
            self._odom_pub = self.create_publisher(Odometry, "uav/odom", qos("uav/odom"))
            group = MutuallyExclusiveCallbackGroup()  # service waits must not block the other callbacks
            self.create_service(SetBool, "mavlink/arm", self._on_arm, callback_group=group)
            self.create_service(Trigger, "mavlink/set_offboard", self._on_set_offboard, callback_group=group)
        self.create_timer(1.0, self._publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        link_cfg = self._link_cfg
        signing = "off" if link_cfg.signing is None else f"on (link id {link_cfg.signing.link_id})"
        self.get_logger().info(
            f"mode {self.cfg.mode} on {link_cfg.connection} as {link_cfg.source_system}/{link_cfg.source_component},"
            f" peer {link_cfg.target_system or 'any'}/{link_cfg.target_component or 'any'}, signing {signing}")
        if link_cfg.signing is None and self.cfg.mode == "offboard":
            self.get_logger().warning(
                f"MAVLink signing is off: anyone who reaches {link_cfg.connection} can send this bridge telemetry and "
                "receive its setpoints (set signing_key_file; docs/mavlink.md)")

    def _make_link(self) -> ml.MavlinkLink:
        link = ml.MavlinkLink(self._link_cfg, on_message=self._on_mavlink, on_link_change=self._on_link_change,
                              on_event=self._on_link_event)
        if self.cfg.mode == "gcs":
            link.add_periodic(self.cfg.heartbeat_rate_hz, self.telemetry.heartbeat, "heartbeat")
            link.add_periodic(self.cfg.telemetry_rate_hz, self.telemetry.telemetry, "telemetry")
        else:
            link.add_periodic(self.cfg.heartbeat_rate_hz, ml.companion_heartbeat, "heartbeat")
            link.add_periodic(self.cfg.setpoint_rate_hz, self.setpoints, "setpoints")
            link.add_periodic(self.cfg.setpoint_rate_hz, self._watch_cmd, "command loss")
        return link

    def _live_link(self) -> ml.MavlinkLink:
        if self.link is None:
            raise RuntimeError("the MAVLink link is closed (the bridge is not active)")
        return self.link

    def _uptime_ms(self) -> int:
        return self.link.uptime_ms if self.link is not None else 0

    def activate_node(self) -> None:
        """Open the MAVLink link and start its worker."""
        self.link = self._make_link()
        self.link.start()

    def deactivate_node(self) -> None:
        """Close the link: no MAVLink traffic while inactive."""
        self.release_node()

    def release_node(self) -> None:
        """Stop the MAVLink worker."""
        if self.link is not None:
            self.link.close()
            self.link = None

    # -- parameters
    def _config(self, changes: dict[str, Any]) -> ml.BridgeConfig:
        names = [f.name for f in dataclasses.fields(ml.BridgeConfig)]
        values = {n: changes.get(n, self.get_parameter(n).value) for n in names}
        return ml.BridgeConfig(**values)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        try:
            cfg = self._config({p.name: p.value for p in params})
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self.lifecycle_state not in ("inactive", "active"):  # configure reads them
            return SetParametersResult(successful=True)
        self.cfg = cfg
        if cfg.mode == "gcs":
            self.telemetry.config = cfg.telemetry()
        else:
            self.setpoints.max_thrust_n, self.setpoints.cmd_timeout_s = cfg.max_thrust_n, cfg.cmd_timeout_s
            self.loss.config = cfg.loss()
        return SetParametersResult(successful=True)

    # -- ROS -> MAVLink (executor threads; setters only)
    def _on_odom(self, msg: Odometry) -> None:
        try:
            self.telemetry.update_odometry(codec.odometry_from_msg(msg), time.monotonic())
        except ValueError as exc:
            self._reject(f"ignoring uav/odom: {exc}")

    def _on_cmd(self, msg: JointState) -> None:
        try:
            cmd = codec.command_from_msg(msg)
            if self.cfg.mode == "gcs":
                self.telemetry.update_command(cmd)
            else:
                now = time.monotonic()
                self.setpoints.update_command(cmd, now)
                self.loss.update_command(now)
        except ValueError as exc:
            self._reject(f"ignoring uav/cmd: {exc}")

    def _reject(self, line: str) -> None:
        if line != self._bad_input:  # one line per distinct problem, not one per message
            self.get_logger().error(line)
        self._bad_input = line

    def _command(self, command: int, params: list[float], what: str) -> tuple[bool, str]:
        res = self._live_link().command_long(command, params, timeout_s=self.cfg.command_timeout_s)
        text = f"{what}: {res.message} after {res.attempts} attempt(s), {res.seconds:.2f} s"
        self._log(logging.INFO if res.accepted else logging.WARNING, text)
        return res.accepted, text

    def _log(self, level: int, text: str) -> None:
        # rclpy ties one severity to each call site, so each level logs from its own line.
        if level >= logging.ERROR:
            self.get_logger().error(text)
        elif level >= logging.WARNING:
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def _log_lines(self) -> bool:
        logged = bool(self.setpoints.events or self.loss.events)
        while self.setpoints.events:
            self.get_logger().info(self.setpoints.events.pop(0))
        while self.loss.events:
            self._log(*self.loss.events.pop(0))
        return logged

    def _on_arm(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        what = "arm" if request.data else "disarm"
        response.success, response.message = self._command(
            ml.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if request.data else 0.0], what)
        return response

    def _on_set_offboard(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._command(
            ml.mavlink.MAV_CMD_DO_SET_MODE,
            list(ml.PX4_OFFBOARD_MODE_PARAMS), "set OFFBOARD")
        return response

    # -- command loss: the worker polls, the loss group commands (and waits for the ACKs)
    def _watch_cmd(self, now_s: float) -> list[Any]:
        for request in self.loss.poll(now_s, streaming=self.setpoints.state == "sending"):
            self._loss_work.append(request)
            self._loss_wake.trigger()
        if self.setpoints.events or self.loss.events:
            self._events.append(("lines",))
            self._wake.trigger()
        return []

    def _on_loss_work(self) -> None:
        while self._loss_work:
            request = self._loss_work.popleft()
            if isinstance(request, ml.HoldRequest):
                res = ml.command_hold(self._live_link(), request, timeout_s=self.cfg.command_timeout_s)
                level, line = self.loss.hold_done(request, res)
            else:
                res = self._live_link().command_long(ml.mavlink.MAV_CMD_DO_SET_MODE, ml.PX4_OFFBOARD_MODE_PARAMS,
                                             timeout_s=self.cfg.command_timeout_s)
                level, line = self.loss.resume_done(request, res)
            self._events.append(("log", level, line))
            self._wake.trigger()

    # -- MAVLink -> ROS (worker thread: quick hand-over, then wake the executor)
    def _on_mavlink(self, msg: Any) -> None:
        if self.cfg.mode == "gcs":
            link = self.link
            if link is None:  # closed meanwhile
                return
            for reply in ml.gcs_replies(msg, (link.config.source_system, link.config.source_component)):
                link.send(reply)
            return
        if msg.get_type() == "HEARTBEAT":
            self.loss.update_heartbeat(msg)
        odom = self.assembler.update(msg, self.get_clock().now().nanoseconds * 1e-9, time.monotonic())
        if odom is not None:
            self.setpoints.update_odometry(odom)
            self._events.append(odom)
            self._wake.trigger()

    def _on_link_change(self, up: bool, status: ml.LinkStatus) -> None:
        self._events.append(("link", up, status))
        self._wake.trigger()

    def _on_link_event(self, line: str) -> None:
        self._events.append(line)
        self._wake.trigger()

    def _drain(self) -> None:
        while self._events:
            item = self._events.popleft()
            if isinstance(item, str):
                if item.startswith("cannot"):
                    self.get_logger().error(item)
                else:
                    self.get_logger().info(item)
                self._publish_status()
            elif isinstance(item, tuple) and item[0] in ("log", "lines"):
                logged = self._log_lines()  # first what led to it (a stale line before its loss line)
                if item[0] == "log":
                    if item[2]:
                        self._log(item[1], item[2])
                    self._publish_status()
                elif logged:
                    self._publish_status()
            elif isinstance(item, tuple):
                _, up, st = item
                if up:
                    self.get_logger().info(f"MAVLink link up: heartbeat from {st.peer_system}/{st.peer_component}")
                else:
                    self.get_logger().warning(
                        f"MAVLink link down: no heartbeat for {self._link_cfg.link_timeout_s:.1f} s")
                self._publish_status()
            else:
                self._odom_pub.publish(codec.odometry_to_msg(item))

    def _publish_status(self) -> None:
        if self.link is None:  # inactive: no link, and the publisher is off
            return
        if self.cfg.mode == "offboard":
            self._log_lines()
        st = self.link.status()
        if self.cfg.mode == "gcs":
            self.telemetry.link_drop_rate = st.seq_lost / max(1, st.seq_lost + st.rx_messages)
            self.telemetry.link_errors = st.dropped
        status = DiagnosticStatus(name="mavlink_bridge: link", hardware_id=self._link_cfg.connection)
        if not st.connected:
            status.level, status.message = DiagnosticStatus.ERROR, st.last_error or "connection not open yet"
        elif st.link_up:
            status.level, status.message = DiagnosticStatus.OK, f"link up to {st.peer_system}/{st.peer_component}"
        else:
            age = "never" if math.isinf(st.heartbeat_age_s) else f"{st.heartbeat_age_s:.1f} s ago"
            status.level, status.message = DiagnosticStatus.WARN, f"link down: last peer heartbeat {age}"
            if st.rx_unsigned + st.rx_bad_signature + st.rx_replayed:
                status.message += f" (dropped unsigned/wrongly signed/replayed: {st.rx_unsigned}/" \
                                  f"{st.rx_bad_signature}/{st.rx_replayed})"
        values = {"mode": self.cfg.mode, **st.as_dict(), "bad_input": self._bad_input}
        if self.cfg.mode == "offboard":
            values.update(setpoints=self.setpoints.state, setpoints_sent=self.setpoints.sent, **self.loss.status())
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._status_pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Run the bridge until Ctrl-C."""
    run_node(MavlinkBridgeNode, args, name="mavlink_bridge_node", threads=4)


if __name__ == "__main__":
    main()
