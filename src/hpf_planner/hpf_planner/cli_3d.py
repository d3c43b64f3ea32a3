"""``hpf-plan --dimensions 3``: offline 3-D planning over terrain (issue 22).

``hpf-plan --dimensions 3 --map terrain.yaml --start X Y Z --goal X Y Z`` reads a height map YAML (image or
GeoTIFF beside it) or a voxel ``.npz`` (:func:`drift_forecast.terrain.load_terrain`), solves eq. 10/11 on the
voxels (:func:`hpf_planner.plan_3d.plan_3d`) and writes ``DIR/plan.json`` (3-D points) and ``DIR/plan.png``
(the xy projection over the terrain height and the altitude profile over the ground). The options of the 2-D
``hpf-plan`` apply where they make sense; the exit codes are its own (0 reached, 1 not reached, 2 bad input).
:mod:`hpf_planner.cli` parses and writes (:func:`build_parser_3d` extends its parser); this module turns the
parsed arguments into the plan (:func:`plan_from_args`) and imports nothing of ``cli`` (no import cycle).

``--max-flight-path-angle-rad`` plans for a fixed-wing's climb limit (the vertical conductance tan^2 gamma_max, on
the terrain's slope envelope unless ``--no-slope-envelope``: :mod:`hpf_planner.climb_limit`); ``--inflation-radius``
is the clearance margin on the voxels (cubic ones).

Drift: a scenario spec (or a 2-D file) is the wind at ``--wind-reference-height`` above the local ground,
extended over the grid by a power law of exponent ``--wind-exponent`` (:func:`hpf_common.wind_profile.
profile_drift`); a 3-D ``.npz`` template is resampled onto the voxels as it is. Several ``--drift`` (or a file of
several templates), with ``--template-times`` as in 2-D: one 3-D policy per template and the breakaway plan of
section IV (``--breakaway-mode`` time-aware or paper; cubic voxels); plan.json then holds the stitched path, its
pass times, segments and 3-D breakaway points.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence

import numpy as np
from drift_forecast.terrain import load_terrain
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import VoxelMap, Workspace

from .plan_3d import DEFAULT_WIND_EXPONENT, DEFAULT_WIND_REFERENCE_M, Plan3DResult, drift_over_terrain, plan_3d
from .solver import SolverOptions

__all__ = ["DEFAULT_WIND_EXPONENT", "DEFAULT_WIND_REFERENCE_M", "plan_from_args", "build_parser_3d", "wants_3d"]
#: Options of the 2-D ``hpf-plan`` that a 3-D plan refuses when given (no 3-D version yet: docs/three_d.md).
_REFUSED = {"size": "--size", "resolution": "--resolution", "unknown_free": "--unknown-free"}


def wants_3d(argv: Sequence[str]) -> bool:
    """Whether the command line asks for ``--dimensions 3`` (checked before the full parse)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--dimensions")
    known, _ = pre.parse_known_args(list(argv))
    return str(known.dimensions).strip() == "3"


def build_parser_3d(base: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The 2-D ``hpf-plan`` parser ``base`` with 3-D start, goal and map, and the wind profile options.

    The 2-D options as they are (one definition); the 3-D ``--start`` / ``--goal`` / ``--map`` replace the 2-D ones.
    The new parser is of ``base``'s class (its one-line usage errors).
    """
    description = (base.description or "").replace("offline.", "offline, in 3-D over terrain.")
    p = type(base)(prog=base.prog, description=description, formatter_class=base.formatter_class, parents=[base],
                   conflict_handler="resolve", add_help=False)
    p.add_argument("--map", metavar="TERRAIN", required=True,
                   help="height map YAML (image or GeoTIFF) or voxel .npz (drift_forecast.terrain)")
    p.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="start, m (default: the free voxel nearest 6 %% of the extent, mid height)")
    p.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="goal, m (default: the free voxel nearest 94 %% of the extent, mid height)")
    p.add_argument("--wind-exponent", type=float, default=DEFAULT_WIND_EXPONENT, metavar="ALPHA",
                   help="power-law exponent of a 2-D drift's growth with height above ground (default 1/7)")
    p.add_argument("--max-flight-path-angle-rad", type=float, default=0.0, metavar="RAD",
                   help="the fixed-wing's climb and descent limit gamma_max, rad (0 = none; the controller's 0.26):"
                        " the vertical conductance tan^2 gamma_max on the terrain's slope envelope")
    p.add_argument("--no-slope-envelope", action="store_true",
                   help="with --max-flight-path-angle-rad: the conductance only (buildings: walls the envelope"
                        " would grow by height / tan gamma_max)")
    p.add_argument("--wind-reference-height", type=float, default=DEFAULT_WIND_REFERENCE_M, metavar="M",
                   help="height above ground of a 2-D drift, m (default %(default)s)")
    return p


def _drift_3d(spec: str, vm: VoxelMap, exponent: float, reference_m: float) -> list[DriftTemplate]:
    """The 3-D drift templates of one spec on the voxel grid (module docstring), their stamps kept."""
    from drift_forecast.sources import is_file_spec, load_drift

    grid = vm.grid
    columns = GridSpec(grid.origin[:2], grid.spacing_m[:2], grid.shape[1:])
    templates = load_drift(spec) if is_file_spec(spec) else load_drift(spec, columns)
    return [drift_over_terrain(t, grid, vm.ground_m, exponent=exponent, reference_m=reference_m) for t in templates]


def _timed(templates: list[DriftTemplate], times: Sequence[float] | None) -> list[DriftTemplate]:
    """``--template-times`` on the templates, as the 2-D ``hpf-plan`` sets them (``ValueError`` for a bad list)."""
    if times is None:
        return templates
    if len(times) != len(templates):
        raise ValueError(f"--template-times has {len(times)} values for {len(templates)} drift templates")
    if not all(math.isfinite(t) for t in times) or any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError(f"--template-times must be finite and strictly increasing, got {list(times)}")
    return [t.with_time(tt) for t, tt in zip(templates, times)]


def _default_point(ws: Workspace, frac: float) -> np.ndarray:
    """The free voxel centre nearest ``frac`` of the horizontal extent at mid height (first in row-major on a tie)."""
    grid = ws.grid
    target = np.asarray(grid.origin) + np.array([frac, frac, 0.5]) * np.asarray(grid.size_m)
    squared = np.zeros(grid.shape)
    for k, centres in enumerate(grid.axis_centres()):
        along = [1] * 3
        along[2 - k] = centres.size
        squared = squared + ((centres - target[k]) ** 2).reshape(along)
    dist = np.where(ws.free, squared, np.inf)
    cell = int(np.argmin(dist))
    if not np.isfinite(dist.flat[cell]):
        raise ValueError("the terrain has no free voxel")
    return grid.points()[cell]


def plan_from_args(args: argparse.Namespace, *, default_drift: str,
                   progress: Callable[[int, float], None] | None = None) -> Plan3DResult:
    """The 3-D plan of parsed ``hpf-plan --dimensions 3`` arguments (``ValueError`` on bad input, as ``plan``)."""
    for dest, flag in _REFUSED.items():
        if getattr(args, dest, None) not in (None, False):
            raise ValueError(f"{flag} is not supported with --dimensions 3")
    gamma = args.max_flight_path_angle_rad
    if not (math.isfinite(gamma) and 0.0 <= gamma < 0.5 * math.pi):
        raise ValueError(f"--max-flight-path-angle-rad must be in [0, pi/2) rad, got {gamma:g}")
    if not (math.isfinite(args.inflation_radius) and args.inflation_radius >= 0):
        raise ValueError(f"--inflation-radius must be >= 0, got {args.inflation_radius:g}")
    if not (math.isfinite(args.airspeed) and args.airspeed > 0):
        raise ValueError(f"--airspeed must be > 0, got {args.airspeed:g}")
    if not (math.isfinite(args.wind_reference_height) and args.wind_reference_height > 0):
        raise ValueError(f"--wind-reference-height must be > 0, got {args.wind_reference_height:g}")
    vm = load_terrain(args.map)
    ws = Workspace(vm.grid, vm.occupied)
    options = SolverOptions(
        utility=args.utility, drift_weight=args.drift_weight, airspeed_mps=args.airspeed,
        boundary=args.boundary, tolerance=args.tolerance, max_iterations=args.max_iterations,
    )
    start = np.asarray(args.start) if args.start else _default_point(ws, 0.06)
    goal = np.asarray(args.goal) if args.goal else _default_point(ws, 0.94)
    ws.require_free("start", start)
    ws.require_free("goal", goal)
    templates = _timed([t for spec in (args.drift or [default_drift])
                        for t in _drift_3d(spec, vm, args.wind_exponent, args.wind_reference_height)],
                       args.template_times)
    drift = None if args.utility == "harmonic" else (templates[0] if len(templates) == 1 else templates)
    return plan_3d(ws, drift, start, goal, ground_m=vm.ground_m, options=options, airspeed_mps=args.airspeed,
                   max_flight_path_angle_rad=gamma, slope_envelope=not args.no_slope_envelope,
                   inflation_radius_m=float(args.inflation_radius), breakaway_mode=args.breakaway_mode,
                   progress=progress)
