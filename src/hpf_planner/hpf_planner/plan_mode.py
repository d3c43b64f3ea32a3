"""The one place that picks the solve for ``SolverOptions.utility``: harmonic potential or time-optimal.

``"paper"``, ``"ground-speed"`` and ``"harmonic"`` are the drift-aware harmonic potential of eq. 10/11
(:func:`hpf_planner.solver.solve_potential`); ``"time-optimal"`` is the Zermelo mode beyond the paper, the
minimum flight time from one linear PDE (:mod:`hpf_planner.time_optimal`), handed back as a
:class:`~hpf_planner.solver.TimeOptimalPotential` (a ``PotentialSolution`` with the guidance and the flight
time). The solver and the time-optimal package do not know each other; callers that may get either mode call
:func:`solve_potential` here.
"""

from __future__ import annotations

import time

import numpy as np
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from typing_extensions import Unpack

from . import solver
from .cost_to_go import ground_speed
from .solver import PotentialSolution, SolverOptions, TimeOptimalPotential
from .solver.loop import SolveControls
from .time_optimal import (
    TimeOptimalOptions,
    solve_time_optimal,
    solve_time_optimal_3d,
    time_optimal_guidance,
    time_optimal_guidance_3d,
)

__all__ = ["solve_potential", "time_optimal_potential"]

_DEFAULT_OPTIONS = SolverOptions()


def solve_potential(workspace: Workspace, drift: DriftTemplate | None, start: object, goal: object,
                    options: SolverOptions = _DEFAULT_OPTIONS, **controls: Unpack[SolveControls]) -> PotentialSolution:
    """The navigation potential of ``options.utility``: eq. 10/11, or the time-optimal mode.

    Arguments as :func:`hpf_planner.solver.solve_potential` (``controls``: ``initial``, ``progress``, ``cancel``);
    the time-optimal mode ignores the controls (one linear solve) and uses of ``options`` only ``airspeed_mps``.

    Raises
    ------
    ValueError
        ``options`` not a SolverOptions, and whatever the chosen solve rejects.
    """
    if not isinstance(options, SolverOptions):
        raise ValueError(f"options must be SolverOptions, got {type(options).__name__}")
    if options.utility == "time-optimal":  # beyond the paper: Zermelo time from a linear PDE
        return time_optimal_potential(workspace, drift, start, goal, options)
    return solver.solve_potential(workspace, drift, start, goal, options, **controls)


def time_optimal_potential(
    workspace: Workspace, drift: DriftTemplate | None, start: object, goal: object, options: SolverOptions
) -> TimeOptimalPotential:
    """The time-optimal mode behind the common solver interface (``SolverOptions(utility="time-optimal")``).

    Returns a :class:`~hpf_planner.solver.TimeOptimalPotential` whose ``potential`` is the
    normalised travel time (0 at the goal), ``direction`` the ground-track guidance of
    :func:`~hpf_planner.time_optimal.time_optimal_guidance`, ``travel_time_s`` the flight time to the goal and
    ``conductance`` the reachable ground speed along the guidance over the airspeed (the
    mode's "utility", for figure 10). ``start`` is checked but plays no part: the time field
    holds from every cell. Uncontrollable wind is reported in ``status``.
    """
    t0 = time.perf_counter()
    s_idx = workspace.require_free("start", start)
    g_idx = workspace.require_free("goal", goal)
    grid_drift = drift.on_grid(workspace.grid) if drift is not None else None
    to_options = TimeOptimalOptions(airspeed_mps=float(options.airspeed_mps))
    if workspace.grid.ndim == 3:
        sol = solve_time_optimal_3d(workspace, grid_drift, goal, to_options)
        field = time_optimal_guidance_3d(workspace, sol)
    else:
        sol = solve_time_optimal(workspace, grid_drift, goal, to_options)
        field = time_optimal_guidance(workspace, sol)
    reach = np.isfinite(sol.travel_time_s) & workspace.free
    if grid_drift is not None:
        g = ground_speed(field.direction, grid_drift.components, float(options.airspeed_mps))
        speed = np.where(reach, np.clip(g / float(options.airspeed_mps), 0.0, None), 0.0)
    else:
        speed = reach.astype(np.float64)
    status = "converged" if sol.converged else "tolerance-not-reached"
    if not sol.controllable or sol.status != "ok":
        status += f" ({sol.status})"
    return TimeOptimalPotential(
        potential=np.where(np.isfinite(sol.potential), sol.potential, 1.0), conductance=speed,
        converged=bool(sol.converged), iterations=int(sol.iterations), residual=float(sol.residual),
        seconds=time.perf_counter() - t0, status=status, residual_history=(float(sol.residual),),
        start_index=tuple(int(i) for i in s_idx), goal_index=tuple(int(i) for i in g_idx), reachable=reach,
        options=options, direction=field.direction, travel_time_s=sol.travel_time_s,
    )
