"""MAVLink core: message encoding/decoding and the link thread against a pymavlink peer on loopback UDP."""

from __future__ import annotations

import logging
import math
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand, VehicleOdometry, attitude_quaternion
from hypothesis import given, settings
from hypothesis import strategies as st

from hpf_controller import frames
from hpf_controller import mavlink as ml

os.environ.setdefault("MAVLINK20", "1")  # this file's pymavlink peers speak MAVLink 2 (the link sets it when it opens)
mavlink = ml.mavlink
HOME = frames.LocalTangentPlane(47.397742, 8.545594, 488.0)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(cond, timeout_s: float, what: str, poll=None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        if poll is not None:
            poll()
        else:
            time.sleep(0.01)
    assert cond(), f"timed out after {timeout_s} s waiting for {what}"


def odom_east(stamp=0.0) -> VehicleOdometry:
    # Flying east at 15 m/s, climbing 1 m/s, nose 5 deg up, right wing 10 deg down, yawing left 0.1 rad/s.
    return VehicleOdometry(
        stamp, [100.0, 200.0, 50.0], [15.0, 0.0, 1.0], attitude_quaternion(0.0, math.radians(5), math.radians(10)),
        [0.0, 0.0, 0.1], airspeed_mps=16.0,
    )


def fw_cmd(thrust=10.0, alpha=0.05, bank=0.3) -> ControlCommand:
    return ControlCommand(1.0, FIXED_WING_CONTROLS, [thrust, alpha, bank], [0.0, 0.0, 0.0])


# ----------------------------------------------------------------------------- encoders


def test_mavlink_link_encode_vehicle_hand_worked() -> None:
    att, lpos, gpos, hud = ml.encode_vehicle(odom_east(), HOME, 1234, 50)
    assert att.time_boot_ms == 1234
    assert att.yaw == pytest.approx(math.pi / 2, abs=1e-6)  # heading east = NED yaw 90 deg
    assert att.pitch == pytest.approx(math.radians(5), abs=1e-6)
    assert att.roll == pytest.approx(math.radians(10), abs=1e-6)
    # Left yaw rate about FLU z up = negative about FRD z down (roll/pitch rates zero here).
    assert att.yawspeed == pytest.approx(-0.1, abs=1e-6)
    np.testing.assert_allclose([lpos.x, lpos.y, lpos.z], [200.0, 100.0, -50.0], atol=1e-4)
    np.testing.assert_allclose([lpos.vx, lpos.vy, lpos.vz], [0.0, 15.0, -1.0], atol=1e-5)
    lat, lon, alt = HOME.enu_to_geodetic([100.0, 200.0, 50.0])
    assert gpos.lat == round(lat * 1e7) and gpos.lon == round(lon * 1e7)
    assert gpos.alt == round(538.0 * 1000) and gpos.relative_alt == 50000
    assert (gpos.vx, gpos.vy, gpos.vz) == (0, 1500, -100)
    assert gpos.hdg == 9000
    assert hud.heading == 90 and hud.throttle == 50
    assert hud.airspeed == pytest.approx(16.0) and hud.groundspeed == pytest.approx(15.0)
    assert hud.climb == pytest.approx(1.0) and hud.alt == pytest.approx(538.0)


def test_mavlink_link_gcs_heartbeat_and_staleness() -> None:
    tel = ml.GcsTelemetry(ml.TelemetryConfig(HOME, max_thrust_n=20.0, odom_timeout_s=1.0), lambda: 7)
    (hb,) = tel.heartbeat(0.0)
    assert hb.type == mavlink.MAV_TYPE_FIXED_WING and hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert [m.get_type() for m in tel.telemetry(0.0)] == ["SYS_STATUS"]
    tel.update_odometry(odom_east(), 10.0)
    tel.update_command(fw_cmd(thrust=30.0))
    (hb,) = tel.heartbeat(10.5)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    msgs = tel.telemetry(10.5)
    assert [m.get_type() for m in msgs] == ["ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD",
                                            "SYS_STATUS"]
    assert msgs[3].throttle == 100  # 30 N of a 20 N maximum is clipped
    assert [m.get_type() for m in tel.telemetry(11.6)] == ["SYS_STATUS"]  # stale after 1 s


@pytest.mark.parametrize(
    ("name", "velocity", "yaw_enu", "bank", "alpha", "thrust", "want_rpy_deg", "want_thrust"),
    [
        ("level east, bank right", (15, 0, 0), 0.0, 0.3, 0.05, 10.0, (math.degrees(0.3), math.degrees(0.05), 90), 0.5),
        ("north, climbing 45 deg", (0, 10, 10), 90.0, 0.0, 0.0, 25.0, (0, 45, 0), 1.0),
        ("west, descending, bank left", (-10, 0, -1), 180.0, -0.2, 0.1, -3.0,
         (-math.degrees(0.2), math.degrees(0.1 - math.atan(0.1)), -90), 0.0),
    ],
)
def test_mavlink_link_attitude_target_hand_worked(name, velocity, yaw_enu, bank, alpha, thrust, want_rpy_deg,
                                                  want_thrust) -> None:
    odom = VehicleOdometry(0.0, [0, 0, 0], velocity, attitude_quaternion(math.radians(yaw_enu), 0.0, 0.0), [0, 0, 0])
    q, t = ml.attitude_target_from_command(fw_cmd(thrust, alpha, bank), odom, max_thrust_n=20.0)
    roll, pitch, yaw = frames.euler_from_quaternion(frames.wxyz_to_xyzw(q))
    got = np.degrees([roll, pitch, yaw])
    got[2] = (got[2] + 180.0) % 360.0 - 180.0
    want = np.array(want_rpy_deg, dtype=float)
    want[2] = (want[2] + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(got, want, atol=1e-6, err_msg=name)
    assert t == pytest.approx(want_thrust)


def test_mavlink_link_attitude_target_rejects_other_vehicles() -> None:
    cmd = ControlCommand(0.0, ("u1", "u2"), [1.0, 2.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="bank_angle"):
        ml.attitude_target_from_command(cmd, odom_east(), max_thrust_n=20.0)


def test_mavlink_link_autopilot_odometry_inverts_encoder() -> None:
    odom = odom_east()
    att, lpos, gpos, hud = ml.encode_vehicle(odom, HOME, 0, 0)
    asm = ml.AutopilotOdometry(HOME)
    assert asm.update(lpos, 1.0, 0.0) is None  # no attitude yet
    assert asm.update(att, 1.0, 0.0) is None
    assert asm.update(hud, 1.0, 0.0) is None
    got = asm.update(lpos, 2.0, 0.1)
    assert got is not None and got.stamp_s == 2.0
    np.testing.assert_allclose(got.position, odom.position, atol=1e-4)
    np.testing.assert_allclose(got.velocity, odom.velocity, atol=1e-5)
    np.testing.assert_allclose(abs(np.dot(got.orientation_xyzw, odom.orientation_xyzw)), 1.0, atol=1e-9)
    np.testing.assert_allclose(got.angular_velocity, odom.angular_velocity, atol=1e-6)
    assert got.airspeed_mps == pytest.approx(16.0)
    # GLOBAL_POSITION_INT is ignored while local positions flow, used once they stop.
    assert asm.update(gpos, 3.0, 0.5) is None
    fallback = asm.update(gpos, 4.0, 5.0)
    assert fallback is not None
    np.testing.assert_allclose(fallback.position, odom.position, atol=0.02)  # 1e-7 deg and mm quantisation
    np.testing.assert_allclose(fallback.velocity, odom.velocity, atol=0.01)


def test_mavlink_link_setpoint_stream_stops_when_stale() -> None:
    sp = ml.SetpointStream(max_thrust_n=20.0, cmd_timeout_s=0.5, target=lambda: (1, 1), uptime_ms=lambda: 5)
    assert sp(0.0) == [] and sp.state == "waiting for uav/cmd"
    sp.update_command(fw_cmd(), 0.0)
    assert sp(0.1) == [] and "attitude" in sp.state
    sp.update_odometry(odom_east())
    (msg,) = sp(0.2)
    assert msg.type_mask == ml.ATTITUDE_ONLY_TYPE_MASK == 7
    assert (msg.target_system, msg.target_component) == (1, 1)
    roll, _, yaw, thrust = ml.decode_attitude_target(msg)
    assert roll == pytest.approx(0.3) and yaw == pytest.approx(math.pi / 2) and thrust == pytest.approx(0.5)
    assert sp(0.6) == [] and sp.state == "stale"
    assert sp(0.7) == []
    sp.update_command(fw_cmd(), 1.0)
    assert len(sp(1.1)) == 1 and sp.state == "sending"
    assert [e.split()[0] for e in sp.events] == ["no", "sending", "uav/cmd", "sending"]  # one line per change


def test_mavlink_link_config_validation() -> None:
    for bad in ("", "udpout:127.0.0.1", "udpin:0.0.0.0:99999", "http://x", "tcp::5760"):
        with pytest.raises(ValueError, match="connection"):
            ml.LinkConfig(bad)
    with pytest.raises(ValueError, match="source_system"):
        ml.LinkConfig("udpin:0.0.0.0:14540", source_system=0)
    with pytest.raises(ValueError, match="target_component"):
        ml.LinkConfig("udpin:0.0.0.0:14540", target_component=256)
    with pytest.raises(ValueError, match="link_timeout_s"):
        ml.LinkConfig("udpin:0.0.0.0:14540", link_timeout_s=0.0)
    with pytest.raises(ValueError, match="max_thrust_n"):
        ml.TelemetryConfig(HOME, max_thrust_n=-1.0)
    ml.LinkConfig("/dev/ttyACM0:921600")
    ml.LinkConfig("tcp:127.0.0.1:5760")


def test_mavlink_link_core_imports_without_rclpy_and_leaves_the_environment_alone() -> None:
    code = ("import os, sys; sys.modules['rclpy'] = None; before = dict(os.environ)\n"
            "import hpf_controller.mavlink, hpf_controller.mavlink.__main__\n"
            "assert dict(os.environ) == before, set(os.environ) ^ set(before)\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAVLINK")}
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60, env=env)


# ----------------------------------------------------------------------------- the link over loopback UDP


class Peer:
    """A pymavlink endpoint on 127.0.0.1 with its own receive thread."""

    def __init__(self, port: int, system: int = 1, component: int = 1):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=system,
                                               source_component=component, dialect="common")
        self.received: list = []
        self.ack_results: list[int] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            with self.lock:
                self.received.append((time.monotonic(), msg))
            if msg.get_type() == "COMMAND_LONG" and self.ack_results:
                self.conn.mav.command_ack_send(msg.command, self.ack_results.pop(0))

    def of_type(self, mtype: str) -> list:
        with self.lock:
            return [(t, m) for t, m in self.received if m.get_type() == mtype]

    def send_raw(self, data: bytes) -> None:
        self.conn.write(data)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.conn.close()


@pytest.fixture
def peer_and_link():
    port = free_port()
    peer = Peer(port)
    changes: list[bool] = []
    got: list = []
    link = ml.MavlinkLink(
        ml.LinkConfig(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191, target_system=1,
                      target_component=1, link_timeout_s=0.6),
        on_message=got.append, on_link_change=lambda up, st: changes.append(up),
    )
    link.add_periodic(20.0, lambda now: [mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)], "hb")
    link.start()
    # The peer learns our address from our first datagram.
    wait_until(lambda: peer.of_type("HEARTBEAT"), 5, "the first heartbeat at the peer")
    yield peer, link, changes, got
    link.close()
    peer.close()


def peer_heartbeat(peer: Peer) -> None:
    peer.conn.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)


def test_mavlink_link_periodic_rate_heartbeat_tracking_and_timeout(peer_and_link) -> None:
    peer, link, changes, got = peer_and_link
    time.sleep(1.0)
    stamps = [t for t, _ in peer.of_type("HEARTBEAT")]
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert 16.0 < rate < 24.0, rate
    hb = peer.of_type("HEARTBEAT")[-1][1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
    assert not link.status().link_up
    sent: list[float] = []

    def beat() -> None:
        sent.append(time.monotonic())
        peer_heartbeat(peer)
        time.sleep(0.1)

    wait_until(lambda: link.status().link_up, 3, "link up", poll=beat)
    assert changes == [True]
    wait_until(lambda: not link.status().link_up, 3, "link down after silence")
    # Down after the 0.6 s timeout from the last heartbeat, reported within one more poll period or so.
    assert 0.6 <= time.monotonic() - sent[-1] < 0.6 + 0.5
    assert changes == [True, False]
    wait_until(lambda: link.status().link_up, 3, "link back", poll=lambda: (peer_heartbeat(peer), time.sleep(0.1)))
    assert changes == [True, False, True] and link.status().link_changes == 3
    assert any(m.get_type() == "HEARTBEAT" for m in got)


def test_mavlink_link_survives_garbage_bad_crc_unknown_and_strangers(peer_and_link) -> None:
    peer, link, changes, got = peer_and_link
    rng = np.random.default_rng(11)
    for _ in range(20):
        peer.send_raw(rng.integers(0, 256, size=int(rng.integers(1, 200)), dtype=np.uint8).tobytes())
    good = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
    buf = bytearray(good.pack(peer.conn.mav))
    buf[-1] ^= 0xFF  # wrong CRC
    for _ in range(5):
        peer.send_raw(bytes(buf))
    # An unknown message id (0xABCDE) in a well-formed v2 frame.
    peer.send_raw(bytes([0xFD, 1, 0, 0, 9, 1, 1, 0xDE, 0xBC, 0x0A, 0x00, 0x12, 0x34]))
    # Another system's traffic on the peer's socket (sysid 42 from the same address).
    other = mavlink.MAVLink(peer.conn, srcSystem=42, srcComponent=1)
    for _ in range(3):
        other.send(good)
    wait_until(lambda: link.status().rx_other_system >= 3, 5, "other-system messages counted")
    st = link.status()
    assert st.rx_bad_data >= 5 and st.parser_receive_errors >= 5
    assert st.dropped >= st.rx_bad_data + st.rx_other_system
    assert not st.link_up  # neither the stranger nor the corrupted heartbeats count as the peer
    # Alive: the peer's real heartbeat still brings the link up and our heartbeats still flow.
    n = len(peer.of_type("HEARTBEAT"))
    wait_until(lambda: link.status().link_up, 3, "link up after the garbage",
               poll=lambda: (peer_heartbeat(peer), time.sleep(0.1)))
    wait_until(lambda: len(peer.of_type("HEARTBEAT")) > n + 3, 3, "our heartbeats continuing")


@pytest.mark.parametrize(
    ("acks", "accepted", "name"),
    [
        ([mavlink.MAV_RESULT_ACCEPTED], True, "MAV_RESULT_ACCEPTED"),
        ([mavlink.MAV_RESULT_DENIED], False, "MAV_RESULT_DENIED"),
        ([mavlink.MAV_RESULT_IN_PROGRESS, mavlink.MAV_RESULT_ACCEPTED], True, "MAV_RESULT_ACCEPTED"),
        ([], False, "no COMMAND_ACK"),
    ],
)
def test_mavlink_link_command_long_reports_the_ack(peer_and_link, acks, accepted, name) -> None:
    peer, link, changes, got = peer_and_link
    if len(acks) == 2:  # IN_PROGRESS then the final answer to the same transmission
        def answer_twice(conn, msg):
            if msg.get_type() == "COMMAND_LONG":
                conn.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_IN_PROGRESS)
                conn.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_ACCEPTED)
        peer.conn.message_hooks.append(answer_twice)
    else:
        peer.ack_results.extend(acks)
    res = link.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], timeout_s=0.9, attempts=3)
    assert res.accepted is accepted and res.message.startswith(name), res
    wait_until(lambda: peer.of_type("COMMAND_LONG"), 2, "the peer to record the COMMAND_LONG")
    longs = [m for _, m in peer.of_type("COMMAND_LONG")]
    assert all(m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1.0 for m in longs)
    assert (longs[0].target_system, longs[0].target_component) == (1, 1)
    if not acks:
        assert [m.confirmation for m in longs] == [0, 1, 2] and res.attempts == 3


@pytest.mark.parametrize(
    ("mode", "connection", "own", "peer"),
    [
        ("gcs", "udpout:127.0.0.1:14550", (1, 1), (0, 0)),
        ("offboard", "udpin:0.0.0.0:14540", (1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER), (1, 1)),
    ],
)
def test_mavlink_link_bridge_config_mode_defaults(mode, connection, own, peer) -> None:
    link = ml.BridgeConfig(mode=mode).link()
    assert link.connection == connection
    assert (link.source_system, link.source_component) == own
    assert (link.target_system, link.target_component) == peer
    assert link.link_timeout_s == 3.0
    custom = ml.BridgeConfig(mode=mode, connection="tcp:127.0.0.1:5760", system_id=7, component_id=0,
                             target_system=0, target_component=9).link()
    assert (custom.connection, custom.source_system, custom.source_component) == ("tcp:127.0.0.1:5760", 7, 0)
    assert (custom.target_system, custom.target_component) == (0, 9)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"mode": "vehicle"}, "mode"),
        ({"setpoint_rate_hz": 5.0}, "setpoint_rate_hz"),
        ({"telemetry_rate_hz": 0.0}, "telemetry_rate_hz"),
        ({"link_timeout_s": -1.0}, "link_timeout_s"),
        ({"cmd_timeout_s": float("nan")}, "cmd_timeout_s"),
        ({"home_latitude_deg": 91.0}, "latitude_deg"),
        ({"max_thrust_n": 0.0}, "max_thrust_n"),
        ({"connection": "udpin:0.0.0.0"}, "connection"),
        ({"system_id": 300}, "source_system"),
        ({"cmd_timeout_s": 1.5}, "cmd_loss_timeout_s must be >= cmd_timeout_s"),
        ({"cmd_loss_timeout_s": 61.0}, "cmd_loss_timeout_s"),
        ({"cmd_loss_action": "land"}, "cmd_loss_action"),
        ({"cmd_loss_loiter_radius_m": -1.0}, "cmd_loss_loiter_radius_m"),
        ({"resume_offboard": "yes"}, "resume_offboard"),
    ],
)
def test_mavlink_link_bridge_config_rejects(kwargs, name) -> None:
    with pytest.raises(ValueError, match=name):
        ml.BridgeConfig(**kwargs)


def test_mavlink_link_gcs_replies_unsupported_to_commands() -> None:
    cmd = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    cmd._header = mavlink.MAVLink_header(cmd.id, srcSystem=255, srcComponent=190)
    (ack,) = ml.gcs_replies(cmd, (1, 1))
    assert ack.command == mavlink.MAV_CMD_REQUEST_MESSAGE and ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    other = mavlink.MAVLink_command_long_message(2, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    assert ml.gcs_replies(other, (1, 1)) == []  # addressed to another vehicle
    assert ml.gcs_replies(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), (1, 1)) == []


def test_mavlink_link_retries_a_connection_that_cannot_open() -> None:
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))  # no SO_REUSEADDR: the link's bind fails while this is open
    port = blocker.getsockname()[1]
    events: list[str] = []
    link = ml.MavlinkLink(ml.LinkConfig(f"udpin:127.0.0.1:{port}"), on_event=events.append, reopen_s=0.1)
    link.add_periodic(10.0, lambda now: [mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)])
    link.start()
    try:
        wait_until(lambda: events, 5, "the open failure")
        time.sleep(0.5)  # several retries happen in this time; the failure is reported once
        assert len(events) == 1 and events[0].startswith("cannot open") and "retrying" in events[0], events
        st = link.status()
        assert not st.connected and st.last_error.startswith("cannot open") and st.tx_messages == 0
        blocker.close()
        wait_until(lambda: link.status().connected, 5, "the link to open once the port is free")
        assert events[-1] == f"opened udpin:127.0.0.1:{port}"
    finally:
        link.close()
        blocker.close()


@pytest.mark.parametrize("bank", [0.3, -0.3])
def test_mavlink_link_setpoint_roll_turns_the_way_the_model_does(bank) -> None:
    """A real autopilot given our roll must turn the way the controller's model (eq. 5) predicts."""
    from hpf_controller.models import FixedWingModel

    model = FixedWingModel()
    trim = model.trim(15.0, bank)
    psi_dot = model.rates(trim.lam, trim.u)[-1]  # (x, y, z, v, gamma, psi) rates: ENU heading, CCW positive
    odom = VehicleOdometry(0.0, [0, 0, 0], [15.0, 0, 0], attitude_quaternion(0.0, 0.0, 0.0), [0, 0, 0])
    cmd = ControlCommand(0.0, FIXED_WING_CONTROLS, trim.u, [0.0, 0.0, 0.0])
    q, _ = ml.attitude_target_from_command(cmd, odom, max_thrust_n=20.0)
    roll_frd = frames.euler_from_quaternion(frames.wxyz_to_xyzw(q))[0]
    # A coordinated turn: FRD roll right wing down (> 0) <=> NED yaw increasing <=> ENU heading decreasing.
    assert np.sign(roll_frd) == np.sign(-psi_dot) != 0
    # And the simulator's odometry shows that same roll for the same controls.
    _, _, roll_sim = model.attitude(trim.lam, trim.u)
    assert roll_sim == pytest.approx(roll_frd)


class _ParsedOnly:
    """Stands in for a pymavlink connection: the link's dispatch sees what a real parser makes of the bytes."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True

    def close(self) -> None:
        pass


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(0, 10_000), max_size=8))
def test_mavlink_link_dispatch_survives_any_bytes(noise, flips) -> None:
    # Valid frames (an ATTITUDE and a HEARTBEAT from the peer) with random bit flips, between random bytes.
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames_ = bytearray(mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(enc)
                        + mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3).pack(enc))
    for f in flips:
        frames_[f % len(frames_)] ^= 1 << (f % 8)
    got: list = []
    link = ml.MavlinkLink(ml.LinkConfig("udpin:127.0.0.1:1", source_system=1, source_component=191,
                                        target_system=1), on_message=got.append, connection=_ParsedOnly())
    parser = link._conn.mav  # noqa: SLF001  (feed the real parser, then the link's dispatch)
    n = 0
    for chunk in (noise, bytes(frames_), noise[::-1]):
        for msg in parser.parse_buffer(chunk) or []:
            n += 1
            link._dispatch(msg)  # noqa: SLF001
        while (msg := parser.parse_char(b"")) is not None:
            n += 1
            link._dispatch(msg)  # noqa: SLF001
    s = link.status()
    assert s.rx_exceptions == 0
    assert s.rx_messages + s.rx_bad_data + s.rx_unknown + s.rx_other_system == n
    assert len(got) == s.rx_messages
    if not flips and not noise:
        assert [m.get_type() for m in got] == ["ATTITUDE", "HEARTBEAT"] and s.link_up


# ----------------------------------------------------------------------------- offboard command loss (ROS-free)

PX4_OFFBOARD = ml.PX4_CUSTOM_MAIN_MODE_OFFBOARD << 16
PX4_HOLD = (ml.PX4_CUSTOM_MAIN_MODE_AUTO << 16) | (ml.PX4_CUSTOM_SUB_MODE_AUTO_LOITER << 24)
PX4_POSITION = 3 << 16


def heartbeat(custom_mode: int, autopilot=mavlink.MAV_AUTOPILOT_PX4, vtype=mavlink.MAV_TYPE_FIXED_WING):
    return mavlink.MAVLink_heartbeat_message(vtype, autopilot, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                             custom_mode, mavlink.MAV_STATE_ACTIVE, 3)


@pytest.mark.parametrize(
    ("msg", "mode"),
    [
        (heartbeat(PX4_OFFBOARD), "offboard"),
        (heartbeat(PX4_HOLD), "hold"),
        (heartbeat((4 << 16) | (4 << 24)), "other"),  # PX4 Mission
        (heartbeat(PX4_POSITION), "other"),
        (heartbeat(15, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), "guided"),  # ArduPlane GUIDED
        (heartbeat(4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), "other"),  # ArduPlane ACRO
        (heartbeat(4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_QUADROTOR), "guided"),  # Copter GUIDED
        (heartbeat(0, mavlink.MAV_AUTOPILOT_GENERIC), "unknown"),
    ],
)
def test_mavlink_link_autopilot_mode_from_heartbeat(msg, mode) -> None:
    assert ml.autopilot_mode(msg) == mode


class LossRig:
    """A CommandLoss on a controlled clock, fed like the node feeds it: commands every 50 ms, positions, heartbeats."""

    def __init__(self, mode: int | None = PX4_OFFBOARD, **config):
        self.asm = ml.AutopilotOdometry(HOME)
        self.loss = ml.CommandLoss(ml.LossConfig(**config), self.asm.position)
        self.t = 0.0
        if mode is not None:
            self.loss.update_heartbeat(heartbeat(mode))

    def position(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        msg = mavlink.MAVLink_global_position_int_message(0, round(lat_deg * 1e7), round(lon_deg * 1e7),
                                                          round(alt_m * 1e3), 0, 0, 0, 0, 0)
        self.asm.update(msg, self.t, self.t)

    def fly(self, seconds: float, *, commands: bool = True, streaming: bool | None = None) -> list:
        """Advance the clock in 50 ms steps, polling as the worker does; returns every request."""
        out = []
        for _ in range(int(round(seconds / 0.05))):
            self.t = round(self.t + 0.05, 6)
            if commands:
                self.loss.update_command(self.t)
            out += self.loss.poll(self.t, streaming=commands if streaming is None else streaming)
        return out


def accepted(command=mavlink.MAV_CMD_DO_REPOSITION) -> ml.CommandResult:
    return ml.CommandResult(command, True, mavlink.MAV_RESULT_ACCEPTED, 1, 0.01, "MAV_RESULT_ACCEPTED")


def test_mavlink_link_command_loss_holds_once_at_the_last_position_then_resumes() -> None:
    rig = LossRig(timeout_s=1.0, loiter_radius_m=80.0)
    assert rig.loss.poll(0.0, streaming=False) == [] and rig.loss.state == "waiting for uav/cmd"
    rig.position(47.3981, 8.5461, 548.0)
    assert rig.fly(2.0) == [] and rig.loss.state == "fresh"
    last_cmd = rig.t
    # Never early: nothing while the last command is at most timeout_s old (it moved meanwhile).
    rig.position(47.3982, 8.5462, 549.0)
    assert [rig.loss.poll(last_cmd + dt, streaming=False) for dt in (0.5, 0.999, 1.0)] == [[], [], []]
    (hold,) = rig.loss.poll(last_cmd + 1.01, streaming=False)
    assert isinstance(hold, ml.HoldRequest) and hold.loss == 1
    assert (hold.fix.latitude_deg, hold.fix.longitude_deg) == pytest.approx((47.3982, 8.5462), abs=1e-7)
    assert hold.fix.altitude_m == pytest.approx(549.0) and hold.fix.source == "GLOBAL_POSITION_INT"
    speed, flags, radius, yaw = hold.params
    assert (speed, flags, radius) == (-1.0, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 80.0) and math.isnan(yaw)
    assert hold.detected_after_s == pytest.approx(1.01)
    # Once per loss: nothing more while it is in flight, nor after the ACK.
    rig.t = last_cmd + 1.01
    assert rig.fly(1.0, commands=False) == [] and rig.loss.state == "lost: commanding hold"
    level, line = rig.loss.hold_done(hold, accepted())
    assert level == logging.WARNING and "ACCEPTED" in line
    assert "DO_REPOSITION hold at 47.3982000, 8.5462000, 549.0 m AMSL" in line
    assert rig.fly(2.0, commands=False) == [] and rig.loss.state == "lost: holding"
    # PX4 is in Hold now. Commands again: the OFFBOARD request waits until the setpoints flowed 0.5 s.
    rig.loss.update_heartbeat(heartbeat(PX4_HOLD))
    back = rig.t
    got = rig.fly(1.0)
    (resume,) = got
    assert isinstance(resume, ml.ResumeRequest) and resume.loss == 1
    level, line = rig.loss.resume_done(resume, accepted(mavlink.MAV_CMD_DO_SET_MODE))
    assert level == logging.INFO and "set OFFBOARD: MAV_RESULT_ACCEPTED" in line
    st = rig.loss.status()
    assert st["loss_events"] == 1 and st["loss_holds_sent"] == 1 and st["resumes_sent"] == 1
    assert st["cmd_loss"] == "fresh" and "ACCEPTED" in st["loss_result"] and "ACCEPTED" in st["resume_result"]
    assert back + 0.5 <= rig.t
    # A second loss is a new event with its own hold.
    rig.loss.update_heartbeat(heartbeat(PX4_OFFBOARD))
    rig.fly(1.0)
    assert len(rig.fly(1.1, commands=False)) == 1 and rig.loss.loss_events == 2


def test_mavlink_link_command_loss_repeats_the_hold_until_an_ack() -> None:
    rig = LossRig()
    rig.position(47.3981, 8.5461, 548.0)
    rig.fly(1.0)
    (first,) = rig.fly(1.1, commands=False)
    silent = ml.CommandResult(192, False, None, 3, 3.0, "no COMMAND_ACK within 3.0 s (3 attempts)")
    level, line = rig.loss.hold_done(first, silent)
    assert level == logging.ERROR and "commanding it again" in line
    rig.position(47.3990, 8.5470, 550.0)  # the vehicle moved on: the next try holds where it is now
    (second,) = rig.fly(0.05, commands=False)
    assert second.loss == 1 and second.fix.latitude_deg == pytest.approx(47.3990)
    assert rig.loss.hold_done(second, silent) == (logging.ERROR, "")  # logged once per loss
    (third,) = rig.fly(0.05, commands=False)
    denied = ml.CommandResult(192, False, mavlink.MAV_RESULT_DENIED, 1, 0.01, "MAV_RESULT_DENIED")
    level, line = rig.loss.hold_done(third, denied)
    assert level == logging.ERROR and "MAV_RESULT_DENIED" in line
    assert rig.fly(2.0, commands=False) == []  # an answer, even a refusal, ends the requests
    assert rig.loss.state == "lost: hold refused (MAV_RESULT_DENIED)"
    assert rig.loss.loss_events == 1 and rig.loss.holds_sent == 3


@pytest.mark.parametrize(
    ("mode", "config", "streaming", "why"),
    [
        (PX4_OFFBOARD, {"action": "none"}, True, "left to the autopilot's offboard-loss failsafe"),
        (PX4_POSITION, {}, True, "not flying our setpoints (mode other)"),  # a pilot flies: never take over
        (PX4_OFFBOARD, {}, False, "not flying our setpoints"),  # no setpoint ever went out
    ],
)
def test_mavlink_link_command_loss_without_a_hold(mode, config, streaming, why) -> None:
    rig = LossRig(mode, **config)
    rig.position(47.3981, 8.5461, 548.0)
    rig.fly(1.0, streaming=streaming)
    assert rig.fly(2.0, commands=False) == []
    assert rig.loss.loss_events == 1 and rig.loss.holds_sent == 0
    ((level, line),) = rig.loss.events
    assert level == logging.WARNING and line.startswith("uav/cmd lost (") and why in line and why in rig.loss.state


def test_mavlink_link_command_loss_waits_for_a_position() -> None:
    rig = LossRig()
    rig.fly(1.0)
    assert rig.fly(2.0, commands=False) == [] and rig.loss.state == "lost: no position to hold"
    assert len(rig.loss.events) == 1
    rig.position(47.3981, 8.5461, 548.0)
    (hold,) = rig.fly(0.05, commands=False)
    assert hold.fix.latitude_deg == pytest.approx(47.3981)


@pytest.mark.parametrize(
    ("config", "mode_at_resume", "resumes", "why"),
    [
        ({}, PX4_HOLD, 1, "re-requesting OFFBOARD"),
        ({}, PX4_OFFBOARD, 1, "re-requesting OFFBOARD"),  # the hold not reported yet: OFFBOARD again is harmless
        ({"resume_offboard": False}, PX4_HOLD, 0, "resume_offboard false"),
        ({}, PX4_POSITION, 0, "a mode someone else chose"),  # a pilot took over during the hold
    ],
)
def test_mavlink_link_command_loss_resume_rules(config, mode_at_resume, resumes, why) -> None:
    rig = LossRig(**config)
    rig.position(47.3981, 8.5461, 548.0)
    rig.fly(1.0)
    (hold,) = rig.fly(1.1, commands=False)
    rig.loss.hold_done(hold, accepted())
    rig.loss.update_heartbeat(heartbeat(mode_at_resume))
    got = rig.fly(1.0)
    assert len(got) == resumes and all(isinstance(r, ml.ResumeRequest) for r in got)
    assert why in rig.loss.status()["resume_result"] and rig.loss.state == "fresh"


def test_mavlink_link_command_loss_ardupilot_guided_needs_no_offboard_request() -> None:
    rig = LossRig(mode=None)
    rig.loss.update_heartbeat(heartbeat(15, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA))
    rig.position(47.3981, 8.5461, 548.0)
    rig.fly(1.0)
    (hold,) = rig.fly(1.1, commands=False)  # GUIDED flies our setpoints: the loss holds
    rig.loss.hold_done(hold, accepted())
    assert rig.fly(1.0) == [] and "ArduPilot GUIDED" in rig.loss.status()["resume_result"]


def test_mavlink_link_command_loss_ignores_other_components_heartbeats() -> None:
    rig = LossRig(PX4_POSITION)
    rig.loss.update_heartbeat(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    assert rig.loss.status()["autopilot_mode"] == "other"


def test_mavlink_link_autopilot_position_prefers_the_global_fix() -> None:
    asm = ml.AutopilotOdometry(HOME, local_timeout_s=1.0)
    assert asm.position(0.0) is None
    local = mavlink.MAVLink_local_position_ned_message(0, 30.0, 40.0, -60.0, 0, 0, 0)
    asm.update(local, 0.0, 0.0)  # before any ATTITUDE: no odometry, but the position counts
    fix = asm.position(0.1)
    lat, lon, alt = HOME.enu_to_geodetic([40.0, 30.0, 60.0])
    assert fix.source.startswith("LOCAL_POSITION_NED") and fix.age_s == pytest.approx(0.1)
    assert (fix.latitude_deg, fix.longitude_deg, fix.altitude_m) == pytest.approx((lat, lon, alt))
    gpos = mavlink.MAVLink_global_position_int_message(0, 473990000, 85470000, 550000, 0, 0, 0, 0, 0)
    asm.update(gpos, 0.2, 0.2)
    asm.update(local, 0.5, 0.5)
    fix = asm.position(0.6)  # the autopilot's own fix while fresh, even with a newer local position
    assert fix.source == "GLOBAL_POSITION_INT" and fix.latitude_deg == pytest.approx(47.399)
    assert asm.position(1.5).source.startswith("LOCAL")  # stale global: the newer local one
    assert asm.position(1.5).age_s == pytest.approx(1.0)


def test_mavlink_link_command_int_hold_over_udp(peer_and_link) -> None:
    peer, link, changes, got = peer_and_link
    answers = [mavlink.MAV_RESULT_ACCEPTED]

    def ack_command_int(conn, msg):
        if msg.get_type() == "COMMAND_INT" and answers:
            conn.mav.command_ack_send(msg.command, answers.pop(0))

    peer.conn.message_hooks.append(ack_command_int)
    fix = ml.GeodeticFix(47.3981234, 8.5461234, 548.25, "GLOBAL_POSITION_INT", 0.02)
    res = ml.command_hold(link, ml.HoldRequest(1, fix, 80.0, 1.0), timeout_s=0.9)
    assert res.accepted and res.attempts == 1, res
    wait_until(lambda: peer.of_type("COMMAND_INT"), 2, "the COMMAND_INT at the peer")
    (_, msg), = peer.of_type("COMMAND_INT")
    assert msg.command == mavlink.MAV_CMD_DO_REPOSITION == 192 and msg.frame == mavlink.MAV_FRAME_GLOBAL
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert (msg.x, msg.y, msg.z) == (473981234, 85461234, pytest.approx(548.25))
    assert (msg.param1, msg.param2, msg.param3) == (-1.0, 1.0, 80.0) and math.isnan(msg.param4)
    # No ACK: three identical transmissions in the deadline, reported as such.
    res = ml.command_hold(link, ml.HoldRequest(2, fix, 0.0, 1.0), timeout_s=0.6)
    assert not res.accepted and res.result is None and res.attempts == 3
    wait_until(lambda: len(peer.of_type("COMMAND_INT")) == 4, 2, "the three retransmissions")
    assert len({(m.x, m.y, m.param3) for _, m in peer.of_type("COMMAND_INT")[1:]}) == 1
