"""Mutation check: do the tests behind the project's claims fail when the code behind them is broken?

Usage (from the repository root)::

    .venv/bin/python benchmarks/mutation_check.py            # every mutation; exit 0 only if all are caught
    .venv/bin/python benchmarks/mutation_check.py --list     # the mutations and the tests named for each
    .venv/bin/python benchmarks/mutation_check.py --only reach-navigation failsafe-odometry-late
    .venv/bin/python benchmarks/mutation_check.py --no-dds   # leave out the DDS flight test (about 40 s a run)

It copies ``src/`` to a temporary directory and puts that copy's packages first on ``PYTHONPATH`` (ahead of the
editable installs, which Python consults after ``sys.path``; subprocess nodes inherit it), checks that the named
tests pass on the unchanged copy, then for each mutation changes ONE piece of code in the copy (the text to
replace must occur exactly once, else the mutation is reported as not applicable), runs the tests named for that
claim with the venv's pytest (the tests themselves are the repository's) and restores the file. A mutation is
caught when every named test case fails (rule ``all``) or, where only some of the named tests exercise the broken
code path, when at least one does (rule ``any``). Prints a table mutation -> caught / not caught and exits 1 unless
the baseline passed and every mutation was caught. Not part of the default test command (it takes minutes).

Add each new claim's mutation to MUTATIONS as the claim lands.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("drift_forecast", "hpf_planner", "hpf_controller", "hpf_bringup")
PYTEST_TIMEOUT_S = 1800

PLANNER_TEST = "src/hpf_planner/test"
NAV = f"{PLANNER_TEST}/test_navigation_paths.py"
MARGIN = f"{PLANNER_TEST}/test_margin.py"
PURSUIT = f"{PLANNER_TEST}/test_pursuit_launch.py"
TO_CORE = f"{PLANNER_TEST}/test_time_optimal_core.py"
TO_MODES = f"{PLANNER_TEST}/test_time_optimal_modes.py"
RESIDUAL = f"{PLANNER_TEST}/test_solver_residual.py"
FAILSAFE = "tests/test_controller_failsafe.py"
VEHICLE_DDS = "tests/test_vehicle_dds.py"
CLOSED_LOOP = "src/hpf_controller/test/test_closed_loop_vehicle.py"
MODES = "src/hpf_controller/test/test_flight_modes.py"

#: The reach tests that integrate a guidance_field (navigation.py's -grad V): every free cell's field line.
_NAV_REACH = ("test_navigation_every_free_cell_reaches_goal", "test_navigation_three_dimensional_paths",
              "test_navigation_last_segment_never_crosses_a_wall_to_the_goal",
              "test_navigation_small_target_radius_and_off_centre_goal",
              "test_navigation_three_dimensional_steps_do_not_cut_edges")


def _reach_field(nodeid: str) -> bool:
    """Every-free-cell reach tests on a potential field (not the time-optimal mode's own guidance)."""
    if "time-optimal" in nodeid:
        return False
    return ((nodeid.startswith(NAV) and any(f"::{t}" in nodeid for t in _NAV_REACH))
            or (nodeid.startswith(MARGIN) and "::test_every_free_cell_margin_included_reaches_the_goal" in nodeid)
            or nodeid.startswith(f"{PURSUIT}::test_launch_guidance_every_free_cell_still_reaches_the_goal"))


def _reach_time_optimal(nodeid: str) -> bool:
    """Every-free-cell reach tests on the time-optimal guidance (time_optimal/guidance.py's -grad T)."""
    return ((nodeid.startswith(f"{NAV}::test_navigation_every_free_cell_reaches_goal") and "time-optimal" in nodeid)
            or (nodeid.startswith(f"{MARGIN}::test_every_free_cell_margin_included_reaches_the_goal")
                and "time-optimal" in nodeid)
            or nodeid.startswith(f"{TO_CORE}::test_integrated_paths_from_every_free_cell_reach_the_goal")
            or nodeid.startswith(f"{TO_MODES}::test_time_optimal_through_solve_potential"))


def _named(*prefixes: str) -> Callable[[str], bool]:
    return lambda nodeid: any(nodeid.startswith(p) for p in prefixes)


@dataclass(frozen=True)
class Mutation:
    name: str
    claim: str
    path: str  # relative to src/
    old: str
    new: str
    files: tuple[str, ...]  # test files to collect from
    select: Callable[[str], bool]  # which collected node ids are the tests named for the claim
    rule: str = "all"  # "all": every named test case must fail; "any": at least one
    dds: bool = False  # some named tests talk DDS between processes


_ODOM_CHECK = 'if self.odom is None or now_s - self.odom_rx > c.timeout_s:'
_AGE_CHECK = 'if c.guidance_max_age_s > 0 and now_s - self.guidance_rx > c.guidance_max_age_s:'
_LOSS = '''        if self._guidance_publishers() == 0:
            return "guidance lost (no publisher)"
'''
_LOSS_LATE = '''        if self._guidance_publishers() == 0:
            self._mutation_gone = getattr(self, "_mutation_gone", None) or now_s
            if now_s - self._mutation_gone > 1.1 * c.timeout_s:
                return "guidance lost (no publisher)"
        else:
            self._mutation_gone = None
'''
#: the controller's flight modes (tracking, hold, loiter): the core controller_node runs
FLIGHT_MODES = "hpf_controller/hpf_controller/flight_modes.py"

MUTATIONS = (
    Mutation("reach-navigation", "every free cell reaches the goal by the field (potential utilities)",
             "hpf_planner/hpf_planner/navigation.py",
             "direction[ndim - 1 - ax] = drop_toward_blocked(0.5 * (flux_lo + flux_hi), lo_blocked, hi_blocked)",
             "direction[ndim - 1 - ax] = drop_toward_blocked(-0.5 * (flux_lo + flux_hi), lo_blocked, hi_blocked)",
             (NAV, MARGIN, PURSUIT), _reach_field),
    Mutation("reach-time-optimal", "every free cell reaches the goal by the field (time-optimal guidance)",
             "hpf_planner/hpf_planner/time_optimal/guidance.py",
             "    d = -np.stack(grads)\n", "    d = np.stack(grads)\n",
             (NAV, MARGIN, TO_CORE, TO_MODES), _reach_time_optimal),
    Mutation("failsafe-odometry-late", "stale odometry -> loiter at timeout_s (detection 10 % late)",
             FLIGHT_MODES, _ODOM_CHECK, _ODOM_CHECK.replace("> c.timeout_s", "> 1.1 * c.timeout_s"),
             (FAILSAFE, MODES), _named(f"{FAILSAFE}::test_stale_odometry_loiters_at_timeout_s",
                                       f"{MODES}::test_stale_odometry_loiters_at_timeout_s_and_resumes")),
    Mutation("failsafe-max-age-late", "guidance older than guidance_max_age_s -> loiter (detection 10 % late)",
             FLIGHT_MODES, _AGE_CHECK,
             _AGE_CHECK.replace("> c.guidance_max_age_s:", "> 1.1 * c.guidance_max_age_s:"),
             (FAILSAFE, MODES), _named(f"{FAILSAFE}::test_guidance_older_than_guidance_max_age_s_loiters",
                                       f"{MODES}::test_guidance_older_than_guidance_max_age_s_loiters")),
    Mutation("failsafe-loss-late", "guidance publisher lost -> loiter within timeout_s (detected 0.55 s late)",
             FLIGHT_MODES, _LOSS, _LOSS_LATE,
             (FAILSAFE, MODES, VEHICLE_DDS),
             _named(f"{FAILSAFE}::test_guidance_publisher_loss_loiters_at_the_next_tick",
                    f"{MODES}::test_guidance_publisher_loss_loiters_on_a_known_state_circle",
                    f"{VEHICLE_DDS}::test_sim_and_controller_fly_to_target_failsafe_and_resume"), dds=True),
    Mutation("failsafe-odometry-timeout-x100", "stale odometry -> loiter (timeout 100x longer)",
             FLIGHT_MODES, _ODOM_CHECK, _ODOM_CHECK.replace("> c.timeout_s", "> 100 * c.timeout_s"),
             (FAILSAFE, MODES), _named(f"{FAILSAFE}::test_stale_odometry_loiters_at_timeout_s",
                                       f"{MODES}::test_stale_odometry_loiters_at_timeout_s_and_resumes")),
    Mutation("residual-divided-1000", "the returned potential solves eq. 10/11 (residual computed /1000)",
             "hpf_planner/hpf_planner/solver/loop.py",
             "    return float(np.linalg.norm(res)) / (nb if nb > 0 else 1.0), res\n",
             "    return float(np.linalg.norm(res)) / (nb if nb > 0 else 1.0) / 1000.0, res\n",
             (RESIDUAL,), _named(RESIDUAL)),
    Mutation("residual-reported-1000", "the solver reports the residual of its potential (reported /1000)",
             "hpf_planner/hpf_planner/solver/loop.py", "        residual=float(residual),\n",
             "        residual=float(residual) / 1000.0,\n", (RESIDUAL,), _named(RESIDUAL)),
    Mutation("control-law-sign", "the hyper-state law flies the vehicle to the target (sign flipped)",
             "hpf_controller/hpf_controller/control_law.py",
             "q = self.gain_u * (model.J_u(lam, u).T @ (f_star - model.F(lam, u)))",
             "q = self.gain_u * (model.J_u(lam, u).T @ (model.F(lam, u) - f_star))",
             (CLOSED_LOOP,), _named(CLOSED_LOOP), rule="any"),
)


def _env(copy: Path) -> dict[str, str]:
    env = dict(os.environ)
    paths = [str(copy / "src" / p) for p in PACKAGES]
    if env.get("PYTHONPATH"):
        paths.append(env["PYTHONPATH"])
    env["PYTHONPATH"] = os.pathsep.join(paths)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _pytest(env: dict[str, str], args: list[str]) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=PYTEST_TIMEOUT_S)


def collect(env: dict[str, str], files: tuple[str, ...]) -> list[str]:
    """Node ids of ``files`` (relative to the repository root)."""
    res = _pytest(env, ["--collect-only", "-q", *files])
    ids = [line.strip() for line in res.stdout.splitlines() if "::" in line]
    if res.returncode != 0 or not ids:
        raise SystemExit(f"collecting {files} failed:\n{res.stdout[-3000:]}\n{res.stderr[-2000:]}")
    return ids


def run(env: dict[str, str], nodeids: list[str], junit: Path) -> dict[str, str]:
    """Outcome per node id: passed, failed (failure or error), skipped or xfailed."""
    res = _pytest(env, ["-q", f"--junitxml={junit}", *nodeids])
    if not junit.exists():
        raise SystemExit(f"pytest wrote no report:\n{res.stdout[-3000:]}\n{res.stderr[-2000:]}")
    out: dict[str, str] = {}
    for case in ET.parse(junit).getroot().iter("testcase"):
        mod = case.get("classname", "")
        name = case.get("name", "")
        tags = {child.tag for child in case}
        outcome = "failed" if tags & {"failure", "error"} else ("skipped" if "skipped" in tags else "passed")
        out[f"{mod}::{name}"] = outcome
    return out


def _short(nodeid: str) -> str:
    path, _, rest = nodeid.partition("::")
    return f"{Path(path).name}::{rest}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these mutations")
    ap.add_argument("--list", action="store_true", help="list the mutations and their tests, run nothing")
    ap.add_argument("--no-dds", action="store_true", help="leave out the named tests that talk DDS between processes")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy (its path is printed)")
    args = ap.parse_args()
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    unknown = set(args.only or ()) - {m.name for m in MUTATIONS}
    if unknown:
        ap.error(f"unknown mutation(s) {sorted(unknown)}; known: {[m.name for m in MUTATIONS]}")

    tmp = Path(tempfile.mkdtemp(prefix="hpf-mutation-"))
    try:
        shutil.copytree(ROOT / "src", tmp / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        env = _env(tmp)
        probe = subprocess.run([sys.executable, "-c", "import hpf_planner, hpf_controller; "
                                "print(hpf_planner.__file__); print(hpf_controller.__file__)"],
                               env=env, capture_output=True, text=True, check=True)
        if any(not line.startswith(str(tmp)) for line in probe.stdout.split()):
            raise SystemExit(f"the copy is not what Python imports: {probe.stdout}")
        ids_of: dict[str, list[str]] = {}
        for m in chosen:
            collected = collect(env, m.files)
            ids = [i.replace("\\", "/") for i in collected if m.select(i.replace("\\", "/"))]
            if args.no_dds and m.dds:
                ids = [i for i in ids if not i.startswith(VEHICLE_DDS)]
            if not ids:
                raise SystemExit(f"{m.name}: no test selected from {m.files}")
            ids_of[m.name] = ids
        if args.list:
            for m in chosen:
                print(f"{m.name} ({m.rule}): {m.claim}\n  src/{m.path}")
                for i in ids_of[m.name]:
                    print(f"    {_short(i)}")
            return 0

        every = sorted({i for ids in ids_of.values() for i in ids})
        print(f"baseline: {len(every)} named tests on the unchanged copy ({tmp})", flush=True)
        base = run(env, every, tmp / "baseline.xml")
        bad = {i: o for i, o in base.items() if o != "passed"}
        missing = [i for i in every if _junit_key(i) not in base]
        if bad or missing:
            print("baseline NOT clean; the check means nothing until these pass:")
            for i, o in sorted(bad.items()):
                print(f"  {o}: {i}")
            for i in missing:
                print(f"  not run: {i}")
            return 1

        rows = []
        for m in chosen:
            target = tmp / "src" / m.path
            original = target.read_text()
            count = original.count(m.old)
            if count != 1:
                rows.append((m, f"not applicable (the text occurs {count} times)", False))
                continue
            target.write_text(original.replace(m.old, m.new))
            try:
                print(f"{m.name}: {len(ids_of[m.name])} tests ...", flush=True)
                outcome = run(env, ids_of[m.name], tmp / f"{m.name}.xml")
            finally:
                target.write_text(original)
            results = [outcome.get(_junit_key(i), "not run") for i in ids_of[m.name]]
            failed = sum(o == "failed" for o in results)
            caught = failed == len(results) if m.rule == "all" else failed > 0
            survivors = [_short(i) for i, o in zip(ids_of[m.name], results) if o != "failed"]
            detail = f"{failed}/{len(results)} failed (rule {m.rule})"
            if survivors and m.rule == "all":
                detail += "; passed: " + ", ".join(survivors[:4]) + (" ..." if len(survivors) > 4 else "")
            rows.append((m, detail, caught))

        print()
        print("| mutation | claim | named tests | caught |")
        print("|---|---|---|---|")
        for m, detail, caught in rows:
            print(f"| {m.name} | {m.claim} | {detail} | {'caught' if caught else 'NOT caught'} |")
        all_caught = all(c for _, _, c in rows)
        print(f"\n{sum(c for _, _, c in rows)}/{len(rows)} mutations caught")
        return 0 if all_caught else 1
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


def _junit_key(nodeid: str) -> str:
    """The key ``run`` gives a node id: the junit classname is the dotted module path (plus class), then the name."""
    path, _, rest = nodeid.partition("::")
    parts = rest.split("::")
    mod = path[:-3].replace("/", ".") if path.endswith(".py") else path
    return "::".join([".".join([mod, *parts[:-1]]), parts[-1]])


if __name__ == "__main__":
    sys.exit(main())
