"""The one nav_msgs/Path codec: points with a time each (``hpf/path``'s pass times, ``uav/trajectory``'s stamps).

Every pose is stamped with its point's time (earlier than 0 or not finite: 0) and in the path's frame;
its orientation is a yaw along the path: along the next segment, the last pose along the segment before
(a single pose: 0). 2-D points get z = 0. :func:`path_to_cdr` gives the same message as its serialized bytes
(for ``Publisher.publish(bytes)``), without a Python object per pose: 0.1 ms instead of 10 for 600 poses.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path

from .cdr import encode_path
from .stamps import CodecError, seconds_to_stamp, stamp_parts, stamp_to_seconds

__all__ = ["path_from_msg", "path_to_cdr", "path_to_msg"]


def _stamps(seconds: np.ndarray) -> tuple[list[int], list[int]]:
    """:func:`seconds_to_stamp` of many times at once (clamped to >= 0, non-finite 0): (sec, nanosec) lists."""
    t = np.where(np.isfinite(seconds), np.maximum(seconds, 0.0), 0.0)
    if np.any(t >= 2.0**31):
        seconds_to_stamp(float(t[np.argmax(t >= 2.0**31)]))  # its CodecError, naming the value
    sec = np.floor(t).astype(np.int64)
    nanosec = np.round((t - sec) * 1e9).astype(np.int64)
    carry = nanosec >= 1_000_000_000
    sec, nanosec = sec + carry, nanosec - carry * 1_000_000_000
    return sec.tolist(), nanosec.tolist()


def _path_arrays(points: np.ndarray, times_s: np.ndarray, stamp_s: float | None
                 ) -> tuple[np.ndarray, np.ndarray, float, list[int], list[int]]:
    """(n, 3) points, (n,) yaws, the header's stamp in s and the poses' (sec, nanosec), checked (see path_to_msg)."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or not np.all(np.isfinite(pts)):
        raise CodecError(f"path points must be a finite (n, 2|3) array, got shape {pts.shape}")
    if pts.shape[1] == 2:
        pts = np.hstack([pts, np.zeros((pts.shape[0], 1))])
    times = np.asarray(times_s, dtype=np.float64).ravel()
    if times.shape[0] != pts.shape[0]:
        raise CodecError(f"{pts.shape[0]} path points but {times.shape[0]} pass times")
    step = np.diff(pts[:, :2], axis=0)
    yaw = np.arctan2(step[:, 1], step[:, 0]) if step.size else np.zeros(0)
    yaw = np.append(yaw, yaw[-1] if yaw.size else 0.0)
    head = times[0] if stamp_s is None and times.size else (stamp_s or 0.0)
    sec, nanosec = _stamps(times)
    return pts, yaw, max(0.0, float(head)) if np.isfinite(head) else 0.0, sec, nanosec


def path_to_msg(points: np.ndarray, times_s: np.ndarray, *, stamp_s: float | None = None,
                frame_id: str = "map") -> Path:
    """nav_msgs/Path of finite (n, 2|3) points, pose ``k`` stamped ``times_s[k]`` (s), yaw along the path.

    The header's stamp is ``stamp_s``, by default the first time (0 for an empty path). ``CodecError`` when
    the points are not a finite (n, 2|3) array, when ``times_s`` has not n values or a time is 2^31 s or later.
    """
    pts, yaw, head, sec, nanosec = _path_arrays(points, times_s, stamp_s)
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = seconds_to_stamp(head)
    # the poses' fields set in place (a constructor per sub-message costs twice as much on a long path)
    xyz, qz, qw = pts.tolist(), np.sin(0.5 * yaw).tolist(), np.cos(0.5 * yaw).tolist()
    poses = []
    for k in range(pts.shape[0]):  # one message object per pose; n is a path length, not a grid
        ps = PoseStamped()
        header = ps.header
        header.frame_id = frame_id
        header.stamp.sec, header.stamp.nanosec = sec[k], nanosec[k]
        position, orientation = ps.pose.position, ps.pose.orientation
        position.x, position.y, position.z = xyz[k]
        orientation.z, orientation.w = qz[k], qw[k]
        poses.append(ps)
    msg.poses = poses
    return msg


def path_to_cdr(points: np.ndarray, times_s: np.ndarray, *, stamp_s: float | None = None,
                frame_id: str = "map") -> bytes:
    """:func:`path_to_msg`'s message as its serialized (CDR) bytes; the same checks and errors."""
    pts, yaw, head, sec, nanosec = _path_arrays(points, times_s, stamp_s)
    quat = np.zeros((pts.shape[0], 4))
    quat[:, 2], quat[:, 3] = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
    return encode_path(stamp_parts(head), frame_id, np.asarray(sec, dtype=np.int32),
                       np.asarray(nanosec, dtype=np.uint32), np.hstack([pts, quat]))


def path_from_msg(msg: Path) -> tuple[np.ndarray, np.ndarray]:
    """nav_msgs/Path -> ((n, 3) points, (n,) pose stamps in s)."""
    pts = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses]).reshape(-1, 3)
    times = np.array([stamp_to_seconds(p.header.stamp) for p in msg.poses])
    return pts, times
