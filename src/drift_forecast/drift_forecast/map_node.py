"""map_node: a nav2 map_server-compatible map publisher (``map``, reliable + transient local, depth 1).

Also the service ``~/map`` (nav_msgs/GetMap), as nav2's ``map_server/map``: the last map
published (an empty grid before the first). Parameters: ``yaml_filename`` (nav2 map YAML;
thresholds, ``negate`` and ``mode`` as nav2 reads them), ``frame_id`` (default ``map``)
and ``topic_name`` (default ``map``).
With ``terrain_filename`` (a height map YAML or a voxel ``.npz``, :func:`drift_forecast.terrain.load_terrain`)
it also publishes the 3-D voxels latched on ``map_3d`` (``terrain_topic_name``) as the organized PointCloud2 of
:func:`drift_forecast.codec.voxels_to_msg` (docs/contract_changes.md).
Setting ``yaml_filename`` or ``terrain_filename`` at runtime loads the new map inside the set-parameters
callback: a file that fails is rejected with its reason (one error line) and the last
good map stays published.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hpf_common.ros.node import ManagedNode, run_node
from hpf_common.ros.params import Param, declare_parameters
from hpf_common.ros.qos import qos
from hpf_common.workspace import OccupancyMap, VoxelMap
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2

from .codec import occupancy_to_msg, voxels_to_msg
from .maps import load_map_yaml
from .terrain import load_terrain


@dataclass(frozen=True)
class MapConfig:
    """Validated map_node parameters."""

    yaml_filename: str = ""
    frame_id: str = "map"
    topic_name: str = "map"
    terrain_filename: str = ""
    terrain_topic_name: str = "map_3d"

    def __post_init__(self) -> None:
        for name in ("frame_id", "topic_name", "terrain_topic_name"):
            if not getattr(self, name).strip():
                raise ValueError(f"{name} must not be empty")


_PARAMS = {
    "yaml_filename": Param(MapConfig.yaml_filename, "nav2 map YAML file (image, resolution, origin, thresholds, "
                           "negate, mode)"),
    "frame_id": Param(MapConfig.frame_id, "frame of the published map"),
    "topic_name": Param(MapConfig.topic_name, "topic to publish the map on", read_only=True),
    "terrain_filename": Param(MapConfig.terrain_filename, "3-D terrain: height map YAML (image or GeoTIFF) or voxel "
                              ".npz, published on terrain_topic_name ('' = none)"),
    "terrain_topic_name": Param(MapConfig.terrain_topic_name, "topic to publish the 3-D voxels on (PointCloud2)",
                                read_only=True),
}


class MapNode(ManagedNode):
    """Loads a map YAML and publishes it latched (a managed node: configure loads, activate publishes)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("map_node", **kwargs)
        self._cfg = MapConfig(**declare_parameters(self, _PARAMS))
        self._staged: tuple[MapConfig, OccupancyMap | None, VoxelMap | None] | None = None
        self._last: OccupancyGrid | None = None
        self._last_3d: PointCloud2 | None = None
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._after_set)
        self.start_managed()

    def configure_node(self) -> None:
        """The latched publishers and the GetMap service; load the maps (a bad one is logged, nothing published)."""
        self._pub = self.create_publisher(OccupancyGrid, self._cfg.topic_name, qos("map"))
        self._pub_3d = self.create_publisher(PointCloud2, self._cfg.terrain_topic_name, qos("map_3d"))
        self.create_service(GetMap, "~/map", self._on_get_map)  # as nav2's map_server/map
        if not (self._cfg.yaml_filename or self._cfg.terrain_filename):
            self.get_logger().warning("no yaml_filename or terrain_filename set; publishing nothing until one is")
            return
        try:
            occ, vm = self._load(self._cfg)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"cannot load map: {exc}")
            return
        self._publish(occ, vm)

    def activate_node(self) -> None:
        """Publish the maps loaded at configure (the inactive publishers dropped them)."""
        if self._last is not None:
            self._pub.publish(self._last)
        if self._last_3d is not None:
            self._pub_3d.publish(self._last_3d)

    def release_node(self) -> None:
        """Forget the loaded maps."""
        self._last = self._last_3d = None

    @staticmethod
    def _load(cfg: MapConfig) -> tuple[OccupancyMap | None, VoxelMap | None]:
        occ = load_map_yaml(cfg.yaml_filename) if cfg.yaml_filename else None
        return occ, (load_terrain(cfg.terrain_filename) if cfg.terrain_filename else None)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        self._staged = None
        changes = {p.name: p.value for p in params if p.name in _PARAMS}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            cfg = MapConfig(**{n: changes.get(n, getattr(self._cfg, n)) for n in _PARAMS})
            for name in ("yaml_filename", "terrain_filename"):
                if name in changes and not changes[name]:
                    raise ValueError(f"{name} must not be empty")
            occ, vm = self._load(cfg)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"rejected map parameters: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self._staged = (cfg, occ, vm)
        return SetParametersResult(successful=True)

    def _after_set(self, params: list[Parameter]) -> None:
        if self._staged is not None:
            self._cfg, occ, vm = self._staged
            self._staged = None
            if self.lifecycle_state in ("inactive", "active"):  # else configure loads them
                self._publish(occ, vm)

    def _on_get_map(self, request: GetMap.Request, response: GetMap.Response) -> GetMap.Response:
        if self._last is not None:
            response.map = self._last
        return response

    def _publish(self, occ: OccupancyMap | None, vm: VoxelMap | None) -> None:
        now = self.get_clock().now().to_msg()
        if occ is not None:
            msg = occupancy_to_msg(occ, frame_id=self._cfg.frame_id)
            msg.header.stamp = now
            msg.info.map_load_time = now
            self._pub.publish(msg)
            self._last = msg
            g = occ.grid
            self.get_logger().info(
                f"published map {self._cfg.yaml_filename}: {g.shape[1]}x{g.shape[0]} cells of {g.resolution_m} m,"
                f" origin {g.origin}"
            )
        if vm is not None:
            cloud = voxels_to_msg(vm, frame_id=self._cfg.frame_id)
            cloud.header.stamp = now
            self._pub_3d.publish(cloud)
            self._last_3d = cloud
            nz, ny, nx = vm.grid.shape
            self.get_logger().info(
                f"published terrain {self._cfg.terrain_filename} on {self._cfg.terrain_topic_name}: {nx}x{ny}x{nz}"
                f" voxels of {vm.grid.spacing_m} m, origin {vm.grid.origin}, {int(vm.occupied.sum())} occupied"
            )


def main(args: list[str] | None = None) -> None:
    """Run the map node until Ctrl-C."""
    run_node(MapNode, args, name="map_node")


if __name__ == "__main__":
    main()
