"""Planning through a time-varying forecast: every breakaway mode against the time-dependent optimum, in one run.

    .venv/bin/python benchmarks/bench_time_varying.py [--n 125] [--only NAME ...] [--write benchmarks/time_varying.md]

Suite, reference and evaluator: ``benchmarks/time_varying.py`` (six forecasts on a 1 km map, airspeed 15 m/s;
a label-setting Dijkstra on the 16-connected grid with exact Zermelo edge times in the template valid at
departure and waits at the switch times; one kinematic Zermelo evaluator that flies every plan through the
same time-varying wind).

Rows per scenario: the breakaway modes ``paper``, ``time-aware`` and ``optimal``, each with the paper's
utility (``SolverOptions()``) and the time-optimal one (``SolverOptions(utility="time-optimal")``); the first
template's policy alone (planned with ``[templates[0]]`` only, both utilities, flown through the FULL
forecast); the reference. Every plan is made by ``plan_multi`` with a fresh in-process ``PolicySolver
(max_workers=1)`` (no warm start from another row, no process pool: compute is the serial wall time of the
whole plan, best of ``--repeat``), then flown by the evaluator. Columns: flown arrival (s), its ratio to the
reference, the holds flown (s), the switches flown, compute (s), and the planner's own arrival
(``plan.arrival_time_s`` where the plan has it, else its last pass time) with its planned holds.

The ``optimal`` rows are skipped, with a note, while ``BreakawayOptions(mode="optimal")`` is not available.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import time_varying as tv  # noqa: E402
from hpf_planner.breakaway import BreakawayOptions, plan_multi  # noqa: E402
from hpf_planner.policies import PolicySolver  # noqa: E402
from hpf_planner.solver import SolverOptions  # noqa: E402

MODES = ("paper", "time-aware", "optimal")
UTILITIES = ("paper", "time-optimal")
NOTES = """
How to read it. One run: per scenario the reference (`time_varying.time_dependent_reference`: label-setting Dijkstra
on the 16-connected grid of cell centres, exact Zermelo edge times in the template that holds at the edge's
departure, waits allowed at every node until any later switch time) and every plan, each planned by `plan_multi`
with a fresh in-process `PolicySolver(max_workers=1)` (no warm start from another row, no process pool; compute =
the serial wall time of the whole plan, best of `--repeat` plans, default 3: the shared 2-core machine is noisy) and
flown by ONE evaluator (`time_varying.fly_plan`): kinematic Zermelo flight at 15 m/s through the true time-varying
wind, dt 0.1 s (RK2, steps cut at the switch times), the ground track along the active policy's guidance direction
(a harmonic-family segment on `pursuit.launch_guidance` over its own stretch of the planned path, as the planner
node launches), holds where a segment has `wait_s > 0` (until its `start_time_s`), the next segment at the breakaway
point (within 1 cell, or at the closest approach within 6 cells), the arrival timed AT the goal point (the last
sqrt(2) cells straight at the Zermelo ground speed). The plan is flown as made: no re-plan in flight (the planner
node re-plans the time-aware mode when a window opens). "arrival s (flown)" is that arrival; "vs reference" its
ratio to the reference's; "waits/switches (flown)" what the evaluator held and switched; "planned arrival" the
plan's own `arrival_time_s` (for "first template alone": through that single template, which is all that plan
knows); "inf" where the plan's own times say it cannot pass.

The reference is exact for its discretisation only: a flown plan can beat it by a few tenths of a percent (the
16-connected grid's path is up to 2.7 % longer than a straight line between its directions, and an edge flown in the
template at its departure). With every wind below the airspeed no wait is ever strictly optimal (fly the same route
on at once: the vehicle is ahead of the waiting one all the way, 1-D, no overtaking), so `gate-wait` closes the
wall's only gap with an 18 m/s (1.2 va) headwind until 35 s: the reference waits at the gap; a plan that flies into
the gap before it opens crawls into the headwind (ground speed -> 0 at the line where it equals the airspeed) until
it opens, a wait in effect that the "waits" column does not count.
"""
FIRST = "first template alone"
REF = "reference"


@dataclass
class Row:
    name: str
    mode: str
    utility: str
    compute_s: float = math.nan
    flight: tv.Flight | None = None
    planned_s: float = math.nan
    planned_wait_s: float = math.nan
    status: str = "ok"
    multi: object = None
    extra: dict = field(default_factory=dict)


def optimal_available() -> tuple[bool, str]:
    try:
        BreakawayOptions(mode="optimal", airspeed_mps=tv.AIRSPEED)
    except ValueError as e:
        return False, str(e)
    return True, ""


def planned_arrival(plan: object) -> float:
    arr = getattr(plan, "arrival_time_s", None)
    if arr is not None:
        return float(arr)
    pts = np.asarray(plan.pass_times_s)
    return float(pts[-1] - getattr(plan, "start_time_s", 0.0)) if pts.size else math.nan


def run_row(case: tv.TVCase, mode: str, utility: str, first_only: bool = False, repeat: int = 1) -> Row:
    name = f"{FIRST} / {utility}" if first_only else f"{mode} / {utility}"
    row = Row(name, mode, utility)
    templates = case.templates[:1] if first_only else case.templates
    solver = SolverOptions() if utility == "paper" else SolverOptions(utility="time-optimal")
    best = math.inf
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        pool = PolicySolver(max_workers=1)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                multi = plan_multi(case.ws, templates, case.start, case.goal, solver=solver,
                                   breakaway=BreakawayOptions(mode=mode, airspeed_mps=tv.AIRSPEED), pool=pool)
        except Exception as e:  # a planner that fails is a row of the table, not the end of the run
            row.compute_s = time.perf_counter() - t0
            row.status = f"plan failed: {type(e).__name__}: {e}"[:120]
            return row
        finally:
            pool.close()
        best = min(best, time.perf_counter() - t0)
    row.compute_s = best
    row.multi = multi
    row.planned_s = planned_arrival(multi.plan)
    row.planned_wait_s = float(getattr(multi.plan, "wait_s", 0.0))
    if not multi.plan.reached:
        row.status = f"plan {multi.plan.status}"
    limit = 600.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        row.flight = tv.fly_plan(multi, case, time_limit_s=limit)
    if not row.flight.reached:
        row.status = f"flight: {row.flight.status}"
    return row


def run_case(case: tv.TVCase, with_optimal: bool, full_label: bool = False,
             repeat: int = 1) -> tuple[tv.RefResult, list[Row]]:
    ref = tv.time_dependent_reference(case.ws, case.templates, case.start, case.goal, airspeed_mps=tv.AIRSPEED,
                                      full=full_label)
    rows = []
    for mode in MODES:
        for utility in UTILITIES:
            if mode == "optimal" and not with_optimal:
                rows.append(Row(f"{mode} / {utility}", mode, utility, status="skipped: optimal mode not available"))
                continue
            rows.append(run_row(case, mode, utility, repeat=repeat))
            print(f"  {case.name}: {rows[-1].name} done ({rows[-1].compute_s:.1f} s plan)", flush=True)
    for utility in UTILITIES:
        rows.append(run_row(case, "time-aware", utility, first_only=True, repeat=repeat))
    return ref, rows


def _f(v: float, fmt: str = ".1f") -> str:
    return format(v, fmt) if v is not None and math.isfinite(v) else "-"


def format_case(case: tv.TVCase, ref: tv.RefResult, rows: list[Row]) -> str:
    stamps = ", ".join(f"{t.name or 'template'} @ {t.valid_from_s:g} s" for t in case.forecast.templates)
    lines = [f"### {case.name}\n", f"{case.note}; start {case.start}, goal {case.goal}; max wind "
             f"{case.max_wind:.1f} m/s. Templates: {stamps}.\n",
             "| plan | arrival s (flown) | vs reference | waits s (flown) | switches (flown) | compute s | "
             "planned arrival s | planned waits s | status |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = r.flight
        if f is None:
            lines.append(f"| {r.name} | - | - | - | - | {_f(r.compute_s, '.2f')} | - | - | {r.status} |")
            continue
        arr = f.arrival_s if f.reached else math.nan
        ratio = arr / ref.arrival_s if math.isfinite(arr) and math.isfinite(ref.arrival_s) else math.nan
        status = r.status
        if f.stalled_s > 0.05:
            status += f"; track not held for {f.stalled_s:.1f} s (stalled against the wind)"
        planned = "inf" if math.isinf(r.planned_s) else _f(r.planned_s)
        lines.append(f"| {r.name} | {_f(arr)} | {_f(ratio, '.3f')} | {f.wait_s:.1f} | {f.switches} | "
                     f"{r.compute_s:.2f} | {planned} | {_f(r.planned_wait_s)} | {status} |")
    lines.append(f"| {REF} | {_f(ref.arrival_s)} | 1.000 | {ref.wait_s:.1f} | {ref.switches} | {ref.seconds:.2f} | "
                 f"{_f(ref.arrival_s)} | {ref.wait_s:.1f} | ok |")
    return "\n".join(lines) + "\n"


def _arrival(r: Row) -> float:
    return r.flight.arrival_s if r.flight is not None and r.flight.reached else math.inf


def summary(cases: list[tv.TVCase], results: dict[str, tuple[tv.RefResult, list[Row]]]) -> tuple[str, str]:
    """(markdown table of ratios per row and scenario, printed verdict for the optimal rows)."""
    names = [r.name for r in results[cases[0].name][1]]
    head = " | ".join(c.name for c in cases)
    lines = [f"| plan | {head} | worst | geo mean |", "|---|" + "---|" * (len(cases) + 2)]
    for name in names:
        ratios = []
        for c in cases:
            ref, rows = results[c.name]
            r = next(x for x in rows if x.name == name)
            ratios.append(_arrival(r) / ref.arrival_s if r.flight is not None else math.nan)
        finite = [x for x in ratios if math.isfinite(x)]
        worst = max(ratios) if all(not math.isnan(x) for x in ratios) else math.nan
        geo = math.exp(np.mean(np.log(finite))) if finite and len(finite) == len(ratios) else math.nan
        cells = " | ".join(_f(x, ".3f") if not math.isinf(x) else "not reached" for x in ratios)
        lines.append(f"| {name} | {cells} | {_f(worst, '.3f')} | {_f(geo, '.3f')} |")
    table = "\n".join(lines) + "\n"
    verdict = []
    for utility in UTILITIES:
        name = f"optimal / {utility}"
        worst, never_later, details = 0.0, True, []
        ran = False
        for c in cases:
            ref, rows = results[c.name]
            opt = next(x for x in rows if x.name == name)
            if opt.flight is None:
                continue
            ran = True
            others = [_arrival(x) for x in rows if not x.name.startswith("optimal") and x.flight is not None]
            best = min(others) if others else math.inf
            a = _arrival(opt)
            worst = max(worst, a / ref.arrival_s)
            if a > best + 1e-9:
                never_later = False
                details.append(f"{c.name}: {a:.1f} s vs best other {best:.1f} s, +{100 * (a / best - 1):.1f} %")
        if not ran:
            verdict.append(f"{name}: not run (mode not available)")
            continue
        v = f"{name}: worst ratio to the reference {worst:.3f}; never later than the best other row: " \
            f"{'yes' if never_later else 'no'}"
        if details:
            v += " (later on " + "; ".join(details) + ")"
        compute = []
        for c in cases:
            _, rows = results[c.name]
            opt = next(x for x in rows if x.name == name)
            ta = next(x for x in rows if x.name == f"time-aware / {utility}")
            if math.isfinite(opt.compute_s) and math.isfinite(ta.compute_s) and ta.compute_s > 0:
                compute.append(opt.compute_s / ta.compute_s)
        if compute:
            v += f"; compute / time-aware's (the per-template solves) {min(compute):.2f}-{max(compute):.2f}"
        verdict.append(v)
    return table, "\n".join(verdict)


def figure(case: tv.TVCase, ref: tv.RefResult, rows: list[Row], path: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = case.ws.grid
    x0, y0 = grid.origin[:2]
    x1, y1 = grid.upper[:2]
    lab = np.where(np.isfinite(ref.label_s), ref.label_s, np.nan)
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    im = ax.imshow(lab, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis")
    occ = np.ma.masked_where(~case.ws.occupied, np.ones(grid.shape))
    ax.imshow(occ, origin="lower", extent=(x0, x1, y0, y1), cmap="Greys", vmin=0, vmax=1.5)
    xs, ys = grid.cell_centres()
    ax.contour(xs, ys, lab, levels=np.arange(5, np.nanmax(lab) + 5, 5), colors="w", linewidths=0.4, alpha=0.6)
    fig.colorbar(im, ax=ax, label="earliest arrival from the start, s (reference)")
    ax.plot(ref.points[:, 0], ref.points[:, 1], "w--", lw=1.2, label=f"reference path ({ref.arrival_s:.1f} s)")
    pick = [r for r in rows if r.name.startswith("optimal") and r.flight is not None and r.flight.reached]
    which = "optimal"
    if not pick:
        pick = [r for r in rows if r.flight is not None and r.flight.reached and not r.name.startswith(FIRST)]
        which = "best available (optimal mode not available)"
    if pick:
        best = min(pick, key=_arrival)
        plan = best.multi.plan
        pts = np.asarray(plan.points)[:, :2]
        ax.plot(pts[:, 0], pts[:, 1], color="tab:orange", lw=1.8,
                label=f"{best.name} plan (flown {_arrival(best):.1f} s)")
        bp = np.asarray(plan.breakaway_points)[:, :2] if len(plan.breakaway_indices) else np.zeros((0, 2))
        if bp.size:
            ax.plot(bp[:, 0], bp[:, 1], "o", mfc="tab:red", mec="k", ms=8, label="breakaway points")
        tr = best.flight.track
        ax.plot(tr[:, 1], tr[:, 2], color="tab:red", lw=0.8, alpha=0.7, label="flown (evaluator)")
    big = [wi for wi in ref.waits if wi[3] >= 0.5]
    for i, wi in enumerate(big):
        ax.plot(wi[1], wi[2], "s", mfc="none", mec="w", ms=9, label="reference waits" if i == 0 else None)
    ax.plot(*case.start, "k^", ms=9, label="start")
    ax.plot(*case.goal, "k*", ms=12, label="goal")
    ax.set_title(f"{case.name}: arrival-time field, {which} plan")
    ax.set_xlabel("x, m")
    ax.set_ylabel("y, m")
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return which


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=125, help="cells per side (default 125: 8 m cells)")
    ap.add_argument("--only", nargs="*", help="scenario names to run")
    ap.add_argument("--write", type=Path, default=HERE / "time_varying.md", help="markdown table file")
    ap.add_argument("--figure", type=Path, default=HERE / "time_varying_arrival.png")
    ap.add_argument("--figure-case", default="vortex-reversing")
    ap.add_argument("--no-figure", action="store_true")
    ap.add_argument("--repeat", type=int, default=3, help="plan each row this many times; compute = the best")
    args = ap.parse_args(argv)
    cases = tv.build_suite(args.n)
    if args.only:
        cases = [c for c in cases if c.name in args.only]
    with_opt, why = optimal_available()
    if not with_opt:
        print(f"NOTE: the optimal rows are skipped: BreakawayOptions(mode='optimal') raised: {why}")
    t0 = time.perf_counter()
    results = {}
    for c in cases:
        results[c.name] = run_case(c, with_opt, full_label=(c.name == args.figure_case and not args.no_figure),
                                   repeat=args.repeat)
    total = time.perf_counter() - t0
    cmd = "`.venv/bin/python benchmarks/bench_time_varying.py" + (f" --n {args.n}" if args.n != 125 else "") + \
        (f" --only {' '.join(args.only)}" if args.only else "") + \
        (f" --repeat {args.repeat}" if args.repeat != 3 else "") + "`"
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    header = (f"Command: {cmd}; {args.n}x{args.n} cells of {1000.0 / args.n:g} m, airspeed {tv.AIRSPEED:g} m/s, "
              f"evaluator dt {tv.DT_S:g} s, total {total:.0f} s ({stamp}).\n")
    if not with_opt:
        header += f"\nThe `optimal` rows were skipped: `BreakawayOptions(mode='optimal')` raised `{why}`.\n"
    body = "\n".join(format_case(c, *results[c.name]) for c in cases)
    table, verdict = summary(cases, results)
    text = header + NOTES + "\n" + body + "\n### Summary: flown arrival / reference\n\n" + table + "\n" + \
        "\n".join(f"- {v}" for v in verdict.splitlines()) + "\n"
    if not args.no_figure and args.figure_case in results:
        c = next(x for x in cases if x.name == args.figure_case)
        which = figure(c, *results[c.name], args.figure)
        text += (f"\nFigure `{args.figure.name}`: {c.name}, the reference's arrival-time field (label map, "
                 f"white contours every 5 s), its path (dashed), the {which} plan with its breakaway points and "
                 f"its flown track.\n")
    print(header)
    print(text[len(header):])
    print("SUMMARY")
    print(verdict)
    if args.write:
        args.write.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
