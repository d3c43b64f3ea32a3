"""One QoS profile per topic: the contract's table (DESIGN.md section 5) and hpf-nav's additions, in one place.

Every publisher and subscriber of a topic uses :func:`qos` with the topic's name, so two ends never
disagree (a transient-local reader of a volatile writer, for instance, would never match).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["GUIDANCE_LOCKSTEP_DEPTH", "LOCKSTEP_DEPTH", "TOPIC_QOS", "lockstep_qos", "qos"]


def _reliable(depth: int) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def _latched(depth: int) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _best_effort(depth: int) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)


#: topic (relative name, as the nodes use it) -> its profile
TOPIC_QOS: dict[str, QoSProfile] = {
    # the contract's table
    "map": _latched(1),
    "drift/templates": _latched(32),
    "goal_pose": _reliable(10),
    "uav/odom": _reliable(10),
    "hpf/guidance": _latched(1),
    "hpf/path": _latched(1),
    "hpf/breakaway_points": _latched(1),
    "hpf/status": _reliable(10),
    "hpf/markers": _reliable(1),
    "uav/cmd": _reliable(10),
    "uav/trajectory": _reliable(1),
    "/clock": _reliable(10),
    # additions (docs/contract_changes.md)
    "map_3d": _latched(1),
    "drift/status": _latched(10),
    "uav/controller_status": _reliable(10),
    "uav/sim_status": _reliable(10),
    "mavlink/status": _reliable(10),
    "hpf/heartbeat": _best_effort(1),
    "uav/controller_heartbeat": _best_effort(1),
}

#: History of the deterministic lockstep's writers (uav/odom, uav/cmd, /clock): a reader outside the barrier
#: (a recorder) falls behind when the lockstep outpaces it, and a reliable writer that keeps 10 samples drops
#: the ones it has not had acknowledged.
LOCKSTEP_DEPTH = 2000


def qos(topic: str) -> QoSProfile:
    """The profile of ``topic`` (KeyError names the topics there are)."""
    try:
        return TOPIC_QOS[topic]
    except KeyError:
        raise KeyError(f"no QoS profile for topic {topic!r}; known: {sorted(TOPIC_QOS)}") from None


#: History of the planner's guidance writer in the lockstep: a plan's early raw field and its stitched guidance.
#: A reliable writer that keeps one drops the early one when the stitched one follows before a reader outside
#: the barrier (a recorder) has acknowledged it, and how many guidance messages a flight recorded would then
#: depend on timing. (A late reader gets both: the stitched one last.)
GUIDANCE_LOCKSTEP_DEPTH = 2


def lockstep_qos(topic: str, depth: int = LOCKSTEP_DEPTH) -> QoSProfile:
    """``topic``'s profile with the lockstep's deep history (``depth`` samples)."""
    base = qos(topic)
    return QoSProfile(depth=depth, reliability=base.reliability, durability=base.durability)
