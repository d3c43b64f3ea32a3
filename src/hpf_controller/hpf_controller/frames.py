"""Frame conversions between ROS (ENU world, FLU body) and MAVLink/PX4 (NED world, FRD body).

The conventions are those of MAVROS (``mavros/src/lib/ftf_frame_conversions.cpp``) and
REP-103:

- world ENU (x east, y north, z up)  <->  world NED (x north, y east, z down):
  ``(n, e, d) = (y, x, -z)``; the map is its own inverse.
- body FLU (x forward, y left, z up, ``base_link``)  <->  body FRD (x forward, y right,
  z down, the "aircraft" frame): ``(f, r, d) = (x, -y, -z)``; its own inverse too.
- attitudes: ``R_ned_frd = R_ned<-enu @ R_enu_flu @ R_flu<-frd``. In Euler angles
  (intrinsic Z-Y-X, yaw-pitch-roll) that is ``roll_frd = roll_flu``,
  ``pitch_frd = -pitch_flu`` and ``yaw_ned = pi/2 - yaw_enu``: heading east is yaw 0 in
  ENU and yaw +90 degrees in NED, heading north is yaw +90 degrees in ENU and 0 in NED,
  and a nose-up attitude has a positive NED pitch (a negative ENU/FLU pitch).

Quaternions are ``(x, y, z, w)`` (ROS, scipy) unless a name says ``wxyz`` (MAVLink's
order in ATTITUDE_QUATERNION and SET_ATTITUDE_TARGET). Results are canonical (w >= 0).

Geodetic positions (GLOBAL_POSITION_INT) use :class:`LocalTangentPlane`, a documented
small-area approximation around a home point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

__all__ = [
    "LocalTangentPlane",
    "enu_to_ned",
    "ned_to_enu",
    "flu_to_frd",
    "frd_to_flu",
    "orientation_enu_flu_to_ned_frd",
    "orientation_ned_frd_to_enu_flu",
    "euler_from_quaternion",
    "quaternion_from_euler",
    "heading_enu_to_ned",
    "heading_ned_to_enu",
    "xyzw_to_wxyz",
    "wxyz_to_xyzw",
    "wrap_angle",
]

#: WGS-84 semi-major axis (m) and first eccentricity squared.
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3

#: Rotation taking ENU vector components to NED components (a reflection, det = -1).
NED_FROM_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: Rotation taking FRD body components to FLU components (a rotation by pi about x).
FLU_FROM_FRD = np.diag([1.0, -1.0, -1.0])


def _vectors(v: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape[-1:] != (3,):
        raise ValueError(f"{name} must have shape (..., 3), got {arr.shape}")
    return arr


def enu_to_ned(v: ArrayLike) -> NDArray[np.float64]:
    """World vector(s) from ENU to NED: ``(n, e, d) = (y, x, -z)``; shape (..., 3)."""
    arr = _vectors(v, "ENU vector")
    return np.stack([arr[..., 1], arr[..., 0], -arr[..., 2]], axis=-1)


def ned_to_enu(v: ArrayLike) -> NDArray[np.float64]:
    """World vector(s) from NED to ENU: ``(x, y, z) = (e, n, -d)``; shape (..., 3)."""
    arr = _vectors(v, "NED vector")
    return np.stack([arr[..., 1], arr[..., 0], -arr[..., 2]], axis=-1)


def flu_to_frd(v: ArrayLike) -> NDArray[np.float64]:
    """Body vector(s) (e.g. angular velocity) from FLU to FRD: ``(x, -y, -z)``."""
    arr = _vectors(v, "FLU vector")
    return arr * np.array([1.0, -1.0, -1.0])


def frd_to_flu(v: ArrayLike) -> NDArray[np.float64]:
    """Body vector(s) from FRD to FLU: ``(x, -y, -z)``."""
    arr = _vectors(v, "FRD vector")
    return arr * np.array([1.0, -1.0, -1.0])


def _quaternions(q: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape[-1:] != (4,):
        raise ValueError(f"{name} must have shape (..., 4), got {arr.shape}")
    norm = np.linalg.norm(arr, axis=-1)
    if not np.all(np.isfinite(arr)) or np.any(norm < 1e-9):
        raise ValueError(f"{name} must be finite and non-zero, got {arr.tolist()}")
    return arr / norm[..., None]


def _canonical(q: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.where(q[..., 3:4] < 0.0, -q, q)


def orientation_enu_flu_to_ned_frd(q_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Attitude of FLU in ENU (ROS ``map -> base_link``) as the attitude of FRD in NED.

    ``R_ned_frd = NED_FROM_ENU @ R_enu_flu @ FLU_FROM_FRD`` (MAVROS'
    ``transform_orientation_enu_ned`` composed with ``transform_orientation_baselink_aircraft``).

    Parameters
    ----------
    q_xyzw : array_like, shape (..., 4)
        Quaternion(s) (x, y, z, w); normalised here.

    Returns
    -------
    ndarray, shape (..., 4)
        Quaternion(s) (x, y, z, w) with w >= 0.
    """
    q = _quaternions(q_xyzw, "orientation")
    r = Rotation.from_quat(q.reshape(-1, 4)).as_matrix()
    out = NED_FROM_ENU @ r @ FLU_FROM_FRD
    return _canonical(Rotation.from_matrix(out).as_quat()).reshape(q.shape)


def orientation_ned_frd_to_enu_flu(q_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Attitude of FRD in NED as the attitude of FLU in ENU (inverse of the above)."""
    q = _quaternions(q_xyzw, "orientation")
    r = Rotation.from_quat(q.reshape(-1, 4)).as_matrix()
    out = NED_FROM_ENU @ r @ FLU_FROM_FRD  # both factors are their own inverses
    return _canonical(Rotation.from_matrix(out).as_quat()).reshape(q.shape)


def euler_from_quaternion(q_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Roll, pitch, yaw (rad; intrinsic Z-Y-X, as MAVLink ATTITUDE) of quaternion(s); shape (..., 3)."""
    q = _quaternions(q_xyzw, "orientation")
    ypr = Rotation.from_quat(q.reshape(-1, 4)).as_euler("ZYX")
    return ypr[:, ::-1].reshape(q.shape[:-1] + (3,))


def quaternion_from_euler(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> NDArray[np.float64]:
    """Quaternion(s) (x, y, z, w), w >= 0, of intrinsic Z-Y-X angles (yaw, then pitch, then roll)."""
    r, p, y = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw)))
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(p)) and np.all(np.isfinite(y))):
        raise ValueError(f"Euler angles must be finite, got roll={r}, pitch={p}, yaw={y}")
    ypr = np.stack([y.ravel(), p.ravel(), r.ravel()], axis=-1)
    q = _canonical(Rotation.from_euler("ZYX", ypr).as_quat())
    return q.reshape(r.shape + (4,))


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64]:
    """Angle(s) wrapped to [-pi, pi)."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def heading_enu_to_ned(yaw_enu: ArrayLike) -> NDArray[np.float64]:
    """ENU yaw (counter-clockwise from east) as NED yaw (clockwise from north): ``pi/2 - yaw``."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw_enu, dtype=np.float64))


def heading_ned_to_enu(yaw_ned: ArrayLike) -> NDArray[np.float64]:
    """NED yaw as ENU yaw: ``pi/2 - yaw`` (the map is its own inverse)."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw_ned, dtype=np.float64))


def xyzw_to_wxyz(q: ArrayLike) -> NDArray[np.float64]:
    """ROS/scipy quaternion order (x, y, z, w) to MAVLink order (w, x, y, z)."""
    arr = _quaternions(q, "quaternion")
    return np.roll(arr, 1, axis=-1)


def wxyz_to_xyzw(q: ArrayLike) -> NDArray[np.float64]:
    """MAVLink quaternion order (w, x, y, z) to ROS/scipy order (x, y, z, w)."""
    arr = _quaternions(q, "quaternion")
    return np.roll(arr, -1, axis=-1)


@dataclass(frozen=True)
class LocalTangentPlane:
    """A local ENU tangent plane at a home point, for GLOBAL_POSITION_INT.

    Small-area approximation: east and north offsets are arc lengths on the WGS-84
    ellipsoid with the radii of curvature at the home latitude,
    ``lat = lat0 + n / M(lat0)``, ``lon = lon0 + e / (N(lat0) cos lat0)``, and the
    altitude is ``alt0 + up`` (Earth curvature ignored). With
    ``M = a (1 - e^2) / (1 - e^2 sin^2 lat0)^(3/2)`` and
    ``N = a / sqrt(1 - e^2 sin^2 lat0)``. The horizontal error grows like d^2/R
    (about 0.1 m at 1 km, 10 m at 10 km at mid latitudes) and the vertical one like
    d^2 / (2 R) (8 cm at 1 km): ample for a workspace of a few kilometres, not for
    long-range navigation. Not usable at the poles (|lat0| >= 89.9 degrees).

    Parameters
    ----------
    latitude_deg, longitude_deg : float
        Home latitude in [-89.9, 89.9] and longitude in [-180, 180] degrees (WGS-84).
    altitude_m : float
        Home altitude above mean sea level, m (the ENU origin's altitude).
    """

    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("latitude_deg", "longitude_deg", "altitude_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        if abs(self.latitude_deg) > 89.9:
            raise ValueError(f"latitude_deg must be in [-89.9, 89.9], got {self.latitude_deg}")
        if abs(self.longitude_deg) > 180.0:
            raise ValueError(f"longitude_deg must be in [-180, 180], got {self.longitude_deg}")

    @property
    def radii_m(self) -> tuple[float, float]:
        """Meridian (M) and prime-vertical (N) radii of curvature at the home latitude, m."""
        s = math.sin(math.radians(self.latitude_deg))
        w = 1.0 - WGS84_E2 * s * s
        return WGS84_A_M * (1.0 - WGS84_E2) / w**1.5, WGS84_A_M / math.sqrt(w)

    def enu_to_geodetic(self, enu: ArrayLike) -> NDArray[np.float64]:
        """ENU offset(s) (..., 3) in m to (latitude_deg, longitude_deg, altitude_m) (..., 3)."""
        p = _vectors(enu, "ENU position")
        m, n = self.radii_m
        lat = self.latitude_deg + np.degrees(p[..., 1] / m)
        lon = self.longitude_deg + np.degrees(p[..., 0] / (n * math.cos(math.radians(self.latitude_deg))))
        lon = (lon + 180.0) % 360.0 - 180.0
        return np.stack([lat, lon, self.altitude_m + p[..., 2]], axis=-1)

    def geodetic_to_enu(self, lla: ArrayLike) -> NDArray[np.float64]:
        """(latitude_deg, longitude_deg, altitude_m) (..., 3) to ENU offset(s) in m (inverse of the above)."""
        g = _vectors(lla, "geodetic position")
        m, n = self.radii_m
        dlon = (g[..., 1] - self.longitude_deg + 180.0) % 360.0 - 180.0
        east = np.radians(dlon) * n * math.cos(math.radians(self.latitude_deg))
        north = np.radians(g[..., 0] - self.latitude_deg) * m
        return np.stack([east, north, g[..., 2] - self.altitude_m], axis=-1)
