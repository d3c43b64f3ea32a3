"""Path quality of every planner on a fixed scenario suite, measured in one run.

    .venv/bin/python benchmarks/bench_path_quality.py [--n 200] [--write benchmarks/path_quality.md]
    .venv/bin/python benchmarks/bench_path_quality.py --convergence      # time-optimal error vs h

Scenarios (1 km x 1 km, airspeed 15 m/s, winds in m/s toward, ENU): the paper's vortex
(ccw and cw) behind a wall with two gaps, a double gyre with boxes, a headwind jet with a
block (9 m/s, and 13.5 m/s near the controllability limit), and random divergence-free
fields with random boxes over three seeds.

Planners: plain harmonic (drift ignored), the paper's utility (eq. 8), the ground-speed
utility, the time-optimal mode (hpf_planner.time_optimal), Dijkstra on 8- and 16-connected
grids with exact Zermelo edge times, the 16-connected search on the obstacles inflated by
INFLATION_M (10 m, Nav2-style; metrics against the true obstacles), and the Zermelo optimum
from HamiltonFastMarching's Rander2 model (run in benchmarks/.venv-hfm, made by
benchmarks/make_hfm_venv.sh; the column is left out, with a note, when that venv is missing).

Metrics, one evaluator for all paths: planned flight time through the wind (Zermelo ground
speed along each segment), cost U (eq. 2/3, K = 1), length, total turning, the largest
curvature on the path resampled every cell (against the fixed-wing's minimum turn radius
r = v^2 / (g tan 30 deg) = 39.7 m at 15 m/s), minimum clearance, compute time.

Flown time (``flown_time``; off with ``--no-flown``): the fixed-wing model (eq. 5) with the
stabilised hyper-state controller (eq. 15-18, wind-compensated, airspeed pinned at 15 m/s,
altitude held at 50 m) flies each planner's output through the same wind from the start,
heading at the planned path's point 3 cells along it, until within 2 cells of the goal. The
harmonic family and the time-optimal mode are flown on their own guidance field; the grid
searches and HFM on a pure-pursuit field over their path (``pure_pursuit.py``: carrot 2 turn
radii = 79 m ahead of the nearest path point, shortened to the line of sight; for the inflated
search, the line of sight of the inflated map, as a Nav2 controller on the inflated costmap;
collisions and clearance always against the true obstacles). Reported: flown
time (or how the flight ended), its ratio to the 16-connected search's flown time, minimum
clearance of the flown track, mean distance of the flown track to the planned path.

Equal clearance (with the flown columns): search-16 is also flown on the obstacles inflated by
FRONTIER_INFLATIONS_M (5-25 m); its flown time, interpolated over those flights at the
time-optimal flight's flown clearance (``equal_clearance_time``), is compared with the
time-optimal flight's (table "Flown time at equal clearance").
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
HFM_PYTHON = HERE / ".venv-hfm" / "bin" / "python"
AIRSPEED = 15.0
G = 9.80665
TURN_RADIUS_M = AIRSPEED**2 / (G * math.tan(math.radians(30.0)))
#: Safety radius of the inflated 16-connected search (row search-16-infl), m: Nav2-style inflation, every cell
#: whose centre lies within this distance of an obstacle cell's centre is lethal (2 cells at 5 m).
INFLATION_M = 10.0
#: Inflation radii (m) of the extra search-16 flights of the equal-clearance table (0 and INFLATION_M are the rows
#: search-16 and search-16-infl).
FRONTIER_INFLATIONS_M = (5.0, 15.0, 20.0, 25.0)


# ----------------------------------------------------------------------------- HFM worker (runs in .venv-hfm)


def hfm_worker(inp: str, out: str) -> None:
    """Zermelo time to the goal by HFM Rander2 and the geodesic from each start (numpy + agd only)."""
    import agd.Eikonal as Eik
    import agd.Metrics as Met

    Eik.dictIn.default_mode = "cpu"
    d = np.load(inp)
    va = float(d["airspeed"])
    u, v = d["u"].T, d["v"].T  # HFM arrays are [x, y]
    lam = va**2 - (u * u + v * v)
    m = np.empty((2, 2, *u.shape))
    m[0, 0] = (lam + u * u) / lam**2
    m[1, 1] = (lam + v * v) / lam**2
    m[0, 1] = m[1, 0] = u * v / lam**2
    # time FROM x TO the seed = distance from the seed in the reversed metric: omega = +w / lambda
    omega = np.stack([u / lam, v / lam])
    hfm = Eik.dictIn({"model": "Rander2", "exportValues": 1, "verbosity": 0, "order": 2})
    hfm["origin"] = d["origin"].tolist()
    hfm["gridScale"] = float(d["h"])
    hfm["dims"] = [u.shape[0], u.shape[1]]
    hfm["metric"] = Met.Rander(m, omega)
    hfm["walls"] = d["occupied"].T.astype(bool)
    hfm["seed"] = d["goal"].tolist()
    hfm["tips"] = d["starts"].tolist()
    t0 = time.perf_counter()
    res = hfm.Run()
    seconds = time.perf_counter() - t0
    geos = [np.asarray(g).T for g in res["geodesics"]]
    geo = {f"geo{i}": g for i, g in enumerate(geos)}
    np.savez(out, values=np.asarray(res["values"]).T, seconds=seconds, ngeo=len(geos), **geo)


if __name__ == "__main__" and len(sys.argv) == 4 and sys.argv[1] == "--hfm-worker":
    hfm_worker(sys.argv[2], sys.argv[3])
    sys.exit(0)

# ----------------------------------------------------------------------------- project imports (main venv)

from drift_forecast.scenarios import make_scenario  # noqa: E402
from hpf_common.grid import GridSpec  # noqa: E402
from hpf_common.template import DriftTemplate  # noqa: E402
from hpf_common.workspace import Workspace  # noqa: E402
from hpf_planner.cost_to_go import ground_speed  # noqa: E402
from hpf_planner.time_optimal import (  # noqa: E402
    TimeOptimalOptions,
    solve_time_optimal,
    time_optimal_guidance,
    zermelo_grid_search,
)


@dataclass
class Case:
    name: str
    ws: Workspace
    drift: DriftTemplate
    start: tuple[float, float]
    goal: tuple[float, float]
    note: str = ""


@dataclass
class Result:
    planner: str
    points: np.ndarray | None
    seconds: float
    status: str = "ok"
    metrics: dict = field(default_factory=dict)
    guidance: object = None  # the GuidanceField the planner outputs (None: a path only -> pure pursuit)
    pursuit_ws: Workspace | None = None  # obstacles the pure pursuit's line of sight respects (None: the case's)


def _boxes(grid: GridSpec, boxes: list[tuple[float, float, float, float]]) -> np.ndarray:
    x, y = grid.cell_centres()
    occ = np.zeros(grid.shape, bool)
    for x0, x1, y0, y1 in boxes:
        occ |= (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    return occ


def build_suite(n: int, seeds: tuple[int, ...] = (1, 2, 3)) -> list[Case]:
    grid = GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n))
    wall = [(490.0, 510.0, 0.0, 200.0), (490.0, 510.0, 280.0, 720.0), (490.0, 510.0, 800.0, 1000.0)]
    cases = []
    for direction in ("ccw", "cw"):
        cases.append(
            Case(
                f"vortex-{direction}",
                Workspace(grid, _boxes(grid, wall)),
                make_scenario(f"vortex:direction={direction},strength=6", grid),
                (150.0, 500.0),
                (850.0, 500.0),
                "paper fig. 7/11 vortex (6 m/s) behind a wall with gaps at y 200-280 and 720-800",
            )
        )
    cases.append(
        Case(
            "double-gyre",
            Workspace(grid, _boxes(grid, [(300, 380, 300, 700), (620, 700, 150, 450), (620, 700, 600, 900)])),
            make_scenario("double-gyre:strength=6", grid),
            (100.0, 150.0),
            (900.0, 850.0),
            "Shadden double gyre (6 m/s) with three boxes",
        )
    )
    cases.append(
        Case(
            "jet-headwind",
            Workspace(grid, _boxes(grid, [(450.0, 550.0, 600.0, 800.0)])),
            make_scenario("jet:u=-9,v=0,width=300", grid),
            (100.0, 500.0),
            (900.0, 500.0),
            "westward 9 m/s jet 300 m wide on the straight line east; a block north of it",
        )
    )
    cases.append(
        Case(
            "jet-strong",
            Workspace(grid, _boxes(grid, [(450.0, 550.0, 600.0, 800.0)])),
            make_scenario("jet:u=-13.5,v=0,width=300", grid),
            (100.0, 500.0),
            (900.0, 500.0),
            "the same jet at 13.5 m/s = 0.9 va (near the controllability limit)",
        )
    )
    for seed in seeds:
        rng = np.random.default_rng(seed)
        boxes = []
        while len(boxes) < 8:
            cx, cy = rng.uniform(150, 850, 2)
            w, h = rng.uniform(40, 140, 2)
            b = (cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2)
            if np.hypot(cx - 100, cy - 100) > 180 and np.hypot(cx - 900, cy - 900) > 180:
                boxes.append(b)
        cases.append(
            Case(
                f"random-{seed}",
                Workspace(grid, _boxes(grid, boxes)),
                make_scenario(f"random:seed={seed},scale=100,strength=7", grid),
                (100.0, 100.0),
                (900.0, 900.0),
                "random divergence-free field (7 m/s max, 100 m correlation) with 8 random boxes",
            )
        )
    return cases


def build_holdout_suite(n: int) -> list[Case]:
    """Worlds the time-optimal rule was not tuned on (``--holdout``): random seeds 4-9 and the suite's maps in
    other winds (vortex-cw at 8 m/s, vortex-ccw at 3 m/s, the double gyre at 8 m/s and nearly still, the jet at 11
    and 12.75 m/s = 0.85 va)."""
    import dataclasses

    cases = [c for c in build_suite(n, seeds=(4, 5, 6, 7, 8, 9)) if c.name.startswith("random-")]
    base = {c.name: c for c in build_suite(n, seeds=())}
    grid = base["vortex-cw"].ws.grid
    for name, src, spec, note in (
        ("vortex-cw-8", "vortex-cw", "vortex:direction=cw,strength=8", "vortex-cw's map, vortex at 8 m/s"),
        ("vortex-ccw-3", "vortex-ccw", "vortex:direction=ccw,strength=3", "vortex-ccw's map, vortex at 3 m/s"),
        ("gyre-8", "double-gyre", "double-gyre:strength=8", "double-gyre's map at 8 m/s"),
        ("gyre-still", "double-gyre", "double-gyre:strength=0.01", "double-gyre's map, nearly still air"),
        ("jet-11", "jet-headwind", "jet:u=-11,v=0,width=300", "the jet at 11 m/s"),
        ("jet-12.75", "jet-headwind", "jet:u=-12.75,v=0,width=300", "the jet at 12.75 m/s = 0.85 va"),
    ):
        cases.append(dataclasses.replace(base[src], name=name, drift=make_scenario(spec, grid), note=note))
    return cases


# ----------------------------------------------------------------------------- evaluator (one for all)


def _resample(points: np.ndarray, spacing: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.r_[True, seg > 1e-9]
    p = points[keep]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    if s[-1] <= spacing:
        return p
    t = np.linspace(0.0, s[-1], int(np.ceil(s[-1] / spacing)) + 1)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], axis=1)


def evaluate(points: np.ndarray, case: Case) -> dict:
    """Planned flight time, cost U, length, turning, curvature, clearance of one path.

    Flight time, cost, length and clearance by hpf_planner.metrics.path_metrics on the path as
    planned; turning and curvature by the same function on the path resampled every cell, so
    that a polyline's corners and a smooth curve's short steps are measured alike, leaving out
    the final snap onto the goal cell (points within 2 cells of the goal).
    """
    from hpf_planner.metrics import path_metrics

    h = case.ws.grid.resolution_m
    m = path_metrics(points, case.drift, case.ws, airspeed_mps=AIRSPEED)
    r = _resample(points, h)
    # the last ~2 cells are the snap onto the goal cell (every planner ends with one): not a turn to fly
    away = np.hypot(r[:, 0] - case.goal[0], r[:, 1] - case.goal[1]) > 2.0 * h
    r = r[away] if np.count_nonzero(away) >= 3 else r
    smooth = path_metrics(r, case.drift, case.ws, airspeed_mps=AIRSPEED)
    step = np.diff(r, axis=0)
    heading = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    turns = np.abs(np.diff(heading))
    seg = np.linalg.norm(step, axis=1)
    kappa = turns / np.maximum(0.5 * (seg[1:] + seg[:-1]), 1e-9) if turns.size else np.zeros(1)
    cells = case.ws.grid.cell_index(points)
    ny, nx = case.ws.grid.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < ny) & (cells[:, 1] >= 0) & (cells[:, 1] < nx)
    collides = (not np.all(inside)) or bool(np.any(case.ws.occupied[cells[inside, 0], cells[inside, 1]]))
    reached = bool(np.hypot(*(points[-1] - np.asarray(case.goal))) <= 2.0 * h)
    return {
        "flight_s": m.flight_time_s,
        "cost_U": m.cost_U,
        "length_m": m.length_m,
        "turning_rad": smooth.total_turning_rad,
        "max_curv": smooth.max_curvature_per_m,
        "over_turn": float(np.mean(kappa > 1.0 / TURN_RADIUS_M)) if kappa.size else 0.0,
        "clearance_m": m.min_clearance_m,
        "reached": reached,
        "collides": collides,
    }


LOOKAHEAD_TURN_RADII = 2.0  # pure-pursuit look-ahead for path-only planners, in turn radii (79 m)
ALTITUDE_M = 50.0
START_AHEAD_CELLS = 3


def flown_time(result: Result, case: Case, lookahead_m: float | None = None) -> dict:
    """Fly this planner's output with the fixed-wing model + controller in the case's wind.

    The harmonic family and the time-optimal mode are flown on their own GuidanceField; a
    path-only planner (grid searches, HFM) on a pure-pursuit field over its path
    (``pure_pursuit.pure_pursuit_field``, look-ahead ``lookahead_m``, default 2 turn radii).
    Every flight starts at the case's start, 50 m up, at 15 m/s airspeed, heading at the
    planned path's point 3 cells along it, and ends within 2 cells of the goal.

    Returns
    -------
    dict
        ``flown_s`` (time at the end: the flown time when reached), ``flown_status``,
        ``flown_reached``, ``flown_clear_m`` (minimum clearance of the flown track, 0 if it hit),
        ``flown_dev_m`` (mean distance of the flown track to the planned path).
    """
    from hpf_controller.simulation import path_deviation
    from hpf_planner.metrics import path_metrics
    from pure_pursuit import fly, pure_pursuit_field, resample

    h = case.ws.grid.resolution_m
    planned = np.asarray(result.points, dtype=np.float64)
    look = TURN_RADIUS_M * LOOKAHEAD_TURN_RADII if lookahead_m is None else lookahead_m
    guidance = result.guidance
    if guidance is None:
        guidance = pure_pursuit_field(planned, result.pursuit_ws or case.ws, look)
    dense, s = resample(planned, h)
    ahead = dense[min(int(np.searchsorted(s, START_AHEAD_CELLS * h)), dense.shape[0] - 1)]
    heading = math.atan2(ahead[1] - case.start[1], ahead[0] - case.start[0])
    budget = min(max(3.0 * result.metrics.get("flight_s", 200.0), 120.0), 1200.0)
    f = fly(guidance, case.start, heading, case.goal, case.drift, case.ws, airspeed_mps=AIRSPEED,
            altitude_m=ALTITUDE_M, goal_radius_m=2.0 * h, duration_s=budget)
    xy = f.track[:, :2]
    cells = case.ws.grid.cell_index(xy)
    ny, nx = case.ws.grid.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < ny) & (cells[:, 1] >= 0) & (cells[:, 1] < nx)
    hit = (not np.all(inside)) or bool(np.any(case.ws.occupied[cells[inside, 0], cells[inside, 1]]))
    sub = xy[:: max(1, int(round(1.0 / (AIRSPEED * 0.02))))]  # ~1 m apart
    clear = 0.0 if hit else path_metrics(sub, case.drift, case.ws, airspeed_mps=AIRSPEED).min_clearance_m
    return {
        "flown_s": f.time_s,
        "flown_status": f.status,
        "flown_reached": f.status == "reached",
        "flown_clear_m": clear,
        "flown_dev_m": float(np.mean(path_deviation(xy, dense))),
    }


# ----------------------------------------------------------------------------- planners


def _follow(field, case: Case) -> np.ndarray:
    from hpf_planner.navigation import integrate_path

    return np.asarray(integrate_path(field, case.ws, case.start, case.goal).points, dtype=np.float64)


def plan_harmonic_family(case: Case, utility: str) -> Result:
    from hpf_planner.navigation import guidance_field
    from hpf_planner.pursuit import launch_guidance
    from hpf_planner.solver import SolverOptions, solve_potential

    t0 = time.perf_counter()
    drift = None if utility == "harmonic" else case.drift
    sol = solve_potential(case.ws, drift, case.start, case.goal, SolverOptions(utility=utility, airspeed_mps=AIRSPEED))
    field_ = guidance_field(case.ws, sol)
    seconds = time.perf_counter() - t0  # solve + field, as for the time-optimal mode (path integration not timed)
    points = _follow(field_, case)
    # what planner_node publishes: the launch region pursues the planned path (hpf_planner.pursuit); timed
    t1 = time.perf_counter()
    flown_field = launch_guidance(field_, case.ws, points)
    seconds += time.perf_counter() - t1
    status = "ok" if sol.converged else f"not converged ({sol.residual:.1e})"
    return Result(utility, points, seconds, status, guidance=flown_field)


def plan_time_optimal(case: Case) -> Result:
    t0 = time.perf_counter()
    sol = solve_time_optimal(case.ws, case.drift, case.goal, TimeOptimalOptions(airspeed_mps=AIRSPEED))
    field_ = time_optimal_guidance(case.ws, sol)
    seconds = time.perf_counter() - t0
    return Result("time-optimal", _follow(field_, case), seconds, sol.status, guidance=field_)


def plan_search(case: Case, connectivity: int, inflation_m: float = 0.0) -> Result:
    """Dijkstra with Zermelo edge times; with ``inflation_m`` > 0 on the inflated obstacles (row "search-16-infl").

    Its metrics are taken on the true obstacles; the inflated map is the one its pure pursuit's line of sight
    respects. Compute time: the inflation + graph build + Dijkstra.
    """
    name = f"search-{connectivity}" + ("-infl" if inflation_m > 0 else "")
    t0 = time.perf_counter()
    ws = inflated_workspace(case.ws, inflation_m)
    t_inflate = time.perf_counter() - t0
    try:
        start_rc = ws.require_free("start", case.start)
        ws.require_free("goal", case.goal)
    except ValueError as exc:
        return Result(name, None, t_inflate, f"unplannable ({exc})")
    res = zermelo_grid_search(ws, case.drift, case.goal, airspeed_mps=AIRSPEED, connectivity=connectivity)
    seconds = t_inflate + res.seconds
    cells = res.path_indices(start_rc)
    if cells.shape[0] == 0:
        return Result(name, None, seconds, "unreachable")
    x, y = case.ws.grid.cell_centres()
    pts = np.stack([x[cells[:, 0], cells[:, 1]], y[cells[:, 0], cells[:, 1]]], axis=1)
    pts = np.vstack([case.start, pts[1:-1], case.goal])
    return Result(name, pts, seconds, pursuit_ws=ws if ws is not case.ws else None)


def inflated_workspace(ws: Workspace, radius_m: float = INFLATION_M) -> Workspace:
    """``ws`` with every cell whose centre is within ``radius_m`` of an obstacle cell's centre made an obstacle.

    Nav2-style inflation of the obstacles (not of the map edge); ``radius_m`` 0 returns ``ws``.
    """
    from scipy import ndimage

    if radius_m <= 0 or not np.any(ws.occupied):
        return ws
    dist = ndimage.distance_transform_edt(~ws.occupied, sampling=ws.grid.spacing_m[::-1])
    return Workspace(ws.grid, ws.occupied | (np.asarray(dist) <= radius_m))


def plan_hfm(cases: list[Case]) -> dict[str, Result]:
    """One HFM subprocess per case; {} when the venv is missing."""
    if not HFM_PYTHON.exists():
        return {}
    out: dict[str, Result] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            grid = case.ws.grid
            w = case.drift.on_grid(grid).components
            speed = np.hypot(w[0], w[1])
            scale = np.where(speed > 0.95 * AIRSPEED, 0.95 * AIRSPEED / np.maximum(speed, 1e-12), 1.0)
            inp, res = os.path.join(tmp, f"{case.name}.npz"), os.path.join(tmp, f"{case.name}-out.npz")
            np.savez(
                inp, u=w[0] * scale, v=w[1] * scale, occupied=case.ws.occupied, origin=np.asarray(grid.origin),
                h=grid.resolution_m, goal=np.asarray(case.goal), starts=np.asarray([case.start]), airspeed=AIRSPEED,
            )
            proc = subprocess.run([str(HFM_PYTHON), str(Path(__file__).resolve()), "--hfm-worker", inp, res],
                                  capture_output=True, text=True, timeout=600)
            if proc.returncode != 0:
                why = (proc.stderr.strip().splitlines() or ["?"])[-1][:80]
                out[case.name] = Result("hfm-rander2", None, 0.0, "failed: " + why)
                continue
            d = np.load(res)
            geo = np.asarray(d["geo0"])
            out[case.name] = Result("hfm-rander2", geo, float(d["seconds"]))
    return out


# ----------------------------------------------------------------------------- tables


PLANNERS = ("harmonic", "paper", "ground-speed", "time-optimal", "search-8", "search-16", "search-16-infl",
            "hfm-rander2")


SWEEP_TURN_RADII = (1.0, 3.0)


def run_suite(cases: list[Case], *, with_hfm: bool = True, flown: bool = True,
              sweep: bool = False) -> dict[str, dict[str, Result]]:
    hfm = plan_hfm(cases) if with_hfm else {}
    table: dict[str, dict[str, Result]] = {}
    for case in cases:
        rows: dict[str, Result] = {}
        for name in PLANNERS:
            try:
                if name in ("harmonic", "paper", "ground-speed"):
                    r = plan_harmonic_family(case, name)
                elif name == "time-optimal":
                    r = plan_time_optimal(case)
                elif name == "search-16-infl":
                    r = plan_search(case, 16, INFLATION_M)
                elif name.startswith("search-"):
                    r = plan_search(case, int(name.split("-")[1]))
                else:
                    if case.name not in hfm:
                        continue
                    r = hfm[case.name]
            except ImportError as exc:
                r = Result(name, None, 0.0, f"unavailable ({exc})")
            if r.points is not None and len(r.points) >= 2:
                r.metrics = evaluate(r.points, case)
                if flown:
                    r.metrics.update(flown_time(r, case))
                    if sweep and r.guidance is None:
                        r.metrics["sweep"] = {k: flown_time(r, case, k * TURN_RADIUS_M) for k in SWEEP_TURN_RADII}
            rows[name] = r
        if flown and "search-16" in rows and rows["search-16"].metrics:
            rows["search-16"].metrics["frontier"] = clearance_frontier(case, rows)
        table[case.name] = rows
        print(f"  {case.name}: done", file=sys.stderr, flush=True)
    return table


def clearance_frontier(case: Case, rows: dict[str, Result]) -> dict[float, dict]:
    """search-16 flown on the obstacles inflated by 0, 5, ..., 25 m: {radius m: flown metrics} (the table's points).

    Radius 0 and INFLATION_M reuse the search-16 and search-16-infl rows' flights.
    """
    out: dict[float, dict] = {0.0: rows["search-16"].metrics}
    if "search-16-infl" in rows and "flown_s" in rows["search-16-infl"].metrics:
        out[INFLATION_M] = rows["search-16-infl"].metrics
    for radius in FRONTIER_INFLATIONS_M:
        r = plan_search(case, 16, radius)
        if r.points is not None and len(r.points) >= 2:
            r.metrics = evaluate(r.points, case)
            r.metrics.update(flown_time(r, case))
            out[radius] = r.metrics
    return dict(sorted(out.items()))


def equal_clearance_time(frontier: dict[float, dict], clearance_m: float) -> float:
    """search-16's flown time at ``clearance_m`` of flown clearance, from its inflated flights.

    The flights that reached form (clearance, time) points; the Pareto ones (no other flight both as clear and
    faster) are interpolated linearly in clearance. Below the least clear of them: its time (the fastest flight
    at least that clear); above the clearest: nan (no search-16 flight is that clear).
    """
    pts = sorted((m["flown_clear_m"], m["flown_s"]) for m in frontier.values() if m.get("flown_reached"))
    pareto: list[tuple[float, float]] = []
    for c, t in reversed(pts):  # from the clearest down: keep a point only if faster than every clearer one
        if not pareto or t < pareto[-1][1]:
            pareto.append((c, t))
    if not pareto:
        return float("nan")
    pareto.reverse()
    cs, ts = np.array([p[0] for p in pareto]), np.array([p[1] for p in pareto])
    return float(np.interp(clearance_m, cs, ts, left=ts[0], right=np.nan))


def equal_clearance_table(cases: list[Case], table: dict[str, dict[str, Result]]) -> str:
    """Time-optimal flown time against search-16 flown as clear of the obstacles (interpolated over inflations)."""
    radii = sorted({0.0, INFLATION_M, *FRONTIER_INFLATIONS_M})
    head = " | ".join(f"{r:g} m" for r in radii)
    lines = [f"| scenario | time-optimal flown s (clear m) | search-16 flown s (clear m) at inflation {head} | "
             "search-16 at the time-optimal's clearance s | time-optimal vs it |",
             "|---|---|" + "---|" * len(radii) + "---|---|"]
    for case in cases:
        rows = table[case.name]
        to, s16 = rows.get("time-optimal"), rows.get("search-16")
        if to is None or s16 is None or "frontier" not in s16.metrics or "flown_s" not in to.metrics:
            continue
        frontier = s16.metrics["frontier"]
        cells = []
        for r in radii:
            m = frontier.get(r)
            if m is None:
                cells.append("-")
            elif m["flown_reached"]:
                cells.append(f"{m['flown_s']:.2f} ({m['flown_clear_m']:.1f})")
            else:
                cells.append(f"{m['flown_status']} at {m['flown_s']:.1f}")
        tm = to.metrics
        if not tm["flown_reached"]:
            lines.append(f"| {case.name} | {tm['flown_status']} | " + " | ".join(cells) + " | - | - |")
            continue
        eq = equal_clearance_time(frontier, tm["flown_clear_m"])
        if np.isfinite(eq):
            word = "no worse" if tm["flown_s"] <= eq else "slower"
            verdict = f"{tm['flown_s'] / eq:.3f} ({tm['flown_s'] - eq:+.2f} s, {word})"
            eq_txt = f"{eq:.2f}"
        else:
            verdict, eq_txt = "- (no search-16 flight as clear)", "-"
        lines.append(f"| {case.name} | {tm['flown_s']:.2f} ({tm['flown_clear_m']:.1f}) | " + " | ".join(cells)
                     + f" | {eq_txt} | {verdict} |")
    return "\n".join(lines) + "\n"


def _ref(rows: dict[str, Result]) -> tuple[str, float]:
    for name in ("hfm-rander2", "search-16"):
        r = rows.get(name)
        if r is not None and r.metrics.get("reached"):
            return name, r.metrics["flight_s"]
    return "", float("nan")


def _flown_ref(rows: dict[str, Result]) -> float:
    r = rows.get("search-16")
    return r.metrics["flown_s"] if r is not None and r.metrics.get("flown_reached") else float("nan")


def _flown_cells(m: dict, ref: float) -> str:
    if "flown_s" not in m:
        return "- | - | - | -"
    if not m["flown_reached"]:
        return f"{m['flown_status']} at {m['flown_s']:.1f} | - | {m['flown_clear_m']:.1f} | {m['flown_dev_m']:.1f}"
    ratio = f"{m['flown_s'] / ref:.3f}" if np.isfinite(ref) else "-"
    return f"{m['flown_s']:.1f} | {ratio} | {m['flown_clear_m']:.1f} | {m['flown_dev_m']:.1f}"


def flown_target_table(cases: list[Case], table: dict[str, dict[str, Result]]) -> str:
    """Target of issue 8: time-optimal flown time no worse than the 16-connected search's flown path."""
    lines = [f"| scenario | time-optimal flown s | search-16 flown s | ratio | hfm flown s | target | "
             f"search-16-infl flown s ({INFLATION_M:g} m inflation) | time-optimal vs search-16-infl |",
             "|---|---|---|---|---|---|---|---|"]
    for case in cases:
        rows = table[case.name]

        def cell(name: str, rows: dict[str, Result] = rows) -> tuple[str, float | None]:
            r = rows.get(name)
            if r is None or "flown_s" not in r.metrics:
                return "-", None
            m = r.metrics
            if not m["flown_reached"]:
                return f"{m['flown_status']} at {m['flown_s']:.1f}", None
            return f"{m['flown_s']:.1f}", m["flown_s"]

        (to_txt, to), (s16_txt, s16), (hfm_txt, _) = cell("time-optimal"), cell("search-16"), cell("hfm-rander2")
        if to is None:
            verdict, ratio = "missed (time-optimal did not reach)", "-"
        elif s16 is None:
            verdict, ratio = "met (search-16 did not reach)", "-"
        else:
            ratio = f"{to / s16:.3f}"
            verdict = "met" if to <= s16 else f"missed by {to - s16:.2f} s ({100 * (to / s16 - 1):.1f} %)"
        infl_txt, infl = cell("search-16-infl")
        if infl is None or to is None:
            vs_infl = "-"
        else:
            vs_infl = f"{to / infl:.3f} ({to - infl:+.2f} s, {'no worse' if to <= infl else 'slower'})"
        lines.append(f"| {case.name} | {to_txt} | {s16_txt} | {ratio} | {hfm_txt} | {verdict} | {infl_txt} | "
                     f"{vs_infl} |")
    return "\n".join(lines) + "\n"


def sweep_table(cases: list[Case], table: dict[str, dict[str, Result]]) -> str:
    """Flown time of the path-only planners against the pure-pursuit look-ahead (in turn radii)."""
    looks = sorted((*SWEEP_TURN_RADII, LOOKAHEAD_TURN_RADII))
    head = " | ".join(f"L = {k:g} r ({k * TURN_RADIUS_M:.0f} m)" for k in looks)
    lines = [f"| scenario | planner | {head} |", "|---|---|" + "---|" * len(looks)]
    for case in cases:
        for name, r in table[case.name].items():
            if "sweep" not in r.metrics:
                continue
            runs = {**r.metrics["sweep"], LOOKAHEAD_TURN_RADII: r.metrics}
            cells = []
            for k in looks:
                m = runs[k]
                ended = f"{m['flown_s']:.1f}"
                cells.append(ended if m["flown_reached"] else f"{m['flown_status']} at {ended}")
            lines.append(f"| {case.name} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def format_tables(cases: list[Case], table: dict[str, dict[str, Result]]) -> str:
    lines = []
    for case in cases:
        rows = table[case.name]
        ref_name, ref = _ref(rows)
        lines.append(f"### {case.name}\n\n{case.note}; start {case.start}, goal {case.goal}. Reference: {ref_name}.\n")
        lines.append(
            "| planner | flight s | vs ref | cost U | length m | turning rad | max curv 1/m (r_min 39.7 m) | "
            "over turn % | min clear m | compute s | flown s | flown vs search-16 | flown clear m | flown dev m | "
            "status |"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for name, r in rows.items():
            m = r.metrics
            if not m:
                blank = " | ".join(["-"] * 8)
                lines.append(f"| {name} | {blank} | {r.seconds:.3f} | - | - | - | - | {r.status} |")
                continue
            flag = "" if m["reached"] else " (did not reach)"
            flag += " (collides)" if m["collides"] else ""
            flown = _flown_cells(m, _flown_ref(rows))
            lines.append(
                f"| {name} | {m['flight_s']:.1f} | {m['flight_s'] / ref:.3f} | {m['cost_U']:.0f} | "
                f"{m['length_m']:.0f} | "
                f"{m['turning_rad']:.2f} | {m['max_curv']:.4f} | {100 * m['over_turn']:.1f} | {m['clearance_m']:.1f} | "
                f"{r.seconds:.3f} | {flown} | {r.status[:60]}{flag} |"
            )
        lines.append("")
    # summary: flight time ratio to the reference, turning, compute time, per planner
    lines.append("### Summary (ratio of planned flight time to the reference; geometric mean over scenarios)\n")
    lines.append(
        "| planner | mean ratio | worst ratio | mean turning rad | mean max curv 1/m | mean compute s | reached | "
        "flown reached | flown vs search-16 (geo mean, reached by both) | worst flown vs search-16 |"
    )
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for name in PLANNERS:
        ratios, turning, curv, secs, ok = [], [], [], [], 0
        flown_ok, flown_ratio, n_flown = 0, [], 0
        for case in cases:
            r = table[case.name].get(name)
            _, ref = _ref(table[case.name])
            if r is None or not r.metrics:
                continue
            ok += int(r.metrics["reached"] and not r.metrics["collides"])
            ratios.append(r.metrics["flight_s"] / ref)
            turning.append(r.metrics["turning_rad"])
            curv.append(r.metrics["max_curv"])
            secs.append(r.seconds)
            if "flown_s" in r.metrics:
                n_flown += 1
                flown_ok += int(r.metrics["flown_reached"])
                ref_f = _flown_ref(table[case.name])
                if r.metrics["flown_reached"] and np.isfinite(ref_f):
                    flown_ratio.append(r.metrics["flown_s"] / ref_f)
        if not ratios:
            continue
        fr = (f"{math.exp(np.mean(np.log(flown_ratio))):.3f} | {max(flown_ratio):.3f}" if flown_ratio else "- | -")
        lines.append(
            f"| {name} | {math.exp(np.mean(np.log(ratios))):.3f} | {max(ratios):.3f} | {np.mean(turning):.2f} | "
            f"{np.mean(curv):.4f} | {np.mean(secs):.3f} | {ok}/{len(ratios)} | {flown_ok}/{n_flown} | {fr} |"
        )
    if any("flown_s" in r.metrics for rows in table.values() for r in rows.values()):
        lines.append("\n### Flown-time target: time-optimal no worse than the 16-connected search's flown path\n")
        lines.append(flown_target_table(cases, table))
    if any("frontier" in r.metrics for rows in table.values() for r in rows.values()):
        lines.append("\n### Flown time at equal clearance: time-optimal against search-16 flown as far from the "
                     "obstacles\n")
        lines.append(equal_clearance_table(cases, table))
    if any("sweep" in r.metrics for rows in table.values() for r in rows.values()):
        lines.append("\n### Pure-pursuit look-ahead: flown time of the path-only planners (s, or how it ended)\n")
        lines.append(sweep_table(cases, table))
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- convergence (docs table)


def convergence_table() -> str:
    va = AIRSPEED
    lines = ["| cells | h m | eps s | eps*va m | mean rel err | max rel err | raw (uncorrected) mean | solve s |",
             "|---|---|---|---|---|---|---|---|"]
    for wind in ((0.0, 0.0), (6.0, 2.0)):
        lines.append(f"| wind {wind} m/s | | | | | | | |")
        for n in (40, 80, 160, 320):
            grid = GridSpec.square((0.0, 0.0), 800.0 / n, (n, n))
            h = 800.0 / n
            goal = (400.0 + h / 2, 400.0 + h / 2)
            drift = DriftTemplate.from_uv(grid, np.full(grid.shape, wind[0]), np.full(grid.shape, wind[1]))
            sol = solve_time_optimal(Workspace.empty(grid), drift, goal, TimeOptimalOptions(airspeed_mps=va))
            x, y = grid.cell_centres()
            d = np.stack([goal[0] - x, goal[1] - y])
            dist = np.hypot(d[0], d[1])
            e = d / np.maximum(dist, 1e-12)
            exact = dist / ground_speed(e, np.asarray(wind)[:, None, None] * np.ones_like(e), va)
            border = np.minimum.reduce([x, y, 800.0 - x, 800.0 - y])
            m = (border > 150.0) & (dist > 100.0)
            rel = np.abs(sol.travel_time_s[m] - exact[m]) / exact[m]
            raw = np.abs(sol.raw_travel_time_s[m] - exact[m]) / exact[m]
            lines.append(f"| {n} | {h:.2f} | {sol.epsilon:.3f} | {sol.epsilon * va:.1f} | {rel.mean():.4f} | "
                         f"{rel.max():.4f} | {raw.mean():.4f} | {sol.seconds:.2f} |")
    return "\n".join(lines) + "\n"


def bias_table(ratios: tuple[float, ...] = (0.0, 0.3, 0.5, 0.72, 0.9)) -> str:
    """docs/time_optimal.md's bias table: uniform wind ``r va`` toward +x on 1 km, 200 cells, goal at the centre.

    Mean of ``(T - exact) / eps`` over the cells 150-300 m from the goal within 10 degrees of each direction
    (upwind: the flight is against the wind), for ``travel_time_s`` and for the raw ``T_eps``; and the mean
    relative error there. The same measurement as ``test_bias_in_strong_uniform_wind_...``.
    """
    va = AIRSPEED
    n, size = 200, 1000.0
    grid = GridSpec.square((0.0, 0.0), size / n, (n, n))
    goal = (size / 2 + 2.5, size / 2 + 2.5)
    x, y = grid.cell_centres()
    d = np.stack([goal[0] - x, goal[1] - y])
    dist = np.hypot(d[0], d[1])
    e = d / np.maximum(dist, 1e-12)
    angle = np.degrees(np.arctan2(y - goal[1], x - goal[0]))
    ring = (dist > 150.0) & (dist < 300.0)
    lines = ["| `|w|/va` | eps s | upwind | crosswind | downwind | raw up / cross / down | rel err up / cross / down |",
             "|---|---|---|---|---|---|---|"]
    for r in ratios:
        wind = np.array([r * va, 0.0])
        drift = DriftTemplate.from_uv(grid, np.full(grid.shape, wind[0]), np.full(grid.shape, wind[1]))
        sol = solve_time_optimal(Workspace.empty(grid), drift, goal, TimeOptimalOptions(airspeed_mps=va))
        exact = dist / ground_speed(e, wind[:, None, None] * np.ones_like(e), va)
        cols, raws, rels = [], [], []
        for centre in (0.0, 90.0, 180.0):
            m = ring & (np.abs((angle - centre + 180.0) % 360.0 - 180.0) < 10.0)
            cols.append(float(np.mean(sol.travel_time_s[m] - exact[m])) / sol.epsilon)
            raws.append(float(np.mean(sol.raw_travel_time_s[m] - exact[m])) / sol.epsilon)
            rels.append(100.0 * float(np.mean(np.abs(sol.travel_time_s[m] - exact[m]) / exact[m])))
        lines.append(f"| {r:g} | {sol.epsilon:.3f} | {cols[0]:+.2f} | {cols[1]:+.2f} | {cols[2]:+.2f} | "
                     + " / ".join(f"{v:+.2f}" for v in raws) + " | " + " / ".join(f"{v:.2f} %" for v in rels) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="cells per side (default 200: 5 m cells)")
    ap.add_argument("--write", type=Path, help="also write the tables (markdown) to this file")
    ap.add_argument("--no-hfm", action="store_true", help="skip the HamiltonFastMarching reference")
    ap.add_argument("--only", nargs="*", help="scenario names to run")
    ap.add_argument("--no-flown", action="store_true", help="skip flying each output with the vehicle model")
    ap.add_argument("--sweep", action="store_true",
                    help="also fly the path-only planners at look-aheads of 1 and 3 turn radii")
    ap.add_argument("--convergence", action="store_true", help="print the time-optimal convergence table and exit")
    ap.add_argument("--bias", action="store_true", help="print the time-optimal uniform-wind bias table and exit")
    ap.add_argument("--holdout", action="store_true",
                    help="run the held-out worlds (build_holdout_suite) instead of the suite")
    args = ap.parse_args(argv)
    if args.convergence:
        print(convergence_table())
        return 0
    if args.bias:
        print(bias_table())
        return 0
    cases = build_holdout_suite(args.n) if args.holdout else build_suite(args.n)
    if args.only:
        cases = [c for c in cases if c.name in args.only]
    t0 = time.perf_counter()
    table = run_suite(cases, with_hfm=not args.no_hfm, flown=not args.no_flown, sweep=args.sweep)
    text = format_tables(cases, table)
    extra = (" --holdout" if args.holdout else "") + (" --sweep" if args.sweep else "") + (
        " --no-flown" if args.no_flown else "")
    header = (f"Command: `.venv/bin/python benchmarks/bench_path_quality.py --n {args.n}{extra}`; "
              f"{args.n}x{args.n} cells of {1000.0 / args.n:g} m, airspeed {AIRSPEED:g} m/s, "
              f"total {time.perf_counter() - t0:.0f} s.\n")
    if not HFM_PYTHON.exists() and not args.no_hfm:
        header += "HFM reference skipped: run benchmarks/make_hfm_venv.sh first.\n"
    print(header)
    print(text)
    if args.write:
        args.write.write_text(header + "\n" + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
