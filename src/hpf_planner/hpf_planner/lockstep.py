"""The planner's side of the deterministic lockstep, ROS-free: which odometry stamp is a tick, when it is acknowledged.

The protocol (docs/runtime.md): the planner ticks on the odometry stamps, one tick every
:data:`TICK_PERIOD_S` of them; after a tick's decisions (a breakaway switch, a window or timing re-plan)
it acknowledges the tick in ``hpf/status`` (``lockstep_acked_s``, ``lockstep_next_tick_s``). A tick that
owes a plan is acknowledged only once the plan is out, so the simulator's clock, which moves only on the
controller's commands, stays frozen while it is computed. An odometry re-sent with the last tick's stamp
(a controller that started after the acknowledgement went out waits for it) gets the same
acknowledgement again.
"""

from __future__ import annotations

import math
from enum import Enum

__all__ = ["TICK_PERIOD_S", "Arrival", "LockstepTicks", "lockstep_from_values", "lockstep_values"]

#: The node's tick (breakaway switches, window and timing re-plans), s of node time (lockstep: of odometry stamps).
TICK_PERIOD_S = 0.1
#: Stamps closer than this are the same stamp, s.
_SAME_S = 1e-9


class Arrival(Enum):
    """What an odometry stamp is to the lockstep (:meth:`LockstepTicks.arrive`)."""

    TICK = "tick"  # a new tick: make its decisions, then acknowledge it (or owe the acknowledgement)
    RESENT = "resent"  # the acknowledged tick's stamp again: acknowledge it again
    SKIP = "skip"  # between ticks, or a tick owed is still being computed: nothing to do


class LockstepTicks:
    """Tick and acknowledgement bookkeeping: the last acknowledged tick, the next one and a tick owed.

    Parameters
    ----------
    period_s : float
        Odometry-stamp time between ticks, s.
    """

    def __init__(self, period_s: float = TICK_PERIOD_S) -> None:
        self.period_s = float(period_s)
        self.acked_s = -math.inf  # the last acknowledged tick
        self.next_tick_s = -math.inf  # the first stamp that is a tick again
        self.owed_s: float | None = None  # a tick whose acknowledgement waits for a plan
        self._last_stamp_s = -math.inf

    def arrive(self, t: float) -> Arrival:
        """Classify the odometry stamped ``t`` (s)."""
        resent, self._last_stamp_s = abs(t - self._last_stamp_s) <= _SAME_S, t
        if t < self.next_tick_s - _SAME_S:
            if resent and t >= self.acked_s - _SAME_S and self.owed_s is None:
                return Arrival.RESENT
            return Arrival.SKIP
        if self.owed_s is not None:
            return Arrival.SKIP  # still computing the plan an earlier tick owes
        return Arrival.TICK

    def decided(self, t: float, *, planning: bool) -> bool:
        """The tick ``t`` made its decisions; True: acknowledge it now, False: it owes the plan being computed."""
        if planning:
            self.owed_s = t
            return False
        self.acknowledge(t)
        return True

    def acknowledge(self, t: float) -> None:
        """Tick ``t`` is acknowledged: the next tick is one period later."""
        self.acked_s, self.next_tick_s = t, t + self.period_s

    def plan_out(self, *, pending: bool) -> float | None:
        """A plan request finished; the owed tick, now acknowledged, once nothing else is pending (else None)."""
        if self.owed_s is None or pending:
            return None
        t, self.owed_s = self.owed_s, None
        self.acknowledge(t)
        return t


def lockstep_values(acked_s: float, next_tick_s: float, digest: str, templates: int) -> dict[str, str]:
    """``hpf/status`` values of the deterministic lockstep's acknowledgement (exact floats, ``repr``).

    ``lockstep_acked_s``: the planner has processed the odometry up to this stamp and published the guidance
    with ``guidance_digest`` for it; ``lockstep_next_tick_s``: the next stamp it must see before a consumer
    goes on (a consumer may act on odometry stamped before it); ``lockstep_templates``: the drift templates
    its plan was made with (a consumer that compensates the wind waits until it has as many).
    """
    return {"lockstep_acked_s": repr(float(acked_s)), "lockstep_next_tick_s": repr(float(next_tick_s)),
            "guidance_digest": str(digest), "lockstep_templates": str(int(templates))}


def lockstep_from_values(values: dict[str, str]) -> tuple[float, float, str, int] | None:
    """(acked_s, next_tick_s, digest, templates) from status values, None without an acknowledgement."""
    try:
        return (float(values["lockstep_acked_s"]), float(values["lockstep_next_tick_s"]), values["guidance_digest"],
                int(values["lockstep_templates"]))
    except (KeyError, ValueError):
        return None
