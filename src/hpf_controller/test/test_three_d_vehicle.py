"""The vehicle side of 3-D planning (issue 22), ROS-free: 3-D guidance into the climb demand, terrain crashes.

- The controller follows a 3-D guidance direction: the fixed-wing climbs at the field's flight-path angle, never
  steeper than its limit (``max_flight_path_angle_rad``, ``max_climb_rate_mps``); the spherical model (eq. 22)
  flies the full 3-D direction; the controls stay inside their bounds at every step.
- :class:`FlightModes` passes the 3-D direction (``gz``) to the law; its failsafe loiter is fenced by the 3-D map's
  layer at the vehicle without a 2-D map.
- The simulator over a :class:`VoxelMap`: a ground voxel is a ``ground`` crash, an occupied voxel above the ground
  an ``obstacle``, both ending a closed-loop flight; the shipped ``ridge_shear`` terrain and wind are planned in
  3-D and flown to the goal, above the terrain everywhere.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.workspace import VoxelMap
from hpf_controller.control_law import ControllerConfig, HyperStateController, desired_velocity
from hpf_controller.flight_modes import FlightConfig, FlightModes
from hpf_controller.models import FixedWingModel, SphericalModel
from hpf_controller.simulation import SimulationConfig, Simulator, WindModel, ground_voxels, simulate_closed_loop
from hpf_controller.state import VehicleOdometry

TERRAIN = Path(__file__).resolve().parents[2] / "drift_forecast" / "config" / "maps" / "terrain"


def _uniform_field(direction: np.ndarray, shape: tuple[int, int, int] = (12, 24, 24),
                   spacing: tuple[float, float, float] = (50.0, 50.0, 50.0)) -> GuidanceField:
    grid = GridSpec((0.0, 0.0, 0.0), spacing, shape)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    return GuidanceField(grid, np.zeros(shape), np.broadcast_to(d[:, None, None, None], (3, *shape)).copy())


def _up(angle_deg: float, azimuth_deg: float = 0.0) -> np.ndarray:
    a, z = np.radians(angle_deg), np.radians(azimuth_deg)
    return np.array([np.cos(a) * np.cos(z), np.cos(a) * np.sin(z), np.sin(a)])


def _within(u: np.ndarray, model) -> bool:
    return bool(np.all(u >= model.lower) and np.all(u <= model.upper))


def test_desired_velocity_3d_is_climb_limited_for_the_fixed_wing_only():
    cfg = ControllerConfig(cruise_speed_mps=15.0, max_flight_path_angle_rad=np.radians(15.0), max_climb_rate_mps=4.5)
    v = desired_velocity(_up(10.0, 30.0), np.zeros(3), cfg)
    np.testing.assert_allclose(v, 15.0 * _up(10.0, 30.0), atol=1e-12)  # inside both limits: the direction as it is
    v = desired_velocity(_up(40.0), np.zeros(3), cfg)
    assert np.linalg.norm(v) == pytest.approx(15.0) and v[2] == pytest.approx(15.0 * np.sin(np.radians(15.0)))
    v = desired_velocity(_up(40.0), np.zeros(3), ControllerConfig(max_climb_rate_mps=2.0))
    assert v[2] == pytest.approx(2.0) and np.linalg.norm(v) == pytest.approx(15.0)  # the climb rate bounds too
    v = desired_velocity(_up(-60.0), np.zeros(3), cfg)
    assert v[2] == pytest.approx(-15.0 * np.sin(np.radians(15.0)))
    np.testing.assert_allclose(desired_velocity(_up(40.0), np.zeros(3), cfg, climb_limited=False),
                               15.0 * _up(40.0), atol=1e-12)  # the spherical model: the full 3-D direction
    # the target (zero guidance) keeps the heading, level; straight up keeps the heading and climbs at the limit
    np.testing.assert_allclose(desired_velocity(np.zeros(3), np.zeros(3), cfg, np.pi / 2), [0.0, 15.0, 0.0],
                               atol=1e-12)
    v = desired_velocity(np.array([0.0, 0.0, 1.0]), np.zeros(3), cfg, 0.0)
    assert v[1] == pytest.approx(0.0, abs=1e-12) and v[0] > 0 and v[2] == pytest.approx(15.0 * np.sin(np.radians(15.0)))
    # a 2-D direction keeps the altitude hold
    v = desired_velocity(np.array([1.0, 0.0]), np.array([0.0, 0.0, 40.0]), ControllerConfig(target_altitude_m=50.0))
    assert v[2] == pytest.approx(2.5)
    with pytest.raises(ValueError, match="max_flight_path_angle_rad"):
        ControllerConfig(max_flight_path_angle_rad=1.6)


@pytest.mark.parametrize("angle_deg, expected_deg", [(10.0, 10.0), (30.0, 15.0), (-5.0, -5.0)])
def test_fixed_wing_climbs_at_the_field_angle_up_to_its_limit(angle_deg, expected_deg):
    """A uniform 3-D field at angle_deg: the flight-path angle settles there (or at the 15-degree limit)."""
    limit = np.radians(15.0)
    ctl = HyperStateController(FixedWingModel(), ControllerConfig(max_climb_rate_mps=5.0,
                                                                  max_flight_path_angle_rad=limit))
    r = simulate_closed_loop(ctl, _uniform_field(_up(angle_deg)), (100.0, 600.0, 200.0), 0.0,
                             config=SimulationConfig(duration_s=40.0))
    assert r.status == "timeout" and not r.events
    gamma = np.degrees(r.lam[:, 1])
    assert abs(float(np.mean(gamma[len(gamma) // 2:])) - expected_deg) < 0.5
    # never steeper than the limit (a little overshoot of the inner loop at most), the climb rate inside its bound
    assert np.max(np.abs(gamma)) <= np.degrees(limit) + 0.5
    climb = np.diff(r.X[:, 2]) / np.diff(r.t)
    assert climb.max() <= 5.0 + 0.1 and climb.min() >= -5.0 - 0.1
    assert all(_within(u, ctl.model) for u in r.u)


def test_spherical_model_follows_a_3d_direction():
    model = SphericalModel()
    ctl = HyperStateController(model, ControllerConfig(cruise_speed_mps=5.0, target_altitude_m=None))
    direction = _up(25.0, 40.0)
    r = simulate_closed_loop(ctl, _uniform_field(direction), (200.0, 200.0, 100.0), 0.0,
                             config=SimulationConfig(duration_s=40.0), initial_airspeed_mps=5.0)
    step = r.X[-1] - r.X[len(r.X) // 2]
    np.testing.assert_allclose(step / np.linalg.norm(step), direction, atol=0.01)
    assert all(_within(u, model) for u in r.u)


def test_controls_stay_inside_their_bounds_in_random_3d_fields():
    rng = np.random.default_rng(7)
    for model in (FixedWingModel(), SphericalModel()):
        cruise = 15.0 if isinstance(model, FixedWingModel) else 5.0
        ctl = HyperStateController(model, ControllerConfig(cruise_speed_mps=cruise))
        shape = (6, 8, 8)
        dirs = rng.normal(size=(3, *shape))
        dirs /= np.linalg.norm(dirs, axis=0)
        field = GuidanceField(GridSpec((0.0, 0.0, 0.0), (100.0, 100.0, 50.0), shape), np.zeros(shape), dirs)
        wind = WindModel([])
        r = simulate_closed_loop(ctl, field, (400.0, 400.0, 150.0), 1.0, wind=wind,
                                 config=SimulationConfig(duration_s=20.0, stop_on_event=False),
                                 initial_airspeed_mps=cruise)
        assert all(_within(u, model) for u in r.u), type(model).__name__


def test_flight_modes_pass_the_vertical_guidance_and_fence_the_loiter_by_the_layer():
    ctl = HyperStateController(FixedWingModel(), ControllerConfig())
    core = FlightModes(ctl, FlightConfig(timeout_s=10.0))
    seen: list = []
    step_of = ctl.step

    def recording_step(*args):
        seen.append(step_of(*args))
        return seen[-1]

    ctl.step = recording_step  # type: ignore[method-assign]
    field = _uniform_field(_up(8.0))
    core.on_guidance(field, "g", 0.0, 0.0)
    odom = VehicleOdometry(stamp_s=0.0, position=np.array([100.0, 500.0, 150.0]), velocity=np.array([15.0, 0.0, 0.0]),
                           orientation_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), angular_velocity=np.zeros(3),
                           airspeed_mps=15.0)
    core.on_odometry(odom, 0.0)
    core.control(0.0, 0.0)
    assert core.mode == "tracking"
    # gz is the climb demand (8 degrees: 2.09 m/s), not the altitude hold (to 50 m: the 2.5 m/s sink limit)
    assert seen and seen[-1].v_des[2] == pytest.approx(15.0 * np.sin(np.radians(8.0)))
    # the 3-D map's layer at the vehicle's altitude is the loiter's fence without a 2-D map
    grid = GridSpec((0.0, 0.0, 0.0), (20.0, 20.0, 20.0), (12, 48, 48))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[:8, :, 20:28] = True  # a wall up to 160 m
    core.set_voxels(VoxelMap.from_occupied(grid, occ))
    fence = core._fence()
    assert fence is not None and fence.grid.ndim == 2 and fence.occupied[:, 20:28].all()
    high = VehicleOdometry(stamp_s=0.0, position=np.array([100.0, 500.0, 200.0]), velocity=np.array([15.0, 0.0, 0.0]),
                           orientation_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), angular_velocity=np.zeros(3))
    core.on_odometry(high, 0.0)
    fence = core._fence()
    assert fence is not None and not fence.occupied.any()  # above the wall


def _voxels() -> VoxelMap:
    """32 x 32 columns of 20 m, 8 layers of 20 m: a 60 m ridge at x = 300..400 m, a floating block above x = 500."""
    grid = GridSpec((0.0, 0.0, 0.0), (20.0, 20.0, 20.0), (8, 32, 32))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[0] = True  # the ground layer
    occ[:3, :, 15:20] = True  # ridge to 60 m
    occ[5:7, :, 25:28] = True  # 100..140 m, above free air: not ground
    ground = np.full((32, 32), 15.0)
    ground[:, 15:20] = 55.0
    return VoxelMap(grid, occ, ground)


def test_ground_voxels_are_the_bottom_run_and_below_the_ground_height():
    vm = _voxels()
    g = ground_voxels(vm)
    assert g[:3, :, 15:20].all() and g[0].all()
    assert not g[5:7, :, 25:28].any()
    assert not (g & ~vm.occupied).any()


@pytest.mark.parametrize("start, kind", [((250.0, 320.0, 50.0), "ground"), ((460.0, 320.0, 110.0), "obstacle")])
def test_simulator_over_terrain_reports_ground_and_obstacle(start, kind):
    """Level flight east: into the ridge's flank (ground) or into the floating block (obstacle)."""
    vm = _voxels()
    model = FixedWingModel()
    trim = model.trim(15.0)
    sim = Simulator(model, np.array(start), trim.lam, trim.u, terrain=vm)
    assert not sim.events
    sim.advance(10.0)
    assert [e.kind for e in sim.events][:1] == [kind], sim.events


def test_simulator_over_terrain_sink_and_edges():
    vm = _voxels()
    model = FixedWingModel()
    trim = model.trim(15.0)
    sim = Simulator(model, np.array([100.0, 320.0, 30.0]), trim.lam, trim.u, terrain=vm)
    sim.position[2] = 10.0  # into the ground layer
    sim.check_events()
    assert [e.kind for e in sim.events] == ["ground"]
    # the 2-D workspace is not used once the terrain is set; leaving the voxels' box is left_workspace
    sim2 = Simulator(model, np.array([620.0, 320.0, 150.0]), trim.lam, trim.u, terrain=vm)
    sim2.advance(2.0)
    assert [e.kind for e in sim2.events] == ["left_workspace"]


def test_closed_loop_flight_into_the_terrain_ends_with_ground():
    vm = _voxels()
    ctl = HyperStateController(FixedWingModel(), ControllerConfig())
    r = simulate_closed_loop(ctl, _uniform_field(_up(0.0), shape=(8, 32, 32), spacing=(20.0, 20.0, 20.0)),
                             (100.0, 320.0, 40.0), 0.0, terrain=vm, config=SimulationConfig(duration_s=60.0))
    assert r.status == "ground" and r.events[0].kind == "ground"
    assert 290.0 <= r.events[0].position[0] <= 310.0


def test_ridge_shear_planned_and_flown_in_3d_above_the_terrain():
    """The shipped ridge_shear terrain and wind: planned in 3-D, flown climb-limited to the goal, above the ground."""
    from drift_forecast.sources import load_drift
    from drift_forecast.terrain import load_terrain
    from hpf_common.workspace import Workspace
    from hpf_planner.plan_3d import plan_3d

    vm = load_terrain(TERRAIN / "ridge.yaml")
    (tpl,) = load_drift(str(TERRAIN / "ridge_shear_wind.npz"), vm.grid)
    start, goal = np.array([100.0, 480.0, 70.0]), np.array([860.0, 480.0, 130.0])
    plan = plan_3d(Workspace(vm.grid, vm.occupied), tpl, start, goal, ground_m=vm.ground_m, target_radius_m=25.0)
    assert plan.path.reached
    ctl = HyperStateController(FixedWingModel(), ControllerConfig(min_air_speed_mps=12.0))
    ahead = plan.path.points[5] - plan.path.points[0]
    heading = float(np.arctan2(ahead[1], ahead[0]))
    r = simulate_closed_loop(ctl, plan.guidance, tuple(start), heading, wind=WindModel([tpl]), terrain=vm,
                             config=SimulationConfig(duration_s=150.0, goal_xy=tuple(goal), goal_radius_m=25.0))
    assert r.status == "reached" and not r.events
    cell = np.clip((r.X[:, :2] // 20.0).astype(int), 0, 47)
    height = r.X[:, 2] - vm.ground_m[cell[:, 1], cell[:, 0]]
    assert height.min() > 5.0
    assert np.degrees(r.lam[:, 1]).max() <= 15.5
    assert all(_within(u, ctl.model) for u in r.u)
