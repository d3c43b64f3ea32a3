"""The shipped Fast DDS profiles load, and a planner-sized message (6 MB) crosses between two processes with each.

A profile that Fast DDS cannot parse is reported on stderr and the participant falls back to the defaults, so a
delivery alone would not show it: the processes' output is checked for the parser's and the transport's errors.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from ros_harness import wait_for

pytestmark = pytest.mark.dds

CONFIG = Path(__file__).resolve().parents[1] / "src" / "hpf_bringup" / "config"
PROFILES = ["fastdds_large_messages.xml", "fastdds_local_mission.xml"]
SIZE = 6 * 1024 * 1024

SENDER = r"""
import sys, time, rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
from std_msgs.msg import UInt8MultiArray
rclpy.init()
node = Node("big_sender")
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
pub = node.create_publisher(UInt8MultiArray, "profile/big", qos)
msg = UInt8MultiArray()
msg.data = bytes(i % 251 for i in range(SIZE))
pub.publish(msg)
print("published", flush=True)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
""".replace("SIZE", str(SIZE))

RECEIVER = r"""
import rclpy, zlib
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
from std_msgs.msg import UInt8MultiArray
rclpy.init()
node = Node("big_receiver")
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
got = []
node.create_subscription(UInt8MultiArray, "profile/big", lambda m: got.append(bytes(m.data)), qos)
while not got:
    rclpy.spin_once(node, timeout_sec=0.1)
print("received", len(got[0]), zlib.crc32(got[0]), flush=True)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


@pytest.mark.parametrize("profile", PROFILES)
def test_profile_loads_and_carries_a_planner_sized_message(profile: str, launch) -> None:
    import zlib

    env = {"FASTRTPS_DEFAULT_PROFILES_FILE": str(CONFIG / profile)}
    sender = launch([sys.executable, "-c", SENDER], name="sender", **env)
    receiver = launch([sys.executable, "-c", RECEIVER], name="receiver", **env)
    want = f"received {SIZE} {zlib.crc32(bytes(i % 251 for i in range(SIZE)))}"
    wait_for(lambda: want in receiver.output(), 60,
             f"the 6 MB message (sender: {sender.output()[-2000:]}; receiver: {receiver.output()[-2000:]})")
    for proc in (sender, receiver):
        out = proc.output()
        assert "XMLPARSER" not in out and "Error" not in out, out[-3000:]
        assert proc.alive()
