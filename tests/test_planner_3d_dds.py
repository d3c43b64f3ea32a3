"""3-D planning over real DDS (issue 22): map_node publishes voxels on ``map_3d``, planner_node ``dimensions:=3``.

Both nodes run as subprocesses on the test's own domain. map_node loads a voxel ``.npz`` (24 x 24 columns of
5 m, 8 layers of 10 m, a 50 m ridge across the map); the test sends one 2-D drift template and a goal with z;
the 3-D guidance and a path that stays in free voxels, climbs over the ridge and ends within the target radius
come back. A parameter 3-D does not support yet gives one ERROR status and the node keeps running; a terrain
file that fails is refused by map_node.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from drift_forecast.terrain import save_voxels_npz
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import VoxelMap
from ros_harness import VENV_BIN, wait_for

MAP = str(VENV_BIN / "map_node")
PLANNER = str(VENV_BIN / "planner_node")
DEADLINE = 60.0
GRID = GridSpec((0.0, 0.0, 0.0), (5.0, 5.0, 10.0), (8, 24, 24))
COLUMNS = GridSpec.square((0.0, 0.0), 5.0, (24, 24))
START, GOAL = (12.5, 60.0, 25.0), (107.5, 62.5, 25.0)
TARGET_RADIUS_M = 6.0


def _ridge() -> VoxelMap:
    occ = np.zeros(GRID.shape, dtype=bool)
    occ[0] = True
    occ[:5, :, 10:14] = True  # x = 50..70 m, up to 50 m
    return VoxelMap.from_occupied(GRID, occ)


class Probe:
    """The test's node: publishes template and goal, collects map_3d, guidance, path and status."""

    def __init__(self, context) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from hpf_common.ros.qos import qos
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import PointCloud2

        self.node = Node("planner_3d_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.maps: list = []
        self.guidance: list = []
        self.paths: list = []
        self.status: list = []
        self.pub_tpl = self.node.create_publisher(PointCloud2, "drift/templates", qos("drift/templates"))
        self.pub_goal = self.node.create_publisher(PoseStamped, "goal_pose", qos("goal_pose"))
        self.node.create_subscription(PointCloud2, "map_3d", self.maps.append, qos("map_3d"))
        self.node.create_subscription(PointCloud2, "hpf/guidance", self.guidance.append, qos("hpf/guidance"))
        self.node.create_subscription(PathMsg, "hpf/path", self.paths.append, qos("hpf/path"))
        self.node.create_subscription(DiagnosticArray, "hpf/status", self.status.append, qos("hpf/status"))

    def wait(self, cond, what: str, *processes) -> None:
        try:
            wait_for(cond, DEADLINE, what, poll=lambda: self.executor.spin_once(timeout_sec=0.05))
        except AssertionError as exc:
            last = [(lv, m) for lv, m, _ in self.levels()[-3:]]
            logs = "\n".join(p.output()[-3000:] for p in processes)
            raise AssertionError(f"{exc}; last status {last} (node output:\n{logs})") from None

    def goal(self, xyz: tuple[float, float, float]) -> None:
        from geometry_msgs.msg import PoseStamped

        msg = PoseStamped()
        msg.header.frame_id = "map"
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = xyz
        msg.pose.orientation.w = 1.0
        self.pub_goal.publish(msg)

    def levels(self) -> list[tuple[str, str, dict]]:
        from hpf_planner.codec import status_from_msg

        return [status_from_msg(m) for m in self.status]

    def set_param(self, node_name: str, name: str, value: object):
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, node_name)
        self.wait(lambda: client.services_are_ready(), f"{node_name}'s parameter services")
        future = client.set_parameters([Parameter(name, value=value)])
        self.wait(future.done, f"set_parameters on {node_name}")
        return future.result().results[0]

    def close(self) -> None:
        self.node.destroy_node()


@pytest.mark.dds
def test_planner_node_plans_in_3d_over_the_map_3d_terrain(launch, rclpy_context, tmp_path: Path) -> None:
    from drift_forecast.codec import template_to_msg, voxels_from_msg
    from hpf_common.workspace import Workspace
    from hpf_planner.codec import guidance_from_msg, path_from_msg
    from hpf_planner.navigation import segments_clear

    terrain = save_voxels_npz(tmp_path / "ridge.npz", _ridge())
    map_node = launch([MAP, "--ros-args", "-p", f"terrain_filename:={terrain}"], name="map_node")
    planner = launch([PLANNER, "--ros-args", "-p", "dimensions:=3", "-p", "max_iterations:=40", "-p",
                      "tolerance:=1e-4", "-p", "cruise_airspeed_mps:=12.0", "-p", f"target_radius_m:={TARGET_RADIUS_M}",
                      "-p", f"start_m:=[{START[0]}, {START[1]}, {START[2]}]"], name="planner_node")
    probe = Probe(rclpy_context)
    try:
        probe.wait(lambda: probe.maps, "map_3d from map_node", map_node)
        voxels = voxels_from_msg(probe.maps[-1])
        assert voxels.grid == GRID and np.array_equal(voxels.occupied, _ridge().occupied)

        probe.wait(lambda: probe.pub_tpl.get_subscription_count() > 0 and probe.pub_goal.get_subscription_count() > 0,
                   "planner_node to subscribe to drift/templates and goal_pose", planner)
        wind = DriftTemplate.from_uv(COLUMNS, np.full(COLUMNS.shape, -4.0), np.full(COLUMNS.shape, 1.0),
                                     valid_from_s=0.0, name="headwind")
        probe.pub_tpl.publish(template_to_msg(wind))
        probe.goal(GOAL)
        ready = lambda: any(lv == "OK" and "plan ready" in m and v.get("templates") == "1"  # noqa: E731
                            for lv, m, v in probe.levels())
        probe.wait(lambda: ready() and probe.guidance and probe.paths, "a 3-D plan with the template", planner)

        assert [f.name for f in probe.guidance[-1].fields] == ["x", "y", "z", "potential", "gx", "gy", "gz"]
        field = guidance_from_msg(probe.guidance[-1])
        assert field.grid == GRID
        norm = np.linalg.norm(field.direction, axis=0)
        assert np.all(norm[voxels.occupied] == 0.0)
        assert np.mean(np.abs(norm[~voxels.occupied] - 1.0) < 1e-3) > 0.99

        pts, times = path_from_msg(probe.paths[-1])
        assert np.linalg.norm(pts[0] - START) < 1e-6, "the path starts at start_m"
        assert np.linalg.norm(pts[-1] - GOAL) <= TARGET_RADIUS_M + 1e-6, "the path ends within the target radius"
        cells = GRID.cell_index(pts)
        assert np.all((cells >= 0) & (cells < np.asarray(GRID.shape))), "every point on the grid"
        assert not np.any(voxels.occupied[tuple(cells.T)]), "every point in a free voxel"
        assert np.all(segments_clear(Workspace(GRID, voxels.occupied), pts[:-1], pts[1:])), "no leg cuts a voxel"
        over = (pts[:, 0] > 50.0) & (pts[:, 0] < 70.0)
        assert over.any() and np.all(pts[over, 2] > 50.0), "over the ridge"
        assert np.all(np.diff(times) >= 0)
        values = next(v for lv, m, v in reversed(probe.levels()) if lv == "OK" and "plan ready" in m)
        assert (values["dimensions"], values["converged"], values["policies"]) == ("3", "True", "1")

        # not in 3-D: planning_resolution_m gives one ERROR, the node keeps running and keeps its plan
        n_status, n_paths = len(probe.status), len(probe.paths)
        assert probe.set_param("/planner_node", "planning_resolution_m", 10.0).successful
        probe.wait(lambda: any(lv == "ERROR" and "planning_resolution_m" in m
                               for lv, m, _ in probe.levels()[n_status:]),
                   "ERROR status for planning_resolution_m in 3-D", planner)
        refused = probe.set_param("/planner_node", "dimensions", 2)
        assert not refused.successful and "read-only" in refused.reason
        assert planner.alive() and map_node.alive() and len(probe.paths) == n_paths
        # map_node: a terrain file that fails is refused with its reason, the last voxels stay
        bad = probe.set_param("/map_node", "terrain_filename", str(tmp_path / "nope.npz"))
        assert not bad.successful and "nope.npz" in bad.reason and map_node.alive()
    finally:
        probe.close()
