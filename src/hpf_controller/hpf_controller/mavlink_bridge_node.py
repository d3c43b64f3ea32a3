"""mavlink_bridge_node: the simulated UAV for a ground station (``gcs``), or ``uav/cmd`` to an autopilot (``offboard``).

Thin: parameters -> :class:`~hpf_controller.mavlink.BridgeConfig` -> a
:class:`~hpf_controller.mavlink.BridgeCore` (ROS-free) whose
:class:`~hpf_controller.mavlink.MavlinkLink` worker thread does all MAVLink I/O. ROS
callbacks only decode and hand data over (thread-safe setters); what the worker produces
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

import dataclasses
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from hpf_common.ros.node import ManagedNode, run_node
from hpf_common.ros.params import Param, declare_parameters, parameter_values
from hpf_common.ros.qos import qos
from hpf_common.ros.status import status_to_msg
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from . import codec
from . import mavlink as ml
from .mavlink.bridge import STATUS_NAME
from .reporting import ros_say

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
        self.core: ml.BridgeCore | None = None  # made by configure
        self.start_managed()

    @property
    def link(self) -> ml.MavlinkLink | None:
        """The open MAVLink link (None while inactive)."""
        return None if self.core is None else self.core.link

    def configure_node(self) -> None:
        """Validate the parameters (and the signing key file); make the core, the topics and the services."""
        cfg, reason = ml.config_change(parameter_values(self, PARAMS), {})
        if cfg is None:  # configure fails with its reason (autostart: the node exits, 2)
            raise ValueError(reason)
        say = ros_say(self.get_logger())
        self.core = core = ml.BridgeCore(
            cfg, say=say, report=self._publish_status,
            publish_odometry=lambda odom: self._odom_pub.publish(codec.odometry_to_msg(odom)),
            wake=lambda: self._wake.trigger(), loss_wake=lambda: self._loss_wake.trigger(),
            stamp_s=lambda: self.get_clock().now().nanoseconds * 1e-9)
        self._wake = self.create_guard_condition(core.drain)
        self._status_pub = self.create_publisher(DiagnosticArray, "mavlink/status", qos("mavlink/status"))
        self.create_subscription(JointState, "uav/cmd", self._on_cmd, qos("uav/cmd"))
        if cfg.mode == "gcs":
            self.create_subscription(Odometry, "uav/odom", self._on_odom, qos("uav/odom"))
        else:
            # its own group: a hold waiting for its ACK blocks neither the topics nor the services
            self._loss_wake = self.create_guard_condition(core.command_loss_work, MutuallyExclusiveCallbackGroup())
            self._odom_pub = self.create_publisher(Odometry, "uav/odom", qos("uav/odom"))
            group = MutuallyExclusiveCallbackGroup()  # service waits must not block the other callbacks
            self.create_service(SetBool, "mavlink/arm", self._on_arm, callback_group=group)
            self.create_service(Trigger, "mavlink/set_offboard", self._on_set_offboard, callback_group=group)
        self.create_timer(1.0, core.publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        for level, line in core.startup_lines():
            say(level, line)

    def activate_node(self) -> None:
        """Open the MAVLink link and start its worker."""
        self._live.open()

    def deactivate_node(self) -> None:
        """Close the link: no MAVLink traffic while inactive."""
        self.release_node()

    def release_node(self) -> None:
        """Stop the MAVLink worker."""
        if self.core is not None:
            self.core.close()

    @property
    def _live(self) -> ml.BridgeCore:
        assert self.core is not None, "the bridge core is made by configure"
        return self.core

    # -- parameters
    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        cfg, reason = ml.config_change(parameter_values(self, PARAMS), {p.name: p.value for p in params})
        if cfg is not None and self.core is not None and self.lifecycle_state in ("inactive", "active"):
            self.core.reconfigure(cfg)  # unconfigured: configure reads them
        return SetParametersResult(successful=cfg is not None, reason=reason)

    # -- ROS -> MAVLink (executor threads; decode, then the core's setters)
    def _on_odom(self, msg: Odometry) -> None:
        try:
            self._live.on_odometry(codec.odometry_from_msg(msg), time.monotonic())
        except ValueError as exc:
            self._live.reject(f"ignoring uav/odom: {exc}")

    def _on_cmd(self, msg: JointState) -> None:
        try:
            self._live.on_command(codec.command_from_msg(msg), time.monotonic())
        except ValueError as exc:
            self._live.reject(f"ignoring uav/cmd: {exc}")

    def _on_arm(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        response.success, response.message = self._live.command(
            ml.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if request.data else 0.0],
            "arm" if request.data else "disarm")
        return response

    def _on_set_offboard(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._live.command(
            ml.mavlink.MAV_CMD_DO_SET_MODE, list(ml.PX4_OFFBOARD_MODE_PARAMS), "set OFFBOARD")
        return response

    # -- core -> ROS
    def _publish_status(self, st: ml.BridgeStatus) -> None:
        msg = status_to_msg(st.level, st.message, st.values, name=STATUS_NAME, hardware_id=st.hardware_id,
                            float_digits=None)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._status_pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Run the bridge until Ctrl-C."""
    run_node(MavlinkBridgeNode, args, name="mavlink_bridge_node", threads=4)


if __name__ == "__main__":
    main()
