"""The MAVLink link: a pymavlink connection served by one worker thread.

ROS-free (pymavlink, stdlib). :class:`MavlinkLink` owns the connection (any pymavlink
connection string, opened by :func:`open_connection`) and ONE worker thread that
receives with a short blocking timeout, runs the periodic producers (heartbeat,
telemetry, setpoints), tracks the peer's heartbeat (link up / down after
``link_timeout_s``) and counts everything it drops: bad CRC and bad prefix frames,
unknown message ids, other systems' traffic, exceptions and, with signing on, frames
that are not validly signed. No exception from the wire ever leaves the thread.
:meth:`MavlinkLink.command_long` and :meth:`MavlinkLink.command_int` send a command
from any thread and wait for its COMMAND_ACK with a deadline.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from .commands import CommandResult, CommandWaiter
from .config import LinkConfig
from .messages import mavlink
from .signing import FrameSigning

__all__ = ["LinkStatus", "MavlinkLink", "Producer", "open_connection"]

_log = logging.getLogger(__name__)


def _uptime_ms(t0: float, now: float) -> int:
    return int(max(0.0, now - t0) * 1000.0) & 0xFFFFFFFF


def open_connection(config: LinkConfig) -> Any:
    """Open the pymavlink connection of ``config`` (MAVLink 2, common dialect; signing is the link's business)."""
    # pymavlink has no per-connection protocol choice: mavutil.set_dialect (run by mavlink_connection) picks the
    # MAVLink 1 or 2 dialect module by the MAVLINK20 environment variable of the process, so set it here, where the
    # link is made (pymavlink sets it itself on the first MAVLink 2 frame it receives).
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    device, baud = config.connection, 115200
    if device.startswith(("/dev/", "COM")):
        for sep in (",", ":"):
            head, _, tail = device.rpartition(sep)
            if head and tail.isdigit():
                device, baud = head, int(tail)
                break
    # One TCP connect attempt here (the link's worker retries); reconnect by itself after a drop.
    conn = mavutil.mavlink_connection(
        device, baud=baud, source_system=int(config.source_system), source_component=int(config.source_component),
        dialect="common", retries=0, autoreconnect=True,
    )
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    return conn


@dataclass(frozen=True)
class LinkStatus:
    """A snapshot of the link's health and counters (what the node puts on ``mavlink/status``)."""

    connected: bool
    link_up: bool
    peer_system: int
    peer_component: int
    heartbeat_age_s: float
    link_changes: int
    rx_messages: int
    rx_heartbeats: int
    rx_bad_data: int
    rx_unknown: int
    rx_other_system: int
    rx_exceptions: int
    parser_receive_errors: int
    seq_lost: int
    tx_messages: int
    tx_errors: int
    last_error: str
    signing: bool = False
    rx_signed: int = 0
    rx_unsigned: int = 0
    rx_bad_signature: int = 0
    rx_replayed: int = 0

    @property
    def dropped(self) -> int:
        """Everything received and not used: bad frames, unknown ids, other systems, exceptions, failed signatures."""
        return (self.rx_bad_data + self.rx_unknown + self.rx_other_system + self.rx_exceptions + self.rx_unsigned
                + self.rx_bad_signature + self.rx_replayed)

    def as_dict(self) -> dict[str, Any]:
        """Fields plus ``dropped``, for a diagnostic."""
        out = dataclasses.asdict(self)
        out["dropped"] = self.dropped
        return out


Producer = Callable[[float], Iterable[Any]]


class _Periodic:
    def __init__(self, rate_hz: float, producer: Producer, name: str):
        self.period_s = 1.0 / rate_hz
        self.producer = producer
        self.name = name
        self.next_s = 0.0


class MavlinkLink:
    """A pymavlink connection served by one worker thread.

    The worker loop: wait up to ``poll_s`` for bytes, drain and dispatch every parsed
    message (peer messages to ``on_message``), run the periodic producers that are
    due and send what they return, then check the peer heartbeat's age. Callbacks run
    in the worker thread and must be quick and non-blocking (the node hands data to
    the ROS executor through a guard condition).

    Parameters
    ----------
    config : LinkConfig
        Connection and ids.
    on_message : callable, optional
        ``on_message(msg)`` for every good message from the peer system.
    on_link_change : callable, optional
        ``on_link_change(up: bool, status: LinkStatus)`` once per change.
    on_event : callable, optional
        ``on_event(line)`` once per connection event: opened, or cannot open (with the reason).
    connection : object, optional
        An already open pymavlink connection (tests). By default the worker opens
        ``config`` itself and retries every ``reopen_s`` while that fails (a missing serial
        device, a port in use, a TCP peer not listening yet), so nothing blocks the caller.
    reopen_s : float
        Retry period for opening the connection, s.

    With ``config.signing`` every frame sent is signed, and a frame received that is
    unsigned, wrongly signed or replayed is counted (``rx_unsigned``, ``rx_bad_signature``,
    ``rx_replayed``) and dropped before anything else looks at it: only validly signed
    HEARTBEATs bring the link up.
    """

    def __init__(
        self,
        config: LinkConfig,
        *,
        on_message: Callable[[Any], None] | None = None,
        on_link_change: Callable[[bool, LinkStatus], None] | None = None,
        on_event: Callable[[str], None] | None = None,
        connection: Any = None,
        reopen_s: float = 1.0,
    ):
        self.config = config
        self._on_message = on_message
        self._on_link_change = on_link_change
        self._on_event = on_event
        self._signing = FrameSigning(config.signing) if config.signing is not None else None
        if connection is not None and self._signing is not None:
            self._signing.attach(connection)
        self._conn: Any = connection
        self._reopen_s = reopen_s
        self._open_error = ""
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._periodics: list[_Periodic] = []
        self._commands = CommandWaiter(self.send)
        self._t0 = time.monotonic()
        self._last_heartbeat: float | None = None
        self._link_up = False
        self._peer = (int(config.target_system), int(config.target_component))
        self._counts = dict(
            link_changes=0, rx_messages=0, rx_heartbeats=0, rx_bad_data=0, rx_unknown=0, rx_other_system=0,
            rx_exceptions=0, tx_messages=0, tx_errors=0, rx_signed=0, rx_unsigned=0, rx_bad_signature=0,
            rx_replayed=0,
        )
        self._last_error = ""

    # -- lifecycle
    def add_periodic(self, rate_hz: float, producer: Producer, name: str = "") -> None:
        """Call ``producer(now_monotonic_s)`` at ``rate_hz`` in the worker and send the messages it returns."""
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self._periodics.append(_Periodic(rate_hz, producer, name or getattr(producer, "__name__", "producer")))

    def start(self) -> None:
        """Start the worker thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mavlink-link", daemon=True)
            self._thread.start()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the worker and close the connection."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        try:
            if self._conn is not None:
                self._conn.close()
        except Exception as exc:  # noqa: BLE001  (closing a dead socket must not raise at shutdown)
            _log.debug("closing the MAVLink connection: %s", exc)

    @property
    def uptime_ms(self) -> int:
        """Milliseconds since the link was created (our ``time_boot_ms``)."""
        return _uptime_ms(self._t0, time.monotonic())

    @property
    def target(self) -> tuple[int, int]:
        """The peer's (system, component): the configured ids, or those of its first heartbeat."""
        with self._state_lock:
            return self._peer

    # -- sending
    def send(self, msg: Any) -> bool:
        """Send one message (thread-safe); False (and counted) if the write failed."""
        if self._conn is None:
            self._bump("tx_errors", f"send {msg.get_type()}: not connected")
            return False
        try:
            with self._send_lock:
                if self._signing is not None:
                    self._signing.before_send(self._conn.mav)
                self._conn.mav.send(msg)
        except Exception as exc:  # noqa: BLE001  (a failed write is counted, never raised)
            self._bump("tx_errors", f"send {msg.get_type()}: {exc}")
            return False
        self._bump("tx_messages")
        return True

    def command_long(
        self, command: int, params: Iterable[float] = (), *, timeout_s: float = 3.0, attempts: int = 3
    ) -> CommandResult:
        """Send COMMAND_LONG to the peer and wait for its COMMAND_ACK (MAVLink command protocol).

        The command is re-sent with an incremented ``confirmation`` when no ACK came in
        ``timeout_s / attempts``; MAV_RESULT_IN_PROGRESS keeps waiting until the deadline.
        Blocks the calling thread (never the worker) for at most ``timeout_s``.
        """
        p = [float(v) for v in params] + [0.0] * 7
        ts, tc = self.target
        return self._commands.run(
            int(command), lambda tries: mavlink.MAVLink_command_long_message(ts, tc, int(command), tries, *p[:7]),
            timeout_s, attempts)

    def command_int(
        self, command: int, params: Iterable[float] = (), *, x: int = 0, y: int = 0, z: float = 0.0,
        frame: int = mavlink.MAV_FRAME_GLOBAL, timeout_s: float = 3.0, attempts: int = 3,
    ) -> CommandResult:
        """Send COMMAND_INT (params 1-4, ``x``/``y`` = degrees * 1e7 in global frames, ``z``) and wait for its ACK.

        As :meth:`command_long`, except that a retransmission is identical (COMMAND_INT has
        no ``confirmation`` field; the commands sent this way are idempotent).
        """
        p = [float(v) for v in params] + [0.0] * 4
        ts, tc = self.target
        return self._commands.run(
            int(command), lambda tries: mavlink.MAVLink_command_int_message(
                ts, tc, int(frame), int(command), 0, 0, *p[:4], int(x), int(y), float(z)),
            timeout_s, attempts)

    # -- status
    def status(self) -> LinkStatus:
        """Counters and link state now (thread-safe snapshot)."""
        now = time.monotonic()
        mav = getattr(self._conn, "mav", None)
        with self._state_lock:
            age = math.inf if self._last_heartbeat is None else now - self._last_heartbeat
            return LinkStatus(
                connected=self._conn is not None,
                link_up=self._link_up,
                peer_system=self._peer[0],
                peer_component=self._peer[1],
                heartbeat_age_s=age,
                parser_receive_errors=int(getattr(mav, "total_receive_errors", 0)),
                seq_lost=int(getattr(self._conn, "mav_loss", 0)),
                last_error=self._last_error,
                signing=self._signing is not None,
                **self._counts,
            )

    def _bump(self, key: str, error: str = "") -> None:
        with self._state_lock:
            self._counts[key] += 1
            if error:
                self._last_error = error
        if error:
            _log.debug("%s: %s", key, error)

    # -- worker
    def _open(self) -> bool:
        try:
            conn = open_connection(self.config)
            if self._signing is not None:
                self._signing.attach(conn)
        except Exception as exc:  # noqa: BLE001  (pymavlink raises OSError, SerialException, ...: retry them all)
            line = f"cannot open {self.config.connection}: {type(exc).__name__}: {exc}; retrying every " \
                   f"{self._reopen_s:.1f} s"
            with self._state_lock:
                self._last_error = line
            if line != self._open_error:
                self._open_error = line
                self._event(line)
            return False
        with self._send_lock:
            self._conn = conn
        self._open_error = ""
        self._event(f"opened {self.config.connection}")
        return True

    def _event(self, line: str) -> None:
        if self._on_event is not None:
            try:
                self._on_event(line)
            except Exception as exc:  # noqa: BLE001
                _log.debug("event callback: %s", exc)

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._conn is None and not self._open():
                self._stop.wait(self._reopen_s)
                continue
            try:
                self._receive()
            except Exception as exc:  # noqa: BLE001  (the worker must survive anything the wire sends)
                self._bump("rx_exceptions", f"receive: {type(exc).__name__}: {exc}")
                self._stop.wait(self.config.poll_s)
            now = time.monotonic()
            for task in self._periodics:
                if now >= task.next_s:
                    # Keep the phase (no drift); after a stall restart the schedule instead of bursting.
                    late = now - task.next_s >= task.period_s
                    task.next_s = now + task.period_s if late else task.next_s + task.period_s
                    try:
                        for msg in task.producer(now):
                            self.send(msg)
                    except Exception as exc:  # noqa: BLE001  (a producer bug is reported, the link lives on)
                        self._bump("rx_exceptions", f"producer {task.name}: {type(exc).__name__}: {exc}")
            self._check_timeout(now)

    def _receive(self) -> None:
        conn = self._conn
        # Drain even after a select() timeout: bytes may wait in the parser's buffer (several frames per datagram).
        conn.select(self.config.poll_s)
        for _ in range(1000):  # bounded drain
            try:
                msg = conn.recv_msg()
            except Exception as exc:  # noqa: BLE001  (pymavlink raises on some malformed input)
                self._bump("rx_exceptions", f"parse: {type(exc).__name__}: {exc}")
                continue
            if msg is None:
                return
            self._dispatch(msg)

    def _dispatch(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            reason = str(getattr(msg, "reason", "bad data"))
            if self._signing is not None and reason == "Invalid signature":
                self._rejected(bytes(msg.data))
            else:
                self._bump("rx_bad_data", reason)
            return
        if mtype.startswith("UNKNOWN_"):
            self._bump("rx_unknown", f"{mtype} from {msg.get_srcSystem()}")
            return
        if self._signing is not None:
            if not msg.get_signed():  # the parser refuses these already; a connection swapped under us must not
                self._rejected(bytes(msg.get_msgbuf()))
                return
            self._bump("rx_signed")
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        own = (self.config.source_system, self.config.source_component)
        want_sys, want_comp = self.config.target_system, self.config.target_component
        if src == own or (want_sys and src[0] != want_sys):
            self._bump("rx_other_system")
            return
        self._bump("rx_messages")
        if mtype == "HEARTBEAT" and (not want_comp or src[1] == want_comp):
            self._heartbeat(src)
        elif mtype == "COMMAND_ACK":
            self._commands.deliver(msg)
        if self._on_message is not None:
            try:
                self._on_message(msg)
            except Exception as exc:  # noqa: BLE001  (a decoder rejecting a message must not kill the link)
                self._bump("rx_exceptions", f"handling {mtype}: {type(exc).__name__}: {exc}")

    def _rejected(self, frame: bytes) -> None:
        assert self._signing is not None
        kind = self._signing.rejection(frame)
        # The header's ids, for the log only: nothing about an unauthenticated frame can be trusted.
        ids = frame[5:7] if frame[:1] == b"\xfd" else frame[3:5]
        src = "/".join(str(b) for b in ids) or "?"
        self._bump(f"rx_{kind}", f"dropped a frame from {src}: {kind.replace('_', ' ')} (signing is on)")

    def _heartbeat(self, src: tuple[int, int]) -> None:
        changed = False
        with self._state_lock:
            self._counts["rx_heartbeats"] += 1
            self._last_heartbeat = time.monotonic()
            if not self.config.target_system:
                self._peer = (src[0], src[1] if not self.config.target_component else self.config.target_component)
            if not self._link_up:
                self._link_up = changed = True
                self._counts["link_changes"] += 1
        if changed:
            self._notify(True)

    def _check_timeout(self, now: float) -> None:
        changed = False
        with self._state_lock:
            if self._link_up and self._last_heartbeat is not None:
                if now - self._last_heartbeat > self.config.link_timeout_s:
                    self._link_up = False
                    changed = True
                    self._counts["link_changes"] += 1
        if changed:
            self._notify(False)

    def _notify(self, up: bool) -> None:
        if self._on_link_change is not None:
            try:
                self._on_link_change(up, self.status())
            except Exception as exc:  # noqa: BLE001
                self._bump("rx_exceptions", f"link change callback: {exc}")
