"""Deterministic lockstep: the same scenario gives the SAME flight, one process and --processes, idle and loaded.

Each run is `hpf-mission` (the lockstep is its default) over real DDS (its own domain, localhost discovery).
Asserted: the summaries' flight numbers are identical (wall-clock timings excluded: they are the machine's, not the
flight's), and the recorded trajectories (odometry, one sample per stamp) are equal to 1e-9 m, one of the
runs with a CPU hog beside it.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import subprocess
from pathlib import Path

import numpy as np
import pytest
from ros_harness import ros_env, sourced_env

pytestmark = [pytest.mark.dds, pytest.mark.slow]

SCENARIO = "ccw_vortex"
TIME_LIMIT_S = "15"  # 15 s of flight: past the launch region and 200 m into the vortex
#: summary keys that measure the machine, not the flight
WALL_KEYS = ("wall_seconds", "planner_solve_seconds", "figures", "bag", "recorded_topics")


def _hog(stop: mp.Event) -> None:  # type: ignore[valid-type]
    x = 0
    while not stop.is_set():  # type: ignore[attr-defined]
        for _ in range(10000):
            x = (x * 1103515245 + 12345) % 2147483648


def _run(install: Path, domain: int, out: Path, *args: str) -> dict:
    env = sourced_env(install, ros_env(domain))
    proc = subprocess.run(["hpf-mission", "--scenario", SCENARIO, "--time-limit", TIME_LIMIT_S,
                           "--no-figures", "--out", str(out), "--wall-timeout", "300", *args],
                          env=env, capture_output=True, text=True, timeout=420)
    summary = json.loads((out / "summary.json").read_text())
    assert "time limit" in summary["outcome"] or summary["outcome"] == "reached", proc.stderr[-3000:]
    return summary


def _trajectory(bag: Path) -> np.ndarray:
    from hpf_bringup.ros_report import odometry_track

    return odometry_track(bag)


def _flight_numbers(summary: dict) -> dict:
    out = {k: v for k, v in summary.items() if k not in WALL_KEYS and "seconds" not in k and "wall" not in k}
    # the same transitions, in the same order, each succeeded (their wall times differ)
    out["lifecycle_transitions"] = [{k: v for k, v in t.items() if k != "wall_s"}
                                    for t in summary["lifecycle_transitions"]]
    assert all(t["ok"] for t in out["lifecycle_transitions"]) and len(out["lifecycle_transitions"]) == 11
    return out


def _same(a: Path, b: Path) -> None:
    sa, sb = json.loads((a / "summary.json").read_text()), json.loads((b / "summary.json").read_text())
    assert _flight_numbers(sa) == _flight_numbers(sb)
    ta, tb = _trajectory(a / "bag"), _trajectory(b / "bag")
    n = min(len(ta), len(tb))  # the recorder may catch a few samples more of one run after its end
    assert n > 650, n  # 13+ s of 50 Hz odometry
    np.testing.assert_allclose(ta[:n], tb[:n], rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("processes", [False, True], ids=["one-process", "processes"])
def test_lockstep_gives_the_same_flight_idle_and_under_load(processes: bool, colcon_install: Path, ros_domain: int,
                                                            tmp_path: Path) -> None:
    extra = ("--processes",) if processes else ()
    first = _run(colcon_install, ros_domain, tmp_path / "idle", *extra)
    stop = mp.Event()
    hogs = [mp.Process(target=_hog, args=(stop,), daemon=True) for _ in range(2)]
    for h in hogs:
        h.start()
    try:
        _run(colcon_install, ros_domain, tmp_path / "loaded", *extra)
    finally:
        stop.set()
        for h in hogs:
            h.join(5)
    _same(tmp_path / "idle", tmp_path / "loaded")
    assert first["flown_time_s"] > 13.0
