"""``hpf-plan``: offline drift-aware planning from the command line (DESIGN.md section 6).

Writes ``DIR/plan.json`` and ``DIR/plan.png``. Exit 0 on success, 1 when the path does
not reach the goal, 2 on bad input (one line ``error: ...`` on stderr, nothing written).
Argument parsing and output only: the computation is :func:`hpf_planner.planning.plan`, for scripts and the
planner node.
"""

from __future__ import annotations

import os

# The solver's vector operations are memory-bound: BLAS threads only add contention (measured:
# 5x slower wall time on a loaded 2-core machine). Must be set before numpy loads OpenBLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import atexit
import gc
import json
import logging
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from drift_forecast.maps import default_demo_map, load_workspace
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace

from .figure_worker import FigureWorker
from .navigation import MAP_CACHE
from .planning import DEFAULT_AIRSPEED_MPS, PlanResult, plan
from .solver import BOUNDARIES, SolverOptions

# PlanResult and plan are hpf_planner.planning's, offered here as well
__all__ = ["main", "build_parser", "PlanResult", "plan", "default_workspace"]

DEFAULT_DRIFT = "vortex:direction=ccw,strength=6"
#: Seconds between progress lines on stderr.
PROGRESS_PERIOD_S = 1.0


def default_workspace() -> Workspace:
    """The built-in map: a 1 km square, 5 m cells, with five rectangular obstacles (``default_demo_map``)."""
    m = default_demo_map()
    return Workspace.from_occupancy(m.grid, m.data)


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as ONE line ``error: ...`` and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def build_parser() -> argparse.ArgumentParser:
    """The ``hpf-plan`` argument parser."""
    from drift_forecast.scenarios import scenario_help

    p = _Parser(
        prog="hpf-plan",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Plan a drift-aware harmonic potential path (Masoud, eq. 10/11) offline.\n"
            "Writes DIR/plan.json and DIR/plan.png. Drift vectors are the velocity of the air mass\n"
            "(the direction it moves TOWARD), m/s, ENU. Without --map or --size: the built-in 1 km\n"
            "map with five obstacles (5 m cells)."
        ),
        epilog=(
            "Several --drift specs (with --template-times): one policy per template and the\n"
            "breakaway plan of sec. IV (--breakaway-mode); plan.json then holds the stitched path,\n"
            "its segments and breakaway points.\n\n"
            "Drift SPEC: a scenario with options, or a .npz / .nc file:\n" + scenario_help()
        ),
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument("--map", metavar="MAP.yaml", help="nav2 map YAML (image, resolution, origin, thresholds)")
    where.add_argument("--size", nargs=2, type=float, metavar=("W", "H"), help="open map of W x H metres")
    p.add_argument("--resolution", type=float, metavar="R",
                   help="cell size, m (default 5 with --size; with --map: resample the map to R)")
    p.add_argument("--drift", action="append", metavar="SPEC", help=f"drift template (default {DEFAULT_DRIFT})")
    p.add_argument("--template-times", nargs="+", type=float, metavar="T",
                   help="validity start of each template, s (default 0 and ever after)")
    p.add_argument("--start", nargs=2, type=float, metavar=("X", "Y"), help="start, m (default near the lower left)")
    p.add_argument("--goal", nargs=2, type=float, metavar=("X", "Y"), help="goal, m (default near the upper right)")
    p.add_argument("--utility", choices=("paper", "ground-speed", "harmonic", "time-optimal"), default="paper",
                   help="paper: eq. 8; ground-speed: conductance from the reachable ground speed;"
                        " harmonic: ignore drift; time-optimal: Zermelo minimum time at --airspeed"
                        " (linear Randers/Varadhan PDE, docs/time_optimal.md)")
    p.add_argument("--airspeed", type=float, default=DEFAULT_AIRSPEED_MPS, metavar="MPS",
                   help=f"airspeed for the flight time and the ground-speed utility (default {DEFAULT_AIRSPEED_MPS:g})")
    p.add_argument("--drift-weight", type=float, default=SolverOptions().drift_weight, metavar="W",
                   help="0 = plain harmonic .. 1 = the paper's Fu (default %(default)s; above 0.862 Fu is raised to"
                        " its monotone envelope near the headwind direction, see docs/planner.md)")
    p.add_argument("--boundary", choices=BOUNDARIES, default="neumann",
                   help="neumann: zero flux at obstacles (eq. 10); zero-utility: Fu = 0 in obstacles (eq. 11)")
    p.add_argument("--tolerance", type=float, default=SolverOptions().tolerance,
                   help="relative nonlinear residual to stop at (default %(default)s)")
    p.add_argument("--max-iterations", type=int, default=SolverOptions().max_iterations)
    p.add_argument("--breakaway-mode", choices=("time-aware", "paper", "optimal"), default="time-aware",
                   help="several templates: time-aware (windows and pass times, default) or paper (sec. IV exactly)")
    p.add_argument("--unknown-free", action="store_true", help="treat unknown (-1) map cells as free")
    p.add_argument("--inflation-radius", type=float, default=0.0, metavar="M",
                   help="clearance margin: solve with obstacles and the map edge grown by M metres, the margin "
                        "guided back out (default 0: the paper's field; planner_node's inflation_radius_m)")
    p.add_argument("--out", default="out", metavar="DIR", help="output folder (default ./out)")
    p.add_argument("--no-plot", action="store_true", help="write plan.json only")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.add_argument("--dimensions", type=int, choices=(2, 3), default=2,
                   help="3: plan in 3-D over terrain (--map a height map YAML or voxel .npz, --start/--goal X Y Z;"
                        " hpf_planner.cli_3d)")
    return p


def _workspace_from_args(args: argparse.Namespace) -> Workspace:
    if args.map:
        ws = load_workspace(args.map, unknown_is_obstacle=not args.unknown_free)
        return ws.resampled(args.resolution) if args.resolution else ws
    if args.size:
        w, h = args.size
        res = 5.0 if args.resolution is None else args.resolution
        for name, val in (("--size W", w), ("--size H", h), ("--resolution", res)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be > 0, got {val:g}")
        nx, ny = int(round(w / res)), int(round(h / res))
        if nx < 2 or ny < 2 or abs(nx * res - w) > 1e-6 * w or abs(ny * res - h) > 1e-6 * h:
            raise ValueError(f"--size {w:g} {h:g} must be a multiple (>= 2 cells) of --resolution {res:g}")
        if nx * ny > 25_000_000:
            raise ValueError(f"grid of {nx} x {ny} cells is too large (limit 25 million)")
        return Workspace.empty(GridSpec.square((0.0, 0.0), res, (ny, nx)))
    ws = default_workspace()
    return ws.resampled(args.resolution) if args.resolution else ws


def _templates_from_args(args: argparse.Namespace, grid: GridSpec) -> list[DriftTemplate]:
    from drift_forecast.sources import load_drift

    specs = args.drift or [DEFAULT_DRIFT]
    templates: list[DriftTemplate] = []
    for spec in specs:
        templates.extend(load_drift(spec, grid))
    if args.template_times is not None:
        times = list(args.template_times)
        if len(times) != len(templates):
            raise ValueError(f"--template-times has {len(times)} values for {len(templates)} drift templates")
        if not all(math.isfinite(t) for t in times) or any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"--template-times must be finite and strictly increasing, got {times}")
        templates = [t.with_time(tt) for t, tt in zip(templates, times)]
    elif len(templates) == 1 and templates[0].valid_from_s is None:
        templates = [templates[0].with_time(0.0)]
    return templates


def _default_point(grid: GridSpec, ws: Workspace, frac: float) -> np.ndarray:
    """The free cell centre nearest the fraction ``frac`` of the extent along the diagonal.

    The first in row-major order on a tie; the distance of a cell is the norm of (centre - target), its squares
    summed axis x first. On a 2-D map only the rows that can hold the nearest cell are measured (:func:`_nearest_2d`:
    the same cell); in 3-D one distance per cell, no table of all cell centres.
    """
    target = np.asarray(grid.origin) + frac * np.asarray(grid.size_m)
    axes = grid.axis_centres()  # x, y[, z]
    free = ws.free
    if grid.ndim == 2:
        cell = _nearest_2d((axes[0] - target[0]) ** 2, (axes[1] - target[1]) ** 2, free)
    else:
        squared = np.zeros(grid.shape)
        for k, centres in enumerate(axes):  # the distance as the norm of (centre - target) sums it, axis x first
            along = [1] * grid.ndim
            along[grid.ndim - 1 - k] = centres.size
            squared = squared + ((centres - target[k]) ** 2).reshape(along)
        dist = np.where(free, np.sqrt(squared), np.inf)
        cell = int(np.argmin(dist))
        if not np.isfinite(dist.flat[cell]):
            cell = -1
    if cell < 0:
        raise ValueError("the map has no free cell")
    index = np.unravel_index(cell, grid.shape)
    return np.array([axes[k][index[grid.ndim - 1 - k]] for k in range(grid.ndim)])


#: Cells a block of :func:`_nearest_2d` measures at once (whole rows).
_NEAREST_BLOCK_CELLS = 1 << 16


def _nearest_2d(dx2: np.ndarray, dy2: np.ndarray, free: np.ndarray) -> int:
    """The flat index of ``argmin(where(free, sqrt(dx2[j] + dy2[i]), inf))`` (first on a tie), or -1 if none is free.

    Row i holds no distance below ``sqrt(min(dx2) + dy2[i])`` (rounding is monotone), so the rows are measured in
    the order of that bound, a block at a time, until the next bound exceeds the nearest distance found: an open map
    measures a row or two instead of every cell, and the cell is the one the full ``argmin`` picks.
    """
    ny, nx = free.shape
    bound = np.sqrt(dx2.min() + dy2)
    rows = np.argsort(bound, kind="stable")
    per_block = max(1, _NEAREST_BLOCK_CELLS // nx)
    best, best_cell = np.inf, -1
    for lo in range(0, ny, per_block):
        if bound[rows[lo]] > best:
            break
        part = rows[lo: lo + per_block]
        dist = np.where(free[part], np.sqrt(dx2[None, :] + dy2[part, None]), np.inf)
        low = dist.min()
        if not np.isfinite(low) or low > best:
            continue
        at = np.nonzero(dist == low)
        cell = int((part[at[0]] * nx + at[1]).min())
        best_cell = cell if low < best else min(best_cell, cell)
        best = low
    return best_cell


class _EarlyFigure:
    """``plan``'s ``on_start`` hook of a 2-D plan with a figure worker and no clearance margin.

    The figure's fields (:func:`~hpf_planner.plotting.plan_fields`) once the first policy is solved, its beginning
    drawn by the worker while this process completes the plan (:meth:`~hpf_planner.figure_worker.FigureWorker.begin`).
    """

    def __init__(self, figures: FigureWorker, ws: Workspace) -> None:
        self._figures, self._ws = figures, ws
        self._potential: np.ndarray | None = None
        self._fields: Any = None

    def on_start(self, policies: Sequence[Any], choice: Any) -> None:
        """The fields of the chosen policy's potential, sent to the worker."""
        from .plotting import plan_fields

        if self._ws.grid.ndim != 2:
            return
        potential = policies[choice.index].solution.potential
        fields = plan_fields(self._ws, potential)
        if self._figures.begin(fields):
            self._potential, self._fields = potential, fields

    def fields_of(self, result: PlanResult) -> Any:
        """The fields sent, when they are ``result``'s, else None (the figure is then made and drawn whole).

        Theirs: its potential is the one they were made of, its map this one, and it has no margin.
        """
        if (self._fields is None or result.solution.potential is not self._potential or result.margin is not None
                or result.workspace is not self._ws):
            return None
        return self._fields


def _write_outputs(result: PlanResult, out_dir: Path, plot: bool, figures: FigureWorker | None = None,
                   early: _EarlyFigure | None = None) -> list[Path]:
    """Write into a temporary folder next to ``out_dir``, then move the finished files in.

    A 2-D figure is drawn by ``figures`` (a :class:`~hpf_planner.figure_worker.FigureWorker`) when one is given,
    while this process writes plan.json; on the beginning ``early`` had it draw when the plan's fields are those.
    """
    out_dir = out_dir.resolve()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".hpf-plan-", dir=out_dir.parent))
    pending = None
    try:
        if plot and figures is not None and isinstance(result, PlanResult):
            from .plotting import plan_figure

            fields = None if early is None else early.fields_of(result)
            figure = plan_figure(result, fields=fields)
            pending = figures.submit(figure, tmp / "plan.png")  # drawn while plan.json is written
        with open(tmp / "plan.json", "w", encoding="utf-8") as fh:
            json.dump(result.to_json(), fh, indent=1, allow_nan=False)
        names = ["plan.json"]
        if plot:
            if pending is not None:
                pending.result()
            else:
                from .plotting import plot_plan

                plot_plan(result, tmp / "plan.png")
            names.append("plan.png")
        out_dir.mkdir(parents=True, exist_ok=True)
        written = []
        for name in names:
            os.replace(tmp / name, out_dir / name)
            written.append(out_dir / name)
        return written
    finally:
        if pending is not None:
            pending.discard()  # after an error: the worker is done with tmp before it is removed
        shutil.rmtree(tmp, ignore_errors=True)


def _progress(quiet: bool) -> Callable[[int, float], None]:
    """The solver's progress callback: a line on stderr at most every PROGRESS_PERIOD_S (none when ``quiet``)."""
    t0 = time.monotonic()
    last = [t0]

    def report(k: int, r: float) -> None:
        now = time.monotonic()
        if not quiet and now - last[0] >= PROGRESS_PERIOD_S:
            last[0] = now
            print(f"hpf-plan: iteration {k}, residual {r:.2e}, {now - t0:.1f} s", file=sys.stderr, flush=True)

    return report


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hpf-plan``; returns the exit status.

    From the command line (``argv`` None) the interpreter's exit skips its final garbage collections:
    ``gc.freeze()`` at exit moves every live object out of the collector's reach, so finalisation does not
    traverse the ~700 modules of numpy, scipy, pyamg and matplotlib again (0.3-0.7 s measured); atexit handlers,
    stream flushes and deallocation run as ever.
    """
    if argv is None:
        atexit.register(gc.freeze)
    logging.basicConfig(level=logging.WARNING, format="hpf-plan: %(message)s", stream=sys.stderr)
    args_in = sys.argv[1:] if argv is None else list(argv)
    if _may_name_dimensions(args_in):  # (importing the 3-D module costs a 2-D plan 0.13 s: only when it may be 3-D)
        from .cli_3d import wants_3d  # the 3-D plan has its own start/goal/map arguments: before the parse

        if wants_3d(args_in):
            with MAP_CACHE.not_kept():  # one plan: nothing to keep for the next (navigation.MapCache)
                return _main_3d(args_in)
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # plan.png is drawn by a second process that imports matplotlib while this one plans (figure_worker): where a
    # second CPU can run it (the solve is single-threaded)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    figures = None if args.no_plot or cpus < 2 else FigureWorker()
    try:
        with MAP_CACHE.not_kept():  # one plan: nothing to keep for the next (navigation.MapCache)
            return _plan_2d(args, figures)
    finally:
        if figures is not None:
            figures.close()


def _plan_2d(args: argparse.Namespace, figures: FigureWorker | None) -> int:
    """The 2-D plan of ``main``: plan, write the outputs, report; the exit status."""
    try:
        ws = _workspace_from_args(args)
        templates = _templates_from_args(args, ws.grid)
        start = np.asarray(args.start) if args.start else _default_point(ws.grid, ws, 0.06)
        goal = np.asarray(args.goal) if args.goal else _default_point(ws.grid, ws, 0.94)
        if ws.grid.ndim == 3:
            raise ValueError("hpf-plan plans on 2-D maps; use the library for 3-D grids")
        options = SolverOptions(
            utility=args.utility, drift_weight=args.drift_weight, airspeed_mps=args.airspeed,
            boundary=args.boundary, tolerance=args.tolerance, max_iterations=args.max_iterations,
        )
        if not (math.isfinite(args.airspeed) and args.airspeed > 0):
            raise ValueError(f"--airspeed must be > 0, got {args.airspeed:g}")
        ws.require_free("start", start)
        ws.require_free("goal", goal)
        report = _progress(args.quiet)
        if not args.quiet and ws.grid.shape[0] * ws.grid.shape[1] >= 250_000:
            print(f"hpf-plan: solving on {ws.grid.shape[1]} x {ws.grid.shape[0]} cells ...", file=sys.stderr)
        early = _EarlyFigure(figures, ws) if figures is not None and args.inflation_radius == 0 else None
        result = plan(ws, templates, start, goal, options=options, airspeed_mps=args.airspeed, progress=report,
                      breakaway_mode=args.breakaway_mode, inflation_radius_m=args.inflation_radius,
                      on_start=None if early is None else early.on_start)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    written = _write_outputs(result, Path(args.out), plot=not args.no_plot, figures=figures, early=early)
    sol = result.solution
    summary = (
        f"hpf-plan: {sol.status} in {sol.iterations} iterations (residual {sol.residual:.1e}, {sol.seconds:.2f} s);"
        f" path {result.path.status}, {result.metrics.length_m:.0f} m, U {result.metrics.cost_U:.0f} m;"
        f" wrote {', '.join(str(w) for w in written)}"
    )
    if not args.quiet:
        print(summary, file=sys.stderr)
    if not result.path.reached:
        print(f"error: the path did not reach the goal ({result.path.status})", file=sys.stderr)
        return 1
    return 0


def _may_name_dimensions(argv: Sequence[str]) -> bool:
    """Whether an argument can be ``--dimensions`` to :func:`hpf_planner.cli_3d.wants_3d`'s parse.

    The option, a prefix of it (argparse takes unique prefixes) or either with ``=VALUE``; without one, it is a 2-D
    plan.
    """
    return any(a.startswith("--d") and "--dimensions".startswith(a.split("=", 1)[0]) for a in argv)


def _main_3d(argv: Sequence[str]) -> int:
    """``hpf-plan --dimensions 3`` (:mod:`hpf_planner.cli_3d`): the same errors, outputs and exit codes as 2-D."""
    from .cli_3d import build_parser_3d, plan_from_args

    try:
        args = build_parser_3d(build_parser()).parse_args(list(argv))
    except _UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report = _progress(args.quiet)
    try:
        if not args.quiet:
            print(f"hpf-plan: planning in 3-D on {args.map} ...", file=sys.stderr)
        result = plan_from_args(args, default_drift=DEFAULT_DRIFT, progress=report)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    written = _write_outputs(result, Path(args.out), plot=not args.no_plot)  # type: ignore[arg-type]
    sol = result.solution
    if not args.quiet:
        print(f"hpf-plan: {sol.status} in {sol.iterations} iterations (residual {sol.residual:.1e},"
              f" {sol.seconds:.2f} s); 3-D path {result.path.status}, {result.metrics.length_m:.0f} m,"
              f" U {result.metrics.cost_U:.0f} m; wrote {', '.join(str(w) for w in written)}", file=sys.stderr)
    if not result.path.reached:
        print(f"error: the path did not reach the goal ({result.path.status})", file=sys.stderr)
        return 1
    return 0


def _entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    _entry()
