"""Closed loop in the core (no ROS): the planner's guidance flown by the hyper-state law (figures 18-20).

The fixed-wing flies the paper's counter-clockwise and clockwise vortex scenarios (figs. 7, 11)
around two obstacles to the target; the spherical model of eq. 22 climbs to and holds the
target altitude on its way (fig. 18). The flown (dynamic) path is compared with the kinematic
path of the same guidance field (fig. 19, eq. 20 vs 21). Grids: 200 x 200 (fixed-wing) and
100 x 100 (spherical), small enough for the suite.
"""

import functools

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_controller.control_law import ControllerConfig, HyperStateController
from hpf_controller.models import FixedWingModel, SphericalModel
from hpf_controller.simulation import ForecastError, SimulationConfig, WindModel, path_deviation, simulate_closed_loop
from hpf_planner.navigation import guidance_field, integrate_path
from hpf_planner.solver import SolverOptions, solve_potential

N = 100  # spherical case: 100 x 100 at 2 m
N_VORTEX = 200  # fixed-wing cases: 200 x 200 at 5 m (a 1 km square)


def _workspace(res, n=N_VORTEX):
    grid = GridSpec.square((0.0, 0.0), res, (n, n))
    x, y = grid.cell_centres()
    side = n * res
    occ = (np.abs(x - 0.5 * side) < 0.06 * side) & (np.abs(y - 0.75 * side) < 0.08 * side)
    occ |= (np.abs(x - 0.75 * side) < 0.05 * side) & (np.abs(y - 0.35 * side) < 0.1 * side)
    return Workspace(grid, occ), side


def _plan(ws, drift, start, goal, leave_m):
    """Guidance and the kinematic path (eq. 21), from where that path is ``leave_m`` away from the start.

    The start is the potential's source (V = 1): -grad V points away from it in every direction, so
    the "initial error zero" of eq. 20/21 needs a start off the source. The vehicle starts on the
    kinematic path ``leave_m`` out, heading along it; the comparison uses the rest of that path.
    """
    sol = solve_potential(ws, drift, start, goal, SolverOptions(utility="paper"))
    field = guidance_field(ws, sol)
    kin = integrate_path(field, ws, start, goal)
    assert kin.reached
    pts = kin.points
    k = int(np.argmax(np.linalg.norm(pts - pts[0], axis=1) >= leave_m))
    assert k > 0
    return field, pts[k:]


def _fly(ctl, field, ws, drift, kin, goal, z0, res, error=None, duration=400.0):
    start = kin[0]
    step = kin[min(3, len(kin) - 1)] - kin[0]
    return simulate_closed_loop(ctl, field, (*start, z0), float(np.arctan2(step[1], step[0])),
                                wind=WindModel([drift], error), workspace=ws,
                                config=SimulationConfig(goal_xy=goal, goal_radius_m=2 * res, duration_s=duration))


def _length(points):
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


@functools.cache
def _vortex(direction):
    """Plan (and fly with the defaults) one of the paper's vortex scenarios, once per session."""
    ws, side = _workspace(5.0)
    start, goal = (0.15 * side, 0.15 * side), (0.85 * side, 0.85 * side)
    drift = make_scenario(f"vortex:direction={direction}", ws.grid)
    field, kin = _plan(ws, drift, start, goal, leave_m=50.0)
    flown = _fly(HyperStateController(FixedWingModel()), field, ws, drift, kin, goal, 50.0, 5.0)
    return direction, ws, drift, field, kin, start, goal, flown


@pytest.fixture(params=["ccw", "cw"])
def vortex_plan(request):
    return _vortex(request.param)


def _assert_bounded(model, r):
    assert np.all(r.u >= model.lower) and np.all(r.u <= model.upper)
    assert r.saturated_commands == 0


def test_fixed_wing_flies_the_vortex_to_the_target(vortex_plan, record_property):
    direction, ws, drift, field, kin, start, goal, r = vortex_plan
    model = FixedWingModel()
    assert r.status == "reached", r.events
    assert r.events == ()  # no obstacle, no stall, never left the workspace, never touched ground
    _assert_bounded(model, r)
    assert np.all(np.abs(r.X[:, 2] - 50.0) < 3.0)  # altitude held
    assert np.all(r.lam[:, 0] > model.params.stall_speed_mps + 2.0)
    dev = path_deviation(r.X[:, :2], kin)
    length = _length(kin)
    record_property("mean_deviation_m", round(float(dev.mean()), 3))
    record_property("max_deviation_m", round(float(dev.max()), 3))
    record_property("kinematic_length_m", round(length, 1))
    assert dev.mean() <= 0.02 * length, (dev.mean(), length)
    assert dev.max() <= 0.05 * length
    # the flight keeps the plan's use of the wind: the same mean along-track wind as the kinematic path
    def along_track(points, winds):
        seg = np.diff(points, axis=0)
        length = np.linalg.norm(seg, axis=1)
        return float(np.sum(np.sum(winds[1:, :2] * seg, axis=1)) / np.sum(length))

    wind = WindModel([drift])
    kin_wind = np.array([wind.forecast(0.0, np.array([p[0], p[1], 50.0])) for p in kin])
    assert abs(along_track(r.X[:, :2], r.wind) - along_track(kin, kin_wind)) < 0.3


def test_paper_law_without_wind_compensation_also_reaches():
    direction, ws, drift, field, kin, start, goal, comp = _vortex("ccw")
    model = FixedWingModel()
    ctl = HyperStateController(model, ControllerConfig(law="paper", wind_compensation=False))
    r = _fly(ctl, field, ws, drift, kin, goal, 50.0, 5.0)
    assert r.status == "reached", r.events
    assert r.events == ()
    _assert_bounded(model, r)
    # the uncompensated law is pushed off the field by the wind: further from the kinematic path
    assert path_deviation(r.X[:, :2], kin).mean() > path_deviation(comp.X[:, :2], kin).mean()


def test_fixed_wing_reaches_with_a_seeded_forecast_error():
    direction, ws, drift, field, kin, start, goal, _ = _vortex("cw")
    model = FixedWingModel()
    error = ForecastError(seed=11, speed_scale_sigma=0.2, direction_sigma_rad=0.2, bias_sigma_mps=0.5,
                          gust_sigma_mps=1.0, gust_wavelength_m=300.0)
    r = _fly(HyperStateController(model), field, ws, drift, kin, goal, 50.0, 5.0, error)
    assert r.status == "reached", r.events
    assert r.events == ()
    _assert_bounded(model, r)
    # the truth differed from the forecast the controller compensated
    wind = WindModel([drift])
    forecast = np.array([wind.forecast(t, x) for t, x in zip(r.t[::50], r.X[::50])])
    assert np.max(np.linalg.norm(forecast - r.wind[::50], axis=1)) > 0.5


def test_spherical_model_climbs_to_and_holds_the_target_altitude():
    res = 2.0
    grid = GridSpec.square((0.0, 0.0), res, (N, N))
    x, y = grid.cell_centres()
    side = N * res
    ws = Workspace(grid, (np.abs(x - 0.5 * side) < 0.08 * side) & (np.abs(y - 0.5 * side) < 0.08 * side))
    start, goal = (0.1 * side, 0.15 * side), (0.9 * side, 0.85 * side)
    drift = make_scenario("random:seed=3,scale=40,strength=2", grid)
    field, kin = _plan(ws, drift, start, goal, leave_m=10.0)
    model = SphericalModel()
    target = 20.0
    ctl = HyperStateController(model, ControllerConfig(cruise_speed_mps=5.0, target_altitude_m=target))
    r = _fly(ctl, field, ws, drift, kin, goal, 1.0, res, duration=200.0)
    assert r.status == "reached", r.events
    assert r.events == ()
    _assert_bounded(model, r)
    z = r.X[:, 2]
    assert np.all(np.diff(z[: np.argmax(z > target - 0.5)]) > -1e-3)  # a monotone climb
    climbed = np.argmax(z > target - 0.5)
    assert 0 < climbed < len(z) // 2
    assert np.all(np.abs(z[climbed:] - target) < 0.6)  # then held
    assert np.all(z <= target + 0.5)  # no overshoot
    dev = path_deviation(r.X[:, :2], kin)
    assert dev.mean() <= 0.02 * _length(kin), dev.mean()
