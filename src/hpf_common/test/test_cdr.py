"""hpf_common.ros.cdr against rclpy's own (de)serializer: what we write rclpy reads as the same message, what
rclpy writes we read as the same fields. (Not byte for byte: rmw_fastrtps leaves its alignment padding and the
buffer's tail uninitialised; ours are zeros.)

Frame names of every length 0-9 move the alignment of everything after them through all its cases; the values
are random (and a few special doubles). Broken bytes raise CodecError and never return a value.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hpf_common.ros.cdr import decode_joint_state, decode_odometry, encode_joint_state, encode_odometry
from hpf_common.ros.paths import path_to_cdr, path_to_msg
from hpf_common.ros.stamps import CodecError, seconds_to_stamp, stamp_to_seconds

rclpy_serialization = pytest.importorskip("rclpy.serialization")
from nav_msgs.msg import Odometry, Path  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

NAMES = ["", "m", "ab", "map", "odom", "world", "base_l", "base_li", "base_lin", "base_link"]


def _odometry(rng: np.random.Generator, frame: str, child: str) -> Odometry:
    msg = Odometry()
    msg.header.stamp = seconds_to_stamp(float(rng.uniform(0, 1e5)))
    msg.header.frame_id, msg.child_frame_id = frame, child
    p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    p.x, p.y, p.z, q.x, q.y, q.z, q.w = (float(v) for v in rng.normal(size=7) * 1e3)
    t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = (float(v) for v in rng.normal(size=6))
    return msg


@pytest.mark.parametrize(("frame", "child"), list(itertools.product(NAMES, NAMES[::3])))
def test_odometry_bytes_and_fields_match_rclpy(frame: str, child: str) -> None:
    rng = np.random.default_rng(len(frame) * 10 + len(child))
    msg = _odometry(rng, frame, child)
    p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    ours = encode_odometry(stamp_to_seconds(msg.header.stamp), frame, child, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w),
                           (t.linear.x, t.linear.y, t.linear.z), (t.angular.x, t.angular.y, t.angular.z))
    theirs = rclpy_serialization.serialize_message(msg)
    back = rclpy_serialization.deserialize_message(ours, Odometry)
    assert back == msg
    f = decode_odometry(theirs)
    assert (f.frame_id, f.child_frame_id) == (frame, child)
    assert f.stamp_s == stamp_to_seconds(msg.header.stamp)
    assert f.position == (p.x, p.y, p.z) and f.orientation_xyzw == (q.x, q.y, q.z, q.w)
    assert f.linear == (t.linear.x, t.linear.y, t.linear.z) and f.angular == (t.angular.x, t.angular.y, t.angular.z)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 50])
@pytest.mark.parametrize("frame", NAMES)
def test_path_bytes_are_read_by_rclpy_as_path_to_msg_s_message(frame: str, n: int) -> None:
    """Every pose's stamp, position and yaw quaternion; 2-D and 3-D points; the header's stamp given or not."""
    rng = np.random.default_rng(len(frame) * 100 + n)
    for dims, stamp in ((2, None), (3, 12.25)):
        pts = rng.normal(size=(n, dims)) * 1e3
        times = np.sort(rng.uniform(-1.0, 3e5, size=n))  # a negative time is stamped 0, as path_to_msg does
        ours = path_to_cdr(pts, times, stamp_s=stamp, frame_id=frame)
        msg = path_to_msg(pts, times, stamp_s=stamp, frame_id=frame)
        assert rclpy_serialization.deserialize_message(ours, Path) == msg
        assert len(ours) == len(rclpy_serialization.serialize_message(msg))


def test_path_bytes_refuse_what_path_to_msg_refuses() -> None:
    pts = np.zeros((3, 2))
    for bad_pts, bad_times in ((np.full((3, 2), np.nan), np.arange(3.0)), (pts, np.arange(4.0)),
                               (pts, np.array([0.0, 1.0, 2.0**31])), (np.zeros((3, 4)), np.arange(3.0))):
        with pytest.raises(CodecError):
            path_to_msg(bad_pts, bad_times)
        with pytest.raises(CodecError):
            path_to_cdr(bad_pts, bad_times)


def test_odometry_decodes_covariances_skipped_and_special_values() -> None:
    msg = _odometry(np.random.default_rng(3), "map", "base_link")
    msg.pose.covariance = np.arange(36, dtype=np.float64)  # non-zero covariances (another publisher) are skipped
    msg.twist.covariance = -np.arange(36, dtype=np.float64)
    msg.pose.pose.position.x, msg.twist.twist.linear.y = float("nan"), float("-inf")
    f = decode_odometry(rclpy_serialization.serialize_message(msg))
    assert np.isnan(f.position[0]) and f.linear[1] == -np.inf  # decoded as sent: the caller refuses them
    assert f.position[1:] == (msg.pose.pose.position.y, msg.pose.pose.position.z)
    assert f.angular == (msg.twist.twist.angular.x, msg.twist.twist.angular.y, msg.twist.twist.angular.z)


@pytest.mark.parametrize("frame", NAMES[:5])
@pytest.mark.parametrize("names", [(), ("thrust", "angle_of_attack", "bank_angle"),
                                   ("u1", "u2", "u3", "u4", "u5", "u6"), ("a", "bb", "ccc")])
@pytest.mark.parametrize("with_velocity", [True, False])
def test_joint_state_bytes_and_fields_match_rclpy(frame: str, names: tuple[str, ...], with_velocity: bool) -> None:
    rng = np.random.default_rng(len(names) + len(frame))
    msg = JointState()
    msg.header.stamp = seconds_to_stamp(12.34)
    msg.header.frame_id = frame
    msg.name = list(names)
    msg.position = [float(v) for v in rng.normal(size=len(names))]
    msg.velocity = [float(v) for v in rng.normal(size=len(names))] if with_velocity else []
    msg.effort = [1.5] if names else []
    ours = encode_joint_state(12.34, frame, names, msg.position, msg.velocity, msg.effort)
    assert rclpy_serialization.deserialize_message(ours, JointState) == msg
    f = decode_joint_state(rclpy_serialization.serialize_message(msg))
    assert (f.stamp_s, f.frame_id, f.names) == (stamp_to_seconds(msg.header.stamp), frame, names)
    assert f.position == tuple(msg.position) and f.velocity == tuple(msg.velocity)
    assert f.effort == tuple(msg.effort)


def test_big_endian_cdr_is_read_too() -> None:
    # the same Odometry as a big-endian writer sends it: encapsulation 00 00, every primitive byte-swapped
    import struct

    body = struct.pack(">iI", 7, 500_000_000) + struct.pack(">I", 4) + b"map\x00" + struct.pack(">I", 2) + b"b\x00"
    body += b"\x00" * (-len(body) % 8)
    body += struct.pack(">7d", 1, 2, 3, 0, 0, 0, 1) + bytes(288) + struct.pack(">6d", 4, 5, 6, 7, 8, 9) + bytes(288)
    f = decode_odometry(b"\x00\x00\x00\x00" + body)
    assert (f.stamp_s, f.frame_id, f.child_frame_id) == (7.5, "map", "b")
    assert f.position == (1, 2, 3) and f.orientation_xyzw == (0, 0, 0, 1) and f.linear == (4, 5, 6)


def test_broken_bytes_raise_codec_error() -> None:
    good = encode_odometry(1.0, "map", "base_link", (1, 2, 3), (0, 0, 0, 1), (0, 0, 0), (0, 0, 0))
    for bad in (b"", b"\x01\x01\x00\x00" + good[4:], good[:40], good[:-8], good[:12] + b"\xff\xff\xff\x7f" + good[16:]):
        with pytest.raises(CodecError):
            decode_odometry(bad)
    cmd = encode_joint_state(1.0, "", ("thrust",), (1.0,))
    for bad in (cmd[:-4], cmd[:-12], cmd[:16] + b"\xff\xff\xff\x0f" + cmd[20:]):
        with pytest.raises(CodecError):
            decode_joint_state(bad)
    with pytest.raises(CodecError):
        encode_odometry(float("nan"), "map", "base_link", (1, 2, 3), (0, 0, 0, 1), (0, 0, 0), (0, 0, 0))


def test_joint_state_shapes_read_in_turn_each_give_their_own_fields() -> None:
    # the fast path reads a message of the last shape with one unpack; another shape must not be read as it
    a = encode_joint_state(1.0, "", ("thrust", "angle_of_attack", "bank_angle"), (1.0, 2.0, 3.0), (0.1, 0.2, 0.3))
    b = encode_joint_state(2.0, "", ("thrust", "angle_of_attack", "bank_angle"), (4.0, 5.0, 6.0), ())
    c = encode_joint_state(3.0, "", ("thrust", "angle_of_attacK", "bank_angle"), (7.0, 8.0, 9.0), (1.0, 1.0, 1.0))
    for _ in range(2):
        assert decode_joint_state(a) == (1.0, "", ("thrust", "angle_of_attack", "bank_angle"), (1.0, 2.0, 3.0),
                                         (0.1, 0.2, 0.3), ())
        assert decode_joint_state(a).position == (1.0, 2.0, 3.0)
        assert decode_joint_state(b).velocity == () and decode_joint_state(b).position == (4.0, 5.0, 6.0)
        assert decode_joint_state(c).names[1] == "angle_of_attacK"
        assert decode_joint_state(c).velocity == (1.0, 1.0, 1.0)
