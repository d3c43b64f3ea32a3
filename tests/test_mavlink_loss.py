"""The bridge's offboard command-loss failsafe: mavlink_bridge_node over real DDS, a PX4-like autopilot over real UDP.

uav/cmd stops -> after ``cmd_loss_timeout_s`` exactly one COMMAND_INT MAV_CMD_DO_REPOSITION (with the CHANGE_MODE
flag: PX4 Hold) at the vehicle's last position, no SET_ATTITUDE_TARGET after it; uav/cmd back -> setpoints again,
then (``resume_offboard``) one MAV_CMD_DO_SET_MODE OFFBOARD once they have flowed 0.5 s.
"""

from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import pytest
from test_mavlink_dds import BRIDGE, RosSide, free_udp_port, fw_command, last_status

os.environ.setdefault("MAVLINK20", "1")

LOSS_TIMEOUT_S = 1.0
SPEED_MPS, RADIUS_M, ALTITUDE_M = 12.0, 200.0, 60.0


class FakePx4:
    """A PX4 fixed-wing as its MAVLink side looks to a companion computer (system 1, component 1).

    Flies a circle (``SPEED_MPS`` on ``RADIUS_M`` at ``ALTITUDE_M`` above the bridge's default home) and sends
    ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT at 50 Hz, HEARTBEAT at 4 Hz with its custom mode
    (OFFBOARD at the start). Answers MAV_CMD_DO_REPOSITION with the CHANGE_MODE flag by switching to Hold
    (AUTO.LOITER) and MAV_CMD_DO_SET_MODE with main mode 6 by switching to OFFBOARD, both ACCEPTED.
    """

    def __init__(self, port: int):
        from pymavlink import mavutil

        from hpf_controller import frames
        from hpf_controller import mavlink as ml

        self.ml = ml
        self.home = frames.LocalTangentPlane(47.397742, 8.545594, 488.0)  # the bridge's default home point
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                               dialect="common")
        self.custom_mode = ml.PX4_CUSTOM_MAIN_MODE_OFFBOARD << 16
        self.lock = threading.Lock()
        self.received: list[tuple[float, object]] = []
        self.positions: list[tuple[float, int, int, int]] = []  # (sent at, lat 1e-7 deg, lon 1e-7 deg, alt mm AMSL)
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        ml, mav = self.ml, self.ml.mavlink
        next_beat = next_state = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_beat:
                next_beat = now + 0.25
                self.conn.mav.heartbeat_send(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_PX4,
                                             mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED,
                                             self.custom_mode, mav.MAV_STATE_ACTIVE)
            if now >= next_state:
                next_state = now + 0.02
                self._send_state(now)
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            if msg is None:
                continue
            with self.lock:
                self.received.append((time.monotonic(), msg))
            if msg.get_type() == "COMMAND_INT" and msg.command == mav.MAV_CMD_DO_REPOSITION:
                if int(msg.param2) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                    self.custom_mode = (ml.PX4_CUSTOM_MAIN_MODE_AUTO << 16) | (ml.PX4_CUSTOM_SUB_MODE_AUTO_LOITER << 24)
                self.conn.mav.command_ack_send(msg.command, mav.MAV_RESULT_ACCEPTED)
            elif msg.get_type() == "COMMAND_LONG" and msg.command == mav.MAV_CMD_DO_SET_MODE:
                if int(msg.param2) == ml.PX4_CUSTOM_MAIN_MODE_OFFBOARD:
                    self.custom_mode = ml.PX4_CUSTOM_MAIN_MODE_OFFBOARD << 16
                self.conn.mav.command_ack_send(msg.command, mav.MAV_RESULT_ACCEPTED)

    def _send_state(self, now: float) -> None:
        w = SPEED_MPS / RADIUS_M
        t = now - self._t0
        enu = [RADIUS_M * math.cos(w * t), RADIUS_M * math.sin(w * t), ALTITUDE_M]
        track = w * t + math.pi / 2  # ENU course, counter-clockwise
        v_ned = [SPEED_MPS * math.sin(track), SPEED_MPS * math.cos(track), 0.0]
        yaw_ned = math.pi / 2 - track
        ms = int(t * 1000) & 0xFFFFFFFF
        lat, lon, alt = self.home.enu_to_geodetic(enu)
        lat_i, lon_i, alt_mm = int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000))
        mav = self.conn.mav
        mav.attitude_send(ms, -math.radians(15), math.radians(3), yaw_ned, 0.0, 0.0, -w)
        mav.local_position_ned_send(ms, enu[1], enu[0], -enu[2], *v_ned)
        mav.global_position_int_send(ms, lat_i, lon_i, alt_mm, int(ALTITUDE_M * 1000),
                                     *(int(round(v * 100)) for v in v_ned), int(math.degrees(yaw_ned) % 360 * 100))
        with self.lock:
            self.positions.append((time.monotonic(), lat_i, lon_i, alt_mm))

    def of_type(self, mtype: str, since: float = 0.0, command: int | None = None) -> list[tuple[float, object]]:
        with self.lock:
            return [(t, m) for t, m in self.received if m.get_type() == mtype and t >= since
                    and (command is None or m.command == command)]

    def holds(self, since: float = 0.0) -> list[tuple[float, object]]:
        return self.of_type("COMMAND_INT", since, self.ml.mavlink.MAV_CMD_DO_REPOSITION)

    def mode_requests(self, since: float = 0.0) -> list[tuple[float, object]]:
        return self.of_type("COMMAND_LONG", since, self.ml.mavlink.MAV_CMD_DO_SET_MODE)

    def hold_against_positions(self, msg, arrived: float) -> tuple[float, float, float]:
        """A DO_REPOSITION's point against the positions sent in the 0.5 s before it arrived.

        Returns the distance to the nearest one and that one's age at the arrival (what the bridge held at), and the
        distance to the last one sent before the arrival (where the vehicle was), m, s, m.
        """
        with self.lock:
            window = [p for p in self.positions if arrived - 0.5 <= p[0] <= arrived]
        assert window, "no positions sent in the 0.5 s before the hold"
        pts = self.home.geodetic_to_enu([[lat * 1e-7, lon * 1e-7, 0.0] for _, lat, lon, _ in window])
        hold = self.home.geodetic_to_enu([msg.x * 1e-7, msg.y * 1e-7, 0.0])
        d = np.hypot(*(pts[:, :2] - hold[:2]).T)
        k = int(np.argmin(d))
        assert msg.z == pytest.approx(window[k][3] * 1e-3, abs=1e-3)  # AMSL, from the same sample
        return float(d[k]), arrived - window[k][0], float(d[-1])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


@pytest.mark.dds
def test_mavlink_offboard_command_loss_holds_at_the_last_position_and_resumes(launch, rclpy_context) -> None:
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    from hpf_controller import codec

    port = free_udp_port()
    bridge = launch([BRIDGE, "--ros-args", "-p", "mode:=offboard", "-p", f"connection:=udpin:127.0.0.1:{port}",
                     "-p", "cmd_timeout_s:=0.5", "-p", f"cmd_loss_timeout_s:={LOSS_TIMEOUT_S}",
                     "-p", "cmd_loss_loiter_radius_m:=80.0", "-p", "command_timeout_s:=2.0"], name="bridge-loss")
    ros = RosSide(rclpy_context)
    ros.wait(lambda: ros.cmd_pub.get_subscription_count() > 0, 30, f"the bridge to subscribe ({bridge.output()})")
    ap = FakePx4(port)
    publishing = [True]
    last_pub = [0.0]
    t0 = time.monotonic()

    def publish_cmd() -> None:
        now = time.monotonic()
        if publishing[0] and now - last_pub[0] >= 0.05:
            ros.cmd_pub.publish(codec.command_to_msg(fw_command(now - t0)))
            last_pub[0] = time.monotonic()

    def stop_commands() -> float:
        publishing[0] = False
        return last_pub[0]

    def lose_commands(n_holds: int) -> tuple[float, float, object]:
        """Stop uav/cmd; wait for the n-th hold; returns (last uav/cmd, the hold's arrival, the hold)."""
        last = stop_commands()
        ros.wait(lambda: len(ap.holds()) >= n_holds, 5, f"DO_REPOSITION {n_holds} ({bridge.output()})")
        t_rx, hold = ap.holds()[n_holds - 1]
        return last, t_rx, hold

    try:
        ros.wait(lambda: len(ap.of_type("SET_ATTITUDE_TARGET")) > 20, 20, f"setpoints ({bridge.output()})",
                 every=publish_cmd)
        ros.wait(lambda: last_status(ros).get("autopilot_mode") == "offboard", 10, "PX4 OFFBOARD seen by the bridge",
                 every=publish_cmd)
        assert last_status(ros)["cmd_loss"] == "fresh" and ap.holds() == []

        # 1. uav/cmd stops: one hold at the vehicle's last position, within the loss timeout + 0.5 s.
        last, t_rx, hold = lose_commands(1)
        detection_s = t_rx - last
        assert LOSS_TIMEOUT_S <= detection_s <= LOSS_TIMEOUT_S + 0.5, detection_s
        assert hold.frame == ap.ml.mavlink.MAV_FRAME_GLOBAL and (hold.target_system, hold.target_component) == (1, 1)
        assert int(hold.param2) == ap.ml.mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE and hold.param3 == 80.0
        # The point is a position the vehicle reported just before (the bridge's latest: within a metre of one sent
        # less than 0.3 s before the hold arrived); the vehicle flew on by its speed times that sample's age.
        miss_m, sample_age_s, lag_m = ap.hold_against_positions(hold, t_rx)
        assert miss_m < 1.0 and sample_age_s < 0.3, (miss_m, sample_age_s)
        assert lag_m <= SPEED_MPS * sample_age_s + 0.5, (lag_m, sample_age_s)
        ros.spin_for(1.5)
        assert len(ap.holds()) == 1, "one DO_REPOSITION per loss"
        late = ap.of_type("SET_ATTITUDE_TARGET", since=t_rx)
        assert late == [], f"{len(late)} setpoints after the hold"
        assert ap.of_type("SET_ATTITUDE_TARGET", since=last + 0.5 + 0.5) == []  # nor after cmd_timeout_s + DDS
        ros.wait(lambda: last_status(ros).get("cmd_loss") == "lost: holding", 5, "holding on mavlink/status")
        st = last_status(ros)
        assert st["loss_events"] == "1" and st["loss_holds_sent"] == "1" and "MAV_RESULT_ACCEPTED" in st["loss_result"]
        assert LOSS_TIMEOUT_S <= float(st["loss_detected_after_s"]) < LOSS_TIMEOUT_S + 0.2
        ros.wait(lambda: last_status(ros).get("autopilot_mode") == "hold", 5, "PX4 Hold seen by the bridge")
        assert bridge.output().count("DO_REPOSITION hold at") == 1

        # 2. uav/cmd back: setpoints again, then OFFBOARD re-requested once they flowed 0.5 s.
        publishing[0] = True
        resumed = time.monotonic()
        ros.wait(lambda: ap.mode_requests(), 5, f"the OFFBOARD request ({bridge.output()})", every=publish_cmd)
        (t_mode, req), = ap.mode_requests()
        first_sp = ap.of_type("SET_ATTITUDE_TARGET", since=resumed)[0][0]
        # after the first resumed setpoint (same socket, in order), by about 0.5 s (the rule itself is unit-tested;
        # here both times are when the fake's thread got to them)
        assert first_sp < t_mode and t_mode - first_sp >= 0.4, (first_sp - resumed, t_mode - first_sp)
        assert req.param1 == ap.ml.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and req.param2 == 6.0
        ros.wait(lambda: "MAV_RESULT_ACCEPTED" in last_status(ros).get("resume_result", ""), 5, "resume on status",
                 every=publish_cmd)
        ros.wait(lambda: last_status(ros).get("autopilot_mode") == "offboard", 5, "OFFBOARD again",
                 every=publish_cmd)
        assert last_status(ros)["cmd_loss"] == "fresh" and last_status(ros)["resumes_sent"] == "1"

        # 3. resume_offboard false (a run-time parameter): the next loss holds, the return streams, no mode request.
        client = ros.node.create_client(SetParameters, "/mavlink_bridge_node/set_parameters")
        ros.wait(client.service_is_ready, 10, "the bridge's parameter service", every=publish_cmd)
        fut = client.call_async(SetParameters.Request(
            parameters=[Parameter("resume_offboard", value=False).to_parameter_msg()]))
        ros.wait(fut.done, 10, "the parameter change", every=publish_cmd)
        assert fut.result().results[0].successful, fut.result().results[0].reason
        ros.spin_for(1.0, every=publish_cmd)
        last2, t_rx2, hold2 = lose_commands(2)
        detection2_s = t_rx2 - last2
        assert LOSS_TIMEOUT_S <= detection2_s <= LOSS_TIMEOUT_S + 0.5, detection2_s
        miss2_m, age2_s, _ = ap.hold_against_positions(hold2, t_rx2)
        assert miss2_m < 1.0 and age2_s < 0.3, (miss2_m, age2_s)
        publishing[0] = True
        resumed2 = time.monotonic()
        ros.wait(lambda: ap.of_type("SET_ATTITUDE_TARGET", since=resumed2), 5, "setpoints again", every=publish_cmd)
        ros.spin_for(2.0, every=publish_cmd)
        assert len(ap.mode_requests()) == 1 and len(ap.holds()) == 2
        ros.wait(lambda: "resume_offboard false" in last_status(ros).get("resume_result", ""), 5, "no resume",
                 every=publish_cmd)
        assert last_status(ros)["loss_events"] == "2" and bridge.alive()
        print(f"\nmeasured: last uav/cmd -> DO_REPOSITION received {detection_s * 1000:.0f} ms and "
              f"{detection2_s * 1000:.0f} ms (timeout {LOSS_TIMEOUT_S * 1000:.0f} ms); hold point {miss_m:.3f} m from "
              f"a reported position {sample_age_s * 1000:.0f} ms old at arrival, {lag_m:.2f} m behind the vehicle at "
              f"{SPEED_MPS:.0f} m/s; OFFBOARD request {(t_mode - first_sp) * 1000:.0f} ms after the first resumed "
              f"setpoint")
    finally:
        ros.close()
        ap.close()


@pytest.mark.dds
@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (["-p", "cmd_loss_timeout_s:=0.2"], "cmd_loss_timeout_s must be >= cmd_timeout_s"),
        (["-p", "cmd_loss_action:=land"], "cmd_loss_action must be one of"),
    ],
)
def test_mavlink_bad_loss_parameters_exit_with_one_clear_line(ros_domain, args, reason) -> None:
    import subprocess

    from ros_harness import ros_env

    proc = subprocess.run([BRIDGE, "--ros-args", "-p", "mode:=offboard", *args], env=ros_env(ros_domain),
                          capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2 and "cannot start:" in out and reason in out and "Traceback" not in out, out
