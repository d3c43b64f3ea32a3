"""``hpf-mission``: fly a scenario end to end with every node, then write the summary and figures.

Runs map + forecast + planner + controller + simulator (+ the MAVLink bridge with
``--mavlink``) on sim time, in one process with a multi-threaded executor (default) or
as separate processes resolved like ``ros2 run`` (``--processes``). Ends when the
vehicle reaches the target, crashes, or the time limit passes; exits 0 only when it
reached the target, 1 otherwise, 2 on a bad scenario, map or forecast.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path

from .scenario import NODES, SUPERVISOR, ScenarioError, list_scenarios, load_scenario

__all__ = ["main", "build_parser"]

DEFAULT_SCENARIO = "ccw_vortex"
_LOG = logging.getLogger("hpf_mission")


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(
        prog="hpf-mission",
        description="Fly an hpf-nav scenario end to end (map, forecast, planner, controller, simulator) on sim time.",
    )
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help=f"built-in scenario name or a scenario YAML file (default {DEFAULT_SCENARIO}); "
                        "--list-scenarios shows the built-ins")
    p.add_argument("--list-scenarios", action="store_true", help="print the built-in scenarios and exit")
    p.add_argument("--map", metavar="MAP.yaml", help="your own nav2 map YAML (replaces the scenario's map)")
    p.add_argument("--forecast", metavar="SPEC", nargs="+",
                   help="your own forecast: a .npz/.nc file, bag:PATH, or scenario specs (one per template)")
    p.add_argument("--template-times", metavar="T", type=float, nargs="+", help="template start times, s")
    p.add_argument("--goal", metavar=("X", "Y"), type=float, nargs=2, help="goal in m (map frame)")
    p.add_argument("--start", metavar=("X", "Y"), type=float, nargs=2, help="vehicle start in m (map frame)")
    p.add_argument("--out", default="out", type=Path, help="output folder (default out/)")
    p.add_argument("--processes", action="store_true", help="run each node as its own process (as ros2 run does)")
    p.add_argument("--attach", action="store_true",
                   help="start no nodes: supervise, record and report nodes already running on this DDS domain")
    p.add_argument("--mavlink", action="store_true", help="also run the MAVLink bridge in gcs mode")
    p.add_argument("--mavlink-connection", default="udpout:127.0.0.1:14550",
                   help="bridge connection with --mavlink (default udpout:127.0.0.1:14550)")
    p.add_argument("--time-limit", type=float, help="sim seconds before the mission is abandoned")
    p.add_argument("--real-time-factor", type=float, help="sim speed: 1 = real time, 0 = as fast as possible")
    p.add_argument("--lockstep", action="store_true", default=None,
                   help="deterministic lockstep, the default (not with --mavlink or --attach): the clock advances only "
                        "when the controller has answered each odometry and the planner each tick (the same flight "
                        "every run; as fast as the nodes answer unless --real-time-factor is given)")
    p.add_argument("--no-lockstep", dest="lockstep", action="store_false",
                   help="the free-running simulator instead, paced by its real_time_factor (for hardware in the loop)")
    p.add_argument("--wall-timeout", type=float, default=900.0,
                   help="wall-clock seconds before giving up (default 900)")
    p.add_argument("--no-respawn", dest="respawn", action="store_false",
                   help="--processes: a node that exits ends the mission (default: restarted after 1 s, up to 3 "
                        "times; never the simulator)")
    dds = p.add_argument_group("DDS", "by default a mission is private: a free ROS_DOMAIN_ID of its own (a lock file "
                               "per domain on this machine) and localhost-only discovery")
    dds.add_argument("--domain", type=int, metavar="ID",
                     help="this ROS_DOMAIN_ID instead of a free one (still localhost-only without --network)")
    dds.add_argument("--network", action="store_true",
                     help="join the environment's DDS: its ROS_DOMAIN_ID (or --domain) and discovery range, to watch "
                          "from RViz on another host (--attach implies it)")
    p.add_argument("--no-bag", action="store_true", help="do not record the rosbag2 bag")
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    from dataclasses import fields

    from .sweep import ERROR_FLAGS, ForecastErrorSigmas

    defaults = {f.name: f.default for f in fields(ForecastErrorSigmas)}  # not an instance: that loads the simulator

    sweep = p.add_argument_group("forecast-error sweep", "fly the scenario N times, each run in another seeded "
                                 "forecast error (simulator_node forecast_error_*), and write DIR/sweep.json, "
                                 "sweep.csv, sweep.png and DIR/run_KKK/ (docs/runtime.md)")
    sweep.add_argument("--sweep", metavar="N", type=int, help="fly N runs")
    sweep.add_argument("--seed", type=int, help="the sweep's seed: run k's forecast-error seed derives from it and k "
                                                "(default 0)")
    sweep.add_argument("--jobs", type=int, help="runs at a time on this machine (default: one per core)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on this Dask distributed scheduler (tcp://HOST:8786), one task per run")
    for name in ERROR_FLAGS:
        sweep.add_argument(f"--forecast-error-{name.replace('_', '-')}", type=float, metavar="X",
                           help=f"simulator_node forecast_error_{name} of every run (default "
                                f"{defaults[name]:g})")
    return p


def _overrides(args: argparse.Namespace) -> dict[str, dict]:
    o: dict[str, dict] = {"/**": {"use_sim_time": True}}
    if args.map:
        o["map_node"] = {"yaml_filename": str(Path(args.map).resolve())}
    if args.forecast:
        specs = [s if (s.startswith("bag:") or not Path(s).exists()) else str(Path(s).resolve()) for s in args.forecast]
        o["forecast_node"] = {"source": specs}
    if args.template_times:
        o.setdefault("forecast_node", {})["template_times_s"] = list(args.template_times)
    if args.goal:
        o[SUPERVISOR] = {"goal": list(args.goal)}
    if args.start:
        o["simulator_node"] = {"start_x_m": args.start[0], "start_y_m": args.start[1]}
    if args.time_limit is not None:
        o.setdefault(SUPERVISOR, {})["time_limit_s"] = args.time_limit
    if args.real_time_factor is not None:
        o.setdefault("simulator_node", {})["real_time_factor"] = args.real_time_factor
    if args.mavlink:
        o["mavlink_bridge_node"] = {"mode": "gcs", "connection": args.mavlink_connection}
    if args.lockstep:
        for node in LOCKSTEP_NODES:
            o.setdefault(node, {})["lockstep"] = True
        if args.real_time_factor is None:
            o["simulator_node"]["real_time_factor"] = 0.0
    return o


#: The nodes of the deterministic lockstep (simulator_node, controller_node and planner_node docs).
LOCKSTEP_NODES = ("planner_node", "controller_node", "simulator_node")


@contextlib.contextmanager
def mission_dds(args: argparse.Namespace) -> Iterator[str]:
    """Set this process's (and its node processes') DDS domain and discovery range; yields the line that says so.

    Private by default: a free domain held for the run (``sweep.ros_domain``'s lock files, or ``--domain``) and
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so two simulations on one network never hear each other and
    nothing off this machine can publish a goal or a command into one. ``--network`` and ``--attach`` keep the
    environment's settings.
    """
    if args.network or args.attach:
        if args.domain is not None:
            os.environ["ROS_DOMAIN_ID"] = str(args.domain)
        env_domain = os.environ.get("ROS_DOMAIN_ID", "0")
        reach = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET (the ROS 2 default)")
        yield f"DDS: domain {env_domain}, discovery range {reach}, from the environment (--network/--attach)"
        return
    from .sweep import ros_domain

    held = contextlib.nullcontext(args.domain) if args.domain is not None else ros_domain(wait_s=0.0)
    with held as domain:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        before = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")
        profile = local_discovery_profile()
        try:
            yield (f"DDS: domain {domain}, discovery range LOCALHOST (private to this run; --network joins the "
                   f"environment's domain); Fast DDS profile {profile}")
        finally:
            if before is None:
                os.environ.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
            else:
                os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = before


#: The Fast DDS profile of a private run (fast discovery of processes that start one after another).
LOCAL_PROFILE = "fastdds_local_mission.xml"


def local_discovery_profile() -> str:
    """Point Fast DDS at the private run's discovery profile, unless the environment names one; returns its path.

    Fast DDS reads ``FASTRTPS_DEFAULT_PROFILES_FILE`` when a participant is made, so this process and the node
    processes it starts get it (config/fastdds_local_mission.xml says what it changes and why).
    """
    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        if os.environ.get(var):
            return f"{os.environ[var]} (from the environment's {var})"
    from .scenario import share_dir

    path = share_dir("hpf_bringup") / "config" / LOCAL_PROFILE
    if not path.is_file():
        return f"none ({path} is missing: the Fast DDS defaults)"
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(path)
    return str(path)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (0 reached, 1 not reached, 2 bad input or a node executable not found).

    From the command line (``argv`` None) the interpreter's exit skips its final garbage collections (``gc.freeze``
    at exit, as ``hpf-plan``): they traverse every object of numpy, scipy, matplotlib and rclpy once more.
    """
    if argv is None:
        import atexit
        import gc

        atexit.register(gc.freeze)
    from .executables import ExecutableNotFound, resolve_executable
    from .scenario import MAVLINK_NODE

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    from .sweep import SWEEP_ONLY_ARGS

    sweep_only = [k for k in SWEEP_ONLY_ARGS if getattr(args, k) is not None]
    if args.sweep is None and sweep_only:
        print(f"error: --{sweep_only[0].replace('_', '-')} needs --sweep N", file=sys.stderr)
        return 2
    if args.list_scenarios:
        for name in list_scenarios():
            print(f"{name}: {load_scenario(name).description}")
        return 0
    try:
        scenario = load_scenario(args.scenario)
        # attached nodes are the user's own (they run as they were started); a ground station over MAVLink watches
        # in real time (the bridge is outside the barrier): both free-running unless --lockstep says otherwise
        if args.lockstep is None:
            args.lockstep = not (args.attach or args.mavlink) and bool(scenario.mission.get("lockstep", True))
        if not args.processes and not args.attach and args.real_time_factor is None and not args.lockstep:
            # one process = one interpreter lock for every node (planner solves included): the simulator
            # runs at real time so that the control loop stays fed (faster starves it on two cores)
            rtf = float(scenario.node_parameters("simulator_node").get("real_time_factor", 1.0))
            if rtf > 0:
                args.real_time_factor = 1.0
        scenario = scenario.with_overrides(_overrides(args))
        from .ros_mission import check_inputs

        check_inputs(scenario)
        if args.processes and not args.attach:
            # every node executable before anything starts: a missing one is one line here, not a traceback later
            for pkg, exe, _ in NODES + ((MAVLINK_NODE,) if args.mavlink else ()):
                resolve_executable(pkg, exe)
    except (ScenarioError, ValueError, ExecutableNotFound) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.sweep is not None:
        from .sweep import sweep_main

        return sweep_main(args, scenario)
    from .ros_mission import run_mission

    try:
        with mission_dds(args) as dds_line:
            print(f"[mission] {dds_line}", file=sys.stderr, flush=True)
            result = run_mission(scenario, args.out, processes=args.processes, attach=args.attach,
                                 mavlink=args.mavlink, record_bag=not args.no_bag, figures=not args.no_figures,
                                 wall_timeout_s=args.wall_timeout, nodes=NODES, lockstep=args.lockstep,
                                 respawn=args.respawn)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except ExecutableNotFound as exc:  # resolved above; one that vanished since is still one line
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0 if result.get("reached") else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
