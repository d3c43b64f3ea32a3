"""The mission supervisor node: sends the goal, records every topic, watches the flight.

It subscribes to every topic of the graph as it appears (raw, serialized CDR, with the
publishers' reliability and durability so latched topics arrive whole) and hands each
message to the bag recorder and to the in-memory mission record. It ends the mission
when the vehicle is within the target radius, the simulator reports a crash, or the
time limit (sim time) passes. It watches the planner's heartbeat: a planner that comes back as a new
instance (restarted) gets the goal again at once, so the mission resumes without the user.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from drift_forecast.codec import heartbeat_from_msg
from geometry_msgs.msg import PoseStamped
from hpf_common.liveness import Liveness
from hpf_common.ros.cdr import decode_odometry
from hpf_common.ros.qos import qos
from hpf_common.ros.stamps import CodecError
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

from .recording import SKIP_TOPICS, WATCHED, message_class, recorder_qos
from .report import MissionRecord
from .supervision import OutcomeWatch, goal_due

__all__ = ["MissionSupervisor", "SupervisorConfig"]


@dataclass(frozen=True)
class SupervisorConfig:
    """What ends a mission and where it goes."""

    goal_xy: tuple[float, float]
    target_radius_m: float
    time_limit_s: float
    goal_z: float = 0.0
    progress_period_s: float = 2.0


class MissionSupervisor(Node):
    """Sends the goal, records the run, decides when it is over."""

    def __init__(self, config: SupervisorConfig, record: MissionRecord,
                 write: Callable[[str, str, bytes, int, QoSProfile], None] | None = None,
                 log: Callable[[str], None] | None = None, **kwargs):
        super().__init__("hpf_mission", **kwargs)
        self._cfg = config
        self._record = record
        self._write = write
        self._say = log or (lambda text: self.get_logger().info(text))
        self._subscribed: dict[str, str] = {}
        self._readers: dict[str, Any] = {}  # topic -> this node's recording subscription
        self._goal_pub = self.create_publisher(PoseStamped, "goal_pose", qos("goal_pose"))
        self._goal_sent_wall: float | None = None
        self._planner_ready_wall: float | None = None  # when the planner first listened (and was ready)
        self._last_progress = 0.0
        self._start_sim: float | None = None
        self._watch = OutcomeWatch(config.goal_xy, config.target_radius_m, config.time_limit_s)
        self.phase = "waiting for the nodes"
        self._t0 = self._restart_wall = time.monotonic()
        # planner restarts: (wall time of the new instance's first beat, wall seconds until its first guidance)
        self.planner = Liveness(1.0)
        self.planner_restarts: list[dict[str, float | None]] = []
        self.create_subscription(DiagnosticStatus, "hpf/heartbeat", self._on_planner_beat, qos("hpf/heartbeat"))
        self.outcome: str | None = None
        #: whether the goal may go out (hpf-mission's lifecycle manager: once the planner is active)
        self.planner_ready: Callable[[], bool] = lambda: True
        # the topics this node decides on are read from the start: found by discovery (every 0.25 s), the
        # planner's status would be read only from the 1 Hz status after the one saying it holds its inputs, and
        # a plan's early guidance could go out before the recorder matched (latched: only the last would come)
        for topic, (type_name, latched) in WATCHED.items():
            self._record_topic(topic, type_name, recorder_qos(latched=latched))
        self.create_timer(0.25, self._discover, clock=self._wall_clock())
        self.create_timer(0.1, self._tick, clock=self._wall_clock())
        self._discover()

    def _wall_clock(self):
        from rclpy.clock import Clock, ClockType

        return Clock(clock_type=ClockType.STEADY_TIME)

    # -- recording ---------------------------------------------------------------------------------
    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subscribed or topic in SKIP_TOPICS or not types:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if infos:
                self._record_topic(topic, types[0], recorder_qos(infos))

    def _record_topic(self, topic: str, type_name: str, qos: QoSProfile) -> None:
        try:
            cls = message_class(type_name)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f"not recording {topic}: unknown type {type_name}")
            self._subscribed[topic] = type_name
            return
        self._readers[topic] = self.create_subscription(cls, topic, self._make_callback(topic, type_name, cls, qos),
                                                        qos, raw=True)
        self._subscribed[topic] = type_name

    def _make_callback(self, topic: str, type_name: str, cls: type, qos: QoSProfile) -> Callable[[bytes], None]:
        def decode(data: bytes) -> object:  # on first read (most lockstep messages are read only by the report)
            return deserialize_message(data, cls)

        def on_message(data: bytes) -> None:
            stamp_ns = self.get_clock().now().nanoseconds
            if self._write is not None:
                self._write(topic, type_name, data, stamp_ns, qos)
            self._record.add(topic, type_name, data, stamp_ns * 1e-9, decode=decode)
            if topic.endswith("hpf/guidance") and self.planner_restarts \
                    and self.planner_restarts[-1]["to_guidance_s"] is None:
                self.planner_restarts[-1]["to_guidance_s"] = time.monotonic() - self._restart_wall
                self._say(f"[mission] guidance from the restarted planner "
                          f"{self.planner_restarts[-1]['to_guidance_s']:.1f} s after it came back")
            if topic.endswith("uav/sim_status"):
                self._check_sim_status(self._record.last(topic))
            elif topic.endswith("uav/odom"):
                self._check_odom(data)
        return on_message

    def _check_odom(self, data: bytes) -> None:
        """Reached or out of time, on EVERY odometry and by its stamp (:class:`~.supervision.OutcomeWatch`).

        Read from the serialized bytes (:func:`~hpf_common.ros.cdr.decode_odometry`): no message object a step.
        """
        if self.outcome is not None:
            return
        try:
            odom = decode_odometry(data)
        except CodecError as exc:
            self.get_logger().error(f"unreadable odometry: {exc}", throttle_duration_sec=5.0)
            return
        self.outcome = self._watch.odometry(odom.stamp_s, odom.position[0], odom.position[1])

    def _check_sim_status(self, msg: DiagnosticArray | None) -> None:
        if msg is None or self.outcome is not None:
            return
        for status in msg.status:
            if status.level == DiagnosticStatus.ERROR:
                self.outcome = f"crashed: {status.message}"

    @property
    def topics(self) -> dict[str, str]:
        """Topics being recorded and their types."""
        return dict(self._subscribed)

    # -- supervision -------------------------------------------------------------------------------
    def _on_planner_beat(self, msg: DiagnosticStatus) -> None:
        try:
            beat = heartbeat_from_msg(msg)
        except ValueError:
            return
        if beat.node != "planner_node" or self.planner.beat(beat, time.monotonic()) != "restarted":
            return
        self._restart_wall = time.monotonic()
        self.planner_restarts.append({"at_wall_s": self._restart_wall - self._t0, "to_guidance_s": None})
        self._say(f"[mission] planner restarted (instance {beat.instance})")
        if self._goal_sent_wall is not None and self.outcome is None:
            self._send_goal()  # its goal went with the old instance
            self._goal_sent_wall = time.monotonic()

    def _tick(self) -> None:
        if self.outcome is not None:
            return
        now_wall = time.monotonic()
        planned = self._record.last("/hpf/path") is not None or self._record.last("/hpf/guidance") is not None
        if not planned and self.planner_ready() and self._planner_listens() and self._planner_heard():
            if self._planner_ready_wall is None:
                self._planner_ready_wall = now_wall
            if self._goal_due(now_wall):
                self._send_goal()
                self._goal_sent_wall = now_wall
                self.phase = "waiting for the plan"
        odom: Odometry | None = self._record.last("/uav/odom")
        if odom is None:
            if now_wall - self._last_progress >= self._cfg.progress_period_s:
                self._last_progress = now_wall
                n_status = self._record.counts().get("/hpf/status", 0)
                self._say(f"[mission] {self.phase} ({n_status} planner status messages so far)")
            return
        sim_t = self.get_clock().now().nanoseconds * 1e-9
        if self._start_sim is None:
            self._start_sim = sim_t
        p = odom.pose.pose.position
        to_go = math.hypot(self._cfg.goal_xy[0] - p.x, self._cfg.goal_xy[1] - p.y)
        if self._record.last("/hpf/guidance") is not None:
            self.phase = "flying"
        if now_wall - self._last_progress >= self._cfg.progress_period_s or self.outcome:
            self._last_progress = now_wall
            self._say(f"[mission] {self.phase}: sim t={sim_t:7.1f} s, position ({p.x:7.1f}, {p.y:7.1f}, {p.z:6.1f}) m, "
                      f"{to_go:7.1f} m to go")

    def _goal_due(self, now_wall: float) -> bool:
        """Whether the goal goes out (again) now (:func:`~.supervision.goal_due` on the planner's last status)."""
        from hpf_planner.codec import status_from_msg

        last = self._record.last("/hpf/status")
        message, values = "", {}
        if last is not None:
            try:
                _, message, values = status_from_msg(last)
            except (ValueError, IndexError):  # an empty or odd status: not the planner's inputs
                pass
        stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in self._record.all("/drift/templates")}
        return goal_due(now_wall, message, values, len(stamps), self._planner_ready_wall, self._goal_sent_wall)

    def _planner_listens(self) -> bool:
        """A planner subscribes to the goal (this node's own recorder does not count), matched to our writer.

        The graph knows a reader a little before the writer is matched to it: a goal published in between is lost
        to it (volatile), and the goal went again a ``GOAL_RESEND_S`` later.
        """
        infos = self.get_subscriptions_info_by_topic(self._goal_pub.topic_name)
        return any(i.node_name != self.get_name() for i in infos) and \
            self._goal_pub.get_subscription_count() >= len(infos)

    def _planner_heard(self) -> bool:
        """The planner's guidance and path writers are matched to this node's readers.

        Then their first messages (the early guidance, then the stitched one) are recorded. Known to the graph is
        not enough: a reader is matched a little later, and a latched topic gives a late reader its last message
        only (the record, and ``guidance_messages``, would then depend on DDS timing).
        """
        return all(topic in self._readers and self._readers[topic].get_publisher_count() > 0
                   for topic in ("/hpf/guidance", "/hpf/path"))

    def _send_goal(self) -> None:
        msg = PoseStamped()
        msg.header.frame_id = "map"
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.pose.position.x = float(self._cfg.goal_xy[0])
        msg.pose.position.y = float(self._cfg.goal_xy[1])
        msg.pose.position.z = float(self._cfg.goal_z)
        msg.pose.orientation.w = 1.0
        self._goal_pub.publish(msg)
        self._say(f"[mission] goal sent: ({self._cfg.goal_xy[0]:.1f}, {self._cfg.goal_xy[1]:.1f}) m")
