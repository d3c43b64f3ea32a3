"""Vehicle state and control command types shared by the controller, simulator and bridges.

ROS-free. Conventions (REP-103/105): world frame ``map`` is ENU, the body frame
``base_link`` is FLU (x forward, y left, z up). ``orientation_xyzw`` is the unit
quaternion of the rotation ``map -> base_link`` (a body vector ``b`` is ``R @ b`` in
``map``). For a point-mass vehicle the attitude is built from the flight-path angles
(see :func:`attitude_quaternion` and ``docs/vehicle.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "FIXED_WING_CONTROLS",
    "SPHERICAL_CONTROLS",
    "ControlCommand",
    "VehicleOdometry",
    "attitude_quaternion",
    "quaternion_to_euler",
]

#: Fixed-wing control names in wire order (DESIGN.md 5): thrust (N), angle of attack (rad), bank (rad).
FIXED_WING_CONTROLS: tuple[str, ...] = ("thrust", "angle_of_attack", "bank_angle")
#: The six redundant inputs of the spherical system (eq. 22).
SPHERICAL_CONTROLS: tuple[str, ...] = ("u1", "u2", "u3", "u4", "u5", "u6")


def _vector(name: str, value: Any, n: int) -> np.ndarray:
    # a read-only copy; the ndarray methods, not np.all/np.linalg: this runs several times per message decoded
    arr = np.array(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} elements, got shape {np.shape(value)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class VehicleOdometry:
    """Vehicle state as the simulator (or an autopilot) reports it.

    Parameters
    ----------
    stamp_s : float
        Time of the state, s (sim time when sim time is on).
    position : ndarray (3,)
        Position in ``map`` (ENU), m.
    velocity : ndarray (3,)
        Ground velocity in ``map`` (ENU), m/s (air velocity plus wind, eq. 4 with Psi).
    orientation_xyzw : ndarray (4,)
        Unit quaternion ``map -> base_link`` (ENU/FLU), x, y, z, w. Normalised here.
    angular_velocity : ndarray (3,)
        Body rates in ``base_link`` (FLU), rad/s.
    airspeed_mps : float or None
        True airspeed if known (not carried by nav_msgs/Odometry, so None after a decode).
    """

    stamp_s: float
    position: np.ndarray
    velocity: np.ndarray
    orientation_xyzw: np.ndarray
    angular_velocity: np.ndarray
    airspeed_mps: float | None = None

    def __post_init__(self) -> None:
        if not np.isfinite(self.stamp_s):
            raise ValueError(f"stamp_s must be finite, got {self.stamp_s}")
        object.__setattr__(self, "stamp_s", float(self.stamp_s))
        object.__setattr__(self, "position", _vector("position", self.position, 3))
        object.__setattr__(self, "velocity", _vector("velocity", self.velocity, 3))
        object.__setattr__(self, "angular_velocity", _vector("angular_velocity", self.angular_velocity, 3))
        q = _vector("orientation_xyzw", self.orientation_xyzw, 4)
        norm = math.sqrt(float(q @ q))
        if norm < 1e-9:
            raise ValueError(f"orientation_xyzw must be a non-zero quaternion, got {q.tolist()}")
        q = q / norm
        q.flags.writeable = False
        object.__setattr__(self, "orientation_xyzw", q)
        if self.airspeed_mps is not None:
            a = float(self.airspeed_mps)
            if not (np.isfinite(a) and a >= 0.0):
                raise ValueError(f"airspeed_mps must be finite and >= 0, got {self.airspeed_mps}")
            object.__setattr__(self, "airspeed_mps", a)

    @property
    def yaw_rad(self) -> float:
        """Heading of the body x axis, ENU (from +x/east, counter-clockwise), rad."""
        return quaternion_to_euler(self.orientation_xyzw)[2]


@dataclass(frozen=True, eq=False)
class ControlCommand:
    """Bounded controls and their rates (the hyper-state u and u-dot of eq. 15).

    Parameters
    ----------
    stamp_s : float
        Time of the command, s.
    names : tuple of str
        Control names, e.g. :data:`FIXED_WING_CONTROLS`; unique.
    values : ndarray (m,)
        Control values in their units (N, rad, ...).
    rates : ndarray (m,)
        Their time derivatives (per s).
    """

    stamp_s: float
    names: tuple[str, ...]
    values: np.ndarray
    rates: np.ndarray

    def __post_init__(self) -> None:
        if not np.isfinite(self.stamp_s):
            raise ValueError(f"stamp_s must be finite, got {self.stamp_s}")
        names = tuple(str(n) for n in self.names)
        if not names or len(set(names)) != len(names):
            raise ValueError(f"names must be non-empty and unique, got {names}")
        object.__setattr__(self, "stamp_s", float(self.stamp_s))
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "values", _vector("values", self.values, len(names)))
        object.__setattr__(self, "rates", _vector("rates", self.rates, len(names)))


def attitude_quaternion(yaw_rad: float, pitch_up_rad: float, roll_right_down_rad: float) -> np.ndarray:
    """Quaternion ``map -> base_link`` (ENU/FLU) from aviation-style angles.

    ``R = Rz(yaw) @ Ry(-pitch_up) @ Rx(roll)``: yaw is the ENU heading (from +x,
    counter-clockwise); a nose-UP pitch turns the FLU forward axis toward +z, which
    is a NEGATIVE rotation about the body +y (left) axis; a right-wing-down roll is a
    positive rotation about the forward axis (the same sign in FRD and FLU).

    Returns
    -------
    ndarray (4,)
        x, y, z, w.
    """
    hy, hp, hr = 0.5 * yaw_rad, -0.5 * pitch_up_rad, 0.5 * roll_right_down_rad
    cy, sy, cp, sp, cr, sr = np.cos(hy), np.sin(hy), np.cos(hp), np.sin(hp), np.cos(hr), np.sin(hr)
    return np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])


def quaternion_to_euler(q_xyzw: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`attitude_quaternion`: (roll_right_down, pitch_up, yaw), rad."""
    x, y, z, w = (float(c) for c in np.asarray(q_xyzw, dtype=np.float64))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch_flu = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return float(roll), float(-pitch_flu), float(yaw)
