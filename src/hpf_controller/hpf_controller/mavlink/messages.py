"""MAVLink common-dialect messages of the bridge: encoders and decoders between them and the core types.

ROS-free (numpy, pymavlink, stdlib), stateless. The vehicle state as a ground station
sees it (:func:`encode_vehicle`), a fixed-wing ``uav/cmd`` as an attitude setpoint
(:func:`attitude_target_from_command`, :func:`decode_attitude_target`), the autopilot's
flight mode read from its HEARTBEAT (:func:`autopilot_mode`), the heartbeats and replies
the bridge sends, and the PX4 mode numbers they use. Frames follow MAVROS (see
:mod:`hpf_controller.frames` and ``docs/mavlink.md``).

``mavlink`` is pymavlink's MAVLink 2 common dialect, imported directly (no environment
variable is read or set here; :func:`hpf_controller.mavlink.link.open_connection` selects
MAVLink 2 for the connections it opens).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from hpf_controller import frames
from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand, VehicleOdometry

__all__ = [
    "ATTITUDE_ONLY_TYPE_MASK",
    "PX4_CUSTOM_MAIN_MODE_AUTO",
    "PX4_CUSTOM_MAIN_MODE_OFFBOARD",
    "PX4_CUSTOM_SUB_MODE_AUTO_LOITER",
    "PX4_OFFBOARD_MODE_PARAMS",
    "SIM_SENSORS",
    "attitude_target_from_command",
    "autopilot_mode",
    "companion_heartbeat",
    "control_value",
    "decode_attitude_target",
    "encode_vehicle",
    "mavlink",
    "result_name",
]

#: PX4's custom main mode number for OFFBOARD (px4_custom_mode.h), sent in MAV_CMD_DO_SET_MODE param2.
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
#: MAV_CMD_DO_SET_MODE params 1-2 that select PX4's OFFBOARD (the set_offboard service and the resume alike).
PX4_OFFBOARD_MODE_PARAMS = (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_CUSTOM_MAIN_MODE_OFFBOARD))
#: PX4 custom mode of Hold (px4_custom_mode.h: main mode AUTO 4, sub-mode LOITER 3).
PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LOITER = 4, 3
#: ArduPilot's GUIDED mode number is 15 for these MAV_TYPEs (FIXED_WING 1, GROUND_ROVER 10, SURFACE_BOAT 11, the
#: VTOL types 19-25: ArduPlane, QuadPlane, Rover) and 4 for the others (ArduCopter).
_ARDUPILOT_GUIDED_15_TYPES = frozenset({1, 10, 11, *range(19, 26)})
#: SET_ATTITUDE_TARGET type_mask: use the quaternion and thrust, ignore the three body rates.
ATTITUDE_ONLY_TYPE_MASK = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
#: The sensors a simulated vehicle claims in SYS_STATUS (present, enabled and healthy).
SIM_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
)


def result_name(result: int | None) -> str:
    """Name of a MAV_RESULT value (``MAV_RESULT_DENIED``), or ``no ACK``."""
    if result is None:
        return "no ACK"
    entry = mavlink.enums["MAV_RESULT"].get(int(result))
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def control_value(cmd: ControlCommand | None, name: str) -> float | None:
    """The value of control ``name`` in ``cmd``, or None (no command, or no such control)."""
    if cmd is None or name not in cmd.names:
        return None
    return float(cmd.values[cmd.names.index(name)])


def companion_heartbeat(now_s: float = 0.0) -> list[Any]:
    """The offboard bridge's HEARTBEAT: an active onboard controller, not an autopilot (as MAVROS sends)."""
    return [mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                              mavlink.MAV_STATE_ACTIVE, 3)]


def autopilot_mode(heartbeat: Any) -> str:
    """Who flies, by an autopilot's HEARTBEAT: ``offboard``, ``guided``, ``hold``, ``other`` or ``unknown``.

    PX4 (``custom_mode`` = main mode << 16 | sub-mode << 24): ``offboard`` in OFFBOARD,
    ``hold`` in AUTO.LOITER (Hold), ``other`` in any other mode. ArduPilot: ``guided`` in
    GUIDED (it flies attitude targets and the DO_REPOSITION hold alike), ``other`` else.
    Any other autopilot: ``unknown``.
    """
    if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_PX4:
        main, sub = (heartbeat.custom_mode >> 16) & 0xFF, (heartbeat.custom_mode >> 24) & 0xFF
        if main == PX4_CUSTOM_MAIN_MODE_OFFBOARD:
            return "offboard"
        return "hold" if (main, sub) == (PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LOITER) else "other"
    if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        guided = 15 if heartbeat.type in _ARDUPILOT_GUIDED_15_TYPES else 4
        return "guided" if heartbeat.custom_mode == guided else "other"
    return "unknown"


def encode_vehicle(odom: VehicleOdometry, home: frames.LocalTangentPlane, time_boot_ms: int,
                   throttle_percent: int) -> list[Any]:
    """ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT and VFR_HUD of a vehicle state (ENU/FLU -> NED/FRD).

    VFR_HUD ``airspeed`` is ``odom.airspeed_mps`` or, when unknown, the ground speed;
    ``heading`` is the NED yaw in whole degrees 0..359; ``alt`` is AMSL.
    """
    q_ned = frames.orientation_enu_flu_to_ned_frd(odom.orientation_xyzw)
    roll, pitch, yaw = (float(a) for a in frames.euler_from_quaternion(q_ned))
    rates = frames.flu_to_frd(odom.angular_velocity)
    pos = frames.enu_to_ned(odom.position)
    vel = frames.enu_to_ned(odom.velocity)
    lat, lon, alt = (float(a) for a in home.enu_to_geodetic(odom.position))
    heading_deg = math.degrees(yaw) % 360.0
    ground = float(math.hypot(vel[0], vel[1]))
    airspeed = odom.airspeed_mps if odom.airspeed_mps is not None else float(np.linalg.norm(vel))
    return [
        mavlink.MAVLink_attitude_message(time_boot_ms, roll, pitch, yaw, *(float(r) for r in rates)),
        mavlink.MAVLink_local_position_ned_message(time_boot_ms, *(float(v) for v in pos), *(float(v) for v in vel)),
        mavlink.MAVLink_global_position_int_message(
            time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round(float(odom.position[2]) * 1000.0)),
            *(int(max(-32768, min(32767, round(v * 100.0)))) for v in vel),
            int(round(heading_deg * 100.0)) % 36000,
        ),
        mavlink.MAVLink_vfr_hud_message(float(airspeed), ground, int(heading_deg) % 360, int(throttle_percent),
                                        alt, float(odom.velocity[2])),
    ]


def attitude_target_from_command(
    cmd: ControlCommand, odom: VehicleOdometry, *, max_thrust_n: float
) -> tuple[np.ndarray, float]:
    """The NED/FRD attitude quaternion (w, x, y, z) and normalised thrust of a fixed-wing ``uav/cmd``.

    The fixed-wing model (eq. 5 as :class:`~hpf_controller.models.FixedWingModel` writes it
    in ENU, ``psi' = -F_N sin(sigma) / (M v cos(gamma))``) takes the bank sigma as the
    aviation bank, right wing down positive, so that a positive bank turns RIGHT; that is
    exactly the FRD roll. So: ``roll = bank_angle``, ``pitch = gamma + angle_of_attack`` with the flight-path
    angle ``gamma = atan2(v_up, |v_horizontal|)`` of the (ground) velocity, and
    ``yaw = the current NED heading`` of the vehicle (held, not commanded). Thrust is
    ``clip(thrust / max_thrust_n, 0, 1)``.

    Raises
    ------
    ValueError
        If ``cmd`` lacks one of :data:`~hpf_controller.state.FIXED_WING_CONTROLS`.
    """
    missing = [n for n in FIXED_WING_CONTROLS if n not in cmd.names]
    if missing:
        raise ValueError(f"uav/cmd lacks fixed-wing controls {missing}; got names {list(cmd.names)}")
    thrust, alpha, bank = (control_value(cmd, n) for n in FIXED_WING_CONTROLS)
    assert thrust is not None and alpha is not None and bank is not None
    v = odom.velocity
    gamma = math.atan2(float(v[2]), math.hypot(float(v[0]), float(v[1]))) if np.linalg.norm(v) > 0.1 else 0.0
    q_ned = frames.orientation_enu_flu_to_ned_frd(odom.orientation_xyzw)
    yaw_ned = float(frames.euler_from_quaternion(q_ned)[2])
    q = frames.quaternion_from_euler(bank, gamma + alpha, yaw_ned)
    return frames.xyzw_to_wxyz(q), float(min(1.0, max(0.0, thrust / max_thrust_n)))


def decode_attitude_target(msg: Any) -> tuple[float, float, float, float]:
    """Roll, pitch, yaw (NED/FRD, rad) and thrust of a SET_ATTITUDE_TARGET (the inverse, for tests and logs)."""
    roll, pitch, yaw = frames.euler_from_quaternion(frames.wxyz_to_xyzw(list(msg.q)))
    return float(roll), float(pitch), float(yaw), float(msg.thrust)
