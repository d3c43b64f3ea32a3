"""Two hosts over real DDS: the planner side and the vehicle side in network namespaces joined by a veth pair.

Host ``a`` (the ground station) runs map_node, forecast_node and planner_node; host ``b`` (the vehicle) runs
controller_node and simulator_node, the mission supervisor (``hpf-mission --attach``: goal, record, summary)
and a probe that stamps what the vehicle side sees on the steady clock (``time.monotonic``, the same in every
namespace). Discovery crosses by multicast, data by unicast UDP; within a host the default transports (shared
memory), as deployed (tests/netns.py). The link is cut by setting host ``a``'s veth down: ``b``'s end loses
carrier, as when a cable or a radio link goes.

The first test proves the link carries DDS and that a cut stops it; the second flies a mission across it and
cuts it in flight. Both skip, naming the reason, where network namespaces cannot be made (not root, no
iproute2, a container that refuses ``ip netns add``).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from netns import HostPair, cross_host_env, namespaces_unavailable, two_hosts
from ros_harness import REPO, VENV_BIN, NodeProcess, wait_for

pytestmark = [pytest.mark.dds, pytest.mark.slow]

#: Wall seconds the link stays down (the issue: 3 s).
CUT_S = 3.0
#: A datagram already in the receiver's socket when the link goes down may still be read this long after, s.
IN_FLIGHT_S = 0.2
#: The failsafe bound of the issue: the vehicle loiters within this many wall seconds of the cut.
FAILSAFE_WITHIN_S = 1.0
#: Longest wall gap in the vehicle side's odometry (host b) across the cut, s: 0.3-0.45 s seen on 2 busy cores; the
#: controller's timeout_s of 1.5 s of sim time is 0.5 s of wall time at the scenario's real_time_factor 3.
ODOM_GAP_S = 1.0
#: After the link's return the controller follows the planner again within this many wall seconds (its heartbeat
#: is back within a beat; DDS resends what the cut lost).
RESUME_WITHIN_S = 5.0
#: Controller modes that follow the planner's guidance.
FOLLOWING = ("tracking", "hold")
#: Sim seconds after take-off at which the link is cut (in cruise, the take-off transient over).
CUT_AFTER_TAKE_OFF_S = 15.0
#: Shortest scenario that turns round obstacles on its way (ccw_vortex: about 100 s of sim time, 3x real time).
SCENARIO = "ccw_vortex"

_TALKER = """
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("cross_host_talker")
pub = node.create_publisher(String, "cross_host_chatter", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
seq = 0
def send():
    global seq
    pub.publish(String(data=str(seq)))
    print(json.dumps({"t": time.monotonic(), "seq": seq}), flush=True)
    seq += 1
node.create_timer(0.05, send)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""

_LISTENER = """
import json, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("cross_host_listener")
def on_msg(msg):
    print(json.dumps({"t": time.monotonic(), "seq": int(msg.data)}), flush=True)
node.create_subscription(String, "cross_host_chatter", on_msg,
                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""

# The vehicle side's view, one JSON line per event stamped with time.monotonic(): every controller status, the
# odometry (at most every 0.05 s of wall time), each planner heartbeat (hpf/heartbeat) and, once, the take-off
# plan by hpf-mission's own rule (ros_mission.take_off_plan and take_off_heading, with its UP_TO_DATE_WAIT_S).
_PROBE = """
import json, time
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from hpf_bringup.report import MissionRecord
from hpf_bringup.ros_mission import UP_TO_DATE_WAIT_S, take_off_heading, take_off_plan
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

def say(**kw):
    kw["t"] = time.monotonic()
    print(json.dumps(kw), flush=True)

rclpy.init()
node = rclpy.create_node("cross_host_probe")
record = MissionRecord()
reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
latched = QoSProfile(depth=32, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
state = {"odom": -1.0, "ready": None, "planned": False}

def on_controller(msg):
    for st in msg.status:
        say(kind="controller", message=st.message, mode={kv.key: kv.value for kv in st.values}.get("mode", ""))

def on_odom(msg):
    if time.monotonic() - state["odom"] >= 0.05:
        state["odom"] = time.monotonic()
        p = msg.pose.pose.position
        say(kind="odom", stamp=msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, x=p.x, y=p.y, z=p.z)

def on_beat(msg):
    if msg.name == "planner_node":
        say(kind="beat")

def keep(topic, type_name):
    return lambda msg: record.add(topic, type_name, msg, time.monotonic())

def check_plan():
    if state["planned"]:
        return
    if state["ready"] is None and take_off_plan(record, require_up_to_date=False) is not None:
        state["ready"] = time.monotonic()
    late = state["ready"] is not None and time.monotonic() - state["ready"] > UP_TO_DATE_WAIT_S
    plan = take_off_plan(record, require_up_to_date=not late)
    if plan is not None:
        stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in record.all("/drift/templates")}
        state["planned"] = True
        say(kind="plan", heading=round(take_off_heading(plan), 4), templates=len(stamps))

node.create_subscription(DiagnosticArray, "uav/controller_status", on_controller, reliable)
node.create_subscription(Odometry, "uav/odom", on_odom, reliable)
node.create_subscription(DiagnosticStatus, "hpf/heartbeat", on_beat,
                         QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
node.create_subscription(PointCloud2, "drift/templates", keep("/drift/templates", "sensor_msgs/msg/PointCloud2"),
                         latched)
node.create_subscription(DiagnosticArray, "hpf/status", keep("/hpf/status", "diagnostic_msgs/msg/DiagnosticArray"),
                         reliable)
node.create_subscription(Path, "hpf/path", keep("/hpf/path", "nav_msgs/msg/Path"),
                         QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.TRANSIENT_LOCAL))
node.create_timer(0.1, check_plan, clock=Clock(clock_type=ClockType.STEADY_TIME))
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


@pytest.fixture
def hosts() -> Iterator[HostPair]:
    """Two namespaces joined by a veth pair (skips, naming the reason, where they cannot be made)."""
    reason = namespaces_unavailable()
    if reason is not None:
        pytest.skip(f"needs two network namespaces joined by a veth pair: {reason}")
    with two_hosts() as pair:
        yield pair


def _script(tmp_path: Path, name: str, source: str) -> list[str]:
    path = tmp_path / f"{name}.py"
    path.write_text(source)
    return [sys.executable, str(path)]


def _lines(proc: NodeProcess, kind: str | None = None) -> list[dict[str, Any]]:
    """The JSON events a probe printed (of ``kind``); other output (the logger's) is skipped."""
    out = []
    for line in proc.log_path.read_text(errors="replace").splitlines():  # output() needs the log still open
        if line.startswith("{"):
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line still being written
            if kind is None or event.get("kind") == kind:
                out.append(event)
    return out


def _stop(procs: list[NodeProcess]) -> None:
    for p in reversed(procs):
        p.stop(timeout_s=5.0)


@pytest.mark.parametrize("shared_memory", [True, False], ids=["default-transports", "udp-only"])
def test_dds_crosses_the_link_and_stops_while_it_is_cut(hosts: HostPair, ros_domain: int, tmp_path: Path,
                                                        shared_memory: bool) -> None:
    """A publisher on host a, a subscriber on host b: messages cross, none arrives while the link is down (no
    shared memory between the namespaces either), and new ones arrive again once it is back."""
    env = cross_host_env(ros_domain, shared_memory=shared_memory)
    procs = [hosts.a.start(_script(tmp_path, "talker", _TALKER), env, tmp_path, "talker")]
    procs.append(hosts.b.start(_script(tmp_path, "listener", _LISTENER), env, tmp_path, "listener"))
    talker, listener = procs
    try:
        wait_for(lambda: len(_lines(listener)) >= 5 or not all(p.alive() for p in procs), 30.0,
                 "the first messages from host a on host b")
        assert all(p.alive() for p in procs), talker.output()[-2000:] + listener.output()[-2000:]
        down = hosts.link_down()
        time.sleep(CUT_S)
        up = hosts.link_up()
        last_before_up = max(e["seq"] for e in _lines(talker) if e["t"] <= up.end)
        wait_for(lambda: any(e["seq"] > last_before_up for e in _lines(listener)) or not listener.alive(), 20.0,
                 "a message sent after the link came back")
    finally:
        _stop(procs)
    sent, got = _lines(talker), _lines(listener)
    assert any(down.end < e["t"] < up.start for e in sent), "the talker stopped publishing during the cut"
    # the link is down for sure from down.end to up.start
    during = [e for e in got if down.end + IN_FLIGHT_S < e["t"] < up.start]
    assert not during, f"{len(during)} messages crossed a cut link (shared memory or another path?): {during[:3]}"
    first_back = min(e["t"] for e in got if e["t"] > up.start)
    assert first_back - up.end < 5.0, f"first message {first_back - up.end:.2f} s after the link came back"


def test_mission_across_two_hosts_survives_a_link_cut(hosts: HostPair, ros_domain: int, tmp_path: Path,
                                                      record_property) -> None:
    """Fly ccw_vortex with the planner side on host a and the vehicle side on host b; cut the link for 3 s of
    wall time 15 s of sim time after take-off.

    Free-running, not lockstep (the default of ``hpf-mission --attach``, and the only meaningful mode for a
    cut): in the deterministic lockstep the simulator waits for the planner's acknowledgement of every step,
    so a cut link would just stop the clock and the vehicle with it. Free-running, the simulator's clock is its
    own (host b), paced at the scenario's real_time_factor 3 and held back only by the local controller
    (max_command_lag_s), so the vehicle flies on through the cut as a real one would, and must notice by itself
    that the planner is gone.

    Asserted (all checked in one run, reported together): the mission reaches its goal, never inside an obstacle
    cell, every control inside its bounds; the vehicle side never stalls across the cut (odometry on host b with
    no wall gap of ODOM_GAP_S: a publish() blocked on the unreachable host, tests/netns.py, stops the vehicle's
    own loop); the controller, following the plan when the link went, reports "failsafe
    loiter: ..." within 1 s of wall time of the cut (the issue's bound: DDS alone notices a lost participant only
    when its lease of about 20 s runs out, so this needs the planner's heartbeat, hpf/heartbeat); it does not
    follow the unreachable planner again before the link is back, and does within 5 s of its return. The
    measured times are printed and kept as junit properties (failsafe_after_cut_s, tracking_after_link_up_s).
    """
    from hpf_bringup.scenario import load_scenario

    t_start = time.monotonic()
    scenario = load_scenario(SCENARIO)
    params = scenario.write_params_file(tmp_path / "params.yaml")
    out = tmp_path / "mission"
    # the project's multi-host Fast DDS profile: UDP sends that never block (a cut link must not freeze publish())
    profile = REPO / "src" / "hpf_bringup" / "config" / "fastdds_multi_host.xml"
    env = cross_host_env(ros_domain, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile))
    ros_args = ["--ros-args", "--params-file", str(params)]
    procs: list[NodeProcess] = []

    def start(host, argv: list[str], name: str) -> NodeProcess:
        procs.append(host.start(argv, env, tmp_path, name))
        return procs[-1]

    def all_alive() -> bool:
        return all(p.alive() for p in procs if p is not mission)

    def logs() -> str:
        return "\n".join(f"--- {p.name}\n{p.log_path.read_text(errors='replace')[-1500:]}" for p in procs)

    try:
        for exe in ("map_node", "forecast_node", "planner_node"):
            start(hosts.a, [str(VENV_BIN / exe), *ros_args], exe)
        start(hosts.b, [str(VENV_BIN / "controller_node"), *ros_args], "controller_node")
        probe = start(hosts.b, _script(tmp_path, "probe", _PROBE), "probe")
        mission = start(hosts.b, [str(VENV_BIN / "hpf-mission"), "--attach", "--scenario", SCENARIO, "--out",
                                  str(out), "--no-bag", "--no-figures", "--wall-timeout", "240"], "hpf-mission")
        wait_for(lambda: bool(_lines(probe, "plan")) or not all_alive() or not mission.alive(), 90.0,
                 "the take-off plan on host b")
        assert all_alive() and mission.alive(), logs()
        plan = _lines(probe, "plan")[0]
        # as hpf-mission does for its own vehicle: on the launcher until the controller commands, every odometry
        # reader (planner, controller, supervisor, probe) is matched and the forecast's wind is in; along the plan
        overrides = {"hold_until_command": True, "launch_min_subscribers": 4,
                     "launch_min_templates": int(plan["templates"]), "start_heading_rad": float(plan["heading"])}
        extra = tmp_path / "simulator_node.overrides.yaml"
        extra.write_text(yaml.safe_dump({"simulator_node": {"ros__parameters": overrides}}))
        start(hosts.b, [str(VENV_BIN / "simulator_node"), *ros_args, "--params-file", str(extra)], "simulator_node")

        def take_off() -> dict[str, Any] | None:
            odom = _lines(probe, "odom")
            return next((e for e in odom if (e["x"] - odom[0]["x"]) ** 2 + (e["y"] - odom[0]["y"]) ** 2 > 1.0),
                        None)

        wait_for(lambda: take_off() is not None or not all_alive(), 30.0, "the take-off")
        assert all_alive(), logs()
        t_take_off = take_off()["stamp"]  # type: ignore[index]
        wait_for(lambda: _lines(probe, "odom")[-1]["stamp"] >= t_take_off + CUT_AFTER_TAKE_OFF_S or not all_alive(),
                 30.0, f"{CUT_AFTER_TAKE_OFF_S:g} s of flight")
        assert all_alive() and mission.alive(), logs()
        # timed conservatively: the failsafe from before the cut, the return from before the link came back
        t_cut = hosts.link_down().start
        time.sleep(CUT_S)
        t_up = hosts.link_up().start
        wait_for(lambda: not mission.alive() or not all_alive(), 120.0, "the mission's end")
        assert not mission.alive(), logs()
    finally:
        _stop(procs)
    wall_s = time.monotonic() - t_start
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    assert summary, f"no summary.json\n{logs()}"
    odom, statuses = _lines(probe, "odom"), _lines(probe, "controller")
    before = [s for s in statuses if s["t"] < t_cut]
    assert before and before[-1]["mode"] in FOLLOWING, f"not following the plan when the link was cut: {before[-1:]}"

    # the issue's properties, each checked (one run tells them all)
    failures = []
    if not (summary["reached"] is True and summary["outcome"] == "reached"
            and summary["final_distance_to_goal_m"] <= 25.0):
        failures.append(f"the flight did not reach its goal: {summary.get('outcome')}")
    if not summary["min_clearance_m"] > 0.0:
        failures.append(f"inside an obstacle cell (min clearance {summary['min_clearance_m']} m)")
    if summary["all_controls_within_bounds"] is not True:
        failures.append("a control outside its bounds")
    # the vehicle side flew on by itself while the link was down: its loop (simulator <-> controller, both on host
    # b) never stalled; a gap across the cut is a vehicle that stopped being flown or controlled
    across = [(b["t"] - a["t"], a) for a, b in zip(odom, odom[1:], strict=False) if b["t"] >= t_cut and a["t"] <= t_up]
    gap, at = max(across, key=lambda g: g[0]) if across else (float("inf"), {"t": t_cut})
    if not gap < ODOM_GAP_S:
        failures.append(f"the vehicle side stalled {gap:.2f} s of wall time {at['t'] - t_cut:.2f} s into the cut "
                        "(no odometry on host b)")
    failsafe = next((s for s in statuses if s["t"] >= t_cut and s["message"].startswith("failsafe loiter")), None)
    failsafe_s = None if failsafe is None else failsafe["t"] - t_cut
    if failsafe_s is None or failsafe_s > FAILSAFE_WITHIN_S:
        said = [f"{s['t'] - t_cut:.2f} s {s['message']}" for s in statuses if t_cut <= s["t"] <= t_up + 1.0][:3]
        failures.append(f"no failsafe within {FAILSAFE_WITHIN_S:g} s of the cut: "
                        f"{'none' if failsafe is None else f'the first {failsafe_s:.2f} s after it'} ({said})")
    resumed = lapse = None
    if failsafe is not None:
        lapse = next((s for s in statuses if failsafe["t"] < s["t"] < t_up and s["mode"] in FOLLOWING), None)
        resumed = next((s for s in statuses if s["t"] >= t_up and s["mode"] in FOLLOWING), None)
        if lapse is not None:
            failures.append(f"followed the unreachable planner again {lapse['t'] - t_cut:.2f} s into the cut "
                            f"({lapse['message']!r})")
        if resumed is None or resumed["t"] - t_up > RESUME_WITHIN_S:
            failures.append(f"not following the planner within {RESUME_WITHIN_S:g} s of the link's return")
    resume_s = None if resumed is None else resumed["t"] - t_up
    # when the planner's last beat before the cut reached host b: what the controller's loss timer starts from
    beats = [e["t"] - t_cut for e in _lines(probe, "beat") if e["t"] < t_up]
    last_beat_s = beats[-1] if beats else None
    for key, value in (("wall_s", wall_s), ("failsafe_after_cut_s", failsafe_s),
                       ("tracking_after_link_up_s", resume_s), ("largest_odometry_gap_s", gap),
                       ("last_planner_beat_after_cut_s", last_beat_s)):
        record_property(key, value)
    print(f"\ncross-host mission: {wall_s:.1f} s wall, {summary.get('outcome')}; failsafe "
          f"{'never' if failsafe_s is None else f'{failsafe_s:.2f} s'} after the cut (the last planner beat on host b "
          f"{'none' if last_beat_s is None else f'{last_beat_s:+.2f} s'}); following again "
          f"{'never' if resume_s is None else f'{resume_s:.2f} s'} after link-up; largest odometry gap {gap:.2f} s")
    assert not failures, "\n".join(failures)
