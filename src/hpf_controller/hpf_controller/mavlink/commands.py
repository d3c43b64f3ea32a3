"""The MAVLink command protocol on the link: a command sent, re-sent, and answered by its COMMAND_ACK in time.

ROS-free (pymavlink, stdlib). :class:`CommandWaiter` runs one command at a time per
command id from any thread while the link's worker hands it every COMMAND_ACK it
receives (:meth:`CommandWaiter.deliver`); the outcome is a :class:`CommandResult`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .messages import mavlink, result_name

__all__ = ["CommandResult", "CommandWaiter"]


@dataclass(frozen=True)
class CommandResult:
    """The outcome of a COMMAND_LONG: ``accepted`` only on MAV_RESULT_ACCEPTED."""

    command: int
    accepted: bool
    result: int | None
    attempts: int
    seconds: float
    message: str


class CommandWaiter:
    """Commands waiting for their COMMAND_ACK; ``send(msg) -> bool`` puts a transmission on the link."""

    def __init__(self, send: Callable[[Any], bool]):
        self._send = send
        self._lock = threading.Lock()
        self._waiters: dict[int, tuple[threading.Event, list[Any]]] = {}

    def deliver(self, ack: Any) -> None:
        """A COMMAND_ACK from the peer (the link's worker): wakes the command it answers, if one waits."""
        with self._lock:
            waiter = self._waiters.get(int(ack.command))
        if waiter is not None:
            waiter[1].append(ack)
            waiter[0].set()

    def run(self, command: int, make: Callable[[int], Any], timeout_s: float, attempts: int) -> CommandResult:
        """Send ``make(transmission_index)`` until its COMMAND_ACK, at most ``attempts`` times within ``timeout_s``.

        A transmission goes out when none is pending an answer, then every ``timeout_s /
        attempts`` without one; MAV_RESULT_IN_PROGRESS keeps waiting until the deadline.
        Blocks the calling thread for at most ``timeout_s``.
        """
        if not (math.isfinite(timeout_s) and timeout_s > 0.0) or attempts < 1:
            raise ValueError(f"timeout_s must be > 0 and attempts >= 1, got {timeout_s}, {attempts}")
        event, box = threading.Event(), list[Any]()
        with self._lock:
            self._waiters[command] = (event, box)
        start = time.monotonic()
        deadline = start + timeout_s
        tries = 0
        try:
            while time.monotonic() < deadline:
                if tries < attempts and not box:
                    self._send(make(tries))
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
            with self._lock:
                self._waiters.pop(command, None)
        return CommandResult(command, False, None, tries, time.monotonic() - start,
                             f"no COMMAND_ACK within {timeout_s:.1f} s ({tries} attempts)")
