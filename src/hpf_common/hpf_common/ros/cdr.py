"""The serialized (CDR) form of the two messages of every lockstep step (``uav/odom``, ``uav/cmd``) and of a path.

A 20 ms lockstep step sends one nav_msgs/Odometry and one sensor_msgs/JointState, read by three nodes and
the mission's recorder. rclpy builds a Python message object for each read (about 60 us for an Odometry, most
of it its two 36-double covariances) and for each write: a third of the step. These functions read and write
the bytes that DDS carries, with ``struct``, for raw subscriptions (``create_subscription(..., raw=True)``) and
``Publisher.publish(bytes)``. rclpy reads what they write as the message it would have written (tests check
both ways; rmw_fastrtps's padding bytes are uninitialised, ours zero). :func:`encode_path` writes a
nav_msgs/Path's poses as one numpy record array (``hpf/path``: hundreds of poses, a Python object each otherwise).

The format is plain CDR (XCDR1), as rmw_fastrtps writes it: a 4-byte encapsulation header (``00 01``: little
endian; ``00 00``: big endian, read too), then each primitive aligned to its size from the end of the header;
a string is its length (uint32, with the terminating NUL) and its bytes; a sequence its count, then its items.
Bytes that do not parse raise :class:`~hpf_common.ros.stamps.CodecError`.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .stamps import CodecError, stamp_parts

__all__ = ["JointStateFields", "OdometryFields", "decode_joint_state", "decode_odometry", "encode_joint_state",
           "encode_odometry", "encode_path", "CdrWriter"]

_LE = b"\x00\x01\x00\x00"
_ZERO36 = bytes(36 * 8)
_STAMP = struct.Struct("<iI")
_STAMP_LEN = struct.Struct("<iII")
_U32 = struct.Struct("<I")
_POSE = struct.Struct("<7d")
_TWIST = struct.Struct("<6d")


class OdometryFields(NamedTuple):
    """What nav_msgs/Odometry carries, less its covariances."""

    stamp_s: float
    frame_id: str
    child_frame_id: str
    position: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float]
    linear: tuple[float, float, float]  # twist.twist.linear
    angular: tuple[float, float, float]  # twist.twist.angular


class JointStateFields(NamedTuple):
    """What sensor_msgs/JointState carries."""

    stamp_s: float
    frame_id: str
    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class _Reader:
    """Reads CDR primitives from ``data`` in order, aligning each as CDR does."""

    __slots__ = ("data", "end", "off")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise CodecError(f"not CDR: encapsulation {bytes(data[:4]).hex() or 'missing'}")
        self.data = data
        self.end = "<" if data[1] == 1 else ">"
        self.off = 0  # from the end of the encapsulation header

    def _take(self, fmt: str, size: int, align: int) -> tuple:
        self.off += -self.off % align
        try:
            values = struct.unpack_from(self.end + fmt, self.data, 4 + self.off)
        except struct.error as exc:
            raise CodecError(f"truncated CDR at byte {4 + self.off}: {exc}") from None
        self.off += size
        return values

    def u32(self) -> int:
        return int(self._take("I", 4, 4)[0])

    def doubles(self, n: int) -> tuple[float, ...]:
        return self._take(f"{n}d", 8 * n, 8) if n else ()

    def skip_doubles(self, n: int) -> None:
        self._take("", 0, 8)
        self.off += 8 * n

    def string(self) -> str:
        n = self.u32()
        start = 4 + self.off
        raw = self.data[start:start + n]
        if n == 0 or len(raw) != n or raw[-1] != 0:
            raise CodecError(f"bad CDR string of length {n} at byte {start}")
        self.off += n
        return bytes(raw[:-1]).decode("utf-8", errors="replace")

    def stamp(self) -> float:
        sec, nanosec = self._take("iI", 8, 4)
        return float(sec) + 1e-9 * float(nanosec)

    def done(self) -> None:
        if 4 + self.off > len(self.data):
            raise CodecError(f"truncated CDR: {len(self.data)} bytes, {4 + self.off} read")


def _string(text: str, off: int) -> tuple[bytes, int]:
    """(padding + length + bytes + NUL, the offset after it) of a string written at ``off``."""
    raw = text.encode("utf-8") + b"\x00"
    pad = -off % 4
    return b"\x00" * pad + struct.pack("<I", len(raw)) + raw, off + pad + 4 + len(raw)


def _pad(off: int, align: int) -> tuple[bytes, int]:
    n = -off % align
    return b"\x00" * n, off + n


def decode_odometry(data: bytes) -> OdometryFields:
    """nav_msgs/Odometry's fields from its serialized bytes (CodecError if they do not parse)."""
    if data[:2] == b"\x00\x01":  # little endian, the usual case: offsets inline (a third of the general path)
        try:
            sec, nanosec, n = _STAMP_LEN.unpack_from(data, 4)
            a = 16 + n  # after frame_id; offsets from the buffer's start: 4-aligned as from the payload's
            a += -a % 4
            (m,) = _U32.unpack_from(data, a)
            b = a + 4 + m
            b += -(b - 4) % 8  # 8-aligned from the payload's start
            pose = _POSE.unpack_from(data, b)
            twist = _TWIST.unpack_from(data, b + 56 + 288)
            ok = n > 0 and m > 0 and data[15 + n] == 0 and data[a + 3 + m] == 0 and b + 680 <= len(data)
        except (struct.error, IndexError) as exc:
            raise CodecError(f"truncated CDR Odometry ({len(data)} bytes): {exc}") from None
        if not ok:
            raise CodecError(f"bad CDR Odometry ({len(data)} bytes, frame_id {n} and child_frame_id {m} long)")
        return OdometryFields(float(sec) + 1e-9 * float(nanosec), data[16:15 + n].decode("utf-8", "replace"),
                              data[a + 4:a + 3 + m].decode("utf-8", "replace"), pose[:3], pose[3:], twist[:3],
                              twist[3:])
    r = _Reader(data)
    stamp = r.stamp()
    frame, child = r.string(), r.string()
    pose = r.doubles(7)
    r.skip_doubles(36)
    twist = r.doubles(6)
    r.skip_doubles(36)
    r.done()
    return OdometryFields(stamp, frame, child, pose[:3], pose[3:], twist[:3], twist[3:])  # type: ignore[arg-type]


class _OdometryLayout:
    """The bytes of an Odometry before its pose, for one (frame_id, child_frame_id) pair; built once."""

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        frame, off = _string(frame_id, 8)
        child, off = _string(child_frame_id, off)
        pad, off = _pad(off, 8)
        self.key = (frame_id, child_frame_id)
        self.after_stamp = frame + child + pad


_LAYOUTS: dict[tuple[str, str], _OdometryLayout] = {}


def encode_odometry(stamp_s: float, frame_id: str, child_frame_id: str, position: Sequence[float],
                    orientation_xyzw: Sequence[float], linear: Sequence[float], angular: Sequence[float]) -> bytes:
    """The serialized nav_msgs/Odometry of these fields, covariances zero (unknown)."""
    layout = _LAYOUTS.get((frame_id, child_frame_id))
    if layout is None:
        layout = _LAYOUTS.setdefault((frame_id, child_frame_id), _OdometryLayout(frame_id, child_frame_id))
    p, q, v, w = position, orientation_xyzw, linear, angular
    return b"".join((
        _LE, _STAMP.pack(*stamp_parts(stamp_s)), layout.after_stamp,
        _POSE.pack(float(p[0]), float(p[1]), float(p[2]), float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        _ZERO36,
        _TWIST.pack(float(v[0]), float(v[1]), float(v[2]), float(w[0]), float(w[1]), float(w[2])),
        _ZERO36,
    ))


class _JointStateLayout:
    """One JointState shape (frame, names, array lengths): a Struct of the whole message, built once.

    Its constant bytes (frame, names, counts, padding) are one chunk each between the stamp and the arrays, so a
    message is one ``pack``, and bytes that carry the same chunks are read with one ``unpack``.
    """

    def __init__(self, frame_id: str, names: tuple[str, ...], lengths: tuple[int, int, int]) -> None:
        chunk, off = _string(frame_id, 8)
        pad, off = _pad(off, 4)
        head = chunk + pad + struct.pack("<I", len(names))
        off += 4
        for name in names:
            chunk, off = _string(name, off)
            head += chunk
        fmt, self.chunks = "<4siI", []
        for n in lengths:
            pad, off = _pad(off, 4)
            head += pad + struct.pack("<I", n)
            off += 4
            if n:
                pad, off = _pad(off, 8)
                head += pad
            self.chunks.append(head)
            fmt += f"{len(head)}s{n}d"
            off += 8 * n
            head = b""
        self.struct = struct.Struct(fmt)
        self.names, self.frame_id, self.lengths = names, frame_id, lengths

    def pack(self, sec: int, nanosec: int, arrays: tuple[Sequence[float], ...]) -> bytes:
        values: list = [_LE, sec, nanosec]
        for chunk, array in zip(self.chunks, arrays):
            values.append(chunk)
            values += [float(x) for x in array]
        return self.struct.pack(*values)

    def unpack(self, data: bytes) -> JointStateFields | None:
        """The fields, or None when ``data`` is not this shape."""
        if len(data) < self.struct.size or data[:2] != _LE[:2]:
            return None
        values = self.struct.unpack_from(data)
        at, arrays = 3, []
        for chunk, n in zip(self.chunks, self.lengths):
            if values[at] != chunk:
                return None
            arrays.append(values[at + 1:at + 1 + n])
            at += 1 + n
        return JointStateFields(float(values[1]) + 1e-9 * float(values[2]), self.frame_id, self.names, *arrays)


_JOINT_LAYOUTS: dict[tuple, _JointStateLayout] = {}
_last_joint_layout: list[_JointStateLayout] = []  # the shape read last: most messages on a topic share it


def decode_joint_state(data: bytes) -> JointStateFields:
    """sensor_msgs/JointState's fields from its serialized bytes (CodecError if they do not parse)."""
    if _last_joint_layout:
        fields = _last_joint_layout[0].unpack(data)
        if fields is not None:
            return fields
    r = _Reader(data)
    stamp = r.stamp()
    frame = r.string()
    names = tuple(r.string() for _ in range(r.u32()))
    arrays = []
    for _ in range(3):
        n = r.u32()
        if n > len(data):
            raise CodecError(f"bad CDR sequence of {n} doubles in {len(data)} bytes")
        arrays.append(r.doubles(n))
    r.done()
    if data[:2] == _LE[:2]:
        _last_joint_layout[:] = [_joint_layout(frame, names, (len(arrays[0]), len(arrays[1]), len(arrays[2])))]
    return JointStateFields(stamp, frame, names, *arrays)


def _joint_layout(frame_id: str, names: tuple[str, ...], lengths: tuple[int, int, int]) -> _JointStateLayout:
    key = (frame_id, names, lengths)
    layout = _JOINT_LAYOUTS.get(key)
    if layout is None:
        if len(_JOINT_LAYOUTS) > 64:  # a publisher whose names change: no unbounded cache
            _JOINT_LAYOUTS.clear()
        layout = _JOINT_LAYOUTS[key] = _JointStateLayout(frame_id, names, lengths)
    return layout


def encode_joint_state(stamp_s: float, frame_id: str, names: Sequence[str], position: Sequence[float] = (),
                       velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> bytes:
    """The serialized sensor_msgs/JointState of these fields."""
    layout = _joint_layout(frame_id, tuple(names), (len(position), len(velocity), len(effort)))
    return layout.pack(*stamp_parts(stamp_s), (position, velocity, effort))


def _pose_record(frame_id: str, start: int) -> tuple[bytes, int, int]:
    """A geometry_msgs/PoseStamped written at payload offset ``start`` (4-aligned).

    Returns its bytes up to the pose (the stamp zero), the pose's offset in it and its size.
    """
    head, off = _string(frame_id, start + 8)
    pad, off = _pad(off, 8)
    return b"\x00" * 8 + head + pad, off - start, off + 56 - start


def encode_path(stamp: tuple[int, int], frame_id: str, sec: np.ndarray, nanosec: np.ndarray,
                poses: np.ndarray) -> bytes:
    """The serialized nav_msgs/Path with header ``stamp`` (sec, nanosec) and ``frame_id``.

    One PoseStamped per row of ``poses`` ((n, 7): x, y, z, qx, qy, qz, qw), stamped ``sec[k]``, ``nanosec[k]``,
    in ``frame_id``.
    """
    n = int(poses.shape[0])
    frame, off = _string(frame_id, 8)
    pad, off = _pad(off, 4)
    head = _LE + _STAMP.pack(*stamp) + frame + pad + _U32.pack(n)
    off += 4
    if n == 0:
        return head
    # the first pose may start 4 bytes past an 8-byte boundary; every later one starts on one: a fixed record
    first, first_pose, first_size = _pose_record(frame_id, off)
    rest, rest_pose, size = _pose_record(frame_id, off + first_size)
    out = np.zeros(first_size + (n - 1) * size, dtype=np.uint8)
    out[:first_size - 56] = np.frombuffer(first, dtype=np.uint8)
    if n > 1:
        recs = out[first_size:].reshape(n - 1, size)
        recs[:, :rest_pose] = np.frombuffer(rest, dtype=np.uint8)
    for k0, k1, at, pose_at, step in ((0, 1, 0, first_pose, first_size), (1, n, first_size, rest_pose, size)):
        if k1 <= k0:
            continue
        count = k1 - k0
        body = out[at:at + count * step]
        np.ndarray((count,), dtype="<i4", buffer=body, offset=0, strides=(step,))[:] = sec[k0:k1]
        np.ndarray((count,), dtype="<u4", buffer=body, offset=4, strides=(step,))[:] = nanosec[k0:k1]
        np.ndarray((count, 7), dtype="<f8", buffer=body, offset=pose_at, strides=(step, 8))[:] = poses[k0:k1]
    return head + out.tobytes()


class CdrWriter:
    """Little-endian plain CDR written field by field, each aligned to its size from the payload's start.

    For messages with long arrays of small structs (an RViz marker's points): ``f64_rows`` writes an (n, k)
    array of doubles as one chunk. ``getvalue()`` is the serialized message, encapsulation header first.
    """

    def __init__(self) -> None:
        self._parts: list[bytes] = [_LE]
        self._off = 0

    def _align(self, size: int) -> None:
        pad, self._off = _pad(self._off, size)
        self._parts.append(pad)

    def _put(self, fmt: str, *values: float | int, align: int) -> None:
        self._align(align)
        raw = struct.pack("<" + fmt, *values)
        self._parts.append(raw)
        self._off += len(raw)

    def i32(self, *values: int) -> None:
        """int32 values."""
        self._put(f"{len(values)}i", *values, align=4)

    def u32(self, *values: int) -> None:
        """uint32 values."""
        self._put(f"{len(values)}I", *values, align=4)

    def f32(self, *values: float) -> None:
        """float32 values."""
        self._put(f"{len(values)}f", *values, align=4)

    def f64(self, *values: float) -> None:
        """float64 values."""
        self._put(f"{len(values)}d", *values, align=8)

    def boolean(self, value: bool) -> None:
        """A bool."""
        self._put("?", value, align=1)

    def stamp(self, sec: int, nanosec: int) -> None:
        """A builtin_interfaces/Time (or Duration)."""
        self._put("iI", sec, nanosec, align=4)

    def string(self, text: str) -> None:
        """A string: its length with the NUL, its bytes, the NUL."""
        raw, self._off = _string(text, self._off)
        self._parts.append(raw)

    def f64_rows(self, rows: np.ndarray) -> None:
        """A sequence of structs of doubles only (e.g. geometry_msgs/Point[]): its count, then the (n, k) rows."""
        rows = np.ascontiguousarray(rows, dtype="<f8")
        self.u32(rows.shape[0])
        if rows.shape[0]:
            self._align(8)
            raw = rows.tobytes()
            self._parts.append(raw)
            self._off += len(raw)

    def getvalue(self) -> bytes:
        """The message's bytes."""
        return b"".join(self._parts)
