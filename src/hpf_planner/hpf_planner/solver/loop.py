"""The solve loop of the drift-aware harmonic potential (Masoud, eq. 10 and 11).

Nonlinearity: ``Fu`` depends on the direction of ``grad V``. The iteration is a Picard (frozen-conductance)
fixed point ``x -> A(c(x))^-1 b(c(x))``, solved inexactly by conjugate gradients preconditioned with one
algebraic multigrid hierarchy (:mod:`.multigrid`), with Anderson acceleration on ``V`` (:mod:`.anderson`) and
continuation in the drift weight ``w: 0 -> w``. The harmonic start of the iteration is solved to
``START_TOLERANCE``. Every returned potential is an exact (rtol ``linear_tolerance``) linear solve with a
frozen conductance >= the floor, so it has no local minima whether or not the nonlinear iteration converged.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace

from .anderson import Anderson
from .multigrid import MultigridSolves
from .options import SolverOptions
from .result import PotentialSolution
from .system import FiniteVolumeSystem

__all__ = ["solve_potential"]

_LOG = logging.getLogger(__name__)

_DEFAULT_OPTIONS = SolverOptions()

#: Inner (linear) solve tolerance relative to the current nonlinear residual.
INNER_FORCING = 0.3
#: Residual at which an intermediate continuation stage hands over to the next drift weight.
STAGE_TOLERANCE = 3e-2
#: CG step limit of one inexact inner solve.
INNER_MAXITER = 40
#: Stop as "stalled" when the best residual has not dropped by STALL_FACTOR for more than STALL_ITERATIONS updates.
STALL_FACTOR = 0.9
STALL_ITERATIONS = 15
#: With ``face_rule="auto"`` the cell rule hands over to the face rule after more than this many updates without
#: such progress.
AUTO_STALL_ITERATIONS = 4
#: Relative residual of the harmonic start iterate of the nonlinear iteration (only a starting guess).
START_TOLERANCE = 1e-2
#: In the final stage, once the nonlinear residual is <= this times the tolerance, the next inner solve is the exact
#: (``linear_tolerance``) one; if the nonlinear residual of its V is within the tolerance, that V is the result, so
#: the last update and the final exact solve are one solve. Tried once per solve (a Picard step contracts by ~0.5).
EXACT_STEP_RESIDUAL = 1.5


def solve_potential(
    workspace: Workspace,
    drift: DriftTemplate | None,
    start: object,
    goal: object,
    options: SolverOptions = _DEFAULT_OPTIONS,
    *,
    initial: np.ndarray | None = None,
    progress: Callable[[int, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> PotentialSolution:
    """Solve eq. 10 (or eq. 11) for the drift-aware harmonic potential V.

    Parameters
    ----------
    workspace : Workspace
        Grid and obstacles.
    drift : DriftTemplate or None
        Psi; resampled bilinearly onto ``workspace.grid`` when its grid differs. None = no drift.
    start, goal : array_like
        World points (x, y[, z]) in free space; V = 1 at the start cell, V = 0 at the goal cell.
    options : SolverOptions
        Utility, drift weight, boundary condition, stopping rule.
    initial : ndarray, optional
        A previous V on ``grid.shape`` to warm-start from (skips the continuation).
    progress : callable, optional
        ``progress(iteration, residual)`` after every outer iteration.
    cancel : callable, optional
        Polled every outer iteration; True stops with status ``"cancelled"``.

    Returns
    -------
    PotentialSolution
        The last valid iterate: an exact frozen-conductance solve (no local minima), with
        ``converged`` = nonlinear residual <= ``options.tolerance``.

    Raises
    ------
    ValueError
        Start/goal outside the map, in an obstacle, equal, or not connected; non-finite drift;
        bad ``initial`` shape; ``utility="time-optimal"`` (that mode is
        :func:`hpf_planner.plan_mode.solve_potential`'s).

    Notes
    -----
    Stopping rule: iterate until ``r(V) = ||A(c(V)) V - b(c(V))|| / ||b(c(V))|| <= tolerance`` where
    ``c(V)`` are the face conductances from Fu(grad V) (eq. 8) and A, b the eliminated FV system.
    With ``face_rule="auto"`` (default) the cell rule runs first with half the iteration budget; if
    it stalls (``AUTO_STALL_ITERATIONS`` updates without a 10 % better residual) or runs out, the face rule
    continues from its best iterate with the remaining budget, and the result with the lower residual is returned
    (``options`` of the result names the rule used).
    """
    if not isinstance(options, SolverOptions):
        raise ValueError(f"options must be SolverOptions, got {type(options).__name__}")
    if options.utility == "time-optimal":
        raise ValueError("utility 'time-optimal' is the Zermelo mode, not a harmonic potential: solve it with"
                         " hpf_planner.plan_mode.solve_potential")
    if options.face_rule != "auto":
        return _solve_once(workspace, drift, start, goal, options, initial=initial, progress=progress, cancel=cancel)
    # the cell rule gets half the budget, so that the face rule can still converge after a stall
    first = _solve_once(
        workspace, drift, start, goal,
        replace(options, face_rule="cell-harmonic", max_iterations=max(1, options.max_iterations // 2)),
        initial=initial, progress=progress, cancel=cancel, stall_iterations=AUTO_STALL_ITERATIONS,
    )
    left = options.max_iterations - first.iterations
    if first.converged or first.status == "cancelled" or left < 1:
        return first
    _LOG.info("cell rule %s at residual %.3g; continuing with the face rule", first.status, first.residual)
    second = _solve_once(
        workspace, drift, start, goal, replace(options, face_rule="face", max_iterations=left),
        initial=first.potential, progress=progress, cancel=cancel,
    )
    best = second if (second.converged or second.residual < first.residual) else first
    return replace(
        best,
        iterations=first.iterations + second.iterations,
        seconds=first.seconds + second.seconds,
        residual_history=first.residual_history + second.residual_history,
    )


def _solve_once(
    workspace: Workspace,
    drift: DriftTemplate | None,
    start: object,
    goal: object,
    options: SolverOptions = _DEFAULT_OPTIONS,
    *,
    initial: np.ndarray | None = None,
    progress: Callable[[int, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    stall_iterations: int = STALL_ITERATIONS,
) -> PotentialSolution:
    """One solve with a fixed face rule; arguments as :func:`solve_potential`.

    Ends "stalled" after more than ``stall_iterations`` updates without a new best residual below STALL_FACTOR
    times the previous best.
    """
    t0 = time.perf_counter()
    system, s_idx, g_idx = _system(workspace, drift, start, goal, options, initial)
    nonlinear = options.utility != "harmonic" and options.drift_weight > 0.0 and system.speed_max > 0.0
    c = system.face_conductance(system.cell_utility(system.full(np.zeros(system.n)), 0.0))
    A, b = system.assemble(c)
    inner = MultigridSolves(A, c, system.n_red)
    x, stages = _first_iterate(system, inner, A, b, options, initial, nonlinear)
    del A, b, c  # the hierarchy holds A until the first update overwrites it
    picard = _Picard(system, inner, options, x, progress=progress, cancel=cancel, stall_iterations=stall_iterations)
    if nonlinear:
        picard.run(stages)
    else:
        picard.status = "converged"
    v, fu, residual = _final_solve(system, inner, options, picard, nonlinear)
    converged = residual <= options.tolerance
    status = picard.status
    if status == "converged" and not converged:
        status = "max-iterations" if picard.iterations >= options.max_iterations else "tolerance-not-reached"
    seconds = time.perf_counter() - t0
    _LOG.info(
        "solve %s: %s after %d iterations (%d CG steps, %d AMG levels, %d Galerkin updates), residual %.3g, %.3f s",
        workspace.grid.shape, status, picard.iterations, inner.cg_steps, inner.mg.levels, inner.galerkin_updates,
        residual, seconds,
    )
    return PotentialSolution(
        potential=v,
        conductance=fu,
        converged=bool(converged),
        iterations=picard.iterations,
        residual=float(residual),
        seconds=seconds,
        status=status,
        residual_history=tuple(picard.history),
        start_index=s_idx,
        goal_index=g_idx,
        reachable=system.active.copy(),
        options=options,
    )


def _system(
    workspace: Workspace, drift: DriftTemplate | None, start: object, goal: object, options: SolverOptions,
    initial: np.ndarray | None,
) -> tuple[FiniteVolumeSystem, tuple[int, ...], tuple[int, ...]]:
    """The checked inputs as a finite-volume system, with the start and goal cells."""
    if not isinstance(options, SolverOptions):
        raise ValueError(f"options must be SolverOptions, got {type(options).__name__}")
    if not isinstance(workspace, Workspace):
        raise ValueError(f"workspace must be a Workspace, got {type(workspace).__name__}")
    s_idx = workspace.require_free("start", start)
    g_idx = workspace.require_free("goal", goal)
    if s_idx == g_idx:
        raise ValueError(f"start {start!r} and goal {goal!r} are in the same cell {s_idx}")
    system = FiniteVolumeSystem(workspace, s_idx, g_idx, options, _validate_drift(workspace, drift))
    if initial is not None:
        init = np.asarray(initial, dtype=np.float64)
        if init.shape != workspace.grid.shape:
            raise ValueError(f"initial potential shape {init.shape} does not match grid {workspace.grid.shape}")
        if not np.all(np.isfinite(init[system.active])):
            raise ValueError("initial potential has non-finite values")
    return system, s_idx, g_idx


def _first_iterate(
    system: FiniteVolumeSystem, inner: MultigridSolves, A: sp.csr_matrix, b: np.ndarray, options: SolverOptions,
    initial: np.ndarray | None, nonlinear: bool,
) -> tuple[np.ndarray, list[float]]:
    """The first iterate (``initial``, or the harmonic solve ``A x = b``) and the drift weights of the stages.

    Continuation: ``continuation_steps`` stages w/n, 2w/n, .., w, the last exactly w; one stage from ``initial``.
    """
    weight = options.drift_weight
    if initial is not None:
        return np.clip(system.unknowns_of(np.asarray(initial, dtype=np.float64)), 0.0, 1.0), [weight]
    x = inner.solve(A, b, np.full(system.n, 0.5), START_TOLERANCE if nonlinear else options.linear_tolerance, 500)
    n_st = options.continuation_steps if nonlinear else 1
    return x, [weight * (k + 1) / n_st for k in range(n_st - 1)] + [weight]


class _Picard:
    """The nonlinear iteration: Picard updates ``x -> A(c(x))^-1 b(c(x))``, Anderson-mixed, stage by stage.

    Its state (the iterate, counts, status, the best iterate of the final stage) carries over the stages.
    """

    def __init__(self, system: FiniteVolumeSystem, inner: MultigridSolves, options: SolverOptions, x: np.ndarray, *,
                 progress: Callable[[int, float], None] | None, cancel: Callable[[], bool] | None,
                 stall_iterations: int) -> None:
        self.system = system
        self.inner = inner
        self.options = options
        self.progress = progress
        self.cancel = cancel
        self.stall_iterations = stall_iterations
        self.x = x
        self.iterations = 0
        self.status = "max-iterations"
        self.history: list[float] = []
        #: (exact solve, iterate whose conductance it used, its nonlinear residual) when an inner solve ended it
        self.exact: tuple[np.ndarray, np.ndarray, float] | None = None
        self._try_exact = options.damping >= 1.0  # with damping the solved conductance is not c(iterate)
        self._c_prev: np.ndarray | None = None
        self._best_r, self._best_x, self._best_at = math.inf, x, 0

    def run(self, stages: list[float]) -> None:
        """All stages, until converged, cancelled, stalled or out of budget; then ``x`` is the iterate to return."""
        for stage_no, weight in enumerate(stages):
            self._stage(weight, last=stage_no == len(stages) - 1)
            if self.status in ("cancelled", "stalled") or self.iterations >= self.options.max_iterations:
                break
        if self.status != "converged" and self._best_r < math.inf:
            self.x = self._best_x  # the lowest-residual iterate of the final stage

    def _stage(self, weight: float, *, last: bool) -> None:
        """Updates at drift weight ``weight`` until the stage tolerance (the final stage: ``tolerance``) is met."""
        opt = self.options
        # half the tolerance: the final exact solve moves the residual slightly
        stage_tol = 0.5 * opt.tolerance if last else max(opt.tolerance, STAGE_TOLERANCE)
        anderson = Anderson(opt.anderson_depth, self.system.n)
        while self.iterations < opt.max_iterations:
            if self.cancel is not None and self.cancel():
                self.status = "cancelled"
                return
            A, b, c, r, res_of_A = self._frozen_system(weight)
            self.history.append(r)
            if self.progress is not None:
                self.progress(self.iterations, r)
            if r <= stage_tol:
                if last:
                    self.status = "converged"
                return
            self.iterations += 1
            if last and self._stalled(r):
                self.status = "stalled"
                return
            self.inner.update_hierarchy(A, c)  # only now: an iterate that ends a stage is never solved with
            del c  # not held while the next conductance is evaluated
            gx = self._inner_solve(A, b, r, res_of_A, weight, exact=last)
            del A, b, res_of_A
            if gx is None:  # the exact inner solve's V passed: it is the result
                self.status = "converged"
                return
            self.x = anderson.step(self.x, gx)

    def _frozen_system(self, weight: float) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray, float, np.ndarray | None]:
        """``(A, b, c, r, res)``: the system to solve for the current iterate, at conductance ``c``.

        ``c`` is ``c(x)``, relaxed by ``damping``; ``r`` is the nonlinear residual of ``x`` (with the undamped
        ``c(x)``); ``res`` = ``b - A x`` for CG when A is that undamped system, else None.
        """
        opt = self.options
        c_new = self.system.conductance(self.system.full(self.x), weight)
        # A(c(x)) into the hierarchy's fine matrix: the previous update's, not needed any more
        A, b = self.system.assemble(c_new, out=self.inner.spare_matrix())
        r, res = _residual_vector(A, b, self.x)
        if opt.damping < 1.0:
            c = c_new if self._c_prev is None else (1.0 - opt.damping) * self._c_prev + opt.damping * c_new
            self._c_prev = c
            A, b = self.system.assemble(c)
            return A, b, c, r, None
        return A, b, c_new, r, res

    def _stalled(self, r: float) -> bool:
        """Record the final stage's residual ``r`` of ``x``; True after too many updates without progress."""
        if r < STALL_FACTOR * self._best_r:
            self._best_at = self.iterations
        if r < self._best_r:
            self._best_r, self._best_x = r, self.x
        return self.iterations - self._best_at > self.stall_iterations

    def _inner_solve(self, A: sp.csr_matrix, b: np.ndarray, r: float, res_of_A: np.ndarray | None, weight: float,
                     *, exact: bool) -> np.ndarray | None:
        """``g(x)``: the inexact solve of the frozen system; None when it was the exact one and ended the iteration.

        Near the tolerance (final stage, once) the solve is the exact one; when the nonlinear residual of its V is
        within the tolerance, that V is the result (:attr:`exact`).
        """
        opt = self.options
        if self._try_exact and exact and r <= EXACT_STEP_RESIDUAL * opt.tolerance:
            self._try_exact = False
            gx = self.inner.solve(A, b, self.x, opt.linear_tolerance, 1000, res_of_A)
            A_e, b_e = self.system.assemble(self.system.conductance(self.system.full(gx), weight),
                                            out=self.inner.spare_matrix())
            r_e = _residual(A_e, b_e, gx)
            if r_e <= opt.tolerance:
                self.exact = (gx, self.x, r_e)
                return None
            return gx
        return self.inner.solve(A, b, self.x, max(INNER_FORCING * r, 0.1 * opt.linear_tolerance), INNER_MAXITER,
                                res_of_A)


def _final_solve(system: FiniteVolumeSystem, inner: MultigridSolves, options: SolverOptions, picard: _Picard,
                 nonlinear: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """The returned V, an exact solve for the conductance of the chosen iterate: (V, Fu at the cells, residual)."""
    w_used = options.drift_weight if nonlinear else 0.0
    if picard.exact is not None:
        x, x_c, residual = picard.exact
        return system.full(x), system.cell_utility(system.full(x_c), w_used), residual
    x = picard.x
    v = system.full(x)
    fu = system.cell_utility(v, w_used)
    c = system.face_utility(v, w_used) if options.face_rule == "face" else system.face_conductance(fu)
    del v
    A, b = system.assemble(c, out=inner.spare_matrix())
    if nonlinear:
        inner.update_hierarchy(A, c)
    del c
    x = inner.solve(A, b, x, options.linear_tolerance, 1000)
    v = system.full(x)
    if nonlinear:
        A_r, b_r = system.assemble(system.conductance(v, options.drift_weight), out=inner.spare_matrix())
        return v, fu, _residual(A_r, b_r, x)
    return v, fu, _residual(A, b, x)


def _residual(A: sp.csr_matrix, b: np.ndarray, x: np.ndarray) -> float:
    return _residual_vector(A, b, x)[0]


def _residual_vector(A: sp.csr_matrix, b: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
    """``||b - A x|| / ||b||`` and ``b - A x``."""
    res = b - A @ x
    nb = float(np.linalg.norm(b))
    return float(np.linalg.norm(res)) / (nb if nb > 0 else 1.0), res


def _validate_drift(ws: Workspace, drift: DriftTemplate | None) -> np.ndarray:
    if drift is None:
        return np.zeros((ws.grid.ndim, *ws.grid.shape))
    if not isinstance(drift, DriftTemplate):
        raise ValueError(f"drift must be a DriftTemplate or None, got {type(drift).__name__}")
    if drift.grid != ws.grid:
        drift = drift.on_grid(ws.grid)
    comps = np.asarray(drift.components, dtype=np.float64)  # the template's own array (not copied)
    if not np.all(np.isfinite(comps)):
        raise ValueError(f"drift field '{drift.name}' has non-finite values")
    return comps


