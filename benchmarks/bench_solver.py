"""Solver speed: drift-aware solve vs one plain harmonic solve, red-black SOR and one scipy direct solve.

Usage::

    .venv/bin/python benchmarks/bench_solver.py [--sizes 64 128 256 512 1024] [--sor-limit-s 60] [--repeat 2]
    .venv/bin/python benchmarks/bench_solver.py --pairs 15 --sizes 256 512   # aware/spsolve, alternating pairs
    .venv/bin/python benchmarks/bench_solver.py --ratio --sizes 256 512 1024 --repeat 9 --baseline /tmp/base
    .venv/bin/python benchmarks/bench_solver.py --scale --sizes 256 512 1024 2048 --baseline /tmp/base
    .venv/bin/python benchmarks/bench_solver.py --nested --sizes 256 512       # nested iteration, measured
    .venv/bin/python benchmarks/bench_solver.py --phases --sizes 256 512 1024 --repeat 3  # where the time goes
    .venv/bin/python benchmarks/bench_solver.py --memory --top 0 --sizes 256 512 1024 --baseline /tmp/base
    .venv/bin/python benchmarks/bench_solver.py --scale --repeat 3 --sizes 1024 --baseline /tmp/base

``--baseline DIR`` is another checkout of the repository (``git worktree add DIR REV``): ``--ratio`` loads its
``hpf_planner`` under another name and runs it interleaved with this tree's in the same process; ``--scale`` runs
``hpf-plan`` of both trees, each size in its own child process (peak memory per run).

Workspace: the 1 km demo map (five boxes) rasterised at n x n, double-gyre drift (6 m/s),
start (60, 60) m, goal (940, 940) m. All four run side by side in the same process; times are CPU seconds
(``time.process_time``; everything is single-threaded with ``OPENBLAS_NUM_THREADS=1``), the best of
``--repeat`` runs, so that other jobs on a shared machine distort them less than wall time:

- aware: ``solve_potential`` with the default options (paper utility, w = 0.85, tolerance 1e-6
  on the relative nonlinear residual, final frozen-conductance solve to 1e-10);
- harmonic: ``solve_potential(utility="harmonic")`` (AMG setup + PCG to 1e-10);
- SOR: vectorised red-black SOR (optimal omega for the n x n square) on the same finite-volume
  harmonic system, stopped at the relative residual 1e-6 (checked every 10 sweeps); skipped where
  the previous size predicts more than ``--sor-limit-s`` (cost ~ n^3);
- spsolve: ``scipy.sparse.linalg.spsolve`` (SuperLU) of the same harmonic system.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from drift_forecast.maps import DEMO_MAP_BOXES, occupancy_from_boxes  # noqa: E402
from drift_forecast.scenarios import make_scenario  # noqa: E402
from hpf_common.grid import GridSpec  # noqa: E402
from hpf_common.workspace import Workspace  # noqa: E402
from hpf_planner.solver import SolverOptions, solve_potential  # noqa: E402
from scipy.sparse.linalg import spsolve  # noqa: E402

from hpf_planner import solver as solver_mod  # noqa: E402

START, GOAL = (60.0, 60.0), (940.0, 940.0)
TOL = 1e-6
HARMONIC = SolverOptions(utility="harmonic")


def workspace(n: int) -> Workspace:
    grid = GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n))
    occ = occupancy_from_boxes(grid, DEMO_MAP_BOXES)
    return Workspace.from_occupancy(grid, occ.data)


def harmonic_system(ws: Workspace) -> tuple[solver_mod._System, sp.csr_matrix, np.ndarray, np.ndarray]:
    """The unit-conductance FV system with its unknowns in flat (row-major) order, the natural one for a direct
    solver, and the map to the solver's numbering: (system, A, b, order), x_solver = x_flat[order].

    (The solver numbers its unknowns red-black; SuperLU's fill-reducing ordering does 1.5-3x worse on that
    numbering, so the baseline gets the grid's own order.)
    """
    s_idx = ws.require_free("start", START)
    g_idx = ws.require_free("goal", GOAL)
    system = solver_mod._System(ws, s_idx, g_idx, SolverOptions())
    A, b = system.assemble(np.ones(system.fa.size))
    flat = np.argsort(system.unknown_flat)  # solver index of the k-th unknown in flat order
    order = np.empty_like(flat)
    order[flat] = np.arange(flat.size)
    return system, A[flat][:, flat].tocsr(), b[flat], order


def sor_red_black(system: solver_mod._System, tol: float, time_limit_s: float) -> tuple[float, int, float]:
    """Red-black SOR on the unit-conductance FV system; returns (seconds, sweeps, residual)."""
    shape = system.shape
    n = max(shape)
    omega = 2.0 / (1.0 + math.sin(math.pi / n))
    v = np.where(system.active, system.v_dir, 0.0)
    unknown = system.unknown
    opens = []  # (axis, offset, mask of cells whose neighbour at offset is an open face)
    for ax in range(len(shape)):
        fo = system.face_open[ax]
        up = np.zeros(shape, dtype=bool)
        dn = np.zeros(shape, dtype=bool)
        sl_lo = [slice(None)] * len(shape)
        sl_hi = [slice(None)] * len(shape)
        sl_lo[ax] = slice(0, -1)
        sl_hi[ax] = slice(1, None)
        up[tuple(sl_lo)] = fo
        dn[tuple(sl_hi)] = fo
        opens.append((ax, 1, up))
        opens.append((ax, -1, dn))
    deg = sum(m.astype(np.float64) for _, _, m in opens)
    ii = np.indices(shape).sum(axis=0) % 2
    colours = [unknown & (ii == 0), unknown & (ii == 1)]
    dirichlet_v = np.where(unknown, 0.0, v)

    def nbr_sum(x: np.ndarray) -> np.ndarray:
        s = np.zeros(shape)
        for ax, off, m in opens:
            s += np.where(m, np.roll(x, -off, axis=ax), 0.0)
        return s

    b_norm = float(np.linalg.norm(nbr_sum(dirichlet_v)[unknown]))
    t0 = time.perf_counter()
    sweeps = 0
    res = math.inf
    while True:
        for colour in colours:
            gs = nbr_sum(v) / np.maximum(deg, 1.0)
            v = np.where(colour, (1.0 - omega) * v + omega * gs, v)
        sweeps += 1
        if sweeps % 10 == 0:
            r = (deg * v - nbr_sum(v))[unknown]
            res = float(np.linalg.norm(r)) / b_norm
            if res <= tol or time.perf_counter() - t0 > time_limit_s:
                break
    return time.perf_counter() - t0, sweeps, res


def best_of(k: int, run):  # noqa: ANN001, ANN201
    """Lowest CPU time (process_time: single-threaded code, robust to other jobs) of k runs, and a result."""
    best, out = math.inf, None
    for _ in range(k):
        c0 = time.process_time()
        out = run()
        best = min(best, time.process_time() - c0)
    return best, out


#: The six drifts of the convergence table (m/s): headwind, crosswind, ccw and cw vortex, double gyre, random.
CONVERGENCE_DRIFTS = (
    "uniform:u=-6,v=-6", "uniform:u=6,v=-6", "vortex:direction=ccw,strength=6", "vortex:direction=cw,strength=6",
    "double-gyre:strength=6", "random:seed=1,strength=6",
)


def convergence(sizes: list[int]) -> None:
    """Converged count and outer iterations over CONVERGENCE_DRIFTS per size, drift weight and face rule."""
    print("| n | w | rule | converged | iterations | worst residual |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        ws = workspace(n)
        drifts = [make_scenario(spec, ws.grid) for spec in CONVERGENCE_DRIFTS]
        for w, rule in ((0.5, "auto"), (0.85, "auto"), (0.85, "cell-harmonic"), (0.85, "face"), (1.0, "auto")):
            sols = [solve_potential(ws, d, START, GOAL, SolverOptions(drift_weight=w, face_rule=rule)) for d in drifts]
            its = [s.iterations for s in sols]
            failed = [CONVERGENCE_DRIFTS[k] for k, s in enumerate(sols) if not s.converged]
            print(f"| {n} | {w} | {rule} | {len(sols) - len(failed)}/{len(sols)}"
                  + (f" (not: {', '.join(failed)})" if failed else "")
                  + f" | {min(its)}-{max(its)} | {max(s.residual for s in sols):.1e} |", flush=True)


#: Maps of the robustness table (n x n cells over 1 km): the demo map, 30 random boxes, a serpentine of walls.
ROBUSTNESS_DRIFTS = ("double-gyre:strength=6", "vortex:direction=cw,strength=6", "uniform:u=-6,v=-6")


def robustness_maps(n: int) -> dict[str, Workspace]:
    """The demo map, random clutter (30 boxes, seed 3) and a serpentine (walls with alternating gaps)."""
    grid = GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n))
    rng = np.random.default_rng(3)
    clutter = np.zeros((n, n), dtype=bool)
    for _ in range(30):
        i, j = rng.integers(n // 25, n - n // 8, 2)
        clutter[i : i + rng.integers(n // 50, n // 10), j : j + rng.integers(n // 50, n // 10)] = True
    clutter[: n // 20, : n // 20] = False
    clutter[-(n // 20) :, -(n // 20) :] = False
    serpentine = np.zeros((n, n), dtype=bool)
    step, gap, width = max(n // 6, 4), max(n // 12, 2), max(n // 85, 1)
    for k, x in enumerate(range(n // 8, n - n // 12, step)):
        serpentine[:, x : x + width] = True
        rows = slice(0, gap) if k % 2 else slice(n - gap, n)
        serpentine[rows, x : x + width] = False
    return {"demo": workspace(n), "clutter": Workspace(grid, clutter), "serpentine": Workspace(grid, serpentine)}


def robustness(sizes: list[int]) -> None:
    """Status, outer iterations, CG steps and CPU s of the default solve on three maps x three drifts x both walls."""
    import logging
    import re

    steps = [0]

    class _CountCG(logging.Handler):  # the solver logs its CG step count once per solve
        def emit(self, record: logging.LogRecord) -> None:
            m = re.search(r"\((\d+) CG steps", record.getMessage())
            if m:
                steps[0] += int(m.group(1))

    log = logging.getLogger("hpf_planner.solver")
    log.addHandler(_CountCG())
    log.setLevel(logging.INFO)
    print("| n | map | drift | walls | status | iterations | CG steps | CPU s |")
    print("|---|---|---|---|---|---|---|---|")
    for n in sizes:
        total = 0.0
        for name, ws in robustness_maps(n).items():
            for spec in ROBUSTNESS_DRIFTS:
                drift = make_scenario(spec, ws.grid)
                for walls in ("neumann", "zero-utility"):
                    steps[0] = 0
                    c0 = time.process_time()
                    sol = solve_potential(ws, drift, (30.0, 30.0), (970.0, 970.0), SolverOptions(boundary=walls))
                    dt = time.process_time() - c0
                    total += dt
                    print(f"| {n} | {name} | {spec} | {walls} | {sol.status} | {sol.iterations} | {steps[0]} |"
                          f" {dt:.2f} |", flush=True)
        print(f"| {n} | all | | | | | | {total:.2f} |", flush=True)


def pairs(sizes: list[int], k: int) -> None:
    """aware / spsolve CPU-time ratio from k alternating pairs: on a shared machine a slow spell hits both halves of
    a pair, so the median of the per-pair ratios is steadier than a ratio of best-of times."""
    print("| n | pairs | aware s (median) | spsolve s (median) | ratio median | ratio min-max |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        ws = workspace(n)
        drift = make_scenario("double-gyre:strength=6", ws.grid)
        _, A, b, _ = harmonic_system(ws)
        t_a, t_s = [], []
        for _ in range(k):
            c0 = time.process_time()
            solve_potential(ws, drift, START, GOAL)
            t_a.append(time.process_time() - c0)
            c0 = time.process_time()
            spsolve(A.tocsc(), b)  # as in the main table
            t_s.append(time.process_time() - c0)
        ratio = np.asarray(t_a) / np.asarray(t_s)
        print(f"| {n} | {k} | {np.median(t_a):.3f} | {np.median(t_s):.3f} | {np.median(ratio):.2f} |"
              f" {ratio.min():.2f}-{ratio.max():.2f} |", flush=True)


def import_baseline(root: str, needs: str) -> str:
    """Import the ``hpf_planner`` of checkout ``root`` as ``hpf_baseline`` (its ``needs`` must exist); its name.

    Its relative imports resolve inside that copy; ``hpf_common`` and ``drift_forecast`` are this tree's (the
    inputs are the same), so both planners run in this process, side by side.
    """
    import importlib.util
    import sys
    from pathlib import Path

    pkg = Path(root) / "src" / "hpf_planner" / "hpf_planner"
    if not any((pkg / name).exists() for name in (needs, f"{needs}.py")):
        raise SystemExit(f"--baseline {root}: no hpf_planner {needs} under {pkg}")
    spec = importlib.util.spec_from_file_location("hpf_baseline", pkg / "__init__.py",
                                                  submodule_search_locations=[str(pkg)])
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["hpf_baseline"] = module
    spec.loader.exec_module(module)
    return "hpf_baseline"


def baseline_package(root: str) -> tuple[object, object]:
    """``(solver, workspace)`` modules of the ``hpf_planner`` in checkout ``root`` (:func:`import_baseline`)."""
    import importlib

    name = import_baseline(root, "solver")
    try:  # (older trees had their own workspace module; since, hpf_common's serves both)
        workspace_module = importlib.import_module(f"{name}.workspace")
    except ModuleNotFoundError:
        workspace_module = importlib.import_module("hpf_common.workspace")
    return importlib.import_module(f"{name}.solver"), workspace_module


def ratio(sizes: list[int], rounds: int, baseline: str | None) -> None:
    """Drift-aware / harmonic CPU-time ratio of this tree (and of ``baseline``), interleaved rounds, medians.

    Per round and size: aware and harmonic solve of each tree, in rotating order; the ratio is the median over
    rounds of aware/harmonic within one round and tree (a slow spell on the shared machine hits both halves).
    """
    trees: list[tuple[str, object, object]] = [("this tree", solver_mod, Workspace)]
    if baseline:
        b_solver, b_ws = baseline_package(baseline)
        trees.insert(0, ("baseline", b_solver, b_ws.Workspace))  # type: ignore[attr-defined]
    print("| n | tree | aware s | harmonic s | aware/harmonic (median, min-max) | iterations | residual |")
    print("|---|---|---|---|---|---|---|")
    for n in sizes:
        ws0 = workspace(n)
        drift = make_scenario("double-gyre:strength=6", ws0.grid)
        times: dict[str, list[tuple[float, float]]] = {name: [] for name, _, _ in trees}
        last: dict[str, object] = {}
        for r in range(rounds):
            order = trees[r % len(trees):] + trees[: r % len(trees)]
            for name, solver, ws_cls in order:
                ws = ws_cls(ws0.grid, ws0.occupied)  # type: ignore[operator]
                opts = solver.SolverOptions  # type: ignore[attr-defined]
                c0 = time.process_time()
                sol = solver.solve_potential(ws, drift, START, GOAL, opts())  # type: ignore[attr-defined]
                c1 = time.process_time()
                solver.solve_potential(ws, drift, START, GOAL, opts(utility="harmonic"))  # type: ignore[attr-defined]
                c2 = time.process_time()
                times[name].append((c1 - c0, c2 - c1))
                last[name] = sol
        for name, _, _ in trees:
            t = np.asarray(times[name])
            q = t[:, 0] / t[:, 1]
            sol = last[name]
            print(f"| {n} | {name} | {np.median(t[:, 0]):.3f} | {np.median(t[:, 1]):.3f} | {np.median(q):.2f}"
                  f" ({q.min():.2f}-{q.max():.2f}) | {sol.iterations} | {sol.residual:.1e} |",  # type: ignore[attr-defined]
                  flush=True)


#: The child of ``--scale``: hpf-plan on an open n x n map (5 m cells) with a double gyre, stage times wrapped; it
#: calls ``cli.main()`` on ``sys.argv`` as the console script does, so the interpreter's exit is the command's.
_SCALE_CHILD = r"""
import functools, json, resource, sys, tempfile, time
t_start = time.perf_counter()
import hpf_planner.breakaway as br, hpf_planner.cli as cli, hpf_planner.planning as pl, hpf_planner.policies as pol
t_imported = time.perf_counter()
stages = {}
def wrap(mod, name, label):
    f = getattr(mod, name, None)
    if f is None:
        return
    @functools.wraps(f)
    def g(*a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return f(*a, **k)
        finally:
            stages[label] = stages.get(label, 0.0) + time.perf_counter() - t0
            stages[label + "_cpu"] = stages.get(label + "_cpu", 0.0) + time.process_time() - c0
            if label == "solve":  # the process's peak so far: imports, drift sampling and the solve
                stages["solve_peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    setattr(mod, name, g)
for mod, name, label in ((cli, "_templates_from_args", "drift"), (pol, "solve_potential", "solve"),
                         (pol, "guidance_field", "guidance"), (pol, "cost_to_go", "cost"),
                         (br, "plan_breakaway", "path"), (cli, "plan", "plan"), (cli, "_write_outputs", "output")):
    wrap(mod, name, label)
n = int(sys.argv[1])
with tempfile.TemporaryDirectory() as out:
    sys.argv = ["hpf-plan", "--size", str(5 * n), str(5 * n), "--resolution", "5", "--drift", "double-gyre", "--out",
                out, "-q"]
    rc = cli.main()  # as the console script calls it (from sys.argv), so the exit is the command's
    plan = json.load(open(out + "/plan.json"))
solve_s = stages.get("solve", plan["solve_seconds"])
usage = resource.getrusage(resource.RUSAGE_SELF)
kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # hpf-plan's figure worker (joined at its exit)
print(json.dumps({"rc": rc, "solve_seconds": solve_s, "import_s": t_imported - t_start,
                  "main_s": time.perf_counter() - t_imported,
                  "cpu_s": usage.ru_utime + usage.ru_stime + kids.ru_utime + kids.ru_stime,
                  "peak_rss_bytes": usage.ru_maxrss * 1024,
                  "child_peak_rss_bytes": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024, **stages}))
"""


def scale(sizes: list[int], baseline: str | None, baseline_max: int, repeat: int = 1) -> None:
    """hpf-plan per size in a child process: solve, whole plan, the share outside the solve, peak RSS per cell.

    wall = the child from its start to its exit (interpreter, imports, plan, plan.json and plan.png); outside the
    solve = wall - the solve's wall time, as a share of the latter; the same in CPU time (the child's user + system
    time against the solve's ``process_time``: steadier on a shared machine; hpf-plan's figure worker's CPU time
    included); peak RSS = the child's ``ru_maxrss`` (the whole process, imports included); "through the solve" =
    ``ru_maxrss`` when the solve returned (imports, drift sampling and the solve: the later stages' peaks excluded);
    figure worker = that process's own peak RSS (it runs beside the plan, so add it for the machine's peak). With
    ``repeat`` > 1 the trees' runs alternate (baseline, this tree, this tree, baseline, ...) and every column is the
    median of its runs.
    """
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    runs: list[tuple[str, dict[str, str]]] = [("this tree", {})]
    if baseline:
        b = Path(baseline).resolve()
        runs.insert(0, ("baseline", {"PYTHONPATH": f"{b}/src/hpf_planner:{b}/src/drift_forecast"}))
    print("| n | cells | tree | runs | solve s | hpf-plan s | outside the solve | solve CPU s | hpf-plan CPU s"
          " | outside, CPU | peak RSS GB | bytes/cell | through the solve: bytes/cell | figure worker GB"
          " | imports / drift / guidance / cost / path / output s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    stage_keys = ("import_s", "drift", "guidance", "cost", "path", "output")
    for n in sizes:
        trees = [(name, extra) for name, extra in runs if not (name == "baseline" and n > baseline_max)]
        results: dict[str, list[dict[str, float]]] = {name: [] for name, _ in trees}
        for r in range(max(1, repeat)):
            for name, extra in (trees if r % 2 == 0 else trees[::-1]):
                env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", **extra}
                t0 = time.perf_counter()
                child = subprocess.Popen([sys.executable, "-c", _SCALE_CHILD, str(n)], env=env, cwd=root,
                                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                out, err = child.communicate()
                wall = time.perf_counter() - t0
                if child.returncode != 0:
                    print(f"| {n} | {n * n} | {name} | failed (exit {child.returncode}):"
                          f" {err.strip().splitlines()[-1:]} |", flush=True)
                    continue
                row = json.loads(out.strip().splitlines()[-1])
                row["wall"] = wall
                results[name].append(row)
        for name, _ in trees:
            rows = results[name]
            if not rows:
                continue

            def med(key: str, rows: list[dict[str, float]] = rows) -> float:
                return float(np.median([x.get(key, math.nan) for x in rows]))

            solve, wall, peak = med("solve_seconds"), med("wall"), med("peak_rss_bytes")
            solve_cpu, cpu = med("solve_cpu"), med("cpu_s")
            outside = float(np.median([x["wall"] - x["solve_seconds"] for x in rows]))
            share = float(np.median([(x["wall"] - x["solve_seconds"]) / x["solve_seconds"] for x in rows]))
            share_cpu = float(np.median([(x["cpu_s"] - x.get("solve_cpu", math.nan)) / x.get("solve_cpu", math.nan)
                                         for x in rows]))
            rest = " / ".join(f"{med(k):.2f}" for k in stage_keys)
            print(f"| {n} | {n * n} | {name} | {len(rows)} | {solve:.2f} | {wall:.2f} | {outside:.2f} s = {share:.0%} |"
                  f" {solve_cpu:.2f} | {cpu:.2f} | {share_cpu:.0%} | {peak / 1e9:.2f} |"
                  f" {peak / (n * n):.0f} | {med('solve_peak_rss_bytes') / (n * n):.0f} |"
                  f" {med('child_peak_rss_bytes') / 1e9:.2f} | {rest} |", flush=True)


def nested(sizes: list[int]) -> None:
    """Nested iteration: the default solve against a solve at n/2 whose potential, prolonged bilinearly, starts the
    solve at n (``initial=``, one continuation stage), on the benchmark map and drift; CPU s, outer updates."""
    from hpf_common.template import DriftTemplate
    from scipy import ndimage

    print("| n | default: updates, CPU s | n/2 solve: updates, CPU s | from its prolongation: updates, CPU s, first"
          " residual | nested / default | harmonic CPU s |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        ws = workspace(n)
        drift = make_scenario("double-gyre:strength=6", ws.grid)
        coarse_grid = GridSpec.square(ws.grid.origin, 2 * ws.grid.resolution_m, (n // 2, n // 2))
        occ = np.asarray(ws.occupied.reshape(n // 2, 2, n // 2, 2).all(axis=(1, 3)))  # blocked where all four are
        ws_c = Workspace(coarse_grid, occ)
        drift_c = DriftTemplate(coarse_grid, drift.components.reshape(2, n // 2, 2, n // 2, 2).mean(axis=(2, 4)))
        t_d, ref = best_of(1, lambda ws=ws, d=drift: solve_potential(ws, d, START, GOAL))
        t_h, _ = best_of(1, lambda ws=ws, d=drift: solve_potential(ws, d, START, GOAL, HARMONIC))
        t_c, coarse = best_of(1, lambda ws=ws_c, d=drift_c: solve_potential(ws, d, START, GOAL))
        centres = [(np.arange(k) + 0.5) / 2 - 0.5 for k in ws.grid.shape]
        v0 = ndimage.map_coordinates(coarse.potential, np.meshgrid(*centres, indexing="ij"), order=1, mode="nearest")
        t_f, fine = best_of(1, lambda ws=ws, d=drift, v0=v0: solve_potential(ws, d, START, GOAL, initial=v0))
        print(f"| {n} | {ref.iterations}, {t_d:.3f} | {coarse.iterations}, {t_c:.3f} | {fine.iterations}, {t_f:.3f},"
              f" {fine.residual_history[0]:.1e} | {(t_c + t_f) / t_d:.2f} | {t_h:.3f} |", flush=True)


#: ``--phases``: (label, class or module, attribute) of the timed parts of a solve; none calls another of them.
PHASES = (
    ("AMG set-up", "multigrid", "Multigrid", "__init__"),
    ("PCG", "multigrid", "Multigrid", "pcg"),
    ("hierarchy update", "multigrid", "Multigrid", "update"),
    ("Fu and conductances", "system", "FiniteVolumeSystem", "conductance_of"),
    ("assembly", "system", "FiniteVolumeSystem", "assemble"),
    ("Anderson", "anderson", "Anderson", "step"),
)


def phases(sizes: list[int], rounds: int) -> None:
    """Where the CPU time of the default solve and of the harmonic solve goes, per phase (medians of ``rounds``).

    Each phase is a method of the solver's modules wrapped for the run (CPU time and calls); "hierarchy update"
    splits into Galerkin updates (the coarse operators recomputed) and fine-matrix swaps; "rest" is the solve's
    time outside the phases (residuals, the loop, the system's set-up). The unit column is the phase's time in PCG
    steps of the same solve (its PCG time per step).
    """
    import importlib

    stats: dict[str, list[float]] = {}
    counts: dict[str, int] = {}
    originals = []

    def timed(label: str, f):  # noqa: ANN001, ANN202
        def g(*a, **k):  # noqa: ANN002, ANN003, ANN202
            c0 = time.process_time()
            try:
                out = f(*a, **k)
            finally:
                key = label
                if label == "hierarchy update":
                    key = "Galerkin update" if k.get("galerkin") else "fine-matrix swap"
                stats.setdefault(key, [0.0])[-1] += time.process_time() - c0
                counts[key] = counts.get(key, 0) + 1
                if label == "PCG":
                    counts["PCG steps"] = counts.get("PCG steps", 0) + int(out[1])
            return out
        return g

    for label, module, cls, attr in PHASES:
        owner = getattr(importlib.import_module(f"hpf_planner.solver.{module}"), cls)
        originals.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, timed(label, getattr(owner, attr)))
    try:
        print("| n | solve | CPU s | PCG steps | " + " | ".join(
            label for label in ("AMG set-up", "PCG", "Galerkin update", "fine-matrix swap", "Fu and conductances",
                                "assembly", "Anderson", "rest")) + " |")
        print("|---|---|---|---|" + "---|" * 8)
        for n in sizes:
            ws = workspace(n)
            drift = make_scenario("double-gyre:strength=6", ws.grid)
            for name, opts in (("aware", SolverOptions()), ("harmonic", HARMONIC)):
                runs: list[dict[str, float]] = []
                for _ in range(rounds):
                    stats.clear()
                    counts.clear()
                    c0 = time.process_time()
                    solve_potential(ws, drift, START, GOAL, opts)
                    total = time.process_time() - c0
                    row = {k: v[0] for k, v in stats.items()}
                    row["rest"] = total - sum(row.values())
                    row["total"] = total
                    row["steps"] = counts.get("PCG steps", 0)
                    row.update({f"#{k}": float(v) for k, v in counts.items()})
                    runs.append(row)
                med = {k: float(np.median([r.get(k, 0.0) for r in runs])) for k in runs[0]}
                step = med.get("PCG", 0.0) / max(med["steps"], 1)
                cells = []
                for label in ("AMG set-up", "PCG", "Galerkin update", "fine-matrix swap", "Fu and conductances",
                              "assembly", "Anderson", "rest"):
                    t = med.get(label, 0.0)
                    calls = int(med.get(f"#{label}", 0))
                    cells.append(f"{t:.3f}" + (f" ({calls}x)" if calls and label != "rest" else "")
                                 + (f" = {t / step:.0f} steps" if step > 0 and t > 0 else ""))
                print(f"| {n} | {name} | {med['total']:.3f} | {int(med['steps'])} | " + " | ".join(cells) + " |",
                      flush=True)
    finally:
        for owner, attr, f in originals:
            setattr(owner, attr, f)


def memory(sizes: list[int], baseline: str | None, top: int, face_rule: str = "auto") -> None:
    """Traced peak of one default solve per cell (open n x n map, double gyre), and where the memory is at the peak.

    tracemalloc counts numpy's and scipy's allocations exactly (not the interpreter): deterministic, unlike RSS.
    The live set is sampled at every Python function return inside the solve; the largest sample is listed by
    allocation site (the drift template is allocated before and held by the caller: 16 bytes per cell).
    """
    import linecache
    import sys
    import tracemalloc

    trees: list[tuple[str, object, object]] = [("this tree", solver_mod, Workspace)]
    if baseline:
        b_solver, b_ws = baseline_package(baseline)
        trees.insert(0, ("baseline", b_solver, b_ws.Workspace))  # type: ignore[attr-defined]
    summary: list[str] = []
    for n in sizes:
        grid = GridSpec.square((0.0, 0.0), 5.0, (n, n))
        drift = make_scenario("double-gyre", grid)
        start, goal = (0.06 * 5 * n, 0.06 * 5 * n), (0.94 * 5 * n, 0.94 * 5 * n)
        for name, solver, ws_cls in trees:
            ws = ws_cls(grid, np.zeros(grid.shape, dtype=bool))  # type: ignore[operator]
            best: list[object] = [0, None]

            def sample(frame: object, event: str, arg: object, best: list[object] = best) -> None:
                if event == "return":
                    current = tracemalloc.get_traced_memory()[0]
                    if current > 1.02 * float(best[0]):  # type: ignore[arg-type]
                        best[0], best[1] = current, tracemalloc.take_snapshot()

            tracemalloc.start(1)
            sys.setprofile(sample)
            try:
                sol = solver.solve_potential(ws, drift, start, goal,  # type: ignore[attr-defined]
                                             solver.SolverOptions(face_rule=face_rule))  # type: ignore[attr-defined]
            finally:
                sys.setprofile(None)
                peak = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
            cells = n * n
            summary.append(f"| {n} | {name} | {sol.status} | {sol.iterations} | {sol.options.face_rule} |"  # type: ignore[attr-defined]
                           f" {peak / cells:.0f} | {peak / cells + 16:.0f} |")
            if top <= 0:
                continue
            print(f"\n{name}, n = {n}: {sol.status} in {sol.iterations} updates; traced peak {peak / cells:.0f} bytes"  # type: ignore[attr-defined]
                  f" per cell (+16 for the drift template); live at the sampled high-water mark"
                  f" {float(best[0]) / cells:.0f}:", flush=True)  # type: ignore[arg-type]
            print("| bytes/cell | allocated at |")
            print("|---|---|")
            snapshot = best[1]
            assert isinstance(snapshot, tracemalloc.Snapshot)
            for stat in snapshot.statistics("lineno")[:top]:
                frame = stat.traceback[0]
                where = frame.filename.split("site-packages/")[-1].split("hpf_planner/")[-1]
                line = linecache.getline(frame.filename, frame.lineno).strip()
                print(f"| {stat.size / cells:.1f} | `{where}:{frame.lineno}` `{line[:70]}` |")
    print("\n| n | tree | status | updates | rule | traced peak, bytes/cell | with the drift template |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(summary), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", type=int, default=[64, 128, 256, 512, 1024])
    ap.add_argument("--sor-limit-s", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=1,
                    help="best of this many runs (aware, harm, spsolve); --ratio: rounds; --scale: runs a tree")
    ap.add_argument("--convergence", action="store_true",
                    help="instead: converged count and iterations on six drifts (use --sizes 64 128)")
    ap.add_argument("--robustness", action="store_true",
                    help="instead: status, iterations, CG steps, three maps x three drifts x both walls (--sizes 256)")
    ap.add_argument("--pairs", type=int, default=0,
                    help="instead: this many alternating (aware, spsolve) pairs per size; the ratio's median and range")
    ap.add_argument("--ratio", action="store_true",
                    help="instead: drift-aware / harmonic ratio, --repeat interleaved rounds (with --baseline: both)")
    ap.add_argument("--scale", action="store_true",
                    help="instead: hpf-plan per size in a child process: times, peak RSS, bytes per cell")
    ap.add_argument("--nested", action="store_true", help="instead: nested iteration from n/2 against the default")
    ap.add_argument("--phases", action="store_true",
                    help="instead: CPU time of the aware and the harmonic solve per phase (medians of --repeat runs)")
    ap.add_argument("--memory", action="store_true",
                    help="instead: traced peak bytes per cell of one solve and where they are (with --baseline: both)")
    ap.add_argument("--top", type=int, default=15, help="--memory: allocation sites listed (0: the summary only)")
    ap.add_argument("--face-rule", default="auto", choices=("auto", "cell-harmonic", "face"),
                    help="--memory: the solver's face rule")
    ap.add_argument("--baseline", metavar="DIR", help="another checkout to run side by side (--ratio, --scale)")
    ap.add_argument("--baseline-max-size", type=int, default=2048, help="--scale: largest size the baseline runs")
    args = ap.parse_args()
    if args.ratio:
        ratio(args.sizes, max(1, args.repeat), args.baseline)
        return
    if args.scale:
        scale(args.sizes, args.baseline, args.baseline_max_size, args.repeat)
        return
    if args.nested:
        nested(args.sizes)
        return
    if args.phases:
        phases(args.sizes, max(1, args.repeat))
        return
    if args.memory:
        memory(args.sizes, args.baseline, args.top, args.face_rule)
        return
    if args.convergence:
        convergence(args.sizes)
        return
    if args.robustness:
        robustness(args.sizes)
        return
    if args.pairs:
        pairs(args.sizes, args.pairs)
        return
    rows = []
    sor_prev: tuple[int, float] | None = None
    print(f"{'n':>5} {'cells':>8} {'aware s':>8} {'it':>3} {'resid':>8} {'harm s':>7} {'SOR s':>8} {'sweeps':>6}"
          f" {'spsolve s':>9} {'aware/sp':>8} {'aware/harm':>10} {'SOR/aware':>9} {'SOR/harm':>8}", flush=True)
    for n in args.sizes:
        ws = workspace(n)
        drift = make_scenario("double-gyre:strength=6", ws.grid)
        t_aware, aware = best_of(args.repeat, lambda ws=ws, d=drift: solve_potential(ws, d, START, GOAL))
        t_harm, harm = best_of(
            args.repeat,
            lambda ws=ws, d=drift: solve_potential(ws, d, START, GOAL, SolverOptions(utility="harmonic")),
        )
        system, A, b, order = harmonic_system(ws)
        t_sp, x_direct = best_of(args.repeat, lambda A=A, b=b: spsolve(A.tocsc(), b))
        diff = float(np.max(np.abs(system.full(x_direct[order]) - harm.potential)[system.active]))
        predicted = None if sor_prev is None else sor_prev[1] * (n / sor_prev[0]) ** 3
        if predicted is not None and predicted > args.sor_limit_s:
            t_sor, sweeps = math.nan, 0
        else:
            c0 = time.process_time()
            _, sweeps, res_sor = sor_red_black(system, TOL, 2 * args.sor_limit_s)
            t_sor = time.process_time() - c0
            sor_prev = (n, t_sor)
        row = {
            "n": n, "cells": int(ws.free.sum()), "aware": t_aware, "it": aware.iterations,
            "res": aware.residual, "conv": aware.converged, "harm": t_harm, "sor": t_sor,
            "sweeps": sweeps, "sp": t_sp, "diff": diff,
        }
        rows.append(row)
        print(f"{n:>5} {row['cells']:>8} {t_aware:>8.2f} {aware.iterations:>3} {aware.residual:>8.1e}"
              f" {t_harm:>7.2f} {t_sor:>8.2f} {sweeps:>6} {t_sp:>9.2f} {t_aware / t_sp:>8.2f}"
              f" {t_aware / t_harm:>10.2f} {t_sor / t_aware:>9.1f} {t_sor / t_harm:>8.1f}"
              + ("" if aware.converged else "  NOT CONVERGED"), flush=True)
        assert diff < 1e-6, f"our harmonic solve differs from spsolve by {diff:g}"
    big = [r for r in rows if r["n"] >= 128]
    if len(big) >= 2:
        for key in ("aware", "harm", "sp"):
            slope = np.polyfit(np.log([r["cells"] for r in big]), np.log([r[key] for r in big]), 1)[0]
            print(f"scaling exponent (time ~ cells^k, n >= 128) {key}: k = {slope:.2f}")


if __name__ == "__main__":
    main()
