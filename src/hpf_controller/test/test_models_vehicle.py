"""Vehicle models: analytic Jacobians (eq. 16) against finite differences, trim, physics."""

import numpy as np
import pytest
from hpf_controller.models import FixedWingModel, FixedWingParams, SphericalModel, SphericalParams, make_model


def _fd(fun, x, eps=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = eps * max(1.0, abs(x[i]))
        cols.append((fun(x + e) - fun(x - e)) / (2 * e[i]))
    return np.stack(cols, axis=1)


def _random_states(model, rng, n=40):
    for _ in range(n):
        if isinstance(model, FixedWingModel):
            lam = np.array([rng.uniform(8, 25), rng.uniform(-0.5, 0.5), rng.uniform(-np.pi, np.pi)])
        else:
            lam = np.array([rng.uniform(0.5, 8), rng.uniform(0.3, 2.8), rng.uniform(-np.pi, np.pi)])
        yield lam, rng.uniform(model.lower, model.upper)


@pytest.mark.parametrize("kind", ["fixed_wing", "spherical"])
def test_jacobians_match_finite_differences(kind):
    model = make_model(kind)
    rng = np.random.default_rng(7)
    for lam, u in _random_states(model, rng):
        np.testing.assert_allclose(model.J_lambda(lam), _fd(model.G, lam), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(model.J_u(lam, u), _fd(lambda w, lam=lam: model.F(lam, w), u), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", ["fixed_wing", "spherical"])
def test_lambda_from_air_velocity_inverts_G(kind):
    model = make_model(kind)
    rng = np.random.default_rng(3)
    for lam, _ in _random_states(model, rng):
        back = model.lambda_from_air_velocity(model.G(lam))
        np.testing.assert_allclose(model.G(back), model.G(lam), atol=1e-10)
        assert back[0] == pytest.approx(lam[0])


def test_fixed_wing_trims_level_at_cruise_inside_bounds():
    model = FixedWingModel()
    p = model.params
    trim = model.trim(p.cruise_airspeed_mps)
    assert trim.within_bounds and trim.residual < 1e-10
    thrust, alpha, bank = trim.u
    # level flight: lift ~ weight, thrust ~ drag, positive margins to every bound
    lift, drag, _, _ = model.aero(p.cruise_airspeed_mps, alpha)
    assert lift + thrust * np.sin(alpha) == pytest.approx(p.mass_kg * p.gravity_mps2)
    assert thrust * np.cos(alpha) == pytest.approx(drag)
    assert np.all(trim.u - model.lower > 0.02) and np.all(model.upper - trim.u > 0.02)
    assert 2.0 < p.mass_kg < 3.0 and 14.0 <= p.cruise_airspeed_mps <= 16.0
    # a level turn at 30 degrees of bank: load factor 1/cos(bank), turn rate g tan(bank) / v
    turn = model.trim(15.0, np.radians(30))
    assert turn.within_bounds and turn.residual < 1e-10
    f = model.F(turn.lam, turn.u)
    # right wing down (positive bank) turns right: clockwise, psi decreasing in ENU
    assert f[2] == pytest.approx(-p.gravity_mps2 * np.tan(np.radians(30)) / 15.0)


def test_fixed_wing_cannot_trim_below_stall_lift():
    with pytest.raises(ValueError, match="no level trim"):
        FixedWingModel().trim(3.0)


def test_fixed_wing_energy_balance_in_a_glide():
    # zero thrust: the steady glide angle satisfies tan(gamma) = -D/L (point-mass physics)
    model = FixedWingModel()
    u = np.array([0.0, 0.06, 0.0])
    lift, drag, _, _ = model.aero(15.0, 0.06)
    gamma = -np.arctan(drag / lift)
    v = np.sqrt(2 * model.params.mass_kg * model.params.gravity_mps2 * np.cos(gamma)
                / (model.params.air_density_kgpm3 * model.params.wing_area_m2 * (0.1 + 5.0 * 0.06)))
    f = model.F(np.array([v, gamma, 0.0]), u)
    np.testing.assert_allclose(f, 0.0, atol=1e-9)


def test_spherical_model_trim_and_position_rates():
    model = SphericalModel()
    trim = model.trim(5.0)
    assert trim.within_bounds and trim.residual < 1e-12
    # consistent spherical rates (the corrected eq. 22): |G| = v, theta from +z
    g = model.G(np.array([2.0, np.pi / 2, np.pi / 2]))
    np.testing.assert_allclose(g, [0.0, 2.0, 0.0], atol=1e-12)
    g = model.G(np.array([2.0, 0.0, 1.0]))
    np.testing.assert_allclose(g, [0.0, 0.0, 2.0], atol=1e-12)


@pytest.mark.parametrize("bad", [
    dict(mass_kg=0.0), dict(thrust_bounds_n=(5.0, 1.0)), dict(bank_bounds_rad=(-2.0, 2.0)),
    dict(stall_speed_mps=20.0), dict(cd0=-0.1), dict(alpha_bounds_rad=(0.0, float("nan"))),
])
def test_fixed_wing_params_are_validated(bad):
    with pytest.raises(ValueError):
        FixedWingParams(**bad)


def test_spherical_params_are_validated():
    with pytest.raises(ValueError, match="trim_u4"):
        SphericalParams(trim_u4=0.0)
    with pytest.raises(ValueError, match="bounds"):
        SphericalParams(lower=(0.0,) * 6, upper=(0.0,) * 6)
    with pytest.raises(ValueError, match="model"):
        make_model("quadrotor")
