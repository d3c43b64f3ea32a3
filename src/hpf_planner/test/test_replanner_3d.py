"""planner_node's 3-D core without ROS: voxels, templates, goal and start with z -> plan_3d -> outputs.

:class:`Replanner3D` is driven as the node drives it, with the requests solved in the test's thread
(``solve_pending``) and every output recorded. The terrain: 24 x 24 columns of 5 m, 8 layers of 10 m, the bottom
layer ground and a ridge of 50 m across the whole map, so every path climbs over it. Several templates (the
breakaway plan, cubic voxels): a flat corridor of 10 m voxels, a tailwind until T1, then a headwind.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import VoxelMap, Workspace
from hpf_planner.navigation import segments_clear
from hpf_planner.plan_3d import drift_over_terrain, plan_3d
from hpf_planner.planner_params import PlannerConfig, default_values
from hpf_planner.replanner_3d import Replanner3D

if TYPE_CHECKING:
    from conftest import Recorder  # the shared test double (this folder's conftest.py)

GRID = GridSpec((0.0, 0.0, 0.0), (5.0, 5.0, 10.0), (8, 24, 24))
COLUMNS = GridSpec.square((0.0, 0.0), 5.0, (24, 24))
START, GOAL = np.array([12.5, 60.0, 25.0]), np.array([107.5, 62.5, 25.0])
RIDGE_TOP_M = 50.0


def _ridge() -> VoxelMap:
    occ = np.zeros(GRID.shape, dtype=bool)
    occ[0] = True
    occ[:5, :, 10:14] = True  # x = 50..70 m, up to 50 m
    return VoxelMap.from_occupied(GRID, occ)


def _headwind(valid_from_s: float = 0.0) -> DriftTemplate:
    return DriftTemplate.from_uv(COLUMNS, np.full(COLUMNS.shape, -4.0), np.full(COLUMNS.shape, 1.0),
                                 valid_from_s=valid_from_s, name="headwind")


def _config(**overrides: object) -> PlannerConfig:
    values = {**default_values(), "dimensions": 3, "max_iterations": 40, "tolerance": 1e-4,
              "cruise_airspeed_mps": 12.0, "target_radius_m": 6.0, "start_m": list(START)}
    values.update(overrides)
    return PlannerConfig.from_values(values)


@pytest.fixture
def make(recorder: type[Recorder]):
    cores: list[Replanner3D] = []

    def _make(clock=lambda: 3.0, **overrides: object) -> tuple[Replanner3D, Recorder]:
        rec = recorder()
        core = Replanner3D(_config(**overrides), rec, clock=clock)
        cores.append(core)
        return core, rec

    yield _make
    for core in cores:
        core.close()


def _planned(core: Replanner3D, rec: Recorder, *templates: DriftTemplate) -> None:
    core.on_map_3d(_ridge())
    for t in templates:
        core.on_template(t, decode_start=0.0)
    core.on_goal(GOAL, "map")
    assert core.solve_pending()
    level, message, _ = rec.last_status()
    assert level == "OK" and message.startswith("plan ready"), message


def test_the_plan_flies_over_the_ridge_in_free_voxels(make) -> None:
    core, rec = make()
    _planned(core, rec, _headwind())
    (_, field, stamp), = rec.of("guidance")
    assert field.grid == GRID and field.direction.shape == (3, *GRID.shape) and stamp == 3.0
    norm = np.linalg.norm(field.direction, axis=0)
    assert np.all(norm[_ridge().occupied] == 0.0)
    assert np.mean(np.abs(norm[~_ridge().occupied] - 1.0) < 1e-6) > 0.99
    (_, pts, times), = rec.of("path")
    assert pts.shape[1] == 3 and np.allclose(pts[0], START)
    assert np.linalg.norm(pts[-1] - GOAL) <= 6.0 + 1e-9, "ends within target_radius_m"
    ws = Workspace(GRID, _ridge().occupied)
    assert np.all(segments_clear(ws, pts[:-1], pts[1:])), "no leg enters or cuts an occupied voxel"
    over = (pts[:, 0] > 50.0) & (pts[:, 0] < 70.0)
    assert np.all(pts[over, 2] > RIDGE_TOP_M), "over the ridge above its voxels"
    assert np.all(np.diff(times) >= 0) and times[0] == 3.0
    assert rec.of("breaks")[-1][1].shape == (0, 3)
    _, _, values = rec.last_status()
    assert values["dimensions"] == 3 and values["plan_up_to_date"] and values["policies"] == 1
    assert values["flight_time_s"] == pytest.approx(times[-1] - times[0])
    assert values["min_height_above_ground_m"] > 0


def test_the_plan_is_hpf_plans(make) -> None:
    """The node's 3-D plan is ``hpf-plan --dimensions 3``'s: the 2-D template grown by the power law, plan_3d."""
    core, rec = make()
    _planned(core, rec, _headwind())
    vm = _ridge()
    drift = drift_over_terrain(_headwind(), GRID, vm.ground_m)
    assert drift.grid == GRID and np.all(drift.components[:, 0] == 0.0), "no wind in the ground"
    assert np.all(np.abs(drift.components[0, 7]) > 4.0), "stronger than at 10 m aloft"
    cfg = core.config
    ref = plan_3d(Workspace(GRID, vm.occupied), drift, START, GOAL, ground_m=vm.ground_m, options=cfg.solver,
                  airspeed_mps=12.0, target_radius_m=6.0)
    np.testing.assert_array_equal(rec.of("path")[-1][1], ref.path.points)


def test_the_climb_limit_is_plan_3ds(make) -> None:
    """``max_flight_path_angle_rad`` and ``climb_slope_envelope`` reach ``plan_3d``; a start below the slope envelope
    is one ERROR and the last plan stays (the margin on these 5 m x 10 m voxels: refused, below)."""
    core, rec = make(max_flight_path_angle_rad=0.26, climb_slope_envelope=False)
    _planned(core, rec, _headwind())
    vm = _ridge()
    drift = drift_over_terrain(_headwind(), GRID, vm.ground_m)
    ws = Workspace(GRID, vm.occupied)
    kw = {"ground_m": vm.ground_m, "options": core.config.solver, "airspeed_mps": 12.0, "target_radius_m": 6.0}
    ref = plan_3d(ws, drift, START, GOAL, max_flight_path_angle_rad=0.26, slope_envelope=False, **kw)
    np.testing.assert_array_equal(rec.of("path")[-1][1], ref.path.points)
    assert not np.array_equal(ref.path.points, plan_3d(ws, drift, START, GOAL, **kw).path.points)
    values = rec.last_status()[2]
    assert values["steepest_flight_path_angle_deg"] == pytest.approx(ref.to_json()["steepest_flight_path_angle_deg"])
    # with the envelope the 40 m ridge covers the start (it widens the ridge by 40 m / tan 0.26 = 150 m each side)
    core.config = _config(max_flight_path_angle_rad=0.26)
    core.replan("parameters changed")
    assert core.solve_pending()
    level, message, _ = rec.last_status()
    assert level == "ERROR" and "planning failed" in message and "slope envelope" in message, message
    assert len(rec.of("path")) == 1 and core.plan is not None


def test_waits_for_the_map_and_keeps_an_early_goal(make) -> None:
    core, rec = make()
    core.on_goal(GOAL, "map")
    level, message, _ = rec.last_status()
    assert level == "WARN" and "map_3d" in message and "goal kept" in message
    assert core.pending is None
    core.on_map_3d(_ridge())
    assert core.pending == "new 3-D map" and core.solve_pending()
    assert rec.of("path"), "the goal sent before the map is planned to"


def test_odometry_is_the_start_once_the_vehicle_reports(make) -> None:
    core, rec = make(start_m=[])
    core.on_map_3d(_ridge())
    core.on_goal(GOAL, "map")
    assert rec.last_status()[0] == "WARN" and "uav/odom" in rec.last_status()[1]
    core.on_odometry(np.array([17.5, 30.0, 35.0]), 1.0, "map")
    assert core.solve_pending()
    assert np.allclose(rec.of("path")[-1][1][0], (17.5, 30.0, 35.0))
    with pytest.raises(ValueError, match="frame 'odom'"):
        core.on_odometry(np.array([17.5, 30.0, 35.0]), 1.0, "odom")


@pytest.mark.parametrize(("overrides", "pattern"), [
    ({"planning_resolution_m": 10.0}, "planning_resolution_m"),
], ids=["resolution"])
def test_what_3d_does_not_do_yet_is_one_error_and_the_plan_stays(make, overrides: dict, pattern: str) -> None:
    core, rec = make()
    _planned(core, rec, _headwind())
    n = len(rec.of("guidance"))
    core.config = _config(**overrides)
    core.replan("parameters changed")
    level, message, values = rec.last_status()
    assert level == "ERROR" and pattern in message and "keeping the last plan" in message
    assert values["last_error"] == message and core.pending is None
    assert len(rec.of("guidance")) == n and core.plan is not None


def test_lockstep_ticks_are_acknowledged_and_a_tick_owes_the_plan_being_made(make) -> None:
    """The deterministic lockstep in 3-D: a tick that comes while the plan is made is acknowledged once it is out.

    Until then no acknowledgement (the simulator's clock stands still); afterwards one a TICK_PERIOD_S of stamps,
    with the digest of the guidance on the wire; a re-sent stamp gets the same acknowledgement again.
    """
    from hpf_planner.lockstep import TICK_PERIOD_S, lockstep_from_values

    core, rec = make(lockstep=True)
    core.on_template(_headwind(), decode_start=0.0)
    core.on_map_3d(_ridge())
    core.on_goal(GOAL, "map")  # a request waits for the worker
    acks = lambda: [lockstep_from_values(e[3]) for e in rec.of("status") if lockstep_from_values(e[3])]  # noqa: E731
    core.on_odometry(START, 0.0, "map")  # the first tick: it owes the plan being made
    assert acks() == [] and core.now() == 0.0
    assert core.solve_pending()
    digest = f"digest-{len(rec.of('guidance'))}"  # the guidance on the wire
    assert rec.of("guidance") and acks()[-1] == (0.0, TICK_PERIOD_S, digest, 1)
    core.on_odometry(START, 0.04, "map")  # between ticks: no new acknowledgement
    assert sorted(set(acks())) == [(0.0, TICK_PERIOD_S, digest, 1)]
    core.on_odometry(START + [1.0, 0.0, 0.0], TICK_PERIOD_S, "map")  # the next tick: acknowledged at once
    assert acks()[-1] == (TICK_PERIOD_S, 2 * TICK_PERIOD_S, digest, 1)
    n = len(rec.of("status"))
    core.on_odometry(START + [1.0, 0.0, 0.0], TICK_PERIOD_S, "map")  # re-sent: the same acknowledgement again
    assert len(rec.of("status")) == n + 1 and acks()[-1] == acks()[-2] and core.now() == TICK_PERIOD_S


def test_several_templates_on_layers_of_another_thickness_are_refused(make) -> None:
    """The breakaway logic's cost-to-go maps need cubic voxels: on these 5 m x 10 m ones one ERROR, the plan stays."""
    core, rec = make()
    _planned(core, rec, _headwind())
    core.on_template(_headwind(60.0), decode_start=0.0)
    level, message, values = rec.last_status()
    assert level == "ERROR" and "several drift templates in 3-D need cubic voxels" in message
    assert values["templates_received"] == 2 and len(rec.of("path")) == 1 and core.pending is None


# ------------------------------------------------------------------ several templates: the breakaway plan in flight
CUBE = GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 10.0), (6, 8, 32))
CUBE_COLUMNS = GridSpec.square((0.0, 0.0), 10.0, (8, 32))
C_START, C_GOAL = np.array([25.0, 40.0, 25.0]), np.array([295.0, 40.0, 25.0])
T1 = 12.0


def _corridor() -> VoxelMap:
    occ = np.zeros(CUBE.shape, dtype=bool)
    occ[0] = True
    return VoxelMap.from_occupied(CUBE, occ)


def _east_then_west() -> list[DriftTemplate]:
    return [DriftTemplate.from_uv(CUBE_COLUMNS, np.full(CUBE_COLUMNS.shape, u), np.zeros(CUBE_COLUMNS.shape),
                                  valid_from_s=t, name=name) for u, t, name in ((4.0, 0.0, "east"), (-4.0, T1, "west"))]


def _planned_several(core: Replanner3D, rec: Recorder) -> None:
    core.on_map_3d(_corridor())
    for t in _east_then_west():
        core.on_template(t, decode_start=0.0)
    core.on_goal(C_GOAL, "map")
    assert core.solve_pending()
    level, message, _ = rec.last_status()
    assert level == "OK" and message.startswith("plan ready"), message


def test_several_templates_plan_through_the_breakaway_logic_and_publish_its_3d_points(make) -> None:
    """Every template planned (the refusal is gone): ``plan_3d``'s stitched plan, from the request's time, with its
    breakaway point (x, y, z) on ``hpf/breakaway_points`` and in the markers, and the status keys of 2-D."""
    core, rec = make(start_m=list(C_START), launch_radius_m=0.0)
    _planned_several(core, rec)
    vm = _corridor()
    cfg = core.config
    ref = plan_3d(Workspace(CUBE, vm.occupied), [drift_over_terrain(t, CUBE, vm.ground_m) for t in _east_then_west()],
                  C_START, C_GOAL, ground_m=vm.ground_m, options=cfg.solver, airspeed_mps=12.0, target_radius_m=6.0,
                  start_time_s=3.0, breakaway=cfg.breakaway)
    plan = ref.multi.plan
    (_, pts, times), = rec.of("path")
    np.testing.assert_array_equal(pts, plan.points)
    np.testing.assert_array_equal(times, plan.pass_times_s)
    assert times[0] == 3.0 and [s.template for s in plan.segments] == [0, 1]
    (_, breaks, _), = rec.of("breaks")
    assert breaks.shape == (1, 3) and np.array_equal(breaks, plan.breakaway_points)
    assert times[plan.breakaway_indices[0]] >= T1 > times[plan.breakaway_indices[0] - 1]
    (_, field, stamp), = rec.of("guidance")
    assert stamp == 3.0 and np.array_equal(field.direction, ref.policy_guidance[0].direction)
    values = rec.last_status()[2]
    assert values["policies"] == 2 and values["breakaway_points"] == 1 and values["templates"] == 2
    assert values["active_template"] == 0 and values["active_segment"] == 0 and values["plan_up_to_date"]
    assert values["breakaway_mode"] == "time-aware"
    assert values["arrival_time_s"] == pytest.approx(plan.arrival_time_s)


def test_passing_the_breakaway_point_switches_the_policy_and_a_window_change_replans(make) -> None:
    """In flight, as in 2-D (PlanTracker): odometry before the breakaway point keeps policy 0; past it the
    next policy's guidance goes out (stamped now), the status names template 1; the clock crossing T1 re-plans
    from the vehicle, and that plan starts on the headwind policy (the tailwind's window is over)."""
    now = [3.0]
    core, rec = make(clock=lambda: now[0], start_m=list(C_START), launch_radius_m=0.0)
    _planned_several(core, rec)
    result = core.plan
    plan = result.multi.plan
    b = plan.breakaway_indices[0]
    core.on_odometry(plan.points[b // 2], 6.0, "map")
    core.on_timer()
    assert len(rec.of("guidance")) == 1 and core.segment == 0
    now[0] = 11.0
    core.on_odometry(plan.points[b + 3], 11.0, "map")  # ahead of its pass times: still in template 0's window
    core.on_timer()
    (_, _, _), (_, field, stamp) = rec.of("guidance")
    assert core.segment == 1 and stamp == 11.0
    assert np.array_equal(field.direction, result.policy_guidance[1].direction)
    values = rec.last_status()[2]
    assert values["active_template"] == 1 and values["active_segment"] == 1
    assert core.pending is None
    now[0] = T1 + 0.5
    core.on_timer()  # template 1's window began: re-stitched from the vehicle
    assert core.pending == "template window 1 began"
    assert core.solve_pending()
    assert rec.last_status()[0] == "OK"
    replanned = core.plan.multi.plan
    assert [s.template for s in replanned.segments] == [1] and np.allclose(replanned.points[0], plan.points[b + 3])
    assert rec.of("guidance")[-1][2] == T1 + 0.5 and rec.of("breaks")[-1][1].shape == (0, 3)


def test_a_goal_or_start_in_the_terrain_is_an_error(make) -> None:
    core, rec = make()
    _planned(core, rec, _headwind())
    core.on_goal(np.array([60.0, 60.0, 25.0]), "map")
    level, message, _ = rec.last_status()
    assert level == "ERROR" and "goal" in message and "inside an obstacle" in message and core.pending is None
    core.on_odometry(np.array([60.0, 30.0, 15.0]), 2.0, "map")  # the vehicle reports from inside the ridge
    core.replan("vehicle moved")
    assert core.solve_pending()
    level, message, _ = rec.last_status()
    assert level == "ERROR" and "planning failed" in message and "start" in message
    assert len(rec.of("path")) == 1 and core.plan is not None


def test_a_newer_request_supersedes_the_pending_one(make) -> None:
    core, rec = make()
    core.on_map_3d(_ridge())
    core.on_goal(GOAL, "map")
    core.on_goal(np.array([107.5, 20.0, 45.0]), "map")
    assert core.solve_pending() and not core.solve_pending()
    assert len(rec.of("path")) == 1
    assert np.linalg.norm(rec.of("path")[-1][1][-1] - (107.5, 20.0, 45.0)) <= 6.0 + 1e-9


def test_start_m_has_three_coordinates_in_3d() -> None:
    with pytest.raises(ValueError, match=r"start_m must be \[\] or \[x, y, z\] with dimensions 3"):
        _config(start_m=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"\[x, y\] with dimensions 2"):
        _config(dimensions=2, start_m=[1.0, 2.0, 3.0])


def test_the_3d_core_imports_without_ros(imports_without_ros) -> None:
    imports_without_ros("hpf_planner.replanner_3d", "hpf_planner.plan_3d")
