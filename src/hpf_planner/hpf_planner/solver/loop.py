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
from typing import TypedDict

import numpy as np
import scipy.sparse as sp
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from scipy.linalg import blas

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


class SolveControls(TypedDict, total=False):
    """The keyword arguments of a solve besides the problem: a warm start, a progress callback, a cancel poll."""

    initial: np.ndarray | None
    progress: Callable[[int, float], None] | None
    cancel: Callable[[], bool] | None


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
    problem = (workspace, drift, start, goal)
    controls: SolveControls = {"initial": initial, "progress": progress, "cancel": cancel}
    if options.face_rule != "auto":
        return _solve_once(problem, options, controls)
    # the cell rule gets half the budget, so that the face rule can still converge after a stall
    first = _solve_once(problem, replace(options, face_rule="cell-harmonic",
                                         max_iterations=max(1, options.max_iterations // 2)),
                        controls, stall_iterations=AUTO_STALL_ITERATIONS)
    left = options.max_iterations - first.iterations
    if first.converged or first.status == "cancelled" or left < 1:
        return first
    _LOG.info("cell rule %s at residual %.3g; continuing with the face rule", first.status, first.residual)
    second = _solve_once(problem, replace(options, face_rule="face", max_iterations=left),
                         {**controls, "initial": first.potential})
    best = second if (second.converged or second.residual < first.residual) else first
    return replace(
        best,
        iterations=first.iterations + second.iterations,
        seconds=first.seconds + second.seconds,
        residual_history=first.residual_history + second.residual_history,
    )


def _solve_once(problem: tuple[Workspace, DriftTemplate | None, object, object], options: SolverOptions,
                controls: SolveControls, *, stall_iterations: int = STALL_ITERATIONS) -> PotentialSolution:
    """One solve with a fixed face rule.

    ``problem`` (workspace, drift, start, goal) and ``controls`` as :func:`solve_potential` takes them.

    Ends "stalled" after more than ``stall_iterations`` updates without a new best residual below STALL_FACTOR
    times the previous best.
    """
    t0 = time.perf_counter()
    workspace, drift, start, goal = problem
    initial = controls.get("initial")
    system, s_idx, g_idx = _system(workspace, drift, start, goal, options, initial)
    nonlinear = options.utility != "harmonic" and options.drift_weight > 0.0 and system.speed_max > 0.0
    c = system.face_conductance(system.cell_utility(system.full(np.zeros(system.n)), 0.0))
    A, b = system.assemble(c)
    inner = MultigridSolves(A, c, system.n_red)
    x, stages = _first_iterate(system, inner, A, b, options, initial, nonlinear)
    del A, b, c  # the hierarchy holds A until the first update overwrites it
    picard = _Picard(system, inner, options, x, progress=controls.get("progress"), cancel=controls.get("cancel"),
                     stall_iterations=stall_iterations)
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
            A, b, c, r, res_of_A, due = self._frozen_system(weight)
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
            # only now: an iterate that ends a stage is never solved with. The conductances are not held during the
            # update (nor while the next conductance is evaluated), b not during the solve (CG gets the residual and
            # ||b||); during a Galerkin update, the largest transient, not even the residual: b is rebuilt from its
            # few nonzeros and the residual recomputed, b - A x as CG computes it (the same numbers)
            galerkin = self.inner.schedule(c, due)
            del c
            b_norm = float(blas.dnrm2(b))
            if galerkin or res_of_A is None:
                rows, values = _sparse_vector(b)
                del b, res_of_A
                self.inner.update_hierarchy(A)
                res_of_A = _b_minus_Ax(_dense_vector(self.system.n, rows, values), A, self.x)
            else:
                del b
                self.inner.update_hierarchy(A)
            exact = last and self._try_exact and r <= EXACT_STEP_RESIDUAL * opt.tolerance
            gx = self._inner_solve(A, res_of_A, b_norm, r, exact=exact)
            del A, res_of_A  # (not held while the next conductance is evaluated)
            if exact and self._exact_passed(gx, weight):  # the exact inner solve's V passed: it is the result
                self.status = "converged"
                return
            self.x = anderson.step(self.x, gx)

    def _frozen_system(
        self, weight: float,
    ) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray, float, np.ndarray | None, bool]:
        """``(A, b, c, r, res, due)``: the system to solve for the current iterate, at conductance ``c``.

        ``c`` is ``c(x)``, relaxed by ``damping``; ``r`` is the nonlinear residual of ``x`` (with the undamped
        ``c(x)``); ``res`` = ``b - A x`` for CG when A is that undamped system, else None; ``due``: whether ``c``
        calls for new coarse operators (:meth:`MultigridSolves.galerkin_due`, decided before A, b and res exist).
        """
        opt = self.options
        c_new = self.system.conductance_of(self.x, weight)
        due = opt.damping >= 1.0 and self.inner.galerkin_due(c_new)
        # A(c(x)) into the hierarchy's fine matrix: the previous update's, not needed any more
        A, b = self.system.assemble(c_new, out=self.inner.spare_matrix())
        r, res = _residual_vector(A, b, self.x)
        if opt.damping < 1.0:
            c = c_new if self._c_prev is None else (1.0 - opt.damping) * self._c_prev + opt.damping * c_new
            self._c_prev = c
            A, b = self.system.assemble(c)
            return A, b, c, r, None, self.inner.galerkin_due(c)
        return A, b, c_new, r, res, due

    def _stalled(self, r: float) -> bool:
        """Record the final stage's residual ``r`` of ``x``; True after too many updates without progress."""
        if r < STALL_FACTOR * self._best_r:
            self._best_at = self.iterations
        if r < self._best_r:
            self._best_r, self._best_x = r, self.x
        return self.iterations - self._best_at > self.stall_iterations

    def _inner_solve(self, A: sp.csr_matrix, res_of_A: np.ndarray, b_norm: float, r: float, *,
                     exact: bool) -> np.ndarray:
        """``g(x)``: the inexact solve of the frozen system, or (``exact``) the exact one, from ``x``.

        ``res_of_A`` = ``b - A x`` (overwritten), ``b_norm`` = ``||b||``. Near the tolerance (final stage, once) the
        solve is the exact one (:meth:`_exact_passed` then checks it).
        """
        opt = self.options
        if exact:
            self._try_exact = False
            return self.inner.solve(A, None, self.x, opt.linear_tolerance, 1000, res_of_A, b_norm)
        return self.inner.solve(A, None, self.x, max(INNER_FORCING * r, 0.1 * opt.linear_tolerance), INNER_MAXITER,
                                res_of_A, b_norm)

    def _exact_passed(self, gx: np.ndarray, weight: float) -> bool:
        """Whether the nonlinear residual of the exact solve's V is within the tolerance (then it is :attr:`exact`)."""
        A_e, b_e = self.system.assemble(self.system.conductance_of(gx, weight), out=self.inner.spare_matrix())
        r_e = _residual(A_e, b_e, gx)
        if r_e <= self.options.tolerance:
            self.exact = (gx, self.x, r_e)
            return True
        return False


def _final_solve(system: FiniteVolumeSystem, inner: MultigridSolves, options: SolverOptions, picard: _Picard,
                 nonlinear: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """The returned V, an exact solve for the conductance of the chosen iterate: (V, Fu at the cells, residual).

    Fu at the cells is evaluated at the end (the same numbers as for the conductance), b and the conductances are
    not held during the solve (as in :meth:`_Picard._stage`).
    """
    w_used = options.drift_weight if nonlinear else 0.0
    if picard.exact is not None:
        x, x_c, residual = picard.exact
        return system.full(x), system.cell_utility(system.full(x_c), w_used), residual
    x0 = picard.x
    c = system.conductance_of(x0, w_used)
    due = nonlinear and inner.galerkin_due(c)  # (decided before A and b exist)
    A, b = system.assemble(c, out=inner.spare_matrix())
    if nonlinear:
        inner.schedule(c, due)
    del c
    rows, values = _sparse_vector(b)
    b_norm = float(blas.dnrm2(b))
    del b
    if nonlinear:
        inner.update_hierarchy(A)
    r0 = _b_minus_Ax(_dense_vector(system.n, rows, values), A, x0)  # (as CG computes it from b)
    x = inner.solve(A, None, x0, options.linear_tolerance, 1000, r0, b_norm)
    del r0
    if nonlinear:
        A_r, b_r = system.assemble(system.conductance_of(x, options.drift_weight), out=inner.spare_matrix())
        residual = _residual(A_r, b_r, x)
        del A_r, b_r
    else:
        residual = _residual(A, _dense_vector(system.n, rows, values), x)
    return system.full(x), system.cell_utility(system.full(x0), w_used), residual


def _b_minus_Ax(b: np.ndarray, A: sp.csr_matrix, x: np.ndarray) -> np.ndarray:
    """``b - A @ x`` into the product's array (``b`` not modified): the numbers of the expression, one vector less."""
    res = np.asarray(A @ x)
    np.subtract(b, res, out=res)
    return res


def _sparse_vector(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nonzeros of ``b`` (the right-hand side has a few, at the start cell's neighbours): (positions, values)."""
    rows = np.flatnonzero(b)
    return rows, b[rows]


def _dense_vector(n: int, rows: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The vector of :func:`_sparse_vector`'s nonzeros (the same array)."""
    b = np.zeros(n)
    b[rows] = values
    return b


def _residual(A: sp.csr_matrix, b: np.ndarray, x: np.ndarray) -> float:
    return _residual_vector(A, b, x)[0]


def _residual_vector(A: sp.csr_matrix, b: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
    """``||b - A x|| / ||b||`` and ``b - A x``."""
    res = _b_minus_Ax(b, A, x)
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


