"""Mode ``gcs``: the bridge is the vehicle, and the simulated UAV a MAVLink fixed-wing to any ground station.

ROS-free. :class:`GcsTelemetry` makes the HEARTBEAT and the telemetry the link's worker
sends (thread-safe: the node updates it, the worker produces); :func:`gcs_replies`
answers what a ground station asks of a vehicle that has no commands.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hpf_controller import frames
from hpf_controller.state import ControlCommand, VehicleOdometry

from .messages import SIM_SENSORS, control_value, encode_vehicle, mavlink

__all__ = ["GcsTelemetry", "TelemetryConfig", "gcs_replies"]


@dataclass(frozen=True)
class TelemetryConfig:
    """What the bridge tells a ground station about the simulated vehicle (mode ``gcs``).

    Parameters
    ----------
    home : frames.LocalTangentPlane
        The ENU origin's latitude, longitude and altitude (GLOBAL_POSITION_INT).
    max_thrust_n : float
        Thrust that is 100 % throttle in VFR_HUD, N (> 0).
    odom_timeout_s : float
        Odometry older than this (receive time) makes the vehicle STANDBY and disarmed
        in HEARTBEAT, and stops the telemetry (> 0).
    """

    home: frames.LocalTangentPlane
    max_thrust_n: float = 20.0
    odom_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_thrust_n) and self.max_thrust_n > 0.0):
            raise ValueError(f"max_thrust_n must be > 0, got {self.max_thrust_n}")
        if not (math.isfinite(self.odom_timeout_s) and self.odom_timeout_s > 0.0):
            raise ValueError(f"odom_timeout_s must be > 0, got {self.odom_timeout_s}")


class GcsTelemetry:
    """The simulated UAV as a MAVLink fixed-wing vehicle: HEARTBEAT and telemetry producers.

    HEARTBEAT: MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_GENERIC (a real vehicle with no
    firmware-specific mode set: MAV_AUTOPILOT_INVALID would mark a non-flight
    component that ground stations do not show as a vehicle, and the PX4/ArduPilot
    ids would make them decode ``custom_mode`` as those firmwares' flight modes),
    ``base_mode`` = CUSTOM_MODE_ENABLED | GUIDED_ENABLED (| SAFETY_ARMED while
    odometry is fresh), ``custom_mode`` 0, ``system_status`` ACTIVE (STANDBY when stale).
    Telemetry: ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, SYS_STATUS.
    Thread-safe: the node updates, the link's worker produces.
    """

    def __init__(self, config: TelemetryConfig, uptime_ms: Callable[[], int]):
        self.config = config
        self._uptime_ms = uptime_ms
        self._lock = threading.Lock()
        self._odom: VehicleOdometry | None = None
        self._odom_at = -math.inf
        self._cmd: ControlCommand | None = None
        self.link_drop_rate = 0.0
        self.link_errors = 0

    def update_odometry(self, odom: VehicleOdometry, now_s: float) -> None:
        """Latest simulated odometry and its receive time (monotonic s)."""
        with self._lock:
            self._odom, self._odom_at = odom, now_s

    def update_command(self, cmd: ControlCommand) -> None:
        """Latest ``uav/cmd`` (for the VFR_HUD throttle)."""
        with self._lock:
            self._cmd = cmd

    def _fresh(self, now_s: float) -> VehicleOdometry | None:
        with self._lock:
            return self._odom if now_s - self._odom_at <= self.config.odom_timeout_s else None

    def heartbeat(self, now_s: float) -> list[Any]:
        """One HEARTBEAT (call at 1 Hz)."""
        flying = self._fresh(now_s) is not None
        base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if flying:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if flying else mavlink.MAV_STATE_STANDBY
        return [mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, base_mode, 0, status, 3)]

    def telemetry(self, now_s: float) -> list[Any]:
        """ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, SYS_STATUS; nothing while stale."""
        odom = self._fresh(now_s)
        with self._lock:
            cmd = self._cmd
        sys_status = mavlink.MAVLink_sys_status_message(
            SIM_SENSORS, SIM_SENSORS, SIM_SENSORS if odom is not None else 0, 0, 0xFFFF, -1, -1,
            int(min(10000, max(0, round(self.link_drop_rate * 10000)))), int(min(0xFFFF, self.link_errors)),
            0, 0, 0, 0,
        )
        if odom is None:
            return [sys_status]
        thrust = control_value(cmd, "thrust")
        throttle = 0 if thrust is None else int(round(min(100.0, max(0.0, 100.0 * thrust / self.config.max_thrust_n))))
        return [*encode_vehicle(odom, self.config.home, self._uptime_ms(), throttle), sys_status]


def gcs_replies(msg: Any, own: tuple[int, int]) -> list[Any]:
    """Answers of the simulated vehicle to a ground station: COMMAND_LONG/INT addressed to us -> UNSUPPORTED.

    The bridge has no commands, parameters or missions; acknowledging stops a ground
    station from retrying (e.g. QGroundControl's MAV_CMD_REQUEST_MESSAGE).
    """
    if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and msg.target_system in (0, own[0]) and \
            msg.target_component in (0, own[1]):
        return [mavlink.MAVLink_command_ack_message(msg.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0,
                                                    msg.get_srcSystem(), msg.get_srcComponent())]
    return []
