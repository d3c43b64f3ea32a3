"""Clearance margin: what it costs (against the solve it wraps) and what it buys (flown clearance).

Part 1, compute, side by side in one run on the demo map's five boxes at several grid sizes:
``plan_workspace`` (grow the obstacles, check the route) and ``extend_into_margin`` (guidance
in the margin) against the drift-aware solve itself (random wind), best of ``--repeat``.

Part 2, flight, on the paper's figure-12 workspace (demo map, random wind 5 m/s): the
fixed-wing with the hyper-state controller (0.1 s control period) from ``--takeoffs``
take-offs perturbed by up to 15 m and 0.6 rad, for each radius: reached, minimum and median
of the flown tracks' minimum clearance, mean flight time.

    .venv/bin/python benchmarks/bench_margin.py            # writes benchmarks/margin.md, ~2 min
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from drift_forecast.maps import DEMO_MAP_BOXES, load_workspace, occupancy_from_boxes
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_controller.control_law import ControllerConfig, HyperStateController
from hpf_controller.models import FixedWingModel
from hpf_controller.simulation import SimulationConfig, WindModel, simulate_closed_loop
from hpf_planner.margin import extend_into_margin, plan_workspace
from hpf_planner.navigation import guidance_field, integrate_path
from hpf_planner.pursuit import launch_guidance
from hpf_planner.solver import solve_potential

ROOT = Path(__file__).resolve().parents[1]
DEMO_MAP = ROOT / "src" / "drift_forecast" / "config" / "maps" / "demo.yaml"
WIND = "random:seed=7,scale=150,strength=5"
START, GOAL = (100.0, 100.0), (900.0, 900.0)


def _boxes(n: int) -> Workspace:
    """The demo map's five boxes (``DEMO_MAP_BOXES``) on an n x n grid of the same 1 km square."""
    occ = occupancy_from_boxes(GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n)), DEMO_MAP_BOXES)
    return Workspace.from_occupancy(occ.grid, occ.data)


def compute_table(sizes: list[int], radius: float, repeat: int) -> list[str]:
    rows = ["| grid | plan_workspace s | solve s | extend_into_margin s | margin / solve |", "|---|---|---|---|---|"]
    for n in sizes:
        ws = _boxes(n)
        drift = make_scenario(WIND, ws.grid)
        best: dict[str, float] = {}
        for _ in range(repeat):
            t0 = time.perf_counter()
            mp = plan_workspace(ws, radius, START, GOAL)
            t1 = time.perf_counter()
            field = guidance_field(mp.workspace, solve_potential(mp.workspace, drift, mp.start, GOAL))
            t2 = time.perf_counter()
            extend_into_margin(field, ws, mp.radius_m)
            t3 = time.perf_counter()
            for key, value in (("grow", t1 - t0), ("solve", t2 - t1), ("extend", t3 - t2)):
                best[key] = min(best.get(key, np.inf), value)
        ratio = (best["grow"] + best["extend"]) / best["solve"]
        rows.append(f"| {n} x {n} | {best['grow']:.4f} | {best['solve']:.3f} | {best['extend']:.4f} | {ratio:.3f} |")
        print(rows[-1], flush=True)
    return rows


def flight_table(radii: list[float], takeoffs: int) -> list[str]:
    ws = load_workspace(DEMO_MAP)
    drift = make_scenario(WIND, ws.grid)
    ctl = HyperStateController(FixedWingModel(), ControllerConfig(cruise_speed_mps=15.0, target_altitude_m=100.0,
                                                                  min_air_speed_mps=12.0))
    clearance = ws.clearance_m()
    rng = np.random.default_rng(0)
    starts = [(np.asarray(START) + rng.uniform(-15.0, 15.0, 2), -0.87 + rng.uniform(-0.6, 0.6))
              for _ in range(takeoffs)]
    rows = ["| inflation radius m | reached | min flown clearance m | median m | mean flight s |",
            "|---|---|---|---|---|"]
    for radius in radii:
        mp = plan_workspace(ws, radius, START, GOAL)
        field = guidance_field(mp.workspace, solve_potential(mp.workspace, drift, mp.start, GOAL))
        path = integrate_path(field, mp.workspace, mp.start, GOAL).points
        field = extend_into_margin(launch_guidance(field, mp.workspace, path), ws, mp.radius_m)
        worst, times, reached = [], [], 0
        for xy, heading in starts:
            r = simulate_closed_loop(ctl, field, (xy[0], xy[1], 100.0), heading, wind=WindModel([drift]),
                                     workspace=ws, config=SimulationConfig(goal_xy=GOAL, goal_radius_m=25.0,
                                                                          duration_s=400.0, control_period_s=0.1))
            idx = np.clip(ws.grid.cell_index(r.X[:, :2]), 0, np.asarray(ws.grid.shape) - 1)
            worst.append(float(clearance[tuple(idx.T)].min()))
            if r.status == "reached":
                reached += 1
                times.append(r.t[-1])
        rows.append(f"| {radius:g} | {reached}/{takeoffs} | {min(worst):.1f} | {np.median(worst):.1f} "
                    f"| {np.mean(times):.1f} |")
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", type=int, default=[200, 512, 1024])
    ap.add_argument("--radius", type=float, default=30.0, help="radius of the compute part, m")
    ap.add_argument("--radii", nargs="+", type=float, default=[0.0, 15.0, 30.0])
    ap.add_argument("--takeoffs", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "margin.md")
    args = ap.parse_args()
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_margin.py` "
        f"(sizes {' '.join(map(str, args.sizes))}, radius {args.radius:g} m, radii "
        f"{' '.join(f'{r:g}' for r in args.radii)}, {args.takeoffs} take-offs, best of {args.repeat}).",
        "",
        f"Compute, demo map's boxes, random wind, {args.radius:g} m margin (seconds; margin = plan_workspace + "
        "extend_into_margin):",
        "",
        *compute_table(args.sizes, args.radius, args.repeat),
        "",
        "Flight, figure 12's workspace, fixed-wing + hyper-state law, take-offs perturbed by up to 15 m and 0.6 rad:",
        "",
        *flight_table(args.radii, args.takeoffs),
        "",
    ]
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
