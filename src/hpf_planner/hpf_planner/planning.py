"""Offline planning, the library's front door: solve, guidance, path and metrics of one start and goal.

:func:`plan` is what ``hpf-plan`` (:mod:`hpf_planner.cli`) computes and what scripts and notebooks call;
:class:`PlanResult` holds everything one plan produced (what ``plan.json`` and ``plan.png`` show). The maps and
drift fields come from the caller (``hpf-plan`` reads them with drift_forecast's readers; the built-in demo map is
:func:`hpf_planner.cli.default_workspace`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace

from .margin import extend_into_margin, plan_workspace
from .metrics import path_metrics
from .navigation import PathResult, guidance_field, integrate_path
from .plan_mode import solve_potential
from .plan_result import PlanOutcome
from .solver import SolverOptions

__all__ = ["PlanResult", "plan", "DEFAULT_AIRSPEED_MPS"]

_LOG = logging.getLogger(__name__)

DEFAULT_AIRSPEED_MPS = 15.0


@dataclass(frozen=True, eq=False)
class PlanResult(PlanOutcome):
    """Everything one 2-D plan produced (what plan.json and plan.png show): :class:`PlanOutcome`'s fields."""

    def to_json(self) -> dict[str, Any]:
        """plan.json content (inf -> null; ``impassable_segments`` says why)."""
        grid = self.workspace.grid
        out = {**self.common_json(), "grid": {"origin": list(grid.origin), "resolution_m": grid.resolution_m,
                                              "shape": list(grid.shape), "frame_id": "map"}}
        return self.with_multi(out)


def plan(
    workspace: Workspace,
    templates: Sequence[DriftTemplate] | DriftTemplate | None,
    start: object,
    goal: object,
    *,
    options: SolverOptions | None = None,
    airspeed_mps: float = DEFAULT_AIRSPEED_MPS,
    progress: Callable[[int, float], None] | None = None,
    breakaway_mode: str = "time-aware",
    inflation_radius_m: float = 0.0,
    on_start: Callable[[Sequence[Any], Any], None] | None = None,
) -> PlanResult:
    """Solve, build the guidance field, integrate the path from ``start`` and measure it.

    The first template's solve, guidance and path are always reported (``solution``,
    ``guidance``, ``path``, ``metrics``). With several templates the full sec. IV plan
    (one policy per template, cost-to-go maps, breakaway switching in ``breakaway_mode``)
    is in ``multi`` and its stitched path, segments and breakaway points go to plan.json.
    ``inflation_radius_m`` > 0 solves on the workspace grown by that clearance margin
    (:func:`margin.plan_workspace`) and extends the guidance into the margin; the path is
    integrated on the map itself from ``start``, and the metrics measure the real map.
    ``on_start(policies, start_choice)`` is called once the policies are solved and the first one is chosen, before
    the plan is stitched (:func:`pipeline.plan_mission`'s; not without templates): ``hpf-plan`` has its figure worker
    begin the figure there.

    Raises
    ------
    ValueError
        Any bad input (start/goal, drift, options, airspeed).
    """
    if not (isinstance(airspeed_mps, int | float) and math.isfinite(airspeed_mps) and airspeed_mps > 0):
        raise ValueError(f"airspeed must be > 0 m/s, got {airspeed_mps!r}")
    options = SolverOptions() if options is None else options
    if isinstance(templates, DriftTemplate):
        tpls: tuple[DriftTemplate, ...] = (templates,)
    elif templates is None:
        tpls = ()
    else:
        tpls = tuple(templates)
    s = np.asarray(start, dtype=np.float64).ravel()
    g = np.asarray(goal, dtype=np.float64).ravel()
    if not tpls:  # no forecast at all: the plain solve of the first template's slot, no time to plan through
        margin = plan_workspace(workspace, inflation_radius_m, s, g)  # checks start and goal
        ws_solve, s_solve = margin.workspace, margin.start
        if margin.note:
            _LOG.warning("%s", margin.note)
        solution = solve_potential(ws_solve, None, s_solve, g, options, progress=progress)
        field = extend_into_margin(guidance_field(ws_solve, solution), workspace, margin.radius_m)
        path = integrate_path(field, workspace, s, g)
        metrics = path_metrics(path.points, None, workspace, airspeed_mps=float(airspeed_mps))
        return PlanResult(workspace, None, s, g, options, solution, field, path, metrics, float(airspeed_mps),
                          templates=tpls, margin=margin if inflation_radius_m > 0 else None)
    from .breakaway import BreakawayOptions
    from .pipeline import plan_mission
    from .policies import PolicySolver

    with PolicySolver(max_workers=1 if len(tpls) == 1 else None) as pool:
        planned = plan_mission(workspace, Forecast(tpls), s, g, solver=options, pool=pool,
                               breakaway=BreakawayOptions(mode=breakaway_mode, airspeed_mps=float(airspeed_mps)),
                               inflation_radius_m=inflation_radius_m, on_start=on_start)
    multi = planned.multi
    first = multi.policies[multi.plan.segments[0].policy]
    drift = planned.forecast[0]
    margin = planned.margin
    if margin.note:
        _LOG.warning("%s", margin.note)
    field = extend_into_margin(first.field, workspace, margin.radius_m)
    pts = np.asarray(multi.plan.points)
    if np.linalg.norm(pts[0] - s) > 1e-9:  # a start in the margin: the extended field takes it out first
        pts = np.vstack([s[None], pts])
    path = PathResult(pts, multi.plan.reached, "reached" if multi.plan.reached else multi.plan.status, len(pts) - 1)
    metrics = path_metrics(path.points, drift, workspace, airspeed_mps=float(airspeed_mps))
    return PlanResult(workspace, drift, s, g, options, first.solution, field, path, metrics, float(airspeed_mps),
                      templates=tpls, multi=multi, margin=margin if inflation_radius_m > 0 else None)

