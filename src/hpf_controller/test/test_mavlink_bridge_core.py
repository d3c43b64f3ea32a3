"""The bridge's logic without ROS: parameter changes, the status, the hand-over queues and the loss's commands.

:class:`~hpf_controller.mavlink.BridgeCore` on a fake link (no socket, no thread): what mavlink_bridge_node
does between its callbacks and the link's worker. The node over real DDS: ``tests/test_mavlink_*.py``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import subprocess
import sys
from typing import Any

import pytest
from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand, VehicleOdometry, attitude_quaternion

from hpf_controller import mavlink as ml

mavlink = ml.mavlink
DEFAULTS = {f.name: getattr(ml.BridgeConfig(), f.name) for f in dataclasses.fields(ml.BridgeConfig)}
FIX = ml.GeodeticFix(47.4, 8.5, 550.0, "GLOBAL_POSITION_INT", 0.1)


def link_status(**changes: Any) -> ml.LinkStatus:
    base = dict(connected=True, link_up=True, peer_system=1, peer_component=1, heartbeat_age_s=0.2, link_changes=1,
                rx_messages=100, rx_heartbeats=10, rx_bad_data=0, rx_unknown=0, rx_other_system=0, rx_exceptions=0,
                parser_receive_errors=0, seq_lost=0, tx_messages=50, tx_errors=0, last_error="")
    return ml.LinkStatus(**{**base, **changes})


class FakeLink:
    """What the core uses of a MavlinkLink, recorded; commands are answered ACCEPTED at once."""

    def __init__(self, config: ml.LinkConfig, *, on_message: Any, on_link_change: Any, on_event: Any) -> None:
        self.config, self.on_message = config, on_message
        self.periodic: list[tuple[float, str]] = []
        self.started = self.closed = False
        self.st = link_status()
        self.sent: list[Any] = []
        self.commands: list[tuple[str, int, list[float], dict[str, Any]]] = []
        self.target = (1, 1)
        self.uptime_ms = 7

    def add_periodic(self, rate_hz: float, producer: Any, name: str = "") -> None:
        self.periodic.append((rate_hz, name))

    def start(self) -> None:
        self.started = True

    def close(self) -> None:
        self.closed = True

    def status(self) -> ml.LinkStatus:
        return self.st

    def send(self, msg: Any) -> bool:
        self.sent.append(msg)
        return True

    def _ack(self, kind: str, command: int, params: Any, kwargs: dict[str, Any]) -> ml.CommandResult:
        self.commands.append((kind, command, list(params), kwargs))
        return ml.CommandResult(command, True, mavlink.MAV_RESULT_ACCEPTED, 1, 0.05, "MAV_RESULT_ACCEPTED")

    def command_long(self, command: int, params: Any = (), **kwargs: Any) -> ml.CommandResult:
        return self._ack("long", command, params, kwargs)

    def command_int(self, command: int, params: Any = (), **kwargs: Any) -> ml.CommandResult:
        return self._ack("int", command, params, kwargs)


class Outputs:
    """The node's side: log lines, reports and odometry in the order the core makes them, and the wake-ups."""

    def __init__(self) -> None:
        self.out: list[tuple[Any, ...]] = []
        self.wakes = self.loss_wakes = 0

    def core(self, **changes: Any) -> ml.BridgeCore:
        cfg, reason = ml.config_change(DEFAULTS, changes)
        assert cfg is not None, reason
        return ml.BridgeCore(cfg, say=lambda level, text: self.out.append(("say", level, text)),
                             report=lambda st: self.out.append(("status", st)),
                             publish_odometry=lambda odom: self.out.append(("odom", odom)),
                             wake=self._wake, loss_wake=self._loss_wake, stamp_s=lambda: 12.5, link_factory=FakeLink)

    def _wake(self) -> None:
        self.wakes += 1

    def _loss_wake(self) -> None:
        self.loss_wakes += 1

    def take(self) -> list[tuple[Any, ...]]:
        out, self.out = self.out, []
        return out


def fw_cmd() -> ControlCommand:
    return ControlCommand(1.0, FIXED_WING_CONTROLS, [10.0, 0.05, 0.3], [0.0, 0.0, 0.0])


def odom_east() -> VehicleOdometry:
    return VehicleOdometry(0.0, [100.0, 200.0, 50.0], [15.0, 0.0, 1.0], attitude_quaternion(0.0, 0.1, 0.0),
                           [0.0, 0.0, 0.0], airspeed_mps=16.0)


# ----------------------------------------------------------------------------- parameters


def test_config_change_applies_the_change_and_ignores_other_names() -> None:
    cfg, reason = ml.config_change(DEFAULTS, {"max_thrust_n": 20.0, "use_sim_time": True})
    assert reason == "" and cfg is not None
    assert cfg.max_thrust_n == 20.0 and cfg.mode == "gcs"


@pytest.mark.parametrize("change, name", [
    ({"setpoint_rate_hz": 5.0}, "setpoint_rate_hz"),
    ({"cmd_loss_timeout_s": 0.1}, "cmd_loss_timeout_s"),  # below cmd_timeout_s 0.5
    ({"mode": "plane"}, "mode"),
    ({"signing_key_file": "relative.key"}, "signing_key_file"),
    ({"connection": "udp:nohost"}, "connection"),
])
def test_config_change_refuses_a_bad_value_naming_it(change: dict[str, Any], name: str) -> None:
    cfg, reason = ml.config_change(DEFAULTS, change)
    assert cfg is None and name in reason


def test_config_change_turns_a_wrong_type_into_a_reason() -> None:
    cfg, reason = ml.config_change(DEFAULTS, {"heartbeat_rate_hz": "fast"})
    assert cfg is None and reason


def test_reconfigure_takes_the_run_time_parameters() -> None:
    o = Outputs()
    core = o.core(mode="offboard")
    cfg, _ = ml.config_change(DEFAULTS, {"mode": "offboard", "max_thrust_n": 30.0, "cmd_timeout_s": 0.8,
                                         "cmd_loss_timeout_s": 2.0, "cmd_loss_action": "none"})
    assert cfg is not None
    core.reconfigure(cfg)
    assert (core.setpoints.max_thrust_n, core.setpoints.cmd_timeout_s) == (30.0, 0.8)
    assert core.loss.config == cfg.loss() and core.cfg is cfg
    gcs = o.core()
    cfg, _ = ml.config_change(DEFAULTS, {"odom_timeout_s": 2.5})
    assert cfg is not None
    gcs.reconfigure(cfg)
    assert gcs.telemetry.config.odom_timeout_s == 2.5


# ----------------------------------------------------------------------------- the link and the status


@pytest.mark.parametrize("mode, producers", [
    ("gcs", ["heartbeat", "telemetry"]),
    ("offboard", ["heartbeat", "setpoints", "command loss"]),
])
def test_open_starts_the_link_with_the_modes_producers_and_close_stops_it(mode: str, producers: list[str]) -> None:
    core = Outputs().core(mode=mode)
    with pytest.raises(RuntimeError, match="closed"):
        core.live_link()
    core.open()
    link = core.live_link()
    assert isinstance(link, FakeLink) and link.started
    assert [name for _, name in link.periodic] == producers
    assert link.config == core.link_cfg
    core.close()
    assert link.closed and core.link is None and core.status() is None


def test_startup_lines_warn_when_offboard_is_unsigned() -> None:
    lines = Outputs().core(mode="offboard").startup_lines()
    assert [level for level, _ in lines] == [logging.INFO, logging.WARNING]
    assert "mode offboard on udpin:0.0.0.0:14540 as 1/191, peer 1/1, signing off" in lines[0][1]
    assert "signing is off" in lines[1][1]
    assert [level for level, _ in Outputs().core().startup_lines()] == [logging.INFO]


@pytest.mark.parametrize("changes, level, message", [
    ({"connected": False, "last_error": "cannot bind"}, "ERROR", "cannot bind"),
    ({"connected": False}, "ERROR", "connection not open yet"),
    ({}, "OK", "link up to 1/1"),
    ({"link_up": False, "heartbeat_age_s": math.inf}, "WARN", "link down: last peer heartbeat never"),
    ({"link_up": False, "heartbeat_age_s": 4.26}, "WARN", "link down: last peer heartbeat 4.3 s ago"),
    ({"link_up": False, "heartbeat_age_s": 4.0, "rx_unsigned": 3, "rx_replayed": 1}, "WARN",
     "link down: last peer heartbeat 4.0 s ago (dropped unsigned/wrongly signed/replayed: 3/0/1)"),
])
def test_status_level_and_message_follow_the_link(changes: dict[str, Any], level: str, message: str) -> None:
    core = Outputs().core()
    core.open()
    assert isinstance(core.link, FakeLink)
    core.link.st = link_status(**changes)
    st = core.status()
    assert st is not None
    assert (st.level, st.message, st.hardware_id) == (level, message, "udpout:127.0.0.1:14550")
    assert st.values["mode"] == "gcs" and st.values["bad_input"] == "" and "dropped" in st.values


def test_gcs_status_feeds_the_link_quality_into_the_telemetry() -> None:
    core = Outputs().core()
    core.open()
    assert isinstance(core.link, FakeLink)
    core.link.st = link_status(seq_lost=25, rx_messages=75, rx_bad_data=2, rx_unknown=1)
    core.status()
    assert core.telemetry.link_drop_rate == pytest.approx(0.25)
    assert core.telemetry.link_errors == 3


def test_offboard_status_adds_the_setpoints_and_the_command_loss() -> None:
    core = Outputs().core(mode="offboard")
    core.open()
    st = core.status()
    assert st is not None
    assert st.values["setpoints"] == "waiting for uav/cmd" and st.values["setpoints_sent"] == 0
    assert st.values["cmd_loss"] == "waiting for uav/cmd" and "loss_holds_sent" in st.values


def test_reject_logs_each_distinct_problem_once_and_shows_the_last() -> None:
    o = Outputs()
    core = o.core()
    core.open()
    for line in ("ignoring uav/odom: NaN", "ignoring uav/odom: NaN", "ignoring uav/cmd: no names"):
        core.reject(line)
    assert o.take() == [("say", logging.ERROR, "ignoring uav/odom: NaN"),
                        ("say", logging.ERROR, "ignoring uav/cmd: no names")]
    st = core.status()
    assert st is not None and st.values["bad_input"] == "ignoring uav/cmd: no names"


# ----------------------------------------------------------------------------- the worker's hand-over


def test_link_lines_and_changes_are_logged_then_reported_in_order() -> None:
    o = Outputs()
    core = o.core()
    core.open()
    core.on_link_event("cannot open udpout:127.0.0.1:14550: refused")
    core.on_link_event("connection udpout:127.0.0.1:14550 open")
    core.on_link_change(True, link_status(peer_system=2, peer_component=3))
    core.on_link_change(False, link_status(link_up=False))
    assert o.wakes == 4 and o.out == []  # the worker only queues
    core.drain()
    kinds = [(e[0], e[1]) if e[0] == "say" else (e[0],) for e in o.out]
    assert kinds == [("say", logging.ERROR), ("status",), ("say", logging.INFO), ("status",),
                     ("say", logging.INFO), ("status",), ("say", logging.WARNING), ("status",)]
    assert o.out[4][2] == "MAVLink link up: heartbeat from 2/3"
    assert o.out[6][2] == "MAVLink link down: no heartbeat for 3.0 s"


def test_drain_reports_nothing_while_the_link_is_closed() -> None:
    o = Outputs()
    core = o.core()
    core.on_link_event("connection closed")
    core.drain()
    assert o.take() == [("say", logging.INFO, "connection closed")]


def test_gcs_answers_the_peers_messages_on_the_link() -> None:
    core = Outputs().core()
    core.on_mavlink(mavlink.MAVLink_ping_message(1, 5, 0, 0))  # closed: nothing, no error
    core.open()
    assert isinstance(core.link, FakeLink)
    ping = mavlink.MAVLink_ping_message(1, 5, 0, 0)
    ping._header = mavlink.MAVLink_header(ping.id, srcSystem=255, srcComponent=190)
    core.on_mavlink(ping)
    assert core.link.sent == ml.gcs_replies(ping, (1, mavlink.MAV_COMP_ID_AUTOPILOT1))


def test_offboard_reads_the_autopilots_mode_from_its_heartbeat() -> None:
    core = Outputs().core(mode="offboard")
    core.open()
    beat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_PX4, 0,
                                             ml.PX4_CUSTOM_MAIN_MODE_OFFBOARD << 16, mavlink.MAV_STATE_ACTIVE, 3)
    core.on_mavlink(beat)
    assert core.loss.status()["autopilot_mode"] == "offboard"


def test_offboard_loss_hold_is_commanded_off_the_worker_and_logged_after_what_led_to_it() -> None:
    o = Outputs()
    core = o.core(mode="offboard")
    core.loss = ml.CommandLoss(core.cfg.loss(), lambda now_s: FIX)  # a position to hold at, without telemetry
    core.open()
    link = core.live_link()
    assert isinstance(link, FakeLink)
    core.on_command(fw_cmd(), 0.0)
    core.setpoints.update_odometry(odom_east())
    assert len(core.setpoints(0.1)) == 1 and core.setpoints.state == "sending"
    assert core.watch_commands(0.1) == []  # fresh, streaming: the autopilot flies our setpoints
    core.drain()
    out = o.take()
    assert out[0] == ("say", logging.INFO, "sending SET_ATTITUDE_TARGET from uav/cmd") and out[1][0] == "status"
    core.setpoints(0.7)  # stale: the setpoints stop
    core.watch_commands(0.7)
    core.watch_commands(1.2)  # lost (1.2 s > 1 s): one hold for the loss group
    assert o.loss_wakes == 1 and link.commands == []
    core.command_loss_work()
    kind, command, params, kwargs = link.commands[0]
    assert (kind, command) == ("int", mavlink.MAV_CMD_DO_REPOSITION)
    assert kwargs["x"] == round(FIX.latitude_deg * 1e7) and kwargs["timeout_s"] == core.cfg.command_timeout_s
    core.drain()
    says = [e for e in o.out if e[0] == "say"]
    assert says[0][2].startswith("uav/cmd stale")  # the stale line before the hold's
    assert says[-1][1] == logging.WARNING and "DO_REPOSITION hold at" in says[-1][2]
    assert "MAV_RESULT_ACCEPTED" in says[-1][2]
    assert o.out[-1][0] == "status"
    st = o.out[-1][1]
    assert st.values["cmd_loss"] == "lost: holding" and st.values["loss_holds_sent"] == 1


def test_offboard_resume_requests_offboard_again() -> None:
    o = Outputs()
    core = o.core(mode="offboard")
    core.loss = ml.CommandLoss(core.cfg.loss(), lambda now_s: FIX)
    core.open()
    link = core.live_link()
    assert isinstance(link, FakeLink)
    core.on_command(fw_cmd(), 0.0)
    core.setpoints.update_odometry(odom_east())
    core.setpoints(0.1)
    core.watch_commands(0.1)
    core.setpoints(1.5)
    core.watch_commands(1.5)
    core.command_loss_work()
    for t in (2.05, 2.3, 2.6):  # back: fresh commands, the setpoints flow 0.55 s
        core.on_command(fw_cmd(), t - 0.01)
        core.setpoints(t)
        core.watch_commands(t)
    core.command_loss_work()
    assert [(k, c) for k, c, _, _ in link.commands] == [("int", mavlink.MAV_CMD_DO_REPOSITION),
                                                        ("long", mavlink.MAV_CMD_DO_SET_MODE)]
    assert link.commands[1][2] == list(ml.PX4_OFFBOARD_MODE_PARAMS)
    core.drain()
    assert any(e[0] == "say" and "set OFFBOARD: MAV_RESULT_ACCEPTED" in e[2] for e in o.out)


def test_offboard_odometry_goes_to_the_publisher_on_drain() -> None:
    o = Outputs()
    core = o.core(mode="offboard")
    core.open()
    sent = []
    core.assembler.update = lambda msg, stamp_s, now_s: sent.append(stamp_s) or odom_east()  # type: ignore[method-assign]
    core.on_mavlink(mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert sent == [12.5] and o.wakes == 1
    core.drain()
    assert [e[0] for e in o.out] == ["odom"]


def test_command_reports_the_ack_and_logs_it() -> None:
    o = Outputs()
    core = o.core(mode="offboard")
    core.open()
    accepted, text = core.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "arm")
    assert accepted and text == "arm: MAV_RESULT_ACCEPTED after 1 attempt(s), 0.05 s"
    assert o.take() == [("say", logging.INFO, text)]


def test_bridge_core_imports_without_ros() -> None:
    code = ("import sys\n"
            "for name in ('rclpy', 'rcl_interfaces', 'diagnostic_msgs', 'nav_msgs', 'sensor_msgs', 'std_srvs'):\n"
            "    sys.modules[name] = None\n"
            "import hpf_controller.mavlink.bridge\nprint('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
