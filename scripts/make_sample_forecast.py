#!/usr/bin/env python3
"""Write the shipped sample forecast: a moving Lamb-Oseen vortex on an ERA5-like lat/lon grid.

The file imitates an ERA5 pressure-level download (dims ``valid_time, pressure_level,
latitude, longitude``; latitude DESCENDING; ``u``/``v`` packed int16 in ``m s**-1``; CF time units) over
a 1.2 km square around the 1 km demo workspace. Its global attributes
``reference_latitude``/``reference_longitude`` put the map frame's origin (0, 0) on the
demo map's lower-left corner, so ``load_drift(path, demo_grid)`` needs no options.

Drift vector = velocity of the air mass, the direction it moves TOWARD, m/s, ENU.

Usage::

    .venv/bin/python scripts/make_sample_forecast.py [--out src/drift_forecast/drift_forecast/data/sample_forecast.nc]
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import xarray as xr
from drift_forecast.netcdf import LatLonProjection
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec

LAT0_DEG, LON0_DEG = 47.0, 8.0  # map origin (0, 0): the demo map's lower-left corner
DLAT_DEG, DLON_DEG = 0.00025, 0.00035  # ~27.8 m x ~26.5 m cells
N_LAT, N_LON = 45, 47
TIMES_S = np.arange(6) * 30.0  # every 30 s: a 1 km crossing at 15 m/s sees several templates
LEVELS_HPA = {1000: 6.0, 925: 7.5}  # pressure level -> vortex strength, m/s
CORE_RADIUS_M = 150.0
START_XY_M, END_XY_M = np.array([300.0, 350.0]), np.array([650.0, 600.0])
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "src/drift_forecast/drift_forecast/data/sample_forecast.nc"

_LOG = logging.getLogger("make_sample_forecast")


def build() -> xr.Dataset:
    """The sample forecast as an xarray Dataset (ERA5-like layout)."""
    proj = LatLonProjection(LAT0_DEG, LON0_DEG)
    lat_inc = LAT0_DEG + (np.arange(N_LAT) - 3.5) * DLAT_DEG  # starts ~100 m south of the origin
    lon = LON0_DEG + (np.arange(N_LON) - 3.5) * DLON_DEG
    grid = GridSpec.from_centres(proj.x_of_lon(lon), proj.y_of_lat(lat_inc))
    u = np.zeros((TIMES_S.size, len(LEVELS_HPA), N_LAT, N_LON), dtype=np.float32)
    v = np.zeros_like(u)
    for i, t in enumerate(TIMES_S):
        cx, cy = START_XY_M + (END_XY_M - START_XY_M) * t / TIMES_S[-1]
        for k, strength in enumerate(LEVELS_HPA.values()):
            spec = f"vortex:model=lamb-oseen,strength={strength},core_radius={CORE_RADIUS_M},cx={cx},cy={cy}"
            field = make_scenario(spec, grid)
            u[i, k], v[i, k] = field.u[::-1], field.v[::-1]  # latitude descending, as in ERA5
    ds = xr.Dataset(
        {
            "u": (("valid_time", "pressure_level", "latitude", "longitude"), u,
                  {"units": "m s**-1", "standard_name": "eastward_wind", "long_name": "U component of wind"}),
            "v": (("valid_time", "pressure_level", "latitude", "longitude"), v,
                  {"units": "m s**-1", "standard_name": "northward_wind", "long_name": "V component of wind"}),
        },
        coords={
            "valid_time": ("valid_time", TIMES_S.astype(np.int64),
                           {"units": "seconds since 2024-06-01 12:00:00", "calendar": "proleptic_gregorian",
                            "standard_name": "time"}),
            "pressure_level": ("pressure_level", np.array(list(LEVELS_HPA), dtype=np.float64),
                               {"units": "hPa", "standard_name": "air_pressure", "positive": "down"}),
            "latitude": ("latitude", lat_inc[::-1], {"units": "degrees_north", "standard_name": "latitude"}),
            "longitude": ("longitude", lon, {"units": "degrees_east", "standard_name": "longitude"}),
        },
        attrs={
            "Conventions": "CF-1.7",
            "title": "hpf-nav sample forecast: a moving Lamb-Oseen vortex (synthetic, ERA5-like layout)",
            "source": "scripts/make_sample_forecast.py",
            "reference_latitude": LAT0_DEG,
            "reference_longitude": LON0_DEG,
            "comment": "wind = velocity of the air mass, the direction it moves toward; map origin (0, 0) at"
            " (reference_latitude, reference_longitude)",
        },
    )
    return ds


def main(argv: list[str] | None = None) -> int:
    """Write the sample file; exit status 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .nc file")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    ds = build()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    # packed as int16 with a scale factor, as ERA5's NetCDF files are (also keeps the file small)
    encoding = {
        name: {"zlib": True, "complevel": 6, "dtype": "int16", "scale_factor": 0.001, "_FillValue": -32767}
        for name in ("u", "v")
    }
    tmp = args.out.with_name(args.out.name + ".tmp")
    ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding)
    tmp.replace(args.out)
    _LOG.info("wrote %s (%d bytes): %d times x %d levels x %d x %d", args.out, args.out.stat().st_size,
              TIMES_S.size, len(LEVELS_HPA), N_LAT, N_LON)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
