"""drift-bag: record a drift forecast into a rosbag2 bag, and describe a bag.

::

    drift-bag record --source SPEC [SPEC ...] [--template-times T ...]
                     [--size W H --resolution R [--origin X Y] | --map MAP.yaml] [--netcdf KEY=VALUE ...]
                     --out BAG [--storage mcap|sqlite3] [--topic /drift/templates] [--frame-id map]
    drift-bag info BAG [--topic NAME]

``record`` writes one sensor_msgs/PointCloud2 per template (DESIGN.md 5.1) with log
time = valid-from time and offered QoS reliable + transient local (depth 32), so that
``ros2 bag play BAG`` replays it latched with the original relative timing; the
forecast node replays it with ``source:=[bag:BAG]``. Exit 0 on success; on bad input
exit 2 with one line ``error: ...`` on stderr and no bag left behind.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

__all__ = ["main"]

_LOG = logging.getLogger("drift-bag")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="drift-bag", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="write a forecast from any source to a new bag")
    rec.add_argument("--source", nargs="+", required=True, metavar="SPEC",
                     help="scenario specs (one per template), a .npz/.nc sequence, or bag:PATH")
    rec.add_argument("--template-times", nargs="+", type=float, default=[], metavar="T", help="seconds")
    grid = rec.add_mutually_exclusive_group()
    grid.add_argument("--map", type=Path, help="take the scenario grid from a nav2 map YAML")
    grid.add_argument("--size", nargs=2, type=float, metavar=("W", "H"), help="scenario grid extent, m")
    rec.add_argument("--resolution", type=float, default=10.0, help="scenario grid cell size, m (default 10)")
    rec.add_argument("--origin", nargs=2, type=float, default=[0.0, 0.0], metavar=("X", "Y"),
                     help="scenario grid lower-left corner, m (default 0 0)")
    rec.add_argument("--netcdf", nargs="+", default=[], metavar="KEY=VALUE",
                     help="NetCDF reading options: level, lat0, lon0, fill_value, variables=U/V, absolute_time")
    rec.add_argument("--out", type=Path, required=True, help="bag directory to create (must not exist)")
    rec.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    rec.add_argument("--topic", default="/drift/templates")
    rec.add_argument("--frame-id", default="map")
    info = sub.add_parser("info", help="topics, counts, template times and grids of a bag")
    info.add_argument("bag", type=Path)
    info.add_argument("--topic", default=None, help="forecast topic (default drift/templates or the only cloud)")
    return ap


def _record(args: argparse.Namespace) -> int:
    from .codec import write_forecast_bag
    from .forecast import ForecastConfig, load_forecast
    from .maps import load_map_yaml

    size = tuple(args.size) if args.size else (1000.0, 1000.0)
    cfg = ForecastConfig(source=tuple(args.source), template_times_s=tuple(args.template_times),
                         time_reference="absolute", frame_id=args.frame_id, grid_origin_m=tuple(args.origin),
                         grid_resolution_m=args.resolution, grid_size_m=size,
                         netcdf_options=tuple(args.netcdf))
    grid = load_map_yaml(args.map).grid if args.map else cfg.scenario_grid()
    templates = load_forecast(cfg, grid)
    if args.out.exists():
        raise ValueError(f"{args.out} exists already; a bag is never overwritten")
    write_forecast_bag(args.out, templates, storage=args.storage, topic=args.topic, frame_id=args.frame_id)
    print(f"wrote {len(templates)} templates to {args.out} ({args.storage}, topic {args.topic})")
    return 0


def _info(args: argparse.Namespace) -> int:
    from .bags import bag_summary
    from .codec import POINTCLOUD2_TYPE, read_forecast_bag

    summary = bag_summary(args.bag)
    print(f"bag:      {summary.path}")
    print(f"storage:  {summary.storage}")
    print(f"messages: {summary.message_count} over {summary.duration_s:.3f} s")
    print("topics:")
    for name, topic in sorted(summary.topics.items()):
        qos = ", ".join(
            f"{'reliable' if q.reliable else 'best_effort'}/{'transient_local' if q.transient_local else 'volatile'}"
            f"/depth {q.depth}" for q in topic.qos) or "not recorded"
        print(f"  {name}  {topic.type_name}  count {topic.count}  qos {qos}")
    if not any(t.type_name == POINTCLOUD2_TYPE for t in summary.topics.values()):
        print("forecast: none (no sensor_msgs/msg/PointCloud2 topic)")
        return 0
    templates = read_forecast_bag(args.bag, topic=args.topic, frame_id=None)
    print(f"forecast: {len(templates)} templates")
    for k, t in enumerate(templates):
        g = t.grid
        print(f"  [{k}] valid from {float(t.valid_from_s or 0.0):.3f} s  grid origin {g.origin} spacing {g.spacing_m}"
              f" shape {g.shape}  max speed {float(np.max(t.speed)):.3f} m/s")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``drift-bag``; returns the exit code (2 on bad input)."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    args = _parser().parse_args(argv)
    try:
        return _record(args) if args.command == "record" else _info(args)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
