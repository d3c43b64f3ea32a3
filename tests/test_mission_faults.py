"""Faults in flight: real SIGKILLs of real node processes in an `hpf-mission --processes` run, over real DDS.

One `ccw_vortex` mission, free-running (`--no-lockstep`, the mode of hardware and real time: in the lockstep the
simulated vehicle waits for the planner and flies nothing on a dead one's guidance, and the controller waits
`lockstep_planner_timeout_s`, 3 s, before it calls a silent planner lost), each node a process of the colcon
install. At 20 s of sim time the
planner process is SIGKILLed; once the respawned planner's guidance is in, the controller process is SIGKILLed.
Asserted, from the nodes' own log lines (ROS log stamps are wall time) and the summary:

- the controller goes to its failsafe loiter within 1 s of the planner's death (its heartbeat, not DDS's ~20 s);
- the respawned planner gets the goal back from hpf-mission and publishes guidance (the time is in the summary);
- the simulator's own failsafe takes the vehicle within command_timeout_s (1 s) plus scheduling of the
  controller's death, and hands it back to the respawned controller;
- the mission still reaches its goal, inside the map and clear of the obstacles, and summary.json lists both
  restarts.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
from ros_harness import ros_env, sourced_env

pytestmark = [pytest.mark.dds, pytest.mark.slow]

_STAMP = re.compile(r"\[(\d+\.\d+)\] \[(\w+)\]: (.*)")


def _log_lines(path: Path, pattern: str) -> list[tuple[float, str]]:
    """(wall stamp, text) of the ROS log lines in ``path`` whose text contains ``pattern``."""
    out = []
    for line in path.read_text(errors="replace").splitlines():
        m = _STAMP.search(line)
        if m and pattern in m.group(3):
            out.append((float(m.group(1)), m.group(3)))
    return out


def test_planner_and_controller_sigkilled_in_flight_recover_and_reach(colcon_install: Path, ros_domain: int,
                                                                       tmp_path: Path) -> None:
    out = tmp_path / "faults"
    env = sourced_env(colcon_install, ros_env(ros_domain))
    proc = subprocess.Popen(["hpf-mission", "--processes", "--no-lockstep", "--scenario", "ccw_vortex", "--no-figures",
                             "--out",
                             str(out), "--wall-timeout", "300"], env=env, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    pids: dict[str, int] = {}
    kills: dict[str, float] = {}
    lines: list[str] = []
    deadline = time.monotonic() + 360
    try:
        for line in proc.stderr:
            lines.append(line)
            assert time.monotonic() < deadline, "".join(lines[-30:])
            m = re.search(r"started \S+/(\S+) as process (\d+)", line)
            if m:
                pids[m.group(1)] = int(m.group(2))
            m = re.search(r"sim t=\s*([\d.]+) s", line)
            sim_t = float(m.group(1)) if m else None
            if sim_t is not None and sim_t > 20.0 and "planner_node" not in kills:
                kills["planner_node"] = time.time()
                os.kill(pids["planner_node"], signal.SIGKILL)
            if "guidance from the restarted planner" in line and "controller_node" not in kills:
                kills["controller_node"] = time.time()
                os.kill(pids["controller_node"], signal.SIGKILL)
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(lines)
    assert set(kills) == {"planner_node", "controller_node"}, text[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "reached", text[-3000:]
    assert [r["node"] for r in summary["node_restarts"]] == ["planner_node", "controller_node"]
    assert all(r["exit_code"] == -signal.SIGKILL for r in summary["node_restarts"])
    # the planner's death: the controller's failsafe within 1 s (PX4's COM_OF_LOSS_T)
    lost = [t for t, _ in _log_lines(out / "controller_node.log", "failsafe loiter: planner lost")
            if t >= kills["planner_node"]]
    assert lost, (out / "controller_node.log").read_text()[-2000:]
    detect_planner = lost[0] - kills["planner_node"]
    assert 0.0 < detect_planner <= 1.0, detect_planner
    restart = summary["planner_restarts"]
    assert len(restart) == 1 and restart[0]["to_guidance_s"] is not None and restart[0]["to_guidance_s"] < 30.0
    # the controller's death: the vehicle's own failsafe (command_timeout_s 1 s), then the respawned controller
    taken = [t for t, _ in _log_lines(out / "simulator_node.log", "failsafe loiter, radius")
             if t >= kills["controller_node"]]
    back = [t for t, _ in _log_lines(out / "simulator_node.log", "failsafe loiter ended")
            if t >= kills["controller_node"]]
    assert taken and back, (out / "simulator_node.log").read_text()[-2000:]
    detect_controller = taken[0] - kills["controller_node"]
    assert 1.0 <= detect_controller <= 2.0, detect_controller
    # safe all along: inside the map (1 km square), clear of obstacles, controls in bounds
    assert summary["min_clearance_m"] >= 10.0, summary["min_clearance_m"]
    assert summary["all_controls_within_bounds"]
    from hpf_bringup.ros_report import odometry_track

    track = odometry_track(out / "bag")
    assert track[:, 1:3].min() >= 0.0 and track[:, 1:3].max() <= 1000.0
    print(f"planner SIGKILL -> controller failsafe {detect_planner:.2f} s; planner back -> guidance "
          f"{restart[0]['to_guidance_s']:.1f} s; controller SIGKILL -> vehicle failsafe {detect_controller:.2f} s, "
          f"-> commands again {back[0] - kills['controller_node']:.2f} s; reached at "
          f"{summary['time_to_target_s']:.1f} s, "
          f"min clearance {summary['min_clearance_m']:.1f} m")
