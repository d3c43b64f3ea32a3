"""Built-in drift scenarios: each delivers the numbers it promises."""

import math

import numpy as np
import pytest
from drift_forecast.scenarios import SCENARIOS, make_scenario, parse_spec, scenario_help
from hpf_common.grid import GridSpec

GRID = GridSpec.square((0.0, 0.0), 5.0, (200, 200))  # 1 km square, 5 m cells


def curl(t):
    """dv/dx - du/dy by central differences."""
    dy, dx = t.grid.spacing_m[1], t.grid.spacing_m[0]
    return np.gradient(t.v, dx, axis=1) - np.gradient(t.u, dy, axis=0)


def divergence(t):
    dy, dx = t.grid.spacing_m[1], t.grid.spacing_m[0]
    return np.gradient(t.u, dx, axis=1) + np.gradient(t.v, dy, axis=0)


@pytest.mark.parametrize(
    ("spec", "name", "opts"),
    [
        ("none", "none", {}),
        ("vortex:direction=ccw,strength=6", "vortex", {"direction": "ccw", "strength": "6"}),
        (" Vortex : Direction = CW , strength=2 ", "vortex", {"direction": "CW", "strength": "2"}),
        ("uniform:u=3,v=0", "uniform", {"u": "3", "v": "0"}),
        ("random:seed=7,scale=80", "random", {"seed": "7", "scale": "80"}),
        ("double-gyre:", "double-gyre", {}),
    ],
)
def test_parse_spec_accepts(spec, name, opts):
    assert parse_spec(spec) == (name, opts)


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("", "non-empty"),
        ("hurricane", "unknown drift scenario"),
        ("vortex:strength", "not key=value"),
        ("vortex:strength=", "not key=value"),
        ("vortex:=3", "not key=value"),
        ("vortex:strength=1,strength=2", "given twice"),
        ("vortex:speed=3", "no option 'speed'"),
        ("none:u=1", "no option 'u'"),
    ],
)
def test_parse_spec_rejects(spec, needle):
    with pytest.raises(ValueError, match=needle):
        parse_spec(spec)


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("vortex:strength=abc", "not a number"),
        ("vortex:strength=nan", "finite"),
        ("vortex:strength=-1", ">= 0"),
        ("vortex:core_radius=0", "> 0"),
        ("vortex:direction=up", "ccw, cw"),
        ("vortex:model=burgers", "rankine, lamb-oseen"),
        ("random:seed=1.5", "not an integer"),
        ("random:seed=-3", ">= 0"),
        ("random:scale=-5", "> 0"),
        ("random:norm=l1", "max, rms"),
        ("double-gyre:epsilon=0.6", "< 0.5"),
        ("jet:u=0,v=0", "nonzero flow"),
        ("jet:width=100,edge=200", "edge"),
        ("uniform:w=1", "3-D grid"),
    ],
)
def test_make_scenario_rejects_bad_values(spec, needle):
    with pytest.raises(ValueError, match=needle):
        make_scenario(spec, GRID)


def test_every_scenario_is_documented_and_builds():
    text = scenario_help()
    for name, info in SCENARIOS.items():
        assert name in text
        t = make_scenario(name, GRID, valid_from_s=12.5)
        assert t.grid == GRID and t.valid_from_s == 12.5 and t.name == name
        assert np.all(np.isfinite(t.components))
        for key in info.options:
            assert f"{key}=" in text


def test_none_is_zero():
    assert np.all(make_scenario("none", GRID).components == 0.0)


def test_uniform_is_uniform():
    t = make_scenario("uniform:u=3,v=-1.5", GRID)
    assert np.all(t.u == 3.0) and np.all(t.v == -1.5)


@pytest.mark.parametrize("model", ["rankine", "lamb-oseen"])
@pytest.mark.parametrize("strength", [2.0, 6.0])
def test_vortex_max_speed_is_strength(model, strength):
    t = make_scenario(f"vortex:strength={strength},model={model},core_radius=150", GRID)
    # the peak lies on a circle; cell centres come within half a cell of it
    assert t.speed.max() == pytest.approx(strength, rel=5e-3)
    assert t.speed.max() <= strength * (1 + 1e-9)


@pytest.mark.parametrize(("direction", "sign"), [("ccw", 1.0), ("cw", -1.0)])
@pytest.mark.parametrize("model", ["rankine", "lamb-oseen"])
def test_vortex_rotation_sense(direction, sign, model):
    t = make_scenario(f"vortex:direction={direction},model={model}", GRID)
    c = curl(t)
    centre = c[95:105, 95:105]
    assert np.all(np.sign(centre) == sign)
    # Rankine core: solid-body rotation, curl = 2 S / rc exactly (central differences are exact on linear fields)
    if model == "rankine":
        assert centre.mean() == pytest.approx(sign * 2 * 6.0 / 300.0, rel=1e-6)
    # tangential everywhere: velocity orthogonal to the radius
    x, y = GRID.cell_centres()
    radial = (x - 500.0) * t.u + (y - 500.0) * t.v
    assert np.max(np.abs(radial)) < 1e-9 * np.max(np.hypot(x - 500, y - 500)) * 6.0


def test_vortex_centre_option_moves_the_eye():
    t = make_scenario("vortex:cx=300,cy=700,core_radius=100", GRID)
    i, j = np.unravel_index(np.argmin(t.speed), t.speed.shape)
    x, y = GRID.cell_centres()
    assert math.hypot(x[i, j] - 300.0, y[i, j] - 700.0) < 5.0


def test_rankine_outside_core_decays_as_one_over_r():
    t = make_scenario("vortex:strength=6,core_radius=100", GRID)
    x, y = GRID.cell_centres()
    r = np.hypot(x - 500, y - 500)
    outside = r > 100
    np.testing.assert_allclose(t.speed[outside], 6.0 * 100.0 / r[outside], rtol=1e-12)


@pytest.mark.parametrize("t_model", [0.0, 2.5, 7.0])
def test_double_gyre_speed_and_incompressibility(t_model):
    t = make_scenario(f"double-gyre:strength=5,t={t_model}", GRID)
    assert t.speed.max() == pytest.approx(5.0, rel=1e-2)
    assert t.speed.max() <= 5.0 * 1.001
    div = divergence(t)
    grad_scale = np.abs(np.gradient(t.u, 5.0, axis=1)).max()
    assert np.abs(div[2:-2, 2:-2]).max() < 2e-3 * grad_scale
    # the walls are streamlines: no normal flow through the domain's edges (to half a cell)
    assert np.abs(t.v[[0, -1], :]).max() < 0.05 * 5.0
    assert np.abs(t.u[:, [0, -1]]).max() < 0.05 * 5.0


def test_double_gyre_two_counter_rotating_gyres_at_t0():
    t = make_scenario("double-gyre:epsilon=0", GRID)
    c = curl(t)
    # psi = A sin(pi x') sin(pi y'): the left gyre turns clockwise, the right one counter-clockwise
    assert c[100, 50] < 0 and c[100, 150] > 0


def test_double_gyre_scales_with_workspace_not_resolution():
    coarse = make_scenario("double-gyre:t=3", GridSpec.square((0, 0), 10.0, (100, 100)))
    fine = make_scenario("double-gyre:t=3", GRID)
    pts = np.array([[255.0, 455.0], [705.0, 305.0]])
    np.testing.assert_allclose(coarse.sample(pts), fine.sample(pts), rtol=2e-2, atol=0.05)


@pytest.mark.parametrize("seed", [0, 7, 123])
def test_random_is_divergence_free(seed):
    t = make_scenario(f"random:seed={seed},scale=60", GRID)
    div = divergence(t)
    grad = np.abs(np.gradient(t.u, 5.0, axis=1)).max()
    assert np.abs(div).max() < 1e-10 * grad
    assert t.speed.max() == pytest.approx(6.0)


def test_random_reproducible_and_seed_dependent():
    a = make_scenario("random:seed=7,scale=80", GRID)
    b = make_scenario("random:seed=7,scale=80", GRID)
    c = make_scenario("random:seed=8,scale=80", GRID)
    np.testing.assert_array_equal(a.components, b.components)
    corr = np.corrcoef(a.u.ravel(), c.u.ravel())[0, 1]
    assert abs(corr) < 0.5


def test_random_rms_norm_and_correlation_length():
    t = make_scenario("random:seed=1,scale=50,strength=3,norm=rms", GRID)
    assert np.sqrt(np.mean(t.speed**2)) == pytest.approx(3.0)
    smooth = make_scenario("random:seed=1,scale=120", GRID)
    rough = make_scenario("random:seed=1,scale=20", GRID)

    def lag_corr(f, lag):
        return np.corrcoef(f[:, :-lag].ravel(), f[:, lag:].ravel())[0, 1]

    assert lag_corr(smooth.u, 8) > lag_corr(rough.u, 8)


def test_jet_band():
    t = make_scenario("jet:u=4,v=0,width=200,edge=40,center=100", GRID)
    x, y = GRID.cell_centres()
    d = np.abs(y - 600.0)  # eastward flow: left = north, so the band is centred on y = 600
    core, outside = d <= 80.0, d >= 120.0
    assert np.all(t.u[core] == pytest.approx(4.0)) and np.all(t.v == 0.0)
    assert np.all(t.u[outside] == 0.0)
    half = np.isclose(d, 100.0, atol=2.6)
    assert np.all(np.abs(t.u[half] - 2.0) < 0.4)
    assert np.all((t.u >= 0) & (t.u <= 4.0))


def test_jet_oblique_direction():
    t = make_scenario("jet:u=3,v=3,width=300", GRID)
    sp = t.speed
    assert sp.max() == pytest.approx(math.hypot(3, 3))
    ok = sp > 0
    np.testing.assert_allclose(t.u[ok], t.v[ok])  # flows along the band's diagonal


def test_3d_grid_extrudes_horizontal_field():
    g3 = GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 50.0), (4, 50, 50))
    for spec in ("vortex", "random:seed=2", "double-gyre", "jet"):
        t = make_scenario(spec, g3)
        assert t.components.shape == (3, 4, 50, 50)
        assert np.all(t.w == 0.0)
        np.testing.assert_array_equal(t.u[0], t.u[3])
    up = make_scenario("uniform:u=1,v=2,w=0.5", g3)
    assert np.all(up.w == 0.5)


def test_anisotropic_grid_vortex_still_circular():
    g = GridSpec((0.0, 0.0), (4.0, 8.0), (100, 200))  # 800 m square, anisotropic cells
    t = make_scenario("vortex:core_radius=200", g)
    x, y = g.cell_centres()
    r = np.hypot(x - 400, y - 400)
    np.testing.assert_allclose(t.speed[r > 200], 6.0 * 200 / r[r > 200], rtol=1e-12)
