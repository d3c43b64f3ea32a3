"""The result of a potential solve: V, the conductance it is the exact solution for, and the solve's status."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .options import SolverOptions

__all__ = ["PotentialSolution"]


@dataclass(frozen=True, eq=False)
class PotentialSolution:
    """Result of :func:`hpf_planner.solver.solve_potential` (and, for now, of the time-optimal mode).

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
    #: utility="time-optimal" only (:func:`hpf_planner.plan_mode.solve_potential`): the unit ground-track guidance
    #: and the travel time (s) per cell
    direction: np.ndarray | None = None
    travel_time_s: np.ndarray | None = None
