"""Round trips of the vehicle codec and the attitude conventions."""

import numpy as np
import pytest
from hpf_common.ros.paths import path_from_msg, path_to_msg  # the one nav_msgs/Path codec
from hpf_controller.codec import (
    CodecError,
    command_from_msg,
    command_to_cdr,
    command_to_msg,
    odometry_from_msg,
    odometry_rows,
    odometry_to_cdr,
    odometry_to_msg,
)
from hpf_controller.state import (
    FIXED_WING_CONTROLS,
    ControlCommand,
    VehicleOdometry,
    attitude_quaternion,
    quaternion_to_euler,
)


def _rot(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def test_attitude_conventions_nose_up_right_wing_down_heading():
    # heading north (ENU +y), nose up 10 deg, right wing down 20 deg
    q = attitude_quaternion(np.pi / 2, np.radians(10), np.radians(20))
    r = _rot(q)
    fwd, left = r[:, 0], r[:, 1]
    assert fwd[2] > 0 and fwd[1] > 0 and abs(fwd[0]) < 1e-12  # nose up, pointing north
    assert np.degrees(np.arcsin(fwd[2])) == pytest.approx(10)
    assert left[2] > 0  # left wing up == right wing down
    roll, pitch, yaw = quaternion_to_euler(q)
    assert (roll, pitch, yaw) == pytest.approx((np.radians(20), np.radians(10), np.pi / 2))


def _wire(msg, form: str):
    """The message as a subscription gets it: the object, or its bytes (a raw subscription)."""
    from rclpy.serialization import serialize_message

    return msg if form == "message" else serialize_message(msg)


@pytest.mark.parametrize("form", ["message", "bytes"])
def test_odometry_round_trip_and_validation(form: str):
    q = attitude_quaternion(0.3, 0.05, -0.2)
    odom = VehicleOdometry(12.5, [1, 2, 3], [14, 1, -0.5], q, [0.01, 0.02, 0.1])
    back = odometry_from_msg(_wire(odometry_to_msg(odom), form))
    assert back.stamp_s == pytest.approx(12.5)
    np.testing.assert_allclose(back.position, odom.position)
    np.testing.assert_allclose(back.velocity, odom.velocity)
    np.testing.assert_allclose(back.orientation_xyzw, q)
    np.testing.assert_allclose(back.angular_velocity, odom.angular_velocity)
    assert back.yaw_rad == pytest.approx(0.3)
    msg = odometry_to_msg(odom, frame_id="odom")
    with pytest.raises(CodecError, match="frame_id"):
        odometry_from_msg(_wire(msg, form))
    msg = odometry_to_msg(odom)
    msg.pose.pose.position.x = float("nan")
    with pytest.raises(CodecError, match="finite"):
        odometry_from_msg(_wire(msg, form))


def test_serialized_odometry_and_command_are_the_messages():
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    odom = VehicleOdometry(12.5, [1, 2, 3], [14, 1, -0.5], attitude_quaternion(0.3, 0.05, -0.2), [0.01, 0.02, 0.1])
    for frame in ("map", "world_enu"):
        assert deserialize_message(odometry_to_cdr(odom, frame), Odometry) == odometry_to_msg(odom, frame)
    cmd = ControlCommand(3.0, FIXED_WING_CONTROLS, [3.0, 0.05, -0.3], [0.1, 0.0, 0.2])
    assert deserialize_message(command_to_cdr(cmd), JointState) == command_to_msg(cmd)


@pytest.mark.parametrize("form", ["message", "bytes"])
def test_command_round_trip_reorders_and_rejects(form: str):
    cmd = ControlCommand(3.0, FIXED_WING_CONTROLS, [3.0, 0.05, -0.3], [0.1, 0.0, 0.2])
    back = command_from_msg(_wire(command_to_msg(cmd), form), FIXED_WING_CONTROLS)
    np.testing.assert_allclose(back.values, cmd.values)
    np.testing.assert_allclose(back.rates, cmd.rates)
    assert back.stamp_s == pytest.approx(3.0)
    msg = command_to_msg(cmd)
    msg.name = ["bank_angle", "thrust", "angle_of_attack"]
    msg.position = [-0.3, 3.0, 0.05]  # same values, listed in the message order
    msg.velocity = [0.2, 0.1, 0.0]
    reordered = command_from_msg(_wire(msg, form), FIXED_WING_CONTROLS)
    np.testing.assert_allclose(reordered.values, cmd.values)
    np.testing.assert_allclose(reordered.rates, cmd.rates)
    msg.name = ["thrust", "angle_of_attack", "rudder"]
    with pytest.raises(CodecError, match="names"):
        command_from_msg(_wire(msg, form), FIXED_WING_CONTROLS)
    msg = command_to_msg(cmd)
    msg.position = [1.0, 2.0]
    with pytest.raises(CodecError, match="positions"):
        command_from_msg(_wire(msg, form))
    msg = command_to_msg(cmd)
    msg.position = [1.0, float("inf"), 0.0]
    with pytest.raises(CodecError, match="finite"):
        command_from_msg(_wire(msg, form))
    msg = command_to_msg(cmd)
    msg.velocity = []  # no rates: zero
    np.testing.assert_array_equal(command_from_msg(_wire(msg, form)).rates, 0.0)
    if form == "bytes":
        with pytest.raises(CodecError):
            command_from_msg(_wire(command_to_msg(cmd), form)[:30])


def test_path_round_trip():
    pts = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 1.0]])
    msg = path_to_msg(pts, [0.0, 1.0, 2.5])
    got, t = path_from_msg(msg)
    np.testing.assert_allclose(got[:, :2], pts)
    np.testing.assert_allclose(t, [0.0, 1.0, 2.5])
    with pytest.raises(CodecError):
        path_to_msg(pts, [0.0])


def test_trail_path_equals_path_to_msg_of_the_whole_trail_as_it_grows_and_loses_its_front() -> None:
    from hpf_controller.codec import TrailPath

    rng = np.random.default_rng(3)
    pts = np.cumsum(rng.normal(size=(60, 3)), axis=0)
    stamps = np.arange(60) * 0.5
    trail = TrailPath("map")
    # grows by 0, 1 and many points; then a length cap drops the front; then a new trail (earlier stamps) starts
    for lo, hi in [(0, 1), (0, 1), (0, 2), (0, 7), (0, 30), (5, 31), (12, 60), (12, 60), (0, 3)]:
        got = trail.update(pts[lo:hi], stamps[lo:hi])
        want = path_to_msg(pts[lo:hi], stamps[lo:hi], stamp_s=stamps[hi - 1], frame_id="map")
        assert got == want, (lo, hi)
    with pytest.raises(CodecError):
        trail.update(np.full((2, 3), np.nan), [0.0, 1.0])


def test_odometry_rows_keep_what_odometry_from_msg_keeps():
    """The report's batch read: bytes and messages alike, the same rows as one odometry_from_msg each."""
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(5)
    msgs, want = [], []
    for k in range(40):
        odom = VehicleOdometry(0.02 * k, rng.normal(size=3) * 100, rng.normal(size=3),
                               attitude_quaternion(0.1 * k, 0, 0), [0, 0, 0])
        msg = odometry_to_msg(odom, frame_id="odom" if k % 7 == 3 else "map")
        if k % 11 == 5:
            msg.twist.twist.linear.z = float("nan")
        if k % 13 == 6:
            msg.pose.pose.orientation.x = msg.pose.pose.orientation.y = 0.0
            msg.pose.pose.orientation.z = msg.pose.pose.orientation.w = 0.0
        msgs.append(serialize_message(msg) if k % 2 else msg)
        try:
            o = odometry_from_msg(msg)
            want.append((k, o.stamp_s, *o.position, *o.velocity))
        except CodecError:
            pass
    kept, rows = odometry_rows(msgs)
    assert 25 < len(kept) < 40  # some of each kind refused
    assert kept.tolist() == [w[0] for w in want]
    np.testing.assert_array_equal(rows, np.array([w[1:] for w in want]))
