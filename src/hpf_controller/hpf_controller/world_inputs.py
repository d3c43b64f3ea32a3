"""The world a vehicle-side node reads: the forecast's drift templates, the map and the 3-D map (ROS glue).

The controller and the simulator both take these three topics into their cores in the same way; the mixin
:class:`WorldInputs` holds the subscriptions and their handlers once. A message that cannot be decoded is
rejected through the node's ``_reject`` (one error, throttled, and the core's status); the core keeps what it had.
"""

from __future__ import annotations

from typing import Any

from drift_forecast.codec import occupancy_from_msg, template_from_msg, voxels_from_msg
from hpf_common.ros.qos import qos
from hpf_common.workspace import Workspace
from nav_msgs.msg import OccupancyGrid
from sensor_msgs.msg import PointCloud2

__all__ = ["WorldInputs"]


class WorldInputs:
    """Mixin: the three world topics into the node's ``core``.

    The node has ``core`` (``add_template``, ``set_workspace``, ``set_voxels``), ``values["frame_id"]`` and
    ``_reject(what, exc)``, and calls :meth:`subscribe_world` where it makes its subscriptions.
    """

    core: Any
    values: Any

    def _reject(self, what: str, exc: Exception) -> None:  # pragma: no cover - every node defines its own
        raise NotImplementedError

    def subscribe_world(self) -> None:
        """Subscribe ``drift/templates``, ``map`` and ``map_3d`` with the contract's QoS."""
        node: Any = self
        node.create_subscription(PointCloud2, "drift/templates", self._on_template, qos("drift/templates"))
        node.create_subscription(OccupancyGrid, "map", self._on_map, qos("map"))
        node.create_subscription(PointCloud2, "map_3d", self._on_map_3d, qos("map_3d"))

    def after_template(self) -> None:
        """Called after a template went into the core (the controller answers the lockstep here)."""

    def _on_template(self, msg: PointCloud2) -> None:
        try:
            self.core.add_template(template_from_msg(msg, frame_id=self.values["frame_id"]))
        except ValueError as exc:
            self._reject("drift template", exc)
            return
        self.after_template()

    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            occ = occupancy_from_msg(msg, frame_id=self.values["frame_id"])
            self.core.set_workspace(Workspace(occ.grid, occ.obstacle_mask()))
        except ValueError as exc:
            self._reject("map", exc)

    def _on_map_3d(self, msg: PointCloud2) -> None:
        try:
            self.core.set_voxels(voxels_from_msg(msg, frame_id=self.values["frame_id"]))
        except ValueError as exc:
            self._reject("map_3d", exc)
