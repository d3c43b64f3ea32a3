"""End to end in 3-D (issue 22): hpf-mission flies ``ridge_shear`` and ``urban_canyon`` over real DDS.

map_node publishes the voxels on ``map_3d``, forecast_node the scenario's 3-D wind, planner_node plans with
``dimensions 3`` (and the launch pursuit of the path near the start), the controller follows the 3-D guidance
climb-limited and the simulator flies over the terrain (a ground or building voxel would be a crash that ends the
flight). Each node a process, in the deterministic lockstep (the 3-D planner acknowledges its ticks as the 2-D one
does), and the 3-D topics cross processes; ``urban_canyon`` flies again in one process and must give the same
flight, sample for sample.

Both flights are checked by :func:`_check_3d_flight`: reached; from the bag's odometry, every sample inside the
voxels' box (floor to ceiling) and outside every occupied voxel with a clearance > 0 to the nearest one (the voxels
read from the scenario's own terrain file, not from the report); the summary says the same; every control inside
its bounds; the 3-D figures written; the 3-D topics in the bag.

- ``ridge_shear``: every sample above the terrain height of its column; it crossed the ridge and climbed.
- ``urban_canyon``: the route the planner chose is the street canyon (below the roofs beside it), not the roofs;
  the wind the vehicle felt (the bag's own template at its odometry) is the channelled one: along the canyon it
  blows along the street (east, where the wind aloft blows 20 degrees north of east) and stronger than in the
  sheltered street between the two towers, than beside the canyon at the same height, and weaker than aloft; the
  vehicle's ground speed less that wind is an airspeed in the controller's envelope (a simulator in calm air
  would give one below its floor).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_mission_e2e import _mission

pytestmark = [pytest.mark.dds, pytest.mark.slow]

FIGURES_3D = ["trajectory_3d.png", "altitude_profile.png", "trajectory_drift.png", "drift_along_trajectory.png",
              "controls.png"]
TOPICS_3D = ("/map_3d", "/drift/templates", "/hpf/guidance", "/uav/odom", "/uav/cmd")
TERRAIN = Path(__file__).resolve().parents[1] / "src" / "drift_forecast" / "config" / "maps" / "terrain"


def _voxel_clearance_m(vm, points: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """Distance of every point (n, 3) to the nearest occupied voxel box, m (0 inside one)."""
    grid = vm.grid
    lo = np.asarray(grid.origin) + np.argwhere(vm.occupied)[:, ::-1] * np.asarray(grid.spacing_m)
    hi = lo + np.asarray(grid.spacing_m)
    out = np.empty(len(points))
    for i in range(0, len(points), 256):
        p = points[i:i + 256, None, :]
        gap = np.maximum(0.0, np.maximum(lo[None] - p, p - hi[None]))
        out[i:i + 256] = np.sqrt((gap * gap).sum(axis=2)).min(axis=1)
    return out


def _check_3d_flight(colcon_install: Path, ros_domain: int, out: Path, scenario: str, terrain: str):  # noqa: ANN202
    """Fly ``scenario`` as processes and check what every 3-D mission must hold; (summary, voxels, track)."""
    from drift_forecast.bags import bag_summary
    from drift_forecast.terrain import load_terrain
    from hpf_bringup.ros_report import odometry_track

    proc, summary = _mission(colcon_install, ros_domain, out, "--scenario", scenario, processes=True)
    assert proc.returncode == 0, f"{summary.get('outcome')}\n{proc.stderr[-3000:]}"
    assert summary["reached"] is True and summary["outcome"] == "reached"
    assert summary["final_distance_to_goal_m"] <= 25.0
    vm = load_terrain(TERRAIN / terrain)
    track = odometry_track(out / "bag")
    assert len(track) > 500
    xyz = track[:, 1:4]
    lo, hi = np.asarray(vm.grid.origin), np.asarray(vm.grid.upper)
    assert np.all((xyz > lo) & (xyz < hi)), "left the voxels' box (floor, ceiling or the map's sides)"
    cell = vm.grid.cell_index(xyz)
    assert not vm.occupied[cell[:, 0], cell[:, 1], cell[:, 2]].any(), "a sample inside an occupied voxel"
    clearance = _voxel_clearance_m(vm, xyz)
    assert clearance.min() > 0.0, clearance.min()
    assert summary["samples_at_or_below_ground"] == 0
    assert summary["min_height_above_ground_m"] > 0.0 and summary["min_clearance_m"] > 0.0
    assert summary["all_controls_within_bounds"] is True
    for name, c in summary["controls"].items():
        assert c["lower_bound"] <= c["min"] and c["max"] <= c["upper_bound"], name
    for fig in FIGURES_3D:
        assert (out / fig).stat().st_size > 10_000, fig
    info = bag_summary(out / "bag")
    for topic in TOPICS_3D:
        assert info.topics.get(topic) and info.topics[topic].count > 0, f"{topic} missing from the bag"
    return summary, vm, track


def test_ridge_shear_flies_over_the_terrain(colcon_install: Path, ros_domain: int, tmp_path: Path) -> None:
    summary, vm, track = _check_3d_flight(colcon_install, ros_domain, tmp_path / "ridge_shear", "ridge_shear",
                                          "ridge.yaml")
    # the vehicle's own track against the terrain: above the ground at every odometry sample
    cell = vm.grid.cell_index(track[:, 1:4])
    height = track[:, 3] - vm.ground_m[cell[:, 1], cell[:, 2]]
    assert height.min() > 0.0, height.min()
    # it crossed the ridge (the crest line x = 480 m) and climbed over it
    assert track[:, 1].min() < 400.0 < 560.0 < track[:, 1].max()
    assert summary["max_altitude_m"] > summary["min_altitude_m"] + 20.0  # a 3-D flight: it climbed


def _bag_template(bag: Path):  # noqa: ANN202
    """The drift template the run's forecast published (the simulator's truth: the scenario has no forecast error)."""
    from drift_forecast.bags import read_bag
    from drift_forecast.codec import template_from_msg
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    for m in read_bag(bag, topics=["/drift/templates"]):
        return template_from_msg(deserialize_message(m.data, PointCloud2))
    raise AssertionError(f"no /drift/templates in {bag}")


def test_urban_canyon_flies_the_street_canyon_in_the_channelled_wind(colcon_install: Path, ros_domain: int,
                                                                     tmp_path: Path) -> None:
    out = tmp_path / "urban_canyon"
    summary, vm, track = _check_3d_flight(colcon_install, ros_domain, out, "urban_canyon", "urban.yaml")
    t, xyz = track[:, 0], track[:, 1:4]
    # the route: along the street canyon y = 300-340 m below the roofs beside it (60, 45, 30 m to the south; 30,
    # 60, 90 m to the north), then north between the two 90 m towers (x = 300-340 m); never over a roof
    canyon = (xyz[:, 0] > 60.0) & (xyz[:, 0] < 290.0)
    assert canyon.sum() > 200
    assert np.all((xyz[canyon, 1] > 300.0) & (xyz[canyon, 1] < 340.0)), "left the street canyon"
    assert xyz[canyon, 2].max() < 45.0, "over the roofs, not through the canyon"
    cell = vm.grid.cell_index(xyz)
    assert np.all(vm.ground_m[cell[:, 1], cell[:, 2]] == 0.0), "the track passed over a roof"
    towers = (xyz[:, 0] > 300.0) & (xyz[:, 0] < 345.0) & (xyz[:, 1] > 345.0) & (xyz[:, 1] < 395.0)
    assert towers.sum() > 50, "did not turn north between the towers"
    # the wind it felt: the truth template at every odometry sample
    tpl = _bag_template(out / "bag")
    wind = tpl.sample(xyz)
    along = wind[canyon]
    speed = np.hypot(along[:, 0], along[:, 1])
    assert speed.mean() > 3.5, speed.mean()
    heading = np.degrees(np.arctan2(along[:, 1].mean(), along[:, 0].mean()))
    aloft_pts = np.column_stack([xyz[canyon, :2], np.full(canyon.sum(), 105.0)])
    aloft = tpl.sample(aloft_pts)
    aloft_heading = np.degrees(np.arctan2(aloft[:, 1].mean(), aloft[:, 0].mean()))
    assert abs(heading) < 10.0 and 15.0 < aloft_heading < 25.0, (heading, aloft_heading)  # turned along the street
    assert np.hypot(aloft[:, 0], aloft[:, 1]).mean() > speed.mean() + 1.0  # growing with height above the roofs
    between = wind[towers]
    assert np.hypot(between[:, 0], between[:, 1]).mean() < 0.5 * speed.mean()  # sheltered by the west tower
    assert np.abs(between[:, 0]).mean() < 0.5 < between[:, 1].mean()  # blowing along that street, north
    for dy in (-60.0, 60.0):  # beside the canyon at the same height: over the lower roofs, or in the blocks
        beside = tpl.sample(xyz[canyon] + np.array([0.0, dy, 0.0]))
        assert np.hypot(beside[:, 0], beside[:, 1]).mean() < 0.5 * speed.mean(), dy
    # felt, from the odometry alone: ground velocity less that wind is an airspeed in the controller's envelope
    # (min_air_speed_mps 12 .. 1.5 x cruise); in calm air the canyon's ground speed would give one of about 11
    ground = np.gradient(xyz, t, axis=0)
    air = np.linalg.norm(ground[canyon] - along, axis=1)
    assert 11.5 < air.mean() < 14.0, air.mean()
    assert summary["max_altitude_m"] < 45.0
    # the lockstep's promise in 3-D: the same scenario in one process flies the same flight, sample for sample
    from hpf_bringup.ros_report import odometry_track

    proc, again = _mission(colcon_install, ros_domain, tmp_path / "urban_canyon_one_process", "--scenario",
                           "urban_canyon", "--no-figures", processes=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for key in ("time_to_target_s", "path_length_m", "min_clearance_m", "flown_time_s", "max_altitude_m"):
        assert again[key] == summary[key], key
    other = odometry_track(tmp_path / "urban_canyon_one_process" / "bag")
    # up to the outcome: the recorder may catch a sample more of one run after its end (as in the 2-D lockstep test)
    reached = int(np.argmax(np.linalg.norm(track[:, 1:3] - np.array([440.0, 420.0]), axis=1) <= 25.0))
    assert reached > 1000 and len(other) > reached and abs(len(other) - len(track)) <= 3
    np.testing.assert_allclose(other[:reached + 1], track[:reached + 1], rtol=0, atol=1e-9)
