"""The forecast node's logic without ROS: its validated parameters, loading a source, the publish schedule.

``forecast_node`` is the thin ROS wrapper around these (parameters in, PointCloud2 out); ``drift-bag
record`` loads sources through the same :func:`load_forecast`. A ``bag:PATH`` source is read through the
package codec (rosbags + the PointCloud2 layout of DESIGN.md 5.1); nothing here needs rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate

from . import codec
from .sources import is_file_spec, load_drift

__all__ = ["ForecastConfig", "MODES", "TIME_REFERENCES", "load_forecast", "netcdf_kwargs", "schedule"]

MODES = ("latched", "live")
TIME_REFERENCES = ("relative", "absolute")


@dataclass(frozen=True)
class ForecastConfig:
    """Validated forecast_node parameters (``ValueError`` naming the bad one)."""

    source: tuple[str, ...] = ("none",)
    template_times_s: tuple[float, ...] = ()
    time_reference: str = "relative"
    frame_id: str = "map"
    mode: str = "latched"
    grid_origin_m: tuple[float, ...] = (0.0, 0.0)
    grid_resolution_m: float = 10.0
    grid_size_m: tuple[float, ...] = (1000.0, 1000.0)
    grid_from_map: bool = False
    bag_rate: float = 1.0
    bag_topic: str = ""
    netcdf_options: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        netcdf_kwargs(self.netcdf_options)
        src = tuple(str(s).strip() for s in self.source)
        if not src or any(not s for s in src):
            raise ValueError(f"source must be one or more non-empty SPECs, got {list(self.source)!r}")
        if any(s.startswith("bag:") for s in src) and len(src) != 1:
            raise ValueError(f"a bag:PATH source must be the only source, got {list(src)!r}")
        times = tuple(float(t) for t in self.template_times_s)
        if any(not math.isfinite(t) for t in times) or any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"template_times_s must be finite and strictly increasing, got {list(times)!r}")
        if self.time_reference not in TIME_REFERENCES:
            raise ValueError(f"time_reference must be one of {TIME_REFERENCES}, got {self.time_reference!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not self.frame_id.strip():
            raise ValueError("frame_id must not be empty")
        if len(self.grid_origin_m) != 2 or not all(math.isfinite(o) for o in self.grid_origin_m):
            raise ValueError(f"grid_origin_m must be [x, y] in m, got {list(self.grid_origin_m)!r}")
        if len(self.grid_size_m) != 2 or not all(math.isfinite(s) and s > 0 for s in self.grid_size_m):
            raise ValueError(f"grid_size_m must be [width, height] in m, > 0, got {list(self.grid_size_m)!r}")
        if not (math.isfinite(self.grid_resolution_m) and self.grid_resolution_m > 0):
            raise ValueError(f"grid_resolution_m must be > 0, got {self.grid_resolution_m!r}")
        if not (math.isfinite(self.bag_rate) and self.bag_rate >= 0):
            raise ValueError(f"bag_rate must be >= 0 (0 = as fast as possible), got {self.bag_rate!r}")
        object.__setattr__(self, "source", src)
        object.__setattr__(self, "template_times_s", times)

    @property
    def bag_path(self) -> str | None:
        """The bag of a ``bag:PATH`` source, else None."""
        return self.source[0][4:] if self.source[0].startswith("bag:") else None

    def scenario_grid(self) -> GridSpec:
        """The grid of the grid parameters (cells cover ``grid_size_m`` from ``grid_origin_m``)."""
        shape = tuple(max(2, int(round(s / self.grid_resolution_m))) for s in reversed(self.grid_size_m))
        return GridSpec.square(self.grid_origin_m, self.grid_resolution_m, shape)


_NETCDF_FLOATS = ("level", "lat0", "lon0", "fill_value")


def netcdf_kwargs(options: tuple[str, ...]) -> dict[str, Any]:
    """``load_netcdf`` keywords from ``key=value`` strings; ``ValueError`` naming a bad one.

    Keys: level, lat0, lon0, fill_value (numbers), variables=U/V, absolute_time (bool), engine.
    """
    out: dict[str, Any] = {}
    for item in options:
        key, sep, value = str(item).partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not value:
            raise ValueError(f"netcdf option {item!r} is not key=value")
        if key in _NETCDF_FLOATS:
            try:
                out[key] = float(value)
            except ValueError:
                raise ValueError(f"netcdf option {key} must be a number, got {value!r}") from None
        elif key == "variables":
            names = [v for v in value.replace(",", "/").split("/") if v]
            if len(names) != 2:
                raise ValueError(f"netcdf option variables must be U/V, got {value!r}")
            out[key] = tuple(names)
        elif key == "absolute_time":
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"netcdf option absolute_time must be true or false, got {value!r}")
            out[key] = value.lower() in ("true", "1")
        elif key == "engine":
            out[key] = value
        else:
            known = ", ".join((*_NETCDF_FLOATS, "variables", "absolute_time", "engine"))
            raise ValueError(f"unknown netcdf option {key!r}; known: {known}")
    return out


def load_forecast(cfg: ForecastConfig, grid: GridSpec | None) -> list[DriftTemplate]:
    """The templates of ``cfg.source`` with their source times (template_times_s applied); ``ValueError``."""
    if cfg.bag_path is not None:
        templates = codec.read_forecast_bag(cfg.bag_path, topic=cfg.bag_topic or None, frame_id=cfg.frame_id)
    else:
        templates = []
        nc = netcdf_kwargs(cfg.netcdf_options)
        for spec in cfg.source:
            is_nc = is_file_spec(spec) and not spec.lower().endswith(".npz")
            templates += load_drift(spec, None if is_file_spec(spec) else grid, **(nc if is_nc else {}))
    if cfg.template_times_s:
        if len(cfg.template_times_s) != len(templates):
            raise ValueError(f"template_times_s has {len(cfg.template_times_s)} entries, source gives {len(templates)}")
        return [t.with_time(s) for t, s in zip(templates, cfg.template_times_s)]
    if len(templates) > 1 and any(t.valid_from_s is None for t in templates):
        raise ValueError(f"source gives {len(templates)} templates without times; set template_times_s")
    times = codec.forecast_times(templates)
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError(f"template times must be strictly increasing, got {times}")
    return [t.with_time(s) for t, s in zip(templates, times)]


def schedule(
    templates: list[DriftTemplate], cfg: ForecastConfig, start_s: float, now_s: float
) -> list[tuple[float, DriftTemplate]]:
    """(publish-at, template with its published stamp) pairs, on the node clock (s).

    relative: stamp = start + T_i, ``start_s`` being the node's start (a bag: start +
    T_i - T_0, so its first template is valid from the start); absolute: stamp = T_i.
    latched: everything at ``now_s``; live: each at its stamp, except a bag, replayed
    from ``now_s`` at ``bag_rate`` times its original pace (now + (T_i - T_0) /
    bag_rate; ``bag_rate`` 0: all at once).
    """
    times = codec.forecast_times(templates)
    t0 = times[0] if cfg.bag_path is not None else 0.0
    stamps = [start_s + t - t0 if cfg.time_reference == "relative" else t for t in times]
    if cfg.mode == "latched":
        due = [now_s] * len(times)
    elif cfg.bag_path is not None:
        due = [now_s + (t - times[0]) / cfg.bag_rate if cfg.bag_rate > 0 else now_s for t in times]
    else:
        due = stamps
    return [(d, t.with_time(s)) for d, t, s in zip(due, templates, stamps)]
