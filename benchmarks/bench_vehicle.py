"""Flown (dynamic) against kinematic path on the paper's vortex scenarios (figure 19).

The fixed-wing model with the hyper-state controller follows the drift-aware guidance
through the same wind, for the stabilised and the paper's exact law, with and without
wind compensation. Distances are from each flown point to the kinematic path (the
gradient trajectory of eq. 1), measured from 50 m along it (the start cell is the
potential's source, where the guidance fans out in every direction).

    .venv/bin/python benchmarks/bench_vehicle.py --n 200 --resolution 5
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_controller.control_law import ControllerConfig, HyperStateController
from hpf_controller.models import FixedWingModel
from hpf_controller.simulation import SimulationConfig, WindModel, path_deviation, simulate_closed_loop
from hpf_planner.navigation import guidance_field, integrate_path
from hpf_planner.solver import SolverOptions, solve_potential


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--resolution", type=float, default=5.0)
    args = ap.parse_args()
    n, res = args.n, args.resolution
    g = GridSpec.square((0.0, 0.0), res, (n, n))
    side = n * res
    x, y = g.cell_centres()
    occ = (np.abs(x - 0.5 * side) < 0.06 * side) & (np.abs(y - 0.75 * side) < 0.08 * side)
    occ |= (np.abs(x - 0.75 * side) < 0.05 * side) & (np.abs(y - 0.35 * side) < 0.1 * side)
    ws = Workspace(g, occ)
    start, goal = (0.15 * side, 0.15 * side), (0.85 * side, 0.85 * side)
    print("| grid | vortex | law | wind comp. | status | kinematic length m | mean dev m | mean/len % | max dev m "
          "| flight s | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for direction in ["ccw", "cw"]:
        drift = make_scenario(f"vortex:direction={direction}", g)
        sol = solve_potential(ws, drift, start, goal, SolverOptions(utility="paper"))
        field = guidance_field(ws, sol)
        pts = integrate_path(field, ws, start, goal).points
        kin = pts[int(np.argmax(np.linalg.norm(pts - pts[0], axis=1) >= 50.0)):]
        klen = float(np.sum(np.linalg.norm(np.diff(kin, axis=0), axis=1)))
        step = kin[3] - kin[0]
        for law, comp in [("stabilised", True), ("paper", True), ("stabilised", False), ("paper", False)]:
            ctl = HyperStateController(FixedWingModel(), ControllerConfig(law=law, wind_compensation=comp))
            t0 = time.perf_counter()
            r = simulate_closed_loop(
                ctl, field, (*kin[0], 50.0), float(np.arctan2(step[1], step[0])), wind=WindModel([drift]),
                workspace=ws, config=SimulationConfig(goal_xy=goal, goal_radius_m=2 * res, duration_s=500),
            )
            wall = time.perf_counter() - t0
            dev = path_deviation(r.X[:, :2], kin)
            print(f"| {n}x{n} @ {res:g} m | {direction} | {law} | {comp} | {r.status} | {klen:.0f} | {dev.mean():.2f} "
                  f"| {100 * dev.mean() / klen:.2f} | {dev.max():.2f} | {r.t[-1]:.1f} | {wall:.1f} |")


if __name__ == "__main__":
    main()
