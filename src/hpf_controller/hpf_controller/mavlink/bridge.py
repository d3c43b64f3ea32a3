"""What mavlink_bridge_node does, less the ROS messages: the mode's producers, the link, the hand-over queues.

ROS-free. :class:`BridgeCore` is made from a validated :class:`~hpf_controller.mavlink.BridgeConfig`
(:func:`config_change` builds and checks one from the parameters and a change to them). It holds
the mode's side (gcs: :class:`GcsTelemetry`; offboard: :class:`SetpointStream`,
:class:`AutopilotOdometry`, :class:`CommandLoss`), opens and closes the :class:`MavlinkLink`,
and queues what the link's worker produces (odometry, link changes, log lines) until the node's
executor drains it (:meth:`BridgeCore.drain`, woken by ``wake``); the command loss's hold and
resume requests wait for ``loss_wake`` and are commanded, ACK awaited, by
:meth:`BridgeCore.command_loss_work`. Its outputs go to callables: ``say(level, text)``,
``report(BridgeStatus)`` (``mavlink/status``) and ``publish_odometry(odom)`` (``uav/odom``).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from hpf_controller.reporting import Say
from hpf_controller.state import ControlCommand, VehicleOdometry

from .config import BridgeConfig
from .gcs import GcsTelemetry, gcs_replies
from .link import LinkStatus, MavlinkLink
from .loss import CommandLoss, HoldRequest, ResumeRequest, command_hold
from .messages import PX4_OFFBOARD_MODE_PARAMS, companion_heartbeat, mavlink
from .offboard import AutopilotOdometry, SetpointStream

__all__ = ["STATUS_NAME", "BridgeCore", "BridgeStatus", "config_change", "link_status"]

#: The diagnostic's name on ``mavlink/status``.
STATUS_NAME = "mavlink_bridge: link"


def config_change(values: Mapping[str, Any], changes: Mapping[str, Any]) -> tuple[BridgeConfig | None, str]:
    """The configuration of the parameters ``values`` with ``changes`` applied: (config, '') or (None, the reason).

    Names that are no :class:`BridgeConfig` field (``use_sim_time``) are ignored.
    """
    names = [f.name for f in dataclasses.fields(BridgeConfig)]
    try:
        return BridgeConfig(**{n: changes.get(n, values[n]) for n in names}), ""
    except (ValueError, TypeError) as exc:
        return None, str(exc)


@dataclass(frozen=True)
class BridgeStatus:
    """One ``mavlink/status`` diagnostic: level ``OK`` / ``WARN`` / ``ERROR``, message, values (all as ``str``)."""

    level: str
    message: str
    values: dict[str, Any]
    hardware_id: str


def link_status(mode: str, connection: str, st: LinkStatus, bad_input: str) -> BridgeStatus:
    """The diagnostic of the link status ``st`` (the mode's own values are added by :meth:`BridgeCore.status`)."""
    if not st.connected:
        level, message = "ERROR", st.last_error or "connection not open yet"
    elif st.link_up:
        level, message = "OK", f"link up to {st.peer_system}/{st.peer_component}"
    else:
        age = "never" if math.isinf(st.heartbeat_age_s) else f"{st.heartbeat_age_s:.1f} s ago"
        level, message = "WARN", f"link down: last peer heartbeat {age}"
        if st.rx_unsigned + st.rx_bad_signature + st.rx_replayed:
            message += (f" (dropped unsigned/wrongly signed/replayed: {st.rx_unsigned}/{st.rx_bad_signature}/"
                        f"{st.rx_replayed})")
    return BridgeStatus(level, message, {"mode": mode, **st.as_dict(), "bad_input": bad_input}, connection)


class BridgeCore:
    """The bridge's logic between the node's callbacks and the link's worker thread.

    The node feeds decoded ``uav/odom`` / ``uav/cmd`` (:meth:`on_odometry`, :meth:`on_command`) and
    bad input (:meth:`reject`); the link's worker calls :meth:`on_mavlink`, :meth:`on_link_change`,
    :meth:`on_link_event` and (offboard) :meth:`watch_commands`, which only queue and call ``wake`` /
    ``loss_wake``; :meth:`drain` (executor) logs and publishes what was queued, in order, and
    :meth:`command_loss_work` (its own callback group) commands the loss's requests.

    Parameters
    ----------
    config : BridgeConfig
        The validated parameters; the signing key file, if any, is read here (``ValueError``).
    say : Say
        ``say(level, text)``: one log line.
    report : callable
        ``report(BridgeStatus)``: publish ``mavlink/status``.
    publish_odometry : callable
        ``publish_odometry(VehicleOdometry)``: publish ``uav/odom`` (offboard).
    wake, loss_wake : callable
        Wake the executor to :meth:`drain` / to :meth:`command_loss_work` (thread-safe triggers).
    stamp_s : callable
        The node's clock, s (the stamps of the autopilot's odometry).
    link_factory : callable
        Makes the link (``MavlinkLink``'s signature; a test passes a fake).
    """

    def __init__(self, config: BridgeConfig, *, say: Say, report: Callable[[BridgeStatus], None],
                 publish_odometry: Callable[[VehicleOdometry], None], wake: Callable[[], None],
                 loss_wake: Callable[[], None], stamp_s: Callable[[], float],
                 link_factory: Callable[..., MavlinkLink] = MavlinkLink) -> None:
        self.cfg = config
        self.link_cfg = config.link()
        self._say, self._report, self._publish_odometry = say, report, publish_odometry
        self._wake, self._loss_wake, self._stamp_s = wake, loss_wake, stamp_s
        self._link_factory = link_factory
        self.link: MavlinkLink | None = None
        self.bad_input = ""
        self._events: collections.deque[Any] = collections.deque(maxlen=256)
        self._loss_work: collections.deque[HoldRequest | ResumeRequest] = collections.deque()
        if config.mode == "gcs":
            self.telemetry = GcsTelemetry(config.telemetry(), self._uptime_ms)
        else:
            self.setpoints = SetpointStream(max_thrust_n=config.max_thrust_n, cmd_timeout_s=config.cmd_timeout_s,
                                            target=lambda: self.live_link().target, uptime_ms=self._uptime_ms)
            self.assembler = AutopilotOdometry(config.telemetry().home)
            self.loss = CommandLoss(config.loss(), self.assembler.position)

    def startup_lines(self) -> list[tuple[int, str]]:
        """What to log once configured: where and who the link is, and a warning when offboard is unsigned."""
        c = self.link_cfg
        signing = "off" if c.signing is None else f"on (link id {c.signing.link_id})"
        lines = [(logging.INFO, f"mode {self.cfg.mode} on {c.connection} as {c.source_system}/{c.source_component},"
                                f" peer {c.target_system or 'any'}/{c.target_component or 'any'}, signing {signing}")]
        if c.signing is None and self.cfg.mode == "offboard":
            lines.append((logging.WARNING,
                          f"MAVLink signing is off: anyone who reaches {c.connection} can send this bridge telemetry "
                          "and receive its setpoints (set signing_key_file; docs/mavlink.md)"))
        return lines

    def reconfigure(self, config: BridgeConfig) -> None:
        """Take the run-time parameters of ``config`` (the others shape the link and wait for a new configure)."""
        self.cfg = config
        if config.mode == "gcs":
            self.telemetry.config = config.telemetry()
        else:
            self.setpoints.max_thrust_n, self.setpoints.cmd_timeout_s = config.max_thrust_n, config.cmd_timeout_s
            self.loss.config = config.loss()

    # -- the link
    def open(self) -> None:
        """Make the link with the mode's periodic producers and start its worker."""
        cfg = self.cfg
        link = self._link_factory(self.link_cfg, on_message=self.on_mavlink, on_link_change=self.on_link_change,
                                  on_event=self.on_link_event)
        if cfg.mode == "gcs":
            link.add_periodic(cfg.heartbeat_rate_hz, self.telemetry.heartbeat, "heartbeat")
            link.add_periodic(cfg.telemetry_rate_hz, self.telemetry.telemetry, "telemetry")
        else:
            link.add_periodic(cfg.heartbeat_rate_hz, companion_heartbeat, "heartbeat")
            link.add_periodic(cfg.setpoint_rate_hz, self.setpoints, "setpoints")
            link.add_periodic(cfg.setpoint_rate_hz, self.watch_commands, "command loss")
        self.link = link
        link.start()

    def close(self) -> None:
        """Stop the link's worker (no MAVLink traffic until :meth:`open`)."""
        if self.link is not None:
            self.link.close()
            self.link = None

    def live_link(self) -> MavlinkLink:
        """The open link (``RuntimeError`` while closed)."""
        if self.link is None:
            raise RuntimeError("the MAVLink link is closed (the bridge is not active)")
        return self.link

    def _uptime_ms(self) -> int:
        return self.link.uptime_ms if self.link is not None else 0

    # -- ROS -> MAVLink (executor threads; setters only)
    def on_odometry(self, odom: VehicleOdometry, now_s: float) -> None:
        """A decoded ``uav/odom`` (gcs) at ``now_s`` (monotonic s)."""
        self.telemetry.update_odometry(odom, now_s)

    def on_command(self, cmd: ControlCommand, now_s: float) -> None:
        """A decoded ``uav/cmd`` at ``now_s`` (monotonic s)."""
        if self.cfg.mode == "gcs":
            self.telemetry.update_command(cmd)
        else:
            self.setpoints.update_command(cmd, now_s)
            self.loss.update_command(now_s)

    def reject(self, line: str) -> None:
        """Bad input: logged once per distinct problem (not once per message), shown in the status."""
        if line != self.bad_input:
            self._say(logging.ERROR, line)
        self.bad_input = line

    def command(self, command: int, params: list[float], what: str) -> tuple[bool, str]:
        """COMMAND_LONG ``command`` and its ACK (blocks for at most ``command_timeout_s``): (accepted, the line)."""
        res = self.live_link().command_long(command, params, timeout_s=self.cfg.command_timeout_s)
        text = f"{what}: {res.message} after {res.attempts} attempt(s), {res.seconds:.2f} s"
        self._say(logging.INFO if res.accepted else logging.WARNING, text)
        return res.accepted, text

    # -- command loss: the worker polls, the loss group commands (and waits for the ACKs)
    def watch_commands(self, now_s: float) -> list[Any]:
        """The link's periodic producer (offboard): poll the command loss; sends nothing itself."""
        for request in self.loss.poll(now_s, streaming=self.setpoints.state == "sending"):
            self._loss_work.append(request)
            self._loss_wake()
        if self.setpoints.events or self.loss.events:
            self._events.append(("lines",))
            self._wake()
        return []

    def command_loss_work(self) -> None:
        """Command each queued hold or resume and wait for its ACK; its outcome is queued for :meth:`drain`."""
        while self._loss_work:
            request = self._loss_work.popleft()
            if isinstance(request, HoldRequest):
                res = command_hold(self.live_link(), request, timeout_s=self.cfg.command_timeout_s)
                level, line = self.loss.hold_done(request, res)
            else:
                res = self.live_link().command_long(mavlink.MAV_CMD_DO_SET_MODE, PX4_OFFBOARD_MODE_PARAMS,
                                                    timeout_s=self.cfg.command_timeout_s)
                level, line = self.loss.resume_done(request, res)
            self._events.append(("log", level, line))
            self._wake()

    # -- MAVLink -> ROS (worker thread: quick hand-over, then wake the executor)
    def on_mavlink(self, msg: Any) -> None:
        """A message from the peer: gcs answers it; offboard assembles odometry and reads the autopilot's mode."""
        if self.cfg.mode == "gcs":
            link = self.link
            if link is None:  # closed meanwhile
                return
            for reply in gcs_replies(msg, (link.config.source_system, link.config.source_component)):
                link.send(reply)
            return
        if msg.get_type() == "HEARTBEAT":
            self.loss.update_heartbeat(msg)
        odom = self.assembler.update(msg, self._stamp_s(), time.monotonic())
        if odom is not None:
            self.setpoints.update_odometry(odom)
            self._events.append(odom)
            self._wake()

    def on_link_change(self, up: bool, status: LinkStatus) -> None:
        """The peer's heartbeat came or went."""
        self._events.append(("link", up, status))
        self._wake()

    def on_link_event(self, line: str) -> None:
        """A line from the link (connection opened, failed)."""
        self._events.append(line)
        self._wake()

    # -- the executor's side
    def _log_lines(self) -> bool:
        logged = bool(self.setpoints.events or self.loss.events)
        while self.setpoints.events:
            self._say(logging.INFO, self.setpoints.events.pop(0))
        while self.loss.events:
            self._say(*self.loss.events.pop(0))
        return logged

    def drain(self) -> None:
        """Log and publish what the worker queued, in its order (each log line before the status it changes)."""
        while self._events:
            item = self._events.popleft()
            if isinstance(item, str):
                self._say(logging.ERROR if item.startswith("cannot") else logging.INFO, item)
                self.publish_status()
            elif isinstance(item, tuple) and item[0] in ("log", "lines"):
                logged = self._log_lines()  # first what led to it (a stale line before its loss line)
                if item[0] == "log":
                    if item[2]:
                        self._say(item[1], item[2])
                    self.publish_status()
                elif logged:
                    self.publish_status()
            elif isinstance(item, tuple):
                _, up, st = item
                if up:
                    self._say(logging.INFO, f"MAVLink link up: heartbeat from {st.peer_system}/{st.peer_component}")
                else:
                    self._say(logging.WARNING,
                              f"MAVLink link down: no heartbeat for {self.link_cfg.link_timeout_s:.1f} s")
                self.publish_status()
            else:
                self._publish_odometry(item)

    def status(self) -> BridgeStatus | None:
        """The ``mavlink/status`` diagnostic now (None while the link is closed); logs what is pending first."""
        if self.link is None:
            return None
        if self.cfg.mode == "offboard":
            self._log_lines()
        st = self.link.status()
        if self.cfg.mode == "gcs":
            self.telemetry.link_drop_rate = st.seq_lost / max(1, st.seq_lost + st.rx_messages)
            self.telemetry.link_errors = st.dropped
        out = link_status(self.cfg.mode, self.link_cfg.connection, st, self.bad_input)
        if self.cfg.mode == "offboard":
            out.values.update(setpoints=self.setpoints.state, setpoints_sent=self.setpoints.sent, **self.loss.status())
        return out

    def publish_status(self) -> None:
        """Report :meth:`status` (nothing while the link is closed: the publisher is off)."""
        st = self.status()
        if st is not None:
            self._report(st)
