"""Two processes exchange a message over real DDS (Fast DDS via rclpy)."""

from __future__ import annotations

import sys

import pytest
from ros_harness import wait_for

ECHO = r"""
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = Node("echo")
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
pub = node.create_publisher(String, "smoke/pong", qos)
node.create_subscription(String, "smoke/ping", lambda m: pub.publish(String(data="pong:" + m.data)), 10)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


@pytest.mark.dds
def test_round_trip_between_processes(launch, rclpy_context) -> None:
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    echo = launch([sys.executable, "-c", ECHO], name="echo")
    node = Node("smoke_test", context=rclpy_context)
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    got: list[str] = []
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(String, "smoke/pong", lambda m: got.append(m.data), qos)
    pub = node.create_publisher(String, "smoke/ping", 10)
    wait_for(lambda: pub.get_subscription_count() > 0, 20, "the echo process to subscribe",
             poll=lambda: ex.spin_once(timeout_sec=0.05))
    pub.publish(String(data="hello"))
    wait_for(lambda: "pong:hello" in got, 20, f"the echo reply (echo output: {echo.output()})",
             poll=lambda: ex.spin_once(timeout_sec=0.05))
    assert echo.alive()
    node.destroy_node()
