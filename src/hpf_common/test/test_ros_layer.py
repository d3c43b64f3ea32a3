"""hpf_common.ros: one QoS per topic (the contract's table), one status builder, one parameter declaration."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DESIGN = Path(__file__).resolve().parents[3].parent / "shared" / "DESIGN.md"


#: The contract's topic table (DESIGN.md section 5): topic -> QoS text, as written there.
CONTRACT = {
    "map": "reliable, transient local, depth 1",
    "drift/templates": "reliable, transient local, depth 32",
    "goal_pose": "reliable, depth 10",
    "uav/odom": "reliable, depth 10",
    "hpf/guidance": "reliable, transient local, depth 1",
    "hpf/path": "reliable, transient local, depth 1",
    "hpf/breakaway_points": "reliable, transient local, depth 1",
    "hpf/status": "reliable, depth 10",
    "hpf/markers": "reliable, depth 1",
    "uav/cmd": "reliable, depth 10",
    "uav/trajectory": "reliable, depth 1",
}


def _design_rows() -> dict[str, str]:
    rows = {}
    for line in DESIGN.read_text().splitlines():
        m = re.match(r"\| `([a-z_/]+)` \| [a-z_]+/[A-Za-z0-9]+ \| ([^|]*) \|", line)
        if m and m.group(2).strip():
            rows[m.group(1)] = m.group(2).strip()
    return rows


def test_every_topic_of_the_contract_has_its_profile() -> None:
    from hpf_common.ros.qos import qos
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    if DESIGN.exists():  # the copy above is the contract's table (when the contract is beside this checkout)
        assert _design_rows() == CONTRACT
    for topic, text in CONTRACT.items():
        profile = qos(topic)
        assert (profile.reliability == ReliabilityPolicy.RELIABLE) == ("reliable" in text), topic
        assert (profile.durability == DurabilityPolicy.TRANSIENT_LOCAL) == ("transient local" in text), topic
        depth = int(re.search(r"depth (\d+)", text).group(1))
        assert profile.depth == depth, (topic, profile.depth, depth)


def test_lockstep_profile_keeps_the_topics_policies_with_a_deep_history() -> None:
    from hpf_common.ros.qos import LOCKSTEP_DEPTH, lockstep_qos, qos

    deep, base = lockstep_qos("uav/odom"), qos("uav/odom")
    assert deep.depth == LOCKSTEP_DEPTH > base.depth
    assert (deep.reliability, deep.durability) == (base.reliability, base.durability)
    with pytest.raises(KeyError, match="no QoS profile for topic 'nope'"):
        qos("nope")


def test_status_round_trip_and_levels() -> None:
    from hpf_common.ros.status import status_from_msg, status_to_msg

    msg = status_to_msg("WARN", "waiting", {"a": 1.23456789, "ok": True, "n": 3}, stamp_s=12.5, name="planner")
    assert status_from_msg(msg) == ("WARN", "waiting", {"a": "1.23457", "ok": "True", "n": "3"})
    assert msg.header.stamp.sec == 12 and msg.header.stamp.nanosec == 500_000_000
    assert msg.status[0].hardware_id == "planner"
    full = status_to_msg(2, "bad", {"x": 0.1 + 0.2}, name="c", hardware_id="hw", float_digits=None)
    assert status_from_msg(full) == ("ERROR", "bad", {"x": "0.30000000000000004"})
    with pytest.raises(ValueError, match="level"):
        status_to_msg("LOUD", "x", name="n")
    with pytest.raises(ValueError, match="without a status"):
        from diagnostic_msgs.msg import DiagnosticArray

        status_from_msg(DiagnosticArray())


def test_declare_parameters_makes_descriptors_that_rclpy_enforces() -> None:
    import rclpy
    from hpf_common.ros.params import Param, declare_parameters, parameter_values
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = Node("params_probe", context=ctx, parameter_overrides=[Parameter("speed_mps", value=12.0)])
        values = declare_parameters(node, {
            "speed_mps": Param(15.0, "airspeed, m/s", (0.1, 50.0)),
            "count": (3, "how many", (1, 10)),
            "mode": Param("a", "a | b", choices=("a", "b"), read_only=True),
            "sources": Param((), "specs", array_type="string"),
        })
        assert values == {"speed_mps": 12.0, "count": 3, "mode": "a", "sources": None}
        desc = node.describe_parameter("speed_mps")
        assert desc.floating_point_range[0].to_value == 50.0 and desc.description == "airspeed, m/s"
        assert node.describe_parameter("count").integer_range[0].from_value == 1
        assert node.describe_parameter("mode").read_only and "one of: a, b" in \
            node.describe_parameter("mode").additional_constraints
        assert not node.set_parameters([Parameter("speed_mps", value=99.0)])[0].successful  # out of range
        assert not node.set_parameters([Parameter("mode", value="b")])[0].successful  # read-only
        assert parameter_values(node, ["speed_mps", "sources"]) == {"speed_mps": 12.0, "sources": None}
        with pytest.raises(ValueError, match="array_type"):
            declare_parameters(node, {"empty": Param([], "no type")})
        node.destroy_node()
    finally:
        ctx.try_shutdown()


def test_spin_once_lets_only_a_cancelled_timer_race_through() -> None:
    """rclpy raises "timer is canceled" when a deactivation cancels a timer its wait set found ready: not an error."""
    from hpf_common.ros.node import spin_once
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    class Executor:
        def __init__(self, exc: Exception | None) -> None:
            self.exc, self.calls = exc, []

        def spin_once(self, timeout_sec: float) -> None:
            self.calls.append(timeout_sec)
            if self.exc is not None:
                raise self.exc

    race = Executor(_rclpy.RCLError("failed to call timer: timer is canceled, at /project/src/rcl/timer.c:281"))
    spin_once(race, 0.02)
    assert race.calls == [0.02]
    spin_once(Executor(None), 0.1)
    for other in (_rclpy.RCLError("failed to take message"), ValueError("timer is canceled")):
        with pytest.raises(type(other)):
            spin_once(Executor(other), 0.1)
