"""The planner codec's plan outputs: a path's poses stamped with their pass times exactly as one stamp is made."""

from __future__ import annotations

import math

import numpy as np
import pytest
from drift_forecast.codec import seconds_to_stamp

from hpf_planner import codec


def test_pass_time_stamps_equal_one_stamp_at_a_time() -> None:
    times = np.array([-3.0, math.inf, math.nan, 0.0, 0.9999999999, 0.99999999995, 12.5, 1e9 + 0.123456789])
    pts = np.cumsum(np.ones((times.size, 2)), axis=0)
    msg = codec.path_to_msg(pts, times)
    for t, pose in zip(times, msg.poses):
        want = seconds_to_stamp(max(0.0, t) if math.isfinite(t) else 0.0)
        assert (pose.header.stamp.sec, pose.header.stamp.nanosec) == (want.sec, want.nanosec), t
        assert pose.header.frame_id == "map"


def test_path_poses_follow_the_points_with_yaw_along_the_path() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [-1.0, 2.0]])
    msg = codec.path_to_msg(pts, np.arange(4.0), frame_id="odom")
    got, stamps = codec.path_from_msg(msg)
    assert np.array_equal(got[:, :2], pts) and np.all(got[:, 2] == 0.0)
    assert np.array_equal(stamps, np.arange(4.0))
    yaw = [2.0 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) for p in msg.poses]
    assert yaw == pytest.approx([0.0, math.pi / 2, math.pi, math.pi])
    assert msg.header.frame_id == "odom" and all(p.header.frame_id == "odom" for p in msg.poses)
    with pytest.raises(codec.CodecError, match="pass times"):
        codec.path_to_msg(pts, np.arange(3.0))
    with pytest.raises(codec.CodecError, match="2\\^31"):
        codec.path_to_msg(pts, np.array([0.0, 1.0, 2.0**31, 3.0]))


@pytest.mark.parametrize("n", [1, 2, 37, 90])
def test_marker_bytes_are_read_by_rclpy_as_markers_to_msg_s_message(n: int) -> None:
    """Every marker (arrows, path, start, goal, breakaway points) and every DELETE, with and without options.

    Compared after rclpy's own round trip of markers_to_msg's message (the colours travel as float32).
    """
    from hpf_common.grid import GridSpec
    from hpf_common.guidance import GuidanceField
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    rng = np.random.default_rng(n)
    grid = GridSpec.square((-5.0, 3.0), 0.5, (n, n))
    direction = rng.normal(size=(2, n, n))
    direction /= np.linalg.norm(direction, axis=0)
    direction[:, : n // 3] = 0.0  # obstacle rows: no arrow
    field = GuidanceField(grid, rng.random((n, n)), direction)
    pts = np.cumsum(rng.random((3 * n, 2)), axis=0)
    cases = [(field, pts, pts[0], pts[-1], pts[:3]), (None, None, None, None, None),
             (field, pts[:1], None, np.append(pts[-1], 4.0), np.zeros((0, 2))),
             (None, np.c_[pts, pts[:, 0]], pts[0], None, None)]
    for args in cases:
        for options in ({}, {"stamp_s": 12.5, "frame_id": "odom", "max_arrows": 7, "namespace": "plan"}):
            want = deserialize_message(serialize_message(codec.markers_to_msg(*args, **options)), MarkerArray)
            got = deserialize_message(codec.markers_to_cdr(*args, **options), MarkerArray)
            assert got == want
            assert len(got.markers) == 5
            assert (len(got.markers[0].points) > 0) == (args[0] is not None)  # the arrows, or a DELETE
