"""Messages <-> core types for hpf_controller (the package's one codec module).

- ``uav/odom``: nav_msgs/Odometry, ``header.frame_id`` = ``map``, ``child_frame_id`` =
  ``base_link``; pose = position (ENU, m) and orientation ``map -> base_link`` (ENU/FLU);
  ``twist.linear`` = GROUND velocity in ``map`` (DESIGN.md 5, not in the child frame as
  REP-105 has it), ``twist.angular`` = body rates in ``base_link`` (FLU). Airspeed is not
  carried (decoded as None).
- ``uav/cmd``: sensor_msgs/JointState, ``name`` = control names, ``position`` = values,
  ``velocity`` = rates, ``effort`` empty.
- The lockstep's two messages a step also have a serialized form (:mod:`hpf_common.ros.cdr`: ``struct``, no
  message objects): ``odometry_to_cdr`` / ``command_to_cdr`` for ``Publisher.publish(bytes)``, and
  ``odometry_from_msg`` / ``command_from_msg`` take the bytes of a raw subscription as well as a message.
- ``uav/trajectory``: nav_msgs/Path, one PoseStamped per point, stamped with its time, ``header.stamp``
  the last point's (:class:`TrailPath`, built with the one Path encoder :mod:`hpf_common.ros.paths`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from drift_forecast.codec import CodecError, seconds_to_stamp, stamp_to_seconds
from hpf_common.ros.cdr import decode_joint_state, decode_odometry, encode_joint_state, encode_odometry
from hpf_common.ros.paths import path_to_msg
from hpf_common.ros.status import status_to_msg
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import JointState

from .state import ControlCommand, VehicleOdometry

__all__ = [
    "CodecError",
    "command_from_msg",
    "command_to_cdr",
    "command_to_msg",
    "status_msg",
    "odometry_from_msg",
    "odometry_rows",
    "odometry_to_cdr",
    "odometry_to_msg",
    "TrailPath",
]


def odometry_to_msg(odom: VehicleOdometry, frame_id: str = "map", child_frame_id: str = "base_link") -> Odometry:
    """nav_msgs/Odometry from a :class:`VehicleOdometry` (covariances left zero = unknown)."""
    msg = Odometry()
    msg.header.stamp = seconds_to_stamp(max(odom.stamp_s, 0.0))
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    p, q, v, w = odom.position, odom.orientation_xyzw, odom.velocity, odom.angular_velocity
    pose = msg.pose.pose
    pose.position.x, pose.position.y, pose.position.z = float(p[0]), float(p[1]), float(p[2])
    pose.orientation.x, pose.orientation.y = float(q[0]), float(q[1])
    pose.orientation.z, pose.orientation.w = float(q[2]), float(q[3])
    tw = msg.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z = float(v[0]), float(v[1]), float(v[2])
    tw.angular.x, tw.angular.y, tw.angular.z = float(w[0]), float(w[1]), float(w[2])
    return msg


def odometry_to_cdr(odom: VehicleOdometry, frame_id: str = "map", child_frame_id: str = "base_link") -> bytes:
    """The serialized :func:`odometry_to_msg` (for ``Publisher.publish(bytes)``)."""
    return encode_odometry(max(odom.stamp_s, 0.0), frame_id, child_frame_id, odom.position, odom.orientation_xyzw,
                           odom.velocity, odom.angular_velocity)


def odometry_from_msg(msg: Odometry | bytes, frame_id: str | None = "map") -> VehicleOdometry:
    """:class:`VehicleOdometry` from nav_msgs/Odometry or its serialized bytes; CodecError on a bad frame or values."""
    if isinstance(msg, bytes):
        f = decode_odometry(msg)
        frame, stamp_s, position, velocity = f.frame_id, f.stamp_s, f.position, f.linear
        orientation, angular = f.orientation_xyzw, f.angular
    else:
        pose, tw = msg.pose.pose, msg.twist.twist
        frame, stamp_s = msg.header.frame_id, stamp_to_seconds(msg.header.stamp)
        position = (pose.position.x, pose.position.y, pose.position.z)
        velocity = (tw.linear.x, tw.linear.y, tw.linear.z)
        orientation = (pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w)
        angular = (tw.angular.x, tw.angular.y, tw.angular.z)
    if frame_id is not None and frame != frame_id:
        raise CodecError(f"odometry frame_id is {frame!r}, expected {frame_id!r}")
    try:
        return VehicleOdometry(stamp_s=stamp_s, position=position, velocity=velocity, orientation_xyzw=orientation,
                               angular_velocity=angular)
    except ValueError as exc:
        raise CodecError(f"bad odometry: {exc}") from exc


def command_to_msg(cmd: ControlCommand) -> JointState:
    """sensor_msgs/JointState from a :class:`ControlCommand`."""
    msg = JointState()
    msg.header.stamp = seconds_to_stamp(max(cmd.stamp_s, 0.0))
    msg.name = list(cmd.names)
    msg.position = [float(x) for x in cmd.values]
    msg.velocity = [float(x) for x in cmd.rates]
    return msg


def odometry_rows(msgs: Sequence[Odometry | bytes], frame_id: str = "map") -> tuple[np.ndarray, np.ndarray]:
    """The good odometry of a record at once: (indices of the messages kept, (k, 7) rows of t, position, velocity).

    A message is kept as :func:`odometry_from_msg` would keep it (its frame ``frame_id``, every value finite, a
    non-zero quaternion); serialized ones are read with ``struct``, without a VehicleOdometry each.
    """
    rows, keep = [], []
    for i, msg in enumerate(msgs):
        if isinstance(msg, bytes):
            try:
                f = decode_odometry(msg)
            except CodecError:
                continue
            if f.frame_id != frame_id or sum(c * c for c in f.orientation_xyzw) < 1e-18:  # as VehicleOdometry
                continue
            rows.append((f.stamp_s, *f.position, *f.linear, *f.orientation_xyzw, *f.angular))
        else:
            try:
                o = odometry_from_msg(msg, frame_id)
            except CodecError:
                continue
            rows.append((o.stamp_s, *o.position, *o.velocity, *o.orientation_xyzw, *o.angular_velocity))
        keep.append(i)
    table = np.array(rows, dtype=np.float64).reshape(-1, 14)
    good = np.isfinite(table).all(axis=1)
    return np.asarray(keep, dtype=np.int64)[good], table[good, :7]


def command_to_cdr(cmd: ControlCommand) -> bytes:
    """The serialized :func:`command_to_msg` (for ``Publisher.publish(bytes)``)."""
    return encode_joint_state(max(cmd.stamp_s, 0.0), "", cmd.names, cmd.values, cmd.rates)


def command_from_msg(msg: JointState | bytes, names: Sequence[str] | None = None) -> ControlCommand:
    """:class:`ControlCommand` from sensor_msgs/JointState or its serialized bytes.

    Parameters
    ----------
    msg : JointState or bytes
        ``position`` must have one value per name; ``velocity`` one per name or be empty (zero rates).
    names : sequence of str, optional
        Expected control names in order (e.g. ``FIXED_WING_CONTROLS``); a message naming the same
        set in another order is reordered, anything else raises CodecError.
    """
    if isinstance(msg, bytes):
        f = decode_joint_state(msg)
        got, stamp_s, position, velocity = f.names, f.stamp_s, f.position, f.velocity
    else:
        got, stamp_s = tuple(msg.name), stamp_to_seconds(msg.header.stamp)
        position, velocity = msg.position, msg.velocity
    values = np.asarray(position, dtype=np.float64)
    rates = np.asarray(velocity, dtype=np.float64) if len(velocity) else np.zeros(len(got))
    if values.shape != (len(got),):
        raise CodecError(f"command has {len(got)} names but {values.size} positions")
    if rates.shape != (len(got),):
        raise CodecError(f"command has {len(got)} names but {rates.size} velocities")
    if names is not None:
        want = tuple(names)
        if got != want:
            if sorted(got) != sorted(want) or len(set(got)) != len(got):
                raise CodecError(f"command names {list(got)} do not match the expected {list(want)}")
            order = [got.index(n) for n in want]
            got, values, rates = want, values[order], rates[order]
    try:
        return ControlCommand(stamp_s=stamp_s, names=got, values=values, rates=rates)
    except ValueError as exc:
        raise CodecError(f"bad command: {exc}") from exc


class TrailPath:
    """The ``uav/trajectory`` message of a growing trail, each pose built once (by the one Path encoder).

    :func:`~hpf_common.ros.paths.path_to_msg` of the whole trail, stamped with its last point's time, gives
    the same message; a trail of a few thousand points sent every second cost the simulator a tenth of its
    time in message objects. The trail may lose points at its front (a length cap); points are known by
    their stamps, which increase.
    """

    def __init__(self, frame_id: str = "map") -> None:
        self.frame_id = frame_id
        self._msg = Path()
        self._msg.header.frame_id = frame_id
        self._stamps: list[float] = []

    def update(self, points: np.ndarray, stamps: np.ndarray) -> Path:
        """The message for the trail ``points`` (n, 2|3) stamped ``stamps`` (n,), increasing."""
        pts = np.asarray(points, dtype=np.float64)
        t = np.asarray(stamps, dtype=np.float64).reshape(-1)
        if pts.ndim != 2 or pts.shape[1] not in (2, 3) or t.shape != (pts.shape[0],) \
                or not np.all(np.isfinite(pts)) or not np.all(np.isfinite(t)):
            raise CodecError(f"trail points must be a finite (n, 2|3) array with n stamps, got {pts.shape}, {t.shape}")
        poses, n = self._msg.poses, len(t)
        if n == 0 or (self._stamps and t[0] < self._stamps[0]):  # not this trail's continuation: anew
            poses.clear()
            self._stamps.clear()
        drop = int(np.searchsorted(np.asarray(self._stamps), t[0])) if self._stamps else 0
        del poses[:drop], self._stamps[:drop]
        m = len(self._stamps)  # poses built: points 0 .. m-1
        if m < n:  # the new points' poses, and the former last one's again: it now has a next segment
            lo = max(m - 1, 0)
            poses[lo:] = path_to_msg(pts[lo:], t[lo:], frame_id=self.frame_id).poses
            self._stamps.extend(t[m:].tolist())
        self._msg.header.stamp = seconds_to_stamp(float(t[-1]) if len(t) else 0.0)
        return self._msg


def status_msg(stamp_s: float, name: str, level: int, message: str, values: dict[str, object]) -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with one status (level OK=0, WARN=1, ERROR=2).

    The one status builder (:func:`hpf_common.ros.status.status_to_msg`), every digit of a float kept.
    """
    return status_to_msg(int(level), message, values, stamp_s=stamp_s, name=name, hardware_id="hpf_controller",
                         float_digits=None)
