"""Heartbeats, ROS-free: whether a peer node is alive, and whether it is the same one as before.

DDS notices a participant that died without saying goodbye (SIGKILL, a cut link) only when its
lease runs out: about 20 s with the wheels' Fast DDS defaults. A node that must react within a
second (an autopilot's offboard loss, PX4's ``COM_OF_LOSS_T`` = 1 s) watches a heartbeat instead:
the peer publishes a small message every ``period_s`` of steady wall time (``hpf/heartbeat`` from
the planner, ``uav/controller_heartbeat`` from the controller; DESIGN.md section 5), and the
consumer checks its age on its own steady clock. Each beat names the peer's INSTANCE (a random id
drawn once per process start) and the identity of the output it has on the wire (the planner: the
digest of its guidance), so a consumer also tells a restarted peer from the one it lost, and can
refuse an output the live peer does not vouch for.

:class:`Liveness` is the consumer's side; the clock is passed in (steady seconds), so it is tested
without ROS and without waiting.
"""

from __future__ import annotations

import math
import os
import uuid
from dataclasses import dataclass

__all__ = ["HEARTBEAT_PERIOD_S", "Beat", "Liveness", "new_instance_id"]

#: Default heartbeat period, s of steady wall time.
HEARTBEAT_PERIOD_S = 0.1


def new_instance_id() -> str:
    """A fresh id for this process's node: random (a restart never repeats it), with the pid for people."""
    return f"{uuid.uuid4().hex[:12]}-{os.getpid()}"


@dataclass(frozen=True)
class Beat:
    """One heartbeat as received: who, which instance, which output, the sender's sequence number."""

    node: str
    instance: str
    output: str = ""
    seq: int = 0


class Liveness:
    """Tracks one peer's heartbeats on the consumer's steady clock.

    Parameters
    ----------
    timeout_s : float
        The peer counts as lost once its last beat is older than this (> 0), s.

    Notes
    -----
    ``alive(now)`` is the freshness test. :meth:`beat` returns what a consumer must react to:
    ``"appeared"`` (the first beat ever), ``"restarted"`` (a beat from a new instance: whatever the
    old one published is not this one's), ``"back"`` (the same instance after a loss, e.g. a link that
    came back) or ``""``. ``since`` is when the current instance was first heard.
    """

    def __init__(self, timeout_s: float) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be finite and > 0, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self.last: Beat | None = None
        self.last_s = -math.inf
        self.since = math.inf
        self.restarts = 0
        self._was_lost = False

    def beat(self, beat: Beat, now_s: float) -> str:
        """Record a beat received at ``now_s`` (steady s); returns the event it makes (see the class notes)."""
        lost = not self.alive(now_s) or self._was_lost
        old, self.last, self.last_s = self.last, beat, float(now_s)
        self._was_lost = False
        if old is None:
            self.since = float(now_s)
            return "appeared"
        if old.instance != beat.instance:
            self.since = float(now_s)
            self.restarts += 1
            return "restarted"
        return "back" if lost else ""

    def alive(self, now_s: float) -> bool:
        """Whether the last beat is at most ``timeout_s`` old at ``now_s``."""
        return self.last is not None and now_s - self.last_s <= self.timeout_s

    def check(self, now_s: float) -> bool:
        """``alive`` that also remembers a loss, so the next beat of the same instance says ``"back"``."""
        ok = self.alive(now_s)
        if not ok and self.last is not None:
            self._was_lost = True
        return ok

    def age_s(self, now_s: float) -> float:
        """Seconds since the last beat (inf before the first)."""
        return now_s - self.last_s

    @property
    def instance(self) -> str:
        """The current instance ('' before the first beat)."""
        return self.last.instance if self.last is not None else ""

    @property
    def output(self) -> str:
        """The output the last beat vouched for ('' before the first beat)."""
        return self.last.output if self.last is not None else ""
