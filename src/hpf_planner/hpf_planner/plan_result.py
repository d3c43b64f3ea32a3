"""What a plan produced, in 2-D and 3-D: the fields both results hold and the ``plan.json`` keys both write.

:class:`PlanOutcome` is the common part of :class:`hpf_planner.planning.PlanResult` (2-D, ``hpf-plan``'s library)
and :class:`hpf_planner.plan_3d.Plan3DResult` (over terrain): the workspace, the first policy's solve and guidance,
the path and its metrics, the templates and, with several, the section IV plan (``multi``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace

from .margin import MarginPlan
from .metrics import PathMetrics
from .navigation import PathResult
from .solver import PotentialSolution, SolverOptions

__all__ = ["PlanOutcome"]

#: The path metrics plan.json reports, as ``PathMetrics.to_dict`` names them.
_METRIC_KEYS = ("length_m", "cost_U", "flight_time_s", "impassable_segments", "total_turning_rad",
                "max_curvature_per_m", "min_clearance_m")


@dataclass(frozen=True, eq=False)
class PlanOutcome:
    """Everything one plan produced that 2-D and 3-D plans share.

    Attributes
    ----------
    workspace : Workspace
        The map (or voxels) the plan is measured on.
    drift : DriftTemplate or None
        The first segment's template on the planning grid (None: still air).
    start, goal : ndarray
        World points, m.
    options : SolverOptions
        The solve's options.
    solution : PotentialSolution
        The first segment's policy's potential and its status.
    guidance : GuidanceField
        That policy's guidance (extended into a margin where there is one).
    path : PathResult
        The path flown: the stitched plan's with several templates.
    metrics : PathMetrics
        Length, cost U, flight time, turning, clearance of ``path``.
    airspeed_mps : float
        Airspeed of the flight time.
    templates : tuple of DriftTemplate
        The templates planned with, in time order (empty: still air).
    multi : MultiPlan or None
        Several templates: the policies and the stitched breakaway plan of section IV.
    margin : MarginPlan or None
        The clearance margin (grown workspace, radius used), when one was asked for.
    """

    workspace: Workspace
    drift: DriftTemplate | None
    start: np.ndarray
    goal: np.ndarray
    options: SolverOptions
    solution: PotentialSolution
    guidance: GuidanceField
    path: PathResult
    metrics: PathMetrics
    airspeed_mps: float
    templates: tuple[DriftTemplate, ...] = ()
    multi: Any = None  # breakaway.MultiPlan (not imported here: breakaway imports the planner's cores)
    margin: MarginPlan | None = None

    @property
    def utility(self) -> str:
        """The utility used."""
        return self.options.utility

    def common_json(self) -> dict[str, Any]:
        """The plan.json keys of every plan (inf -> null; ``impassable_segments`` says why), without the grid's."""
        m = self.metrics.to_dict()
        pts = self.path.points
        names = [t.name for t in self.templates] if self.templates else ([] if self.drift is None else
                                                                          [self.drift.name])
        return {
            "path": [[float(c) for c in p] for p in pts],
            **{key: m[key] for key in _METRIC_KEYS},
            "solve_seconds": self.solution.seconds,
            "converged": self.solution.converged,
            "solver_status": self.solution.status,
            "iterations": self.solution.iterations,
            "residual": self.solution.residual,
            "reached": self.path.reached,
            "path_status": self.path.status,
            "utility": self.options.utility,
            "drift_weight": self.options.drift_weight,
            "boundary": self.options.boundary,
            "airspeed_mps": self.airspeed_mps,
            "inflation_radius_m": 0.0 if self.margin is None else self.margin.radius_m,
            "start": [float(c) for c in self.start],
            "goal": [float(c) for c in self.goal],
            "drift": names,
            "template_times": [None if t.valid_from_s is None else float(t.valid_from_s) for t in self.templates],
            "templates_used": 1 if self.multi is None else len(self.multi.policies),
            "segments": [{"template": 0, "start_index": 0, "end_index": int(len(pts) - 1)}],
            "breakaway_points": [],
        }

    def with_multi(self, out: dict[str, Any]) -> dict[str, Any]:
        """``out`` with the section IV plan's segments, breakaway points and times when several were planned."""
        return out if self.multi is None else {**out, **self.multi.as_dict()}
