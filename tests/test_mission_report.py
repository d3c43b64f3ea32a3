"""The mission report's planned numbers and policy switches, from a hand-made record of real ROS messages.

No DDS: the record holds the messages as the supervisor would have received them. Before the forecast
the planner plans once on still air (template 1 active in that plan's status: never flown). The flight
takes off at 5 s on a plan that stays on template 0 to a breakaway point, waits there for the window of
template 1 (20 s) and goes on under it; at 20 s the planner re-plans from the vehicle on template 1. The
summary must describe the plan the vehicle took off on, not the re-plan, and count the switch the planner
made after the take-off, not the policies of plans before it.
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def record_and_scenario():
    from drift_forecast.codec import occupancy_to_msg, template_to_msg
    from hpf_bringup.report import MissionRecord
    from hpf_bringup.scenario import load_scenario
    from hpf_common.grid import GridSpec
    from hpf_common.template import DriftTemplate
    from hpf_common.workspace import OccupancyMap
    from hpf_controller.codec import odometry_to_msg
    from hpf_controller.state import VehicleOdometry, attitude_quaternion

    from hpf_planner import codec

    grid = GridSpec.square((0.0, 0.0), 10.0, (40, 40))
    east = np.zeros((2, *grid.shape))
    east[0] = 5.0  # template 1: 5 m/s toward +x
    rec = MissionRecord()
    rec.add("/map", "nav_msgs/msg/OccupancyGrid", occupancy_to_msg(OccupancyMap(grid, np.zeros(grid.shape))), 0.0)
    rec.add("/drift/templates", "sensor_msgs/msg/PointCloud2",
            template_to_msg(DriftTemplate.zeros(grid, valid_from_s=0.0)), 0.0)
    rec.add("/drift/templates", "sensor_msgs/msg/PointCloud2",
            template_to_msg(DriftTemplate(grid, east, valid_from_s=20.0)), 0.0)
    # a plan before the forecast (rx 0.5 s), never flown
    still = np.array([[50.0, 50.0], [50.0, 350.0]])
    rec.add("/hpf/path", "nav_msgs/msg/Path", codec.path_to_msg(still, np.array([0.0, 20.0])), 0.5)
    # take-off plan (rx 1 s): (50, 50) -> (200, 50) on template 0 in 10 s, a wait there until the window at 20 s,
    # then east to (350, 50) on template 1 with the 5 m/s tailwind: 7.5 s. As the planner stamps a wait, the
    # breakaway point carries its arrival time (10 s) and the next point the time after the wait
    first = np.array([[50.0, 50.0], [200.0, 50.0], [350.0, 50.0]])
    rec.add("/hpf/path", "nav_msgs/msg/Path", codec.path_to_msg(first, np.array([0.0, 10.0, 27.5])), 1.0)
    rec.add("/hpf/breakaway_points", "geometry_msgs/msg/PoseArray", codec.poses_to_msg(first[1:2]), 1.0)
    # the re-plan at 20 s (after take-off): from the vehicle, on template 1 only, no breakaway point
    replan = np.array([[50.0, 50.0], [50.0, 300.0], [350.0, 50.0]])
    rec.add("/hpf/path", "nav_msgs/msg/Path", codec.path_to_msg(replan, np.array([20.0, 40.0, 60.0])), 20.0)
    rec.add("/hpf/breakaway_points", "geometry_msgs/msg/PoseArray", codec.poses_to_msg(np.zeros((0, 2))), 20.0)
    # every status repeats its plan's numbers (three plans: before the forecast, the take-off plan, the re-plan)
    for rx, active, inputs, solve in ((0.5, 1, "(0, 0, 1)", 0.05), (1.0, 0, "(1, 1, 1)", 0.1),
                                      (2.0, 0, "(1, 1, 1)", 0.1), (12.0, 1, "(1, 1, 1)", 0.1),
                                      (20.0, 1, "(1, 2, 1)", 0.2), (21.0, 1, "(1, 2, 1)", 0.2)):
        rec.add("/hpf/status", "diagnostic_msgs/msg/DiagnosticArray",
                codec.status_to_msg("OK", "plan ready", {"active_template": active, "solve_seconds": solve,
                                                         "inputs_version": inputs}, stamp_s=rx), rx)
    q = attitude_quaternion(0.0, 0.0, 0.0)
    for k in range(31):  # on the launcher until 5 s, then east at 15 m/s
        t = 0.5 * k
        x = 50.0 + 15.0 * max(t - 5.0, 0.0)
        odom = VehicleOdometry(t, np.array([x, 50.0, 100.0]), np.array([15.0, 0.0, 0.0]), q, np.zeros(3))
        rec.add("/uav/odom", "nav_msgs/msg/Odometry", odometry_to_msg(odom), t)
    return rec, load_scenario("two_templates")


def test_summary_describes_the_take_off_plan_and_counts_the_switch(record_and_scenario) -> None:
    from hpf_bringup.report import summarize
    from hpf_bringup.ros_report import decode_record

    rec, scenario = record_and_scenario
    data = decode_record(rec, scenario, "reached")
    np.testing.assert_allclose(data.planned_path[:, :2], [[50, 50], [200, 50], [350, 50]])
    assert data.breakaway_points.shape == (1, 3) and np.allclose(data.breakaway_points[0, :2], [200.0, 50.0])
    s = summarize(data, bounds={}, airspeed_mps=15.0, target_radius_m=25.0)
    assert s["planner_solve_seconds"] == [0.05, 0.1, 0.2]  # one entry a plan, not one a status message
    assert s["planned_path_length_m"] == pytest.approx(300.0)
    assert s["flight_time_s"] == pytest.approx(27.5)  # the planner's pass times (the wait in), not one wind
    assert s["planned_breakaway_points"] == 1
    assert s["breakaway_switches"] == 1 and s["policies_flown"] == [0, 1]  # not [1, 0, 1]: 0.5 s was not flown
    # cost U (eq. 2 + 3, K = 1) piecewise by pass time: the first leg in template 0, the leg after the wait (it
    # starts at a point stamped before the window, and is flown after it) in template 1
    from hpf_common.workspace import Workspace
    from hpf_planner.metrics import path_metrics

    ws = Workspace.empty(data.templates[0].grid)
    legs = [path_metrics(data.planned_path[k:k + 2, :2], data.templates[t], ws, airspeed_mps=15.0).cost_U
            for k, t in ((0, 0), (1, 1))]
    assert legs[0] != pytest.approx(legs[1])  # the same length in other winds: the split matters
    assert s["planned_cost_U"] == pytest.approx(legs[0] + legs[1])
    assert s["time_to_target_s"] == pytest.approx(10.0)  # from the take-off at 5 s to the last odometry at 15 s


def test_vehicle_and_report_agree_with_the_forecast_on_which_template_holds() -> None:
    """One rule (hpf_common.timeline.Forecast): the vehicle's WindModel and the report ask it, and agree.

    Three uniform templates stamped 10, 20 and 30 s (handed over out of order), asked before the first
    stamp (the FIRST template holds there: neither calm nor an error), at each stamp exactly (the new
    template), between stamps and after the last (the last holds for ever).
    """
    from hpf_bringup.report import MissionData, _cost_by_template, drift_along
    from hpf_common.grid import GridSpec
    from hpf_common.template import DriftTemplate
    from hpf_common.timeline import Forecast
    from hpf_common.workspace import Workspace
    from hpf_controller.simulation import WindModel
    from hpf_planner.metrics import path_metrics

    grid = GridSpec.square((0.0, 0.0), 10.0, (40, 40))
    winds = {10.0: 1.0, 20.0: 2.0, 30.0: -3.0}  # stamp: eastward wind, m/s
    templates = [DriftTemplate.from_uv(grid, np.full(grid.shape, u), np.zeros(grid.shape), valid_from_s=s)
                 for s, u in sorted(winds.items(), reverse=True)]
    forecast = Forecast(templates)
    times = np.array([-50.0, 0.0, 9.999, 10.0, 15.0, 19.999, 20.0, 25.0, 30.0, 30.001, 1e5])
    want = [0, 0, 0, 0, 0, 0, 1, 1, 2, 2, 2]
    assert [forecast.index_at(float(t)) for t in times] == want
    east = np.array([(1.0, 2.0, -3.0)[k] for k in want])  # the wind of the template that holds

    # the vehicle: the controller's forecast wind and the simulator's truth (no forecast error)
    wind = WindModel(templates)
    point = np.array([200.0, 200.0, 50.0])
    assert [wind.active_index(float(t)) for t in times] == want
    np.testing.assert_allclose([wind.forecast(float(t), point)[0] for t in times], east)
    np.testing.assert_allclose([wind.truth_xyz(float(t), *point)[0] for t in times], east)

    # the report: drift along the flight, and cost U with each leg in the template that holds at its end time
    ws = Workspace.empty(grid)
    data = MissionData(goal=np.zeros(3), workspace=ws, templates=templates)
    assert [t.valid_from_s for t in data.forecast] == [10.0, 20.0, 30.0]
    np.testing.assert_array_equal(data.forecast.indices_at(times), want)
    np.testing.assert_allclose(drift_along(data, np.tile(point[:2], (len(times), 1)), times), np.c_[east, 0 * east])
    leg = np.array([[100.0, 200.0], [300.0, 200.0]])
    for t, k in zip(times, want):
        expected = path_metrics(leg, forecast[k], ws, airspeed_mps=15.0).cost_U
        assert _cost_by_template(leg, np.array([t - 1.0, t]), data, 15.0) == pytest.approx(expected), t


def test_a_3d_missions_cost_u_is_eq_2_along_the_3d_path_in_the_3d_drift() -> None:
    """Eq. 2 + 3 (K = 1) in 3-D: a straight climb at 45 degrees in a pure updraft of 3 m/s has Fc = (1 - cos 45)/2
    along its 84.9 m, flown and planned (its horizontal cost, calm air, would be half of its 60 m ground track), and
    the same climb in a wind along it costs nothing."""
    from hpf_bringup.report import MissionData, summarize
    from hpf_common.grid import GridSpec
    from hpf_common.template import DriftTemplate
    from hpf_common.workspace import VoxelMap

    grid = GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 10.0), (12, 20, 20))
    voxels = VoxelMap(grid, np.zeros(grid.shape, dtype=bool), np.zeros(grid.shape[1:]))
    t = np.linspace(0.0, 8.0, 41)
    pos = np.stack([50.0 + 7.5 * t, np.full_like(t, 50.0), 20.0 + 7.5 * t], axis=1)  # to (110, 50, 80)
    length = float(np.linalg.norm(pos[-1] - pos[0]))
    for wind, fc in (((0.0, 0.0, 3.0), (1.0 - np.cos(np.pi / 4)) / 2.0), ((3.0, 0.0, 3.0), 0.0)):
        tpl = DriftTemplate(grid, np.stack([np.full(grid.shape, c) for c in wind]), valid_from_s=0.0)
        data = MissionData(goal=pos[-1].copy(), voxels=voxels, templates=[tpl], odom_t=t, odom_pos=pos,
                           planned_path=pos[::4].copy(), planned_times=t[::4].copy(), outcome="reached")
        s = summarize(data, bounds={}, airspeed_mps=15.0, target_radius_m=0.1)
        assert s["path_length_3d_m"] == pytest.approx(length)
        assert s["cost_U"] == pytest.approx(fc * length, abs=1e-6)
        assert s["planned_cost_U"] == pytest.approx(fc * length, abs=1e-6)
