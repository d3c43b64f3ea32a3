"""Mode ``offboard``, when ``uav/cmd`` stops: the bridge's own command-loss failsafe (one hold, then a resume).

ROS-free. :class:`CommandLoss` decides, on the link worker's clock, when a loss has
happened and what to command: a :class:`HoldRequest` (MAV_CMD_DO_REPOSITION at the
current position, sent by :func:`command_hold`) and, once the commands are back, a
:class:`ResumeRequest` (PX4's OFFBOARD again). See ``docs/mavlink.md``.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

from .commands import CommandResult
from .messages import autopilot_mode, mavlink
from .offboard import GeodeticFix

__all__ = [
    "LOSS_ACTIONS",
    "RESUME_AFTER_S",
    "CommandLoss",
    "HoldRequest",
    "LossConfig",
    "ResumeRequest",
    "command_hold",
]

#: What the bridge does when ``uav/cmd`` is lost: hold at the current position, or leave it to the autopilot.
LOSS_ACTIONS = ("hold", "none")
#: After a loss, setpoints flow this long again before OFFBOARD is re-requested (PX4 refuses OFFBOARD until its
#: setpoint stream is present), s.
RESUME_AFTER_S = 0.5
#: Modes in which the autopilot flies our setpoints (``unknown``: an autopilot whose modes we cannot read).
_FOLLOWING = ("offboard", "guided", "unknown")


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
    """A re-request of PX4's OFFBOARD after loss ``loss`` (MAV_CMD_DO_SET_MODE, ``PX4_OFFBOARD_MODE_PARAMS``)."""

    loss: int


class CommandIntLink(Protocol):
    """What :func:`command_hold` needs of a link: :meth:`~hpf_controller.mavlink.MavlinkLink.command_int`."""

    def command_int(self, command: int, params: Iterable[float] = (), *, x: int = 0, y: int = 0, z: float = 0.0,
                    frame: int = ..., timeout_s: float = 3.0, attempts: int = 3) -> CommandResult: ...


def command_hold(link: CommandIntLink, request: HoldRequest, *, timeout_s: float) -> CommandResult:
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
