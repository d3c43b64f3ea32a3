"""planner_node: one policy per drift template, breakaway switching, guidance on ROS 2 (paper section IV).

Subscribes ``map``, ``drift/templates``, ``goal_pose``, ``uav/odom``; publishes
``hpf/guidance`` (the ACTIVE policy), ``hpf/path``, ``hpf/breakaway_points``,
``hpf/status``, ``hpf/markers`` and ``hpf/heartbeat`` with the QoS of DESIGN.md section 5.
ROS glue only: parameters, messages through the codecs, timers and the lifecycle; what to plan
when, the worker thread and the plan flown are :class:`hpf_planner.replanner.Replanner`'s.
With ``dimensions:=3`` it subscribes ``map_3d`` (voxels) instead of ``map``, goal and odometry keep their z,
and the core is :class:`hpf_planner.replanner_3d.Replanner3D` (docs/three_d.md).
See docs/planner_node.md.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from drift_forecast.codec import (
    heartbeat_to_msg,
    occupancy_from_msg,
    stamp_to_seconds,
    template_from_msg,
    voxels_from_msg,
)
from geometry_msgs.msg import PoseArray, PoseStamped
from hpf_common.guidance import GuidanceField
from hpf_common.liveness import Beat, new_instance_id
from hpf_common.ros.cdr import decode_odometry
from hpf_common.ros.node import ManagedNode, run_node
from hpf_common.ros.params import Param, declare_parameters, parameter_values
from hpf_common.ros.qos import GUIDANCE_LOCKSTEP_DEPTH, lockstep_qos, qos
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from . import codec
from .lockstep import TICK_PERIOD_S
from .planner_params import PARAMETERS, UNSET_DOUBLE_ARRAY, PlannerConfig
from .replanner import Replanner
from .replanner_3d import Replanner3D

__all__ = ["PARAMS", "PlannerConfig", "PlannerNode", "main"]

#: ``planner_params.PARAMETERS`` as declared (``start_m``: a double array, uninitialized until given).
PARAMS: dict[str, Param] = {
    name: Param((), spec.description, spec.range, array_type="double") if spec.default is UNSET_DOUBLE_ARRAY
    else Param(spec.default, spec.description, spec.range) for name, spec in PARAMETERS.items()
}


class PlannerNode(ManagedNode):
    """Plans on every new goal, map or template; tracks breakaway points and template windows (a managed node).

    ``configure`` validates the parameters, starts the solver pool and the worker thread and subscribes;
    ``activate`` starts the heartbeat, the ticks and the publishing; ``cleanup`` stops the worker and the pool.
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__("planner_node", **kwargs)
        declare_parameters(self, PARAMS)
        self.core: Replanner | Replanner3D | None = None  # made by configure
        self.guidance_id = ""  # the digest of the guidance on the wire ('' before the first)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._after_set)
        self.start_managed()

    @property
    def config(self) -> PlannerConfig | None:
        """The validated parameters (None before the first configure)."""
        return None if self.core is None else self.core.config

    @property
    def _live(self) -> Replanner | Replanner3D:
        assert self.core is not None, "the planner core is made by configure"
        return self.core

    def configure_node(self) -> None:
        """Validate the parameters; make the topics, the solver pool and the worker thread."""
        config = PlannerConfig.from_values(parameter_values(self, PARAMS))
        self._pub_guidance = self.create_publisher(
            PointCloud2, "hpf/guidance",
            lockstep_qos("hpf/guidance", GUIDANCE_LOCKSTEP_DEPTH) if config.lockstep else qos("hpf/guidance"))
        self._pub_path = self.create_publisher(Path, "hpf/path", qos("hpf/path"))
        self._pub_breaks = self.create_publisher(PoseArray, "hpf/breakaway_points", qos("hpf/breakaway_points"))
        # a new reader hears the status at once (the one said on activation may precede the match: a process
        # started beside this one, then waited for the 1 Hz repeat)
        self._pub_status = self.create_publisher(
            DiagnosticArray, "hpf/status", qos("hpf/status"),
            event_callbacks=PublisherEventCallbacks(matched=self._on_status_reader))
        self._pub_markers = self.create_publisher(MarkerArray, "hpf/markers", qos("hpf/markers"))
        # liveness that does not wait for DDS to drop a dead participant (~20 s): a beat every heartbeat_period_s of
        # steady time, naming this process's instance and the guidance on the wire (docs/reliability.md)
        self._pub_heartbeat = self.create_publisher(DiagnosticStatus, "hpf/heartbeat", qos("hpf/heartbeat"))
        self.instance = new_instance_id()
        self._beats = 0
        self.guidance_id = ""
        self.core = core = (Replanner3D if config.dimensions == 3 else Replanner)(
            config, self, clock=lambda: self.get_clock().now().nanoseconds * 1e-9, logger=self.get_logger())
        group = MutuallyExclusiveCallbackGroup()
        if config.dimensions == 3:
            self.create_subscription(PointCloud2, "map_3d", self._on_map_3d, qos("map_3d"), callback_group=group)
        else:
            self.create_subscription(OccupancyGrid, "map", self._on_map, qos("map"), callback_group=group)
        self.create_subscription(PointCloud2, "drift/templates", self._on_template, qos("drift/templates"),
                                 callback_group=group)
        self.create_subscription(PoseStamped, "goal_pose", self._on_goal, qos("goal_pose"), callback_group=group)
        self.create_subscription(Odometry, "uav/odom", self._on_odom, qos("uav/odom"), callback_group=group,
                                 raw=True)  # the bytes, read with hpf_common.ros.cdr
        self.create_timer(TICK_PERIOD_S, core.on_timer, callback_group=group)
        # the status repeats on the steady clock: before the simulator's /clock runs (sim time stands still), a
        # supervisor that joined late still learns that the planner holds its map and templates
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, core.publish_status, callback_group=MutuallyExclusiveCallbackGroup(), clock=steady)
        self.create_timer(float(self.get_parameter("heartbeat_period_s").value), self._heartbeat,
                          callback_group=MutuallyExclusiveCallbackGroup(), clock=steady)
        core.start()
        self.get_logger().info(f"planner_node configured ({config.dimensions}-D, frame '{config.frame_id}', mode "
                               f"{config.breakaway.mode}, instance {self.instance})")

    def activate_node(self) -> None:
        """Beat at once, and put the current plan (if one was made while inactive) and the status on the wire.

        The status says what configure took in (a latched map and templates arrive while inactive, their status
        was dropped): a supervisor waiting for the planner's inputs hears it now, not on the next 1 Hz tick.
        """
        self._heartbeat()
        self._live.republish()
        self._live.publish_status()

    def _on_status_reader(self, info: Any) -> None:
        if info.current_count_change > 0 and self.core is not None and self.lifecycle_state == "active":
            self._live.publish_status()

    def release_node(self) -> None:
        """Stop the worker thread and the solver processes (cleanup, shutdown, destroy)."""
        if self.core is not None:
            self.core.close()  # nothing publishes after the node is gone

    # ---------------------------------------------------------------- parameters
    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        values = parameter_values(self, PARAMS)
        values.update({p.name: p.value for p in params if p.name in PARAMS})
        if self.core is not None:  # what the topics and the core were made for (configure)
            for name in ("frame_id", "dimensions"):
                if values[name] != getattr(self.core.config, name):
                    return SetParametersResult(successful=False, reason=f"{name} is read-only once configured")
        try:
            cfg = PlannerConfig.from_values(values)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self.core is None:  # unconfigured: configure reads them
            return SetParametersResult(successful=True)
        self.core.config = cfg
        return SetParametersResult(successful=True)

    def _after_set(self, params: list[Parameter]) -> None:
        if self.lifecycle_state in ("inactive", "active"):
            self._live.replan("parameters changed")

    # ---------------------------------------------------------------- inputs: message -> core
    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            occ = occupancy_from_msg(msg, frame_id=self._live.config.frame_id)
        except ValueError as exc:
            self._live.reject("map", exc)
            return
        self._live.on_map(occ)

    def _on_map_3d(self, msg: PointCloud2) -> None:
        core = self._live
        assert isinstance(core, Replanner3D), "map_3d is subscribed with dimensions 3"
        try:
            voxels = voxels_from_msg(msg, frame_id=core.config.frame_id,
                                     unknown_is_obstacle=core.config.unknown_is_obstacle)
        except ValueError as exc:
            core.reject("3-D map", exc)
            return
        core.on_map_3d(voxels)

    def _on_template(self, msg: PointCloud2) -> None:
        t0 = time.perf_counter()
        try:
            name = f"template@{stamp_to_seconds(msg.header.stamp):g}s"
            tpl = template_from_msg(msg, frame_id=self._live.config.frame_id, name=name)
        except ValueError as exc:
            self._live.reject("drift template", exc)
            return
        self._live.on_template(tpl, decode_start=t0)

    def _on_goal(self, msg: PoseStamped) -> None:
        p = msg.pose.position  # (x, y), or (x, y, z) with dimensions 3
        self._live.on_goal(np.array([p.x, p.y, p.z][: self._live.config.dimensions]), msg.header.frame_id)

    def _on_odom(self, data: bytes) -> None:
        try:
            odom = decode_odometry(data)
            position = np.array(odom.position[: self._live.config.dimensions])
            self._live.on_odometry(position, odom.stamp_s, odom.frame_id)
        except ValueError as exc:  # CodecError too
            self.get_logger().error(str(exc), once=True)

    # ---------------------------------------------------------------- outputs: core -> message (PlannerOutputs)
    def guidance(self, field: GuidanceField, stamp_s: float) -> str:
        """Publish the active guidance, then beat; returns its digest."""
        msg = codec.guidance_to_msg(field, stamp_s, frame_id=self._live.config.frame_id)
        self.guidance_id = codec.guidance_digest(msg)  # before publishing: a beat never vouches for an older one
        self._pub_guidance.publish(msg)
        self._heartbeat()
        return self.guidance_id

    def path(self, points: np.ndarray, pass_times_s: np.ndarray) -> None:
        """Publish the stitched path (its serialized bytes: no message object per pose)."""
        self._pub_path.publish(codec.path_to_cdr(points, pass_times_s, frame_id=self._live.config.frame_id))

    def breakaway_points(self, points: np.ndarray, stamp_s: float) -> None:
        """Publish the breakaway points."""
        self._pub_breaks.publish(codec.poses_to_msg(points, stamp_s=stamp_s, frame_id=self._live.config.frame_id))

    def markers(self, field: GuidanceField, path: np.ndarray, start: np.ndarray, goal: np.ndarray | None,
                breakaway_points: np.ndarray, stamp_s: float) -> None:
        """Publish the RViz markers (their serialized bytes: no Point object per vertex)."""
        cfg = self._live.config
        self._pub_markers.publish(codec.markers_to_cdr(field, path, start, goal, breakaway_points, stamp_s=stamp_s,
                                                       frame_id=cfg.frame_id, max_arrows=cfg.max_arrows))

    def status(self, level: str, message: str, values: dict[str, object], stamp_s: float) -> None:
        """Publish the status."""
        self._pub_status.publish(codec.status_to_msg(level, message, values, stamp_s=stamp_s))

    def _heartbeat(self) -> None:
        """One beat: this instance, and the digest of the guidance on the wire ('' before the first)."""
        self._beats += 1
        self._pub_heartbeat.publish(heartbeat_to_msg(Beat("planner_node", self.instance, self.guidance_id,
                                                          self._beats)))


def main(args: list[str] | None = None) -> None:
    """Run the planner node until Ctrl-C (two executor threads: the solve callbacks never block the subscriptions)."""
    run_node(PlannerNode, args, name="planner_node", threads=2)


if __name__ == "__main__":
    main()
