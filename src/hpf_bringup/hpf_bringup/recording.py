"""What the mission supervisor records, and how: the topics it reads from the start, the QoS it subscribes with.

The supervisor subscribes to every topic of the graph as discovery finds it, raw (serialized CDR), with the
publishers' reliability and durability, as ``ros2 bag record`` adapts its QoS to the offered one: latched topics
arrive whole, best-effort ones are not asked for reliability they do not offer.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["SKIP_TOPICS", "WATCHED", "RECORD_DEPTH", "message_class", "recorder_qos"]

#: Topics never recorded.
SKIP_TOPICS = frozenset({"/parameter_events"})
#: Topics the supervisor decides on or counts, subscribed before discovery finds them: (type, latched).
WATCHED = {
    "/hpf/status": ("diagnostic_msgs/msg/DiagnosticArray", False),
    "/uav/sim_status": ("diagnostic_msgs/msg/DiagnosticArray", False),
    "/hpf/guidance": ("sensor_msgs/msg/PointCloud2", True),
    "/hpf/path": ("nav_msgs/msg/Path", True),
}
#: The recorder's history depth: a lockstep run outpaces the recorder now and then.
RECORD_DEPTH = 2000


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Name``."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def recorder_qos(publishers: Iterable[Any] = (), *, latched: bool | None = None) -> QoSProfile:
    """The QoS to record a topic with: reliable if every publisher offers it, latched if any publisher is.

    ``publishers`` are ``rclpy`` ``TopicEndpointInfo`` (``Node.get_publishers_info_by_topic``); ``latched`` given
    (a watched topic, subscribed before its publishers are known) records reliably with that durability.
    """
    infos = list(publishers)
    if latched is None:
        latched = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    else:
        reliable = True
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
