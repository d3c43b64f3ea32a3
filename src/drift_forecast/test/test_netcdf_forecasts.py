"""CF NetCDF forecasts: lat/lon and x/y, time, levels, descending latitude, units, errors."""

import logging
import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from drift_forecast.maps import default_demo_map
from drift_forecast.netcdf import LatLonProjection, load_netcdf, parse_cf_time_units, sample_forecast_path
from drift_forecast.scenarios import make_scenario
from drift_forecast.sources import load_drift
from hpf_common.grid import GridSpec


def latlon_dataset(*, descending=False, times=(0.0, 1.0, 2.0), time_units="hours since 2024-01-01 00:00:00",
                   levels=None, names=("u", "v"), lon=None, extra_dim=False):
    lat = 45.0 + np.arange(6) * 0.01
    lon = 7.0 + np.arange(8) * 0.01 if lon is None else np.asarray(lon)
    LON, LAT = np.meshgrid(lon, lat)
    dims, coords, shape = [], {}, []
    if extra_dim:
        dims.append("number")
        coords["number"] = ("number", [0])
        shape.append(1)
    if times is not None:
        dims.append("time")
        coords["time"] = ("time", np.asarray(times), {"units": time_units})
        shape.append(len(times))
    if levels is not None:
        dims.append("level")
        coords["level"] = ("level", np.asarray(levels, float), {"units": "hPa"})
        shape.append(len(levels))
    dims += ["latitude", "longitude"]
    shape += [lat.size, lon.size]
    # u depends on longitude, v on latitude, plus the time/level index, so that orientation errors show
    ti = np.arange(shape[-3]).reshape([-1, 1, 1]) if len(shape) > 2 else np.zeros((1, 1))
    u = np.broadcast_to((LON - 7.0) * 100.0 + ti, shape).astype(np.float32)
    v = np.broadcast_to((LAT - 45.0) * 100.0 + 0 * ti, shape).astype(np.float32)
    if descending:
        lat = lat[::-1]
        u, v = u[..., ::-1, :], v[..., ::-1, :]
    coords["latitude"] = ("latitude", lat, {"units": "degrees_north"})
    coords["longitude"] = ("longitude", lon, {"units": "degrees_east"})
    return xr.Dataset(
        {names[0]: (dims, u, {"units": "m s-1"}), names[1]: (dims, v, {"units": "m s-1"})}, coords=coords
    )


def write(ds, path):
    ds.to_netcdf(path, engine="netcdf4")
    return path


def test_projection_radii_match_wgs84():
    p = LatLonProjection(45.0, 0.0)
    # the classic series for WGS84 metres per degree at latitude phi
    phi = math.radians(45.0)
    lat_series = 111132.954 - 559.822 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)
    lon_series = 111412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi) + 0.118 * math.cos(5 * phi)
    assert p.metres_per_deg_lat == pytest.approx(lat_series, abs=0.5)
    assert p.metres_per_deg_lon == pytest.approx(lon_series, abs=0.5)
    assert p.x_of_lon(np.array([359.5]))[0] == pytest.approx(-0.5 * p.metres_per_deg_lon)
    np.testing.assert_allclose(p.lat_of_y(p.y_of_lat(np.array([45.3]))), [45.3])
    with pytest.raises(ValueError, match="lat0"):
        LatLonProjection(90.0, 0.0)


def test_projection_error_bound_against_haversine():
    """The documented bound tan|phi0| |dphi| holds for the east-west distance."""
    lat0 = 60.0
    p = LatLonProjection(lat0, 10.0)
    dphi_deg = 0.045  # ~5 km north of the reference
    lat = lat0 + dphi_deg
    x = p.x_of_lon(np.array([10.01]))[0]  # east-west distance as the projection sees it on this parallel
    phi = math.radians(lat)
    n = 6378137.0 / math.sqrt(1 - 6.69437999014e-3 * math.sin(phi) ** 2)
    true = n * math.cos(phi) * math.radians(0.01)  # along the parallel on the WGS84 ellipsoid
    rel = abs(x - true) / true
    bound = math.tan(math.radians(lat0)) * math.radians(dphi_deg)
    assert 0.5 * bound < rel <= 1.05 * bound


@pytest.mark.parametrize("descending", [False, True])
def test_latlon_with_time(tmp_path, descending):
    path = write(latlon_dataset(descending=descending), tmp_path / "f.nc")
    ts = load_netcdf(path)
    assert [t.valid_from_s for t in ts] == [0.0, 3600.0, 7200.0]
    g = ts[0].grid
    assert g.shape == (6, 8)
    # reference = domain centre, so the grid is centred on (0, 0)
    assert g.origin[0] + g.size_m[0] / 2 == pytest.approx(0.0, abs=1e-6)
    assert g.origin[1] + g.size_m[1] / 2 == pytest.approx(0.0, abs=1e-6)
    proj = LatLonProjection(45.025, 7.035)
    assert g.spacing_m[1] == pytest.approx(0.01 * proj.metres_per_deg_lat, rel=1e-9)
    assert g.spacing_m[0] == pytest.approx(0.01 * proj.metres_per_deg_lon, rel=1e-9)
    x, y = g.cell_centres()
    lon, lat = proj.lon_of_x(x), proj.lat_of_y(y)
    for i, t in enumerate(ts):
        np.testing.assert_allclose(t.u, (lon - 7.0) * 100 + i, atol=1e-4)
        np.testing.assert_allclose(t.v, (lat - 45.0) * 100, atol=1e-4)


def test_descending_equals_ascending(tmp_path):
    a = load_netcdf(write(latlon_dataset(descending=False), tmp_path / "a.nc"))
    b = load_netcdf(write(latlon_dataset(descending=True), tmp_path / "b.nc"))
    for ta, tb in zip(a, b):
        assert ta.grid == tb.grid
        np.testing.assert_array_equal(ta.components, tb.components)


def test_latlon_without_time_and_reference_point(tmp_path):
    path = write(latlon_dataset(times=None), tmp_path / "f.nc")
    (t,) = load_netcdf(path, lat0=45.0, lon0=7.0)
    assert t.valid_from_s is None
    assert t.grid.origin[0] == pytest.approx(-0.005 * LatLonProjection(45, 7).metres_per_deg_lon)
    assert t.grid.origin[1] == pytest.approx(-0.005 * LatLonProjection(45, 7).metres_per_deg_lat)


def test_reference_from_global_attributes(tmp_path):
    ds = latlon_dataset(times=None)
    ds.attrs.update(reference_latitude=45.0, reference_longitude=7.0)
    (t,) = load_netcdf(write(ds, tmp_path / "f.nc"))
    (ref,) = load_netcdf(tmp_path / "f.nc", lat0=45.0, lon0=7.0)
    assert t.grid == ref.grid


def test_longitudes_0_360_across_the_seam(tmp_path):
    lon = np.array([359.97, 359.98, 359.99, 0.0, 0.01, 0.02])
    ds = latlon_dataset(times=None, lon=lon)
    (t,) = load_netcdf(write(ds, tmp_path / "seam.nc"), lat0=45.0, lon0=0.0)
    assert t.grid.shape == (6, 6)
    first_x = t.grid.origin[0] + 0.5 * t.grid.spacing_m[0]
    assert first_x == pytest.approx(-0.03 * LatLonProjection(45, 0).metres_per_deg_lon)


def test_levels(tmp_path):
    path = write(latlon_dataset(levels=[1000, 925, 850], times=(0.0, 6.0)), tmp_path / "lev.nc")
    with pytest.raises(ValueError, match=r"several levels in 'level': \[1000.0, 925.0, 850.0\] hPa"):
        load_netcdf(path)
    with pytest.raises(ValueError, match="level 500"):
        load_netcdf(path, level=500)
    ts = load_netcdf(path, level=925)
    assert len(ts) == 2 and ts[0].name.endswith("@925hPa[0]")
    # the test data's u carries the index along the dim before (lat, lon): here the level index
    assert ts[0].u[0, 0] == pytest.approx(1.0, abs=1e-4)


def test_pa_levels_accept_hpa(tmp_path):
    ds = latlon_dataset(levels=[100000.0, 85000.0], times=None)
    ds["level"].attrs["units"] = "Pa"
    (t,) = load_netcdf(write(ds, tmp_path / "pa.nc"), level=850)
    assert t.u[0, 0] == pytest.approx(1.0, abs=1e-4)


def test_level_given_without_levels(tmp_path):
    with pytest.raises(ValueError, match="no level dimension"):
        load_netcdf(write(latlon_dataset(), tmp_path / "f.nc"), level=850)


def test_single_level_and_extra_size_one_dims_are_squeezed(tmp_path):
    ts = load_netcdf(write(latlon_dataset(levels=[850], extra_dim=True), tmp_path / "f.nc"))
    assert len(ts) == 3
    ts2 = load_netcdf(tmp_path / "f.nc", level=850)
    np.testing.assert_array_equal(ts[2].components, ts2[2].components)


def projected_dataset(units="m", times=None):
    x = 5.0 + np.arange(10) * 10.0
    y = 5.0 + np.arange(7) * 10.0
    X, Y = np.meshgrid(x, y)
    scale = 1000.0 if units == "km" else 1.0
    coords = {"x": ("x", x / scale, {"units": units}), "y": ("y", y / scale, {"units": units})}
    dims = ("y", "x")
    u, v = 0.01 * X, 0.02 * Y
    if times is not None:
        coords["time"] = ("time", np.asarray(times), {"units": "seconds since 2000-01-01T00:00:00Z"})
        dims = ("time", "y", "x")
        u, v = np.stack([u] * len(times)), np.stack([v] * len(times))
    return xr.Dataset(
        {"eastward_wind": (dims, u, {"units": "m/s"}), "northward_wind": (dims, v, {"units": "m/s"})}, coords=coords
    )


@pytest.mark.parametrize("units", ["m", "km"])
def test_projected_xy_without_time(tmp_path, units):
    (t,) = load_netcdf(write(projected_dataset(units), tmp_path / "xy.nc"))
    assert t.grid == GridSpec((0.0, 0.0), (10.0, 10.0), (7, 10))
    x, y = t.grid.cell_centres()
    np.testing.assert_allclose(t.u, 0.01 * x)
    np.testing.assert_allclose(t.v, 0.02 * y)
    assert t.valid_from_s is None


def test_projected_xy_with_time_absolute_and_relative(tmp_path):
    path = write(projected_dataset(times=[10.0, 70.0]), tmp_path / "xyt.nc")
    assert [t.valid_from_s for t in load_netcdf(path)] == [0.0, 60.0]
    epoch_2000 = 946684800.0
    assert [t.valid_from_s for t in load_netcdf(path, absolute_time=True)] == [epoch_2000 + 10, epoch_2000 + 70]
    with pytest.raises(ValueError, match="lat0/lon0 apply to lat/lon"):
        load_netcdf(path, lat0=45.0)


def test_speed_units_converted(tmp_path):
    ds = projected_dataset()
    ds["eastward_wind"].attrs["units"] = "knots"
    ds["northward_wind"].attrs["units"] = "cm/s"
    (t,) = load_netcdf(write(ds, tmp_path / "kn.nc"))
    x, y = t.grid.cell_centres()
    np.testing.assert_allclose(t.u, 0.01 * x * 0.514444)
    np.testing.assert_allclose(t.v, 0.0002 * y)
    ds["eastward_wind"].attrs["units"] = "K"
    with pytest.raises(ValueError, match="units 'k'"):
        load_netcdf(write(ds, tmp_path / "bad_units.nc"))


def test_variables_by_standard_name_and_explicit(tmp_path):
    ds = projected_dataset().rename({"eastward_wind": "UGRD_850mb", "northward_wind": "VGRD_850mb"})
    path = write(ds, tmp_path / "gfs.nc")
    with pytest.raises(ValueError, match="no velocity variables found") as info:
        load_netcdf(path)
    assert "UGRD_850mb" in str(info.value) and "variables=(U, V)" in str(info.value)
    (t,) = load_netcdf(path, variables=("UGRD_850mb", "VGRD_850mb"))
    assert t.u.max() > 0
    with pytest.raises(ValueError, match=r"variables \['nope'\] not found"):
        load_netcdf(path, variables=("UGRD_850mb", "nope"))
    ds["UGRD_850mb"].attrs["standard_name"] = "eastward_wind"
    ds["VGRD_850mb"].attrs["standard_name"] = "northward_wind"
    (t2,) = load_netcdf(write(ds, tmp_path / "std.nc"))
    np.testing.assert_array_equal(t.components, t2.components)


def test_ocean_currents_with_land(tmp_path):
    ds = latlon_dataset(times=None, names=("water_u", "water_v"))
    ds["water_u"][0, 0] = np.nan
    path = write(ds, tmp_path / "hycom.nc")
    with pytest.raises(ValueError, match="1 missing/NaN values; pass fill_value=0.0"):
        load_netcdf(path)
    (t,) = load_netcdf(path, fill_value=0.0)
    assert t.u[0, 0] == 0.0 and np.all(np.isfinite(t.components))


@pytest.mark.parametrize(
    ("units", "per", "ref"),
    [
        ("seconds since 1970-01-01", 1.0, 0.0),
        ("hours since 1900-01-01 00:00:00.0", 3600.0, -2208988800.0),
        ("days since 2000-1-1 0:0:0", 86400.0, 946684800.0),
        ("minutes since 2000-01-01T06:00:00Z", 60.0, 946684800.0 + 6 * 3600),
        ("hours since 2000-01-01 06:00:00 +02:00", 3600.0, 946684800.0 + 4 * 3600),
        ("seconds since 1970-01-01 00:00:00.0 0:00", 1.0, 0.0),  # wgrib2 -netcdf
        ("hours since 2000-01-01 00:00:00 -0600", 3600.0, 946684800.0 + 6 * 3600),
    ],
)
def test_parse_cf_time_units(units, per, ref):
    assert parse_cf_time_units(units) == (per, pytest.approx(ref))


@pytest.mark.parametrize("units", ["months since 2000-01-01", "hours", "since 2000-01-01", "hours since 2000-13-01"])
def test_parse_cf_time_units_rejects(units):
    with pytest.raises(ValueError, match="time units"):
        parse_cf_time_units(units)


def test_non_standard_calendar(tmp_path):
    ds = latlon_dataset(times=(0.0, 1.0), time_units="days since 0001-01-01")
    ds["time"].attrs["calendar"] = "noleap"
    path = write(ds, tmp_path / "noleap.nc")
    assert [t.valid_from_s for t in load_netcdf(path)] == [0.0, 86400.0]
    with pytest.raises(ValueError, match="standard calendar"):
        load_netcdf(path, absolute_time=True)


def test_time_errors(tmp_path):
    with pytest.raises(ValueError, match="strictly increasing"):
        load_netcdf(write(latlon_dataset(times=(1.0, 1.0)), tmp_path / "t.nc"))
    with pytest.raises(ValueError, match="no time coordinate"):
        load_netcdf(write(latlon_dataset(times=None), tmp_path / "nt.nc"), absolute_time=True)


def test_bad_files(tmp_path, rejects_missing_and_junk):
    rejects_missing_and_junk(load_netcdf, ".nc", b"not a netcdf file at all", "junk.nc: not a readable NetCDF")
    ds = latlon_dataset(times=None)
    ds = ds.assign_coords(latitude=("latitude", [45.0, 45.01, 45.03, 45.04, 45.05, 45.06], {"units": "degrees_north"}))
    with pytest.raises(ValueError, match="not a regular grid"):
        load_netcdf(write(ds, tmp_path / "irregular.nc"))
    one_d = xr.Dataset({"u": ("x", np.zeros(3)), "v": ("x", np.zeros(3))}, coords={"x": [0.0, 1.0, 2.0]})
    with pytest.raises(ValueError, match="at least 2 dimensions"):
        load_netcdf(write(one_d, tmp_path / "oned.nc"))
    swapped = latlon_dataset(times=None).transpose("longitude", "latitude")
    with pytest.raises(ValueError, match="expected"):
        load_netcdf(write(swapped, tmp_path / "swapped.nc"))


def test_load_drift_passes_options_and_resamples(tmp_path, caplog):
    path = write(latlon_dataset(levels=[1000, 850]), tmp_path / "f.nc")
    planning = GridSpec.square((-100.0, -100.0), 20.0, (10, 10))  # inside the ~5.5 km file extent
    with caplog.at_level(logging.WARNING):
        ts = load_drift(str(path), planning, level=850, valid_from_s=100.0)
    assert "outside" not in caplog.text
    assert [t.valid_from_s for t in ts] == [100.0, 3700.0, 7300.0]
    assert all(t.grid == planning for t in ts)


def test_sample_forecast_is_a_moving_vortex_over_the_demo_map():
    path = sample_forecast_path()
    assert path.exists() and path.stat().st_size < 200_000
    with pytest.raises(ValueError, match="several levels"):
        load_netcdf(path)
    demo = default_demo_map().grid
    ts = load_drift(str(path), demo, level=1000)
    assert [t.valid_from_s for t in ts] == [0.0, 30.0, 60.0, 90.0, 120.0, 150.0]
    assert all(t.grid == demo for t in ts)
    raw = load_netcdf(path, level=925)
    assert raw[0].grid.contains(np.array([[0.0, 0.0], [1000.0, 1000.0]])).all()  # covers the whole demo map
    for t in raw:
        assert t.speed.max() == pytest.approx(7.5, abs=0.02)
    # the eye moves from (300, 350) to (650, 600), and turns counter-clockwise
    first, last = ts[0], ts[-1]
    x, y = demo.cell_centres()
    for t, (cx, cy) in ((first, (300.0, 350.0)), (last, (650.0, 600.0))):
        i, j = np.unravel_index(np.argmin(t.speed + 1e3 * (np.hypot(x - cx, y - cy) > 100)), t.speed.shape)
        assert math.hypot(x[i, j] - cx, y[i, j] - cy) < 15.0
        ref = make_scenario(f"vortex:model=lamb-oseen,strength=6,core_radius=150,cx={cx},cy={cy}", demo)
        np.testing.assert_allclose(t.components, ref.components, atol=0.15)


def test_core_modules_import_without_rclpy(imports_without_rclpy):
    imports_without_rclpy("drift_forecast.scenarios", "drift_forecast.sources", "drift_forecast.maps",
                          "drift_forecast.netcdf")


def test_file_spec_options(tmp_path):
    from drift_forecast.sources import is_file_spec, split_file_spec

    assert is_file_spec("a/b.nc:level=850") and is_file_spec("B.NC") and not is_file_spec("vortex:strength=3")
    path, opts = split_file_spec("dir/f.nc:level=850, lat0=47.5,lon0=8,absolute_time=yes,variables=UGRD/VGRD")
    assert path == Path("dir/f.nc")
    assert opts == {"level": 850.0, "lat0": 47.5, "lon0": 8.0, "absolute_time": True, "variables": ("UGRD", "VGRD")}
    assert split_file_spec("f.nc:") == (Path("f.nc"), {})
    for bad, needle in [("f.nc:level", "not key=value"), ("f.nc:height=3", "unknown file option"),
                        ("f.nc:level=abc", "bad level"), ("f.nc:absolute_time=maybe", "bad absolute_time"),
                        ("f.nc:variables=u", "U/V"), ("f.nc:level=1,level=2", "twice")]:
        with pytest.raises(ValueError, match=needle):
            split_file_spec(bad)
    path = write(latlon_dataset(levels=[1000, 850]), tmp_path / "lev.nc")
    a = load_drift(f"{path}:level=850")
    b = load_drift(path, level=850)
    for ta, tb in zip(a, b):
        np.testing.assert_array_equal(ta.components, tb.components)
    with pytest.raises(ValueError, match="both in the spec and as arguments"):
        load_drift(f"{path}:level=850", level=1000)
    with pytest.raises(ValueError, match="NetCDF files only"):
        load_drift(f"{tmp_path / 'x.npz'}:level=850")


def test_era5_cds_layout_with_auxiliary_coords(tmp_path):
    ds = latlon_dataset(descending=True, times=(0, 3600, 7200), time_units="seconds since 1970-01-01")
    ds = ds.rename({"time": "valid_time"}).assign_coords(
        number=0, expver=("valid_time", np.array(["0001", "0001", "0005"]))
    )
    ts = load_netcdf(write(ds, tmp_path / "era5.nc"), absolute_time=True)
    assert [t.valid_from_s for t in ts] == [0.0, 3600.0, 7200.0]


def _superblock_v0(eof: int, user_block: int = 0) -> bytes:
    """An HDF5 superblock, version 0, 8-byte addresses (as HDF5 1.8's default), after ``user_block`` bytes."""
    undefined = (2**64 - 1).to_bytes(8, "little")
    return (b"\0" * user_block + b"\x89HDF\r\n\x1a\n" + bytes([0, 0, 0, 0, 0, 8, 8, 0]) + b"\x04\x00\x10\x00"
            + b"\0" * 4 + user_block.to_bytes(8, "little") + undefined + eof.to_bytes(8, "little") + undefined)


@pytest.mark.parametrize("fmt", ["NETCDF4", "NETCDF4_CLASSIC", "NETCDF3_CLASSIC", "NETCDF3_64BIT",
                                 "NETCDF3_64BIT_DATA"])
def test_not_netcdf_and_truncated_files_are_one_clear_line(tmp_path, fmt):
    from drift_forecast.netcdf import check_netcdf_file

    def error(path, **options):
        with pytest.raises(ValueError) as info:
            load_netcdf(path, **options)
        text = str(info.value)
        assert "\n" not in text and "IO backends" not in text and text.startswith(f"drift file {path}: "), text
        return text

    text = tmp_path / "wind.nc"
    text.write_text("u,v\n1.0,2.0\n")
    assert "not a readable NetCDF file: no NetCDF-4/HDF5 or classic CDF header (it starts with b'u,v\\n1.0,')" in \
        error(text)
    empty = tmp_path / "empty.nc"
    empty.write_bytes(b"")
    assert "it is empty" in error(empty)
    # every NetCDF flavour, with a record (unlimited) time dimension and a fixed one: whole it loads, cut it does not
    ds = latlon_dataset(times=(0.0, 1.0, 2.0, 3.0))
    for unlimited in (None, ["time"]):
        whole = tmp_path / f"whole-{unlimited is None}.nc"
        ds.to_netcdf(whole, engine="netcdf4", format=fmt, unlimited_dims=unlimited)
        assert len(load_netcdf(whole)) == 4
        data = whole.read_bytes()
        for keep in (len(data) // 2, len(data) - 1, 10):
            cut = tmp_path / f"cut{keep}.nc"
            cut.write_bytes(data[:keep])
            assert "not a readable NetCDF file: truncated" in error(cut), keep
        assert f"({len(data) // 2} bytes of the {len(data)} its NetCDF" in error(tmp_path / f"cut{len(data) // 2}.nc")
    # a version-0 superblock (HDF5 1.8 and older) behind a 512-byte user block
    old = tmp_path / "old.nc"
    old.write_bytes(_superblock_v0(eof=1000, user_block=512).ljust(900, b"\0"))
    assert "truncated (900 bytes of the 1512 its NetCDF-4/HDF5 superblock declares)" in error(old)
    old.write_bytes(_superblock_v0(eof=1000, user_block=512).ljust(1512, b"\0"))
    check_netcdf_file(old, "old.nc")  # as long as the superblock says: passes the check
