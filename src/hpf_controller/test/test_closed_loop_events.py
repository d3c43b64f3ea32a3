"""The simulator's plant, wind and events: obstacle, workspace exit, ground, stall; template switching."""

import subprocess
import sys

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_controller.control_law import ControllerConfig, HyperStateController
from hpf_controller.models import FixedWingModel, FixedWingParams
from hpf_controller.simulation import (
    ForecastError,
    SimulationConfig,
    Simulator,
    WindModel,
    simulate_closed_loop,
)

GRID = GridSpec.square((0.0, 0.0), 10.0, (40, 40))


def _uniform_guidance(angle):
    d = np.stack([np.full(GRID.shape, np.cos(angle)), np.full(GRID.shape, np.sin(angle))])
    return GuidanceField(GRID, np.zeros(GRID.shape), d)


def _fly(model, config=None, *, angle=0.0, start=(50.0, 200.0, 50.0), ws=None, wind=None, duration=60.0):
    ctl = HyperStateController(model, config or ControllerConfig())
    return simulate_closed_loop(ctl, _uniform_guidance(angle), start, angle, wind=wind,
                                workspace=ws or Workspace.empty(GRID), config=SimulationConfig(duration_s=duration))


def test_entering_an_obstacle_ends_the_run_at_its_edge():
    occ = np.zeros(GRID.shape, bool)
    occ[15:25, 25:30] = True  # x in [250, 300), y in [150, 250)
    r = _fly(FixedWingModel(), ws=Workspace(GRID, occ))
    assert r.status == "obstacle"
    assert r.events[0].kind == "obstacle"
    assert 250.0 <= r.events[0].position[0] < 250.0 + 15.0 * 0.02 + 1e-6  # within one control step of the edge


def test_leaving_the_workspace_is_reported():
    r = _fly(FixedWingModel(), angle=np.pi / 2)
    assert r.status == "left_workspace"
    assert r.X[-1, 1] > GRID.upper[1] and r.X[-2, 1] <= GRID.upper[1] + 1.0


def test_ground_contact_is_reported():
    cfg = ControllerConfig(target_altitude_m=-20.0, max_climb_rate_mps=3.0)
    r = _fly(FixedWingModel(), cfg, start=(50.0, 200.0, 10.0))
    assert r.status == "ground"
    assert r.X[-1, 2] <= 0.0 < r.X[-2, 2] + 1e-9


def test_stall_when_the_nose_is_held_up_without_thrust():
    # zero thrust, full angle of attack: the aircraft zooms up and bleeds speed below the stall speed
    model = FixedWingModel()
    trim = model.trim(15.0)
    sim = Simulator(model, np.array([50.0, 200.0, 50.0]), trim.lam, trim.u)
    sim.set_controls(np.array([0.0, model.upper[1], 0.0]))
    events = sim.advance(20.0)
    kinds = [e.kind for e in events]
    assert "stall" in kinds
    stall = events[kinds.index("stall")]
    assert stall.position[2] > 50.0  # it climbed while slowing down
    assert sim.events[kinds.index("stall")].detail.startswith("airspeed")


def test_weak_motor_trades_altitude_for_speed_rather_than_leave_its_bounds():
    weak = FixedWingModel(FixedWingParams(thrust_bounds_n=(0.0, 0.5)))  # far below the ~2.7 N of drag
    r = _fly(weak, ControllerConfig(target_altitude_m=None), start=(10.0, 200.0, 300.0), duration=20.0)
    assert np.all(r.u[:, 0] <= 0.5) and np.all(r.u[:, 0] >= 0.0)
    assert r.X[-1, 2] < 300.0 - 20.0  # gliding down
    assert np.all(r.lam[:, 0] > weak.params.stall_speed_mps)


def test_uniform_wind_drifts_an_uncontrolled_vehicle_exactly():
    # trim held, heading east, wind north 3 m/s: the track is the sum of the two (eq. 4, X-dot = G + Psi)
    model = FixedWingModel()
    trim = model.trim(15.0)
    wind = WindModel([DriftTemplate.from_uv(GRID, np.zeros(GRID.shape), np.full(GRID.shape, 3.0))])
    sim = Simulator(model, np.array([50.0, 50.0, 50.0]), trim.lam, trim.u, wind=wind)
    sim.advance(10.0)
    np.testing.assert_allclose(sim.position, [50.0 + 150.0, 50.0 + 30.0, 50.0], atol=1e-6)
    np.testing.assert_allclose(sim.ground_velocity, [15.0, 3.0, 0.0], atol=1e-9)


def test_rk4_level_turn_closes_the_circle():
    model = FixedWingModel()
    trim = model.trim(15.0, 0.4)
    sim = Simulator(model, np.array([200.0, 200.0, 50.0]), trim.lam, trim.u)
    rate = abs(model.F(trim.lam, trim.u)[2])
    sim.advance(2 * np.pi / rate)
    np.testing.assert_allclose(sim.position, [200.0, 200.0, 50.0], atol=1e-6)


def test_templates_switch_at_their_stamps_and_replace_on_equal_stamps():
    a = DriftTemplate.from_uv(GRID, np.full(GRID.shape, 1.0), np.zeros(GRID.shape), valid_from_s=0.0)
    b = DriftTemplate.from_uv(GRID, np.full(GRID.shape, -2.0), np.zeros(GRID.shape), valid_from_s=30.0)
    wind = WindModel([b, a])
    p = np.array([100.0, 100.0, 50.0])
    # before the first stamp the FIRST template holds (hpf_common.timeline.Forecast: it is the forecast's best
    # estimate of the present), not calm: a forecast stamped a little after the start must not mean "no wind"
    assert wind.active_index(-1.0) == 0 and wind.forecast(-1.0, p)[0] == pytest.approx(1.0)
    assert wind.forecast(29.9, p)[0] == pytest.approx(1.0)
    assert wind.forecast(30.0, p)[0] == pytest.approx(-2.0)
    wind.add(DriftTemplate.from_uv(GRID, np.full(GRID.shape, 5.0), np.zeros(GRID.shape), valid_from_s=30.0))
    assert len(wind.templates) == 2 and wind.forecast(31.0, p)[0] == pytest.approx(5.0)
    assert wind.forecast(31.0, np.array([1e4, 0.0, 0.0]))[0] == 0.0  # outside the grid: calm


def test_wind_model_follows_its_forecast_and_is_calm_only_without_templates():
    empty = WindModel()
    p = np.array([100.0, 100.0, 50.0])
    assert empty.active_index(0.0) is None and not empty.timeline and empty.templates == ()
    assert np.array_equal(empty.forecast(0.0, p), np.zeros(3)) and empty.truth_xyz(0.0, *p) == (0.0, 0.0, 0.0)
    # an unstamped template holds from the start, before every stamped one; the model keeps the Forecast's order
    a = DriftTemplate.from_uv(GRID, np.full(GRID.shape, 1.0), np.zeros(GRID.shape))
    b = DriftTemplate.from_uv(GRID, np.full(GRID.shape, 3.0), np.zeros(GRID.shape), valid_from_s=10.0)
    wind = WindModel([b, a])
    assert wind.templates == wind.timeline.templates == (a, b)
    assert [wind.active_index(t) for t in (-1e9, 9.99, 10.0)] == [0, 0, 1]
    assert wind.truth_xyz(5.0, *p) == pytest.approx((1.0, 0.0, 0.0))
    # a Forecast is taken as it is
    assert WindModel(wind.timeline).timeline is wind.timeline


def test_guidance_sequence_switches_by_the_forecast_rule():
    from hpf_controller.simulation import _GuidanceSchedule

    late = GuidanceField(GRID, np.zeros(GRID.shape), _uniform_guidance(0.0).direction, valid_from_s=20.0)
    early = GuidanceField(GRID, np.zeros(GRID.shape), _uniform_guidance(1.0).direction, valid_from_s=5.0)
    schedule = _GuidanceSchedule([late, early])
    assert [id(f) for f in schedule.fields] == [id(early), id(late)]
    for t, want in ((0.0, early), (5.0, early), (19.9, early), (20.0, late), (1e6, late)):  # the first before 5 s
        assert schedule.at(t) is want, t
    with pytest.raises(ValueError, match="same stamp"):
        _GuidanceSchedule([early, early])


def test_forecast_error_is_seeded_and_perturbs_the_truth():
    t = DriftTemplate.from_uv(GRID, np.full(GRID.shape, 4.0), np.zeros(GRID.shape))
    err = ForecastError(seed=3, speed_scale_sigma=0.3, direction_sigma_rad=0.3, gust_sigma_mps=1.0)
    pts = np.random.default_rng(0).uniform(0, 400, (50, 3))
    one = np.array([WindModel([t], err).truth(0.0, p) for p in pts])
    two = np.array([WindModel([t], err).truth(0.0, p) for p in pts])
    np.testing.assert_array_equal(one, two)
    assert np.max(np.abs(one[:, :2] - [4.0, 0.0])) > 0.3
    calm = np.array([WindModel([t]).truth(0.0, p) for p in pts])
    np.testing.assert_allclose(calm[:, :2], np.tile([4.0, 0.0], (50, 1)))
    with pytest.raises(ValueError, match="gust_sigma_mps"):
        ForecastError(gust_sigma_mps=-1.0)


def test_step_size_is_bounded():
    model = FixedWingModel()
    trim = model.trim(15.0)
    with pytest.raises(ValueError, match="dt_s"):
        Simulator(model, np.zeros(3) + 10, trim.lam, trim.u, dt_s=0.02)
    with pytest.raises(ValueError, match="dt_s"):
        SimulationConfig(dt_s=0.05)


def test_core_modules_import_without_ros():
    code = ("import sys; sys.modules['rclpy'] = None; sys.modules['nav_msgs'] = None; "
            "import hpf_controller.state, hpf_controller.models, hpf_controller.control_law, "
            "hpf_controller.simulation, hpf_controller.hold; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
