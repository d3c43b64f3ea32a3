"""The drift-aware harmonic potential solver (Masoud, eq. 8, 10 and 11).

Solves

    div( Fu(grad V, Psi) grad V ) = 0   in Omega,     V(X_s) = 1,  V(X_T) = 0,

with ``Fu = (1 - w cos)/2``, ``cos = grad V . Psi / (|grad V| |Psi|)`` (eq. 8, ``w`` the
drift weight: 0 = plain harmonic, 1 = the paper), and either zero flux through
obstacle faces and the outer boundary (eq. 10, ``boundary="neumann"``) or
``Fu = 0`` inside obstacles (eq. 11, ``boundary="zero-utility"``).

Discretisation: finite volumes on cell centres, float64. A face between two cells
carries the conductance ``c_f = Fu(g_f, Psi_f)``: the face gradient ``g_f`` has the
compact difference ``(V_b - V_a)/h`` as its normal part and the mean of the two cell
gradients as its tangential part, ``Psi_f`` is the mean drift of the two cells (option
``face_rule="cell-harmonic"``: harmonic mean of the cells' Fu instead). Cell gradients
are the mean of the two face differences along each axis (a closed face contributes 0,
the Neumann condition). The Dirichlet rows of the
start and goal cells are eliminated; the matrix ``A(c)`` is symmetric positive
definite and an M-matrix for every ``c > 0``. Free cells not connected to the goal
(enclosed pockets) are left out of the system, get ``V = 1`` and no guidance.

Nonlinearity: ``Fu`` depends on the direction of ``grad V``. The iteration is a
Picard (frozen-conductance) fixed point ``x -> A(c(x))^-1 b(c(x))``, solved inexactly
by conjugate gradients preconditioned with one algebraic multigrid hierarchy
(pyamg smoothed aggregation, aggregated once for the harmonic matrix and held as CSR; for a
new conductance the fine matrix is replaced and the Galerkin coarse operators P^T A P are
recomputed only once some face conductance moved by more than ``GALERKIN_CHANGE``), with
Anderson acceleration on ``V`` and continuation in the drift weight ``w: 0 -> w``.
A and b are linear in the face conductances: their CSR data come from two fixed sparse maps
(one pattern built once). The harmonic start of the iteration is solved to ``START_TOLERANCE``.
Every returned potential is an exact (rtol ``linear_tolerance``) linear solve with a
frozen conductance >= the floor, so it has no local minima whether or not the
nonlinear iteration converged.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pyamg
import scipy.sparse as sp
from drift_forecast.template import DriftTemplate
from scipy import ndimage
from scipy.sparse.linalg import cg

from .workspace import Workspace

__all__ = ["SolverOptions", "PotentialSolution", "solve_potential", "UTILITIES", "BOUNDARIES"]

_LOG = logging.getLogger(__name__)

UTILITIES = ("paper", "ground-speed", "harmonic", "time-optimal")
BOUNDARIES = ("neumann", "zero-utility")

#: Fu inside obstacles for eq. 11, as a fraction of ``min_conductance`` (the paper's Fu = 0, kept > 0
#: so that the matrix stays nonsingular and the obstacle cells stay in the system).
OBSTACLE_CONDUCTANCE_FACTOR = 1e-3
#: Below this fraction of the largest |grad V| (or of the largest |Psi|) a direction is undefined and cos = 0.
DIRECTION_EPS = 1e-12
#: Inner (linear) solve tolerance relative to the current nonlinear residual.
INNER_FORCING = 0.1
#: Residual at which an intermediate continuation stage hands over to the next drift weight.
STAGE_TOLERANCE = 3e-2
#: Rebuild the AMG hierarchy when one preconditioned CG solve needs more steps than this.
REBUILD_AFTER_CG = 15
#: At most this many AMG rebuilds per solve (strong drift at w near 1 would otherwise rebuild every step).
MAX_AMG_SETUPS = 3
#: CG step limit of one inexact inner solve.
INNER_MAXITER = 40
#: Stop as "stalled" when the best residual has not dropped by STALL_FACTOR for STALL_ITERATIONS updates.
STALL_FACTOR = 0.9
STALL_ITERATIONS = 15
#: Recompute the AMG coarse operators for every new conductance (keeping the aggregation).
REGALERKIN = True
#: ... but only when some face conductance changed by more than this factor (as |log(c / c_galerkin)|) since the
#: coarse operators were last computed; otherwise only the fine-level matrix is replaced (smaller changes cost a
#: few CG steps less than the Galerkin products do). The preconditioner stays a symmetric V-cycle either way.
GALERKIN_CHANGE = 0.1
#: Relative residual of the harmonic start iterate of the nonlinear iteration (only a starting guess).
START_TOLERANCE = 1e-4
FACE_RULES = ("auto", "cell-harmonic", "face")


@dataclass(frozen=True)
class SolverOptions:
    """Options of :func:`solve_potential`.

    Parameters
    ----------
    utility : str
        ``"paper"`` (eq. 8: Fu = (1 - w cos)/2), ``"ground-speed"`` (Fu = 1 - w + w g/va, with g
        the ground speed an aircraft of ``airspeed_mps`` reaches along -grad V through the wind),
        or ``"harmonic"`` (Fu = 1, drift ignored).
    drift_weight : float
        w in [0, 1]: 0 = plain harmonic, 1 = the paper's Fu. The default 0.85 keeps the flux
        ``Fu(grad V) grad V`` strongly monotone (that needs w < 2/sqrt(5) = 0.894, see the module
        notes); above it the iteration may stall and returns its best iterate, not converged.
    airspeed_mps : float
        Airspeed for ``"ground-speed"``, > 0.
    boundary : str
        ``"neumann"`` (eq. 10) or ``"zero-utility"`` (eq. 11).
    tolerance : float
        Stopping rule: relative nonlinear residual ``||A(c(V)) V - b(c(V))|| / ||b(c(V))||`` of the
        returned potential <= tolerance.
    max_iterations : int
        Budget of outer (conductance update) iterations, >= 1.
    min_conductance : float
        Floor on Fu (Fu is O(1): 1 = full utility), in (0, 1). Keeps A an M-matrix.
    anderson_depth : int
        Anderson acceleration memory (0 = plain Picard).
    continuation_steps : int
        Number of drift-weight stages w/n, 2w/n, .., w (1 = none).
    damping : float
        Conductance relaxation c <- (1 - d) c_old + d c(V), in (0, 1].
    linear_tolerance : float
        Relative residual of the final frozen-conductance solve (the returned V).
    face_rule : str
        ``"cell-harmonic"``: Fu at cells from the central-difference cell gradient, harmonic mean
        at faces; ``"face"``: Fu at each face from the face gradient (compact normal difference,
        averaged tangential part) and the mean drift of the two cells; ``"auto"`` (default): the
        cell rule, continued by the face rule when it stalls. Measured: both give nearly the same
        paths (vortex U within 10-20 %); the cell rule needs slightly fewer iterations but stalls
        in some headwinds behind obstacles, where the face rule converges.
    """

    utility: str = "paper"
    drift_weight: float = 0.85
    airspeed_mps: float = 15.0
    boundary: str = "neumann"
    tolerance: float = 1e-6
    max_iterations: int = 100
    min_conductance: float = 1e-3
    anderson_depth: int = 5
    continuation_steps: int = 2
    damping: float = 1.0
    linear_tolerance: float = 1e-10
    face_rule: str = "auto"

    def __post_init__(self) -> None:
        if self.utility not in UTILITIES:
            raise ValueError(f"utility must be one of {UTILITIES}, got {self.utility!r}")
        if self.face_rule not in FACE_RULES:
            raise ValueError(f"face_rule must be one of {FACE_RULES}, got {self.face_rule!r}")
        if self.boundary not in BOUNDARIES:
            raise ValueError(f"boundary must be one of {BOUNDARIES}, got {self.boundary!r}")
        _check_range("drift_weight", self.drift_weight, 0.0, 1.0)
        _check_range("airspeed_mps", self.airspeed_mps, 0.0, math.inf, open_low=True)
        _check_range("tolerance", self.tolerance, 0.0, 1.0, open_low=True)
        _check_range("min_conductance", self.min_conductance, 0.0, 1.0, open_low=True, open_high=True)
        _check_range("damping", self.damping, 0.0, 1.0, open_low=True)
        _check_range("linear_tolerance", self.linear_tolerance, 0.0, 1.0, open_low=True)
        for name, low in (("max_iterations", 1), ("anderson_depth", 0), ("continuation_steps", 1)):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, int | np.integer) or val < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {val!r}")


def _check_range(
    name: str, value: object, low: float, high: float, *, open_low: bool = False, open_high: bool = False
) -> None:
    """Raise ValueError naming ``name`` unless ``value`` is a real number in the range."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    ok = math.isfinite(v) or (high == math.inf and v == math.inf and False)
    ok = ok and (v > low if open_low else v >= low) and (v < high if open_high else v <= high)
    if not ok:
        lo_b, hi_b = ("(" if open_low else "["), (")" if open_high else "]")
        raise ValueError(f"{name} must be in {lo_b}{low}, {high}{hi_b}, got {value!r}")


@dataclass(frozen=True, eq=False)
class PotentialSolution:
    """Result of :func:`solve_potential`.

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
    #: utility="time-optimal" only: the unit ground-track guidance and the travel time (s) per cell
    direction: np.ndarray | None = None
    travel_time_s: np.ndarray | None = None


class _System:
    """Finite-volume structure of one workspace with fixed Dirichlet cells (no per-cell loops)."""

    def __init__(self, ws: Workspace, start: tuple[int, ...], goal: tuple[int, ...], options: SolverOptions) -> None:
        self.shape = ws.grid.shape
        self.ndim = ws.grid.ndim
        self.h = ws.grid.resolution_m
        self.options = options
        free = ws.free
        if options.boundary == "neumann":
            labels, _ = ndimage.label(free)
            if labels[start] != labels[goal]:
                raise ValueError(f"start cell {start} is not connected to goal cell {goal} through free space")
            active = labels == labels[goal]
        else:
            active = np.ones(self.shape, dtype=bool)
        self.active = active
        self.free_active = active & free
        self.obstacle_in_system = active & ~free
        n_cells = active.size
        is_dir = np.zeros(self.shape, dtype=bool)
        is_dir[start] = True
        is_dir[goal] = True
        self.v_dir = np.zeros(self.shape)
        self.v_dir[start] = 1.0
        unknown = active & ~is_dir
        self.unknown = unknown
        self.unknown_flat = np.flatnonzero(unknown)
        self.n = self.unknown_flat.size
        uidx = np.full(n_cells, -1, dtype=np.int64)
        uidx[self.unknown_flat] = np.arange(self.n)
        # faces along every array axis between two active cells
        flat = np.arange(n_cells).reshape(self.shape)
        self.face_open: list[np.ndarray] = []
        fa, fb = [], []
        for ax in range(self.ndim):
            lo = [slice(None)] * self.ndim
            hi = [slice(None)] * self.ndim
            lo[ax] = slice(0, -1)
            hi[ax] = slice(1, None)
            open_ = active[tuple(lo)] & active[tuple(hi)]
            self.face_open.append(open_)
            fa.append(flat[tuple(lo)][open_])
            fb.append(flat[tuple(hi)][open_])
        self.fa = np.concatenate(fa)
        self.fb = np.concatenate(fb)
        # world axis (x=0, y=1, z=2) normal to every face
        self.face_axis = np.concatenate([np.full(f.size, self.ndim - 1 - ax) for ax, f in enumerate(fa)])
        self.face_obstacle = (~free.ravel()[self.fa]) | (~free.ravel()[self.fb])
        ua, ub = uidx[self.fa], uidx[self.fb]
        self.ua, self.ub = ua, ub
        both = (ua >= 0) & (ub >= 0)
        self.both = both
        self.a_only = (ua >= 0) & (ub < 0)
        self.b_only = (ua < 0) & (ub >= 0)
        vd = self.v_dir.ravel()
        self.rhs_a = vd[self.fb[self.a_only]]
        self.rhs_b = vd[self.fa[self.b_only]]
        # fixed CSR pattern; perm maps the COO entries (diag, upper, lower) to CSR data
        nb = int(both.sum())
        rows = np.concatenate([np.arange(self.n), ua[both], ub[both]])
        cols = np.concatenate([np.arange(self.n), ub[both], ua[both]])
        order = sp.coo_matrix(
            (np.arange(rows.size, dtype=np.float64) + 1.0, (rows, cols)), shape=(self.n, self.n)
        ).tocsr()
        order.sort_indices()
        self.perm = order.data.astype(np.int64) - 1
        self.pattern = order
        self.n_both = nb

    # -------------------------------------------------------------- assembly
    def _build_maps(self) -> None:
        """Linear maps face conductance -> CSR data of A and -> b (A and b are linear in c)."""
        nf = self.fa.size
        faces = np.arange(nf)
        ma, mb = self.ua >= 0, self.ub >= 0
        fb_idx = faces[self.both]
        nb = fb_idx.size
        rows = np.concatenate([self.ua[ma], self.ub[mb], self.n + np.arange(nb), self.n + nb + np.arange(nb)])
        cols = np.concatenate([faces[ma], faces[mb], fb_idx, fb_idx])
        vals = np.concatenate([np.ones(int(ma.sum()) + int(mb.sum())), -np.ones(2 * nb)])
        coo_to_face = sp.csr_matrix((vals, (rows, cols)), shape=(self.n + 2 * nb, nf))
        self._data_map = coo_to_face[self.perm].tocsr()  # row k = CSR entry k
        rows_b = np.concatenate([self.ua[self.a_only], self.ub[self.b_only]])
        cols_b = np.concatenate([faces[self.a_only], faces[self.b_only]])
        self._rhs_map = sp.csr_matrix(
            (np.concatenate([self.rhs_a, self.rhs_b]), (rows_b, cols_b)), shape=(self.n, nf)
        )

    def assemble(self, c: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """A(c) and b(c) for face conductances ``c`` (one per open face): fixed CSR pattern, new data."""
        if not hasattr(self, "_data_map"):
            self._build_maps()
        A = sp.csr_matrix((self._data_map @ c, self.pattern.indices, self.pattern.indptr), shape=(self.n, self.n))
        return A, self._rhs_map @ c

    def full(self, x: np.ndarray) -> np.ndarray:
        """V on the grid from the unknowns (inactive cells = 1)."""
        v = np.where(self.active, self.v_dir, 1.0).ravel()
        v[self.unknown_flat] = x
        return v.reshape(self.shape)

    # -------------------------------------------------------------- Fu(grad V)
    def gradient(self, v: np.ndarray) -> np.ndarray:
        """Cell gradient (ndim, *shape) in world (x, y[, z]) order; closed faces count as 0."""
        out = np.empty((self.ndim, *self.shape))
        for ax in range(self.ndim):
            d = np.where(self.face_open[ax], np.diff(v, axis=ax), 0.0) / self.h
            pad = [(0, 0)] * self.ndim
            pad[ax] = (1, 1)
            dp = np.pad(d, pad)
            lo = [slice(None)] * self.ndim
            hi = [slice(None)] * self.ndim
            lo[ax] = slice(0, -1)
            hi[ax] = slice(1, None)
            out[self.ndim - 1 - ax] = 0.5 * (dp[tuple(lo)] + dp[tuple(hi)])
        return out

    def cell_utility(self, v: np.ndarray, drift: np.ndarray, speed: np.ndarray, weight: float) -> np.ndarray:
        """Fu at cells from the current V (eq. 8 or ground speed), floored; obstacles per eq. 11."""
        opt = self.options
        floor = opt.min_conductance
        if opt.utility == "harmonic" or weight == 0.0:
            fu = np.ones(self.shape)
        else:
            g = self.gradient(v)
            gnorm = np.sqrt(np.sum(g * g, axis=0))
            gmax = float(gnorm.max()) if gnorm.size else 0.0
            dot = np.sum(g * drift, axis=0)
            den = gnorm * speed
            ok = (gnorm > DIRECTION_EPS * max(gmax, 1e-300)) & (speed > DIRECTION_EPS * max(float(speed.max()), 1e-300))
            cos = np.where(ok, dot / np.where(ok, den, 1.0), 0.0)
            np.clip(cos, -1.0, 1.0, out=cos)
            if opt.utility == "paper":
                fu = 0.5 * (1.0 - weight * cos)
                fu *= 2.0  # scale so that the harmonic limit is Fu = 1 (K = 2); only ratios matter
            else:
                va = opt.airspeed_mps
                along = -speed * cos  # drift component along the motion direction -grad V
                cross2 = speed * speed * (1.0 - cos * cos)
                disc = va * va - cross2
                gs = along + np.sqrt(np.maximum(disc, 0.0))
                ratio = np.where((disc >= 0.0) & (gs > 0.0), gs / va, 0.0)
                fu = 1.0 - weight + weight * ratio
        fu = np.maximum(fu, floor)
        if opt.boundary == "zero-utility":
            fu = np.where(self.obstacle_in_system, floor * OBSTACLE_CONDUCTANCE_FACTOR, fu)
        return fu

    def utility_from(self, g: np.ndarray, drift: np.ndarray, speed: np.ndarray, weight: float) -> np.ndarray:
        """Fu from gradient vectors ``g`` (ndim, m) and drift (ndim, m) with |drift| ``speed`` (m,)."""
        opt = self.options
        gnorm = np.sqrt(np.sum(g * g, axis=0))
        gmax = float(gnorm.max(initial=0.0))
        dot = np.sum(g * drift, axis=0)
        smax = float(speed.max(initial=0.0))
        ok = (gnorm > DIRECTION_EPS * max(gmax, 1e-300)) & (speed > DIRECTION_EPS * max(smax, 1e-300))
        cos = np.where(ok, dot / np.where(ok, gnorm * speed, 1.0), 0.0)
        np.clip(cos, -1.0, 1.0, out=cos)
        if opt.utility == "paper":
            fu = 1.0 - weight * cos
        else:
            va = opt.airspeed_mps
            along = -speed * cos
            disc = va * va - speed * speed * (1.0 - cos * cos)
            gs = along + np.sqrt(np.maximum(disc, 0.0))
            ratio = np.where((disc >= 0.0) & (gs > 0.0), gs / va, 0.0)
            fu = 1.0 - weight + weight * ratio
        return np.maximum(fu, opt.min_conductance)

    def face_utility(self, v: np.ndarray, drift: np.ndarray, weight: float) -> np.ndarray:
        """Fu evaluated at every open face from the face gradient and the face drift."""
        opt = self.options
        if opt.utility == "harmonic" or weight == 0.0:
            c = np.ones(self.fa.size)
        else:
            gc = self.gradient(v).reshape(self.ndim, -1)
            g = 0.5 * (gc[:, self.fa] + gc[:, self.fb])
            vf = v.ravel()
            g[self.face_axis, np.arange(self.fa.size)] = (vf[self.fb] - vf[self.fa]) / self.h
            dc = drift.reshape(self.ndim, -1)
            p = 0.5 * (dc[:, self.fa] + dc[:, self.fb])
            c = self.utility_from(g, p, np.sqrt(np.sum(p * p, axis=0)), weight)
        if opt.boundary == "zero-utility":
            c = np.where(self.face_obstacle, opt.min_conductance * OBSTACLE_CONDUCTANCE_FACTOR, c)
        return c

    def conductance(self, v: np.ndarray, drift: np.ndarray, speed: np.ndarray, weight: float) -> np.ndarray:
        """Face conductances c(V) by the configured rule."""
        if self.options.face_rule == "face":
            return self.face_utility(v, drift, weight)
        return self.face_conductance(self.cell_utility(v, drift, speed, weight))

    def face_conductance(self, fu: np.ndarray) -> np.ndarray:
        """Harmonic mean of the two cells' Fu at every open face."""
        f = fu.ravel()
        a, b = f[self.fa], f[self.fb]
        return 2.0 * a * b / (a + b)


def _amg(A: sp.csr_matrix) -> pyamg.MultilevelSolver:
    """Smoothed-aggregation hierarchy for an SPD FV matrix."""
    return pyamg.smoothed_aggregation_solver(
        A, symmetry="symmetric", max_coarse=400, coarse_solver="splu", improve_candidates=None,
        smooth=("jacobi", {"omega": 4.0 / 3.0, "weighting": "local"}),  # no eigenvalue estimate: 2.5x faster setup
        # forward sweep before, backward after: a symmetric V-cycle (as CG needs) at half the smoothing work
        presmoother=("gauss_seidel", {"sweep": "forward"}), postsmoother=("gauss_seidel", {"sweep": "backward"}),
    )


def _regalerkin(ml: pyamg.MultilevelSolver, A: sp.csr_matrix) -> None:
    """Reuse the hierarchy's prolongators for a new matrix: recompute the coarse operators P^T A P (CSR)."""
    ml.levels[0].A = A
    for lo, hi in zip(ml.levels[:-1], ml.levels[1:]):
        hi.A = (lo.R @ (lo.A @ lo.P)).tocsr()
    ml.coarse_solver = pyamg.multilevel.coarse_grid_solver("splu")


def _to_csr(ml: pyamg.MultilevelSolver) -> pyamg.MultilevelSolver:
    """Hold every level's A, P and R as CSR (1x1 blocks here: CSR products and smoothers are faster)."""
    for lvl in ml.levels:
        for name in ("A", "P", "R"):
            m = getattr(lvl, name, None)
            if m is not None and sp.issparse(m) and m.format != "csr":
                setattr(lvl, name, m.tocsr())
    return ml


def _residual(A: sp.csr_matrix, b: np.ndarray, x: np.ndarray) -> float:
    nb = float(np.linalg.norm(b))
    return float(np.linalg.norm(A @ x - b)) / (nb if nb > 0 else 1.0)


def _validate_drift(ws: Workspace, drift: DriftTemplate | None) -> np.ndarray:
    if drift is None:
        return np.zeros((ws.grid.ndim, *ws.grid.shape))
    if not isinstance(drift, DriftTemplate):
        raise ValueError(f"drift must be a DriftTemplate or None, got {type(drift).__name__}")
    if drift.grid != ws.grid:
        drift = drift.on_grid(ws.grid)
    comps = np.asarray(drift.components, dtype=np.float64)
    if not np.all(np.isfinite(comps)):
        raise ValueError(f"drift field '{drift.name}' has non-finite values")
    return comps


def solve_potential(
    workspace: Workspace,
    drift: DriftTemplate | None,
    start: object,
    goal: object,
    options: SolverOptions = SolverOptions(),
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
        bad ``initial`` shape.

    Notes
    -----
    Stopping rule: iterate until ``r(V) = ||A(c(V)) V - b(c(V))|| / ||b(c(V))|| <= tolerance`` where
    ``c(V)`` are the face conductances from Fu(grad V) (eq. 8) and A, b the eliminated FV system.
    With ``face_rule="auto"`` (default) the cell rule runs first with half the iteration budget; if
    it stalls or runs out, the face rule continues from its best iterate with the remaining budget, and the
    result with the lower residual is returned (``options`` of the result names the rule used).
    """
    if not isinstance(options, SolverOptions):
        raise ValueError(f"options must be SolverOptions, got {type(options).__name__}")
    if options.utility == "time-optimal":  # beyond the paper: Zermelo time from a linear PDE
        from .time_optimal import solve_as_potential

        return solve_as_potential(workspace, drift, start, goal, options)
    if options.face_rule != "auto":
        return _solve_once(workspace, drift, start, goal, options, initial=initial, progress=progress, cancel=cancel)
    # the cell rule gets half the budget, so that the face rule can still converge after a stall
    first = _solve_once(
        workspace, drift, start, goal,
        replace(options, face_rule="cell-harmonic", max_iterations=max(1, options.max_iterations // 2)),
        initial=initial, progress=progress, cancel=cancel,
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
    options: SolverOptions = SolverOptions(),
    *,
    initial: np.ndarray | None = None,
    progress: Callable[[int, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> PotentialSolution:
    """One solve with a fixed face rule; arguments as :func:`solve_potential`."""
    t0 = time.perf_counter()
    if not isinstance(options, SolverOptions):
        raise ValueError(f"options must be SolverOptions, got {type(options).__name__}")
    if not isinstance(workspace, Workspace):
        raise ValueError(f"workspace must be a Workspace, got {type(workspace).__name__}")
    s_idx = workspace.require_free("start", start)
    g_idx = workspace.require_free("goal", goal)
    if s_idx == g_idx:
        raise ValueError(f"start {start!r} and goal {goal!r} are in the same cell {s_idx}")
    comps = _validate_drift(workspace, drift)
    speed = np.sqrt(np.sum(comps * comps, axis=0))
    system = _System(workspace, s_idx, g_idx, options)
    if initial is not None:
        init = np.asarray(initial, dtype=np.float64)
        if init.shape != workspace.grid.shape:
            raise ValueError(f"initial potential shape {init.shape} does not match grid {workspace.grid.shape}")
        if not np.all(np.isfinite(init[system.active])):
            raise ValueError("initial potential has non-finite values")

    weight_final = options.drift_weight
    nonlinear = options.utility != "harmonic" and weight_final > 0.0 and float(speed.max(initial=0.0)) > 0.0

    fu = system.cell_utility(system.full(np.zeros(system.n)), comps, speed, 0.0)
    c = system.face_conductance(fu)
    A, b = system.assemble(c)
    ml = _to_csr(_amg(A))
    precond = ml.aspreconditioner()

    stats = {"cg": 0, "setups": 1, "galerkin": 0}
    c_galerkin = c

    def update_hierarchy(A_k: sp.csr_matrix, c_k: np.ndarray) -> None:
        nonlocal c_galerkin
        if np.max(np.abs(np.log(c_k / c_galerkin)), initial=0.0) > GALERKIN_CHANGE:
            _regalerkin(ml, A_k)
            c_galerkin = c_k
            stats["galerkin"] += 1
        else:
            ml.levels[0].A = A_k

    def linear_solve(A_k: sp.csr_matrix, b_k: np.ndarray, x0: np.ndarray, rtol: float, maxiter: int) -> np.ndarray:
        nonlocal precond
        count = [0]

        def _cb(_xk: np.ndarray) -> None:
            count[0] += 1

        x_k, _info = cg(A_k, b_k, x0=x0, rtol=rtol, atol=0.0, maxiter=maxiter, M=precond, callback=_cb)
        stats["cg"] += count[0]
        if count[0] > REBUILD_AFTER_CG and stats["setups"] < MAX_AMG_SETUPS and not REGALERKIN:
            # the conductance has drifted far from the hierarchy's: rebuild it for the next solves
            nonlocal ml
            ml = _to_csr(_amg(A_k))
            precond = ml.aspreconditioner()
            stats["setups"] += 1
        return np.asarray(x_k)

    history: list[float] = []
    if initial is not None:
        x = np.clip(np.asarray(initial, dtype=np.float64).ravel()[system.unknown_flat], 0.0, 1.0)
        stages = [weight_final]
    else:
        x = linear_solve(A, b, np.full(system.n, 0.5), START_TOLERANCE if nonlinear else options.linear_tolerance, 500)
        n_st = options.continuation_steps if nonlinear else 1
        stages = [weight_final * (k + 1) / n_st for k in range(n_st)]

    status = "converged"
    iterations = 0
    if nonlinear:
        status = "max-iterations"
        c_prev: np.ndarray | None = None
        best_r, best_x, best_at = math.inf, x, 0
        for stage_no, w_stage in enumerate(stages):
            last_stage = stage_no == len(stages) - 1
            # half the tolerance: the final exact solve moves the residual slightly
            stage_tol = 0.5 * options.tolerance if last_stage else max(options.tolerance, STAGE_TOLERANCE)
            dx_hist: list[np.ndarray] = []
            df_hist: list[np.ndarray] = []
            x_prev: np.ndarray | None = None
            f_prev: np.ndarray | None = None
            while iterations < options.max_iterations:
                if cancel is not None and cancel():
                    status = "cancelled"
                    break
                c_new = system.conductance(system.full(x), comps, speed, w_stage)
                c = c_new if (c_prev is None or options.damping >= 1.0) else (
                    (1.0 - options.damping) * c_prev + options.damping * c_new
                )
                c_prev = c
                A, b = system.assemble(c_new)
                r = _residual(A, b, x)
                if options.damping < 1.0:
                    A, b = system.assemble(c)
                if REGALERKIN:
                    update_hierarchy(A, c)
                history.append(r)
                if progress is not None:
                    progress(iterations, r)
                if r <= stage_tol:
                    if last_stage:
                        status = "converged"
                    break
                iterations += 1
                if last_stage:
                    if r < STALL_FACTOR * best_r:
                        best_at = iterations
                    if r < best_r:
                        best_r, best_x = r, x
                    if iterations - best_at > STALL_ITERATIONS:
                        status = "stalled"
                        break
                gx = linear_solve(A, b, x, max(INNER_FORCING * r, 0.1 * options.linear_tolerance), INNER_MAXITER)
                f = gx - x
                if options.anderson_depth > 0 and x_prev is not None and f_prev is not None:
                    dx_hist.append(x - x_prev)
                    df_hist.append(f - f_prev)
                    if len(dx_hist) > options.anderson_depth:
                        dx_hist.pop(0)
                        df_hist.pop(0)
                x_prev, f_prev = x, f
                if dx_hist:
                    dF = np.stack(df_hist, axis=1)
                    dX = np.stack(dx_hist, axis=1)
                    # least squares min ||f - dF gamma|| by the (small) normal equations
                    gram = dF.T @ dF
                    gram += 1e-12 * np.trace(gram) * np.eye(gram.shape[0])
                    gamma = np.linalg.solve(gram, dF.T @ f)
                    x = np.clip(x + f - (dX + dF) @ gamma, 0.0, 1.0)
                else:
                    x = gx
            if status in ("cancelled", "stalled") or iterations >= options.max_iterations:
                break
        if status != "converged" and best_r < math.inf:
            x = best_x  # the lowest-residual iterate of the final stage
    # the returned V is the exact solve for the conductance of the chosen iterate
    fu_cur = system.cell_utility(system.full(x), comps, speed, weight_final if nonlinear else 0.0)
    c = system.conductance(system.full(x), comps, speed, weight_final if nonlinear else 0.0)
    A, b = system.assemble(c)
    if nonlinear and REGALERKIN:
        update_hierarchy(A, c)
    x = linear_solve(A, b, x, options.linear_tolerance, 1000)
    v = system.full(x)
    if nonlinear:
        A_r, b_r = system.assemble(system.conductance(v, comps, speed, weight_final))
        residual = _residual(A_r, b_r, x)
    else:
        residual = _residual(A, b, x)
    converged = residual <= options.tolerance
    if status == "converged" and not converged:
        status = "max-iterations" if iterations >= options.max_iterations else "tolerance-not-reached"
    seconds = time.perf_counter() - t0
    _LOG.info(
        "solve %s: %s after %d iterations (%d CG steps, %d AMG setups, %d Galerkin updates), residual %.3g, %.3f s",
        workspace.grid.shape, status, iterations, stats["cg"], stats["setups"], stats["galerkin"], residual, seconds,
    )
    return PotentialSolution(
        potential=v,
        conductance=fu_cur,
        converged=bool(converged),
        iterations=iterations,
        residual=float(residual),
        seconds=seconds,
        status=status,
        residual_history=tuple(history),
        start_index=s_idx,
        goal_index=g_idx,
        reachable=system.active.copy(),
        options=options,
    )
