"""Mode ``offboard``: the bridge is a companion computer; ``uav/cmd`` to setpoints, the autopilot's state back.

ROS-free. :class:`SetpointStream` produces SET_ATTITUDE_TARGET from the latest fresh
``uav/cmd`` (nothing while it is stale); :class:`AutopilotOdometry` assembles ``uav/odom``
and the vehicle's latest :class:`GeodeticFix` from the autopilot's telemetry. What the
bridge does when ``uav/cmd`` stops is :mod:`hpf_controller.mavlink.loss`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hpf_controller import frames
from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand, VehicleOdometry

from .messages import ATTITUDE_ONLY_TYPE_MASK, attitude_target_from_command, mavlink

__all__ = ["AutopilotOdometry", "GeodeticFix", "SetpointStream"]


class SetpointStream:
    """SET_ATTITUDE_TARGET producer for mode ``offboard``; stops while ``uav/cmd`` is stale.

    A command is stale ``cmd_timeout_s`` after it was received (monotonic receive
    time, so sim time and clock offsets do not matter). While stale, or before an
    attitude is known (the yaw to hold), nothing is sent; what the vehicle does then is
    :class:`CommandLoss`'s business (a hold at the current position after
    ``cmd_loss_timeout_s``) or the autopilot's own offboard-loss failsafe (PX4 leaves
    OFFBOARD after COM_OF_LOSS_T without setpoints). ``events`` collects one line per
    change of state for the node to log.
    """

    def __init__(self, *, max_thrust_n: float, cmd_timeout_s: float, target: Callable[[], tuple[int, int]],
                 uptime_ms: Callable[[], int]):
        if not (math.isfinite(max_thrust_n) and max_thrust_n > 0.0):
            raise ValueError(f"max_thrust_n must be > 0, got {max_thrust_n}")
        if not (math.isfinite(cmd_timeout_s) and cmd_timeout_s > 0.0):
            raise ValueError(f"cmd_timeout_s must be > 0, got {cmd_timeout_s}")
        self.max_thrust_n = max_thrust_n
        self.cmd_timeout_s = cmd_timeout_s
        self._target = target
        self._uptime_ms = uptime_ms
        self._lock = threading.Lock()
        self._cmd: ControlCommand | None = None
        self._cmd_at = -math.inf
        self._odom: VehicleOdometry | None = None
        self._state = "waiting for uav/cmd"
        self.events: list[str] = []
        self.sent = 0

    def update_command(self, cmd: ControlCommand, now_s: float) -> None:
        """Latest ``uav/cmd`` (validated here: raises ValueError if not fixed-wing) and its receive time."""
        missing = [n for n in FIXED_WING_CONTROLS if n not in cmd.names]
        if missing:
            raise ValueError(f"uav/cmd lacks fixed-wing controls {missing}; got names {list(cmd.names)}")
        with self._lock:
            self._cmd, self._cmd_at = cmd, now_s

    def update_odometry(self, odom: VehicleOdometry) -> None:
        """Latest vehicle state from the autopilot (heading to hold, flight-path angle)."""
        with self._lock:
            self._odom = odom

    @property
    def state(self) -> str:
        """``sending``, ``stale``, ``waiting for uav/cmd`` or ``waiting for the autopilot's attitude``."""
        with self._lock:
            return self._state

    def _set_state(self, state: str, line: str) -> None:
        if state != self._state:
            self._state = state
            self.events.append(line)

    def __call__(self, now_s: float) -> list[Any]:
        """The setpoint due now, or nothing."""
        with self._lock:
            cmd, odom, age = self._cmd, self._odom, now_s - self._cmd_at
            if cmd is None:
                return []
            if age > self.cmd_timeout_s:
                self._set_state("stale", f"uav/cmd stale ({age:.2f} s > {self.cmd_timeout_s:.2f} s): "
                                "stopped sending SET_ATTITUDE_TARGET")
                return []
            if odom is None:
                self._set_state("waiting for the autopilot's attitude",
                                "no attitude from the autopilot yet: holding SET_ATTITUDE_TARGET back")
                return []
            self._set_state("sending", "sending SET_ATTITUDE_TARGET from uav/cmd")
        q, thrust = attitude_target_from_command(cmd, odom, max_thrust_n=self.max_thrust_n)
        ts, tc = self._target()
        self.sent += 1
        return [mavlink.MAVLink_set_attitude_target_message(
            self._uptime_ms(), ts, tc, ATTITUDE_ONLY_TYPE_MASK, [float(c) for c in q], 0.0, 0.0, 0.0, thrust)]


@dataclass(frozen=True)
class GeodeticFix:
    """A position on WGS-84: latitude and longitude in degrees, altitude in m AMSL, where it came from, its age in s."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    source: str
    age_s: float


class AutopilotOdometry:
    """Assembles ``uav/odom`` from an autopilot's LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT (and VFR_HUD).

    NED/FRD -> ENU/FLU as MAVROS does. A state is produced on every LOCAL_POSITION_NED
    once an ATTITUDE is known. GLOBAL_POSITION_INT is the fallback position (through
    the home tangent plane) while no LOCAL_POSITION_NED came for ``local_timeout_s``,
    e.g. an autopilot without a local origin. VFR_HUD gives the airspeed.
    :meth:`position` is the vehicle's latest position on WGS-84 (the hold point of a
    command loss). Fed and read by the link's worker thread.
    """

    def __init__(self, home: frames.LocalTangentPlane, local_timeout_s: float = 1.0):
        self.home = home
        self.local_timeout_s = local_timeout_s
        self._attitude: tuple[np.ndarray, np.ndarray] | None = None
        self._airspeed: float | None = None
        self._local_at = -math.inf
        self._local_enu: np.ndarray | None = None
        self._global: tuple[float, float, float] | None = None
        self._global_at = -math.inf

    def update(self, msg: Any, stamp_s: float, now_s: float) -> VehicleOdometry | None:
        """Feed one message; returns a new state when this message completes one."""
        mtype = msg.get_type()
        if mtype == "ATTITUDE":
            q_ned = frames.quaternion_from_euler(msg.roll, msg.pitch, msg.yaw)
            q_enu = frames.orientation_ned_frd_to_enu_flu(q_ned)
            w_flu = frames.frd_to_flu([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
            self._attitude = (q_enu, w_flu)
            return None
        if mtype == "VFR_HUD":
            self._airspeed = float(msg.airspeed) if math.isfinite(msg.airspeed) and msg.airspeed >= 0 else None
            return None
        if mtype == "LOCAL_POSITION_NED":
            self._local_at, self._local_enu = now_s, frames.ned_to_enu([msg.x, msg.y, msg.z])
            if self._attitude is None:
                return None
            pos, vel = self._local_enu, frames.ned_to_enu([msg.vx, msg.vy, msg.vz])
        elif mtype == "GLOBAL_POSITION_INT":
            self._global, self._global_at = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3), now_s
            if self._attitude is None or now_s - self._local_at <= self.local_timeout_s:
                return None
            pos = self.home.geodetic_to_enu(list(self._global))
            vel = frames.ned_to_enu([msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01])
        else:
            return None
        q, w = self._attitude
        return VehicleOdometry(stamp_s, pos, vel, q, w, self._airspeed)

    def position(self, now_s: float) -> GeodeticFix | None:
        """The latest position: GLOBAL_POSITION_INT while it is fresh, else the newer of it and the local one.

        GLOBAL_POSITION_INT is the autopilot's own fix (no assumption about its local origin);
        it counts as fresh for ``local_timeout_s``. After that the newer of the two wins, a
        LOCAL_POSITION_NED through the home tangent plane. None before either came.
        """
        global_age, local_age = now_s - self._global_at, now_s - self._local_at
        if self._global is not None and (global_age <= self.local_timeout_s or global_age <= local_age):
            return GeodeticFix(*self._global, "GLOBAL_POSITION_INT", global_age)
        if self._local_enu is None:
            return None
        lat, lon, alt = (float(v) for v in self.home.enu_to_geodetic(self._local_enu))
        return GeodeticFix(lat, lon, alt, "LOCAL_POSITION_NED via the home point", local_age)
