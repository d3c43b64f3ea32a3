"""NetCDF levels -> one 3-D drift template: height and pressure levels, geopotential, omega, refusals, spec, codec."""

import logging
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from drift_forecast.netcdf import LatLonProjection, load_netcdf
from drift_forecast.sources import load_drift, split_file_spec
from hpf_common.grid import GridSpec

G0 = 9.80665
R_DRY = 287.05287


def isa_height_textbook(p_hpa):
    """The ICAO pressure altitude below 11 km in its textbook form (NOAA: 145366.45 ft (1 - (p/p0)^0.190284))."""
    return 0.3048 * 145366.45 * (1.0 - (np.asarray(p_hpa, float) / 1013.25) ** 0.190284)


def isa_temperature_textbook(p_hpa):
    return 288.15 - 0.0065 * isa_height_textbook(p_hpa)


def write(ds, path):
    ds.to_netcdf(path, engine="netcdf4")
    return path


def projected(levels, level_name="height", level_units="m", times=None, **variables):
    """A dataset on x (5) / y (4) in m with the given level coordinate; ``variables``: name -> (array, attrs)."""
    x = -200.0 + np.arange(5) * 100.0
    y = 300.0 + np.arange(4) * 50.0
    coords = {level_name: (level_name, np.asarray(levels, float), {"units": level_units}),
              "y": ("y", y, {"units": "m"}), "x": ("x", x, {"units": "m"})}
    dims = (level_name, "y", "x")
    if times is not None:
        coords["time"] = ("time", np.asarray(times, float), {"units": "seconds since 2024-06-01 12:00:00"})
        dims = ("time", *dims)
    return xr.Dataset({k: (dims, a, attrs) for k, (a, attrs) in variables.items()}, coords=coords)


def era5(pressure, *, z=None, t=None, w=None, u=None, v=None, times=(0.0, 1.0)):
    """An ERA5-like pressure-level export: (valid_time, pressure_level, latitude desc, longitude), hPa."""
    lat = (47.02 - np.arange(3) * 0.01)  # descending, as ERA5
    lon = 8.0 + np.arange(4) * 0.01
    shape = (len(times), len(pressure), lat.size, lon.size)
    zeros = np.zeros(shape)
    data = {"u": (zeros if u is None else u, {"units": "m s**-1"}),
            "v": (zeros if v is None else v, {"units": "m s**-1"})}
    if z is not None:
        data["z"] = (z, {"units": "m**2 s**-2", "standard_name": "geopotential"})
    if t is not None:
        data["t"] = (t, {"units": "K", "standard_name": "air_temperature"})
    if w is not None:
        data["w"] = (w, {"units": "Pa s**-1", "standard_name": "lagrangian_tendency_of_air_pressure"})
    dims = ("valid_time", "pressure_level", "latitude", "longitude")
    coords = {
        "valid_time": ("valid_time", np.asarray(times) * 3600.0, {"units": "seconds since 1970-01-01"}),
        "pressure_level": ("pressure_level", np.asarray(pressure, float), {"units": "hPa"}),
        "latitude": ("latitude", lat, {"units": "degrees_north"}),
        "longitude": ("longitude", lon, {"units": "degrees_east"}),
    }
    return xr.Dataset({k: (dims, a, attrs) for k, (a, attrs) in data.items()}, coords=coords)


def layer_heights(template):
    return template.grid.axis_centres()[2]


# ------------------------------------------------------------------------------------------------ height levels
def test_height_levels_linear_field_is_resampled_exactly(tmp_path):
    """u, v linear in height on 4 unevenly spaced height levels: every layer holds the analytic value."""
    h = np.array([10.0, 50.0, 100.0, 200.0])
    x = -200.0 + np.arange(5) * 100.0
    y = 300.0 + np.arange(4) * 50.0
    H, Y, X = np.meshgrid(h, y, x, indexing="ij")
    times = np.array([0.0, 3600.0])
    tt = times[:, None, None, None]
    u = 2.0 + 0.03 * H + 0.001 * X + 0 * tt + 0.5 * (tt > 0)
    v = -1.0 + 0.01 * H - 0.002 * Y + 0 * tt
    path = write(projected(h, times=times, u=(u, {"units": "m/s"}), v=(v, {"units": "m/s"})), tmp_path / "h.nc")
    ts = load_netcdf(path, levels="all", layer_m=5.0)
    assert len(ts) == 2
    for i, tpl in enumerate(ts):
        assert tpl.grid.ndim == 3 and tpl.components.shape == (3, 39, 4, 5)
        assert tpl.grid.spacing_m == pytest.approx((100.0, 50.0, 5.0))
        assert tpl.grid.origin == pytest.approx((-250.0, 275.0, 7.5))
        assert tpl.valid_from_s == pytest.approx(times[i])
        z = layer_heights(tpl)
        np.testing.assert_allclose(z, 10.0 + 5.0 * np.arange(39))
        xc, yc = tpl.grid.axis_centres()[:2]
        Z, Yc, Xc = np.meshgrid(z, yc, xc, indexing="ij")
        np.testing.assert_allclose(tpl.u, 2.0 + 0.03 * Z + 0.001 * Xc + 0.5 * i, atol=1e-6)
        np.testing.assert_allclose(tpl.v, -1.0 + 0.01 * Z - 0.002 * Yc, atol=1e-6)
        np.testing.assert_array_equal(tpl.w, 0.0)
        assert "height levels" in tpl.name and "w = 0" in tpl.name


def test_height_levels_default_layers_top_bottom_and_holding(tmp_path, caplog):
    h = np.array([200.0, 10.0, 100.0, 50.0])  # unsorted in the file: sorted by height
    H = np.broadcast_to(h[:, None, None], (4, 4, 5))
    path = write(projected(h, u=(0.1 * H, {"units": "m s-1"}), v=(0 * H, {"units": "m s-1"})), tmp_path / "h.nc")
    (tpl,) = load_netcdf(path, levels="all")
    z = layer_heights(tpl)
    # default: from the lowest to the highest level, layers no thicker than the smallest gap (40 m), both ends hit
    assert z[0] == pytest.approx(10.0) and z[-1] == pytest.approx(200.0)
    assert np.diff(z).max() <= 40.0 + 1e-9
    np.testing.assert_allclose(tpl.u, 0.1 * z[:, None, None] + 0 * tpl.u, atol=1e-6)
    with caplog.at_level(logging.WARNING):
        (low,) = load_netcdf(path, levels="all", bottom_m=0.0, top_m=300.0, layer_m=25.0)
    assert "beyond the levels" in caplog.text
    zl = layer_heights(low)
    np.testing.assert_allclose(zl, np.arange(13) * 25.0)
    expected = 0.1 * np.clip(zl, 10.0, 200.0)  # below the lowest and above the top the nearest level holds
    np.testing.assert_allclose(low.u[:, 0, 0], expected, atol=1e-6)


def test_selected_height_levels_km_and_datum(tmp_path):
    h_km = np.array([0.1, 0.5, 1.0, 2.0])
    H = np.broadcast_to(1000.0 * h_km[:, None, None], (4, 4, 5))
    path = write(projected(h_km, level_name="altitude", level_units="km",
                           u=(0.01 * H, {"units": "m s-1"}), v=(0 * H, {"units": "m s-1"})), tmp_path / "km.nc")
    (tpl,) = load_netcdf(path, levels=(0.5, 1.0, 2.0), layer_m=100.0, datum_m=400.0)
    z = layer_heights(tpl)
    np.testing.assert_allclose(z, 100.0 + 100.0 * np.arange(16))  # 500..2000 m minus the datum
    np.testing.assert_allclose(tpl.u[:, 1, 1], 0.01 * (z + 400.0), atol=1e-6)


# ------------------------------------------------------------------------------------------------ pressure levels
PRESSURE = np.array([500.0, 700.0, 850.0, 925.0, 1000.0])  # ascending pressure: DESCENDING height in the file


def test_pressure_levels_standard_atmosphere(tmp_path):
    h_isa = isa_height_textbook(PRESSURE)
    shape = (2, PRESSURE.size, 3, 4)
    u = np.broadcast_to(0.01 * h_isa[None, :, None, None], shape)
    ds = era5(PRESSURE, u=u)
    # a SURFACE geopotential (orography, no level dimension) is not the levels' height: ignored
    ds["z"] = (("latitude", "longitude"), np.full((3, 4), G0 * 450.0), {"units": "m**2 s**-2"})
    path = write(ds, tmp_path / "era5.nc")
    ts = load_netcdf(path, levels="all", lat0=47.0, lon0=8.0)
    assert len(ts) == 2 and ts[1].valid_from_s == pytest.approx(3600.0)
    for tpl in ts:
        assert "standard atmosphere" in tpl.name
        z = layer_heights(tpl)
        # the default layers run from the 1000 hPa to the 500 hPa height; u = 0.01 h there
        assert z[0] == pytest.approx(h_isa[-1], rel=0.01) and z[-1] == pytest.approx(h_isa[0], rel=0.01)
        heights_seen = tpl.u / 0.01  # u is linear in the test's ISA height: it gives the reader's height back
        np.testing.assert_allclose(heights_seen, np.broadcast_to(z[:, None, None], tpl.u.shape), rtol=0.01)
        assert tpl.grid.shape[1:] == (3, 4)


def test_pressure_levels_geopotential_per_column_and_time(tmp_path):
    """With z the heights are exactly z / g0, in every column and at every time."""
    ti, _, j, i = np.meshgrid(np.arange(2), np.arange(PRESSURE.size), np.arange(3), np.arange(4), indexing="ij")
    h = isa_height_textbook(PRESSURE)[None, :, None, None] + 40.0 * j + 25.0 * i + 60.0 * ti
    z = G0 * h
    lat = 47.02 - 0.01 * j  # the file's latitudes (descending): v carries them, so that a wrong flip shows
    u = 3.0 + 0.01 * h
    v = -0.002 * h + 100.0 * (lat - 47.0)
    path = write(era5(PRESSURE, z=z, u=u, v=v), tmp_path / "era5z.nc")
    ts = load_netcdf(path, levels="all", lat0=47.0, lon0=8.0, layer_m=50.0)
    assert len(ts) == 2
    for tpl in ts:
        assert "geopotential z/g0" in tpl.name
        zc = layer_heights(tpl)
        assert np.diff(zc) == pytest.approx(np.full(zc.size - 1, 50.0))
        # default bottom: the highest 1000 hPa height over all columns and times; top: the lowest 500 hPa height
        assert zc[0] == pytest.approx(h[:, -1].max())
        assert zc[-1] <= h[:, 0].min() + 1e-9
        Z = np.broadcast_to(zc[:, None, None], tpl.u.shape)
        lat_c = LatLonProjection(47.0, 8.0).lat_of_y(tpl.grid.axis_centres()[1])
        np.testing.assert_allclose(tpl.u, 3.0 + 0.01 * Z, atol=1e-6)
        np.testing.assert_allclose(tpl.v, -0.002 * Z + 100.0 * (lat_c[None, :, None] - 47.0), atol=1e-6)
    # without z the same file gives the standard atmosphere's heights: different values
    (isa,) = load_netcdf(write(era5(PRESSURE, u=u[:1], v=v[:1], times=(0.0,)), tmp_path / "isa.nc"),
                         levels="all", lat0=47.0, lon0=8.0)
    assert "standard atmosphere" in isa.name


def test_geopotential_height_in_metres_and_selected_pressures_in_pa(tmp_path):
    pa = PRESSURE * 100.0
    h = np.broadcast_to(isa_height_textbook(PRESSURE)[None, :, None, None] + 33.0, (1, 5, 3, 4))
    ds = era5(pa, u=0.01 * h, times=(0.0,))
    ds["pressure_level"].attrs["units"] = "Pa"
    ds["gh"] = (ds["u"].dims, np.asarray(h), {"units": "gpm", "standard_name": "geopotential_height"})
    path = write(ds, tmp_path / "gh.nc")
    (tpl,) = load_netcdf(path, levels=(850, 700, 500), lat0=47.0, lon0=8.0)  # hPa accepted for a file in Pa
    assert "geopotential height gh" in tpl.name
    z = layer_heights(tpl)
    assert z[0] == pytest.approx(h[0, 2, 0, 0]) and z[-1] == pytest.approx(h[0, 0, 0, 0])
    np.testing.assert_allclose(tpl.u, 0.01 * np.broadcast_to(z[:, None, None], tpl.u.shape), atol=1e-6)


# ------------------------------------------------------------------------------------------------ vertical wind
def omega_file(tmp_path, name, *, with_t):
    """Two pressure levels at exactly 1500 and 3000 m (z given) with omega -0.5 Pa/s (rising) and +0.2 (sinking)."""
    p = np.array([850.0, 700.0])
    shape = (1, 2, 3, 4)
    z = np.broadcast_to(G0 * np.array([1500.0, 3000.0])[None, :, None, None], shape)
    omega = np.broadcast_to(np.array([-0.5, 0.2])[None, :, None, None], shape)
    t = np.broadcast_to(np.array([280.0, 268.0])[None, :, None, None], shape) if with_t else None
    return write(era5(p, z=z, w=omega, t=t, times=(0.0,)), tmp_path / name), p


@pytest.mark.parametrize("with_t", [True, False])
def test_omega_to_w_sign_and_magnitude(tmp_path, with_t):
    path, p = omega_file(tmp_path, "omega.nc", with_t=with_t)
    (tpl,) = load_netcdf(path, levels="all", layer_m=1500.0, lat0=47.0, lon0=8.0)
    np.testing.assert_allclose(layer_heights(tpl), [1500.0, 3000.0])
    temperature = np.array([280.0, 268.0]) if with_t else isa_temperature_textbook(p)
    rho = 100.0 * p / (R_DRY * temperature)
    expected = -np.array([-0.5, 0.2]) / (rho * G0)
    assert tpl.w[0].min() > 0 and tpl.w[1].max() < 0  # rising air (omega < 0) is w > 0
    assert expected[0] == pytest.approx(0.0482, abs=0.003)  # about 5 cm/s per -0.5 Pa/s at 850 hPa
    np.testing.assert_allclose(tpl.w[:, 1, 2], expected, rtol=1e-9 if with_t else 1e-3)
    assert ("rho = p/(R t)" in tpl.name) == with_t
    assert ("rho of the standard atmosphere" in tpl.name) == (not with_t)


def test_vertical_wind_in_metres_per_second_and_explicit_names(tmp_path):
    h = np.array([10.0, 100.0, 300.0])
    H = np.broadcast_to(h[:, None, None], (3, 4, 5))
    wind = {"U": (0 * H + 1.0, {"units": "m s-1"}), "V": (0 * H, {"units": "m s-1"})}
    up = {"units": "m s-1", "standard_name": "upward_air_velocity"}
    path = write(projected(h, **wind, vert=(0 * H + 9.0, up), Wz=(0.001 * H, {"units": "cm/s"})), tmp_path / "w.nc")
    (tpl,) = load_netcdf(path, levels="all", variables=("U", "V", "Wz"), layer_m=10.0)
    np.testing.assert_allclose(tpl.w, 1e-5 * np.broadcast_to(layer_heights(tpl)[:, None, None], tpl.w.shape),
                               atol=1e-12)
    (auto,) = load_netcdf(path, levels="all", variables=("U", "V"), layer_m=10.0)  # by its standard_name
    np.testing.assert_allclose(auto.w, 9.0)
    assert "w from vert" in auto.name
    bad = write(projected(h, **wind, w=(0 * H, {"units": "furlongs"})), tmp_path / "bad.nc")
    with pytest.raises(ValueError, match="need a speed .* or a pressure velocity"):
        load_netcdf(bad, levels="all", variables=("U", "V"))


# ------------------------------------------------------------------------------------------------ refusals
def test_refusals_name_the_file(tmp_path):
    H1 = np.ones((1, 4, 5))
    single = write(projected([100.0], u=(H1, {"units": "m/s"}), v=(H1, {"units": "m/s"})), tmp_path / "one.nc")
    h = np.array([10.0, 50.0, 100.0, 200.0])
    H = np.broadcast_to(h[:, None, None], (4, 4, 5)).copy()
    ok = write(projected(h, u=(H, {"units": "m/s"}), v=(H, {"units": "m/s"})), tmp_path / "ok.nc")
    nan_u = H.copy()
    nan_u[2, 1, 1] = np.nan
    nan_file = write(projected(h, u=(nan_u, {"units": "m/s"}), v=(H, {"units": "m/s"})), tmp_path / "nan.nc")
    flat = write(latlon_free_2d(tmp_path), tmp_path / "flat.nc")
    z_bad = np.broadcast_to(G0 * isa_height_textbook(PRESSURE)[None, :, None, None], (1, 5, 3, 4)).copy()
    z_bad[0, 2, 1, 3] = z_bad[0, 3, 1, 3] - 1.0  # 850 hPa below 925 hPa in one column
    non_monotonic = write(era5(PRESSURE, z=z_bad, times=(0.0,)), tmp_path / "zbad.nc")
    z_nan = z_bad.copy()
    z_nan[0, 0, 0, 0] = np.nan
    nan_z = write(era5(PRESSURE, z=z_nan, times=(0.0,)), tmp_path / "znan.nc")
    cases = [
        (single, {"levels": "all"}, "at least 2 levels"),
        (ok, {"levels": (50.0,)}, "at least 2 levels"),
        (ok, {"levels": (50.0, 50.0)}, "a level twice"),
        (ok, {"levels": (50.0, 75.0)}, "level 75.0 not in"),
        (non_monotonic, {"levels": "all", "lat0": 47.0, "lon0": 8.0}, "not strictly increasing"),
        (nan_z, {"levels": "all", "lat0": 47.0, "lon0": 8.0}, "'z' has 1 missing/NaN"),
        (nan_file, {"levels": "all"}, "'u' has 1 missing/NaN"),
        (flat, {"levels": "all"}, "no level dimension"),
        (ok, {"levels": "all", "layer_m": 500.0}, "fewer than 2 layers"),
        (ok, {"levels": "all", "layer_m": 1e-3}, "at most 4096"),
        (ok, {"levels": "all", "bottom_m": 300.0}, "not above their bottom"),
    ]
    for path, options, needle in cases:
        with pytest.raises(ValueError, match=needle) as info:
            load_netcdf(path, **options)
        assert str(path) in str(info.value), (options, str(info.value))
        assert "\n" not in str(info.value)
    (filled,) = load_netcdf(nan_file, levels="all", fill_value=0.0, layer_m=10.0)  # fill_value as for 2-D
    assert np.isfinite(filled.components).all()
    unitless = projected(h, level_name="lev", level_units="", u=(H, {"units": "m/s"}), v=(H, {"units": "m/s"}))
    del unitless["lev"].attrs["units"]
    with pytest.raises(ValueError, match="needs pressure .* or height"):
        load_netcdf(write(unitless, tmp_path / "lev.nc"), levels="all")


def latlon_free_2d(tmp_path):
    x = np.arange(3) * 10.0
    y = np.arange(2) * 10.0
    zeros = np.zeros((2, 3))
    return xr.Dataset({"u": (("y", "x"), zeros, {"units": "m/s"}), "v": (("y", "x"), zeros, {"units": "m/s"})},
                      coords={"y": ("y", y, {"units": "m"}), "x": ("x", x, {"units": "m"})})


def test_option_refusals():
    for options, needle in [({"level": 850.0, "levels": "all"}, "not both"),
                            ({"layer_m": 10.0}, "add levels=all"),
                            ({"levels": "some"}, "'all' or level values"),
                            ({"levels": "all", "layer_m": -1.0}, "layer_m must be > 0"),
                            ({"levels": "all", "top_m": float("nan")}, "top_m must be a finite"),
                            ({"levels": "all", "bottom_m": 10.0, "top_m": 5.0}, "must be above bottom_m"),
                            ({"variables": ("u", "v", "w")}, "needs levels=")]:
        with pytest.raises(ValueError, match=needle):
            load_netcdf(Path(__file__).parents[1] / "drift_forecast" / "data" / "sample_forecast.nc", **options)


# ------------------------------------------------------------------------------------------------ spec, planning grid
def test_spec_syntax():
    assert split_file_spec("era5.nc:levels=all,layer_m=100,top_m=3000") == (
        Path("era5.nc"), {"levels": "all", "layer_m": 100.0, "top_m": 3000.0})
    assert split_file_spec("f.nc:levels=850/700/500,bottom_m=0,datum_m=420,variables=u/v/w")[1] == {
        "levels": (850.0, 700.0, 500.0), "bottom_m": 0.0, "datum_m": 420.0, "variables": ("u", "v", "w")}
    # after levels=, bare numbers separated by commas continue the list
    assert split_file_spec("f.nc:levels=850,700, 500,layer_m=50")[1] == {"levels": (850.0, 700.0, 500.0),
                                                                          "layer_m": 50.0}
    for bad, needle in [("f.nc:levels=abc", "bad levels"), ("f.nc:levels=all,850", "not key=value"),
                        ("f.nc:lat0=4,850", "not key=value"), ("f.nc:levels=850,x7", "nor a level value"),
                        ("f.nc:variables=a/b/c/d", "U/V"), ("f.nc:layer_m=ten", "bad layer_m")]:
        with pytest.raises(ValueError, match=needle):
            split_file_spec(bad)


def test_load_drift_spec_matches_arguments_and_resamples_on_a_3d_grid(tmp_path):
    h = np.array([0.0, 100.0, 200.0, 400.0])
    x = -200.0 + np.arange(5) * 100.0
    H, _, X = np.meshgrid(h, np.arange(4), x, indexing="ij")
    path = write(projected(h, u=(1.0 + 0.01 * H, {"units": "m/s"}), v=(0.001 * X, {"units": "m/s"})),
                 tmp_path / "f.nc")
    (a,) = load_drift(f"{path}:levels=all,layer_m=50,top_m=400")
    (b,) = load_netcdf(path, levels="all", layer_m=50.0, top_m=400.0)
    assert a.grid == b.grid
    np.testing.assert_array_equal(a.components, b.components)
    planning = GridSpec((-150.0, 300.0, 0.0), (25.0, 25.0, 20.0), (10, 6, 12))  # inside the file's extent
    (on,) = load_drift(f"{path}:levels=all,layer_m=50,bottom_m=-50,top_m=450", planning)
    assert on.grid == planning
    zc = planning.axis_centres()[2]
    np.testing.assert_allclose(on.u, 1.0 + 0.01 * np.broadcast_to(zc[:, None, None], planning.shape), atol=1e-9)


# ------------------------------------------------------------------------------------------------ codec 3-D
def test_template_through_the_codec_unchanged(tmp_path):
    codec = pytest.importorskip("drift_forecast.codec")
    path, _ = omega_file(tmp_path, "omega.nc", with_t=True)
    h = np.array([10.0, 50.0, 100.0, 200.0])
    H, Y, X = np.meshgrid(h, np.arange(4), np.arange(5), indexing="ij")
    hpath = write(projected(h, u=(0.03 * H + X, {"units": "m/s"}), v=(-0.01 * H + Y, {"units": "m/s"})),
                  tmp_path / "h.nc")
    (omega_tpl,) = load_netcdf(path, levels="all", layer_m=500.0, lat0=47.0, lon0=8.0)
    (height_tpl,) = load_netcdf(hpath, levels="all", layer_m=10.0)
    for tpl in (omega_tpl, height_tpl):
        msg = codec.template_to_msg(tpl)
        assert [f.name for f in msg.fields] == ["x", "y", "z", "u", "v", "w"]
        back = codec.template_from_msg(msg)
        assert back.grid.shape == tpl.grid.shape
        np.testing.assert_allclose(back.grid.spacing_m, tpl.grid.spacing_m, rtol=1e-5)
        np.testing.assert_allclose(back.grid.origin, tpl.grid.origin, rtol=0, atol=1e-3)
        np.testing.assert_array_equal(back.components, tpl.components.astype(np.float32).astype(np.float64))
