"""Wind that changes with height: log and power laws, terrain vs datum heights, stacked layers, unit helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from drift_forecast.wind_profile import (
    WindProfile,
    geopotential_height_m,
    isa_height_m,
    layered_drift,
    omega_to_w_mps,
    orographic_w,
    profile_drift,
)
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate

GRID = GridSpec.square((0.0, 0.0, 0.0), 10.0, (12, 6, 8))  # nz = 12 layers of 10 m
FLAT = GridSpec.square((0.0, 0.0), 10.0, (6, 8))
Z = GRID.axis_centres()[2]  # 5, 15, ..., 115 m


def _uniform(u: float, v: float, grid: GridSpec = FLAT) -> DriftTemplate:
    return DriftTemplate.from_uv(grid, np.full(grid.shape, u), np.full(grid.shape, v), name="u10")


@pytest.mark.parametrize(
    "profile, expected",
    [
        (WindProfile("log", 10.0, roughness_length_m=0.1, height_reference="datum"),
         lambda z: np.log(z / 0.1) / np.log(10.0 / 0.1)),
        (WindProfile("log", 10.0, roughness_length_m=1.0, height_reference="datum"),
         lambda z: np.log(z / 1.0) / np.log(10.0)),
        (WindProfile("power", 10.0, exponent=1.0 / 7.0, height_reference="datum"), lambda z: (z / 10.0) ** (1.0 / 7.0)),
        (WindProfile("power", 50.0, exponent=0.3, height_reference="datum", top_m=80.0),
         lambda z: (np.minimum(z, 80.0) / 50.0) ** 0.3),
    ],
)
def test_profile_laws_scale_the_wind_and_keep_its_direction(profile, expected):
    tpl = profile_drift(_uniform(3.0, -4.0), GRID, profile)
    assert tpl.grid == GRID and tpl.components.shape == (3, *GRID.shape)
    f = expected(Z)
    np.testing.assert_allclose(tpl.u[:, 2, 3], 3.0 * f, rtol=1e-12)
    np.testing.assert_allclose(tpl.v[:, 2, 3], -4.0 * f, rtol=1e-12)
    np.testing.assert_array_equal(tpl.w, 0.0)
    assert profile.factor(np.asarray(profile.reference_height_m)) == pytest.approx(1.0)


def test_profile_is_zero_at_and_below_the_ground_and_z0():
    log = WindProfile("log", 10.0, roughness_length_m=0.5)
    np.testing.assert_array_equal(log.factor(np.array([-3.0, 0.0, 0.5])), 0.0)
    assert log.factor(np.array([0.5 + 1e-9]))[0] == pytest.approx(0.0, abs=1e-8)
    power = WindProfile("power", 10.0, exponent=0.2)
    np.testing.assert_array_equal(power.factor(np.array([-1.0, 0.0])), 0.0)
    assert power.factor(np.array([20.0]))[0] == pytest.approx(2.0**0.2)


def test_height_above_terrain_versus_above_datum():
    ground = np.zeros(FLAT.shape)
    ground[:, 4:] = 40.0  # a 40 m plateau on the east half
    prof_t = WindProfile("power", 10.0, exponent=0.25, height_reference="terrain")
    prof_d = WindProfile("power", 10.0, exponent=0.25, height_reference="datum")
    t = profile_drift(_uniform(5.0, 0.0), GRID, prof_t, ground_m=ground)
    d = profile_drift(_uniform(5.0, 0.0), GRID, prof_d, ground_m=ground)
    on_plateau, in_valley = (slice(None), 2, 6), (slice(None), 2, 1)
    # terrain: the profile restarts on the plateau; datum: the same wind at the same altitude, zero underground
    np.testing.assert_allclose(t.u[in_valley], 5.0 * (Z / 10.0) ** 0.25)
    np.testing.assert_allclose(t.u[on_plateau], np.where(Z > 40.0, 5.0 * (np.maximum(Z - 40.0, 1e-300) / 10.0) ** 0.25,
                                                         0.0))
    np.testing.assert_allclose(d.u[on_plateau], np.where(Z > 40.0, 5.0 * (Z / 10.0) ** 0.25, 0.0))
    np.testing.assert_allclose(d.u[in_valley], t.u[in_valley])
    assert np.all(t.u[on_plateau][Z > 40.0] < d.u[on_plateau][Z > 40.0])  # shear restarts at the surface
    with pytest.raises(ValueError, match="ground_m"):
        profile_drift(_uniform(5.0, 0.0), GRID, prof_t)


def test_orographic_lift_on_a_uniform_slope():
    slope = 0.2
    x = FLAT.cell_centres()[0]
    ground = slope * x  # 1 .. 15 m
    tpl = profile_drift(_uniform(6.0, 0.0), GRID, WindProfile("power", 10.0, exponent=0.0), ground_m=ground,
                        orographic_decay_m=30.0)
    z_agl = Z[:, None, None] - ground[None]
    expected = np.where(z_agl > 0, np.where(z_agl > 0, 6.0, 0.0) * slope * np.exp(-np.maximum(z_agl, 0) / 30.0), 0.0)
    np.testing.assert_allclose(tpl.w, expected, atol=1e-12)
    assert tpl.w.max() > 0.8  # upslope wind lifts: ~ U s near the surface
    down = orographic_w(GRID, -tpl.u, -tpl.v, ground, decay_m=30.0)
    np.testing.assert_allclose(down, -tpl.w)  # a downslope wind sinks


def test_layers_interpolate_linearly_in_height_hold_above_and_follow_a_profile_below():
    layers = [(300.0, np.full(FLAT.shape, 8.0), np.zeros(FLAT.shape), np.full(FLAT.shape, 0.5)),
              (100.0, np.full(FLAT.shape, 4.0), np.full(FLAT.shape, 2.0))]  # unsorted on purpose
    grid = GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 50.0), (8, 6, 8))  # centres 25 .. 375 m
    z = grid.axis_centres()[2]
    tpl = layered_drift(layers, FLAT, grid, height_reference="datum")
    t = np.clip((z - 100.0) / 200.0, 0.0, 1.0)
    np.testing.assert_allclose(tpl.u[:, 3, 3], 4.0 + 4.0 * t)
    np.testing.assert_allclose(tpl.v[:, 3, 3], 2.0 - 2.0 * t)
    np.testing.assert_allclose(tpl.w[:, 3, 3], 0.5 * t)
    log = WindProfile("log", 10.0, roughness_length_m=0.1)
    below = layered_drift(layers, FLAT, grid, height_reference="datum", below=log)
    low = z < 100.0
    np.testing.assert_allclose(below.u[low, 3, 3], 4.0 * np.log(z[low] / 0.1) / np.log(100.0 / 0.1))
    np.testing.assert_allclose(below.u[~low], tpl.u[~low])


def test_layers_resample_horizontally_and_respect_the_ground():
    coarse = GridSpec.square((0.0, 0.0), 20.0, (4, 5))  # covers the 80 m x 60 m planning columns
    xc = coarse.cell_centres()[0]
    layers = [(0.0, 0.1 * xc, np.zeros(coarse.shape)), (200.0, 0.1 * xc + 10.0, np.zeros(coarse.shape))]
    ground = np.full(FLAT.shape, 35.0)
    tpl = layered_drift(layers, coarse, GRID, height_reference="terrain", ground_m=ground)
    x = FLAT.cell_centres()[0]
    inner = (x >= 10.0) & (x <= 90.0)  # between the coarse cell centres bilinear is exact for a linear field
    for k, zk in enumerate(Z):
        expect = np.where(zk > 35.0, 0.1 * x + 10.0 * (zk - 35.0) / 200.0, 0.0)
        np.testing.assert_allclose(tpl.u[k][inner], expect[inner], atol=1e-9)
    assert np.all(tpl.u[Z <= 35.0] == 0.0)
    single = layered_drift([(50.0, np.full(coarse.shape, 3.0), np.zeros(coarse.shape))], coarse, GRID,
                           height_reference="datum")
    np.testing.assert_allclose(single.u[:, 1:-1, 1:-1], 3.0)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"layers": []}, "at least one layer"),
        ({"layers": [(10.0, np.ones((6, 8)), np.ones((6, 8))), (10.0, np.ones((6, 8)), np.ones((6, 8)))]},
         "appears twice"),
        ({"layers": [(math.nan, np.ones((6, 8)), np.ones((6, 8)))]}, "not finite"),
        ({"layers": [(10.0, np.ones((5, 8)), np.ones((6, 8)))]}, r"u has shape \(5, 8\)"),
        ({"layers": [(10.0, np.ones((6, 8)), np.full((6, 8), np.nan))]}, "non-finite"),
        ({"layers": [(10.0, np.ones((6, 8)))]}, "must be"),
        ({"height_reference": "sea"}, "height_reference"),
        ({"height_reference": "terrain"}, "ground_m"),
    ],
)
def test_layered_drift_errors(kwargs, needle):
    args = {"layers": [(10.0, np.ones((6, 8)), np.ones((6, 8)))], "height_reference": "datum", **kwargs}
    layers = args.pop("layers")
    with pytest.raises(ValueError, match=needle):
        layered_drift(layers, FLAT, GRID, **args)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"kind": "exp"}, "kind"),
        ({"reference_height_m": 0.0}, "reference_height_m"),
        ({"kind": "log", "roughness_length_m": 20.0}, "below reference_height_m"),
        ({"roughness_length_m": -1.0}, "roughness_length_m"),
        ({"exponent": 1.5}, "exponent"),
        ({"height_reference": "agl"}, "height_reference"),
        ({"top_m": math.inf}, "top_m"),
    ],
)
def test_profile_validation(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        WindProfile(**kwargs)


def test_profile_drift_needs_a_2d_field_on_a_3d_grid():
    with pytest.raises(ValueError, match="2-D DriftTemplate"):
        profile_drift(DriftTemplate.zeros(GRID), GRID, WindProfile())
    with pytest.raises(ValueError, match="3-D GridSpec"):
        profile_drift(_uniform(1.0, 0.0), FLAT, WindProfile(height_reference="datum"))


def test_level_helpers():
    np.testing.assert_allclose(isa_height_m(np.array([1013.25, 850.0, 500.0, 226.32, 100.0])),
                               [0.0, 1457.0, 5574.0, 11000.0, 16180.0], atol=3.0)
    assert geopotential_height_m(np.array([9.80665 * 1500.0]))[0] == pytest.approx(1500.0)
    rho = 50000.0 / (287.05287 * 253.0)
    assert omega_to_w_mps(np.array(-1.0), np.array(500.0), np.array(253.0)) == pytest.approx(1.0 / (rho * 9.80665))
    with pytest.raises(ValueError, match="pressure_hpa"):
        isa_height_m(np.array([0.0]))
