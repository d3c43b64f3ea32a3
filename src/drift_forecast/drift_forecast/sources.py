"""One front door for drift sources: built-in scenarios, ``.npz`` and NetCDF (``.nc``) files.

A SPEC (as in ``hpf-plan --drift`` and the forecast node's ``source``) is either a
scenario (``vortex:direction=cw``, see :mod:`drift_forecast.scenarios`) or a path ending
in ``.npz`` or ``.nc``; a ``.nc`` path may carry NetCDF options after a colon,
``forecast.nc:level=850,lat0=47.1,lon0=8.2`` or, for one 3-D template of several
levels, ``era5.nc:levels=all,layer_m=100,top_m=3000`` (see :func:`split_file_spec`).
Drift vector = velocity of the air (or water) mass, the direction it moves TOWARD,
m/s, ENU.

The ``.npz`` format (DESIGN.md section 6)::

    x (nx,), y (ny,)           cell-centre coordinates, m, regular, increasing or decreasing
    u, v (ny, nx)              m/s                                   a single template
    t (nt,), u, v (nt, ny, nx) seconds, strictly increasing          a sequence
    3-D: z (nz,), and u, v, w (nz, ny, nx) or (nt, nz, ny, nx)
    names (nt,) str            optional, template names
"""

from __future__ import annotations

import logging
import os
import re
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate

from .axes import grid_from_axes, regular_axis
from .scenarios import make_scenario

# regular_axis and grid_from_axes live in drift_forecast.axes; offered here as well
__all__ = ["FILE_SUFFIXES", "is_file_spec", "load_drift", "load_npz", "regular_axis", "grid_from_axes", "save_npz",
           "split_file_spec"]

_LOG = logging.getLogger(__name__)

#: File name endings that ``load_drift`` reads as files rather than scenario specs.
FILE_SUFFIXES = (".npz", ".nc", ".nc4", ".netcdf")

#: ``PATH.nc:key=value,...``: a file, optionally followed by NetCDF options after a colon.
_FILE_SPEC_RE = re.compile(r"^(?P<path>.+?\.(?:npz|nc|nc4|netcdf))(?::(?P<opts>.*))?$", re.IGNORECASE | re.DOTALL)

#: NetCDF options a file spec may carry, with their parsers.
_NETCDF_SPEC_OPTIONS: Mapping[str, Callable[[str], Any]] = MappingProxyType({
    "level": float,
    "lat0": float,
    "lon0": float,
    "fill_value": float,
    "absolute_time": lambda text: _parse_bool(text),
    "variables": lambda text: tuple(part.strip() for part in text.split("/")),
    "engine": str,
    "levels": lambda text: _parse_levels(text),
    "layer_m": float,
    "top_m": float,
    "bottom_m": float,
    "datum_m": float,
})


def _parse_levels(text: str) -> str | tuple[float, ...]:
    """``all`` or level values separated by ``/`` (``850/700/500``)."""
    if text.strip().lower() == "all":
        return "all"
    return tuple(float(part) for part in text.split("/"))


def _parse_bool(text: str) -> bool:
    low = text.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{text!r} is not a boolean (true/false)")


def is_file_spec(spec: str | os.PathLike[str]) -> bool:
    """True when ``spec`` names a drift file (``PATH.npz``, ``PATH.nc[:options]``), False for a scenario spec."""
    return isinstance(spec, os.PathLike) or _FILE_SPEC_RE.match(str(spec).strip()) is not None


def split_file_spec(spec: str | os.PathLike[str]) -> tuple[Path, dict[str, Any]]:
    """Split ``PATH.nc:level=850,lat0=47.1,variables=UGRD/VGRD`` into the path and typed NetCDF options.

    Options: ``level``, ``lat0``, ``lon0``, ``fill_value`` (numbers), ``absolute_time``
    (true/false), ``variables`` (``U/V``, or ``U/V/W`` with ``levels``), ``engine``; for
    a 3-D template of several levels ``levels`` (``all`` or ``850/700/500``; after
    ``levels=`` bare numbers separated by commas continue the list, ``levels=850,700,500``),
    ``layer_m``, ``top_m``, ``bottom_m``, ``datum_m`` (numbers, m). Raises ``ValueError``
    naming the spec on an unknown option, a malformed ``key=value`` or a bad value.
    """
    if isinstance(spec, os.PathLike):
        return Path(spec), {}
    text = str(spec).strip()
    m = _FILE_SPEC_RE.match(text)
    if not m:
        raise ValueError(f"{text!r} is not a drift file spec (PATH.npz or PATH.nc[:key=value,...])")
    options: dict[str, Any] = {}
    raw = m["opts"] or ""
    last = ""
    for item in filter(None, (part.strip() for part in raw.split(","))):
        key, eq, value = item.partition("=")
        key, value = key.strip().lower(), value.strip()
        if not eq and last == "levels" and isinstance(options["levels"], tuple):  # levels=850,700,500
            try:
                options["levels"] += tuple(float(part) for part in item.split("/"))
            except ValueError:
                raise ValueError(f"drift spec {text!r}: option {item!r} is not key=value nor a level value") from None
            continue
        last = key
        if not eq or not key or not value:
            raise ValueError(f"drift spec {text!r}: option {item!r} is not key=value")
        if key not in _NETCDF_SPEC_OPTIONS:
            known = ", ".join(_NETCDF_SPEC_OPTIONS)
            raise ValueError(f"drift spec {text!r}: unknown file option {key!r}; known: {known}")
        if key in options:
            raise ValueError(f"drift spec {text!r}: option {key!r} given twice")
        try:
            options[key] = _NETCDF_SPEC_OPTIONS[key](value)
        except ValueError as exc:
            raise ValueError(f"drift spec {text!r}: bad {key}={value!r} ({exc})") from None
    if "variables" in options and len(options["variables"]) not in (2, 3):
        raise ValueError(f"drift spec {text!r}: variables must be U/V (or U/V/W), got {options['variables']!r}")
    return Path(m["path"]), options


def load_drift(
    spec: str | os.PathLike[str],
    grid: GridSpec | None = None,
    *,
    valid_from_s: float | None = None,
    **netcdf_options: Any,
) -> list[DriftTemplate]:
    """Load the drift templates Psi_i (paper eq. 12) named by a SPEC.

    Parameters
    ----------
    spec : str or path
        A scenario spec (needs ``grid``), a ``.npz`` file path, or a ``.nc`` file path
        optionally followed by NetCDF options, ``PATH.nc:level=850,lat0=47.1``
        (see :func:`split_file_spec`).
    grid : GridSpec, optional
        The planning grid. File fields are resampled onto it bilinearly
        (:meth:`DriftTemplate.on_grid`; cells outside the file's extent get zero drift,
        with a warning); a 2-D file on a 3-D grid is extruded with w = 0.
    valid_from_s : float, optional
        Validity start of the first template. A scenario or a file without times gets
        exactly this; a sequence keeps its spacing in time and is shifted so that its
        first template starts here. None keeps the file's own times.
    **netcdf_options
        Passed to :func:`drift_forecast.netcdf.load_netcdf` (``level=``, ``lat0=``,
        ``lon0=``, ``variables=``, ``absolute_time=``...); only for ``.nc`` files.

    Returns
    -------
    list of DriftTemplate
        One template per time, in time order.

    Raises
    ------
    ValueError
        Naming the spec or file and the problem: unknown scenario or option, missing
        grid for a scenario, unreadable file, missing variables, NaN, shapes,
        non-regular coordinates.
    """
    if valid_from_s is not None and not np.isfinite(valid_from_s):
        raise ValueError(f"valid_from_s must be finite, got {valid_from_s!r}")
    if not is_file_spec(spec):
        if netcdf_options:
            raise ValueError(f"options {sorted(netcdf_options)} apply to NetCDF files only, not to {spec!r}")
        if grid is None:
            raise ValueError(f"drift scenario {str(spec)!r} needs a planning grid (give a map or --size)")
        return [make_scenario(str(spec), grid, valid_from_s=valid_from_s)]
    path, spec_options = split_file_spec(spec)
    clash = sorted(set(spec_options) & set(netcdf_options))
    if clash:
        raise ValueError(f"drift spec {str(spec)!r}: options {clash} given both in the spec and as arguments")
    options = {**spec_options, **netcdf_options}
    suffix = path.suffix.lower()
    if suffix == ".npz":
        if options:
            raise ValueError(f"options {sorted(options)} apply to NetCDF files only, not to {path}")
        templates = load_npz(path)
    else:
        from .netcdf import load_netcdf  # xarray is imported only when a NetCDF file is read

        templates = load_netcdf(path, **options)
    templates = _shift_times(templates, valid_from_s)
    if grid is not None:
        templates = [t.on_grid(grid) for t in templates]
    return templates


def _shift_times(templates: list[DriftTemplate], valid_from_s: float | None) -> list[DriftTemplate]:
    if valid_from_s is None:
        return templates
    first = templates[0].valid_from_s
    if first is None:
        return [t.with_time(valid_from_s) for t in templates]
    return [t.with_time(valid_from_s + (t.valid_from_s or 0.0) - first) for t in templates]


def load_npz(path: str | os.PathLike[str]) -> list[DriftTemplate]:
    """Read a drift ``.npz`` file (DESIGN.md section 6 format, see the module docstring).

    Parameters
    ----------
    path : str or path
        The file.

    Returns
    -------
    list of DriftTemplate
        One template (``valid_from_s`` None) for a single field, or one per entry of
        ``t`` (``valid_from_s`` = t, s) for a sequence.

    Raises
    ------
    ValueError
        Naming the file: unreadable, missing arrays, shapes, NaN/inf, coordinates that
        are not a regular grid, times not strictly increasing.
    """
    p = Path(path)
    where = f"drift file {p}"
    try:
        with np.load(p, allow_pickle=False) as npz:
            arrays = {k: np.asarray(npz[k]) for k in npz.files}
    except FileNotFoundError:
        raise ValueError(f"{where}: no such file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"{where}: not a readable .npz archive ({exc})") from None
    three_d = "z" in arrays or "w" in arrays
    required = ["x", "y", "u", "v"] + (["z", "w"] if three_d else [])
    missing = [k for k in required if k not in arrays]
    if missing:
        raise ValueError(f"{where}: missing arrays {missing} (has {sorted(arrays)})")
    axes = [("x", arrays["x"]), ("y", arrays["y"])] + ([("z", arrays["z"])] if three_d else [])
    grid, flipped = grid_from_axes(where, *axes)
    names_comp = ["u", "v"] + (["w"] if three_d else [])
    sequence = "t" in arrays
    if sequence:
        times = np.asarray(arrays["t"], dtype=np.float64)
        if times.ndim != 1 or times.size < 1:
            raise ValueError(f"{where}: 't' must be a non-empty 1-D array, got shape {times.shape}")
        if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
            raise ValueError(f"{where}: 't' must be finite and strictly increasing, got {times.tolist()[:8]}")
        expected: tuple[int, ...] = (times.size, *grid.shape)
    else:
        expected = grid.shape
    comps = []
    for name in names_comp:
        a = arrays[name]
        if a.shape != expected:
            raise ValueError(f"{where}: array {name!r} has shape {a.shape}, expected {expected} from the coordinates")
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"{where}: array {name!r} is not numeric (dtype {a.dtype})")
        a = np.asarray(a, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: array {name!r} has {int(np.count_nonzero(~np.isfinite(a)))} NaN/inf values")
        # flip descending axes: axis order in the arrays is ((t,) (z,) y, x)
        for k, was_flipped in enumerate(flipped):
            if was_flipped:
                a = np.flip(a, axis=a.ndim - 1 - k)
        comps.append(a)
    stack = np.stack(comps, axis=-grid.ndim - 1)  # (..., ndim, *shape)
    names = _names(arrays.get("names"), times.size if sequence else 1, p)
    if not sequence:
        return [DriftTemplate(grid, stack, None, names[0])]
    return [DriftTemplate(grid, stack[i], float(times[i]), names[i]) for i in range(times.size)]


def _names(raw: np.ndarray | None, count: int, path: Path) -> list[str]:
    if raw is None:
        return [path.name if count == 1 else f"{path.name}[{i}]" for i in range(count)]
    names = [str(n) for n in np.atleast_1d(raw).tolist()]
    if len(names) != count:
        raise ValueError(f"drift file {path}: 'names' has {len(names)} entries for {count} templates")
    return names


def save_npz(path: str | os.PathLike[str], templates: DriftTemplate | Sequence[DriftTemplate]) -> Path:
    """Write templates to a drift ``.npz`` (DESIGN.md section 6), readable by :func:`load_npz`.

    A single template with ``valid_from_s`` None is written without ``t``; anything
    else as a sequence, which needs every ``valid_from_s`` set and strictly increasing
    and all templates on the same grid.

    Returns
    -------
    Path
        The written file (numpy appends ``.npz`` when missing).

    Raises
    ------
    ValueError
        On an empty list, differing grids, or missing / non-increasing times.
    """
    items = [templates] if isinstance(templates, DriftTemplate) else list(templates)
    if not items:
        raise ValueError("save_npz needs at least one template")
    grid = items[0].grid
    if any(t.grid != grid for t in items):
        raise ValueError("save_npz: all templates must share one grid")
    p = Path(path)
    if p.suffix.lower() != ".npz":
        p = p.with_name(p.name + ".npz")
    axes = grid.axis_centres()
    out: dict[str, np.ndarray] = {"x": axes[0], "y": axes[1]}
    if grid.ndim == 3:
        out["z"] = axes[2]
    single = len(items) == 1 and items[0].valid_from_s is None
    if not single:
        times = [t.valid_from_s for t in items]
        if any(t is None for t in times):
            raise ValueError("save_npz: a sequence needs valid_from_s on every template")
        t_arr = np.asarray(times, dtype=np.float64)
        if np.any(np.diff(t_arr) <= 0):
            raise ValueError(f"save_npz: template times must be strictly increasing, got {t_arr.tolist()}")
        out["t"] = t_arr
    for k, name in enumerate("uvw"[: grid.ndim]):
        out[name] = items[0].components[k] if single else np.stack([t.components[k] for t in items])
    out["names"] = np.asarray([t.name for t in items], dtype=str)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp.npz")
    np.savez_compressed(tmp, **out)  # type: ignore[arg-type]
    os.replace(tmp, p)  # never leave a half-written file under the final name
    return p
