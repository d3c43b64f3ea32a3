"""The planner as the controller sees it, ROS-free: its heartbeat, the guidance it vouches for, its lockstep acks.

The rule of docs/reliability.md: guidance is followed only while the planner's heartbeat is fresh (the timeout,
on the controller's steady clock) AND the guidance held is the live instance's: one its beat vouches for (the
digest) or one received since that instance was first heard. A check that itself ran late (an executor that
stalled) keeps the last verdict: a silence nobody listened to is no evidence. In the deterministic lockstep the
planner also acknowledges each odometry (``hpf/status``); the latest acknowledgement is kept here.
"""

from __future__ import annotations

from hpf_common.liveness import Beat, Liveness

__all__ = ["LockstepAck", "PlannerLink"]

#: The planner's lockstep acknowledgement: (acked stamp, next tick, guidance digest, templates its plan used).
LockstepAck = tuple[float, float, str, int]


class PlannerLink:
    """The planner's liveness verdict and its latest lockstep acknowledgement.

    Parameters
    ----------
    timeout_s : float
        The planner counts as lost when its last beat is older, s of steady time (0: no heartbeat check, the
        planner is never lost here).
    wall_s : float
        Steady time now, s.
    """

    def __init__(self, timeout_s: float, wall_s: float) -> None:
        self.liveness = Liveness(timeout_s) if timeout_s > 0 else None
        self.ack: LockstepAck | None = None
        self._last_check = wall_s
        self._verdict = "no planner heartbeat"

    def beat(self, beat: Beat, wall_s: float) -> str | None:
        """A heartbeat received at steady ``wall_s``: None unless it is the planner's and counted, else its event.

        The event is :meth:`Liveness.beat`'s: ``"restarted"`` means whatever the lost instance published is not
        the live one's.
        """
        if beat.node != "planner_node" or self.liveness is None:
            return None
        return self.liveness.beat(beat, wall_s)

    def acknowledge(self, ack: LockstepAck | None) -> bool:
        """The planner's lockstep acknowledgement; True when it is the latest one."""
        if ack is not None and (self.ack is None or ack[0] >= self.ack[0]):
            self.ack = ack
            return True
        return False

    def lost(self, wall_s: float, guidance_id: str | None, guidance_wall_s: float) -> str:
        """Why the planner or its guidance cannot be followed at steady ``wall_s`` ('' when they can).

        ``guidance_id``: the digest of the guidance held (None: none held); ``guidance_wall_s``: when it came.
        """
        live = self.liveness
        if live is None:
            return ""
        stalled = wall_s - self._last_check > 0.5 * live.timeout_s
        self._last_check = wall_s
        verdict = ""
        if not live.check(wall_s):
            if stalled and live.last is not None:
                return self._verdict  # the beats that came meanwhile are still queued behind this check
            verdict = ("no planner heartbeat" if live.last is None
                       else f"planner lost (no heartbeat for {live.timeout_s:g} s)")
        elif guidance_id is not None and guidance_id != live.output and guidance_wall_s < live.since:
            verdict = f"guidance not vouched for by the live planner (instance {live.instance})"
        self._verdict = verdict
        return verdict
