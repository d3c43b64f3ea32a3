"""A real ground station (MAVProxy, headless) sees the bridge's simulated fixed-wing and its position moving.

The bridge runs in ``gcs`` mode fed by a test odometry publisher (a plane flying east
at 15 m/s, 100 m up). MAVProxy connects with ``--master=udpin:127.0.0.1:PORT``, without
its default modules and without state on disk; its shell reads commands from a pipe
(``status HEARTBEAT``, ``status GLOBAL_POSITION_INT``) and prints the last message of
each type, which the test parses.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import socket
import subprocess
import time

import pytest
from ros_harness import VENV_BIN, ros_env, wait_for

BRIDGE = str(VENV_BIN / "mavlink_bridge_node")
MAVPROXY = VENV_BIN / "mavproxy.py"
HOME = (47.397742, 8.545594, 488.0)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fields(text: str, mtype: str) -> list[dict[str, float]]:
    """Every ``MTYPE {a : 1, b : 2}`` MAVProxy printed, as dicts of numbers."""
    out = []
    for body in re.findall(mtype + r" \{([^}]*)\}", text):
        entry = {}
        for pair in body.split(","):
            key, _, value = pair.partition(":")
            with contextlib.suppress(ValueError):
                entry[key.strip()] = float(value)
        out.append(entry)
    return out


@pytest.mark.dds
@pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy is not installed in the virtual environment")
def test_mavproxy_sees_the_fixed_wing_and_its_position_moving(launch, ros_domain, rclpy_context, tmp_path) -> None:
    from hpf_controller.state import VehicleOdometry, attitude_quaternion
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from hpf_controller import codec, frames

    port = free_udp_port()
    bridge = launch([BRIDGE, "--ros-args", "-p", "mode:=gcs", "-p", f"connection:=udpout:127.0.0.1:{port}",
                     "-p", f"home_latitude_deg:={HOME[0]}", "-p", f"home_longitude_deg:={HOME[1]}",
                     "-p", f"home_altitude_m:={HOME[2]}"], name="bridge-mavproxy")
    node = Node("mavproxy_test_odom", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    pub = node.create_publisher(Odometry, "uav/odom", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    t0 = time.monotonic()
    last = [-1.0]

    def fly() -> None:
        t = time.monotonic() - t0
        if t - last[0] >= 0.05:
            last[0] = t
            pub.publish(codec.odometry_to_msg(VehicleOdometry(
                t, [15.0 * t, 0.0, 100.0], [15.0, 0.0, 0.0], attitude_quaternion(0.0, 0.0, 0.0), [0.0, 0.0, 0.0])))
        executor.spin_once(timeout_sec=0.02)

    log_path = tmp_path / "mavproxy.log"
    log = open(log_path, "w+b")
    env = ros_env(ros_domain)
    gcs = subprocess.Popen(
        [str(VENV_BIN / "python"), str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--no-state",
         "--default-modules=", "--mav20", "--source-system=255"],
        stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path, env=env, start_new_session=True,
    )

    def output() -> str:
        log.flush()
        return log_path.read_text(errors="replace")

    def ask(command: str) -> None:
        assert gcs.stdin is not None
        gcs.stdin.write((command + "\n").encode())
        gcs.stdin.flush()

    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 30, f"the bridge to subscribe ({bridge.output()})",
                 poll=fly)
        wait_for(lambda: "Detected vehicle 1:1" in output(), 30, f"MAVProxy to detect the vehicle ({output()})",
                 poll=fly)
        wait_for(lambda: "ARMED" in output(), 10, f"MAVProxy to see it armed ({output()})", poll=fly)
        ask("status HEARTBEAT")
        wait_for(lambda: fields(output(), "HEARTBEAT"), 10, f"MAVProxy's HEARTBEAT status ({output()})", poll=fly)
        beat = fields(output(), "HEARTBEAT")[-1]
        assert beat["type"] == 1  # MAV_TYPE_FIXED_WING
        assert beat["autopilot"] == 0  # MAV_AUTOPILOT_GENERIC
        assert int(beat["base_mode"]) & 128  # MAV_MODE_FLAG_SAFETY_ARMED
        assert beat["system_status"] == 4  # MAV_STATE_ACTIVE

        for k in range(3):
            ask("status GLOBAL_POSITION_INT")
            wait_for(lambda k=k: len(fields(output(), "GLOBAL_POSITION_INT")) > k, 10,
                     f"MAVProxy's position status ({output()})", poll=fly)
            end = time.monotonic() + 1.0  # keep flying between the questions
            while time.monotonic() < end:
                fly()
        positions = fields(output(), "GLOBAL_POSITION_INT")
        lons = [p["lon"] * 1e-7 for p in positions]
        lats = [p["lat"] * 1e-7 for p in positions]
        assert all(b > a for a, b in zip(lons, lons[1:])), lons  # moving east
        assert all(abs(lat - HOME[0]) < 1e-6 for lat in lats), lats  # along the home parallel
        ltp = frames.LocalTangentPlane(*HOME)
        east = [float(ltp.geodetic_to_enu([lat, lon, HOME[2]])[0]) for lat, lon in zip(lats, lons)]
        times = [p["time_boot_ms"] * 1e-3 for p in positions]
        speed = (east[-1] - east[0]) / (times[-1] - times[0])
        assert speed == pytest.approx(15.0, rel=0.15), (east, times)  # odometry and bridge clocks differ slightly
        assert all(p["relative_alt"] == 100000 for p in positions)
        assert all(p["hdg"] == 9000 for p in positions)  # heading east
        assert math.isclose(positions[-1]["vy"], 1500) and bridge.alive()
    finally:
        with contextlib.suppress(Exception):
            gcs.stdin.close()  # type: ignore[union-attr]
        try:
            gcs.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(gcs.pid, signal.SIGKILL)
            gcs.wait(5)
        log.close()
        node.destroy_node()


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy is not installed in the virtual environment")
def test_mavproxy_sees_the_default_mission_fly(ros_domain, tmp_path) -> None:
    """``hpf-mission --mavlink`` (default scenario, bridge in gcs mode): MAVProxy sees the plane and it moves."""
    port = free_udp_port()
    env = ros_env(ros_domain)
    mission_log = open(tmp_path / "mission.log", "w+b")
    mission = subprocess.Popen(
        [str(VENV_BIN / "hpf-mission"), "--mavlink", "--mavlink-connection", f"udpout:127.0.0.1:{port}",
         "--no-bag", "--no-figures", "--out", str(tmp_path / "out"), "--wall-timeout", "120"],
        stdout=mission_log, stderr=subprocess.STDOUT, cwd=tmp_path, env=env, start_new_session=True,
    )
    log_path = tmp_path / "mavproxy.log"
    log = open(log_path, "w+b")
    gcs = subprocess.Popen(
        [str(VENV_BIN / "python"), str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--no-state",
         "--default-modules=", "--mav20"],
        stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path, env=env, start_new_session=True,
    )

    def output() -> str:
        log.flush()
        return log_path.read_text(errors="replace")

    def mission_output() -> str:
        mission_log.flush()
        return (tmp_path / "mission.log").read_text(errors="replace")[-3000:]

    def ask(command: str) -> None:
        assert gcs.stdin is not None
        gcs.stdin.write((command + "\n").encode())
        gcs.stdin.flush()

    def alive() -> None:
        assert mission.poll() is None, f"hpf-mission exited early:\n{mission_output()}"
        time.sleep(0.1)

    try:
        wait_for(lambda: "Detected vehicle 1:1" in output(), 90,
                 f"MAVProxy to detect the mission's vehicle\n{output()}\n{mission_output()}", poll=alive)
        ask("status HEARTBEAT")
        wait_for(lambda: fields(output(), "HEARTBEAT"), 10, f"MAVProxy's HEARTBEAT status ({output()})", poll=alive)
        beat = fields(output(), "HEARTBEAT")[-1]
        assert beat["type"] == 1 and beat["autopilot"] == 0  # fixed wing, generic autopilot
        positions: list[dict[str, float]] = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            # MAVProxy prints a message type only once it has received one: ask again until it has
            ask("status GLOBAL_POSITION_INT")
            n = len(positions)
            try:
                wait_for(lambda n=n: len(fields(output(), "GLOBAL_POSITION_INT")) > n, 3,
                         "MAVProxy's position status", poll=alive)
            except AssertionError:
                continue
            positions = fields(output(), "GLOBAL_POSITION_INT")
            moved = [(p["lat"], p["lon"]) for p in positions]
            if len(set(moved)) >= 3:
                break
            end = time.monotonic() + 0.5  # let it fly a little between the questions (7 m or more at 15 m/s)
            while time.monotonic() < end:
                alive()
        assert len({(p["lat"], p["lon"]) for p in positions}) >= 3, positions  # the plane is moving
        for p in positions:  # somewhere over the map near home, 100 m-ish up
            assert abs(p["lat"] * 1e-7 - HOME[0]) < 0.05 and abs(p["lon"] * 1e-7 - HOME[1]) < 0.05
    finally:
        for proc in (mission, gcs):
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGINT)
        for proc in (mission, gcs):
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        log.close()
        mission_log.close()
