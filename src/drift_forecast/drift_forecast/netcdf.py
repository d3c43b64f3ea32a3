"""Drift templates from CF-style NetCDF forecasts (ERA5, GFS, HYCOM, CMEMS and the like).

What is read
------------
- Velocity variables, the first pair found (names case-insensitive, then the
  ``standard_name`` attribute): ``u``/``v``, ``eastward_wind``/``northward_wind``,
  ``water_u``/``water_v``, ``eastward_sea_water_velocity``/``northward_sea_water_velocity``,
  ``uo``/``vo``, ``u10``/``v10``, ``x_wind``/``y_wind``; or any pair given with
  ``variables=(U, V)`` (e.g. ``UGRD_850mb``/``VGRD_850mb`` from ``wgrib2 -netcdf``).
  Units m/s, or converted from ``cm/s``, ``km/h``, ``knots``.
- Dimensions ``(time?, level?, y, x)`` in any order that ends with the two horizontal
  ones; other dimensions must have size 1 (ERA5's ``number``, ``expver``...).
- Horizontal coordinates either projected (``x``/``y`` in m or km) or geographic
  (``latitude``/``longitude``, ``lat``/``lon``, degrees, either direction, longitudes
  in -180..180 or 0..360, also across the 0/360 seam).
- Levels (``pressure_level``, ``level``, ``isobaricInhPa``, ``plev``, ``lev``,
  ``height``, ``altitude``, ``depth``, ``z``...): choose one with ``level=`` in the file's
  units (hPa for ERA5; a file in Pa also accepts hPa values); a single level is taken
  as it is.
- Several levels, ``levels="all"`` or ``levels=(850, 700, 500)``: one 3-D template
  ``(u, v, w)`` per time instead (next section).
- Time (a dimension whose coordinate has CF units ``<unit> since <date>``, e.g.
  ``time``, ``valid_time``, ``MT``): one template per time, ``valid_from_s`` = seconds
  since the FIRST time, or absolute POSIX seconds with ``absolute_time=True``.

Several levels: one 3-D template per time
-----------------------------------------
With ``levels`` the chosen levels (at least 2) become one 3-D template on
``(nz, ny, nx)``, components ``(u, v, w)`` (the ``.npz`` 3-D layout):

- Level heights, m: height levels (units m or km; ``positive: down`` / ``depth``
  negated) are z as they are (above the ground for ERA5's height-above-ground
  products); pressure levels (hPa, Pa, mb: ERA5 ``pressure_level``, cfgrib
  ``isobaricInhPa``, CMIP ``plev``) are the geopotential height of the file's
  geopotential, ``z / g0`` with ``g0 = 9.80665`` (``z``/``geopotential`` in m^2/s^2,
  or ``gh``/``zg`` in m), column by column and time by time, when the file carries
  it, else the pressure altitude of the ICAO standard atmosphere. ``datum_m`` is
  subtracted. Levels are sorted by height; every column must be strictly increasing.
- Uniform layers: GridSpec has one spacing per axis, so the levels are resampled
  LINEARLY in height, column by column, onto layer centres ``bottom_m + k layer_m``
  (k = 0, 1, ... while <= ``top_m``). Defaults: bottom = the highest lowest level over
  all columns and times, top = the lowest top level, layers = the smallest mean gap
  between levels or less, fitted so that both ends are layer centres. Outside the
  levels the nearest level holds (with a warning).
- w: the file's vertical wind (``w``, ``omega``, ``wap``, ``wa``, standard names
  ``lagrangian_tendency_of_air_pressure``/``upward_air_velocity``, or the third name of
  ``variables``). In m/s it is taken as it is; a pressure velocity omega (Pa/s, ERA5's
  ``w``) is converted with ``w = -omega / (rho g0)``, ``rho = p / (R_d T)`` with T the
  file's temperature (``t``, ``ta``, ``air_temperature``; K or degC) when present,
  else the standard atmosphere's at that pressure. No vertical wind: w = 0.
- The template name and an INFO log say where the heights and w came from.
- Refused (``ValueError`` naming the file): fewer than 2 levels, a level twice,
  heights not strictly increasing in some column, NaN in the heights or temperature
  (NaN in the wind: as for 2-D, unless ``fill_value``), fewer than 2 or more than
  :data:`MAX_LAYERS` layers, level units that are neither pressure nor height.

Geographic coordinates to the ``map`` frame (ENU, m)
----------------------------------------------------
A local equirectangular projection about the reference point (phi0, lambda0), with
the WGS84 radii of curvature at phi0 (meridional M0, prime vertical N0)::

    x = N0 cos(phi0) (lambda - lambda0),   y = M0 (phi - phi0)      (angles in radians)

The reference point is ``lat0``/``lon0`` when given, else the file's global attributes
``reference_latitude``/``reference_longitude`` when present, else the domain centre.
Its position in the ``map`` frame is (0, 0). Error bound: the east-west scale is exact
on the parallel phi0 and off by the factor cos(phi)/cos(phi0) elsewhere, so distances
carry a relative error of about ``tan|phi0| * |phi - phi0|`` (radians) east-west and
below ``1.5 e^2 |sin 2 phi0| |phi - phi0| < 0.01 |phi - phi0|`` north-south; e.g. for a
10 km domain at 60 N: 0.14 %, 1.4 m at 1 km from the reference. The meridian
convergence (grid north vs true north, ``|Delta lambda| sin phi0``) is ignored, so the
wind's east/north components are used as map x/y. Use a projected file for domains
larger than ~100 km.
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
import os
import re
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.wind_profile import STANDARD_GRAVITY, geopotential_height_m, isa_height_m, omega_to_w_mps

from .axes import grid_from_axes

__all__ = [
    "LatLonProjection",
    "check_netcdf_file",
    "load_netcdf",
    "parse_cf_time_units",
    "sample_forecast_path",
    "VELOCITY_PAIRS",
    "MAX_LAYERS",
    "isa_pressure_hpa",
    "isa_temperature_k",
    "resample_levels",
]

_LOG = logging.getLogger(__name__)

#: WGS84 semi-major axis (m) and first eccentricity squared.
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3

#: Velocity variable pairs tried in order (names, case-insensitive, then standard_name).
VELOCITY_PAIRS: tuple[tuple[str, str], ...] = (
    ("u", "v"),
    ("eastward_wind", "northward_wind"),
    ("water_u", "water_v"),
    ("eastward_sea_water_velocity", "northward_sea_water_velocity"),
    ("uo", "vo"),
    ("u10", "v10"),
    ("x_wind", "y_wind"),
)

_LAT_NAMES = ("latitude", "lat", "nav_lat", "y_lat")
_LON_NAMES = ("longitude", "lon", "nav_lon", "x_lon")
_LEVEL_NAMES = (
    "level", "pressure_level", "isobaricinhpa", "plev", "lev", "height", "altitude", "depth", "z", "levels", "pressure",
    "heightaboveground",
)

_SPEED_UNITS = {
    "m s-1": 1.0, "m/s": 1.0, "m s**-1": 1.0, "m s^-1": 1.0, "ms-1": 1.0, "m.s-1": 1.0, "meter/second": 1.0,
    "meters/second": 1.0, "metre/second": 1.0, "metres/second": 1.0, "meter second-1": 1.0, "m sec-1": 1.0,
    "cm/s": 0.01, "cm s-1": 0.01, "km/h": 1.0 / 3.6, "kt": 0.514444, "kts": 0.514444, "knots": 0.514444,
    "knot": 0.514444,
}
_LENGTH_UNITS = {"m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0, "km": 1000.0}
_TIME_UNITS = {
    "second": 1.0, "seconds": 1.0, "sec": 1.0, "secs": 1.0, "s": 1.0, "minute": 60.0, "minutes": 60.0, "min": 60.0,
    "mins": 60.0, "hour": 3600.0, "hours": 3600.0, "hr": 3600.0, "hrs": 3600.0, "h": 3600.0, "day": 86400.0,
    "days": 86400.0, "d": 86400.0,
}
_STANDARD_CALENDARS = ("standard", "gregorian", "proleptic_gregorian", "")
_TIME_UNITS_RE = re.compile(
    r"^\s*(?P<unit>[a-zA-Z]+)\s+since\s+(?P<y>-?\d{1,4})-(?P<mo>\d{1,2})-(?P<d>\d{1,2})"
    r"(?:[ T]+(?P<h>\d{1,2}):(?P<mi>\d{1,2})(?::(?P<s>\d{1,2}(?:\.\d*)?))?)?"
    r"\s*(?P<tz>Z|UTC|GMT|[+-]?\d{1,2}(?::?\d{2})?)?\s*$"
)


def sample_forecast_path() -> Path:
    """Path of the shipped sample forecast (``data/sample_forecast.nc``, see scripts/make_sample_forecast.py)."""
    return Path(str(resources.files("drift_forecast") / "data" / "sample_forecast.nc"))


def parse_cf_time_units(units: str) -> tuple[float, float]:
    """Parse CF time units ``'<unit> since <date>[ <time>][ <tz>]'``.

    Returns
    -------
    tuple of float
        (seconds per unit, POSIX seconds of the reference date).

    Raises
    ------
    ValueError
        On anything else, including calendar-dependent units (months, years).
    """
    m = _TIME_UNITS_RE.match(str(units))
    if not m:
        raise ValueError(f"time units {units!r} are not CF '<unit> since <date>'")
    unit = m["unit"].lower()
    if unit not in _TIME_UNITS:
        raise ValueError(f"time units {units!r}: unit {m['unit']!r} is not seconds/minutes/hours/days")
    seconds = float(m["s"] or 0.0)
    tz = _dt.UTC
    if m["tz"] and m["tz"] not in ("Z", "UTC", "GMT"):
        sign = -1 if m["tz"].startswith("-") else 1
        digits = m["tz"].lstrip("+-").replace(":", "")
        hours, minutes = (int(digits[:-2] or 0), int(digits[-2:])) if len(digits) > 2 else (int(digits), 0)
        tz = _dt.timezone(sign * _dt.timedelta(hours=hours, minutes=minutes))
    try:
        ref = _dt.datetime(int(m["y"]), int(m["mo"]), int(m["d"]), int(m["h"] or 0), int(m["mi"] or 0), tzinfo=tz)
    except ValueError as exc:
        raise ValueError(f"time units {units!r}: bad reference date ({exc})") from None
    return _TIME_UNITS[unit], ref.timestamp() + seconds


class LatLonProjection:
    """Local equirectangular projection about (lat0, lon0) with WGS84 radii (module docstring).

    Parameters
    ----------
    lat0_deg, lon0_deg : float
        Reference point, mapped to (0, 0).
    """

    def __init__(self, lat0_deg: float, lon0_deg: float) -> None:
        if not (math.isfinite(lat0_deg) and -89.0 <= lat0_deg <= 89.0):
            raise ValueError(f"lat0 must be a latitude in -89..89 degrees, got {lat0_deg!r}")
        if not math.isfinite(lon0_deg):
            raise ValueError(f"lon0 must be finite, got {lon0_deg!r}")
        self.lat0_deg = float(lat0_deg)
        self.lon0_deg = float(lon0_deg)
        phi0 = math.radians(lat0_deg)
        w = math.sqrt(1.0 - WGS84_E2 * math.sin(phi0) ** 2)
        self.n0_m = WGS84_A_M / w  # prime vertical radius of curvature
        self.m0_m = WGS84_A_M * (1.0 - WGS84_E2) / w**3  # meridional radius of curvature
        self.metres_per_deg_lon = math.radians(1.0) * self.n0_m * math.cos(phi0)
        self.metres_per_deg_lat = math.radians(1.0) * self.m0_m

    def x_of_lon(self, lon_deg: np.ndarray) -> np.ndarray:
        """East (m) of longitudes (deg), wrapped to within 180 deg of lon0."""
        d = (np.asarray(lon_deg, dtype=np.float64) - self.lon0_deg + 180.0) % 360.0 - 180.0
        return d * self.metres_per_deg_lon

    def y_of_lat(self, lat_deg: np.ndarray) -> np.ndarray:
        """North (m) of latitudes (deg)."""
        return (np.asarray(lat_deg, dtype=np.float64) - self.lat0_deg) * self.metres_per_deg_lat

    def lon_of_x(self, x_m: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`x_of_lon` (deg, not wrapped)."""
        return self.lon0_deg + np.asarray(x_m, dtype=np.float64) / self.metres_per_deg_lon

    def lat_of_y(self, y_m: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`y_of_lat` (deg)."""
        return self.lat0_deg + np.asarray(y_m, dtype=np.float64) / self.metres_per_deg_lat


def _attr(obj: Any, key: str) -> str:
    return str(obj.attrs.get(key, "")).strip()


def _find_pair(ds: Any, variables: Sequence[str] | None, where: str) -> tuple[str, str]:
    names = list(ds.data_vars)
    if variables is not None:
        if isinstance(variables, str) or len(variables) != 2:
            raise ValueError(f"variables must be a pair of names (U, V), got {variables!r}")
        missing = [v for v in variables if v not in ds.variables]
        if missing:
            raise ValueError(f"{where}: variables {missing} not found; it has {names}")
        return str(variables[0]), str(variables[1])
    lower = {str(n).lower(): str(n) for n in names}
    for u, v in VELOCITY_PAIRS:
        if u in lower and v in lower:
            return lower[u], lower[v]
    by_std = {_attr(ds[n], "standard_name").lower(): str(n) for n in names}
    for u, v in VELOCITY_PAIRS:
        if u in by_std and v in by_std:
            return by_std[u], by_std[v]
    tried = ", ".join(f"{u}/{v}" for u, v in VELOCITY_PAIRS)
    raise ValueError(f"{where}: no velocity variables found (tried {tried}; it has {names}); pass variables=(U, V)")


def _coord_values(ds: Any, dim: str, where: str) -> tuple[np.ndarray, Any]:
    if dim in ds.coords or dim in ds.variables:
        c = ds[dim]
        if c.ndim != 1:
            raise ValueError(f"{where}: coordinate {dim!r} must be 1-D (curvilinear grids are not supported)")
        return np.asarray(c.values), c
    raise ValueError(f"{where}: dimension {dim!r} has no coordinate variable")


def _is_geo_axis(name: str, c: Any, names: tuple[str, ...], standard_name: str, direction: str) -> bool:
    """A latitude or longitude coordinate: by its name, its CF standard_name or its CF units (degrees_<direction>)."""
    units = _attr(c, "units").lower()
    return (name.lower() in names or _attr(c, "standard_name").lower() == standard_name
            or units in tuple(f"{d}_{x}" for d in ("degrees", "degree") for x in (direction, direction[0])))


def _is_lat(name: str, c: Any) -> bool:
    return _is_geo_axis(name, c, _LAT_NAMES, "latitude", "north")


def _is_lon(name: str, c: Any) -> bool:
    return _is_geo_axis(name, c, _LON_NAMES, "longitude", "east")


def _is_time(name: str, c: Any) -> bool:
    return " since " in f" {_attr(c, 'units').lower()} " or np.issubdtype(np.asarray(c.values).dtype, np.datetime64)


def _is_level(name: str, c: Any) -> bool:
    if c is None:
        return name.lower() in _LEVEL_NAMES
    return (
        name.lower() in _LEVEL_NAMES
        or _attr(c, "axis").upper() == "Z"
        or _attr(c, "positive").lower() in ("up", "down")
        or _attr(c, "standard_name").lower() in ("air_pressure", "height", "altitude", "depth")
    )


def _unit_scale(obj: Any, name: str, where: str, what: str, table: dict[str, float], assumed: str,
                need: str) -> float:
    """The factor to SI of ``obj``'s CF units in ``table``; 1 (with a warning) without units, ValueError if unknown."""
    units = _attr(obj, "units").lower()
    if not units:
        _LOG.warning("%s: %s %r has no units; assuming %s", where, what, name, assumed)
        return 1.0
    if units not in table:
        raise ValueError(f"{where}: {what} {name!r} has units {units!r}; need {need}")
    return table[units]


def _length_scale(c: Any, name: str, where: str) -> float:
    return _unit_scale(c, name, where, "coordinate", _LENGTH_UNITS, "metres", "m or km (or lat/lon degrees)")


def _speed_scale(var: Any, name: str, where: str) -> float:
    return _unit_scale(var, name, where, "variable", _SPEED_UNITS, "m/s", "a speed (m/s, cm/s, km/h, knots)")


def _times_to_seconds(values: np.ndarray, c: Any, name: str, absolute: bool, where: str) -> np.ndarray:
    vals = np.asarray(values)
    if np.issubdtype(vals.dtype, np.datetime64):
        posix = vals.astype("datetime64[ns]").astype(np.int64) / 1e9
        return posix if absolute else posix - posix.ravel()[0]
    units = _attr(c, "units")
    try:
        per_unit, ref = parse_cf_time_units(units)
    except ValueError as exc:
        raise ValueError(f"{where}: coordinate {name!r}: {exc}") from None
    calendar = _attr(c, "calendar").lower()
    t = np.asarray(vals, dtype=np.float64) * per_unit
    if absolute:
        if calendar not in _STANDARD_CALENDARS:
            raise ValueError(f"{where}: absolute_time needs a standard calendar, {name!r} uses {calendar!r}")
        return ref + t
    return t - t.ravel()[0]


def load_netcdf(
    path: str | os.PathLike[str],
    *,
    variables: Sequence[str] | None = None,
    level: float | None = None,
    lat0: float | None = None,
    lon0: float | None = None,
    absolute_time: bool = False,
    fill_value: float | None = None,
    engine: str | None = None,
    levels: str | float | Sequence[float] | None = None,
    layer_m: float | None = None,
    top_m: float | None = None,
    bottom_m: float | None = None,
    datum_m: float | None = None,
) -> list[DriftTemplate]:
    """Read drift templates Psi_i (paper eq. 12) from a CF NetCDF file.

    Parameters
    ----------
    path : str or path
        The ``.nc`` file.
    variables : (str, str) or (str, str, str), optional
        Names of the eastward and northward velocity; default: auto-detected. With
        ``levels``, a third name is the vertical wind (omega in Pa/s or w in m/s).
    level : float, optional
        Which vertical level (file units; hPa also accepted for a file in Pa). Needed
        when the file has more than one (2-D templates).
    lat0, lon0 : float, optional
        Reference point (deg) of the local ENU frame for lat/lon files.
    absolute_time : bool
        ``valid_from_s`` as POSIX seconds instead of seconds since the first time.
    fill_value : float, optional
        Replace missing values (NaN, _FillValue: land in ocean models) with this
        (e.g. 0.0); by default they are an error.
    engine : str, optional
        xarray engine (``h5netcdf`` or ``netcdf4``); default: xarray's choice.
    levels : "all" or sequence of float, optional
        Read several levels into ONE 3-D template per time (module docstring, "Several
        levels"): ``"all"`` or the level values (file units, as ``level``). Not with
        ``level``.
    layer_m, top_m, bottom_m : float, optional
        The uniform layers of the 3-D template (centres ``bottom_m + k layer_m`` up to
        ``top_m``, m above ``datum_m``); defaults from the levels' heights. Only with
        ``levels``.
    datum_m : float, optional
        Subtracted from the level heights (e.g. the altitude above mean sea level of
        the map's z = 0 for pressure levels); default 0. Only with ``levels``.

    Returns
    -------
    list of DriftTemplate
        Templates in time order, on the file's own grid (cell centres = file
        coordinates, in m): 2-D, or 3-D ``(u, v, w)`` on ``(nz, ny, nx)`` with ``levels``.

    Raises
    ------
    ValueError
        Naming the file and the problem: unreadable, missing variables, unknown or
        non-regular coordinates, levels, time units, NaN, shapes.
    """
    import xarray as xr  # imported here: only NetCDF users pay for it

    p = Path(path)
    where = f"drift file {p}"
    if not p.exists():
        raise ValueError(f"{where}: no such file")
    if fill_value is not None and not math.isfinite(fill_value):
        raise ValueError(f"fill_value must be finite, got {fill_value!r}")
    vertical = _vertical_options(level, levels, layer_m, top_m, bottom_m, datum_m, variables)
    if engine in (None, "netcdf4", "h5netcdf", "scipy"):  # another engine (cfgrib...) reads other formats
        check_netcdf_file(p, where)
    try:
        ds = xr.open_dataset(p, engine=engine, decode_times=False, mask_and_scale=True)
    except Exception as exc:  # noqa: BLE001 - xarray raises many kinds for a bad file; all mean "unreadable"
        raise ValueError(f"{where}: not a readable NetCDF file ({_one_line(exc)})") from None
    with ds:
        try:
            return _read(ds, p, where, variables, level, lat0, lon0, absolute_time, fill_value, vertical)
        except (OSError, RuntimeError) as exc:  # the data is read lazily: a damaged chunk fails here
            raise ValueError(f"{where}: damaged NetCDF file, its data cannot be read ({_one_line(exc)})") from None


def _one_line(exc: BaseException) -> str:
    """``Type: message`` on one line, without xarray's advice on IO backends (a bad file is not a missing one)."""
    text = " ".join(str(exc).split())
    text = text.split(" Consider explicitly selecting one of the installed engines")[0]
    return f"{type(exc).__name__}: {text[:300]}"


#: File signatures: HDF5 (NetCDF-4) and the classic formats CDF-1 (classic), CDF-2 (64-bit offset), CDF-5 (64-bit data).
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_CLASSIC_VERSIONS = {1: "classic", 2: "64-bit offset", 5: "64-bit data"}
#: Bytes per value of the classic nc_types 1..11 (byte, char, short, int, float, double, ubyte, ushort, uint, int64,
#: uint64).
_CLASSIC_TYPE_BYTES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 4, 6: 8, 7: 1, 8: 2, 9: 4, 10: 8, 11: 8}


class _Truncated(Exception):
    """The header or superblock ends before its own structure does."""


def check_netcdf_file(path: Path, where: str) -> None:
    """Raise ``ValueError`` (one line, naming ``where``) unless ``path`` starts like NetCDF and is not truncated.

    A NetCDF-4 file is HDF5: its superblock (at byte 0, 512, 1024, ...) gives the end-of-file
    address; a classic file starts with ``CDF`` and the version byte 1, 2 or 5, and its header gives
    each variable's offset and size. A file shorter than either says is truncated.
    """
    size = path.stat().st_size
    bad = f"{where}: not a readable NetCDF file"
    if size == 0:
        raise ValueError(f"{bad}: it is empty")
    with open(path, "rb") as fh:
        head = fh.read(8)
        if head[:3] == b"CDF" and len(head) >= 4 and head[3] in _CLASSIC_VERSIONS:
            fh.seek(0)
            try:
                needed = _classic_size(fh, head[3])
            except _Truncated:
                raise ValueError(f"{bad}: truncated inside its NetCDF {_CLASSIC_VERSIONS[head[3]]} header "
                                 f"({size} bytes)") from None
            if size < needed:
                raise ValueError(f"{bad}: truncated ({size} bytes of the {needed} its NetCDF "
                                 f"{_CLASSIC_VERSIONS[head[3]]} header declares)")
            return
        offset = 0
        while offset + 8 <= size:  # the HDF5 superblock may follow a user block of 512 * 2**k bytes
            fh.seek(offset)
            if fh.read(8) == _HDF5_SIGNATURE:
                try:
                    declared = _hdf5_size(fh, offset)
                except _Truncated:
                    raise ValueError(f"{bad}: truncated inside its NetCDF-4/HDF5 superblock ({size} bytes)") from None
                if declared is not None and size < declared:
                    raise ValueError(f"{bad}: truncated ({size} bytes of the {declared} its NetCDF-4/HDF5 "
                                     "superblock declares)")
                return
            offset = 512 if offset == 0 else 2 * offset
    raise ValueError(f"{bad}: no NetCDF-4/HDF5 or classic CDF header (it starts with {head!r})")


def _hdf5_size(fh: Any, offset: int) -> int | None:
    """File size the HDF5 superblock (signature at ``offset``, file positioned after it) declares; None if unknown."""
    head = fh.read(24)
    if len(head) < 8:
        raise _Truncated
    version = head[0]
    if version in (0, 1):
        size_of_offsets, fixed = head[5:6], 16 + (4 if version == 1 else 0)
    elif version in (2, 3):
        size_of_offsets, fixed = head[1:2], 4
    else:
        return None
    width = size_of_offsets[0] if size_of_offsets else 0
    if width not in (2, 4, 8):
        return None
    fh.seek(offset + 8 + fixed)
    # base address, then (v0/1: free-space info; v2/3: superblock extension) address, then end-of-file address
    raw = fh.read(3 * width)
    if len(raw) < 3 * width:
        raise _Truncated
    base, eof = int.from_bytes(raw[:width], "little"), int.from_bytes(raw[2 * width:], "little")
    undefined = (1 << (8 * width)) - 1
    return None if eof == undefined else base + eof


def _classic_size(fh: Any, version: int) -> int:
    """File size a classic NetCDF header declares: the end of the last byte of data of any variable."""
    wide = version == 5  # CDF-5: 64-bit counts, dimension lengths and ids
    size = os.fstat(fh.fileno()).st_size

    def read(n: int) -> bytes:
        if fh.tell() + n > size:  # also a garbage count: never a read of gigabytes
            raise _Truncated
        return fh.read(n)

    def count() -> int:
        return int.from_bytes(read(8 if wide else 4), "big")

    def name() -> None:
        n = count()
        read(-(-n // 4) * 4)

    def tagged_list() -> int:
        read(4)  # the tag (dimension, attribute, variable) or ABSENT (0)
        return count()

    def attributes() -> None:
        for _ in range(tagged_list()):
            name()
            nc_type = int.from_bytes(read(4), "big")
            n = count() * _CLASSIC_TYPE_BYTES.get(nc_type, 1)
            read(-(-n // 4) * 4)

    read(4)
    numrecs = count()
    streaming = numrecs == (1 << (64 if wide else 32)) - 1
    dims = []
    for _ in range(tagged_list()):
        name()
        dims.append(count())
    attributes()
    variables = []
    for _ in range(tagged_list()):
        name()
        ids = [count() for _ in range(count())]
        attributes()
        nc_type = int.from_bytes(read(4), "big")
        vsize = count()
        begin = int.from_bytes(read(4 if version == 1 else 8), "big")
        lengths = [dims[i] if i < len(dims) else 0 for i in ids]
        record = bool(lengths) and lengths[0] == 0
        item = _CLASSIC_TYPE_BYTES.get(nc_type, 1) * math.prod(lengths[1:] if record else lengths)
        variables.append((record, begin, vsize, item))
    records = [v for v in variables if v[0]]
    # one record variable is stored without padding between records, several with each one's padded vsize
    record_size = records[0][3] if len(records) == 1 else sum(v[2] for v in records)
    needed = fh.tell()
    for record, begin, _, item in variables:
        if item == 0:
            continue
        if not record:
            needed = max(needed, begin + item)
        elif numrecs and not streaming:
            needed = max(needed, begin + (numrecs - 1) * record_size + item)
    return needed


def _read(
    ds: Any,
    p: Path,
    where: str,
    variables: Sequence[str] | None,
    level: float | None,
    lat0: float | None,
    lon0: float | None,
    absolute_time: bool,
    fill_value: float | None,
    vertical: _Vertical | None = None,
) -> list[DriftTemplate]:
    w_name = None
    if variables is not None and not isinstance(variables, str) and len(variables) == 3:
        if vertical is None:
            raise ValueError(f"{where}: variables=(U, V, W) (a vertical wind) needs levels= (a 3-D template)")
        w_name = str(variables[2])
        if w_name not in ds.variables:
            raise ValueError(f"{where}: variables [{w_name!r}] not found; it has {list(ds.data_vars)}")
        variables = variables[:2]
    u_name, v_name = _find_pair(ds, variables, where)
    u_var, v_var = ds[u_name], ds[v_name]
    if u_var.dims != v_var.dims:
        raise ValueError(f"{where}: {u_name!r} has dims {u_var.dims} but {v_name!r} has {v_var.dims}")
    dims = [str(d) for d in u_var.dims]
    if len(dims) < 2:
        raise ValueError(f"{where}: {u_name!r} must have at least 2 dimensions (y, x), has {dims}")
    y_dim, x_dim = dims[-2], dims[-1]
    xv, xc = _coord_values(ds, x_dim, where)
    yv, yc = _coord_values(ds, y_dim, where)
    if _is_lat(x_dim, xc) and _is_lon(y_dim, yc):
        raise ValueError(f"{where}: {u_name!r} has dims {dims}; expected (..., latitude, longitude)")
    geographic = _is_lon(x_dim, xc) or _is_lat(y_dim, yc)
    if geographic:
        if not (_is_lon(x_dim, xc) and _is_lat(y_dim, yc)):
            raise ValueError(f"{where}: horizontal dims {y_dim!r}, {x_dim!r} mix geographic and projected axes")
        proj = _projection(ds, np.asarray(yv, float), np.asarray(xv, float), lat0, lon0, where)
        x_m, y_m = proj.x_of_lon(np.asarray(xv, float)), proj.y_of_lat(np.asarray(yv, float))
        _LOG.info("%s: lat/lon about (%.6f, %.6f) -> local ENU m", where, proj.lat0_deg, proj.lon0_deg)
    else:
        if lat0 is not None or lon0 is not None:
            raise ValueError(f"{where}: lat0/lon0 apply to lat/lon files; this one has projected {x_dim!r}, {y_dim!r}")
        x_m = np.asarray(xv, float) * _length_scale(xc, x_dim, where)
        y_m = np.asarray(yv, float) * _length_scale(yc, y_dim, where)
    grid, (flip_x, flip_y) = grid_from_axes(where, (x_dim, x_m), (y_dim, y_m))

    # classify the leading dims: time, level, or squeezable
    time_dim = level_dim = None
    for d in dims[:-2]:
        c = ds[d] if d in ds.variables else None
        if c is not None and _is_time(d, c):
            if time_dim is not None:
                raise ValueError(f"{where}: two time dimensions {time_dim!r} and {d!r}")
            time_dim = d
        elif _is_level(d, c) and level_dim is None:
            level_dim = d
        elif ds.sizes[d] == 1:
            continue  # ERA5's number/expver and the like
        elif level_dim is None:
            level_dim = d
        else:
            raise ValueError(f"{where}: cannot handle dims {dims}: {level_dim!r} and {d!r} both have several entries")
    if vertical is not None:
        return _read_levels(
            ds, p, where, vertical, grid, (flip_x, flip_y), (u_name, v_name, w_name), time_dim, level_dim,
            absolute_time, fill_value,
        )
    sel: dict[str, Any] = {}
    if level_dim is not None:
        sel[level_dim] = _pick_level(ds, level_dim, level, where)
    elif level is not None:
        raise ValueError(f"{where}: level={level!r} given but {u_name!r} has no level dimension (dims {dims})")
    keep = [d for d in (time_dim, y_dim, x_dim) if d is not None]
    u_arr = _squeeze(u_var.isel(sel), keep)
    v_arr = _squeeze(v_var.isel(sel), keep)
    scale_u, scale_v = _speed_scale(u_var, u_name, where), _speed_scale(v_var, v_name, where)
    u_np = np.asarray(u_arr.transpose(*keep).values, dtype=np.float64) * scale_u
    v_np = np.asarray(v_arr.transpose(*keep).values, dtype=np.float64) * scale_v
    for name, a in ((u_name, u_np), (v_name, v_np)):
        bad = ~np.isfinite(a)
        if np.any(bad):
            if fill_value is None:
                raise ValueError(
                    f"{where}: variable {name!r} has {int(bad.sum())} missing/NaN values; pass fill_value=0.0 to"
                    " treat them as no drift (e.g. land in an ocean model)"
                )
            a[bad] = fill_value
    if flip_x:
        u_np, v_np = u_np[..., ::-1], v_np[..., ::-1]
    if flip_y:
        u_np, v_np = u_np[..., ::-1, :], v_np[..., ::-1, :]
    label = p.name + (f"@{_level_label(ds, level_dim, sel[level_dim])}" if level_dim is not None else "")
    if time_dim is None:
        t0 = _scalar_time(ds, absolute_time, where)
        return [DriftTemplate(grid, np.stack([u_np, v_np]), t0, label)]
    tv, tc = _coord_values(ds, time_dim, where)
    times = _times_to_seconds(tv, tc, time_dim, absolute_time, where)
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError(f"{where}: times in {time_dim!r} must be finite and strictly increasing")
    return [
        DriftTemplate(grid, np.stack([u_np[i], v_np[i]]), float(times[i]), f"{label}[{i}]") for i in range(times.size)
    ]


def _projection(
    ds: Any, lat: np.ndarray, lon: np.ndarray, lat0: float | None, lon0: float | None, where: str
) -> LatLonProjection:
    if lat0 is None and "reference_latitude" in ds.attrs:
        lat0 = float(ds.attrs["reference_latitude"])
    if lon0 is None and "reference_longitude" in ds.attrs:
        lon0 = float(ds.attrs["reference_longitude"])
    if lat0 is None:
        lat0 = 0.5 * (float(np.min(lat)) + float(np.max(lat)))
    if lon0 is None:
        unwrapped = np.unwrap(lon, period=360.0)
        lon0 = 0.5 * (float(np.min(unwrapped)) + float(np.max(unwrapped)))
    try:
        return LatLonProjection(lat0, lon0)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _pick_level(ds: Any, dim: str, level: float | None, where: str) -> int:
    values = np.asarray(ds[dim].values, dtype=np.float64) if dim in ds.variables else np.arange(ds.sizes[dim])
    units = _attr(ds[dim], "units") if dim in ds.variables else ""
    listing = f"{values.tolist()}" + (f" {units}" if units else "")
    if level is None:
        if values.size == 1:
            return 0
        raise ValueError(f"{where}: several levels in {dim!r}: {listing}; choose one with level=")
    if not math.isfinite(level):
        raise ValueError(f"level must be finite, got {level!r}")
    candidates = [float(level)] + ([float(level) * 100.0] if units.lower() == "pa" else [])
    for target in candidates:
        hit = np.flatnonzero(np.isclose(values, target, rtol=1e-6, atol=1e-6))
        if hit.size:
            return int(hit[0])
    raise ValueError(f"{where}: level {level!r} not in {dim!r}: {listing}")


def _level_label(ds: Any, dim: str, index: int) -> str:
    if dim in ds.variables:
        return f"{float(ds[dim].values[index]):g}{_attr(ds[dim], 'units')}"
    return f"{dim}{index}"


def _squeeze(arr: Any, keep: list[str]) -> Any:
    extra = [d for d in arr.dims if d not in keep]
    return arr.isel({d: 0 for d in extra}) if extra else arr


def _scalar_time(ds: Any, absolute: bool, where: str) -> float | None:
    """A template without a time dimension: valid from the start, or its scalar time when absolute."""
    if not absolute:
        return None
    for name in ds.coords:
        c = ds[name]
        if c.ndim == 0 and _is_time(str(name), c):
            return float(_times_to_seconds(np.atleast_1d(c.values), c, str(name), True, where)[0])
    raise ValueError(f"{where}: absolute_time=True but the file has no time coordinate")


# ---------------------------------------------------------------------------------------------- several levels: 3-D
#: ICAO standard atmosphere (the same constants as :mod:`hpf_common.wind_profile`): sea-level pressure (hPa) and
#: temperature (K), lapse rate (K/m), tropopause (m); dry-air gas constant, J/(kg K).
_ISA_P0_HPA = 1013.25
_ISA_T0_K = 288.15
_ISA_LAPSE = 0.0065
_ISA_TROPOPAUSE_M = 11000.0
_R_DRY = 287.05287
#: The most layers a resampling may make (a typo such as ``layer_m=0.01`` is an error, not gigabytes).
MAX_LAYERS = 4096

_PRESSURE_UNITS = {
    "hpa": 1.0, "mb": 1.0, "mbar": 1.0, "millibar": 1.0, "millibars": 1.0, "hectopascal": 1.0, "hectopascals": 1.0,
    "pa": 0.01, "pascal": 0.01, "pascals": 0.01,
}
_PRESSURE_LEVEL_NAMES = ("pressure_level", "isobaricinhpa", "plev", "pressure")
#: Units of a pressure velocity (omega), to Pa/s; of a geopotential (m^2/s^2); of a temperature (offset to K).
_OMEGA_UNITS = {"pas-1": 1.0, "pa/s": 1.0, "pas**-1": 1.0, "pas^-1": 1.0, "pa.s-1": 1.0, "hpa/s": 100.0,
                "hpas-1": 100.0, "pa/h": 1.0 / 3600.0}
_GEOPOTENTIAL_UNITS = ("m**2s**-2", "m2s-2", "m^2s^-2", "m2/s2", "m**2/s**2", "m^2/s^2", "m2.s-2")
_GEOPOTENTIAL_HEIGHT_UNITS = {"m": 1.0, "gpm": 1.0, "km": 1000.0, "meter": 1.0, "meters": 1.0, "metre": 1.0,
                              "metres": 1.0}
_TEMPERATURE_UNITS = {"k": 0.0, "kelvin": 0.0, "degc": 273.15, "celsius": 273.15, "deg_c": 273.15, "c": 273.15}
_W_NAMES = ("w", "omega", "wap", "wa", "vertical_velocity", "upward_air_velocity")
_W_STANDARD_NAMES = ("lagrangian_tendency_of_air_pressure", "upward_air_velocity")
_T_NAMES = ("t", "ta", "temperature", "air_temperature", "tmp")
_Z_NAMES = ("z", "geopotential", "gh", "zg", "geopotential_height")
_Z_STANDARD_NAMES = ("geopotential", "geopotential_height")


class _Vertical:
    """The ``levels`` options of :func:`load_netcdf`, checked."""

    def __init__(self, levels: str | tuple[float, ...], layer_m: float | None, top_m: float | None,
                 bottom_m: float | None, datum_m: float) -> None:
        self.levels = levels
        self.layer_m = layer_m
        self.top_m = top_m
        self.bottom_m = bottom_m
        self.datum_m = datum_m


def _vertical_options(
    level: float | None,
    levels: str | float | Sequence[float] | None,
    layer_m: float | None,
    top_m: float | None,
    bottom_m: float | None,
    datum_m: float | None,
    variables: Sequence[str] | None,
) -> _Vertical | None:
    given = {k: v for k, v in (("layer_m", layer_m), ("top_m", top_m), ("bottom_m", bottom_m),
                               ("datum_m", datum_m)) if v is not None}
    if levels is None:
        if given:
            raise ValueError(f"{sorted(given)} apply to a 3-D read of several levels only; add levels=all")
        return None
    if level is not None:
        raise ValueError("give level= (one level, 2-D) or levels= (several, 3-D), not both")
    for key, value in given.items():
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating) \
                or not math.isfinite(float(value)):
            raise ValueError(f"{key} must be a finite number, got {value!r}")
    if layer_m is not None and not layer_m > 0:
        raise ValueError(f"layer_m must be > 0, got {layer_m!r}")
    if top_m is not None and bottom_m is not None and not top_m > bottom_m:
        raise ValueError(f"top_m {top_m!r} must be above bottom_m {bottom_m!r}")
    chosen: str | tuple[float, ...]
    if isinstance(levels, str):
        if levels.strip().lower() != "all":
            raise ValueError(f"levels must be 'all' or level values, got {levels!r}")
        chosen = "all"
    else:
        values = (levels,) if isinstance(levels, int | float | np.integer | np.floating) else tuple(levels)
        try:
            chosen = tuple(float(v) for v in values)
        except (TypeError, ValueError):
            raise ValueError(f"levels must be 'all' or level values, got {levels!r}") from None
        if not all(math.isfinite(v) for v in chosen):
            raise ValueError(f"levels must be finite, got {levels!r}")
    if variables is not None and not isinstance(variables, str) and len(variables) not in (2, 3):
        raise ValueError(f"variables must be (U, V) or (U, V, W), got {variables!r}")
    return _Vertical(chosen, layer_m, top_m, bottom_m, float(datum_m or 0.0))


def _norm_units(text: str) -> str:
    return "".join(text.lower().split())


def _level_kind(ds: Any, dim: str, where: str) -> tuple[str, float, str]:
    """``("pressure", factor to hPa, units)`` or ``("height", factor to m up, units)`` of a level coordinate."""
    if dim not in ds.variables:
        raise ValueError(f"{where}: level dimension {dim!r} has no coordinate variable; need pressures or heights")
    c = ds[dim]
    units = _attr(c, "units")
    low = _norm_units(units)
    std = _attr(c, "standard_name").lower()
    if low in _PRESSURE_UNITS:
        return "pressure", _PRESSURE_UNITS[low], units
    if not low and (std == "air_pressure" or dim.lower() in _PRESSURE_LEVEL_NAMES):
        _LOG.warning("%s: pressure levels %r have no units; assuming hPa", where, dim)
        return "pressure", 1.0, "hPa"
    if low in _LENGTH_UNITS or (not low and (std in ("height", "altitude", "depth")
                                             or dim.lower() in ("height", "altitude", "depth"))):
        if not low:
            _LOG.warning("%s: height levels %r have no units; assuming metres", where, dim)
        down = _attr(c, "positive").lower() == "down" or std == "depth" or dim.lower() == "depth"
        return "height", (-1.0 if down else 1.0) * _LENGTH_UNITS.get(low, 1.0), units or "m"
    raise ValueError(
        f"{where}: level coordinate {dim!r} has units {units!r}; for levels= it needs pressure (hPa, Pa) or height"
        " (m, km) units"
    )


def _pick_levels(ds: Any, dim: str, chosen: str | tuple[float, ...], where: str) -> list[int]:
    if isinstance(chosen, str):  # "all"
        return list(range(ds.sizes[dim]))
    picked = [_pick_level(ds, dim, value, where) for value in chosen]
    if len(set(picked)) != len(picked):
        raise ValueError(f"{where}: levels {list(chosen)} name a level twice")
    return picked


def _find_named(
    ds: Any, names: Sequence[str], standard_names: Sequence[str], skip: Sequence[str], level_dim: str
) -> str | None:
    """The first data variable ON THE LEVELS (a surface geopotential or a 2 m temperature is not one) by name."""
    candidates = [str(n) for n in ds.data_vars if str(n) not in skip and level_dim in ds[n].dims]
    lower = {n.lower(): n for n in candidates}
    for n in names:
        if n in lower:
            return lower[n]
    for n in candidates:
        if _attr(ds[n], "standard_name").lower() in standard_names:
            return n
    return None


def _aux_array(ds: Any, name: str, sel: dict[str, Any], keep: list[str], where: str) -> np.ndarray:
    """Variable ``name`` at the chosen levels, broadcast to the dims ``keep`` (size-1 extra dims dropped)."""
    var = ds[name]
    var = var.isel({d: i for d, i in sel.items() if d in var.dims})
    extra = [d for d in var.dims if d not in keep]
    big = [d for d in extra if var.sizes[d] != 1]
    if big:
        raise ValueError(f"{where}: variable {name!r} has dims {tuple(var.dims)}; {big} are not in the wind's")
    if extra:
        var = var.isel({d: 0 for d in extra})
    present = [d for d in keep if d in var.dims]
    a = np.asarray(var.transpose(*present).values, dtype=np.float64)
    shape = [var.sizes[d] if d in var.dims else 1 for d in keep]
    full = [len(sel[d]) if d in sel else ds.sizes[d] for d in keep]
    return np.broadcast_to(a.reshape(shape), full).copy()


def _no_nan(name: str, a: np.ndarray, where: str) -> None:
    bad = ~np.isfinite(a)
    if np.any(bad):
        raise ValueError(f"{where}: variable {name!r} has {int(bad.sum())} missing/NaN values at the chosen levels")


def isa_temperature_k(pressure_hpa: np.ndarray) -> np.ndarray:
    """Temperature of the ICAO standard atmosphere at a pressure (K): ``T0 (p/p0)^(R L/g0)``, 216.65 K above 11 km."""
    p = np.asarray(pressure_hpa, dtype=np.float64)
    t = _ISA_T0_K * (p / _ISA_P0_HPA) ** (_R_DRY * _ISA_LAPSE / STANDARD_GRAVITY)
    return np.maximum(t, _ISA_T0_K - _ISA_LAPSE * _ISA_TROPOPAUSE_M)


def isa_pressure_hpa(height_m: np.ndarray) -> np.ndarray:
    """Pressure of the ICAO standard atmosphere at a height (hPa), the inverse of ``isa_height_m``."""
    h = np.asarray(height_m, dtype=np.float64)
    t11 = _ISA_T0_K - _ISA_LAPSE * _ISA_TROPOPAUSE_M
    expo = STANDARD_GRAVITY / (_R_DRY * _ISA_LAPSE)
    low = _ISA_P0_HPA * (1.0 - _ISA_LAPSE * np.minimum(h, _ISA_TROPOPAUSE_M) / _ISA_T0_K) ** expo
    p11 = _ISA_P0_HPA * (t11 / _ISA_T0_K) ** expo
    high = p11 * np.exp(-STANDARD_GRAVITY * (h - _ISA_TROPOPAUSE_M) / (_R_DRY * t11))
    return np.where(h > _ISA_TROPOPAUSE_M, high, low)


def _layer_centres(heights: np.ndarray, vertical: _Vertical, where: str) -> np.ndarray:
    """Uniform layer centres from the options, or defaults from the level heights (``(T, L, ny, nx)``, sorted)."""
    lowest = heights[:, 0]
    highest = heights[:, -1]
    bottom = vertical.bottom_m if vertical.bottom_m is not None else float(np.max(lowest))
    top = vertical.top_m if vertical.top_m is not None else float(np.min(highest))
    if not top > bottom:
        raise ValueError(f"{where}: the layers' top {top:.6g} m is not above their bottom {bottom:.6g} m; give"
                         " bottom_m= and top_m=")
    span = top - bottom
    if vertical.layer_m is not None:
        n = int(math.floor(span / vertical.layer_m * (1.0 + 1e-9) + 1e-9)) + 1
        step = float(vertical.layer_m)
    else:
        gaps = np.diff(heights.reshape(heights.shape[0], heights.shape[1], -1).mean(axis=(0, 2)))
        n = int(math.ceil(span / float(np.min(gaps)) - 1e-9)) + 1
        step = span / max(n - 1, 1)
    if n < 2:
        raise ValueError(f"{where}: layer_m={vertical.layer_m:g} leaves fewer than 2 layers between {bottom:.6g} and"
                         f" {top:.6g} m; a 3-D grid needs at least 2")
    if n > MAX_LAYERS:
        raise ValueError(f"{where}: {n} layers of {step:.6g} m between {bottom:.6g} and {top:.6g} m; at most"
                         f" {MAX_LAYERS} (choose a larger layer_m)")
    if bottom < float(np.min(lowest)) - 1e-9 or bottom + (n - 1) * step > float(np.max(highest)) + 1e-9:
        _LOG.warning("%s: layers %.6g..%.6g m reach beyond the levels (%.6g..%.6g m): the nearest level holds there",
                     where, bottom, bottom + (n - 1) * step, float(np.min(lowest)), float(np.max(highest)))
    return bottom + step * np.arange(n)


def resample_levels(heights: np.ndarray, values: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Linear interpolation in height of per-level fields onto layers, column by column.

    Parameters
    ----------
    heights : ndarray
        ``(L, ny, nx)`` (or ``(L,)``) level heights, strictly increasing along the first axis.
    values : ndarray
        ``(C, L, ny, nx)`` fields at the levels.
    centres : ndarray
        ``(nz,)`` layer heights.

    Returns
    -------
    ndarray
        ``(C, nz, ny, nx)``; below the lowest level the lowest holds, above the top the top.
    """
    n_levels = values.shape[1]
    h = np.broadcast_to(heights.reshape(heights.shape + (1,) * (values.ndim - 1 - heights.ndim)), values.shape[1:])
    out = np.empty((values.shape[0], centres.size, *values.shape[2:]))
    for k, zk in enumerate(centres):
        upper = np.clip(np.count_nonzero(h <= zk, axis=0), 1, n_levels - 1)[None]
        lower = upper - 1
        h_lo = np.take_along_axis(h, lower, axis=0)[0]
        h_hi = np.take_along_axis(h, upper, axis=0)[0]
        t = np.clip((zk - h_lo) / (h_hi - h_lo), 0.0, 1.0)
        lo = np.take_along_axis(values, lower[None], axis=1)[:, 0]
        hi = np.take_along_axis(values, upper[None], axis=1)[:, 0]
        out[:, k] = lo + t * (hi - lo)
    return out


def _read_levels(
    ds: Any,
    p: Path,
    where: str,
    vertical: _Vertical,
    grid2: Any,
    flips: tuple[bool, bool],
    names: tuple[str, str, str | None],
    time_dim: str | None,
    level_dim: str | None,
    absolute_time: bool,
    fill_value: float | None,
) -> list[DriftTemplate]:
    """Several levels of the wind -> one 3-D template per time (module docstring, "Several levels")."""
    u_name, v_name, w_name = names
    if level_dim is None:
        raise ValueError(f"{where}: levels= given but {u_name!r} has no level dimension (dims {ds[u_name].dims})")
    index = _pick_levels(ds, level_dim, vertical.levels, where)
    level_values = np.asarray(ds[level_dim].values, dtype=np.float64)[index] if level_dim in ds.variables else None
    listing = f"{level_values.tolist() if level_values is not None else index} {_attr(ds[level_dim], 'units')}"
    if len(index) < 2:
        raise ValueError(f"{where}: levels= needs at least 2 levels for a 3-D template; {level_dim!r} gives"
                         f" {listing.strip()} (use level= for a 2-D template)")
    kind, factor, units = _level_kind(ds, level_dim, where)
    assert level_values is not None  # _level_kind checked the coordinate variable
    sel: dict[str, Any] = {level_dim: index}
    keep = [d for d in (time_dim, level_dim, *[str(d) for d in ds[u_name].dims[-2:]]) if d is not None]

    def read(name: str, scale: float) -> np.ndarray:
        a = _aux_array(ds, name, sel, keep, where) * scale
        bad = ~np.isfinite(a)
        if np.any(bad):
            if fill_value is None:
                raise ValueError(f"{where}: variable {name!r} has {int(bad.sum())} missing/NaN values at the chosen"
                                 " levels; pass fill_value=0.0 to treat them as no drift")
            a[bad] = fill_value
        return a[None] if time_dim is None else a  # one time axis in front, always

    def wind(name: str) -> np.ndarray:
        return read(name, _speed_scale(ds[name], name, where))

    u, v = wind(u_name), wind(v_name)
    shape = u.shape  # (T, L, ny, nx)

    def aux(name: str) -> np.ndarray:
        a = _aux_array(ds, name, sel, keep, where)
        return a[None] if time_dim is None else a

    # heights of the levels, m above the datum
    pressure_hpa = level_values * factor if kind == "pressure" else None
    if kind == "height":
        heights = np.broadcast_to((level_values * factor)[None, :, None, None], shape).copy()
        source = "height levels"
    else:
        z_name = _find_named(ds, _Z_NAMES, _Z_STANDARD_NAMES, (u_name, v_name), level_dim)
        if z_name is not None:
            z_units = _norm_units(_attr(ds[z_name], "units"))
            z = aux(z_name)
            _no_nan(z_name, z, where)
            if z_units in _GEOPOTENTIAL_UNITS or (not z_units and z_name.lower() in ("z", "geopotential")):
                heights = geopotential_height_m(z)
                source = f"geopotential {z_name}/g0"
            elif z_units in _GEOPOTENTIAL_HEIGHT_UNITS:
                heights = z * _GEOPOTENTIAL_HEIGHT_UNITS[z_units]
                source = f"geopotential height {z_name}"
            else:
                raise ValueError(f"{where}: variable {z_name!r} has units {_attr(ds[z_name], 'units')!r}; need a"
                                 " geopotential (m**2 s**-2) or a geopotential height (m)")
        else:
            assert pressure_hpa is not None
            if np.any(pressure_hpa <= 0):
                raise ValueError(f"{where}: pressure levels must be > 0, got {listing}")
            heights = np.broadcast_to(isa_height_m(pressure_hpa)[None, :, None, None], shape).copy()
            source = "ICAO standard atmosphere"
    heights = heights - vertical.datum_m

    # the vertical wind: w (m/s) or omega (Pa/s) -> m/s, else zero
    if w_name is None:
        w_name = _find_named(ds, _W_NAMES, _W_STANDARD_NAMES, (u_name, v_name), level_dim)
        if w_name is not None and tuple(ds[w_name].dims) != tuple(ds[u_name].dims):
            _LOG.warning("%s: %r has dims %s, not the wind's %s; w = 0", where, w_name, ds[w_name].dims,
                         ds[u_name].dims)
            w_name = None
    t_name = None
    if w_name is None:
        w = np.zeros(shape)
        w_source = "w = 0"
    else:
        w_units = _norm_units(_attr(ds[w_name], "units"))
        std = _attr(ds[w_name], "standard_name").lower()
        omega = w_units in _OMEGA_UNITS or (not w_units and std == "lagrangian_tendency_of_air_pressure")
        if not omega:
            if w_units and _attr(ds[w_name], "units").lower() not in _SPEED_UNITS:
                raise ValueError(f"{where}: vertical wind {w_name!r} has units {_attr(ds[w_name], 'units')!r}; need a"
                                 " speed (m/s) or a pressure velocity omega (Pa/s)")
            w = wind(w_name)
            w_source = f"w from {w_name}"
        else:
            om = read(w_name, _OMEGA_UNITS.get(w_units, 1.0))
            if pressure_hpa is not None:
                p_hpa = np.broadcast_to(pressure_hpa[None, :, None, None], shape)
            else:
                p_hpa = isa_pressure_hpa(heights + vertical.datum_m)
            t_name = _find_named(ds, _T_NAMES, ("air_temperature",), (u_name, v_name, w_name), level_dim)
            if t_name is not None:
                t_units = _norm_units(_attr(ds[t_name], "units"))
                if t_units not in _TEMPERATURE_UNITS:
                    raise ValueError(f"{where}: variable {t_name!r} has units {_attr(ds[t_name], 'units')!r}; need K"
                                     " or degC")
                temp = aux(t_name) + _TEMPERATURE_UNITS[t_units]
                _no_nan(t_name, temp, where)
                if np.any(temp <= 0):
                    raise ValueError(f"{where}: variable {t_name!r} has temperatures at or below 0 K")
                w_source = f"w = -{w_name}/(rho g0), rho = p/(R {t_name})"
            else:
                temp = isa_temperature_k(p_hpa)
                w_source = f"w = -{w_name}/(rho g0), rho of the standard atmosphere"
            w = omega_to_w_mps(om, p_hpa, temp)

    # sort by height; every column strictly increasing
    order = np.argsort(heights.mean(axis=(0, 2, 3)), kind="stable")
    heights, u, v, w = (a[:, order] for a in (heights, u, v, w))
    sorted_levels = level_values[order]
    steps = np.diff(heights, axis=1)
    if np.any(~(steps > 0)):
        t_i, k, j, i = (int(n[0]) for n in np.nonzero(~(steps > 0)))
        raise ValueError(
            f"{where}: level heights ({source}) are not strictly increasing: {sorted_levels[k]:g} and"
            f" {sorted_levels[k + 1]:g} {units} give {heights[t_i, k, j, i]:.6g} and {heights[t_i, k + 1, j, i]:.6g} m"
            f" (column y={j}, x={i}, time {t_i})"
        )
    flip_x, flip_y = flips
    if flip_x:
        heights, u, v, w = (a[..., ::-1] for a in (heights, u, v, w))
    if flip_y:
        heights, u, v, w = (a[..., ::-1, :] for a in (heights, u, v, w))

    centres = _layer_centres(heights, vertical, where)
    dz = float(centres[1] - centres[0])
    grid = GridSpec((*grid2.origin, float(centres[0]) - 0.5 * dz), (*grid2.spacing_m, dz),
                    (centres.size, *grid2.shape))
    label = (f"{p.name}@{len(index)} levels {sorted_levels[0]:g}..{sorted_levels[-1]:g}{units} -> {centres.size}"
             f" layers of {dz:g} m from {centres[0]:g} m [heights: {source}; {w_source}]")
    _LOG.info("%s: %d levels of %r (%s) -> %d layers %.6g..%.6g m (%.6g m) above datum %g m; heights: %s; %s",
              where, len(index), level_dim, listing.strip(), centres.size, centres[0], centres[-1], dz,
              vertical.datum_m, source, w_source)
    comps = [resample_levels(heights[i], np.stack([u[i], v[i], w[i]]), centres) for i in range(shape[0])]
    if time_dim is None:
        t0 = _scalar_time(ds, absolute_time, where)
        return [DriftTemplate(grid, comps[0], t0, label)]
    tv, tc = _coord_values(ds, time_dim, where)
    times = _times_to_seconds(tv, tc, time_dim, absolute_time, where)
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError(f"{where}: times in {time_dim!r} must be finite and strictly increasing")
    return [DriftTemplate(grid, comps[i], float(times[i]), f"{label}[{i}]") for i in range(times.size)]
