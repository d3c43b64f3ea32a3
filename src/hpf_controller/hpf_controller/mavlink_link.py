"""The MAVLink side of the bridge: a pymavlink connection in its own thread, and the messages it speaks.

ROS-free (numpy, pymavlink, stdlib). Two parts:

- :class:`MavlinkLink` owns the connection (any pymavlink connection string) and ONE
  worker thread that receives with a short blocking timeout, runs the periodic
  producers (heartbeat, telemetry, setpoints), tracks the peer's heartbeat (link up /
  down after ``link_timeout_s``) and counts everything it drops: bad CRC and bad
  prefix frames, unknown message ids, other systems' traffic, exceptions. No exception
  from the wire ever leaves the thread. :meth:`MavlinkLink.command_long` and
  :meth:`MavlinkLink.command_int` send a command from any thread and wait for its
  COMMAND_ACK with a deadline.
- Encoders and decoders between the core types (:class:`~hpf_controller.state.VehicleOdometry`,
  :class:`~hpf_controller.state.ControlCommand`) and MAVLink common-dialect messages, and
  the stateful producers the node uses: :class:`GcsTelemetry` (mode ``gcs``: the
  bridge is the vehicle) and :class:`SetpointStream` / :class:`AutopilotOdometry` /
  :class:`CommandLoss` (mode ``offboard``: the bridge is a companion computer; the last
  commands a hold at the current position when ``uav/cmd`` stops).

Frames follow MAVROS (see :mod:`hpf_controller.frames` and ``docs/mavlink.md``).
MAVLink 2 with the common dialect: importing this module sets ``MAVLINK20=1`` in the
process environment (pymavlink selects its wire protocol from it).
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

import numpy as np

from hpf_controller import frames
from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand, VehicleOdometry

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402  (after MAVLINK20: pymavlink reads it at dialect selection)
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

mavutil.set_dialect("common")

__all__ = [
    "AutopilotOdometry",
    "BridgeConfig",
    "CommandLoss",
    "CommandResult",
    "GcsTelemetry",
    "GeodeticFix",
    "HoldRequest",
    "LinkConfig",
    "LinkStatus",
    "LossConfig",
    "MavlinkLink",
    "ResumeRequest",
    "SetpointStream",
    "TelemetryConfig",
    "attitude_target_from_command",
    "autopilot_mode",
    "command_hold",
    "companion_heartbeat",
    "decode_attitude_target",
    "encode_vehicle",
    "gcs_replies",
    "mavlink",
    "result_name",
]

_log = logging.getLogger(__name__)

#: PX4's custom main mode number for OFFBOARD (px4_custom_mode.h), sent in MAV_CMD_DO_SET_MODE param2.
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
#: SET_ATTITUDE_TARGET type_mask: use the quaternion and thrust, ignore the three body rates.
ATTITUDE_ONLY_TYPE_MASK = (
    mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
#: The sensors a simulated vehicle claims in SYS_STATUS (present, enabled and healthy).
SIM_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
)
_CONNECTION_PREFIXES = ("udpin:", "udpout:", "udpbcast:", "udp:", "tcp:", "tcpin:", "/dev/", "COM")


def result_name(result: int | None) -> str:
    """Name of a MAV_RESULT value (``MAV_RESULT_DENIED``), or ``no ACK``."""
    if result is None:
        return "no ACK"
    entry = mavlink.enums["MAV_RESULT"].get(int(result))
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def _uptime_ms(t0: float, now: float) -> int:
    return int(max(0.0, now - t0) * 1000.0) & 0xFFFFFFFF


# ----------------------------------------------------------------------------- link


@dataclass(frozen=True)
class LinkConfig:
    """Where and who the bridge is on the MAVLink side.

    Parameters
    ----------
    connection : str
        A pymavlink connection string: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``,
        ``tcp:HOST:PORT``, ``tcpin:HOST:PORT`` or a serial device ``/dev/ttyACM0``
        with an optional baud rate as ``/dev/ttyACM0:921600`` or ``/dev/ttyACM0,921600``.
    source_system, source_component : int
        Our system id (1..255) and component id (0..255).
    target_system, target_component : int
        The peer's ids; 0 accepts any (the first heartbeat's ids are then reported).
        Messages from other systems are counted and dropped.
    link_timeout_s : float
        The link is down when no heartbeat from the peer came for this long (> 0).
    poll_s : float
        The receive thread's blocking timeout (0.001..0.5 s); also the scheduling
        granularity of the periodic producers.
    """

    connection: str
    source_system: int = 1
    source_component: int = 1
    target_system: int = 0
    target_component: int = 0
    link_timeout_s: float = 3.0
    poll_s: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.connection, str) or not self.connection.startswith(_CONNECTION_PREFIXES):
            raise ValueError(
                f"connection must be a pymavlink connection string (udpin:/udpout:/tcp:/tcpin:HOST:PORT or a "
                f"serial device), got {self.connection!r}"
            )
        if self.connection.startswith(("udp", "tcp")):
            host_port = self.connection.split(":", 1)[1]
            host, _, port = host_port.rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ValueError(f"connection {self.connection!r} needs HOST:PORT with a port in 1..65535")
        if not 1 <= int(self.source_system) <= 255:
            raise ValueError(f"source_system must be in 1..255, got {self.source_system}")
        for name in ("source_component", "target_system", "target_component"):
            if not 0 <= int(getattr(self, name)) <= 255:
                raise ValueError(f"{name} must be in 0..255, got {getattr(self, name)}")
        if not (math.isfinite(self.link_timeout_s) and self.link_timeout_s > 0.0):
            raise ValueError(f"link_timeout_s must be > 0, got {self.link_timeout_s}")
        if not 0.001 <= self.poll_s <= 0.5:
            raise ValueError(f"poll_s must be in [0.001, 0.5] s, got {self.poll_s}")

    def open(self) -> Any:
        """Open the pymavlink connection (MAVLink 2, common dialect)."""
        device, baud = self.connection, 115200
        if device.startswith(("/dev/", "COM")):
            for sep in (",", ":"):
                head, _, tail = device.rpartition(sep)
                if head and tail.isdigit():
                    device, baud = head, int(tail)
                    break
        # One TCP connect attempt here (the link's worker retries); reconnect by itself after a drop.
        conn = mavutil.mavlink_connection(
            device, baud=baud, source_system=int(self.source_system), source_component=int(self.source_component),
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

    @property
    def dropped(self) -> int:
        """Everything received and not used: bad frames, unknown ids, other systems, exceptions."""
        return self.rx_bad_data + self.rx_unknown + self.rx_other_system + self.rx_exceptions

    def as_dict(self) -> dict[str, Any]:
        """Fields plus ``dropped``, for a diagnostic."""
        out = dataclasses.asdict(self)
        out["dropped"] = self.dropped
        return out


@dataclass(frozen=True)
class CommandResult:
    """The outcome of a COMMAND_LONG: ``accepted`` only on MAV_RESULT_ACCEPTED."""

    command: int
    accepted: bool
    result: int | None
    attempts: int
    seconds: float
    message: str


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
        self._conn: Any = connection
        self._reopen_s = reopen_s
        self._open_error = ""
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._periodics: list[_Periodic] = []
        self._waiters: dict[int, tuple[threading.Event, list[Any]]] = {}
        self._t0 = time.monotonic()
        self._last_heartbeat: float | None = None
        self._link_up = False
        self._peer = (int(config.target_system), int(config.target_component))
        self._counts = dict(
            link_changes=0, rx_messages=0, rx_heartbeats=0, rx_bad_data=0, rx_unknown=0, rx_other_system=0,
            rx_exceptions=0, tx_messages=0, tx_errors=0,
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
        return self._command(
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
        return self._command(
            int(command), lambda tries: mavlink.MAVLink_command_int_message(
                ts, tc, int(frame), int(command), 0, 0, *p[:4], int(x), int(y), float(z)),
            timeout_s, attempts)

    def _command(self, command: int, make: Callable[[int], Any], timeout_s: float, attempts: int) -> CommandResult:
        if not (math.isfinite(timeout_s) and timeout_s > 0.0) or attempts < 1:
            raise ValueError(f"timeout_s must be > 0 and attempts >= 1, got {timeout_s}, {attempts}")
        event, box = threading.Event(), list[Any]()
        with self._state_lock:
            self._waiters[command] = (event, box)
        start = time.monotonic()
        deadline = start + timeout_s
        tries = 0
        try:
            while time.monotonic() < deadline:
                if tries < attempts and not box:
                    self.send(make(tries))
                    tries += 1
                retry_at = min(deadline, time.monotonic() + timeout_s / attempts)
                while time.monotonic() < retry_at:
                    if event.wait(max(0.0, retry_at - time.monotonic())):
                        event.clear()
                        result = int(box[-1].result)
                        if result != mavlink.MAV_RESULT_IN_PROGRESS:
                            accepted = result == mavlink.MAV_RESULT_ACCEPTED
                            return CommandResult(command, accepted, result, tries, time.monotonic() - start,
                                                 result_name(result))
                if tries >= attempts and not box:
                    break
        finally:
            with self._state_lock:
                self._waiters.pop(command, None)
        return CommandResult(command, False, None, tries, time.monotonic() - start,
                             f"no COMMAND_ACK within {timeout_s:.1f} s ({tries} attempts)")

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
            conn = self.config.open()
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
            self._bump("rx_bad_data", str(getattr(msg, "reason", "bad data")))
            return
        if mtype.startswith("UNKNOWN_"):
            self._bump("rx_unknown", f"{mtype} from {msg.get_srcSystem()}")
            return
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
            with self._state_lock:
                waiter = self._waiters.get(int(msg.command))
            if waiter is not None:
                waiter[1].append(msg)
                waiter[0].set()
        if self._on_message is not None:
            try:
                self._on_message(msg)
            except Exception as exc:  # noqa: BLE001  (a decoder rejecting a message must not kill the link)
                self._bump("rx_exceptions", f"handling {mtype}: {type(exc).__name__}: {exc}")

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


# ----------------------------------------------------------------------------- bridge configuration

MODES = ("gcs", "offboard")
#: Per mode: connection, our (system, component), the peer's (system, component); 0 = any.
MODE_DEFAULTS: dict[str, tuple[str, int, int, int, int]] = {
    # The bridge IS the vehicle (system 1, autopilot component); any ground station may talk to it.
    "gcs": ("udpout:127.0.0.1:14550", 1, mavlink.MAV_COMP_ID_AUTOPILOT1, 0, 0),
    # A companion computer on the autopilot's system, talking to PX4's autopilot component (as MAVROS).
    "offboard": ("udpin:0.0.0.0:14540", 1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, 1, mavlink.MAV_COMP_ID_AUTOPILOT1),
}


@dataclass(frozen=True)
class BridgeConfig:
    """The bridge node's parameters, validated (``ValueError`` naming the bad one).

    Empty ``connection`` and negative ids mean the mode's default (:data:`MODE_DEFAULTS`).
    Rates in Hz, times in s, the home point in degrees and m AMSL, thrust in N.
    """

    mode: str = "gcs"
    connection: str = ""
    system_id: int = -1
    component_id: int = -1
    target_system: int = -1
    target_component: int = -1
    heartbeat_rate_hz: float = 1.0
    telemetry_rate_hz: float = 10.0
    setpoint_rate_hz: float = 20.0
    home_latitude_deg: float = 47.397742
    home_longitude_deg: float = 8.545594
    home_altitude_m: float = 488.0
    max_thrust_n: float = 15.0
    link_timeout_s: float = 3.0
    cmd_timeout_s: float = 0.5
    odom_timeout_s: float = 1.0
    command_timeout_s: float = 3.0
    cmd_loss_timeout_s: float = 1.0
    cmd_loss_action: str = "hold"
    cmd_loss_loiter_radius_m: float = 0.0
    resume_offboard: bool = True

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        for name in ("heartbeat_rate_hz", "telemetry_rate_hz"):
            if not (math.isfinite(getattr(self, name)) and 0.1 <= getattr(self, name) <= 100.0):
                raise ValueError(f"{name} must be in [0.1, 100] Hz, got {getattr(self, name)}")
        # PX4 leaves OFFBOARD when setpoints come slower than 2 Hz; keep a margin of 5.
        if not (math.isfinite(self.setpoint_rate_hz) and 10.0 <= self.setpoint_rate_hz <= 100.0):
            raise ValueError(f"setpoint_rate_hz must be in [10, 100] Hz, got {self.setpoint_rate_hz}")
        for name in ("link_timeout_s", "cmd_timeout_s", "odom_timeout_s", "command_timeout_s"):
            if not (math.isfinite(getattr(self, name)) and 0.0 < getattr(self, name) <= 60.0):
                raise ValueError(f"{name} must be in (0, 60] s, got {getattr(self, name)}")
        # The setpoints stop first (never fly on a stale command), then the loss action follows.
        if not self.cmd_timeout_s <= self.cmd_loss_timeout_s:
            raise ValueError(f"cmd_loss_timeout_s must be >= cmd_timeout_s ({self.cmd_timeout_s} s), got "
                             f"{self.cmd_loss_timeout_s}")
        self.loss()  # validates the loss action
        self.telemetry()  # validates the home point and thrust
        self.link()  # validates the connection and ids

    def link(self) -> LinkConfig:
        """The link configuration with the mode's defaults filled in."""
        conn, sys_id, comp_id, tsys, tcomp = MODE_DEFAULTS[self.mode]
        return LinkConfig(
            connection=self.connection or conn,
            source_system=sys_id if self.system_id < 0 else self.system_id,
            source_component=comp_id if self.component_id < 0 else self.component_id,
            target_system=tsys if self.target_system < 0 else self.target_system,
            target_component=tcomp if self.target_component < 0 else self.target_component,
            link_timeout_s=self.link_timeout_s,
        )

    def loss(self) -> LossConfig:
        """The offboard-mode command-loss configuration."""
        return LossConfig(timeout_s=self.cmd_loss_timeout_s, action=self.cmd_loss_action,
                          loiter_radius_m=self.cmd_loss_loiter_radius_m, resume_offboard=self.resume_offboard)

    def telemetry(self) -> TelemetryConfig:
        """The gcs-mode telemetry configuration."""
        home = frames.LocalTangentPlane(self.home_latitude_deg, self.home_longitude_deg, self.home_altitude_m)
        return TelemetryConfig(home, max_thrust_n=self.max_thrust_n, odom_timeout_s=self.odom_timeout_s)


# ----------------------------------------------------------------------------- gcs mode


@dataclass(frozen=True)
class TelemetryConfig:
    """What the bridge tells a ground station about the simulated vehicle (mode ``gcs``).

    Parameters
    ----------
    home : frames.LocalTangentPlane
        The ENU origin's latitude, longitude and altitude (GLOBAL_POSITION_INT).
    max_thrust_n : float
        Thrust that is 100 % throttle in VFR_HUD, N (> 0).
    odom_timeout_s : float
        Odometry older than this (receive time) makes the vehicle STANDBY and disarmed
        in HEARTBEAT, and stops the telemetry (> 0).
    """

    home: frames.LocalTangentPlane
    max_thrust_n: float = 20.0
    odom_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_thrust_n) and self.max_thrust_n > 0.0):
            raise ValueError(f"max_thrust_n must be > 0, got {self.max_thrust_n}")
        if not (math.isfinite(self.odom_timeout_s) and self.odom_timeout_s > 0.0):
            raise ValueError(f"odom_timeout_s must be > 0, got {self.odom_timeout_s}")


def _control(cmd: ControlCommand | None, name: str) -> float | None:
    if cmd is None or name not in cmd.names:
        return None
    return float(cmd.values[cmd.names.index(name)])


class GcsTelemetry:
    """The simulated UAV as a MAVLink fixed-wing vehicle: HEARTBEAT and telemetry producers.

    HEARTBEAT: MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_GENERIC (a real vehicle with no
    firmware-specific mode set: MAV_AUTOPILOT_INVALID would mark a non-flight
    component that ground stations do not show as a vehicle, and the PX4/ArduPilot
    ids would make them decode ``custom_mode`` as those firmwares' flight modes),
    ``base_mode`` = CUSTOM_MODE_ENABLED | GUIDED_ENABLED (| SAFETY_ARMED while
    odometry is fresh), ``custom_mode`` 0, ``system_status`` ACTIVE (STANDBY when stale).
    Telemetry: ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, SYS_STATUS.
    Thread-safe: the node updates, the link's worker produces.
    """

    def __init__(self, config: TelemetryConfig, uptime_ms: Callable[[], int]):
        self.config = config
        self._uptime_ms = uptime_ms
        self._lock = threading.Lock()
        self._odom: VehicleOdometry | None = None
        self._odom_at = -math.inf
        self._cmd: ControlCommand | None = None
        self.link_drop_rate = 0.0
        self.link_errors = 0

    def update_odometry(self, odom: VehicleOdometry, now_s: float) -> None:
        """Latest simulated odometry and its receive time (monotonic s)."""
        with self._lock:
            self._odom, self._odom_at = odom, now_s

    def update_command(self, cmd: ControlCommand) -> None:
        """Latest ``uav/cmd`` (for the VFR_HUD throttle)."""
        with self._lock:
            self._cmd = cmd

    def _fresh(self, now_s: float) -> VehicleOdometry | None:
        with self._lock:
            return self._odom if now_s - self._odom_at <= self.config.odom_timeout_s else None

    def heartbeat(self, now_s: float) -> list[Any]:
        """One HEARTBEAT (call at 1 Hz)."""
        flying = self._fresh(now_s) is not None
        base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if flying:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if flying else mavlink.MAV_STATE_STANDBY
        return [mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, base_mode, 0, status, 3)]

    def telemetry(self, now_s: float) -> list[Any]:
        """ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, SYS_STATUS; nothing while stale."""
        odom = self._fresh(now_s)
        with self._lock:
            cmd = self._cmd
        sys_status = mavlink.MAVLink_sys_status_message(
            SIM_SENSORS, SIM_SENSORS, SIM_SENSORS if odom is not None else 0, 0, 0xFFFF, -1, -1,
            int(min(10000, max(0, round(self.link_drop_rate * 10000)))), int(min(0xFFFF, self.link_errors)),
            0, 0, 0, 0,
        )
        if odom is None:
            return [sys_status]
        thrust = _control(cmd, "thrust")
        throttle = 0 if thrust is None else int(round(min(100.0, max(0.0, 100.0 * thrust / self.config.max_thrust_n))))
        return [*encode_vehicle(odom, self.config.home, self._uptime_ms(), throttle), sys_status]


def companion_heartbeat(now_s: float = 0.0) -> list[Any]:
    """The offboard bridge's HEARTBEAT: an active onboard controller, not an autopilot (as MAVROS sends)."""
    return [mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                              mavlink.MAV_STATE_ACTIVE, 3)]


def gcs_replies(msg: Any, own: tuple[int, int]) -> list[Any]:
    """Answers of the simulated vehicle to a ground station: COMMAND_LONG/INT addressed to us -> UNSUPPORTED.

    The bridge has no commands, parameters or missions; acknowledging stops a ground
    station from retrying (e.g. QGroundControl's MAV_CMD_REQUEST_MESSAGE).
    """
    if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and msg.target_system in (0, own[0]) and \
            msg.target_component in (0, own[1]):
        return [mavlink.MAVLink_command_ack_message(msg.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0,
                                                    msg.get_srcSystem(), msg.get_srcComponent())]
    return []


def encode_vehicle(odom: VehicleOdometry, home: frames.LocalTangentPlane, time_boot_ms: int,
                   throttle_percent: int) -> list[Any]:
    """ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT and VFR_HUD of a vehicle state (ENU/FLU -> NED/FRD).

    VFR_HUD ``airspeed`` is ``odom.airspeed_mps`` or, when unknown, the ground speed;
    ``heading`` is the NED yaw in whole degrees 0..359; ``alt`` is AMSL.
    """
    q_ned = frames.orientation_enu_flu_to_ned_frd(odom.orientation_xyzw)
    roll, pitch, yaw = (float(a) for a in frames.euler_from_quaternion(q_ned))
    rates = frames.flu_to_frd(odom.angular_velocity)
    pos = frames.enu_to_ned(odom.position)
    vel = frames.enu_to_ned(odom.velocity)
    lat, lon, alt = (float(a) for a in home.enu_to_geodetic(odom.position))
    heading_deg = math.degrees(yaw) % 360.0
    ground = float(math.hypot(vel[0], vel[1]))
    airspeed = odom.airspeed_mps if odom.airspeed_mps is not None else float(np.linalg.norm(vel))
    return [
        mavlink.MAVLink_attitude_message(time_boot_ms, roll, pitch, yaw, *(float(r) for r in rates)),
        mavlink.MAVLink_local_position_ned_message(time_boot_ms, *(float(v) for v in pos), *(float(v) for v in vel)),
        mavlink.MAVLink_global_position_int_message(
            time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round(float(odom.position[2]) * 1000.0)),
            *(int(max(-32768, min(32767, round(v * 100.0)))) for v in vel),
            int(round(heading_deg * 100.0)) % 36000,
        ),
        mavlink.MAVLink_vfr_hud_message(float(airspeed), ground, int(heading_deg) % 360, int(throttle_percent),
                                        alt, float(odom.velocity[2])),
    ]


# ----------------------------------------------------------------------------- offboard mode


def attitude_target_from_command(
    cmd: ControlCommand, odom: VehicleOdometry, *, max_thrust_n: float
) -> tuple[np.ndarray, float]:
    """The NED/FRD attitude quaternion (w, x, y, z) and normalised thrust of a fixed-wing ``uav/cmd``.

    The fixed-wing model (eq. 5 as :class:`~hpf_controller.models.FixedWingModel` writes it
    in ENU, ``psi' = -F_N sin(sigma) / (M v cos(gamma))``) takes the bank sigma as the
    aviation bank, right wing down positive, so that a positive bank turns RIGHT; that is
    exactly the FRD roll. So: ``roll = bank_angle``, ``pitch = gamma + angle_of_attack`` with the flight-path
    angle ``gamma = atan2(v_up, |v_horizontal|)`` of the (ground) velocity, and
    ``yaw = the current NED heading`` of the vehicle (held, not commanded). Thrust is
    ``clip(thrust / max_thrust_n, 0, 1)``.

    Raises
    ------
    ValueError
        If ``cmd`` lacks one of :data:`~hpf_controller.state.FIXED_WING_CONTROLS`.
    """
    missing = [n for n in FIXED_WING_CONTROLS if n not in cmd.names]
    if missing:
        raise ValueError(f"uav/cmd lacks fixed-wing controls {missing}; got names {list(cmd.names)}")
    thrust, alpha, bank = (_control(cmd, n) for n in FIXED_WING_CONTROLS)
    assert thrust is not None and alpha is not None and bank is not None
    v = odom.velocity
    gamma = math.atan2(float(v[2]), math.hypot(float(v[0]), float(v[1]))) if np.linalg.norm(v) > 0.1 else 0.0
    q_ned = frames.orientation_enu_flu_to_ned_frd(odom.orientation_xyzw)
    yaw_ned = float(frames.euler_from_quaternion(q_ned)[2])
    q = frames.quaternion_from_euler(bank, gamma + alpha, yaw_ned)
    return frames.xyzw_to_wxyz(q), float(min(1.0, max(0.0, thrust / max_thrust_n)))


def decode_attitude_target(msg: Any) -> tuple[float, float, float, float]:
    """Roll, pitch, yaw (NED/FRD, rad) and thrust of a SET_ATTITUDE_TARGET (the inverse, for tests and logs)."""
    roll, pitch, yaw = frames.euler_from_quaternion(frames.wxyz_to_xyzw(list(msg.q)))
    return float(roll), float(pitch), float(yaw), float(msg.thrust)


class SetpointStream:
    """SET_ATTITUDE_TARGET producer for mode ``offboard``; stops while ``uav/cmd`` is stale.

    A command is stale ``cmd_timeout_s`` after it was received (monotonic receive
    time, so sim time and clock offsets do not matter). While stale, or before an
    attitude is known (the yaw to hold), nothing is sent; what the vehicle does then is
    :class:`CommandLoss`'s business (a hold at the current position after
    ``cmd_loss_timeout_s``) or the autopilot's own offboard-loss failsafe (PX4 leaves
    OFFBOARD after COM_OF_LOSS_T without setpoints). ``events`` collects one line per
    change of state for the node to log.
    """

    def __init__(self, *, max_thrust_n: float, cmd_timeout_s: float, target: Callable[[], tuple[int, int]],
                 uptime_ms: Callable[[], int]):
        if not (math.isfinite(max_thrust_n) and max_thrust_n > 0.0):
            raise ValueError(f"max_thrust_n must be > 0, got {max_thrust_n}")
        if not (math.isfinite(cmd_timeout_s) and cmd_timeout_s > 0.0):
            raise ValueError(f"cmd_timeout_s must be > 0, got {cmd_timeout_s}")
        self.max_thrust_n = max_thrust_n
        self.cmd_timeout_s = cmd_timeout_s
        self._target = target
        self._uptime_ms = uptime_ms
        self._lock = threading.Lock()
        self._cmd: ControlCommand | None = None
        self._cmd_at = -math.inf
        self._odom: VehicleOdometry | None = None
        self._state = "waiting for uav/cmd"
        self.events: list[str] = []
        self.sent = 0

    def update_command(self, cmd: ControlCommand, now_s: float) -> None:
        """Latest ``uav/cmd`` (validated here: raises ValueError if not fixed-wing) and its receive time."""
        missing = [n for n in FIXED_WING_CONTROLS if n not in cmd.names]
        if missing:
            raise ValueError(f"uav/cmd lacks fixed-wing controls {missing}; got names {list(cmd.names)}")
        with self._lock:
            self._cmd, self._cmd_at = cmd, now_s

    def update_odometry(self, odom: VehicleOdometry) -> None:
        """Latest vehicle state from the autopilot (heading to hold, flight-path angle)."""
        with self._lock:
            self._odom = odom

    @property
    def state(self) -> str:
        """``sending``, ``stale``, ``waiting for uav/cmd`` or ``waiting for the autopilot's attitude``."""
        with self._lock:
            return self._state

    def _set_state(self, state: str, line: str) -> None:
        if state != self._state:
            self._state = state
            self.events.append(line)

    def __call__(self, now_s: float) -> list[Any]:
        """The setpoint due now, or nothing."""
        with self._lock:
            cmd, odom, age = self._cmd, self._odom, now_s - self._cmd_at
            if cmd is None:
                return []
            if age > self.cmd_timeout_s:
                self._set_state("stale", f"uav/cmd stale ({age:.2f} s > {self.cmd_timeout_s:.2f} s): "
                                "stopped sending SET_ATTITUDE_TARGET")
                return []
            if odom is None:
                self._set_state("waiting for the autopilot's attitude",
                                "no attitude from the autopilot yet: holding SET_ATTITUDE_TARGET back")
                return []
            self._set_state("sending", "sending SET_ATTITUDE_TARGET from uav/cmd")
        q, thrust = attitude_target_from_command(cmd, odom, max_thrust_n=self.max_thrust_n)
        ts, tc = self._target()
        self.sent += 1
        return [mavlink.MAVLink_set_attitude_target_message(
            self._uptime_ms(), ts, tc, ATTITUDE_ONLY_TYPE_MASK, [float(c) for c in q], 0.0, 0.0, 0.0, thrust)]


@dataclass(frozen=True)
class GeodeticFix:
    """A position on WGS-84: latitude and longitude in degrees, altitude in m AMSL, where it came from, its age in s."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    source: str
    age_s: float


class AutopilotOdometry:
    """Assembles ``uav/odom`` from an autopilot's LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT (and VFR_HUD).

    NED/FRD -> ENU/FLU as MAVROS does. A state is produced on every LOCAL_POSITION_NED
    once an ATTITUDE is known. GLOBAL_POSITION_INT is the fallback position (through
    the home tangent plane) while no LOCAL_POSITION_NED came for ``local_timeout_s``,
    e.g. an autopilot without a local origin. VFR_HUD gives the airspeed.
    :meth:`position` is the vehicle's latest position on WGS-84 (the hold point of a
    command loss). Fed and read by the link's worker thread.
    """

    def __init__(self, home: frames.LocalTangentPlane, local_timeout_s: float = 1.0):
        self.home = home
        self.local_timeout_s = local_timeout_s
        self._attitude: tuple[np.ndarray, np.ndarray] | None = None
        self._airspeed: float | None = None
        self._local_at = -math.inf
        self._local_enu: np.ndarray | None = None
        self._global: tuple[float, float, float] | None = None
        self._global_at = -math.inf

    def update(self, msg: Any, stamp_s: float, now_s: float) -> VehicleOdometry | None:
        """Feed one message; returns a new state when this message completes one."""
        mtype = msg.get_type()
        if mtype == "ATTITUDE":
            q_ned = frames.quaternion_from_euler(msg.roll, msg.pitch, msg.yaw)
            q_enu = frames.orientation_ned_frd_to_enu_flu(q_ned)
            w_flu = frames.frd_to_flu([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
            self._attitude = (q_enu, w_flu)
            return None
        if mtype == "VFR_HUD":
            self._airspeed = float(msg.airspeed) if math.isfinite(msg.airspeed) and msg.airspeed >= 0 else None
            return None
        if mtype == "LOCAL_POSITION_NED":
            self._local_at, self._local_enu = now_s, frames.ned_to_enu([msg.x, msg.y, msg.z])
            if self._attitude is None:
                return None
            pos, vel = self._local_enu, frames.ned_to_enu([msg.vx, msg.vy, msg.vz])
        elif mtype == "GLOBAL_POSITION_INT":
            self._global, self._global_at = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3), now_s
            if self._attitude is None or now_s - self._local_at <= self.local_timeout_s:
                return None
            pos = self.home.geodetic_to_enu(list(self._global))
            vel = frames.ned_to_enu([msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01])
        else:
            return None
        q, w = self._attitude
        return VehicleOdometry(stamp_s, pos, vel, q, w, self._airspeed)

    def position(self, now_s: float) -> GeodeticFix | None:
        """The latest position: GLOBAL_POSITION_INT while it is fresh, else the newer of it and the local one.

        GLOBAL_POSITION_INT is the autopilot's own fix (no assumption about its local origin);
        it counts as fresh for ``local_timeout_s``. After that the newer of the two wins, a
        LOCAL_POSITION_NED through the home tangent plane. None before either came.
        """
        global_age, local_age = now_s - self._global_at, now_s - self._local_at
        if self._global is not None and (global_age <= self.local_timeout_s or global_age <= local_age):
            return GeodeticFix(*self._global, "GLOBAL_POSITION_INT", global_age)
        if self._local_enu is None:
            return None
        lat, lon, alt = (float(v) for v in self.home.enu_to_geodetic(self._local_enu))
        return GeodeticFix(lat, lon, alt, "LOCAL_POSITION_NED via the home point", local_age)


# ----------------------------------------------------------------------------- offboard mode: command loss

#: What the bridge does when ``uav/cmd`` is lost: hold at the current position, or leave it to the autopilot.
LOSS_ACTIONS = ("hold", "none")
#: After a loss, setpoints flow this long again before OFFBOARD is re-requested (PX4 refuses OFFBOARD until its
#: setpoint stream is present), s.
RESUME_AFTER_S = 0.5
#: MAV_CMD_DO_SET_MODE params 1-2 that select PX4's OFFBOARD (the set_offboard service and the resume alike).
PX4_OFFBOARD_MODE_PARAMS = (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_CUSTOM_MAIN_MODE_OFFBOARD))
#: PX4 custom mode of Hold (px4_custom_mode.h: main mode AUTO 4, sub-mode LOITER 3).
PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LOITER = 4, 3
#: ArduPilot's GUIDED mode number is 15 for these MAV_TYPEs (FIXED_WING 1, GROUND_ROVER 10, SURFACE_BOAT 11, the
#: VTOL types 19-25: ArduPlane, QuadPlane, Rover) and 4 for the others (ArduCopter).
_ARDUPILOT_GUIDED_15_TYPES = frozenset({1, 10, 11, *range(19, 26)})
#: Modes in which the autopilot flies our setpoints (``unknown``: an autopilot whose modes we cannot read).
_FOLLOWING = ("offboard", "guided", "unknown")


def autopilot_mode(heartbeat: Any) -> str:
    """Who flies, by an autopilot's HEARTBEAT: ``offboard``, ``guided``, ``hold``, ``other`` or ``unknown``.

    PX4 (``custom_mode`` = main mode << 16 | sub-mode << 24): ``offboard`` in OFFBOARD,
    ``hold`` in AUTO.LOITER (Hold), ``other`` in any other mode. ArduPilot: ``guided`` in
    GUIDED (it flies attitude targets and the DO_REPOSITION hold alike), ``other`` else.
    Any other autopilot: ``unknown``.
    """
    if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_PX4:
        main, sub = (heartbeat.custom_mode >> 16) & 0xFF, (heartbeat.custom_mode >> 24) & 0xFF
        if main == PX4_CUSTOM_MAIN_MODE_OFFBOARD:
            return "offboard"
        return "hold" if (main, sub) == (PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LOITER) else "other"
    if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        guided = 15 if heartbeat.type in _ARDUPILOT_GUIDED_15_TYPES else 4
        return "guided" if heartbeat.custom_mode == guided else "other"
    return "unknown"


@dataclass(frozen=True)
class LossConfig:
    """What the bridge does when ``uav/cmd`` stops (mode ``offboard``).

    Parameters
    ----------
    timeout_s : float
        ``uav/cmd`` older than this (receive time) is a loss, in (0, 60] s (PX4's COM_OF_LOSS_T is 1 s).
    action : str
        ``hold``: command a hold at the vehicle's current position (DO_REPOSITION);
        ``none``: leave it to the autopilot's own offboard-loss failsafe.
    loiter_radius_m : float
        DO_REPOSITION's loiter radius for planes, m (>= 0; 0 = the autopilot's default).
    resume_offboard : bool
        When ``uav/cmd`` is fresh again, re-request OFFBOARD (see :class:`CommandLoss`).
    resume_after_s : float
        How long setpoints flow again before that request, s (>= 0).
    """

    timeout_s: float = 1.0
    action: str = "hold"
    loiter_radius_m: float = 0.0
    resume_offboard: bool = True
    resume_after_s: float = RESUME_AFTER_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout_s) and 0.0 < self.timeout_s <= 60.0):
            raise ValueError(f"cmd_loss_timeout_s must be in (0, 60] s, got {self.timeout_s}")
        if self.action not in LOSS_ACTIONS:
            raise ValueError(f"cmd_loss_action must be one of {LOSS_ACTIONS}, got {self.action!r}")
        if not (math.isfinite(self.loiter_radius_m) and 0.0 <= self.loiter_radius_m <= 1e4):
            raise ValueError(f"cmd_loss_loiter_radius_m must be in [0, 10000] m, got {self.loiter_radius_m}")
        if not isinstance(self.resume_offboard, bool):
            raise ValueError(f"resume_offboard must be a bool, got {self.resume_offboard!r}")
        if not (math.isfinite(self.resume_after_s) and self.resume_after_s >= 0.0):
            raise ValueError(f"resume_after_s must be >= 0, got {self.resume_after_s}")


@dataclass(frozen=True)
class HoldRequest:
    """A hold to command: COMMAND_INT MAV_CMD_DO_REPOSITION at ``fix`` with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE.

    What QGroundControl sends for "Go to location": PX4 switches to Hold (AUTO.LOITER)
    at the point, ArduPilot to GUIDED (a loiter at the point). Frame MAV_FRAME_GLOBAL
    (altitude AMSL), ground speed -1 (the default), yaw NaN (for planes: loiter direction
    unchanged), ``loiter_radius_m`` 0 = the autopilot's default radius.
    """

    loss: int
    fix: GeodeticFix
    loiter_radius_m: float
    detected_after_s: float

    @property
    def params(self) -> tuple[float, float, float, float]:
        """COMMAND_INT params 1-4: ground speed, flags, loiter radius, yaw."""
        return -1.0, float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), self.loiter_radius_m, math.nan

    @property
    def where(self) -> str:
        """The hold point in words."""
        f = self.fix
        return (f"{f.latitude_deg:.7f}, {f.longitude_deg:.7f}, {f.altitude_m:.1f} m AMSL "
                f"({f.source}, {f.age_s:.2f} s old)")


@dataclass(frozen=True)
class ResumeRequest:
    """A re-request of PX4's OFFBOARD (MAV_CMD_DO_SET_MODE, :data:`PX4_OFFBOARD_MODE_PARAMS`) after loss ``loss``."""

    loss: int


def command_hold(link: MavlinkLink, request: HoldRequest, *, timeout_s: float) -> CommandResult:
    """Send ``request`` and wait for its COMMAND_ACK (blocks the caller for at most ``timeout_s``)."""
    f = request.fix
    return link.command_int(mavlink.MAV_CMD_DO_REPOSITION, request.params, x=int(round(f.latitude_deg * 1e7)),
                            y=int(round(f.longitude_deg * 1e7)), z=f.altitude_m, frame=mavlink.MAV_FRAME_GLOBAL,
                            timeout_s=timeout_s)


@dataclass
class _Loss:
    number: int
    cmd_at: float
    was_following: bool
    pending: bool = False
    done: bool = False
    unanswered: int = 0


class CommandLoss:
    """The bridge's own offboard-loss failsafe: ``uav/cmd`` lost -> one hold at the current position.

    A loss is a ``uav/cmd`` older than ``timeout_s`` (its receive time; the setpoints have
    stopped already at ``cmd_timeout_s`` <= ``timeout_s``). Once per loss, and only when the
    autopilot flew our setpoints while the commands were fresh (setpoints streamed and its
    HEARTBEAT said OFFBOARD, GUIDED or an unknown autopilot), :meth:`poll` returns a
    :class:`HoldRequest` at the latest position; the node sends it off the worker thread
    and reports the outcome to :meth:`hold_done`. No COMMAND_ACK within the command
    deadline: the request is made again (with the then current position) while the loss
    lasts; an ACK, whatever its result, ends it. Action ``none`` only counts and reports.

    Commands fresh again: the setpoints resume by themselves (:class:`SetpointStream`);
    once they have flowed ``resume_after_s``, with ``resume_offboard`` and after a loss
    that took our setpoints away, :meth:`poll` returns one :class:`ResumeRequest`, unless
    the autopilot's mode says someone else chose one since (``other``: a pilot, a PX4
    failsafe) or it needs none (ArduPilot GUIDED follows the setpoints again).

    Thread-safe: the node feeds commands and heartbeats, the link's worker polls.
    ``events`` collects (``logging`` level, line) to log for what sends nothing; the
    outcome methods return the same for what did. A loss is a WARNING (an ERROR when the
    hold failed), a return INFO.
    """

    def __init__(self, config: LossConfig, position: Callable[[float], GeodeticFix | None]):
        self.config = config
        self._position = position
        self._lock = threading.Lock()
        self._cmd_at: float | None = None
        self._mode = "unknown"
        self._following = False
        self._stream_since: float | None = None
        self._loss: _Loss | None = None
        self._state = "waiting for uav/cmd"
        self.events: list[tuple[int, str]] = []
        self.loss_events = 0
        self.holds_sent = 0
        self.resumes_sent = 0
        self.detected_after_s = math.nan
        self.last_action = ""
        self.last_result = ""
        self.last_resume = ""

    def update_command(self, now_s: float) -> None:
        """A valid ``uav/cmd`` arrived at ``now_s`` (monotonic s)."""
        with self._lock:
            self._cmd_at = now_s

    def update_heartbeat(self, msg: Any) -> None:
        """The autopilot's HEARTBEAT (its mode); other components' heartbeats (MAV_AUTOPILOT_INVALID) are ignored."""
        if msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            with self._lock:
                self._mode = autopilot_mode(msg)

    @property
    def state(self) -> str:
        """``waiting for uav/cmd``, ``fresh``, ``lost: ...`` or ``resuming: ...``."""
        with self._lock:
            return self._state

    def status(self) -> dict[str, Any]:
        """What ``mavlink/status`` shows."""
        with self._lock:
            return dict(cmd_loss=self._state, autopilot_mode=self._mode, loss_events=self.loss_events,
                        loss_holds_sent=self.holds_sent, loss_detected_after_s=round(self.detected_after_s, 3),
                        loss_action=self.last_action, loss_result=self.last_result,
                        resumes_sent=self.resumes_sent, resume_result=self.last_resume)

    def poll(self, now_s: float, *, streaming: bool) -> list[HoldRequest | ResumeRequest]:
        """Check the command age now; ``streaming``: setpoints are being sent. Returns what to command."""
        with self._lock:
            if self._cmd_at is None:
                return []
            if streaming:
                self._stream_since = now_s if self._stream_since is None else self._stream_since
            else:
                self._stream_since = None
            age = now_s - self._cmd_at
            if age > self.config.timeout_s:
                return self._lost(now_s, age)
            if self._loss is None:
                if streaming:  # latched while fresh: PX4's own failsafe may change the mode before our timeout
                    self._following = self._mode in _FOLLOWING
                self._state = "fresh"
                return []
            return self._back(now_s)

    def _lost(self, now_s: float, age: float) -> list[HoldRequest | ResumeRequest]:
        loss = self._loss
        if loss is None or loss.cmd_at != self._cmd_at:
            self.loss_events += 1
            loss = self._loss = _Loss(self.loss_events, float(self._cmd_at or 0.0), self._following)
            self.detected_after_s = age
            head = f"uav/cmd lost ({age:.2f} s > {self.config.timeout_s:.2f} s, loss {loss.number})"
            if self.config.action == "none" or not loss.was_following:
                loss.done = True
                why = ("left to the autopilot's offboard-loss failsafe (cmd_loss_action none)"
                       if self.config.action == "none" else
                       f"no hold commanded: the autopilot was not flying our setpoints (mode {self._mode})")
                self._state, self.last_action, self.last_result = f"lost: {why}", why, ""
                self.events.append((logging.WARNING, f"{head}: {why}"))
        if loss.done or loss.pending:
            return []
        fix = self._position(now_s)
        if fix is None:
            if self._state != "lost: no position to hold":
                self._state = "lost: no position to hold"
                self.events.append((logging.ERROR, f"uav/cmd lost (loss {loss.number}): no position from the autopilot "
                                                   "to hold at"))
            return []
        loss.pending = True
        self.holds_sent += 1
        request = HoldRequest(loss.number, fix, self.config.loiter_radius_m, age)
        self._state, self.last_action = "lost: commanding hold", f"DO_REPOSITION hold at {request.where}"
        return [request]

    def _back(self, now_s: float) -> list[HoldRequest | ResumeRequest]:
        loss = self._loss
        assert loss is not None
        flowing = 0.0 if self._stream_since is None else now_s - self._stream_since
        if flowing < self.config.resume_after_s:
            self._state = "resuming: waiting for the setpoints to flow"
            return []
        self._loss, self._state = None, "fresh"
        mode = self._mode
        head = f"uav/cmd back (loss {loss.number})"
        if not self.config.resume_offboard:
            self.last_resume = "OFFBOARD not re-requested (resume_offboard false)"
        elif not loss.was_following:
            self.last_resume = "OFFBOARD not re-requested: the autopilot was not flying our setpoints at the loss"
        elif mode == "guided":
            self.last_resume = "no OFFBOARD request needed: ArduPilot GUIDED follows the setpoints again"
        elif mode == "other":
            self.last_resume = "OFFBOARD not re-requested: the autopilot is in a mode someone else chose since"
        else:
            self.resumes_sent += 1
            self.last_resume = "re-requesting OFFBOARD"
            return [ResumeRequest(loss.number)]
        self.events.append((logging.INFO, f"{head}: {self.last_resume}"))
        return []

    def hold_done(self, request: HoldRequest, result: CommandResult) -> tuple[int, str]:
        """Record the outcome of ``request``; returns (level, the line to log; empty for a repeated no-ACK)."""
        outcome = f"{result.message} after {result.attempts} attempt(s), {result.seconds:.2f} s"
        level = logging.WARNING if result.accepted else logging.ERROR
        with self._lock:
            loss = self._loss if self._loss is not None and self._loss.number == request.loss else None
            self.last_result = outcome
            line = (f"uav/cmd lost for {request.detected_after_s:.2f} s (loss {request.loss}): DO_REPOSITION hold at "
                    f"{request.where}: {outcome}")
            if loss is None:  # the commands came back meanwhile
                return level, line
            loss.pending = False
            still_lost = loss.cmd_at == self._cmd_at
            if result.result is None:
                loss.unanswered += 1
                if still_lost:
                    self._state = "lost: no COMMAND_ACK, commanding the hold again"
                return level, (f"{line}; commanding it again while uav/cmd stays lost" if loss.unanswered == 1 else "")
            loss.done = True
            if still_lost:
                self._state = "lost: holding" if result.accepted else f"lost: hold refused ({result.message})"
            return level, line

    def resume_done(self, request: ResumeRequest, result: CommandResult) -> tuple[int, str]:
        """Record the outcome of ``request``; returns (level, the line to log)."""
        outcome = f"{result.message} after {result.attempts} attempt(s), {result.seconds:.2f} s"
        with self._lock:
            self.last_resume = f"OFFBOARD re-requested: {outcome}"
        level = logging.INFO if result.accepted else logging.WARNING
        return level, f"uav/cmd back (loss {request.loss}): set OFFBOARD: {outcome}"
