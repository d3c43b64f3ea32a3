"""End to end: every scenario flown by hpf-mission, one of them with each node a process from the colcon install.

Each run goes over real DDS (unique domain, localhost discovery), on sim time faster
than real time. Asserted: the vehicle reaches the target without collision, every
control stays inside its bounds, the summary and the figures are written, and the
rosbag2 bag is readable with every topic of the run in it. A second run replays the
first run's forecast from its bag and must produce the same plan. The other scenarios fly in one process (the
same nodes on one executor, the lockstep's determinism is the same: tests/test_mission_lockstep.py), which
takes half the wall time; --processes is also flown by the lockstep, fault and cross-host tests.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from ros_harness import ros_env, sourced_env

# two_templates_time_optimal (time-aware breakaway, time-optimal utility) is no longer flown here: the suite's time
# went to the two optimal-mode flights, which cover the same templates and policies (its core is in
# test_breakaway_core and test_arrival)
SCENARIOS = ["ccw_vortex", "cw_vortex", "random_field", "two_templates", "climb_3d", "double_gyre",
             "two_templates_optimal", "turning_wind"]
#: flown with each node a process (the others in one process): the breakaway switch between two policies across
#: processes; ccw_vortex flies as processes in the lockstep test, the fault tests and the cross-host test
AS_PROCESSES = ("two_templates",)
#: Flown arrival against the take-off plan's, both from the plan's start (issue: within 5 %)
ARRIVAL_TOLERANCE = 0.05
FIGURES = ["trajectory_drift.png", "policy.png", "potential.png", "utility.png", "drift_along_trajectory.png",
           "stitched_path.png", "dynamic_vs_kinematic.png", "controls.png"]
TOPICS = ["/map", "/drift/templates", "/goal_pose", "/uav/odom", "/uav/cmd", "/uav/trajectory", "/clock",
          "/hpf/guidance", "/hpf/path", "/hpf/breakaway_points", "/hpf/status", "/hpf/markers"]

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def _mission(install: Path, domain: int, out: Path, *args: str,
             processes: bool = True) -> tuple[subprocess.CompletedProcess, dict]:
    env = sourced_env(install, ros_env(domain))
    proc = subprocess.run(["hpf-mission", *(["--processes"] if processes else []), "--out", str(out),
                           "--wall-timeout", "400", *args],
                          env=env, capture_output=True, text=True, timeout=480)
    summary_path = out / "summary.json"
    assert summary_path.is_file(), f"no summary.json\n{proc.stderr[-3000:]}"
    return proc, json.loads(summary_path.read_text())


def _first_path(bag: Path) -> np.ndarray:
    from drift_forecast.bags import read_bag
    from nav_msgs.msg import Path as PathMsg
    from rclpy.serialization import deserialize_message

    for m in read_bag(bag, topics=["/hpf/path"]):
        msg = deserialize_message(m.data, PathMsg)
        return np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses])
    raise AssertionError(f"no /hpf/path in {bag}")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_scenario_flies_to_target(scenario: str, colcon_install: Path, ros_domain: int, tmp_path: Path) -> None:
    from drift_forecast.bags import bag_summary

    out = tmp_path / scenario
    proc, summary = _mission(colcon_install, ros_domain, out, "--scenario", scenario,
                             processes=scenario in AS_PROCESSES)
    assert proc.returncode == 0, f"{summary.get('outcome')}\n{proc.stderr[-3000:]}"
    assert summary["reached"] is True and summary["outcome"] == "reached"
    assert summary["final_distance_to_goal_m"] <= 25.0
    assert summary["min_clearance_m"] > 0.0  # never inside an obstacle cell
    # the scenarios plan with a 30 m clearance margin (inflation_radius_m): a turn's overshoot stays inside it
    # (24 runs of the six scenarios flew 21.6-56.9 m clear; without the margin 1.6-21 m, and now and then a hit)
    assert summary["min_clearance_m"] >= 10.0, summary["min_clearance_m"]
    assert summary["all_controls_within_bounds"] is True
    for name, c in summary["controls"].items():
        assert c["lower_bound"] <= c["min"] and c["max"] <= c["upper_bound"], name
    assert summary["planner_solve_seconds"], "no planner status with solve time"
    for fig in FIGURES:
        assert (out / fig).stat().st_size > 10_000, fig
    info = bag_summary(out / "bag")
    for topic in TOPICS:
        assert info.topics.get(topic) and info.topics[topic].count > 0, f"{topic} missing from the bag"
    assert "[mission] flying" in proc.stderr and "to go" in proc.stderr  # progress while it runs
    if scenario.startswith("two_templates"):
        assert summary["templates"] == 2
    if scenario == "turning_wind":
        assert summary["templates"] == 3
    if scenario == "two_templates":
        # time-aware: the start policy is the one that ARRIVES first (the ccw one at once: 123.5 s planned), not the
        # lowest U (the cw one after a 40 s wait: 123.9 s); the ccw window ends at 40 s and the plan goes on on cw
        assert summary["policies_flown"] == [0, 1] and summary["breakaway_switches"] == 1
        assert summary["offline_plan"]["wait_s"] == 0.0
        # the report's stitched figure is the plan the vehicle was given (the same pipeline, the same inputs)
        assert summary["offline_plan_max_deviation_m"] < 0.5, summary["offline_plan_max_deviation_m"]
    if scenario in ("two_templates_optimal", "turning_wind"):
        # breakaway_mode optimal: one window policy per template flown, in order, no wait; the vehicle arrives when
        # the take-off plan said (flown through the same time-varying wind at the cruise airspeed), and the
        # report's stitched figure is that plan, recomputed through the same pipeline
        n = summary["templates"]
        assert summary["policies_flown"] == list(range(n)) and summary["breakaway_switches"] == n - 1
        planned, flown = summary["planned_arrival_s"], summary["flown_arrival_s"]
        assert abs(flown - planned) <= ARRIVAL_TOLERANCE * planned, (flown, planned)
        assert summary["offline_plan"]["wait_s"] == 0.0
        assert summary["offline_plan_max_deviation_m"] < 0.5, summary["offline_plan_max_deviation_m"]
    if scenario != "climb_3d":  # cruise at 100 m: the altitude hold keeps it through turns and template switches
        # (runs: within 3.1 m; 141.6 m when the simulator's wind switched templates late, the launcher's time
        # missing from its simulated time, and the controller fought the wrong wind for 7 s)
        assert 90.0 < summary["min_altitude_m"] and summary["max_altitude_m"] < 110.0, (
            summary["min_altitude_m"], summary["max_altitude_m"])
    if scenario == "climb_3d":
        assert abs(summary["final_altitude_m"] - 120.0) < 10.0
        assert summary["max_altitude_m"] < 135.0


def test_replay_from_bag_gives_the_same_plan(colcon_install: Path, ros_domain: int, tmp_path: Path) -> None:
    first, s1 = _mission(colcon_install, ros_domain, tmp_path / "live", "--scenario", "ccw_vortex",
                         "--time-limit", "5", "--no-figures", processes=False)
    assert s1["templates"] == 1, first.stderr[-2000:]
    replay, s2 = _mission(colcon_install, ros_domain, tmp_path / "replay", "--scenario", "ccw_vortex",
                          "--time-limit", "5", "--no-figures", "--forecast", f"bag:{tmp_path / 'live' / 'bag'}",
                          processes=False)
    assert s2["templates"] == 1, replay.stderr[-2000:]
    p1, p2 = _first_path(tmp_path / "live" / "bag"), _first_path(tmp_path / "replay" / "bag")
    assert p1.shape == p2.shape
    # identical inputs; the iterative solves agree far below a cell (5 m): 1 cm
    np.testing.assert_allclose(p1, p2, atol=0.01)
