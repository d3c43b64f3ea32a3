"""3-D solver speed and memory: the drift-aware solve vs the plain harmonic solve (our AMG) vs one direct solve.

Usage::

    .venv/bin/python benchmarks/bench_solver_3d.py [--sizes 64x64x16 96x96x24 128x128x32 256x256x32] [--repeat 1]
        [--direct-limit-gb 8] [--direct-limit-s 900] [--solvers aware harm spsolve] [--layer-m 10] [--write FILE]

Workspace (every size, 10 m cells; layers of ``--layer-m``, default 10 m = cubic cells; the domain grows with the
grid; layers of another thickness use the solver's per-axis spacing): a ridge across the map (55 % of
the height, with a col), a block of six buildings (30-70 % of the height) in the north-east quarter, the floor
and ceiling of :mod:`drift_forecast.terrain`; wind: a 2-D field (u, v) = (-4, 2) m/s at 10 m above the local
ground, a power-law shear (alpha 0.3) above the terrain and its orographic lift (:mod:`drift_forecast.wind_profile`;
up to ~12 m/s aloft, airspeed 15 m/s). Start near the south-west corner, goal near the north-east one, both
one cell above the floor.

Each (size, solver) runs in its own child process (``OPENBLAS_NUM_THREADS=1``), so that its peak resident memory
(``ru_maxrss``) is its own; the sizes and solvers run one after another in one run, side by side:

- aware: ``plan_mode.solve_potential`` with the default options (paper utility, w = 0.85, nonlinear tolerance
  1e-6, final frozen-conductance solve to 1e-10, AMG setup included);
- harm: ``utility="harmonic"``: our smoothed-aggregation AMG + PCG to 1e-10 on the plain harmonic system;
- spsolve: ``scipy.sparse.linalg.spsolve`` (SuperLU, COLAMD) of the same harmonic system in natural (flat) order,
  checked against harm to 1e-6; skipped when the sizes before predict more than ``--direct-limit-s`` or
  ``--direct-limit-gb`` (power laws in the cells through the last two direct solves; after one: time ~ cells^2,
  memory ~ cells^(4/3), the nested-dissection fill of a 3-D grid), and run under an address-space limit of
  ``--direct-limit-gb`` otherwise. The 96x96x24 size is there to fit those power laws (the shared 23 GB machine
  cannot hold the 128x128x32 factor next to other jobs).

Times: wall and CPU seconds of the solve alone (the workspace, the wind and the imports are built before the
clock starts), best of ``--repeat`` in one child. Memory: the child's peak RSS, and its growth over the peak
before the solve (the solve's own working memory), in MB and per million cells.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

CELL_M = 10.0
SOLVERS = ("aware", "harm", "spsolve")


def scenario(nx: int, ny: int, nz: int, layer_m: float = CELL_M):  # noqa: ANN201
    """(workspace, drift, start, goal) of the benchmark at nx x ny x nz cells (layers ``layer_m`` thick)."""
    from drift_forecast.terrain import HeightMap, VerticalLimits, voxelize
    from drift_forecast.wind_profile import WindProfile, profile_drift
    from hpf_common.grid import GridSpec
    from hpf_common.template import DriftTemplate
    from hpf_common.workspace import Workspace

    lx, ly, lz = nx * CELL_M, ny * CELL_M, nz * layer_m
    cols = GridSpec.square((0.0, 0.0), CELL_M, (ny, nx))
    x, y = cols.cell_centres()
    crest = 0.55 * lz * (1.0 - 0.6 * np.exp(-(((y - 0.4 * ly) / (0.1 * ly)) ** 2)))
    height = crest * np.exp(-(((x - 0.45 * lx) / (0.06 * lx)) ** 2))
    for k, frac in enumerate((0.3, 0.5, 0.7, 0.4, 0.6, 0.35)):
        x0 = (0.62 + 0.11 * (k % 3)) * lx
        y0 = (0.6 + 0.15 * (k // 3)) * ly
        block = (x >= x0) & (x <= x0 + 0.07 * lx) & (y >= y0) & (y <= y0 + 0.08 * ly)
        height = np.where(block, np.maximum(height, frac * lz), height)
    vm = voxelize(HeightMap(cols, height), VerticalLimits(0.0, lz, layer_m))
    ws = Workspace(vm.grid, vm.occupied)
    base = DriftTemplate.from_uv(cols, np.full(cols.shape, -4.0), np.full(cols.shape, 2.0))
    drift = profile_drift(base, vm.grid, WindProfile("power", 10.0, exponent=0.3), ground_m=vm.ground_m,
                          orographic_decay_m=0.1 * lz)
    start = (0.05 * lx, 0.05 * ly, 1.5 * layer_m)
    goal = (0.95 * lx, 0.95 * ly, 1.5 * layer_m)
    return ws, drift, start, goal


def harmonic_system(ws, start, goal):  # noqa: ANN001, ANN201
    """The solver's unit-conductance FV system in flat order (a direct solver's natural one): (system, A, b, order)."""
    from hpf_planner.solver import SolverOptions

    from hpf_planner import solver as solver_mod

    system = solver_mod._System(ws, ws.require_free("start", start), ws.require_free("goal", goal), SolverOptions())
    A, b = system.assemble(np.ones(system.fa.size))
    flat = np.argsort(system.unknown_flat)
    order = np.empty_like(flat)
    order[flat] = np.arange(flat.size)
    return system, A[flat][:, flat].tocsr(), b[flat], order


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KB on Linux


def child(solver: str, nx: int, ny: int, nz: int, repeat: int, limit_gb: float, layer_m: float = CELL_M) -> dict:
    """One (solver, size) in this process: its times, memory and solve status."""
    from hpf_planner.solver import SolverOptions

    from hpf_planner import plan_mode

    ws, drift, start, goal = scenario(nx, ny, nz, layer_m)
    out: dict = {"solver": solver, "shape": [nz, ny, nx], "cells": int(ws.grid.shape[0] * ny * nx),
                 "free": int(ws.free.sum())}
    if solver == "spsolve":
        from scipy.sparse.linalg import spsolve

        system, A, b, order = harmonic_system(ws, start, goal)
        out["unknowns"] = int(A.shape[0])
        before = _peak_mb()
        soft = int(limit_gb * 1024**3)
        resource.setrlimit(resource.RLIMIT_AS, (soft, resource.getrlimit(resource.RLIMIT_AS)[1]))
        best_wall = best_cpu = math.inf
        try:
            for _ in range(repeat):
                w0, c0 = time.perf_counter(), time.process_time()
                x = spsolve(A.tocsc(), b)
                best_wall = min(best_wall, time.perf_counter() - w0)
                best_cpu = min(best_cpu, time.process_time() - c0)
        except (MemoryError, RuntimeError) as exc:
            out.update(status=f"failed: {type(exc).__name__}: {exc}", peak_mb=_peak_mb(), before_mb=before)
            return out
        ref = plan_mode.solve_potential(ws, None, start, goal, SolverOptions(utility="harmonic"))
        v = system.full(x[order])
        diff = float(np.max(np.abs(v[system.free_active] - ref.potential[system.free_active])))
        out.update(status="ok" if diff < 1e-6 else f"MISMATCH {diff:.2e}", max_diff=diff)
    else:
        import logging
        import re

        counts = {"cg": 0, "levels": 0}

        class _Steps(logging.Handler):  # the solver logs its CG steps and AMG levels once per solve
            def emit(self, record: logging.LogRecord) -> None:
                m = re.search(r"\((\d+) CG steps, (\d+) AMG levels", record.getMessage())
                if m:
                    counts["cg"], counts["levels"] = int(m.group(1)), int(m.group(2))

        log = logging.getLogger("hpf_planner.solver")
        log.addHandler(_Steps())
        log.setLevel(logging.INFO)
        opts = SolverOptions() if solver == "aware" else SolverOptions(utility="harmonic")
        before = _peak_mb()
        best_wall = best_cpu = math.inf
        for _ in range(repeat):
            w0, c0 = time.perf_counter(), time.process_time()
            sol = plan_mode.solve_potential(ws, drift, start, goal, opts)
            best_wall = min(best_wall, time.perf_counter() - w0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        out.update(status=sol.status, iterations=sol.iterations, residual=sol.residual, cg_steps=counts["cg"],
                   amg_levels=counts["levels"])
    out.update(wall_s=best_wall, cpu_s=best_cpu, peak_mb=_peak_mb(), before_mb=before)
    return out


def run_child(solver: str, shape: tuple[int, int, int], args: argparse.Namespace, timeout_s: float) -> dict:
    nx, ny, nz = shape
    cmd = [sys.executable, __file__, "--child", solver, str(nx), str(ny), str(nz), "--repeat", str(args.repeat),
           "--direct-limit-gb", str(args.direct_limit_gb), "--layer-m", str(args.layer_m)]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        return {"solver": solver, "status": f"skipped: ran past {timeout_s:.0f} s"}
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if done.returncode != 0 or not lines:
        tail = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"solver": solver, "status": f"failed (exit {done.returncode}): {tail}"}
    return json.loads(lines[-1])


def predict_direct(done: list[dict], cells: int) -> tuple[float, float, str]:
    """(CPU s, GB) of a direct solve of ``cells`` from the ones ``done``: power laws through the last two, or
    cells^2 and cells^(4/3) from one; and how."""
    last = done[-1]
    grow = (last["peak_mb"] - last["before_mb"]) / 1024.0
    if len(done) >= 2:
        prev = done[-2]
        lg = math.log(last["cells"] / prev["cells"])
        p_t = math.log(last["cpu_s"] / prev["cpu_s"]) / lg
        p_m = math.log(grow / ((prev["peak_mb"] - prev["before_mb"]) / 1024.0)) / lg
        how = f"fitted: time ~ cells^{p_t:.2f}, memory ~ cells^{p_m:.2f}"
    else:
        p_t, p_m, how = 2.0, 4.0 / 3.0, "assumed: time ~ cells^2, memory ~ cells^(4/3)"
    ratio = cells / last["cells"]
    return last["cpu_s"] * ratio**p_t, grow * ratio**p_m, how


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["64x64x16", "96x96x24", "128x128x32", "256x256x32"])
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--direct-limit-gb", type=float, default=8.0)
    parser.add_argument("--direct-limit-s", type=float, default=900.0)
    parser.add_argument("--timeout-s", type=float, default=1800.0, help="per child process")
    parser.add_argument("--solvers", nargs="+", choices=SOLVERS, default=list(SOLVERS))
    parser.add_argument("--layer-m", type=float, default=CELL_M, help="layer thickness, m (cells are 10 m across)")
    parser.add_argument("--write", type=Path)
    parser.add_argument("--child", nargs=4, metavar=("SOLVER", "NX", "NY", "NZ"))
    args = parser.parse_args()
    if args.child:
        solver, nx, ny, nz = args.child[0], *map(int, args.child[1:])
        print(json.dumps(child(solver, nx, ny, nz, args.repeat, args.direct_limit_gb, args.layer_m)), flush=True)
        return
    shapes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes]
    rows, results = [], []
    direct: list[dict] = []  # the direct solves that ran, in size order
    for shape in shapes:
        res = {}
        for solver in SOLVERS:
            cells = shape[0] * shape[1] * shape[2]
            if solver not in args.solvers:
                res[solver] = {"solver": solver, "status": "not run (--solvers)"}
                continue
            if solver == "spsolve" and direct:
                t_pred, mem_pred, how = predict_direct(direct, cells)
                if t_pred > args.direct_limit_s or mem_pred > args.direct_limit_gb:
                    res[solver] = {"solver": solver, "status": f"skipped: predicted {t_pred:.0f} s,"
                                                             f" {mem_pred:.1f} GB ({how}; limits"
                                                             f" {args.direct_limit_s:.0f} s, {args.direct_limit_gb:.0f}"
                                                             " GB)"}
                    print(f"{shape} {solver}: {res[solver]['status']}", flush=True)
                    continue
            res[solver] = run_child(solver, shape, args, args.timeout_s)
            print(f"{shape} {solver}: {json.dumps(res[solver])}", flush=True)
        if "wall_s" in res["spsolve"]:
            direct.append(res["spsolve"])
        results.append((shape, res))
    header = ("| nx x ny x nz | cells | free | solver | status | iterations | CG steps | wall s | CPU s"
              " | CPU s / M cells | peak MB | solve MB | solve MB / M cells |")
    rows = [f"Cells {CELL_M:g} m across, layers {args.layer_m:g} m.", "", header, "|" + "---|" * 13]
    for shape, res in results:
        cells = shape[0] * shape[1] * shape[2]
        for solver in SOLVERS:
            r = res[solver]
            grow = r["peak_mb"] - r["before_mb"] if "peak_mb" in r else None
            rows.append(
                f"| {shape[0]}x{shape[1]}x{shape[2]} | {cells} | {r.get('free', '-')} | {solver} | {r['status']} | "
                f"{r.get('iterations', '-')} | {r.get('cg_steps', '-')} | {_fmt(r.get('wall_s'), '.2f')} | "
                f"{_fmt(r.get('cpu_s'), '.2f')} | "
                f"{_fmt(r['cpu_s'] * 1e6 / cells if 'cpu_s' in r else None, '.2f')} | "
                f"{_fmt(r.get('peak_mb'), '.0f')} | "
                f"{_fmt(grow, '.0f')} | {_fmt(grow * 1e6 / cells if grow is not None else None, '.0f')} |")
    rows += ["", "| nx x ny x nz | aware/harm (CPU) | spsolve/harm (CPU) | aware CPU exponent vs previous size |"
             " harm CPU exponent | aware solve-MB exponent |", "|---|---|---|---|---|---|"]
    prev = None
    for shape, res in results:
        cells = shape[0] * shape[1] * shape[2]
        a, hm, d = res["aware"], res["harm"], res["spsolve"]

        def ratio(p: dict, q: dict) -> str:
            return f"{p['cpu_s'] / q['cpu_s']:.2f}" if "cpu_s" in p and "cpu_s" in q else "-"

        exps = ["-", "-", "-"]
        if prev is not None:
            pc, pres = prev
            lg = math.log(cells / pc)
            for k, (key, rr, pr) in enumerate((("cpu_s", a, pres["aware"]), ("cpu_s", hm, pres["harm"]))):
                if key in rr and key in pr:
                    exps[k] = f"{math.log(rr[key] / pr[key]) / lg:.2f}"
            ga, gp = a.get("peak_mb", 0) - a.get("before_mb", 0), pres["aware"].get("peak_mb", 0) - pres["aware"].get(
                "before_mb", 0)
            if ga > 0 and gp > 0:
                exps[2] = f"{math.log(ga / gp) / lg:.2f}"
        rows.append(f"| {shape[0]}x{shape[1]}x{shape[2]} | {ratio(a, hm)} | {ratio(d, hm)} | {exps[0]} | {exps[1]} |"
                    f" {exps[2]} |")
        prev = (cells, res)
    text = "\n".join(rows)
    print(text)
    if args.write:
        args.write.write_text(text + "\n")


if __name__ == "__main__":
    main()
