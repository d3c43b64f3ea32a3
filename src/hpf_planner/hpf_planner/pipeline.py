"""THE plan pipeline: map, forecast, start, goal, options -> the plan the vehicle is given.

``hpf-plan`` (:func:`hpf_planner.cli.plan`), ``planner_node`` and the mission report
(``hpf_bringup.ros_report``) all call :func:`plan_mission`, so the report's "planned" figure is the
plan the vehicle was given, computed by the same code from the same inputs:

1. the drift templates are checked to cover the map and put on the planning grid once
   (:meth:`hpf_common.timeline.Forecast.on_grid`);
2. the clearance margin (``inflation_radius_m``) grows obstacles and the map edge and, where the
   start lies in the margin, moves the solve's start out of it (:func:`margin.plan_workspace`);
3. the policies and the stitched plan of the breakaway mode (:func:`breakaway.plan_multi`; the
   ``optimal`` mode through the forward arrival-time field).

No rclpy here.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace

from .breakaway import BreakawayOptions, MultiPlan, plan_multi
from .margin import MarginPlan, plan_workspace
from .policies import Policy, PolicySolver, check_coverage
from .solver import SolverOptions

__all__ = ["MissionPlan", "plan_mission"]


@dataclass(frozen=True, eq=False)
class MissionPlan:
    """What :func:`plan_mission` made.

    Attributes
    ----------
    multi : MultiPlan
        Policies and the stitched plan (on the margin's workspace, from its start).
    margin : MarginPlan
        The workspace solved on, the radius used and the solve's start.
    forecast : Forecast
        The forecast on the planning grid that the plan was made and timed with.
    """

    multi: MultiPlan
    margin: MarginPlan
    forecast: Forecast


def plan_mission(
    ws: Workspace,
    forecast: Forecast | Sequence[DriftTemplate],
    start: object,
    goal: object,
    *,
    solver: SolverOptions,
    breakaway: BreakawayOptions,
    inflation_radius_m: float = 0.0,
    pool: PolicySolver | None = None,
    policies: Callable[[MarginPlan], Sequence[Policy] | None] | None = None,
    on_start: Any = None,
    cancel: Callable[[], bool] | None = None,
) -> MissionPlan:
    """Plan from ``start`` at ``breakaway.start_time_s`` to ``goal`` on the map ``ws`` (module docstring).

    Parameters
    ----------
    ws : Workspace
        The map's obstacles on the planning grid.
    forecast : Forecast or sequence of DriftTemplate
        The templates with their stamps; each must cover the map (``ValueError`` otherwise).
    start, goal : array_like
        Free world points of the map.
    solver, breakaway : SolverOptions, BreakawayOptions
        The PDE and the breakaway options (mode, airspeed, start time, hysteresis, target radius).
    inflation_radius_m : float
        Clearance margin, m (0 = the paper's field on the map itself).
    pool : PolicySolver, optional
        A persistent solver (warm starts, worker processes, the optimal mode's per-window cache).
    policies : callable, optional
        ``policies(margin)`` (the :class:`MarginPlan` solved on) returns per-template policies already
        solved for these inputs, or None (the planner node's cache: a window re-plan solves nothing).
        Not called in the optimal mode (its per-window policies are cached by the pool).
    on_start, cancel
        As for :func:`breakaway.plan_multi`.

    Returns
    -------
    MissionPlan
    """
    fc = forecast if isinstance(forecast, Forecast) else Forecast(forecast)
    if not fc:
        raise ValueError("no drift templates to plan with")
    for tpl in fc:
        check_coverage(tpl, ws.grid)
    on_grid = fc.on_grid(ws.grid)
    margin = plan_workspace(ws, inflation_radius_m, start, goal)  # raises for a start or goal not free
    cached = None if policies is None or breakaway.mode == "optimal" else policies(margin)
    multi = plan_multi(margin.workspace, on_grid, margin.start, goal, solver=solver, breakaway=breakaway,
                       pool=pool, policies=cached, on_start=on_start, cancel=cancel)
    return MissionPlan(multi, margin, on_grid)
