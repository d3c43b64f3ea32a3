"""Running a mission on ROS 2: the nodes, the executor or the processes, the bag, the report."""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .executables import resolve_executable
from .report import MissionRecord, output_paths
from .scenario import MAVLINK_NODE, Scenario, ScenarioError

__all__ = ["MANAGED_NODES", "check_inputs", "run_mission", "node_class"]

_LOG = logging.getLogger("hpf_mission")


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def check_inputs(scenario: Scenario) -> None:
    """Check every parameter name, load the map and the forecast once: a bad file fails here with one line.

    Raises ``ValueError`` (a :class:`~hpf_bringup.scenario.ScenarioError` for a key no node declares: rclpy
    would ignore it and the node fly on its default).
    """
    from drift_forecast.maps import load_map_yaml
    from drift_forecast.sources import load_drift

    from .parameter_names import parameter_name_errors

    problems = parameter_name_errors(scenario.parameters)
    if problems:
        raise ScenarioError(f"scenario {scenario.name}: " + "; ".join(problems))

    mp = scenario.node_parameters("map_node")
    yaml_file = mp.get("yaml_filename")
    three_d = int(scenario.node_parameters("planner_node").get("dimensions", 2)) == 3
    if three_d:
        _check_inputs_3d(scenario, mp.get("terrain_filename"))
        return
    if not yaml_file:
        raise ValueError(f"scenario {scenario.path}: map_node.yaml_filename is not set")
    occ = load_map_yaml(yaml_file)
    fp = scenario.node_parameters("forecast_node")
    sources = fp.get("source") or []
    if isinstance(sources, str):
        sources = [sources]
    if not sources:
        raise ValueError(f"scenario {scenario.path}: forecast_node.source is empty")
    for spec in sources:
        if str(spec).startswith("bag:"):
            path = Path(str(spec)[4:])
            if not path.exists():
                raise ValueError(f"forecast bag {path} does not exist")
            continue
        load_drift(str(spec), occ.grid)
    goal = scenario.mission.get("goal")
    if not (isinstance(goal, list | tuple) and len(goal) >= 2):
        raise ValueError(f"scenario {scenario.path}: hpf_mission.goal must be [x, y], got {goal!r}")
    from hpf_common.workspace import Workspace

    ws = Workspace.from_occupancy(occ.grid, occ.data)
    ws.require_free("goal", (float(goal[0]), float(goal[1])))
    sp = scenario.node_parameters("simulator_node")
    if "start_x_m" in sp and "start_y_m" in sp:
        ws.require_free("start", (float(sp["start_x_m"]), float(sp["start_y_m"])))


def _check_inputs_3d(scenario: Scenario, terrain_file: str | None) -> None:
    """:func:`check_inputs` of a 3-D scenario (``planner_node dimensions`` 3).

    The terrain loads, the forecast loads on its voxels, the goal and the start (x, y, z) lie in free voxels.
    """
    from drift_forecast.sources import load_drift
    from drift_forecast.terrain import load_terrain
    from hpf_common.workspace import Workspace

    if not terrain_file:
        raise ValueError(f"scenario {scenario.path}: planner_node.dimensions 3 needs map_node.terrain_filename")
    vm = load_terrain(terrain_file)
    sources = scenario.node_parameters("forecast_node").get("source") or []
    for spec in [sources] if isinstance(sources, str) else sources:
        if not str(spec).startswith("bag:"):
            load_drift(str(spec), vm.grid)
    goal = scenario.mission.get("goal")
    if not (isinstance(goal, list | tuple) and len(goal) == 3):
        raise ValueError(f"scenario {scenario.path}: hpf_mission.goal must be [x, y, z] in 3-D, got {goal!r}")
    ws = Workspace(vm.grid, vm.occupied)
    ws.require_free("goal", [float(g) for g in goal])
    sp = scenario.node_parameters("simulator_node")
    if "start_x_m" in sp and "start_y_m" in sp:
        ws.require_free("start", (float(sp["start_x_m"]), float(sp["start_y_m"]), float(sp.get("start_z_m", 50.0))))


#: The nodes hpf-mission drives through their lifecycle (``autostart: false``; ros_lifecycle).
MANAGED_NODES = ("map_node", "forecast_node", "planner_node", "controller_node", "simulator_node",
                 "mavlink_bridge_node")
#: The take-off heading is the planned path's direction to its first point this far from the start, m.
TAKE_OFF_AHEAD_M = 15.0
#: Wall seconds the take-off waits for a plan made with every input once a plan is ready.
UP_TO_DATE_WAIT_S = 10.0
#: ``--processes``: wall seconds before a node that exited is started again (launch's respawn_delay) ...
RESPAWN_DELAY_S = 1.0
#: ... and how many times per node.
MAX_RESTARTS = 3


def take_off_plan(record: MissionRecord, require_up_to_date: bool = True) -> np.ndarray | None:
    """The path of the first plan made after the first drift template arrived (not without wind), or None.

    Waits for the planner's "plan ready" status: planner_node publishes it after the plan's guidance (the
    launch guidance, pursuing the path near the start) and the path, so the vehicle takes off on the
    guidance that leads along the path, not on the early bare field (which goes out before the stitching).
    """
    from hpf_planner.codec import path_from_msg

    templates = record.all("/drift/templates")
    if not templates:
        return None
    first_template_t = templates[0][0]
    statuses = record.all("/hpf/status")
    ready = [t for t, msg in statuses if t >= first_template_t
             and any(st.message.startswith("plan ready") for st in msg.status)]
    if not ready:
        return None
    # the plan made with every input the planner has, and nothing more being planned: an earlier plan that came
    # out after the forecast (requested before it) must not set the take-off heading
    if require_up_to_date:
        from hpf_planner.codec import status_from_msg

        values = status_from_msg(statuses[-1][1])[2] if statuses else {}
        stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in templates}
        if values.get("plan_up_to_date") != "True" or values.get("templates_received") != str(len(stamps)):
            return None
    paths = [msg for t, msg in record.all("/hpf/path") if t >= first_template_t]
    if not paths:
        return None
    points, _ = path_from_msg(paths[-1])
    pts = np.asarray(points, dtype=np.float64)
    return pts if pts.ndim == 2 and pts.shape[0] >= 2 else None


def _yaml_value(value: Any) -> str:
    """A bool, int or float as a ROS 2 parameter-file value (an int stays an int: rclpy types them strictly)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(int(value)) if isinstance(value, int) else repr(float(value))


def take_off_heading(path: np.ndarray) -> float:
    """ENU heading (rad) from the path's start to its first point ``TAKE_OFF_AHEAD_M`` away (or its end)."""
    xy = np.asarray(path, dtype=np.float64)[:, :2]
    far = np.flatnonzero(np.linalg.norm(xy - xy[0], axis=1) >= TAKE_OFF_AHEAD_M)
    ahead = xy[far[0]] if far.size else xy[-1]
    return math.atan2(float(ahead[1] - xy[0, 1]), float(ahead[0] - xy[0, 0]))


def node_class(package: str, executable: str) -> type:
    """The rclpy Node subclass that ``<package>.<executable>`` defines (for in-process runs)."""
    from rclpy.node import Node

    module = importlib.import_module(f"{package}.{executable}")
    classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if issubclass(c, Node) and c is not Node and c.__module__ == module.__name__]
    if len(classes) != 1:
        raise LookupError(f"{package}.{executable} defines {len(classes)} Node classes, expected one")
    return classes[0]


def run_mission(scenario: Scenario, out_dir: Path, *, processes: bool = False, attach: bool = False,
                mavlink: bool = False, record_bag: bool = True, figures: bool = True,
                wall_timeout_s: float = 900.0, nodes: tuple = (), lockstep: bool = False,
                respawn: bool = True) -> dict[str, Any]:
    """Run the scenario; returns the summary (also written to ``out_dir/summary.json``).

    With ``processes`` and ``respawn``, a node process that exits is started again after ``RESPAWN_DELAY_S``, at
    most ``MAX_RESTARTS`` times per node (launch's ``respawn``); the simulator is the vehicle and is never restarted
    (its exit ends the mission). ``summary["node_restarts"]`` lists the restarts.
    """
    import rclpy
    from hpf_common.ros.node import close_executor, spin_once
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from .mission_node import MissionSupervisor, SupervisorConfig
    from .ros_report import decode_record, write_report

    paths = output_paths(out_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    run_nodes = list(nodes) + ([MAVLINK_NODE] if mavlink else [])
    # managed nodes wait for this mission's lifecycle manager (attached nodes are the user's: left as they are)
    managed = [] if attach else [n for n in run_nodes if n[1] in MANAGED_NODES]
    if managed:
        scenario = scenario.with_overrides({n[2]: {"autostart": False} for n in managed})
    params_file = scenario.write_params_file(paths["params"])
    mission = scenario.mission
    planner = scenario.node_parameters("planner_node")
    target_radius = float(mission.get("target_radius_m", planner.get("target_radius_m", 25.0)))
    cfg = SupervisorConfig(
        goal_xy=(float(mission["goal"][0]), float(mission["goal"][1])),
        goal_z=float(mission["goal"][2]) if len(mission["goal"]) > 2 else 0.0,
        target_radius_m=target_radius,
        time_limit_s=float(mission.get("time_limit_s", 600.0)),
    )
    along_plan = bool(mission.get("take_off_along_plan", True))
    _say(f"[mission] scenario {scenario.name}: {scenario.description}")
    _say(f"[mission] parameters: {params_file}; output: {out_dir}")

    recorder = None
    write = None
    if record_bag:
        import shutil
        import threading

        from drift_forecast.bags import BagQos, BagRecorder
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

        if paths["bag"].exists():
            shutil.rmtree(paths["bag"])
        recorder = BagRecorder(paths["bag"], storage="mcap").open()
        lock = threading.Lock()

        def write(topic: str, type_name: str, data: bytes, stamp_ns: int, qos: Any) -> None:
            bq = BagQos(reliable=qos.reliability == ReliabilityPolicy.RELIABLE,
                        transient_local=qos.durability == DurabilityPolicy.TRANSIENT_LOCAL, depth=max(1, qos.depth))
            with lock:
                recorder.write(topic, type_name, data, max(0, stamp_ns), bq)

    rclpy.init(args=["hpf-mission", "--ros-args", "--params-file", str(params_file)])
    record = MissionRecord()
    procs: list[subprocess.Popen] = []
    specs: dict[int, tuple] = {}  # pid -> the start() arguments, for a respawn
    logs: set[str] = set()
    restarts: list[dict[str, Any]] = []
    due: list[tuple[float, tuple]] = []  # (wall time, start() arguments) of respawns waiting for their delay
    in_process: list = []
    if lockstep:  # many small messages: rclpy's events executor (measured: 1.5x -> 10x real time in one process)
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    else:
        executor = MultiThreadedExecutor(num_threads=max(4, len(run_nodes) + 1))
    supervisor = MissionSupervisor(cfg, record, write=write, log=_say,
                                   parameter_overrides=[Parameter("use_sim_time", value=True)])
    executor.add_node(supervisor)
    from .ros_lifecycle import LifecycleManager

    manager = LifecycleManager(supervisor, _say)
    if any(n[1] == "planner_node" for n in managed):
        supervisor.planner_ready = lambda: manager.states.get("planner_node") == "active"
    t_launch = time.monotonic()
    t0 = time.monotonic()
    try:
        def start(pkg: str, exe: str, name: str, overrides: dict[str, Any] | None = None) -> None:
            overrides = overrides or {}
            if processes:
                argv = [resolve_executable(pkg, exe), "--ros-args", "--params-file", str(params_file)]
                if overrides:  # a later file wins for the same node; `-p` (scope /**) would lose to the node's own key
                    extra = out_dir / f"{name}.overrides.yaml"
                    extra.write_text(f"{exe}:\n  ros__parameters:\n"
                                     + "".join(f"    {k}: {_yaml_value(v)}\n" for k, v in overrides.items()))
                    argv += ["--params-file", str(extra)]
                log = open(out_dir / f"{name}.log", "a" if name in logs else "w")  # a respawn appends
                logs.add(name)
                procs.append(subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
                specs[procs[-1].pid] = (pkg, exe, name, overrides)
                _say(f"[mission] started {pkg}/{exe} as process {procs[-1].pid}")
            else:
                cls = node_class(pkg, exe)
                node = cls(parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()]) if overrides \
                    else cls()
                in_process.append(node)
                executor.add_node(node)
                _say(f"[mission] started {pkg}/{exe} in process")

        # Phase 1: every node starts; map, forecast, planner and controller are configured and activated in that
        # order (the lifecycle manager); the planner plans from the vehicle's take-off pose and the controller
        # receives the (latched) guidance. The simulator waits, unconfigured.
        # Phase 2, once the plan is on the wire: the vehicle takes off: the simulator gets its take-off parameters
        # (heading along the plan, the launcher hold) and is configured and activated (the bridge started).
        airborne = [n for n in run_nodes if n[1] in ("simulator_node", "mavlink_bridge_node")]
        ground = [n for n in run_nodes if n not in airborne]
        if not attach:
            for node_spec in ground + [n for n in airborne if n in managed]:
                start(*node_spec)
            for node_spec in ground:
                if node_spec in managed:
                    manager.queue(node_spec[2], "configure", "activate")
        _say("[mission] waiting for the map, the forecast and the plan")
        launched = attach
        first_ready: float | None = None

        def airborne_now() -> None:
            nonlocal t_launch
            t_launch = time.monotonic()

        while supervisor.outcome is None:
            spin_once(executor, 0.05)
            manager.poll()
            if manager.failed is not None:
                supervisor.outcome = manager.failed
                break
            if not launched and first_ready is None and take_off_plan(record, require_up_to_date=False) is not None:
                first_ready = time.monotonic()
            # the final plan; after UP_TO_DATE_WAIT_S of a plan that never says it is up to date, that one
            late = first_ready is not None and time.monotonic() - first_ready > UP_TO_DATE_WAIT_S
            plan = None if launched else take_off_plan(record, require_up_to_date=not late)
            if plan is not None:
                # no unguided flight while the controller connects, and no take-off before every odometry
                # subscriber (planner, controller, bridge, this supervisor's recorder) is matched: nothing of the
                # flight goes unrecorded
                odom_readers = 1 + sum(n[1] in ("planner_node", "controller_node", "mavlink_bridge_node")
                                       for n in run_nodes)
                # ... and no take-off before the simulator has the forecast's wind (the latched templates the
                # mission has seen: a simulator in calm air while the controller compensates the forecast climbs)
                stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in record.all("/drift/templates")}
                overrides = {"hold_until_command": True, "launch_min_subscribers": odom_readers,
                             "launch_min_templates": len(stamps)}
                if along_plan:  # take off along the plan, not across the fan of field lines at its start
                    overrides["start_heading_rad"] = round(take_off_heading(plan), 4)
                    _say("[mission] plan received: starting the vehicle, heading "
                         f"{overrides['start_heading_rad']:.2f} rad along the plan")
                else:
                    _say("[mission] plan received: starting the vehicle")
                for node_spec in airborne:
                    if node_spec in managed:
                        steps: list = [("set_parameters", overrides)] if node_spec[1] == "simulator_node" else []
                        manager.queue(node_spec[2], *steps, "configure", "activate", on_done=airborne_now)
                    else:
                        start(*node_spec, overrides if node_spec[1] == "simulator_node" else None)
                        airborne_now()
                launched = True
            if time.monotonic() - t0 > wall_timeout_s:
                supervisor.outcome = f"wall timeout: {wall_timeout_s:.0f} s"
            for p in list(procs):
                if p.poll() is None:
                    continue
                spec = specs[p.pid]
                done = sum(r["node"] == spec[1] for r in restarts)
                if not respawn or spec[1] == "simulator_node" or done >= MAX_RESTARTS:
                    why = ("" if not respawn else " (the vehicle: not restarted)" if spec[1] == "simulator_node"
                           else f" ({MAX_RESTARTS} restarts already)")
                    supervisor.outcome = f"node process {p.args[0]} exited with {p.returncode}{why}"
                    break
                procs.remove(p)
                restarts.append({"node": spec[1], "exit_code": p.returncode, "wall_s": time.monotonic() - t0,
                                 "sim_time_s": supervisor.get_clock().now().nanoseconds * 1e-9})
                _say(f"[mission] {spec[1]} exited with {p.returncode}: restarting it in {RESPAWN_DELAY_S:g} s "
                     f"({done + 1} of {MAX_RESTARTS})")
                due.append((time.monotonic() + RESPAWN_DELAY_S, spec))
            for item in [d for d in due if d[0] <= time.monotonic()]:
                due.remove(item)
                start(*item[1])
                if any(item[1][2] == n[2] for n in managed):  # a managed node comes back unconfigured
                    manager.queue(item[1][2], "configure", "activate")
    except (KeyboardInterrupt, ExternalShutdownException):
        supervisor.outcome = supervisor.outcome or "interrupted"
        raise
    finally:
        outcome = supervisor.outcome or "stopped"
        t_outcome = time.monotonic()
        _say(f"[mission] outcome: {outcome} after {t_outcome - t0:.1f} s wall")
        # Nav2's order at the end: the vehicle side first, then the ground side (best effort: a dead node is skipped)
        manager.wind_down([n[2] for n in reversed(managed)], lambda t: spin_once(executor, t))
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        topics = supervisor.topics
        # the executor stops first (its callbacks in flight end on live nodes), then the nodes go: the other order
        # leaves "exception was never retrieved: cannot use Destroyable" at exit
        close_executor(executor, [*in_process, supervisor])
        rclpy.try_shutdown()
        if recorder is not None:
            recorder.close()
    data = decode_record(record, scenario, outcome)
    summary = write_report(data, scenario, out_dir, draw=figures)
    summary["wall_seconds"] = time.monotonic() - t0
    # from the vehicle's start (simulator launched) to the outcome: the flight's own wall time, the take-off plan
    # excluded (re-plans in flight included; planner_solve_seconds has them)
    summary["flight_wall_seconds"] = t_outcome - t_launch
    if summary.get("flown_time_s") and summary["flight_wall_seconds"] > 0:
        summary["sim_seconds_per_wall_second"] = summary["flown_time_s"] / summary["flight_wall_seconds"]
    summary["node_restarts"] = restarts
    summary["lifecycle_transitions"] = manager.log
    summary["planner_restarts"] = supervisor.planner_restarts
    summary["recorded_topics"] = {t: {"type": ty, "count": record.counts().get(t, 0)} for t, ty in topics.items()}
    summary["bag"] = str(paths["bag"]) if recorder is not None else None
    paths["summary"].write_text(json.dumps(_jsonable(summary), indent=2))
    _say(f"[mission] summary: {paths['summary']}")
    return summary


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


