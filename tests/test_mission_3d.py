"""End to end in 3-D (issue 22): hpf-mission flies ``ridge_shear`` over real DDS.

map_node publishes the ridge's voxels on ``map_3d``, forecast_node the 3-D sheared westerly, planner_node plans with
``dimensions 3``, the controller follows the 3-D guidance climb-limited and the simulator flies over the terrain (a
ground voxel would be a ``ground`` crash that ends the flight). Asserted: reached; from the bag's odometry, every
sample above the terrain height of the column it is over (the terrain read from the scenario's own file, not from
the report); the summary says the same (no sample at or below the ground, a clearance > 0); every control inside its
bounds; the 3-D figures written. Free-running (the 3-D planner has no lockstep acknowledgement yet).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_mission_e2e import _mission

pytestmark = [pytest.mark.dds, pytest.mark.slow]

FIGURES_3D = ["trajectory_3d.png", "altitude_profile.png", "trajectory_drift.png", "drift_along_trajectory.png",
              "controls.png"]
TERRAIN = Path(__file__).resolve().parents[1] / "src" / "drift_forecast" / "config" / "maps" / "terrain"


def test_ridge_shear_flies_over_the_terrain(colcon_install: Path, ros_domain: int, tmp_path: Path) -> None:
    from drift_forecast.bags import bag_summary
    from drift_forecast.terrain import load_terrain
    from hpf_bringup.ros_report import odometry_track

    out = tmp_path / "ridge_shear"
    # each node a process: free-running at the scenario's real_time_factor 2 (in one process it would fly at real
    # time), and the 3-D topics cross processes
    proc, summary = _mission(colcon_install, ros_domain, out, "--scenario", "ridge_shear", processes=True)
    assert proc.returncode == 0, f"{summary.get('outcome')}\n{proc.stderr[-3000:]}"
    assert summary["reached"] is True and summary["outcome"] == "reached"
    assert summary["final_distance_to_goal_m"] <= 25.0
    # the vehicle's own track against the terrain: above the ground at every odometry sample
    vm = load_terrain(TERRAIN / "ridge.yaml")
    track = odometry_track(out / "bag")
    assert len(track) > 500
    xy = track[:, 1:3]
    cell = np.clip(((xy - np.asarray(vm.grid.origin[:2])) // np.asarray(vm.grid.spacing_m[:2])).astype(int), 0,
                   np.asarray(vm.grid.shape[:0:-1]) - 1)
    height = track[:, 3] - vm.ground_m[cell[:, 1], cell[:, 0]]
    assert height.min() > 0.0, height.min()
    # it crossed the ridge (the crest line x = 480 m) and climbed over it
    assert track[:, 1].min() < 400.0 < 560.0 < track[:, 1].max()
    assert summary["samples_at_or_below_ground"] == 0
    assert summary["min_height_above_ground_m"] > 0.0 and summary["min_clearance_m"] > 0.0
    assert summary["max_altitude_m"] > summary["min_altitude_m"] + 20.0  # a 3-D flight: it climbed
    assert summary["all_controls_within_bounds"] is True
    for name, c in summary["controls"].items():
        assert c["lower_bound"] <= c["min"] and c["max"] <= c["upper_bound"], name
    for fig in FIGURES_3D:
        assert (out / fig).stat().st_size > 10_000, fig
    info = bag_summary(out / "bag")
    for topic in ("/map_3d", "/hpf/guidance", "/uav/odom", "/uav/cmd"):
        assert info.topics.get(topic) and info.topics[topic].count > 0, f"{topic} missing from the bag"
