"""planner_node's parameters, ROS-free: the table the node declares and the frozen config they make.

:data:`PARAMETERS` is the one table of names, defaults, descriptions and ranges (the node turns each
entry into a ``ParameterDescriptor``; ``docs/parameters.md`` is generated from the running node).
:meth:`PlannerConfig.from_values` validates a full set of values through the core's own option
classes (:class:`~hpf_planner.solver.SolverOptions`, :class:`~hpf_planner.breakaway.BreakawayOptions`)
and raises ``ValueError`` naming the parameter. No rclpy here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hpf_common.liveness import HEARTBEAT_PERIOD_S

from .breakaway import BreakawayOptions
from .pursuit import LAUNCH_LOOKAHEAD_M, LAUNCH_RADIUS_M
from .solver import SolverOptions

__all__ = ["PARAMETERS", "ParamSpec", "PlannerConfig", "UNSET_DOUBLE_ARRAY", "default_values"]

#: The default of a parameter declared by type only (``start_m``: a list of doubles, unset until given).
UNSET_DOUBLE_ARRAY = "unset double array"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its default, its description and its range (``(low, high)``; ints: an integer range)."""

    default: object
    description: str
    range: tuple[float, float] | tuple[int, int] | None = None


_SOLVER = SolverOptions()  # the solver's own defaults
_P = ParamSpec
PARAMETERS: dict[str, ParamSpec] = {
    "utility": _P(_SOLVER.utility, "Fu: paper (eq. 8) | ground-speed | harmonic | time-optimal (Zermelo)"),
    "drift_weight": _P(_SOLVER.drift_weight,
                       "w in Fu = (1 - w cos)/2: 0 plain harmonic, 1 the paper (above 0.862: its monotone envelope)",
                       (0.0, 1.0)),
    "max_iterations": _P(_SOLVER.max_iterations, "outer conductance iterations per solve", (1, 100000)),
    "tolerance": _P(_SOLVER.tolerance, "relative nonlinear residual to stop at", (1e-14, 1.0)),
    "breakaway_mode": _P("time-aware", "time-aware | paper (sec. IV exactly, time-agnostic) | optimal (earliest "
                         "arrival through the forecast's time)"),
    "replan_timing_error_s": _P(5.0, "optimal mode: re-plan from the vehicle when it is this far off its planned "
                                "pass times, s (0 = never)", (0.0, 1e6)),
    "cruise_airspeed_mps": _P(15.0, "airspeed for pass times and the ground-speed utility, m/s", (0.1, 500.0)),
    "target_radius_m": _P(0.0, "distance at which the target counts as reached, m (0 = one cell)", (0.0, 1e6)),
    "planning_resolution_m": _P(0.0, "planner cell size, m (0 = the map's)", (0.0, 1e6)),
    "unknown_is_obstacle": _P(True, "treat map cells of -1 as obstacles"),
    "dimensions": _P(2, "2: plan on 'map' | 3: plan on the voxels of 'map_3d' (several templates on cubic voxels), "
                     "goal and start with z (docs/three_d.md); fixed at configure", (2, 3)),
    "start_m": _P(UNSET_DOUBLE_ARRAY, "[x, y] ([x, y, z] with dimensions 3) start until uav/odom reports the "
                  "vehicle ([] = wait for it)"),
    "hysteresis_m": _P(0.5, "absolute breakaway margin, cost units (m)", (0.0, 1e6)),
    "hysteresis_fraction": _P(0.02, "relative breakaway margin (fraction of U)", (0.0, 0.99)),
    "workers": _P(0, "solver processes (0 = one per template up to the cores)", (0, 64)),
    "max_arrows": _P(40, "guidance arrows per axis in hpf/markers", (1, 500)),
    "launch_radius_m": _P(LAUNCH_RADIUS_M, "around the plan's start the guidance pursues the planned path instead "
                          "of the potential source's fan of field lines, m (0 = off; harmonic-family utilities)",
                          (0.0, 1e5)),
    "launch_lookahead_m": _P(LAUNCH_LOOKAHEAD_M, "pure-pursuit look-ahead along the path in the launch region, m",
                             (0.1, 1e5)),
    "inflation_radius_m": _P(0.0, "clearance margin: obstacles and the map edge grown by this much for the solve, "
                             "m (0 = off, the paper's field; the margin's cells are guided back out)", (0.0, 1e5)),
    "max_flight_path_angle_rad": _P(0.0, "dimensions 3: the fixed-wing's climb and descent limit gamma_max, rad (the "
                                    "controller's; 0 = none): vertical conductance tan^2 gamma_max in the solve "
                                    "(docs/three_d.md)", (0.0, 1.5)),
    "climb_slope_envelope": _P(True, "dimensions 3 with max_flight_path_angle_rad: also block the voxels below the "
                               "ground's slope envelope at tan gamma_max (terrain; false for buildings)"),
    "goal_tolerance_m": _P(1.0, "a goal_pose within this distance of the current goal is the same goal: no new "
                           "solve (a goal re-sent at 2 Hz must not restart a solve that takes longer), m", (0.0, 1e6)),
    "heartbeat_period_s": _P(HEARTBEAT_PERIOD_S, "hpf/heartbeat period, s of steady wall time (the controller's "
                             "planner_timeout_s is measured against it)", (0.01, 10.0)),
    "lockstep": _P(False, "deterministic lockstep: tick on uav/odom (every tick_period of its stamps) and "
                   "acknowledge each tick in hpf/status after its decisions and any plan they owe (no warm starts)"),
    "frame_id": _P("map", "world frame of every input and output"),
}


def default_values() -> dict[str, object]:
    """Every parameter's default (None for one declared unset), as :meth:`PlannerConfig.from_values` takes them."""
    return {name: None if spec.default is UNSET_DOUBLE_ARRAY else spec.default for name, spec in PARAMETERS.items()}


@dataclass(frozen=True)
class PlannerConfig:
    """The node's parameters, validated by the core's own option classes."""

    solver: SolverOptions
    breakaway: BreakawayOptions
    planning_resolution_m: float
    unknown_is_obstacle: bool
    dimensions: int
    start_m: tuple[float, ...]
    workers: int
    max_arrows: int
    frame_id: str
    launch_radius_m: float = LAUNCH_RADIUS_M
    launch_lookahead_m: float = LAUNCH_LOOKAHEAD_M
    inflation_radius_m: float = 0.0
    replan_timing_error_s: float = 5.0
    goal_tolerance_m: float = 1.0
    lockstep: bool = False
    max_flight_path_angle_rad: float = 0.0
    climb_slope_envelope: bool = True

    @classmethod
    def from_values(cls, v: dict[str, object]) -> "PlannerConfig":
        """Build and validate (``ValueError`` naming the parameter)."""
        start = tuple(float(x) for x in v["start_m"]) if v["start_m"] is not None else ()  # type: ignore[attr-defined]
        dims = int(v["dimensions"])  # type: ignore[call-overload]
        if start and (len(start) != dims or not all(math.isfinite(x) for x in start)):
            raise ValueError(f"start_m must be [] or {['[x, y]', '[x, y, z]'][dims == 3]} with dimensions {dims},"
                             f" got {list(start)}")
        radius = float(v["target_radius_m"])  # type: ignore[arg-type]
        return cls(
            solver=SolverOptions(
                utility=str(v["utility"]), drift_weight=float(v["drift_weight"]),  # type: ignore[arg-type]
                max_iterations=int(v["max_iterations"]),  # type: ignore[call-overload]
                tolerance=float(v["tolerance"]),  # type: ignore[arg-type]
                airspeed_mps=float(v["cruise_airspeed_mps"]),  # type: ignore[arg-type]
            ),
            breakaway=BreakawayOptions(
                mode=str(v["breakaway_mode"]), airspeed_mps=float(v["cruise_airspeed_mps"]),  # type: ignore[arg-type]
                hysteresis_m=float(v["hysteresis_m"]),  # type: ignore[arg-type]
                hysteresis_fraction=float(v["hysteresis_fraction"]),  # type: ignore[arg-type]
                target_radius_m=radius if radius > 0 else None,
            ),
            planning_resolution_m=float(v["planning_resolution_m"]),  # type: ignore[arg-type]
            unknown_is_obstacle=bool(v["unknown_is_obstacle"]),
            dimensions=dims,
            start_m=start,
            workers=int(v["workers"]),  # type: ignore[call-overload]
            max_arrows=int(v["max_arrows"]),  # type: ignore[call-overload]
            frame_id=str(v["frame_id"]),
            launch_radius_m=float(v["launch_radius_m"]),  # type: ignore[arg-type]
            launch_lookahead_m=float(v["launch_lookahead_m"]),  # type: ignore[arg-type]
            inflation_radius_m=float(v["inflation_radius_m"]),  # type: ignore[arg-type]
            replan_timing_error_s=float(v.get("replan_timing_error_s", 5.0)),  # type: ignore[arg-type]
            goal_tolerance_m=float(v.get("goal_tolerance_m", 1.0)),  # type: ignore[arg-type]
            lockstep=bool(v.get("lockstep", False)),
            max_flight_path_angle_rad=float(v.get("max_flight_path_angle_rad", 0.0)),  # type: ignore[arg-type]
            climb_slope_envelope=bool(v.get("climb_slope_envelope", True)),
        )
