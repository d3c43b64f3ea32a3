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
