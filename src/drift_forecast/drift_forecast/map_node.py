"""map_node: a nav2 map_server-compatible map publisher (``map``, reliable + transient local, depth 1).

Also the service ``~/map`` (nav_msgs/GetMap), as nav2's ``map_server/map``: the last map
published (an empty grid before the first). Parameters: ``yaml_filename`` (nav2 map YAML;
thresholds, ``negate`` and ``mode`` as nav2 reads them), ``frame_id`` (default ``map``)
and ``topic_name`` (default ``map``).
Setting ``yaml_filename`` at runtime loads the new map inside the set-parameters
callback: a file that fails is rejected with its reason (one error line) and the last
good map stays published.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hpf_common.ros.node import ManagedNode, run_node
from hpf_common.ros.params import Param, declare_parameters
from hpf_common.ros.qos import qos
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter

from .codec import occupancy_to_msg
from .maps import OccupancyMap, load_map_yaml


@dataclass(frozen=True)
class MapConfig:
    """Validated map_node parameters."""

    yaml_filename: str = ""
    frame_id: str = "map"
    topic_name: str = "map"

    def __post_init__(self) -> None:
        if not self.frame_id.strip():
            raise ValueError("frame_id must not be empty")
        if not self.topic_name.strip():
            raise ValueError("topic_name must not be empty")


_PARAMS = {
    "yaml_filename": Param(MapConfig.yaml_filename, "nav2 map YAML file (image, resolution, origin, thresholds, "
                           "negate, mode)"),
    "frame_id": Param(MapConfig.frame_id, "frame of the published map"),
    "topic_name": Param(MapConfig.topic_name, "topic to publish the map on", read_only=True),
}


class MapNode(ManagedNode):
    """Loads a map YAML and publishes it latched (a managed node: configure loads, activate publishes)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("map_node", **kwargs)
        self._cfg = MapConfig(**declare_parameters(self, _PARAMS))
        self._staged: tuple[MapConfig, OccupancyMap] | None = None
        self._last: OccupancyGrid | None = None
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._after_set)
        self.start_managed()

    def configure_node(self) -> None:
        """The latched publisher and the GetMap service; load the map (a bad one is logged, nothing published)."""
        self._pub = self.create_publisher(OccupancyGrid, self._cfg.topic_name, qos("map"))
        self.create_service(GetMap, "~/map", self._on_get_map)  # as nav2's map_server/map
        if not self._cfg.yaml_filename:
            self.get_logger().warning("no yaml_filename set; publishing nothing until one is")
            return
        try:
            occ = load_map_yaml(self._cfg.yaml_filename)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"cannot load map: {exc}")
            return
        self._publish(occ)

    def activate_node(self) -> None:
        """Publish the map loaded at configure (the inactive publisher dropped it)."""
        if self._last is not None:
            self._pub.publish(self._last)

    def release_node(self) -> None:
        """Forget the loaded map."""
        self._last = None

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        self._staged = None
        changes = {p.name: p.value for p in params if p.name in _PARAMS}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            cfg = MapConfig(**{n: changes.get(n, getattr(self._cfg, n)) for n in _PARAMS})
            if not cfg.yaml_filename:
                raise ValueError("yaml_filename must not be empty")
            occ = load_map_yaml(cfg.yaml_filename)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"rejected map parameters: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self._staged = (cfg, occ)
        return SetParametersResult(successful=True)

    def _after_set(self, params: list[Parameter]) -> None:
        if self._staged is not None:
            self._cfg, occ = self._staged
            self._staged = None
            if self.lifecycle_state in ("inactive", "active"):  # else configure loads it
                self._publish(occ)

    def _on_get_map(self, request: GetMap.Request, response: GetMap.Response) -> GetMap.Response:
        if self._last is not None:
            response.map = self._last
        return response

    def _publish(self, occ: OccupancyMap) -> None:
        msg = occupancy_to_msg(occ, frame_id=self._cfg.frame_id)
        now = self.get_clock().now().to_msg()
        msg.header.stamp = now
        msg.info.map_load_time = now
        self._pub.publish(msg)
        self._last = msg
        g = occ.grid
        self.get_logger().info(
            f"published map {self._cfg.yaml_filename}: {g.shape[1]}x{g.shape[0]} cells of {g.resolution_m} m,"
            f" origin {g.origin}"
        )


def main(args: list[str] | None = None) -> None:
    """Run the map node until Ctrl-C."""
    run_node(MapNode, args, name="map_node")


if __name__ == "__main__":
    main()
