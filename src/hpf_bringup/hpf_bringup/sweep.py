"""``hpf-mission --sweep N``: one scenario flown N times, each in another seeded forecast error.

Run ``k`` of a sweep with ``--seed S`` flies the scenario with the simulator's forecast-error model
(``simulator_node forecast_error_*``: per template a speed scale ``1 + N(0, sigma_s)``, a rotation
``N(0, sigma_d)``, a bias ``N(0, sigma_b)`` per axis and a gust field of rms ``sigma_g``) seeded with
:func:`run_seed` ``(S, k)``. Each run is its own ``hpf-mission`` process on its own ROS domain
(:func:`ros_domain`, localhost discovery) writing ``DIR/run_KKK/``; the deterministic lockstep makes each
run a function of its seed, so a run flown again (here, on another core, or on a Dask worker) gives the
same numbers. Runs go up to ``jobs`` at a time on this machine, or one task per run on a Dask distributed
cluster (``scheduler``). The sweep writes ``sweep.json``, ``sweep.csv`` and ``sweep.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .scenario import Scenario

__all__ = [
    "ForecastErrorSigmas",
    "SweepConfig",
    "RunSpec",
    "RunResult",
    "SweepSummary",
    "run_seed",
    "ros_domain",
    "fly_run",
    "run_sweep",
    "summarize_sweep",
    "write_sweep",
    "sweep_main",
]

#: ROS domains a sweep takes, one lock file each; the same folder and range as tests/ros_harness.py's
#: unique_domain, so sweeps and DDS tests on one machine never share a domain
DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "hpf-nav-ros-domains"
DOMAINS = range(1, 101)
#: wall seconds a run waits for a free domain before it gives up
DOMAIN_WAIT_S = 120.0
#: wall seconds past the mission's own --wall-timeout before its process is stopped (start-up, report)
RUN_GRACE_S = 120.0
#: odometry samples kept per run for the figure (50 Hz odometry -> 5 Hz)
TRACK_STRIDE = 10
CSV_FIELDS = ("run", "seed", "outcome", "reached", "time_to_target_s", "min_clearance_m", "path_length_m",
              "flown_time_s", "forecast_error_speed_scale", "forecast_error_direction_rad",
              "forecast_error_bias_mps", "forecast_error_gust_mps", "forecast_error_gust_wavelength_m",
              "exit_code", "ros_domain", "wall_s", "out_dir")


#: the sweep's forecast-error flags: ``--forecast-error-<name>`` sets ForecastErrorSigmas.<name>
ERROR_FLAGS = ("speed_scale", "direction_rad", "bias_mps", "gust_mps", "gust_wavelength_m")
#: the hpf-mission arguments that only a sweep reads
SWEEP_ONLY_ARGS = ("seed", "jobs", "scheduler", *(f"forecast_error_{name}" for name in ERROR_FLAGS))


@dataclass(frozen=True)
class ForecastErrorSigmas:
    """Magnitudes of the simulator's forecast error (``simulator_node forecast_error_*``), the same every run.

    Attributes
    ----------
    speed_scale : float
        Relative wind-speed error (sigma, dimensionless).
    direction_rad : float
        Wind-direction error (sigma), rad.
    bias_mps : float
        Constant bias per horizontal axis (sigma), m/s.
    gust_mps : float
        Rms of the spatial gust field, m/s.
    gust_wavelength_m : float
        Wavelength of the gusts, m.
    """

    speed_scale: float = 0.1
    direction_rad: float = 0.1
    bias_mps: float = 0.5
    gust_mps: float = 0.5
    gust_wavelength_m: float = 200.0

    def __post_init__(self) -> None:
        # the simulator's own parameter ranges: a bad value fails here, once, not in every run's simulator
        from hpf_controller.simulator_node import PARAMS

        for name in ERROR_FLAGS:
            value, (lo, hi) = getattr(self, name), PARAMS[f"forecast_error_{name}"][2]  # type: ignore[misc]
            if not (np.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"--forecast-error-{name.replace('_', '-')} must lie in [{lo:g}, {hi:g}], got {value}")

    def parameters(self, seed: int) -> dict[str, Any]:
        """The simulator_node parameters of one run."""
        return {"forecast_error_seed": int(seed), **{f"forecast_error_{k}": float(v) for k, v in asdict(self).items()}}


def run_seed(base_seed: int, index: int) -> int:
    """The forecast-error seed of run ``index`` of a sweep with ``base_seed``, in [0, 2**31 - 1]."""
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1)[0] >> 1)


@dataclass(frozen=True)
class SweepConfig:
    """One sweep: the scenario, how many runs, their seeds and error, where they run."""

    scenario: str
    runs: int
    out_dir: Path
    seed: int = 0
    errors: ForecastErrorSigmas = field(default_factory=ForecastErrorSigmas)
    jobs: int = 1
    scheduler: str | None = None
    #: hpf-mission flags every run gets (time limit, --no-figures, ...), besides --scenario and --out
    mission_argv: tuple[str, ...] = ()
    wall_timeout_s: float = 900.0

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise ValueError(f"--sweep must be at least 1, got {self.runs}")
        if self.jobs < 1:
            raise ValueError(f"--jobs must be at least 1, got {self.jobs}")
        if not 0 <= self.seed < 2**63:
            raise ValueError(f"--seed must lie in [0, 2**63), got {self.seed}")

    def specs(self) -> list[RunSpec]:
        """One RunSpec per run, in run order."""
        return [RunSpec(k, run_seed(self.seed, k), self.scenario, str(Path(self.out_dir).resolve() / f"run_{k:03d}"),
                        self.errors, self.mission_argv, self.wall_timeout_s) for k in range(self.runs)]


@dataclass(frozen=True)
class RunSpec:
    """What one run needs (sent to a Dask worker as it is)."""

    index: int
    seed: int
    scenario: str
    out_dir: str
    errors: ForecastErrorSigmas
    mission_argv: tuple[str, ...]
    wall_timeout_s: float


@dataclass(frozen=True)
class RunResult:
    """One run's numbers (its ``summary.json``) and its flown track (t, x, y at 5 Hz, take-off to the end)."""

    index: int
    seed: int
    outcome: str
    reached: bool
    time_to_target_s: float | None
    min_clearance_m: float | None
    path_length_m: float | None
    flown_time_s: float | None
    exit_code: int
    ros_domain: int
    wall_s: float
    out_dir: str
    errors: ForecastErrorSigmas
    command: tuple[str, ...] = ()
    track: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False, compare=False)

    def row(self) -> dict[str, Any]:
        """The CSV row (``CSV_FIELDS``)."""
        errors = {f"forecast_error_{k}": v for k, v in asdict(self.errors).items()}
        values = {"run": self.index, **{k: getattr(self, k) for k in CSV_FIELDS[1:8]}, **errors}
        return {**values, "exit_code": self.exit_code, "ros_domain": self.ros_domain, "wall_s": self.wall_s,
                "out_dir": self.out_dir}

    def flight(self) -> dict[str, Any]:
        """The numbers a seed decides (the row less where and how long it ran)."""
        return {k: v for k, v in self.row().items() if k not in ("ros_domain", "wall_s", "out_dir")}


@contextlib.contextmanager
def ros_domain(hint: int = 0, wait_s: float = DOMAIN_WAIT_S) -> Iterator[int]:
    """Hold a ROS_DOMAIN_ID that no other sweep run or DDS test on this machine holds (a lock file per id)."""
    DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
    start = (os.getpid() + 37 * hint) % len(DOMAINS)  # neighbours start apart: fewer locks tried
    deadline = time.monotonic() + wait_s
    while True:
        for k in range(len(DOMAINS)):
            domain = DOMAINS[(start + k) % len(DOMAINS)]
            fh = open(DOMAIN_LOCK_DIR / f"{domain}.lock", "w")
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                continue
            try:
                yield domain
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)
                fh.close()
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"no free ROS_DOMAIN_ID in {DOMAINS.start}..{DOMAINS.stop - 1} after {wait_s:g} s")
        time.sleep(1.0)


def _track(run_dir: Path, flown_time_s: float | None) -> np.ndarray:
    """(n, 3) t, x, y of the run's bag from take-off to the summary's end of flight (the report's rule)."""
    from .report import takeoff_index
    from .ros_report import odometry_track

    if flown_time_s is None or not (run_dir / "bag").exists():
        return np.zeros((0, 3))
    tr = odometry_track(run_dir / "bag")
    if len(tr) == 0:
        return np.zeros((0, 3))
    i0 = takeoff_index(tr[:, 1:])
    tr = tr[i0:][tr[i0:, 0] <= tr[i0, 0] + flown_time_s + 1e-9]
    keep = np.r_[np.arange(0, len(tr), TRACK_STRIDE), len(tr) - 1]
    return tr[np.unique(keep), :3]


def fly_run(spec: RunSpec) -> RunResult:
    """Fly one run: its scenario file (the scenario with its forecast error), ``hpf-mission`` on its own domain.

    ``out_dir/<scenario>.yaml`` is the run's scenario: ``hpf-mission --scenario`` that file (with the
    sweep's other flags) flies the run again. A mission that writes no summary gives outcome ``error: ...``
    (exit code -1 and domain -1: it never started).
    """
    from .scenario import ScenarioError, load_scenario

    run_dir = Path(spec.out_dir)
    t0 = time.monotonic()
    try:  # what a worker lacks (the scenario's files, a free domain) is that run's error, not the sweep's end
        run_dir.mkdir(parents=True, exist_ok=True)
        scenario = load_scenario(spec.scenario).with_overrides({"simulator_node": spec.errors.parameters(spec.seed)})
        scenario_file = scenario.write_params_file(run_dir / f"{scenario.name}.yaml")
        command = (sys.executable, "-m", "hpf_bringup.mission", "--scenario", str(scenario_file), "--out",
                   str(run_dir), "--wall-timeout", f"{spec.wall_timeout_s:g}", *spec.mission_argv)
        return _fly(spec, run_dir, command)
    except (ScenarioError, OSError, RuntimeError) as exc:
        return RunResult(spec.index, spec.seed, f"error: {exc}", False, None, None, None, None, -1, -1,
                         time.monotonic() - t0, str(run_dir), spec.errors)


def _fly(spec: RunSpec, run_dir: Path, command: tuple[str, ...]) -> RunResult:
    """Run ``command`` (one hpf-mission) on a domain of its own; its summary as a RunResult."""
    summary_file = run_dir / "summary.json"
    summary_file.unlink(missing_ok=True)
    t0 = time.monotonic()
    with ros_domain(spec.index) as domain, open(run_dir / "mission.log", "w") as log:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1")
        env.pop("ROS_LOCALHOST_ONLY", None)
        command = (*command, "--domain", str(domain))  # the domain this sweep holds for the run
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        try:
            code = proc.wait(spec.wall_timeout_s + RUN_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGINT)  # the mission stops its nodes and writes what it has
            try:
                code = proc.wait(15.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait()
    wall_s = time.monotonic() - t0
    if not summary_file.exists():
        tail = (run_dir / "mission.log").read_text(errors="replace").strip().splitlines()[-1:] or [""]
        return RunResult(spec.index, spec.seed, f"error: exit {code}: {tail[0][:200]}", False, None, None, None, None,
                         code, domain, wall_s, str(run_dir), spec.errors, command)
    s = json.loads(summary_file.read_text())
    return RunResult(spec.index, spec.seed, str(s.get("outcome")), bool(s.get("reached")), s.get("time_to_target_s"),
                     s.get("min_clearance_m"), s.get("path_length_m"), s.get("flown_time_s"), code, domain, wall_s,
                     str(run_dir), spec.errors, command, _track(run_dir, s.get("flown_time_s")))


def _progress(total: int) -> tuple[Callable[[RunResult], None], Callable[[], None]]:
    """(report one finished run, close): a tqdm bar on a terminal's stderr, else one line per finished run."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is in requirements.txt
        tqdm = None
    # disable=None: no bar when stderr is not a terminal (a log gets the lines only)
    bar = tqdm(total=total, unit="run", desc="sweep", file=sys.stderr, disable=None) if tqdm else None
    done = {"n": 0, "reached": 0}

    def update(r: RunResult) -> None:
        done["n"] += 1
        done["reached"] += r.reached
        clear = f"{r.min_clearance_m:.1f} m" if r.min_clearance_m is not None else "-"
        outcome = f"reached in {r.time_to_target_s:.1f} s" if r.reached and r.time_to_target_s else r.outcome
        line = (f"[sweep] {done['n']}/{total} run {r.index} (seed {r.seed}): {outcome}; clearance {clear}; "
                f"{r.wall_s:.0f} s wall")
        if bar is not None and not bar.disable:
            bar.write(line, file=sys.stderr)
            bar.set_postfix(reached=f"{done['reached']}/{done['n']}", refresh=False)
            bar.update(1)
        else:
            print(line, file=sys.stderr, flush=True)

    return update, (bar.close if bar is not None else lambda: None)


def run_sweep(config: SweepConfig, *, fly: Callable[[RunSpec], RunResult] = fly_run) -> list[RunResult]:
    """Fly every run of ``config``, ``jobs`` at a time here or one Dask task each on ``scheduler``; in run order."""
    specs = config.specs()
    results: list[RunResult] = []
    update, close = _progress(len(specs))
    try:
        if config.scheduler:
            import distributed

            with distributed.Client(config.scheduler, timeout="30s") as client:
                # one task per run, not pure: a run is a mission on the worker's machine, not a value to cache
                tag = uuid.uuid4().hex[:8]
                futures = [client.submit(fly, s, key=f"hpf-sweep-{tag}-run-{s.index:03d}", pure=False) for s in specs]
                for fut in distributed.as_completed(futures):
                    results.append(fut.result())
                    update(results[-1])
        else:
            with ThreadPoolExecutor(max_workers=config.jobs, thread_name_prefix="sweep") as pool:
                try:
                    for fut in as_completed([pool.submit(fly, s) for s in specs]):
                        results.append(fut.result())
                        update(results[-1])
                except BaseException:  # Ctrl-C: runs not started stay unstarted (the running ones got SIGINT too)
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
    finally:
        close()
    return sorted(results, key=lambda r: r.index)


@dataclass(frozen=True)
class SweepSummary:
    """The sweep's numbers: success rate, arrival time (median, 5 and 95 %) of the runs that reached, worst clearance.

    Percentiles are numpy's linear ones over the arrival times; None where no run reached (or none flew).
    """

    runs: int
    reached: int
    errors: int
    success_rate: float
    arrival_median_s: float | None
    arrival_p5_s: float | None
    arrival_p95_s: float | None
    worst_clearance_m: float | None
    worst_clearance_run: int | None
    worst_clearance_seed: int | None

    def text(self) -> str:
        """One line for a person."""
        arrival = ("no run reached" if self.arrival_median_s is None else
                   f"arrival median {self.arrival_median_s:.1f} s, 5-95 % {self.arrival_p5_s:.1f}-"
                   f"{self.arrival_p95_s:.1f} s")
        worst = ("-" if self.worst_clearance_m is None else
                 f"{self.worst_clearance_m:.1f} m (run {self.worst_clearance_run}, seed {self.worst_clearance_seed})")
        return (f"{self.reached}/{self.runs} reached ({100 * self.success_rate:.0f} %); {arrival}; "
                f"worst clearance {worst}" + (f"; {self.errors} runs failed" if self.errors else ""))


def summarize_sweep(results: Sequence[RunResult]) -> SweepSummary:
    """Aggregate the runs."""
    reached = [r for r in results if r.reached]
    arrivals = [r.time_to_target_s for r in reached if r.time_to_target_s is not None]
    p5, p50, p95 = (float(v) for v in np.percentile(arrivals, [5, 50, 95])) if arrivals else (None, None, None)
    flown = [r for r in results if r.min_clearance_m is not None]
    worst = min(flown, key=lambda r: float(r.min_clearance_m)) if flown else None  # type: ignore[arg-type]
    w = (worst.min_clearance_m, worst.index, worst.seed) if worst is not None else (None, None, None)
    return SweepSummary(len(results), len(reached), sum(r.outcome.startswith("error") for r in results),
                        len(reached) / max(len(results), 1), p50, p5, p95, *w)


def _plot(path: Path, scenario: Scenario, results: Sequence[RunResult], title: str) -> Path:
    """Tracks over the scenario's drift (its first template) and obstacles; arrival and clearance histograms."""
    from drift_forecast.maps import load_map_yaml
    from drift_forecast.sources import load_drift
    from hpf_common.workspace import Workspace
    from matplotlib.ticker import MaxNLocator

    from . import figures

    plt = figures.plt
    occ = load_map_yaml(scenario.node_parameters("map_node")["yaml_filename"])
    occupied = Workspace.from_occupancy(occ.grid, occ.data).occupied
    sources = scenario.node_parameters("forecast_node").get("source") or []
    specs = [s for s in ([sources] if isinstance(sources, str) else sources) if not str(s).startswith("bag:")]
    fig = plt.figure(figsize=(12, 6.5), dpi=110)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.6, 1.0))
    ax = fig.add_subplot(grid[:, 0])
    ax.set_xlim(occ.grid.origin[0], occ.grid.upper[0])
    ax.set_ylim(occ.grid.origin[1], occ.grid.upper[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(title, fontsize=9)
    if specs:
        figures._drift_arrows(ax, load_drift(str(specs[0]), occ.grid)[0])
    figures._obstacles(ax, occ.grid, occupied)
    for r in results:
        if len(r.track):
            ax.plot(r.track[:, 1], r.track[:, 2], "-", lw=0.9, alpha=0.7, zorder=5,
                    color="tab:red" if r.reached else "tab:orange")
    ax.plot([], [], "-", color="tab:red", label="reached")
    ax.plot([], [], "-", color="tab:orange", label="not reached")
    sim = scenario.node_parameters("simulator_node")
    figures._endpoints(ax, (sim.get("start_x_m", 0.0), sim.get("start_y_m", 0.0)), scenario.mission.get("goal"))
    ax.legend(loc="upper left", fontsize=8)
    arrivals = [r.time_to_target_s for r in results if r.reached and r.time_to_target_s is not None]
    clearances = [r.min_clearance_m for r in results if r.min_clearance_m is not None]
    margin = scenario.node_parameters("planner_node").get("inflation_radius_m")
    for k, (values, label, colour) in enumerate(((arrivals, "arrival time (s)", "tab:blue"),
                                                 (clearances, "minimum clearance (m)", "tab:green"))):
        h = fig.add_subplot(grid[k, 1])
        if values:
            h.hist(values, bins=min(20, max(5, len(values) // 2)), color=colour, alpha=0.8)
        else:
            h.text(0.5, 0.5, "no run reached", ha="center", va="center", transform=h.transAxes)
        h.yaxis.set_major_locator(MaxNLocator(integer=True))
        h.set_xlabel(label)
        h.set_ylabel("runs")
    if margin is not None:  # the clearance the planner keeps (its inflation radius)
        h.axvline(float(margin), color="k", ls="--", lw=0.8, label=f"planner margin {float(margin):g} m")
        h.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_sweep(config: SweepConfig, results: Sequence[RunResult], summary: SweepSummary, scenario: Scenario,
                wall_s: float) -> dict[str, Path]:
    """Write ``sweep.json`` (config, aggregate, runs), ``sweep.csv`` (one row a run) and ``sweep.png``."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "sweep.json", "csv": out / "sweep.csv", "png": out / "sweep.png"}
    cfg = {**asdict(config), "out_dir": str(config.out_dir), "seeds": [r.seed for r in results]}
    doc = {"config": cfg, "aggregate": asdict(summary), "wall_seconds": wall_s,
           "runs": [{**r.row(), "command": list(r.command)} for r in results]}
    paths["json"].write_text(json.dumps(doc, indent=2))
    with open(paths["csv"], "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        writer.writeheader()
        writer.writerows(r.row() for r in results)
    e = config.errors
    title = (f"{scenario.name}: {summary.reached}/{summary.runs} reached; forecast error sigma: speed "
             f"{e.speed_scale:g}, direction {e.direction_rad:g} rad, bias {e.bias_mps:g} m/s, gusts {e.gust_mps:g} m/s")
    _plot(paths["png"], scenario, results, title)
    return paths


def _forwarded_argv(args: argparse.Namespace) -> tuple[str, ...]:
    """The hpf-mission flags of ``args`` that every run of the sweep gets (paths made absolute)."""
    argv: list[str] = []
    if args.map:
        argv += ["--map", str(Path(args.map).resolve())]
    if args.forecast:
        argv += ["--forecast", *(s if (s.startswith("bag:") or not Path(s).exists()) else str(Path(s).resolve())
                                 for s in args.forecast)]
    for flag, value in (("--template-times", args.template_times), ("--goal", args.goal), ("--start", args.start)):
        if value:
            argv += [flag, *(f"{v!r}" for v in value)]
    for flag, value in (("--time-limit", args.time_limit), ("--real-time-factor", args.real_time_factor)):
        if value is not None:
            argv += [flag, f"{value!r}"]
    argv += ["--lockstep"] if args.lockstep else ["--no-lockstep"]
    flags = {"--processes": args.processes, "--no-respawn": not args.respawn, "--no-bag": args.no_bag,
             "--no-figures": args.no_figures}
    return tuple(argv + [flag for flag, on in flags.items() if on])


def sweep_main(args: argparse.Namespace, scenario: Scenario) -> int:
    """``hpf-mission --sweep N`` (``args`` parsed and ``scenario`` checked by ``mission.main``); the exit code.

    0 when every run flew (reached or not: the success rate is the answer), 1 when a run wrote no summary,
    2 on bad sweep flags, 130 on Ctrl-C.
    """
    try:
        if args.attach or args.mavlink:
            raise ValueError("--sweep flies its own missions: not with --attach or --mavlink")
        given = {k: getattr(args, f"forecast_error_{k}") for k in ERROR_FLAGS}
        errors = ForecastErrorSigmas(**{k: v for k, v in given.items() if v is not None})
        name = str(Path(args.scenario).resolve()) if Path(args.scenario).is_file() else args.scenario
        jobs = len(os.sched_getaffinity(0)) if args.jobs is None else args.jobs
        config = SweepConfig(name, args.sweep, Path(args.out).resolve(), args.seed or 0, errors, jobs,
                             args.scheduler, _forwarded_argv(args), args.wall_timeout)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    where = f"Dask scheduler {config.scheduler}" if config.scheduler else f"{config.jobs} at a time on this machine"
    print(f"[sweep] {scenario.name}: {config.runs} runs from seed {config.seed}, {where}; output {config.out_dir}",
          file=sys.stderr, flush=True)
    t0 = time.monotonic()
    try:
        results = run_sweep(config)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    summary = summarize_sweep(results)
    paths = write_sweep(config, results, summary, scenario, time.monotonic() - t0)
    print(f"[sweep] {summary.text()}; {time.monotonic() - t0:.0f} s wall", file=sys.stderr)
    print(f"[sweep] wrote {paths['json']}, {paths['csv'].name}, {paths['png'].name}", file=sys.stderr)
    return 1 if summary.errors else 0
