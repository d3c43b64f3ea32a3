"""The hyper-state law (eq. 15-18): bounds at every step, the barrier, the desired velocity."""

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_controller.control_law import ControllerConfig, HyperStateController, air_demand, desired_velocity
from hpf_controller.models import FixedWingModel, SphericalModel
from hpf_controller.simulation import Simulator, WindModel
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

GRID = GridSpec.square((0.0, 0.0), 50.0, (8, 8))


def _gains(draw, n):
    return tuple(draw(st.lists(st.floats(1e-3, 1e3), min_size=n, max_size=n)))


@st.composite
def scenarios(draw):
    kind = draw(st.sampled_from(["fixed_wing", "spherical"]))
    model = FixedWingModel() if kind == "fixed_wing" else SphericalModel()
    m = len(model.control_names)
    config = ControllerConfig(
        cruise_speed_mps=draw(st.floats(1.0, 30.0)),
        target_altitude_m=draw(st.one_of(st.none(), st.floats(0.0, 200.0))),
        gain_lambda=_gains(draw, 3), gain_u=_gains(draw, m), rate_limit=_gains(draw, m),
        law=draw(st.sampled_from(["paper", "stabilised"])), wind_compensation=draw(st.booleans()),
    )
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-np.pi, np.pi, GRID.shape)
    mask = rng.uniform(size=GRID.shape) < 0.15  # some zero-direction (obstacle/target) cells
    direction = np.where(mask, 0.0, np.stack([np.cos(angle), np.sin(angle)]))
    guidance = GuidanceField(GRID, rng.uniform(size=GRID.shape), direction)
    wind = DriftTemplate.from_uv(GRID, *rng.normal(0.0, 4.0, (2, *GRID.shape)))
    u0 = rng.uniform(model.lower, model.upper)
    if kind == "fixed_wing":
        lam0 = np.array([rng.uniform(9.0, 22.0), rng.uniform(-0.3, 0.3), rng.uniform(-np.pi, np.pi)])
    else:
        lam0 = np.array([rng.uniform(0.5, 6.0), rng.uniform(0.5, 2.6), rng.uniform(-np.pi, np.pi)])
    x0 = np.array([*rng.uniform(20.0, 380.0, 2), rng.uniform(10.0, 100.0)])
    return model, config, guidance, wind, x0, lam0, u0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios(), st.sampled_from([0.005, 0.02, 0.1]))
def test_controls_never_leave_their_bounds_at_any_step(scenario, h):
    model, config, guidance, wind, x0, lam0, u0 = scenario
    ctl = HyperStateController(model, config)
    winds = WindModel([wind])
    sim = Simulator(model, x0, lam0, u0, wind=winds)
    u = sim.u.copy()
    for _ in range(60):
        d = guidance.sample_direction(sim.position[None, :2])[0]
        step = ctl.step(sim.position, sim.lam, u, d, winds.forecast(sim.t, sim.position), h)
        assert np.all(step.u >= model.lower) and np.all(step.u <= model.upper), (step.u, model.lower, model.upper)
        # eq. 17 as applied: zero off the bounds, inward and no larger than K at them
        assert np.all(np.abs(step.q) <= ctl.rate_limit)
        assert np.all(np.abs(step.barrier) <= ctl.rate_limit * (1 + 1e-12) + 1e-12)
        off = (step.u > model.lower) & (step.u < model.upper)
        np.testing.assert_allclose(step.barrier[off], 0.0, atol=1e-9 * (1 + np.abs(step.q[off]).max(initial=0)))
        tol = 1e-9 * (1 + np.abs(step.q))
        at_upper, at_lower = step.u >= model.upper, step.u <= model.lower
        assert np.all(step.barrier[at_upper] <= tol[at_upper]) and np.all(step.barrier[at_lower] >= -tol[at_lower])
        sim.set_controls(step.u, step.u_dot)
        sim.advance(h)
        u = step.u
    assert sim.saturated_commands == 0


def test_barrier_holds_u_exactly_at_the_bound():
    model = FixedWingModel()
    ctl = HyperStateController(model, ControllerConfig(cruise_speed_mps=28.0, max_air_speed_mps=30.0,
                                                       rate_limit=(1e6, 1e6, 1e6)))
    lam = np.array([15.0, 0.0, 0.0])
    u = model.upper.copy()
    # a demand for much more speed straight ahead: thrust is pushed past its upper bound
    step = ctl.step(np.array([0.0, 0.0, 50.0]), lam, u, np.array([1.0, 0.0]), np.zeros(3), 0.5)
    assert np.all(step.u <= model.upper) and np.all(step.u >= model.lower)
    assert step.u[0] == model.upper[0]  # exactly, not 1 ulp past
    assert step.barrier[0] < 0


def test_wind_triangle_keeps_the_ground_track_on_the_guidance():
    cfg = ControllerConfig(cruise_speed_mps=15.0, min_air_speed_mps=11.0, max_air_speed_mps=22.0)
    rng = np.random.default_rng(5)
    for _ in range(200):
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        w = np.array([*rng.normal(0, 5, 2), 0.0])
        a = air_demand(np.array([15 * d[0], 15 * d[1], 0.0]), w, cfg)
        ground = a[:2] + w[:2]
        air = np.hypot(*a[:2])
        assert 11.0 - 1e-9 <= air <= 22.0 + 1e-9
        if np.linalg.norm(w[:2] - (w[:2] @ d) * d) < 11.0:  # cross wind the airspeed can beat
            assert abs(ground[0] * d[1] - ground[1] * d[0]) < 1e-9 and ground @ d > 0
    # no wind, cruise inside the airspeed range: the demand is v_des itself
    np.testing.assert_allclose(air_demand(np.array([15.0, 0.0, 1.0]), np.zeros(3), cfg), [15.0, 0.0, 1.0])
    off = ControllerConfig(wind_compensation=False)
    np.testing.assert_allclose(air_demand(np.array([3.0, 4.0, 0.0]), np.array([5.0, 5.0, 0.0]), off), [3, 4, 0])


def test_desired_velocity_altitude_hold():
    cfg = ControllerConfig(cruise_speed_mps=10.0, target_altitude_m=50.0, altitude_gain_per_s=0.2,
                           max_climb_rate_mps=2.0)
    v = desired_velocity(np.array([0.6, 0.8]), np.array([0.0, 0.0, 45.0]), cfg)
    np.testing.assert_allclose(v, [6.0, 8.0, 1.0])
    v = desired_velocity(np.array([0.0, 0.0]), np.array([0.0, 0.0, 150.0]), cfg, fallback_heading_rad=np.pi / 2)
    np.testing.assert_allclose(v, [0.0, 10.0, -2.0], atol=1e-12)


@pytest.mark.parametrize("model", [FixedWingModel(), SphericalModel()])
def test_stabilised_law_equals_the_paper_law_to_first_order(model):
    trim = model.trim(15.0 if isinstance(model, FixedWingModel) else 5.0)
    lam = trim.lam + np.array([0.0, 0.05, 0.3])
    for law_eps in (1e-3, 1e-4):
        demand = model.G(lam + law_eps * np.array([1.0, -0.5, 0.7]))
        a = HyperStateController(model, ControllerConfig(law="paper")).lambda_demand(lam, trim.u, demand)
        b = HyperStateController(model, ControllerConfig(law="stabilised")).lambda_demand(lam, trim.u, demand)
        assert np.max(np.abs(a - b)) <= 50 * law_eps**2 * np.max(np.abs(a)) / law_eps


def test_paper_law_drives_F_to_the_demand_at_trim():
    # eq. 15 with the plant frozen is a gradient flow in u: F(lambda, u_k) -> F* = K_lambda J^T (v_des - G)
    model = FixedWingModel()
    ctl = HyperStateController(model, ControllerConfig(law="paper", rate_limit=(1e3, 1e3, 1e3)))
    trim = model.trim(15.0)
    lam, u = trim.lam, trim.u.copy()
    x = np.array([0.0, 0.0, 52.0])  # 2 m above the target altitude: a gentle descent demand
    guidance = np.array([np.cos(0.05), np.sin(0.05)])  # and a gentle turn to the left
    first = ctl.step(x, lam, u, guidance, np.zeros(3), 1e-3)
    f_star = ctl.lambda_demand(lam, u, first.air_demand)
    err0 = np.linalg.norm(f_star - model.F(lam, u))
    for _ in range(3000):
        u = ctl.step(x, lam, u, guidance, np.zeros(3), 1e-3).u
    assert err0 > 0.05
    assert np.linalg.norm(f_star - model.F(lam, u)) < 1e-3 * err0
    assert f_star[2] > 0 and f_star[1] < 0  # a left (counter-clockwise) turn and a descent were asked for
    assert u[2] < 0  # a left turn banks the left wing down: negative bank (right wing down positive)


@pytest.mark.parametrize("bad", [
    dict(cruise_speed_mps=0.0), dict(law="pid"), dict(gain_lambda=(1.0, -1.0, 1.0)),
    dict(min_air_speed_mps=20.0, max_air_speed_mps=10.0), dict(target_altitude_m=float("inf")),
])
def test_controller_config_is_validated(bad):
    with pytest.raises(ValueError):
        ControllerConfig(**bad)


def test_gain_vectors_must_match_the_model():
    with pytest.raises(ValueError, match="gain_u"):
        HyperStateController(SphericalModel(), ControllerConfig(gain_u=(1.0, 1.0, 1.0)))


def test_lambda_from_odometry_recovers_the_air_state():
    from hpf_controller.control_law import lambda_from_odometry
    from hpf_controller.state import VehicleOdometry, attitude_quaternion

    model = FixedWingModel()
    lam = np.array([16.0, 0.08, 2.0])
    u = np.array([3.0, 0.05, 0.3])
    wind = np.array([3.0, -4.0, 0.0])
    yaw, pitch, roll = model.attitude(lam, u)
    odom = VehicleOdometry(0.0, [0, 0, 50], model.G(lam) + wind, attitude_quaternion(yaw, pitch, roll), [0, 0, 0])
    np.testing.assert_allclose(lambda_from_odometry(model, odom, wind), lam, atol=1e-12)
    # a wrong wind estimate across the heading does not bias v or psi (only the along-heading part is used)
    cross = np.array([-np.sin(lam[2]), np.cos(lam[2]), 0.0]) * 2.0
    got = lambda_from_odometry(model, odom, wind + cross)
    np.testing.assert_allclose(got[[0, 2]], lam[[0, 2]], atol=1e-12)


@pytest.mark.parametrize("model", [FixedWingModel(), SphericalModel()])
def test_loiter_is_a_level_steady_turn_inside_the_bounds(model):
    from hpf_controller.control_law import loiter_controls

    u = loiter_controls(model, 15.0 if isinstance(model, FixedWingModel) else 5.0, 0.35)
    assert np.all(u >= model.lower) and np.all(u <= model.upper)
    lam = model.trim(15.0 if isinstance(model, FixedWingModel) else 5.0).lam
    f = model.F(lam, u)
    assert abs(f[0]) < 1e-9 and abs(f[1]) < 1e-9  # level, constant speed
    assert abs(f[2]) > 0.05  # turning
