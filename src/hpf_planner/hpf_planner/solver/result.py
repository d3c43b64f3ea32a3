"""The results of the two solves behind one interface: the harmonic potential and the time-optimal mode.

:class:`PotentialSolution` is the drift-aware harmonic solve's (eq. 10/11): V, the conductance it is the exact
solution for, and the solve's status. :class:`TimeOptimalPotential` is the time-optimal mode's
(:func:`hpf_planner.plan_mode.solve_potential` makes it): the same fields, V the normalised flight time, plus the
ground-track guidance and the flight time itself. Code that treats the modes differently asks for the type.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .options import SolverOptions

__all__ = ["PotentialSolution", "TimeOptimalPotential"]


@dataclass(frozen=True, eq=False)
class PotentialSolution:
    """Result of :func:`hpf_planner.solver.solve_potential` (the base of :class:`TimeOptimalPotential`).

    Attributes
    ----------
    potential : ndarray
        V on ``grid.shape`` (float64), V(start) = 1, V(goal) = 0; obstacle and unreachable cells hold 1
        under eq. 10 (their values are meaningless).
    conductance : ndarray
        Fu at the cells for which ``potential`` is the exact linear solution (figure 10).
    converged : bool
        ``residual <= options.tolerance``.
    iterations : int
        Outer conductance updates used.
    residual : float
        Relative nonlinear residual of ``potential`` (see :class:`SolverOptions`).
    seconds : float
        Wall time of the solve.
    status : str
        ``"converged"``, ``"max-iterations"``, ``"stalled"`` (no progress for ``STALL_ITERATIONS``),
        ``"tolerance-not-reached"`` or ``"cancelled"``.
    residual_history : tuple of float
        Residual before every outer update.
    start_index, goal_index : tuple of int
        Dirichlet cells (array order).
    reachable : ndarray of bool
        Cells in the system (free and connected to the goal; all cells under eq. 11).
    """

    potential: np.ndarray
    conductance: np.ndarray
    converged: bool
    iterations: int
    residual: float
    seconds: float
    status: str
    residual_history: tuple[float, ...]
    start_index: tuple[int, ...]
    goal_index: tuple[int, ...]
    reachable: np.ndarray | None = None
    options: SolverOptions | None = None


@dataclass(frozen=True, eq=False, kw_only=True)
class TimeOptimalPotential(PotentialSolution):
    """The time-optimal mode's result (``SolverOptions(utility="time-optimal")``, beyond the paper).

    ``potential`` is the flight time normalised to [0, 1) (0 at the goal), ``conductance`` the reachable ground
    speed along the guidance over the airspeed (the mode's "utility", for figure 10); the guidance is not
    ``-grad V`` of a harmonic field but the Zermelo ground track, and has no source at the start.

    Attributes
    ----------
    direction : ndarray
        ``(ndim, *grid.shape)``: the unit ground-track guidance
        (:func:`hpf_planner.time_optimal.time_optimal_guidance`).
    travel_time_s : ndarray
        Flight time to the goal per cell, s (inf where the goal cannot be reached).
    """

    direction: np.ndarray
    travel_time_s: np.ndarray
