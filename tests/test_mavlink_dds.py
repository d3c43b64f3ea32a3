"""mavlink_bridge_node as a subprocess: real DDS on one side, a pymavlink peer on loopback UDP on the other."""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ros_harness import VENV_BIN, wait_for

os.environ.setdefault("MAVLINK20", "1")

BRIDGE = str(VENV_BIN / "mavlink_bridge_node")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Peer:
    """A pymavlink endpoint (ground station or autopilot) with a receive thread and optional periodic sends."""

    def __init__(self, connection: str, system: int, component: int):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(connection, source_system=system, source_component=component,
                                               dialect="common")
        self.lock = threading.Lock()
        self.received: list[tuple[float, object]] = []
        self.acks: list[int] = []
        self.beating = threading.Event()
        self.beating.set()
        self.periodic: list = []  # callables run at 20 Hz in the peer thread
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_beat = next_tick = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            with self.lock:
                send = self.conn.mav
            if self.beating.is_set() and now >= next_beat:
                next_beat = now + 0.25
                self.heartbeat()
            if now >= next_tick:
                next_tick = now + 0.05
                for fn in list(self.periodic):
                    fn(send)
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            with self.lock:
                self.received.append((time.monotonic(), msg))
                ack = self.acks.pop(0) if msg.get_type() == "COMMAND_LONG" and self.acks else None
            if ack is not None:
                self.conn.mav.command_ack_send(msg.command, ack)

    def heartbeat(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        if self.conn.source_system == 255:
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        else:
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)

    def of_type(self, mtype: str, since: float = 0.0) -> list[tuple[float, object]]:
        with self.lock:
            return [(t, m) for t, m in self.received if m.get_type() == mtype and t >= since]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


class RosSide:
    """In-process test node: publishes uav/odom and uav/cmd, records uav/odom and mavlink/status."""

    def __init__(self, context):
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.node = Node("mavlink_test", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.odom_pub = self.node.create_publisher(Odometry, "uav/odom", qos)
        self.cmd_pub = self.node.create_publisher(JointState, "uav/cmd", qos)
        self.odom: list = []
        self.status: list[dict[str, str]] = []
        self.node.create_subscription(Odometry, "uav/odom", self.odom.append, qos)
        self.node.create_subscription(
            DiagnosticArray, "mavlink/status",
            lambda m: self.status.extend(
                {"level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level),
                 "message": s.message, **{kv.key: kv.value for kv in s.values}} for s in m.status), qos)

    def spin(self, seconds: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def spin_for(self, seconds: float, every=None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if every is not None:
                every()
            self.spin(0.05)

    def wait(self, cond, timeout_s: float, what: str, every=None) -> None:
        def poll() -> None:
            if every is not None:
                every()
            self.spin(0.05)

        wait_for(cond, timeout_s, what, poll=poll)

    def close(self) -> None:
        self.node.destroy_node()


def odometry(t: float):
    """A plane flying a circle of radius 200 m at 15 m/s, 100 m up, counter-clockwise (ENU)."""
    from hpf_controller.state import VehicleOdometry, attitude_quaternion

    w = 15.0 / 200.0
    yaw = w * t + math.pi / 2
    return VehicleOdometry(
        t, [200.0 * math.cos(w * t), 200.0 * math.sin(w * t), 100.0], [15.0 * math.cos(yaw), 15.0 * math.sin(yaw), 0.0],
        attitude_quaternion(yaw, math.radians(3), -math.radians(15)), [0.0, 0.0, w],
    )


def fw_command(t: float, thrust=7.5, alpha=0.06, bank=0.25):
    from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand

    return ControlCommand(t, FIXED_WING_CONTROLS, [thrust, alpha, bank], [0.0, 0.0, 0.0])


def sender_period_s(messages: list) -> float:
    """Median spacing of ``time_boot_ms`` (the SENDER's clock) of a stream: its period whatever the load.

    A worker that is starved for a while restarts its schedule instead of bursting (a few long gaps); the median
    is the period the stream keeps, and no receive-side delay enters it.
    """
    boot = np.array([m.time_boot_ms for m in messages], dtype=np.float64)
    return float(np.median(np.diff(boot))) * 1e-3


def per_heartbeat(peer: Peer, mtype: str, since: float) -> list[int]:
    """How many ``mtype`` messages arrived between consecutive HEARTBEATs (in arrival order, one UDP stream)."""
    with peer.lock:
        kinds = [m.get_type() for t, m in peer.received if t >= since]
    beats = [k for k, kind in enumerate(kinds) if kind == "HEARTBEAT"]
    return [kinds[a:b].count(mtype) for a, b in zip(beats, beats[1:])]


def last_status(ros: RosSide) -> dict[str, str]:
    return ros.status[-1] if ros.status else {}


@pytest.mark.dds
def test_mavlink_gcs_streams_the_simulated_vehicle_and_survives_faults(launch, rclpy_context) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from hpf_controller import codec, frames

    port = free_udp_port()
    peer = Peer(f"udpin:127.0.0.1:{port}", 255, 190)  # a ground station
    bridge = launch([BRIDGE, "--ros-args", "-p", "mode:=gcs", "-p", f"connection:=udpout:127.0.0.1:{port}",
                     "-p", "telemetry_rate_hz:=10.0", "-p", "link_timeout_s:=1.0", "-p", "max_thrust_n:=15.0"],
                    name="bridge-gcs")
    ros = RosSide(rclpy_context)
    t0 = time.monotonic()
    sim_t = [0.0]

    def publish() -> None:
        t = time.monotonic() - t0
        if t - sim_t[0] >= 0.05:
            sim_t[0] = t
            ros.odom_pub.publish(codec.odometry_to_msg(odometry(t)))
            ros.cmd_pub.publish(codec.command_to_msg(fw_command(t)))

    try:
        ros.wait(lambda: ros.odom_pub.get_subscription_count() > 0 and ros.cmd_pub.get_subscription_count() > 0,
                 30, f"the bridge to subscribe ({bridge.output()})")
        ros.wait(lambda: len(peer.of_type("GLOBAL_POSITION_INT")) > 5, 20, f"telemetry ({bridge.output()})",
                 every=publish)
        start = time.monotonic()
        # seven heartbeats, six periods: this process's own stalls (its odometry late, the bridge's telemetry paused
        # as stale) only lower a period's count ([9, 10, 5, 5] and [10, 7, 3, 7, 7, 6] on a busy host), so the
        # fullest period gives the heartbeat's rate in telemetry periods: about ten (1 Hz against 10 Hz), never more
        ros.wait(lambda: len(peer.of_type("HEARTBEAT", since=start)) >= 7, 30, "seven heartbeats", every=publish)
        # rates in the bridge's own clock, not the test's wall clock: telemetry at 10 Hz by its time_boot_ms, the
        # heartbeat at 1 Hz as ten telemetry periods (the same worker sends both, so a loaded machine slows both)
        assert 0.08 <= sender_period_s([m for _, m in peer.of_type("ATTITUDE", since=start)]) <= 0.12
        counts = per_heartbeat(peer, "ATTITUDE", start)
        assert len(counts) >= 6 and 8 <= max(counts) <= 12, counts
        beat = peer.of_type("HEARTBEAT")[-1][1]
        assert beat.type == mavlink.MAV_TYPE_FIXED_WING and beat.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
        assert beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and beat.system_status == mavlink.MAV_STATE_ACTIVE
        n_att = len(peer.of_type("ATTITUDE", since=start))
        for mtype in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
            period = sender_period_s([m for _, m in peer.of_type(mtype, since=start)])
            assert 0.08 <= period <= 0.12, (mtype, period)
        for mtype in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD", "SYS_STATUS"):
            # one producer call sends them all: as many of each as of ATTITUDE (the window cuts one call at most)
            assert abs(len(peer.of_type(mtype, since=start)) - n_att) <= 1, mtype
        # Values match the odometry the bridge last received (to within one 50 ms publish step).
        ltp = frames.LocalTangentPlane(47.397742, 8.545594, 488.0)
        for _, lp in peer.of_type("LOCAL_POSITION_NED", since=start)[-10:]:
            enu = frames.ned_to_enu([lp.x, lp.y, lp.z])
            assert abs(np.hypot(enu[0], enu[1]) - 200.0) < 0.01 and abs(enu[2] - 100.0) < 1e-3
            assert math.hypot(lp.vx, lp.vy) == pytest.approx(15.0, abs=1e-3) and lp.vz == pytest.approx(0.0, abs=1e-6)
        _, att = peer.of_type("ATTITUDE")[-1]
        _, lp = peer.of_type("LOCAL_POSITION_NED")[-1]
        assert att.roll == pytest.approx(-math.radians(15), abs=1e-5)
        assert att.pitch == pytest.approx(math.radians(3), abs=1e-5)
        track_ned = math.atan2(lp.vy, lp.vx)  # the nose points along the ground track in this case
        assert abs(frames.wrap_angle(att.yaw - track_ned)) < 0.02
        assert att.yawspeed == pytest.approx(-15.0 / 200.0, abs=1e-5)
        _, gp = peer.of_type("GLOBAL_POSITION_INT")[-1]
        back = ltp.geodetic_to_enu([gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3])
        assert abs(np.hypot(back[0], back[1]) - 200.0) < 0.05 and back[2] == pytest.approx(100.0, abs=2e-3)
        assert gp.relative_alt == 100000
        _, hud = peer.of_type("VFR_HUD")[-1]
        assert hud.throttle == 50 and hud.groundspeed == pytest.approx(15.0, abs=1e-3)
        assert hud.heading == int(math.degrees(att.yaw) % 360.0) % 360
        ros.wait(lambda: last_status(ros).get("link_up") == "True", 10, "link up on mavlink/status", every=publish)

        # Faults over the real socket: random bytes, wrong-CRC frames, unknown ids, another system.
        rng = np.random.default_rng(5)
        for _ in range(30):
            peer.conn.write(rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        good = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        bad = bytearray(good.pack(mavlink.MAVLink(None, srcSystem=255, srcComponent=190)))
        bad[-2] ^= 0x55
        for _ in range(10):
            peer.conn.write(bytes(bad))
        before = len(peer.of_type("LOCAL_POSITION_NED"))
        ros.wait(lambda: int(last_status(ros).get("rx_bad_data", 0)) >= 10, 10, "bad frames counted", every=publish)
        st = last_status(ros)
        assert int(st["dropped"]) >= int(st["rx_bad_data"]) >= 10 and int(st["parser_receive_errors"]) >= 10
        ros.wait(lambda: len(peer.of_type("LOCAL_POSITION_NED")) > before + 5, 10, "telemetry after the faults",
                 every=publish)
        assert bridge.alive()  # still streaming

        # The ground station goes silent: link down after the 1 s timeout, then back. Measured in the bridge's own
        # clock: the status it publishes on the change reports the age of the last heartbeat it received, at least
        # the timeout (never early) and under the timeout + one 1 s status period (the worker checks every 10 ms).
        peer.beating.clear()
        ros.wait(lambda: last_status(ros).get("link_up") == "False", 10, "link down", every=publish)
        age = float(last_status(ros)["heartbeat_age_s"])
        assert 1.0 <= age < 1.0 + 1.0, age
        assert int(last_status(ros)["level"]) == 1  # WARN
        peer.beating.set()
        ros.wait(lambda: last_status(ros).get("link_up") == "True", 5, "link back up", every=publish)
        out = bridge.output()
        assert out.count("MAVLink link up") == 2 and out.count("MAVLink link down") == 1, out
        assert bridge.alive()
    finally:
        ros.close()
        peer.close()


@pytest.mark.dds
def test_mavlink_offboard_setpoints_odometry_and_commands(launch, rclpy_context) -> None:
    from hpf_controller.mavlink import decode_attitude_target
    from pymavlink.dialects.v20 import common as mavlink
    from std_srvs.srv import SetBool, Trigger

    from hpf_controller import codec, frames

    port = free_udp_port()
    bridge = launch([BRIDGE, "--ros-args", "-p", "mode:=offboard", "-p", f"connection:=udpin:127.0.0.1:{port}",
                     "-p", "setpoint_rate_hz:=20.0", "-p", "cmd_timeout_s:=0.5", "-p", "max_thrust_n:=15.0",
                     "-p", "command_timeout_s:=2.0"], name="bridge-offboard")
    ros = RosSide(rclpy_context)
    ros.wait(lambda: ros.cmd_pub.get_subscription_count() > 0, 30, f"the bridge to subscribe ({bridge.output()})")
    peer = Peer(f"udpout:127.0.0.1:{port}", 1, 1)  # the autopilot (PX4 ids)
    # The autopilot flies north-east at 12 m/s, climbing 2 m/s, at NED (30, 40, -60), yaw 45 deg.
    climb_gamma = math.atan2(2.0, 12.0)

    def autopilot(mav) -> None:
        ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        mav.attitude_send(ms, 0.1, 0.2, math.radians(45), 0.01, 0.02, 0.03)
        vn = ve = 12.0 / math.sqrt(2.0)
        mav.local_position_ned_send(ms, 30.0, 40.0, -60.0, vn, ve, -2.0)

    peer.periodic.append(autopilot)
    t0 = time.monotonic()
    last = [0.0]
    publishing = [True]

    def publish_cmd() -> None:
        t = time.monotonic() - t0
        if publishing[0] and t - last[0] >= 0.05:
            last[0] = t
            ros.cmd_pub.publish(codec.command_to_msg(fw_command(t, thrust=6.0, alpha=0.08, bank=0.3)))

    try:
        ros.wait(lambda: len(peer.of_type("SET_ATTITUDE_TARGET")) > 5, 20, f"setpoints ({bridge.output()})",
                 every=publish_cmd)
        start = time.monotonic()
        ros.wait(lambda: len(peer.of_type("SET_ATTITUDE_TARGET", since=start)) >= 30, 20, "30 setpoints",
                 every=publish_cmd)
        sp = peer.of_type("SET_ATTITUDE_TARGET", since=start)
        period = sender_period_s([m for _, m in sp])  # the bridge's clock (time_boot_ms)
        assert 0.04 <= period <= 0.06, period  # 20 Hz asked
        msg = sp[-1][1]
        assert (msg.target_system, msg.target_component) == (1, 1) and msg.type_mask == 7
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        roll, pitch, yaw, thrust = decode_attitude_target(msg)
        assert roll == pytest.approx(0.3, abs=1e-5)  # bank is right wing down positive, as the FRD roll
        assert pitch == pytest.approx(climb_gamma + 0.08, abs=1e-5)
        assert yaw == pytest.approx(math.radians(45), abs=1e-5)  # the autopilot's heading, held
        assert thrust == pytest.approx(6.0 / 15.0, abs=1e-6)
        beat = peer.of_type("HEARTBEAT")[-1][1]
        assert beat.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER

        # The autopilot's state comes back as uav/odom in ENU/FLU.
        ros.wait(lambda: len(ros.odom) > 3, 10, "uav/odom from the autopilot", every=publish_cmd)
        od = codec.odometry_from_msg(ros.odom[-1])
        np.testing.assert_allclose(od.position, [40.0, 30.0, 60.0], atol=1e-4)
        np.testing.assert_allclose(od.velocity, [12 / math.sqrt(2), 12 / math.sqrt(2), 2.0], atol=1e-4)
        q_ned = frames.quaternion_from_euler(0.1, 0.2, math.radians(45))
        np.testing.assert_allclose(abs(np.dot(od.orientation_xyzw, frames.orientation_ned_frd_to_enu_flu(q_ned))),
                                   1.0, atol=1e-6)
        np.testing.assert_allclose(od.angular_velocity, [0.01, -0.02, -0.03], atol=1e-6)
        assert ros.odom[-1].header.frame_id == "map" and ros.odom[-1].child_frame_id == "base_link"

        # Arm: the autopilot accepts once, then denies; offboard request carries PX4's OFFBOARD main mode.
        arm = ros.node.create_client(SetBool, "mavlink/arm")
        mode = ros.node.create_client(Trigger, "mavlink/set_offboard")
        ros.wait(lambda: arm.service_is_ready() and mode.service_is_ready(), 20, "the bridge's services")

        def call(client, request):
            fut = client.call_async(request)
            ros.wait(fut.done, 10, f"the service response ({bridge.output()})", every=publish_cmd)
            return fut.result()

        peer.acks.extend([mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_ACCEPTED])
        first = call(arm, SetBool.Request(data=True))
        second = call(arm, SetBool.Request(data=True))
        assert first.success and "MAV_RESULT_ACCEPTED" in first.message, first.message
        assert not second.success and "MAV_RESULT_DENIED" in second.message, second.message
        off = call(mode, Trigger.Request())
        assert off.success, off.message
        longs = [m for _, m in peer.of_type("COMMAND_LONG")]
        assert [m.command for m in longs] == [mavlink.MAV_CMD_COMPONENT_ARM_DISARM] * 2 + [mavlink.MAV_CMD_DO_SET_MODE]
        assert longs[0].param1 == 1.0 and longs[2].param1 == 1.0 and longs[2].param2 == 6.0
        assert all((m.target_system, m.target_component) == (1, 1) for m in longs)
        # No ACK at all: reported as such within the deadline.
        silent = call(arm, SetBool.Request(data=False))
        assert not silent.success and "no COMMAND_ACK" in silent.message

        # Garbage on the offboard link too: counted, setpoints continue.
        rng = np.random.default_rng(9)
        for _ in range(20):
            peer.conn.write(rng.integers(0, 256, size=64, dtype=np.uint8).tobytes())
        n = len(peer.of_type("SET_ATTITUDE_TARGET"))
        ros.wait(lambda: len(peer.of_type("SET_ATTITUDE_TARGET")) > n + 10, 10, "setpoints after the garbage",
                 every=publish_cmd)
        assert bridge.alive()

        # uav/cmd goes stale: setpoints stop (after cmd_timeout 0.5 s), and the bridge says so.
        publishing[0] = False
        stop = time.monotonic()
        ros.spin_for(2.0)
        # The last uav/cmd may still be in flight at `stop`: allow 0.5 s of DDS latency beyond cmd_timeout_s.
        late = [t for t, _ in peer.of_type("SET_ATTITUDE_TARGET", since=stop + 0.5 + 0.5)]
        assert late == [], f"{len(late)} setpoints after uav/cmd went stale"
        ros.wait(lambda: "stopped sending SET_ATTITUDE_TARGET" in bridge.output(), 5, "the stale log line")
        ros.wait(lambda: last_status(ros).get("setpoints") == "stale", 5, "stale on mavlink/status")
        assert int(last_status(ros)["rx_bad_data"]) > 0
        publishing[0] = True
        resumed = time.monotonic()
        ros.wait(lambda: peer.of_type("SET_ATTITUDE_TARGET", since=resumed), 5, "setpoints again", every=publish_cmd)
        assert bridge.output().count("stopped sending SET_ATTITUDE_TARGET") == 1
    finally:
        ros.close()
        peer.close()


@pytest.mark.dds
def test_mavlink_connection_that_cannot_open_never_stalls_ros(launch, rclpy_context) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once closed
    # Also proves the shipped parameter file loads (node name, types): overrides follow it.
    params = Path(__file__).resolve().parents[1] / "src/hpf_controller/config/mavlink_bridge.yaml"
    bridge = launch([BRIDGE, "--ros-args", "--params-file", str(params), "-p", "mode:=offboard",
                     "-p", f"connection:=tcp:127.0.0.1:{port}", "-p", "heartbeat_rate_hz:=2.0"], name="bridge-tcp")
    ros = RosSide(rclpy_context)
    try:
        ros.wait(lambda: len(ros.status) >= 3, 30, f"three mavlink/status reports ({bridge.output()})")
        st = last_status(ros)
        assert st["level"] == 2 and st["connected"] == "False" and st["message"].startswith("cannot open"), st
        assert ros.cmd_pub.get_subscription_count() > 0 and bridge.alive()
        assert bridge.output().count("cannot open") == 1  # reported once, retried silently
        assert "mode offboard on tcp:" in bridge.output()
    finally:
        ros.close()


@pytest.mark.dds
@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (["-p", "mode:=vehicle"], "mode must be one of"),
        (["-p", "setpoint_rate_hz:=5.0", "-p", "mode:=offboard"], "setpoint_rate_hz"),
        (["-p", "connection:=udpin:nowhere"], "connection"),
    ],
)
def test_mavlink_bad_parameters_exit_with_one_clear_line(ros_domain, args, reason) -> None:
    import subprocess

    from ros_harness import ros_env

    proc = subprocess.run([BRIDGE, "--ros-args", *args], env=ros_env(ros_domain), capture_output=True, text=True,
                          timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert "cannot start:" in out and reason in out and "Traceback" not in out, out
