"""Mission runtime: sim seconds per wall second, lockstep and free-running, one process and --processes.

Every row is one `hpf-mission` run of the scenario (real DDS, its own domain), side by side in one run of
this script; the ceiling is the ROS-free closed loop (`hpf_controller.simulation.simulate_closed_loop`: the
same model, controller and take-off guidance, no messages). The flight's wall time runs from the vehicle's
start (the simulator launched, after the take-off plan) to the outcome; re-plans in flight are in it.
Each lockstep row also checks the lockstep's promise: its flight equals the other lockstep row's.

    .venv/bin/python benchmarks/bench_mission.py [--scenarios ccw_vortex two_templates_optimal] [--write FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HPF_MISSION = str(Path(sys.executable).with_name("hpf-mission"))
RUNS = [
    ("lockstep, one process", ["--lockstep"]),
    ("lockstep, --processes", ["--lockstep", "--processes"]),
    ("free-running, one process (real time)", ["--no-lockstep"]),
    ("free-running, --processes (the scenario's 3x)", ["--no-lockstep", "--processes"]),
]


def _mission(scenario: str, extra: list[str], out: Path, domain: int) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env["PATH"] = f"{Path(sys.executable).parent}:{env.get('PATH', '')}"
    t0 = time.perf_counter()
    to_summary = float("nan")
    with subprocess.Popen([HPF_MISSION, "--scenario", scenario, "--no-figures", "--out", str(out), *extra], env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) as proc:
        assert proc.stderr is not None
        for line in proc.stderr:  # the command's start to its summary line (the measure)
            if line.startswith("[mission] summary:"):
                to_summary = time.perf_counter() - t0
        proc.wait(timeout=900)
    summary = json.loads((out / "summary.json").read_text())
    summary["_total_wall_s"] = time.perf_counter() - t0
    summary["_to_summary_s"] = to_summary
    return summary


def _trajectory(bag: Path) -> np.ndarray:
    from hpf_bringup.ros_report import odometry_track

    return odometry_track(bag)


def _ceiling(scenario: str) -> tuple[float, float]:
    """(sim s, wall s) of the ROS-free closed loop on the scenario's take-off guidance."""
    from drift_forecast.maps import load_map_yaml
    from drift_forecast.sources import load_drift
    from hpf_bringup.ros_report import planner_config
    from hpf_bringup.scenario import load_scenario
    from hpf_common.timeline import Forecast
    from hpf_common.workspace import Workspace
    from hpf_controller.control_law import ControllerConfig, HyperStateController
    from hpf_controller.models import FixedWingModel
    from hpf_controller.simulation import SimulationConfig, WindModel, simulate_closed_loop
    from hpf_planner.margin import extend_into_margin
    from hpf_planner.pipeline import plan_mission
    from hpf_planner.policies import PolicySolver

    sc = load_scenario(scenario)
    occ = load_map_yaml(sc.node_parameters("map_node")["yaml_filename"])
    ws = Workspace.from_occupancy(occ.grid, occ.data)
    fp = sc.node_parameters("forecast_node")
    tpls = [t for spec in fp["source"] for t in load_drift(spec, occ.grid)]
    times = fp.get("template_times_s") or [0.0] * len(tpls)
    fc = Forecast([t.with_time(float(s)) for t, s in zip(tpls, times)])
    sp, cp = sc.node_parameters("simulator_node"), sc.node_parameters("controller_node")
    start, goal = (sp["start_x_m"], sp["start_y_m"]), tuple(sc.mission["goal"][:2])
    cfg = planner_config(sc)
    with PolicySolver(max_workers=1) as pool:
        planned = plan_mission(ws, fc, start, goal, solver=cfg.solver, breakaway=cfg.breakaway,
                               inflation_radius_m=cfg.inflation_radius_m, pool=pool)
    pol = planned.multi.policies[planned.multi.plan.segments[0].policy]
    field = extend_into_margin(pol.field, ws, planned.margin.radius_m)
    pts = planned.multi.plan.points
    heading = float(np.arctan2(*(pts[min(3, len(pts) - 1)] - pts[0])[::-1]))
    ctl = HyperStateController(FixedWingModel(), ControllerConfig(
        cruise_speed_mps=float(cp.get("cruise_speed_mps", 15.0)), target_altitude_m=float(sp.get("start_z_m", 100.0)),
        min_air_speed_mps=float(cp.get("min_air_speed_mps", 0.0)) or None))
    t0 = time.perf_counter()
    r = simulate_closed_loop(ctl, field, (*start, float(sp.get("start_z_m", 100.0))), heading, wind=WindModel(fc),
                             workspace=ws, config=SimulationConfig(goal_xy=goal, goal_radius_m=25.0, duration_s=400))
    return float(r.t[-1]), time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["ccw_vortex", "two_templates_optimal"])
    ap.add_argument("--write", type=Path, help="also write the markdown here")
    ap.add_argument("--lockstep-only", action="store_true", help="only the lockstep rows (and the ceiling)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of each row, interleaved (row 1, row 2, ..., row 1, ...); the table gives the median "
                         "and the range of the command-to-summary rate (a noisy host varies from minute to minute)")
    args = ap.parse_args()
    runs = [r for r in RUNS if "--lockstep" in r[1]] if args.lockstep_only else RUNS
    flags = (" --lockstep-only" if args.lockstep_only else "") + (f" --repeat {args.repeat}" if args.repeat > 1 else "")
    lines = [f"Command: `.venv/bin/python benchmarks/bench_mission.py --scenarios {' '.join(args.scenarios)}{flags}` "
             f"({os.cpu_count()} cores).", ""]
    for scenario in args.scenarios:
        lines += [f"### {scenario}", "", "| run | outcome | flight (sim s) | flight wall s | sim s per wall s | "
                  "command to summary s | sim s per wall s, command to summary less plan solves | "
                  "whole mission wall s (to exit) | plan solves s |", "|---|---|---|---|---|---|---|---|---|"]
        trajectories = []
        results: dict[int, list[dict]] = {k: [] for k in range(len(runs))}
        with tempfile.TemporaryDirectory() as tmp:
            for rep in range(max(1, args.repeat)):
                for k, (_, extra) in enumerate(runs):
                    out = Path(tmp) / f"run{k}_{rep}"
                    s = _mission(scenario, extra, out, 60 + k)
                    # one entry per plan: the solves the lockstep froze the clock for
                    s["_solve_s"] = sum(float(x) for x in s.get("planner_solve_seconds") or [])
                    s["_overall"] = s.get("flown_time_s", float("nan")) / (s["_to_summary_s"] - s["_solve_s"])
                    results[k].append(s)
                    if "--lockstep" in extra and rep == 0:
                        trajectories.append(_trajectory(out / "bag"))
        for k, (name, _) in enumerate(runs):
            rs = sorted(results[k], key=lambda r: r["_overall"])
            s = rs[len(rs) // 2]  # the median run by the command-to-summary rate
            rate = s.get("sim_seconds_per_wall_second")
            spread = "" if len(rs) == 1 else f" ({rs[0]['_overall']:.1f}-{rs[-1]['_overall']:.1f})"
            outcomes = sorted({r["outcome"] for r in rs})
            lines.append(f"| {name} | {', '.join(outcomes)} | {s.get('flown_time_s', float('nan')):.1f} | "
                         f"{s.get('flight_wall_seconds', float('nan')):.1f} | "
                         f"{rate if rate is None else f'{rate:.1f}'} | {s['_to_summary_s']:.1f} | "
                         f"{s['_overall']:.1f}{spread} | {s['_total_wall_s']:.1f} | {s['_solve_s']:.1f} |")
        sim_s, wall_s = _ceiling(scenario)
        lines.append(f"| ROS-free closed loop on the take-off field (the ceiling) | - | {sim_s:.1f} | {wall_s:.2f} | "
                     f"{sim_s / wall_s:.0f} | - | - | - | - |")
        if len(trajectories) == 2:
            a, b = trajectories
            n = min(len(a), len(b))
            lines += ["", f"Lockstep, one process against --processes: {n} odometry samples, largest difference "
                          f"{float(np.abs(a[:n] - b[:n]).max()):.3g} m."]
        lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.write:
        args.write.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
