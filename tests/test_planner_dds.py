"""planner_node over real DDS, as a subprocess resolved through the colcon install (what ``ros2 run`` runs).

Map + templates + goal + odometry go out from the test process; guidance, path,
breakaway points and status come back. A late joiner gets the latched guidance, a new
goal replans, a goal inside an obstacle gives ERROR and the previous plan stays.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import OccupancyMap
from ros_harness import NodeProcess, ros_env, sourced_env, wait_for

DEADLINE = 30.0
N = 80  # 80 x 80 map, 1 m cells
GRID = GridSpec.square((0.0, 0.0), 1.0, (N, N))
START = (10.5, 10.5)
GOAL_A = (70.5, 70.5)
GOAL_B = (70.5, 12.5)
IN_OBSTACLE = (40.5, 40.5)
#: The environment after sourcing a colcon install's setup.bash, per install (sourced once per session: the same
#: for every test but for ROS_DOMAIN_ID, which the setup files leave alone)
_SOURCED: dict[Path, dict[str, str]] = {}


def _map() -> OccupancyMap:
    data = np.zeros(GRID.shape, dtype=np.int8)
    data[30:50, 30:50] = 100  # a block in the middle (rows = y)
    return OccupancyMap(GRID, data)


class Probe:
    """The test's node: publishes the inputs, collects the outputs."""

    def __init__(self, context, name: str = "planner_probe") -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseStamped
        from hpf_common.ros.qos import qos
        from nav_msgs.msg import OccupancyGrid, Odometry, Path
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import PointCloud2

        self.node = Node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.guidance: list = []
        self.paths: list = []
        self.breaks: list = []
        self.status: list = []
        self.pub_map = self.node.create_publisher(OccupancyGrid, "map", qos("map"))
        self.pub_tpl = self.node.create_publisher(PointCloud2, "drift/templates", qos("drift/templates"))
        self.pub_goal = self.node.create_publisher(PoseStamped, "goal_pose", qos("goal_pose"))
        self.pub_odom = self.node.create_publisher(Odometry, "uav/odom", qos("uav/odom"))
        self.node.create_subscription(PointCloud2, "hpf/guidance", self.guidance.append, qos("hpf/guidance"))
        self.node.create_subscription(Path, "hpf/path", self.paths.append, qos("hpf/path"))
        self.node.create_subscription(PoseArray, "hpf/breakaway_points", self.breaks.append,
                                      qos("hpf/breakaway_points"))
        self.node.create_subscription(DiagnosticArray, "hpf/status", self.status.append, qos("hpf/status"))

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.05)

    def matched(self) -> bool:
        """Every input topic has the node's subscription (odom and goal are volatile: sent before, they are lost)."""
        pubs = (self.pub_map, self.pub_tpl, self.pub_goal, self.pub_odom)
        return all(p.get_subscription_count() > 0 for p in pubs)

    def wait(self, cond, what: str, process: NodeProcess) -> None:
        try:
            wait_for(cond, DEADLINE, what, poll=self.spin)
        except AssertionError as exc:
            last = [(lv, m) for lv, m, _ in self.levels()[-3:]]
            raise AssertionError(f"{exc}; last status {last} (node output:\n{process.output()[-4000:]})") from None

    def send_world(self, occupancy: OccupancyMap, templates: list[DriftTemplate], process: NodeProcess) -> None:
        """Once the node subscribes to every input: the map and the drift templates (both latched)."""
        from drift_forecast.codec import occupancy_to_msg, template_to_msg

        self.wait(self.matched, "planner_node to subscribe to every input", process)
        self.pub_map.publish(occupancy_to_msg(occupancy))
        for tpl in templates:
            self.pub_tpl.publish(template_to_msg(tpl))

    def goal(self, xy: tuple[float, float]) -> None:
        from geometry_msgs.msg import PoseStamped

        msg = PoseStamped()
        msg.header.frame_id = "map"
        msg.pose.position.x, msg.pose.position.y = xy
        msg.pose.orientation.w = 1.0
        self.pub_goal.publish(msg)

    def odom(self, xy: tuple[float, float]) -> None:
        from nav_msgs.msg import Odometry

        msg = Odometry()
        msg.header.frame_id = "map"
        msg.child_frame_id = "base_link"
        msg.pose.pose.position.x, msg.pose.pose.position.y = xy
        msg.pose.pose.orientation.w = 1.0
        self.pub_odom.publish(msg)

    def levels(self) -> list[tuple[str, str, dict]]:
        from hpf_planner.codec import status_from_msg

        return [status_from_msg(m) for m in self.status]

    def close(self) -> None:
        self.node.destroy_node()


def _templates() -> list[DriftTemplate]:
    u = np.full(GRID.shape, 3.0)
    v = np.full(GRID.shape, 1.0)
    return [
        DriftTemplate.from_uv(GRID, u, v, valid_from_s=0.0, name="east"),
        DriftTemplate.from_uv(GRID, -v, u, valid_from_s=1.0, name="north"),
    ]


def _planner_node(colcon_install: Path, ros_domain: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                  *params: str) -> NodeProcess:
    """planner_node from the colcon install (resolved as ``ros2 run`` does) with ``-p`` for each of ``params``."""
    from hpf_bringup.executables import resolve_executable

    if colcon_install not in _SOURCED:
        _SOURCED[colcon_install] = sourced_env(colcon_install, ros_env(ros_domain))
    env = {**_SOURCED[colcon_install], "ROS_DOMAIN_ID": str(ros_domain)}
    monkeypatch.setenv("AMENT_PREFIX_PATH", env["AMENT_PREFIX_PATH"])
    exe = resolve_executable("hpf_planner", "planner_node", allow_path_fallback=False)
    assert exe == str(colcon_install / "hpf_planner" / "lib" / "hpf_planner" / "planner_node")
    return NodeProcess([exe, "--ros-args", *[x for a in params for x in ("-p", a)]], env, tmp_path, "planner_node")


@pytest.mark.dds
def test_planner_node_over_dds(
    colcon_install: Path, ros_domain: int, rclpy_context, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from drift_forecast.codec import template_to_msg
    from hpf_planner.codec import guidance_from_msg, path_from_msg

    node = _planner_node(colcon_install, ros_domain, tmp_path, monkeypatch,
                         "max_iterations:=30", "tolerance:=1e-3", "cruise_airspeed_mps:=10.0")

    probe = Probe(rclpy_context)
    try:
        probe.send_world(_map(), _templates(), node)
        probe.odom(START)
        probe.goal(GOAL_A)

        probe.wait(lambda: probe.guidance and probe.paths, "guidance and path", node)
        field = guidance_from_msg(probe.guidance[-1])
        assert field.grid == GRID
        names = [f.name for f in probe.guidance[-1].fields]
        assert names == ["x", "y", "potential", "gx", "gy"]
        norm = np.linalg.norm(field.direction, axis=0)
        free = _map().data < 50
        assert np.all(norm[~free] == 0.0)
        assert np.mean(np.abs(norm[free] - 1.0) < 1e-3) > 0.99  # unit vectors in free space (target: zero)
        pts, times = path_from_msg(probe.paths[-1])
        assert np.linalg.norm(pts[0, :2] - START) < 1e-6, "the path starts at the vehicle"
        assert np.linalg.norm(pts[-1, :2] - GOAL_A) <= 1.0 + 1e-6, "the path ends at the goal"
        assert np.all(np.diff(times) >= 0), "pass times are non-decreasing"
        assert not np.any(_map().data[GRID.cell_index(pts[:, :2])[:, 0], GRID.cell_index(pts[:, :2])[:, 1]] >= 50)
        probe.wait(lambda: any(lv == "OK" and "plan ready" in m for lv, m, _ in probe.levels()), "status OK", node)
        ok = [v for lv, m, v in probe.levels() if lv == "OK" and "plan ready" in m][-1]
        for key in ("solve_seconds", "iterations", "residual", "converged", "active_template", "last_error"):
            assert key in ok

        # a late joiner gets the latched guidance and path
        late = Probe(rclpy_context, "planner_late_probe")
        try:
            late.wait(lambda: late.guidance and late.paths, "latched guidance for a late joiner", node)
            assert guidance_from_msg(late.guidance[-1]).grid == GRID
        finally:
            late.close()

        # a new goal replans
        n_paths = len(probe.paths)
        probe.goal(GOAL_B)
        probe.wait(lambda: len(probe.paths) > n_paths, "a new path for the new goal", node)
        pts_b, _ = path_from_msg(probe.paths[-1])
        assert np.linalg.norm(pts_b[-1, :2] - GOAL_B) <= 1.0 + 1e-6

        # a goal inside an obstacle: ERROR, the previous plan stays
        n_paths, n_status = len(probe.paths), len(probe.status)
        probe.goal(IN_OBSTACLE)
        probe.wait(
            lambda: any(lv == "ERROR" and "obstacle" in m for lv, m, _ in probe.levels()[n_status:]),
            "ERROR status for a goal in an obstacle", node,
        )
        for _ in range(20):
            probe.spin()
        assert len(probe.paths) == n_paths, "no new path after a bad goal"
        again = Probe(rclpy_context, "planner_late_probe2")
        try:
            again.wait(lambda: again.paths, "the latched path", node)
            pts_c, _ = path_from_msg(again.paths[-1])
            assert np.allclose(pts_c, pts_b), "the previous plan stays published"
        finally:
            again.close()

        # parameters are validated by the core's option classes; a bad value is refused with the reason
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(probe.node, "planner_node")
        probe.wait(lambda: client.services_are_ready(), "planner_node's parameter services", node)
        future = client.set_parameters([Parameter("breakaway_mode", value="greedy")])
        probe.wait(future.done, "set_parameters", node)
        result = future.result().results[0]
        assert not result.successful and "mode" in result.reason

        # a template in another frame: ERROR, node keeps running
        n_status = len(probe.status)
        bad = template_to_msg(_templates()[0].with_time(5.0), frame_id="odom")
        probe.pub_tpl.publish(bad)
        probe.wait(
            lambda: any(lv == "ERROR" and "frame" in m for lv, m, _ in probe.levels()[n_status:]),
            "ERROR status for a template in another frame", node,
        )
        assert node.alive()
    finally:
        probe.close()
        node.stop()


@pytest.mark.dds
def test_planner_node_plans_from_the_start_parameter_until_the_vehicle_reports(
    colcon_install: Path, ros_domain: int, rclpy_context, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``start`` (what hpf-mission sets: the plan comes before the vehicle) holds until uav/odom; a re-plan in
    flight starts where the vehicle is, not back at the take-off point."""
    from hpf_planner.codec import path_from_msg

    node = _planner_node(colcon_install, ros_domain, tmp_path, monkeypatch, "max_iterations:=30", "tolerance:=1e-3",
                         "cruise_airspeed_mps:=10.0", f"start_m:=[{START[0]}, {START[1]}]")
    probe = Probe(rclpy_context)
    try:
        probe.send_world(_map(), _templates()[:1], node)
        probe.goal(GOAL_A)
        probe.wait(lambda: probe.paths, "a plan with no vehicle yet", node)
        pts, _ = path_from_msg(probe.paths[-1])
        assert np.linalg.norm(pts[0, :2] - START) < 1e-6, "before any odometry: from the start parameter"
        flying = (20.5, 62.5)
        probe.odom(flying)
        for _ in range(10):
            probe.spin()
        probe.goal(GOAL_B)
        # a re-plan for goal A (the template arriving after the goal) may still come: wait for goal B's plan
        ends_at_b = lambda m: np.linalg.norm(path_from_msg(m)[0][-1, :2] - GOAL_B) <= 1.0 + 1e-6  # noqa: E731
        probe.wait(lambda: any(ends_at_b(m) for m in probe.paths), "a path to the new goal", node)
        pts, _ = path_from_msg(next(m for m in probe.paths if ends_at_b(m)))
        assert np.linalg.norm(pts[0, :2] - flying) < 1e-6, f"the re-plan starts at {pts[0, :2]}, not at the vehicle"
    finally:
        probe.close()
        node.stop()


@pytest.mark.dds
def test_planner_node_switches_policy_at_the_breakaway_point(
    colcon_install: Path, ros_domain: int, rclpy_context, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Paper mode, a corridor, template A cheap first and B cheap later: the vehicle passing beta_1 gets B."""
    from hpf_planner.codec import guidance_from_msg, path_from_msg

    grid = GridSpec.square((0.0, 0.0), 2.0, (50, 50))
    x, y = grid.cell_centres()
    data = np.where(np.abs(y - 50.0) > 5.0, 100, 0).astype(np.int8)  # a corridor along y = 50
    a = DriftTemplate.from_uv(grid, np.where(x < 50.0, 5.0, -5.0), np.zeros(grid.shape), valid_from_s=0.0)
    b = DriftTemplate.from_uv(grid, np.where(x < 60.0, -5.0, 5.0), np.zeros(grid.shape), valid_from_s=1.0)
    node = _planner_node(colcon_install, ros_domain, tmp_path, monkeypatch, "workers:=1", "breakaway_mode:=paper",
                         "max_iterations:=30", "tolerance:=1e-4", "cruise_airspeed_mps:=10.0", "hysteresis_m:=1.0",
                         "hysteresis_fraction:=0.0")
    probe = Probe(rclpy_context)
    try:
        probe.send_world(OccupancyMap(grid, data), [a, b], node)
        probe.odom((10.0, 50.0))
        probe.goal((90.0, 50.0))

        def ready() -> list[dict]:
            return [v for lv, m, v in probe.levels() if "plan ready" in m and v.get("policies") == "2"]

        probe.wait(lambda: ready() and probe.breaks and probe.breaks[-1].poses, "a two-policy plan", node)
        assert ready()[-1]["active_template"] == "0" and ready()[-1]["breakaway_points"] == "1"
        beta = probe.breaks[-1].poses[0].position
        assert 15.0 <= beta.x <= 30.0, f"breakaway point at x = {beta.x}"
        pts, _ = path_from_msg(probe.paths[-1])
        first = guidance_from_msg(probe.guidance[-1])
        n_guidance = len(probe.guidance)
        # the vehicle flies past beta_1: the node republishes the guidance with policy B
        k = int(np.argmin(np.linalg.norm(pts[:, :2] - [beta.x, beta.y], axis=1)))
        for p in pts[k : k + 4]:
            probe.odom((float(p[0]), float(p[1])))
        probe.wait(lambda: len(probe.guidance) > n_guidance, "guidance of the next policy", node)
        second = guidance_from_msg(probe.guidance[-1])
        assert not np.allclose(first.potential, second.potential), "a different policy"
        probe.wait(lambda: any(v.get("active_template") == "1" for _, _, v in probe.levels()), "status template 1",
                   node)
    finally:
        probe.close()
        node.stop()


@pytest.mark.dds
def test_planner_node_restitches_when_a_template_window_opens(
    colcon_install: Path, ros_domain: int, rclpy_context, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Time-aware: template B becomes valid 4 s from now; when its window opens the node re-plans onto B."""
    import time

    from drift_forecast.codec import template_to_msg

    grid = GridSpec.square((0.0, 0.0), 2.0, (50, 50))
    x, y = grid.cell_centres()
    data = np.where(np.abs(y - 50.0) > 5.0, 100, 0).astype(np.int8)
    a = DriftTemplate.from_uv(grid, np.where(x < 50.0, 5.0, -5.0), np.zeros(grid.shape), valid_from_s=0.0)
    b_wind = (np.where(x < 60.0, -5.0, 5.0), np.zeros(grid.shape))
    node = _planner_node(colcon_install, ros_domain, tmp_path, monkeypatch,
                         "workers:=1", "max_iterations:=30", "tolerance:=1e-4", "cruise_airspeed_mps:=10.0")
    probe = Probe(rclpy_context)
    try:
        probe.send_world(OccupancyMap(grid, data), [a], node)
        probe.odom((10.0, 50.0))
        t_goal = time.time()
        probe.goal((90.0, 50.0))

        def plans(reason: str, policies: str) -> list[dict]:
            return [v for _, m, v in probe.levels()
                    if "plan ready" in m and reason in m and v.get("policies") == policies]

        probe.wait(lambda: plans("", "1"), "a one-policy plan", node)
        # B's window must open after the two-policy plan is in. The margin is not a fixed wall-clock bet: it is six
        # times this machine's own latency for the one-policy plan, measured just above under the same load (the
        # two-policy plan solves one template more), and at least 6 s; capped to stay inside the waits' deadline
        latency = time.time() - t_goal
        margin = min(max(6.0, 6.0 * latency), DEADLINE - 5.0)
        t_b = time.time() + margin  # the node runs on the same (system) clock
        probe.pub_tpl.publish(template_to_msg(DriftTemplate.from_uv(grid, *b_wind, valid_from_s=t_b)))
        probe.wait(lambda: plans("new drift template", "2"), "a two-policy plan", node)
        assert time.time() < t_b, (f"the two-policy plan came after B's window opened ({margin:.1f} s, six one-policy"
                                   f" plans of {latency:.1f} s)")
        probe.wait(lambda: plans("template window 1 began", "2"), "a re-plan when B's window opens", node)
        after = plans("template window 1 began", "2")[-1]
        assert after["active_template"] == "1" and after["breakaway_points"] == "0" and after["wait_s"] == "0"
        assert time.time() >= t_b - 0.5
    finally:
        probe.close()
        node.stop()


@pytest.mark.dds
def test_planner_node_keeps_the_inflation_margin_and_shrinks_one_that_closes_the_way(
    colcon_install: Path, ros_domain: int, rclpy_context, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from hpf_common.workspace import Workspace
    from hpf_planner.codec import guidance_from_msg, path_from_msg
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    node = _planner_node(colcon_install, ros_domain, tmp_path, monkeypatch,
                         "max_iterations:=30", "tolerance:=1e-3", "inflation_radius_m:=6.0")
    ws = Workspace.from_occupancy(GRID, _map().data)
    clearance = ws.clearance_m()
    probe = Probe(rclpy_context)
    try:
        probe.send_world(_map(), _templates()[:1], node)
        probe.odom(START)
        probe.goal(GOAL_A)
        probe.wait(lambda: any(lv == "OK" and "plan ready" in m for lv, m, _ in probe.levels()), "status OK", node)
        ok = [v for lv, m, v in probe.levels() if lv == "OK" and "plan ready" in m][-1]
        assert float(ok["inflation_radius_m"]) == 6.0
        pts, _ = path_from_msg(probe.paths[-1])
        idx = np.clip(GRID.cell_index(pts[:, :2]), 0, N - 1)
        far = np.linalg.norm(pts[:, :2] - GOAL_A, axis=1) > 7.0
        assert clearance[tuple(idx[far].T)].min() >= 6.0, "the path keeps the margin from the block and the edge"
        field = guidance_from_msg(probe.guidance[-1])
        norm = np.linalg.norm(field.direction, axis=0)
        margin = ws.free & (clearance < 6.0)
        assert margin.sum() > 1000
        assert np.all(np.abs(norm[margin] - 1.0) < 1e-3), "every margin cell is guided (back out)"
        assert np.all(norm[ws.occupied] == 0.0)

        # a margin that closes every route: the node plans with a smaller one and says so (WARN)
        client = AsyncParameterClient(probe.node, "planner_node")
        probe.wait(lambda: client.services_are_ready(), "planner_node's parameter services", node)
        n_status, n_paths = len(probe.status), len(probe.paths)
        future = client.set_parameters([Parameter("inflation_radius_m", value=40.0)])
        probe.wait(future.done, "set_parameters", node)
        assert future.result().results[0].successful
        probe.wait(lambda: any(lv == "WARN" and "closes every route" in m for lv, m, _ in probe.levels()[n_status:]),
                   "WARN status for a margin that closes every route", node)
        warn = [v for lv, m, v in probe.levels()[n_status:] if lv == "WARN" and "closes every route" in m][-1]
        assert 0.0 < float(warn["inflation_radius_m"]) < 40.0
        probe.wait(lambda: len(probe.paths) > n_paths, "the path planned with the smaller margin", node)
        pts, _ = path_from_msg(probe.paths[-1])
        assert np.linalg.norm(pts[-1, :2] - GOAL_A) <= 1.0 + 1e-6
        future = client.set_parameters([Parameter("inflation_radius_m", value=-1.0)])
        probe.wait(future.done, "set_parameters", node)
        assert not future.result().results[0].successful
        assert node.alive()
    finally:
        probe.close()
        node.stop()


@pytest.mark.dds
@pytest.mark.slow
def test_a_goal_re_sent_at_2_hz_does_not_restart_a_slow_solve_and_a_new_goal_supersedes_it(
    colcon_install: Path, ros_domain: int, rclpy_context, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No livelock: a goal within goal_tolerance_m of the current one is the same goal (a ground station re-sends
    it at 2 Hz), so a solve longer than the re-send period still finishes; a different goal supersedes at once."""
    import time

    from hpf_planner.codec import path_from_msg

    n = 720  # 720 x 720 cells of 1 m, two templates: a solve of 1.5 s or more on 2 cores (480^2: 0.64 s measured)
    grid = GridSpec.square((0.0, 0.0), 1.0, (n, n))
    data = np.zeros(grid.shape, dtype=np.int8)
    data[248:428, 248:428] = 100
    u, v = np.full(grid.shape, 3.0), np.full(grid.shape, 1.0)
    templates = [DriftTemplate.from_uv(grid, u, v, valid_from_s=0.0), DriftTemplate.from_uv(grid, -v, u,
                                                                                           valid_from_s=1.0)]
    node = _planner_node(colcon_install, ros_domain, tmp_path, monkeypatch, "workers:=2")
    probe = Probe(rclpy_context)
    goal_a, goal_b = (675.5, 675.5), (675.5, 30.5)

    def resend(goal: tuple[float, float], until, what: str, limit_s: float = 120.0) -> float:
        """Send ``goal`` every 0.5 s (with a jitter of 0.3 m, inside the tolerance) until ``until()``; seconds taken."""
        t0 = time.monotonic()
        k = 0
        while not until():
            if time.monotonic() - t0 > limit_s:
                raise AssertionError(f"no {what} within {limit_s} s of goals at 2 Hz; last status "
                                     f"{probe.levels()[-2:]}\n{node.output()[-3000:]}")
            probe.goal((goal[0] + 0.3 * (k % 2), goal[1]))
            k += 1
            end = time.monotonic() + 0.5
            while time.monotonic() < end and not until():  # the next goal 0.5 s later, unless the plan is in
                probe.spin()
        return time.monotonic() - t0

    def ready() -> list[dict]:
        return [vals for lv, m, vals in probe.levels() if m.startswith("plan ready")]

    try:
        probe.send_world(OccupancyMap(grid, data), templates, node)
        probe.odom((30.5, 30.5))
        took_a = resend(goal_a, lambda: bool(ready()) and bool(probe.paths), "plan for goal A")
        solve_s = float(ready()[-1]["solve_seconds"])
        assert solve_s > 1.0, f"the premise: a solve longer than two re-send periods, measured {solve_s:.2f} s"
        assert len(probe.paths) == 1, "one plan (one path) for one goal, however often it was sent"
        pts, _ = path_from_msg(probe.paths[-1])
        assert np.linalg.norm(pts[-1, :2] - goal_a) <= 1.5
        # a different goal, also at 2 Hz: it supersedes (one more plan, to B), then nothing more
        took_b = resend(goal_b, lambda: len(probe.paths) > 1, "plan for goal B")
        pts, _ = path_from_msg(probe.paths[-1])
        assert np.linalg.norm(pts[-1, :2] - goal_b) <= 1.5
        for _ in range(40):  # 2 s more of re-sent goals: no new solve
            probe.goal(goal_b)
            probe.spin()
        assert len(probe.paths) == 2
        print(f"solve {solve_s:.2f} s; plan A {took_a:.1f} s, plan B {took_b:.1f} s after the first goal")
    finally:
        probe.close()
        node.stop()
