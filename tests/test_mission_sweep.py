"""``hpf-mission --sweep N``: seeded forecast-error runs, here and on a Dask cluster, each run a function of its seed.

The DDS tests fly a 3-run sweep (10 s of sim each, two at a time, each run its own ``hpf-mission`` on its own
domain) and check the files and that the seeds give different flights; meanwhile the first two seeds again
through ``--scheduler`` on a ``distributed.LocalCluster`` of two worker processes: the same numbers, seed for
seed, and the same recorded trajectories. The other tests are the sweep's arithmetic (seeds, aggregate, flag checks).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hpf_bringup.sweep import ForecastErrorSigmas, RunResult, run_seed, summarize_sweep
from ros_harness import ros_env, sourced_env, unique_domain

SEED = 11
RUNS = 3
#: 10 s of flight: the gust field and the bias already move the vehicles metres apart
SWEEP_ARGS = ("--scenario", "ccw_vortex", "--time-limit", "10", "--no-figures", "--wall-timeout", "120",
              "--seed", str(SEED))


def _command(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "hpf_bringup.mission", *SWEEP_ARGS, "--out", str(out), *args]


def _flight(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in ("ros_domain", "wall_s", "out_dir", "command")}


@pytest.fixture(scope="module")
def sweeps(colcon_install: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict]]:
    """The local sweep and, at the same time (5 missions on the cores: the lockstep under load), the Dask one."""
    distributed = pytest.importorskip("distributed")
    with unique_domain() as domain:  # the sweeps' own processes join no domain; their runs take their own
        env = sourced_env(colcon_install, ros_env(domain))
    local_out, dask_out = tmp_path_factory.mktemp("sweep-local"), tmp_path_factory.mktemp("sweep-dask")
    with open(local_out / "sweep.log", "w+") as log:
        local = subprocess.Popen(_command(local_out, "--sweep", str(RUNS), "--jobs", "2"), env=env, stdout=log,
                                 stderr=subprocess.STDOUT, text=True)
        try:
            # workers with the sourced environment: the runs they start resolve the install as the local ones do
            with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                          dashboard_address=None, env=env) as cluster:
                address = cluster.scheduler_address
                proc = subprocess.run(_command(dask_out, "--sweep", "2", "--scheduler", address), env=env,
                                      capture_output=True, text=True, timeout=240)
        finally:
            local.wait(240)
        log.seek(0)
        assert local.returncode == 0, log.read()[-3000:]
    assert proc.returncode == 0, proc.stderr[-3000:]
    dask_doc = json.loads((dask_out / "sweep.json").read_text())
    assert dask_doc["config"]["scheduler"] == address
    return {"local": (local_out, json.loads((local_out / "sweep.json").read_text())), "dask": (dask_out, dask_doc)}


@pytest.mark.dds
@pytest.mark.slow
def test_local_sweep_writes_one_row_a_run_and_each_seed_flies_its_own_flight(sweeps: dict) -> None:
    out, doc = sweeps["local"]
    runs = doc["runs"]
    assert [r["seed"] for r in runs] == [run_seed(SEED, k) for k in range(RUNS)]
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["seed"]) for r in rows] == [r["seed"] for r in runs]
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len({r["ros_domain"] for r in runs}) >= 2  # two at a time: never on one domain
    for k, r in enumerate(runs):
        assert "time limit" in r["outcome"], r
        assert r["flown_time_s"] == pytest.approx(10.0, abs=0.1)
        assert r["min_clearance_m"] > 0.0
        scenario = (out / f"run_{k:03d}" / "ccw_vortex.yaml").read_text()
        assert f"forecast_error_seed: {r['seed']}\n" in scenario  # the run's own truth, flown again from this file
        assert float(rows[k]["path_length_m"]) == r["path_length_m"]
    # another seed, another truth: the flights differ (10 s at 15 m/s: ~150 m, apart by metres)
    assert len({round(r["path_length_m"], 3) for r in runs}) == RUNS
    assert len({round(r["min_clearance_m"], 3) for r in runs}) == RUNS
    agg = doc["aggregate"]
    assert agg["runs"] == RUNS and agg["reached"] == 0 and agg["success_rate"] == 0.0
    assert agg["arrival_median_s"] is None
    assert agg["worst_clearance_m"] == min(r["min_clearance_m"] for r in runs)


@pytest.mark.dds
@pytest.mark.slow
def test_dask_cluster_flies_the_same_runs_seed_for_seed(sweeps: dict) -> None:
    from hpf_bringup.ros_report import odometry_track

    (local_out, local), (dask_out, dask) = sweeps["local"], sweeps["dask"]
    assert [_flight(r) for r in dask["runs"]] == [_flight(r) for r in local["runs"][:2]]
    for k in range(2):
        a, b = odometry_track(local_out / f"run_{k:03d}" / "bag"), odometry_track(dask_out / f"run_{k:03d}" / "bag")
        n = min(len(a), len(b))  # the recorder may catch a few samples more of one run after its end
        assert n > 450, n
        np.testing.assert_allclose(a[:n], b[:n], rtol=0.0, atol=1e-9)


def test_run_seeds_are_fixed_distinct_and_valid_simulator_seeds() -> None:
    seeds = [run_seed(SEED, k) for k in range(64)]
    assert seeds == [run_seed(SEED, k) for k in range(64)]
    assert len(set(seeds)) == 64 and len(set(seeds) & {run_seed(SEED + 1, k) for k in range(64)}) == 0
    assert all(0 <= s < 2**31 for s in seeds)


def test_runs_go_jobs_at_a_time_and_come_back_in_run_order(tmp_path: Path) -> None:
    import threading
    import time

    from hpf_bringup.sweep import SweepConfig, run_sweep

    lock, running, peak = threading.Lock(), [0], [0]

    def fly(spec):  # a stand-in for the mission: later runs finish first
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.05 * (6 - spec.index))
        with lock:
            running[0] -= 1
        return _result(spec.index, True, 100.0 + spec.seed % 7, 30.0)

    results = run_sweep(SweepConfig("ccw_vortex", 6, tmp_path, seed=SEED, jobs=3), fly=fly)
    assert [r.index for r in results] == list(range(6))
    assert peak[0] == 3


def _result(k: int, reached: bool, arrival: float | None, clearance: float | None, outcome: str = "") -> RunResult:
    return RunResult(k, 100 + k, outcome or ("reached" if reached else "time limit"), reached, arrival, clearance,
                     1.0, 1.0, 0 if reached else 1, 1, 1.0, "", ForecastErrorSigmas())


@pytest.mark.parametrize(("results", "expected"), [
    pytest.param([_result(k, True, 100.0 + k, 40.0 - k) for k in range(21)],
                 {"success_rate": 1.0, "arrival_median_s": 110.0, "arrival_p5_s": 101.0, "arrival_p95_s": 119.0,
                  "worst_clearance_m": 20.0, "worst_clearance_run": 20, "worst_clearance_seed": 120}, id="all-reached"),
    pytest.param([_result(0, True, 90.0, 35.0), _result(1, False, None, 12.5), _result(2, False, None, None, "error")],
                 {"success_rate": 1 / 3, "arrival_median_s": 90.0, "arrival_p95_s": 90.0, "worst_clearance_m": 12.5,
                  "worst_clearance_run": 1, "errors": 1}, id="one-reached-one-short-one-error"),
    pytest.param([_result(0, False, None, 30.0)],
                 {"success_rate": 0.0, "arrival_median_s": None, "arrival_p5_s": None, "worst_clearance_m": 30.0},
                 id="none-reached"),
])
def test_aggregate_is_the_rate_the_arrival_percentiles_and_the_worst_clearance(results: list, expected: dict) -> None:
    got = summarize_sweep(results)
    for key, value in expected.items():
        assert getattr(got, key) == (pytest.approx(value) if isinstance(value, float) else value), key


@pytest.mark.parametrize(("args", "message"), [
    (["--seed", "3"], "--seed needs --sweep N"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler needs --sweep N"),
    (["--sweep", "0"], "--sweep must be at least 1"),
    (["--sweep", "2", "--jobs", "0"], "--jobs must be at least 1"),
    (["--sweep", "2", "--forecast-error-direction-rad", "4"], "--forecast-error-direction-rad must lie in [0, 3.2]"),
    (["--sweep", "2", "--attach"], "not with --attach or --mavlink"),
])
def test_bad_sweep_flags_exit_2_with_one_line(args: list[str], message: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from hpf_bringup.mission import main

    assert main([*args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not list(tmp_path.iterdir())  # nothing flown

