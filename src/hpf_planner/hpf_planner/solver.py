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
(:class:`_Multigrid`: smoothed aggregation, aggregated once for the harmonic matrix and built
in CSR; for a new conductance the fine matrix is replaced and the Galerkin coarse operators
P^T A P are recomputed only once the conductances moved on average by more than
``GALERKIN_CHANGE``), with Anderson acceleration on ``V`` and continuation in the drift weight
``w: 0 -> w``. A and b are linear in the face conductances: their CSR data are gathered from the
conductances through fixed index maps (one pattern built once). The harmonic start of the
iteration is solved to ``START_TOLERANCE``.
Every returned potential is an exact (rtol ``linear_tolerance``) linear solve with a
frozen conductance >= the floor, so it has no local minima whether or not the
nonlinear iteration converged.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pyamg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from drift_forecast.template import DriftTemplate
from scipy import ndimage
from scipy.linalg import blas
from scipy.sparse import _sparsetools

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
#: For a new conductance the AMG hierarchy keeps its aggregation; its coarse operators R A P are recomputed only
#: when the face conductances moved, on average, by more than this (mean |c / c_galerkin - 1|) since they were
#: last computed; otherwise only the fine-level matrix is replaced. Measured (256^2 double gyre and vortex):
#: 3-4 Galerkin updates instead of 8-13 with a max-norm rule at 0.1, and the same CG step counts. The preconditioner
#: stays a symmetric V-cycle either way.
GALERKIN_CHANGE = 0.05
#: Relative residual of the harmonic start iterate of the nonlinear iteration (only a starting guess).
START_TOLERANCE = 1e-2
#: Strength-of-connection threshold of the aggregation (pyamg's symmetric measure |a_ij| >= theta sqrt(a_ii a_jj)).
#: The fine level is the same for any theta below 0.25 (all five-point couplings between free cells are strong; with
#: ``boundary="zero-utility"`` the obstacle couplings, ~sqrt(floor) weaker, are dropped: measured harmless, the same or
#: fewer CG steps); on the coarse levels it drops the weak far couplings that the prolongation smoothing adds, so
#: the aggregates stay compact. Measured, PCG
#: steps of the demo-map harmonic solve to 1e-10 at 256^2 / 512^2 / 1024^2: theta 0: 20 / 20 / 27; 0.03-0.1:
#: 14-16 / 15-17 / 15-17; 0.12: 16 / 16 / 25; the drift-aware solves of the six convergence drifts at 256^2 fail
#: from 0.15 on (the hierarchy, aggregated once, no longer fits their conductances).
STRENGTH_THETA = 0.05
#: In the final stage, once the nonlinear residual is <= this times the tolerance, the next inner solve is the exact
#: (``linear_tolerance``) one; if the nonlinear residual of its V is within the tolerance, that V is the result, so
#: the last update and the final exact solve are one solve. Tried once per solve (a Picard step contracts by ~0.5).
EXACT_STEP_RESIDUAL = 1.5
FACE_RULES = ("auto", "cell-harmonic", "face")
#: The flux ``Fu(grad V) grad V`` is strongly monotone (the problem is well posed; measured, the iteration then
#: converges) when ``|d log Fu / d theta| < 2`` for theta the angle between grad V and Psi: the symmetric part of
#: its Jacobian has the eigenvalues ``Fu +- |dFu/dtheta| / 2``. A utility that is steeper somewhere (the paper's
#: above w = 2/sqrt(5) = 0.894, where ``1 - w cos`` -> 0 towards the headwind direction; the ground-speed utility in
#: winds above ~0.9 va) is replaced by its monotone envelope: the smallest function above it whose log has at most
#: this slope in theta. 1.7 is the paper utility's steepest log-slope at w = 0.862 (``w / sqrt(1 - w^2)``), so the
#: paper utility at the default w = 0.85 (1.61) and every smaller weight is solved unchanged (the ground-speed
#: utility at w = 0.85 is raised once a wind exceeds 0.92 va). Measured, the six convergence drifts at 128^2 and
#: 256^2: every w = 0.95 and w = 1 solve converges in 15-35 updates with 1.7 and in 17-46 with 1.85; without the
#: envelope all twelve w = 1 solves stall near a residual of 1e-2.
MONOTONE_LOG_SLOPE = 1.7
#: Angles (0..pi) of the tabulated envelope, and (ground-speed utility) the step of its wind speeds (from 0 to the
#: largest |Psi| of the map) as a fraction of va, at most ENVELOPE_MAX_SPEEDS rows: above va the utility jumps to the
#: floor at an angle that moves with the speed, and rows va/8 apart let the interpolated envelope's slope reach 2.
ENVELOPE_ANGLES = 1025
ENVELOPE_SPEED_STEP = 1.0 / 64.0
ENVELOPE_MAX_SPEEDS = 1025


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
        w in [0, 1]: 0 = plain harmonic, 1 = the paper's Fu. The flux ``Fu(grad V) grad V`` of eq. 8
        is strongly monotone only for w < 2/sqrt(5) = 0.894; above w = 0.862 the paper utility is raised to
        its monotone envelope near the headwind direction (``MONOTONE_LOG_SLOPE``; eq. 8 itself for angles
        from the drift of 61 degrees and more at w = 1), so every w converges. The default 0.85 is eq. 8
        itself (and solves in 13 updates on the benchmark map where w = 1 needs 16-35).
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
        cell rule, continued by the face rule once it stalls (``AUTO_STALL_ITERATIONS`` updates without
        progress). Measured: both give nearly the same paths (vortex U within 10-20 %) at the same cost
        per update; the cell rule needs 2-5 fewer updates on most drifts but stalls in some headwinds,
        where the face rule converges in 7-13.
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

    def __init__(self, ws: Workspace, start: tuple[int, ...], goal: tuple[int, ...], options: SolverOptions,
                 drift: np.ndarray | None = None) -> None:
        self.shape = ws.grid.shape
        self.ndim = ws.grid.ndim
        self.h = ws.grid.resolution_m
        self.options = options
        # the solve's drift Psi (ndim, *shape), |Psi| and Psi / |Psi| (0 where |Psi| <= DIRECTION_EPS max |Psi|)
        self.drift = np.zeros((self.ndim, *self.shape)) if drift is None else drift
        self.speed = np.sqrt(np.sum(self.drift * self.drift, axis=0))
        self.speed_max = float(self.speed.max(initial=0.0))
        ok = self.speed > DIRECTION_EPS * max(self.speed_max, 1e-300)
        self.unit_drift = np.where(ok, self.drift / np.where(ok, self.speed, 1.0), 0.0)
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
        # unknowns numbered red-black: the cells of even coordinate sum first, then the odd ones, each in flat order.
        # Faces join cells of opposite colours, so the matrix is [[D_r, A_rb], [A_br, D_b]] and a lexicographic
        # Gauss-Seidel sweep is a red-black one: no row depends on the row just updated (2.5x faster per sweep than
        # flat order, where each row waits for its predecessor), and a sweep smooths as well.
        cells = np.flatnonzero(unknown)
        red = np.sum(np.unravel_index(cells, self.shape), axis=0) % 2 == 0
        self.unknown_flat = np.concatenate([cells[red], cells[~red]])
        self.n = self.unknown_flat.size
        self.n_red = int(np.count_nonzero(red))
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
        self._face_counts = [f.size for f in fa]  # open faces per array axis, in the order of fa/fb
        self.fa = np.concatenate(fa)
        self.fb = np.concatenate(fb)
        self.face_obstacle = (~free.ravel()[self.fa]) | (~free.ravel()[self.fb])
        self._build_maps(uidx)
        self._full_base = np.where(self.active, self.v_dir, 1.0).ravel()  # full() fills in the unknowns
        self._open_scale = [f * (0.5 / self.h) for f in self.face_open]  # 0.5/h on open faces, 0 on closed
        self._envelopes: dict[float, np.ndarray | None] = {}  # weight -> log Fu envelope table (None: monotone)

    # -------------------------------------------------------------- assembly
    def _build_maps(self, uidx: np.ndarray) -> None:
        """The fixed CSR pattern of A and the index maps face conductance -> CSR data of A and -> b.

        Built straight from the grid, no sort: an unknown's neighbours have the other colour and, within a colour,
        unknowns are numbered in flat order, so by increasing column a row holds its lower neighbours along axes 0,
        1, ..., then its upper ones along the last axis back to axis 0, with the diagonal first in a red row and
        last in a black one (red unknowns are numbered before black ones). Each CSR entry takes ``ext[src]``,
        ext = [-c (faces), diagonal (unknowns)]; the diagonal is the sum of the conductances of a cell's open faces
        (Dirichlet neighbours included), through an incidence matrix (a CSR product streams, where a bincount
        scatters).
        """
        nf, n, shape = self.fa.size, self.n, self.shape
        uf = self.unknown_flat
        strides = [int(np.prod(shape[ax + 1:], dtype=np.int64)) for ax in range(self.ndim)]
        # face ids per cell: up[ax] = the face to the cell + e_ax, down[ax] = the face to the cell - e_ax (-1: none)
        up, down = [], []
        first = 0
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            ids = np.full(self.face_open[ax].shape, -1, dtype=np.int64)
            ids[self.face_open[ax]] = np.arange(first, first + self._face_counts[ax])
            first += self._face_counts[ax]
            u = np.full(shape, -1, dtype=np.int64)
            u[lo] = ids
            d = np.full(shape, -1, dtype=np.int64)
            d[hi] = ids
            up.append(u.ravel()[uf])
            down.append(d.ravel()[uf])
        rows = np.arange(n)
        index = np.int32 if max(n, nf + n) < np.iinfo(np.int32).max else np.int64  # scipy's index type
        # neighbour slots by increasing column: (face, column) per unknown, -1 where there is no entry
        faces = [down[ax] for ax in range(self.ndim)] + [up[ax] for ax in reversed(range(self.ndim))]
        offsets = [-strides[ax] for ax in range(self.ndim)] + [strides[ax] for ax in reversed(range(self.ndim))]
        cols = [np.where(f >= 0, uidx[np.where(f >= 0, uf + off, 0)], -1) for f, off in zip(faces, offsets)]
        red = rows < self.n_red  # the diagonal: first in a red row, last in a black one
        cols = [np.where(red, rows, -1), *cols, np.where(red, -1, rows)]
        faces = [nf + rows, *faces, nf + rows]
        # (short-axis reductions are slow in numpy: row counts as sums of the slots' masks)
        self.pattern = _csr_from_slots(cols, [c >= 0 for c in cols], (n, n), index)
        self.pattern.has_sorted_indices = True
        self._src = np.stack(faces, axis=1)[np.stack([c >= 0 for c in cols], axis=1)]
        # the diagonal's faces by increasing face id (the summation order): lower then upper face, axis by axis
        diag_faces = [f for ax in range(self.ndim) for f in (down[ax], up[ax])]
        self._diag_map = _csr_from_slots(diag_faces, [f >= 0 for f in diag_faces], (n, nf), index)
        self._diag_map.data[:] = 1.0
        # b: conductance times the Dirichlet value across the faces between an unknown and a Dirichlet cell
        ua, ub = uidx[self.fa], uidx[self.fb]
        ra, rb = np.flatnonzero((ua >= 0) & (ub < 0)), np.flatnonzero((ua < 0) & (ub >= 0))
        vd = self.v_dir.ravel()
        rhs_vals = np.concatenate([vd[self.fb[ra]], vd[self.fa[rb]]])
        self._rhs_map = sp.csr_matrix((rhs_vals, (np.concatenate([ua[ra], ub[rb]]), np.concatenate([ra, rb]))),
                                      shape=(n, nf))

    def assemble(self, c: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """A(c) and b(c) for face conductances ``c`` (one per open face): fixed CSR pattern, new data."""
        n = self.n
        ext = np.empty(c.size + n)
        np.negative(c, out=ext[: c.size])
        ext[c.size :] = self._diag_map @ c
        A = sp.csr_matrix((ext[self._src], self.pattern.indices, self.pattern.indptr), shape=(n, n))
        return A, self._rhs_map @ c

    def full(self, x: np.ndarray) -> np.ndarray:
        """V on the grid from the unknowns (inactive cells = 1)."""
        v = self._full_base.copy()
        v[self.unknown_flat] = x
        return v.reshape(self.shape)

    # -------------------------------------------------------------- Fu(grad V)
    def _slices(self, ax: int) -> tuple[tuple[slice, ...], tuple[slice, ...]]:
        lo = [slice(None)] * self.ndim
        hi = [slice(None)] * self.ndim
        lo[ax] = slice(0, -1)
        hi[ax] = slice(1, None)
        return tuple(lo), tuple(hi)

    def gradient(self, v: np.ndarray) -> np.ndarray:
        """Cell gradient (ndim, *shape) in world (x, y[, z]) order; closed faces count as 0."""
        out = np.empty((self.ndim, *self.shape))
        for ax in range(self.ndim):
            d = np.diff(v, axis=ax)
            d *= self._open_scale[ax]
            g = out[self.ndim - 1 - ax]
            # g = d padded by a zero face on both ends along ax, the two faces of every cell summed
            if self.shape[ax] < 2:
                g.fill(0.0)
                continue

            def along(sl: slice, ax: int = ax) -> tuple[slice, ...]:
                return tuple(sl if k == ax else slice(None) for k in range(self.ndim))

            np.add(d[along(slice(0, -1))], d[along(slice(1, None))], out=g[along(slice(1, -1))])
            g[along(slice(0, 1))] = d[along(slice(0, 1))]
            g[along(slice(-1, None))] = d[along(slice(-1, None))]
        return out

    def cell_cos(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cos(grad V, Psi) at cells and |grad V| (cos = 0 where either direction is undefined)."""
        gnorm = np.sqrt(np.einsum("i...,i...->...", g, g))
        gmax = float(gnorm.max(initial=0.0))
        dot = np.einsum("i...,i...->...", g, self.unit_drift)
        ok = gnorm > DIRECTION_EPS * max(gmax, 1e-300)
        cos = np.divide(dot, gnorm, out=np.zeros_like(dot), where=ok)
        np.clip(cos, -1.0, 1.0, out=cos)
        return cos, gnorm

    def raw_utility_of_cos(self, cos: np.ndarray, speed: np.ndarray, weight: float) -> np.ndarray:
        """Fu as a function of cos(grad V, Psi) (eq. 8 scaled to Fu = 1 in still air, or ground speed), unfloored."""
        if self.options.utility == "paper":
            # eq. 8, (1 - w cos)/2, times K = 2 so that the harmonic limit is Fu = 1; only ratios matter
            return 1.0 - weight * cos
        va = self.options.airspeed_mps
        along = -speed * cos  # drift component along the motion direction -grad V
        disc = va * va - speed * speed * (1.0 - cos * cos)
        gs = along + np.sqrt(np.maximum(disc, 0.0))
        ratio = np.where((disc >= 0.0) & (gs > 0.0), gs / va, 0.0)
        return 1.0 - weight + weight * ratio

    def _envelope_table(self, weight: float) -> np.ndarray | None:
        """Log of the floored utility's monotone envelope on (wind speeds, angles); None if nothing is raised."""
        if weight not in self._envelopes:
            theta = np.linspace(0.0, math.pi, ENVELOPE_ANGLES)
            if self.options.utility == "paper":
                speeds = np.zeros(1)
            else:
                step = ENVELOPE_SPEED_STEP * self.options.airspeed_mps
                rows = min(ENVELOPE_MAX_SPEEDS, max(2, math.ceil(self.speed_max / step) + 1))
                speeds = np.linspace(0.0, self.speed_max, rows)
            raw = self.raw_utility_of_cos(np.cos(theta)[None, :], speeds[:, None], weight)
            log_raw = np.log(np.maximum(raw, self.options.min_conductance))
            env = monotone_envelope(log_raw, theta[1] - theta[0])
            self._envelopes[weight] = env if np.any(env > log_raw + 1e-12) else None
        return self._envelopes[weight]

    def utility_of_cos(self, cos: np.ndarray, speed: np.ndarray, weight: float) -> np.ndarray:
        """Fu as a function of cos(grad V, Psi), unfloored.

        Raised to its monotone envelope where it is steeper than MONOTONE_LOG_SLOPE (see there).
        """
        raw = self.raw_utility_of_cos(cos, speed, weight)
        table = self._envelope_table(weight)
        if table is None:
            return raw
        # bilinear in (wind speed, angle) of the log table (callers pass a finite cos; NaN would index out of it)
        pos = np.arccos(np.nan_to_num(np.clip(cos, -1.0, 1.0))) * ((table.shape[1] - 1) / math.pi)
        i = np.minimum(pos.astype(np.intp), table.shape[1] - 2)
        t = pos - i
        smax = self.speed_max
        if table.shape[0] == 1 or smax <= 0.0:
            row = table[0]
            log_env = row[i] * (1.0 - t) + row[i + 1] * t
        else:
            spos = np.clip(speed * ((table.shape[0] - 1) / smax), 0.0, table.shape[0] - 1)
            j = np.minimum(spos.astype(np.intp), table.shape[0] - 2)
            u = spos - j
            flat = table.ravel()
            k = j * table.shape[1] + i
            n = table.shape[1]
            log_env = ((flat[k] * (1.0 - t) + flat[k + 1] * t) * (1.0 - u)
                       + (flat[k + n] * (1.0 - t) + flat[k + n + 1] * t) * u)
        return np.maximum(raw, np.exp(log_env))

    def cell_utility(self, v: np.ndarray, weight: float) -> np.ndarray:
        """Fu at cells from the current V (eq. 8 or ground speed), floored; obstacles per eq. 11."""
        opt = self.options
        floor = opt.min_conductance
        if opt.utility == "harmonic" or weight == 0.0:
            fu = np.ones(self.shape)
        else:
            cos, _ = self.cell_cos(self.gradient(v))
            fu = self.utility_of_cos(cos, self.speed, weight)
        fu = np.maximum(fu, floor)
        if opt.boundary == "zero-utility":
            fu = np.where(self.obstacle_in_system, floor * OBSTACLE_CONDUCTANCE_FACTOR, fu)
        return fu

    @functools.cached_property
    def _face_drift(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean drift of the two cells at every open face: unit direction and magnitude.

        Unit direction (ndim, faces), 0 where |Psi_f| is below DIRECTION_EPS of the largest; magnitude (faces,).
        Fixed per solve; computed on first use.
        """
        d = self.drift.reshape(self.ndim, -1)
        p = d[:, self.fa]
        p += d[:, self.fb]
        p *= 0.5
        speed = np.sqrt(np.einsum("i...,i...->...", p, p))
        ok = speed > DIRECTION_EPS * max(float(speed.max(initial=0.0)), 1e-300)
        unit = np.divide(p, speed, out=np.zeros_like(p), where=ok)
        return unit, speed

    def face_gradient(self, v: np.ndarray) -> np.ndarray:
        """The gradient of V at every open face (ndim, faces; order of ``fa``/``fb``; world order).

        Normal part: the compact difference ``(V_b - V_a)/h``; tangential part: the mean of the two cell gradients.
        """
        gc = self.gradient(v)
        out = np.empty((self.ndim, self.fa.size))
        start = 0
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            open_ = self.face_open[ax]
            stop = start + self._face_counts[ax]
            normal = self.ndim - 1 - ax
            for k in range(self.ndim):
                if k == normal:
                    out[k, start:stop] = (v[hi][open_] - v[lo][open_]) / self.h
                else:
                    out[k, start:stop] = 0.5 * (gc[k][lo][open_] + gc[k][hi][open_])
            start = stop
        return out

    def face_utility(self, v: np.ndarray, weight: float) -> np.ndarray:
        """Fu evaluated at every open face from the face gradient and the face drift."""
        opt = self.options
        if opt.utility == "harmonic" or weight == 0.0:
            c = np.ones(self.fa.size)
        else:
            g = self.face_gradient(v)
            unit, speed = self._face_drift
            gnorm = np.sqrt(np.einsum("i...,i...->...", g, g))
            ok = gnorm > DIRECTION_EPS * max(float(gnorm.max(initial=0.0)), 1e-300)
            dot = np.einsum("i...,i...->...", g, unit)
            cos = np.divide(dot, gnorm, out=np.zeros_like(dot), where=ok)
            np.clip(cos, -1.0, 1.0, out=cos)
            c = np.maximum(self.utility_of_cos(cos, speed, weight), opt.min_conductance)
        if opt.boundary == "zero-utility":
            c = np.where(self.face_obstacle, opt.min_conductance * OBSTACLE_CONDUCTANCE_FACTOR, c)
        return c

    def conductance(self, v: np.ndarray, weight: float) -> np.ndarray:
        """Face conductances c(V) by the configured rule."""
        if self.options.face_rule == "face":
            return self.face_utility(v, weight)
        return self.face_conductance(self.cell_utility(v, weight))

    def face_conductance(self, fu: np.ndarray) -> np.ndarray:
        """Harmonic mean of the two cells' Fu (> 0) at every open face (order of ``fa``/``fb``): 2 / (1/a + 1/b)."""
        inv = np.reciprocal(np.asarray(fu, dtype=np.float64).ravel())
        c = inv[self.fa]
        c += inv[self.fb]
        np.divide(2.0, c, out=c)
        return c


def monotone_envelope(log_fu: np.ndarray, step: float, slope: float = MONOTONE_LOG_SLOPE) -> np.ndarray:
    """The smallest function >= ``log_fu`` (last axis: equally spaced angles, ``step`` apart) with slope <= ``slope``.

    ``out[k] = max_j (log_fu[j] - slope |k - j| step)``, by a running maximum in each direction.
    """
    lf = np.asarray(log_fu, dtype=np.float64)
    ramp = slope * step * np.arange(lf.shape[-1])
    forward = np.maximum.accumulate(lf + ramp, axis=-1) - ramp
    backward = (np.maximum.accumulate((lf - ramp)[..., ::-1], axis=-1))[..., ::-1] + ramp
    return np.maximum(forward, backward)


def _csr_from_slots(slots: list[np.ndarray], present: list[np.ndarray], shape: tuple[int, int],
                    index: type) -> sp.csr_matrix:
    """CSR matrix with, in row r, the columns ``slots[k][r]`` where ``present[k][r]``, in slot order (data 0)."""
    counts: np.ndarray = np.zeros(shape[0], dtype=index)
    for m in present:
        counts += m
    indptr: np.ndarray = np.zeros(shape[0] + 1, dtype=index)
    np.cumsum(counts, out=indptr[1:])
    indices = np.stack(slots, axis=1)[np.stack(present, axis=1)].astype(index)
    return sp.csr_matrix((np.zeros(indices.size), indices, indptr), shape=shape)


class _Multigrid:
    """Smoothed-aggregation multigrid for an SPD FV M-matrix: hierarchy built in CSR, lean V-cycle, PCG.

    The hierarchy is the one of ``pyamg.smoothed_aggregation_solver(A, symmetry="symmetric",
    smooth=("jacobi", {"omega": 4/3, "weighting": "local"}), improve_candidates=None, max_coarse=400)``:
    symmetric strength with theta = ``STRENGTH_THETA``, pyamg's standard aggregation, the tentative prolongator of
    the constant candidate carried level to level, one Jacobi smoothing step with the Gershgorin row weights
    ``omega / sum_j |a_ij|`` (no eigenvalue estimate), Galerkin coarse operators, an exact LU on the coarsest
    level. pyamg's generic path holds every operator as 1x1-block BSR, whose ``abs`` and products cost 3x this
    setup here, and its cycle computes two extra fine-level residuals per application; here pyamg supplies the
    aggregation and Gauss-Seidel kernels and the products are CSR. The V-cycle starts from zero with a forward
    Gauss-Seidel sweep and ends with a backward one, so it is a symmetric positive definite preconditioner
    (as CG needs) at half the smoothing work of symmetric sweeps. On the solver's red-black numbered fine matrix
    (``_System``) these sweeps are red-black ones.

    For a new conductance, :meth:`update` replaces the fine matrix and recomputes the coarse operators
    ``R A P`` (keeping the aggregation) only when asked to.
    """

    def __init__(self, A: sp.csr_matrix, max_coarse: int = 400, omega: float = 4.0 / 3.0, n_red: int = 0) -> None:
        self.A: list[sp.csr_matrix] = [A]
        self.P: list[sp.csr_matrix] = []
        self.R: list[sp.csr_matrix] = []
        # the Galerkin products by kind: (structural entries, copies of the factors' index arrays it was counted for)
        self._product_nnz: dict[int, tuple[int, tuple[np.ndarray, ...]]] = {}
        cand = np.ones(A.shape[0])
        while A.shape[0] > max_coarse:
            n = A.shape[0]
            aggregate = _standard_aggregates(A)
            n_agg = int(aggregate.max(initial=-1)) + 1
            if n_agg == 0 or n_agg >= n:
                break  # nothing left to coarsen
            # tentative prolongator: cell i -> its aggregate, the candidate normalised per aggregate (none if isolated)
            kept = aggregate >= 0
            norm = np.sqrt(np.bincount(aggregate[kept], weights=cand[kept] ** 2, minlength=n_agg))
            t_indptr = np.zeros(n + 1, dtype=A.indptr.dtype)
            np.cumsum(kept, out=t_indptr[1:])
            t_indices = aggregate[kept]
            tent = sp.csr_matrix((cand[kept] / norm[t_indices], t_indices, t_indptr), shape=(n, n_agg))
            cand = norm
            absrow = np.zeros(A.shape[0])  # sum_j |a_ij| as a product with |A| (abs(A).sum copies A twice)
            _sparsetools.csr_matvec(A.shape[0], A.shape[1], A.indptr, A.indices, np.abs(A.data), np.ones(A.shape[1]),
                                    absrow)
            weight = np.divide(omega, absrow, out=np.zeros_like(absrow), where=absrow > 0)
            smooth = (A @ tent).tocsr()
            smooth.data *= -np.repeat(weight, np.diff(smooth.indptr))  # -omega D^-1 A T, rows scaled in place
            P = (tent + smooth).tocsr()
            R = P.T.tocsr()
            level = len(self.P)
            A = self._product(2 * level + 1, R, self._product(2 * level, A, P))
            self.P.append(P)
            self.R.append(R)
            self.A.append(A)
        # a red-black fine level (see ``n_red``): the red rows' restriction R[:, :n_red] and their inverse diagonal
        self.n_red = n_red if len(self.A) > 1 and _red_black_split(self.A[0], n_red) else 0
        if self.n_red:
            self._r_red = self.P[0][: self.n_red].T.tocsr()
            self._inv_red = 1.0 / self.A[0].data[self.A[0].indptr[: self.n_red]]
        # strict upper triangle U of every smoothed level (not needed on a red-black fine level): its CSR pattern
        # (indices, indptr, positions in A.data), the pattern of A it was taken from, and its data
        self._upper: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._upper_of: list[tuple[np.ndarray, np.ndarray]] = []
        self._upper_data: list[np.ndarray] = []
        for level in range(len(self.A) - 1):
            A = self.A[level]
            self._upper.append(_strict_upper(A) if level or not self.n_red else _NO_UPPER)
            self._upper_of.append((A.indices, A.indptr))
            self._upper_data.append(A.data[self._upper[level][2]])
        self._factor()

    def _factor(self) -> None:
        self._coarse = spla.splu(self.A[-1].tocsc())

    def _same_pattern(self, level: int) -> bool:
        """Whether ``A[level]`` has the pattern its U (or, on a red-black fine level, its split) was taken from."""
        A = self.A[level]
        indices, indptr = self._upper_of[level]
        return _same_array(A.indptr, indptr) and _same_array(A.indices, indices)

    def _refresh_upper(self, level: int) -> None:
        """U's data for a new ``A[level]`` (its pattern again only if A's pattern changed)."""
        A = self.A[level]
        if not self._same_pattern(level):
            self._upper[level] = _strict_upper(A)
            self._upper_of[level] = (A.indices, A.indptr)
        self._upper_data[level] = A.data[self._upper[level][2]]

    def update(self, A: sp.csr_matrix, *, galerkin: bool) -> None:
        """Use ``A`` as the fine matrix; with ``galerkin`` also recompute every coarse operator."""
        self.A[0] = A
        if len(self.A) > 1:
            if self.n_red and not self._same_pattern(0):
                if _red_black_split(A, self.n_red):
                    self._upper_of[0] = (A.indices, A.indptr)
                else:  # a new pattern without the split: the general cycle (its U is built just below)
                    self.n_red = 0
            if self.n_red:
                self._inv_red = 1.0 / A.data[A.indptr[: self.n_red]]
            else:
                self._refresh_upper(0)
        if galerkin:
            for k, (P, R) in enumerate(zip(self.P, self.R)):
                self.A[k + 1] = self._product(2 * k + 1, R, self._product(2 * k, self.A[k], P))
                if k + 1 < len(self.A) - 1:
                    self._refresh_upper(k + 1)
            self._factor()

    def _product(self, key: int, A: sp.csr_matrix, B: sp.csr_matrix) -> sp.csr_matrix:
        """``A @ B`` (CSR) through scipy's kernels, for the Galerkin updates of fixed factor patterns.

        scipy counts the product's structural entries (a symbolic pass), then fills it and drops the exact zeros.
        The count depends on the patterns only, so it is kept per kind of product (``key``) with the factor patterns
        it was made for, and a later product of the same patterns runs only the filling kernel (the same result).
        """
        if A.shape[1] != B.shape[0]:  # the kernel does not check (it would read past B's row pointers)
            raise ValueError(f"matrix product of shapes {A.shape} and {B.shape}")
        m, n = A.shape[0], B.shape[1]
        patterns = (A.indptr, A.indices, B.indptr, B.indices)
        index = A.indptr.dtype
        if any(x.dtype != index for x in patterns):
            return (A @ B).tocsr()
        cached = self._product_nnz.get(key)
        # compared by content with private copies: the kernel writes up to ``bound`` entries, so a stale count
        # (a factor pattern changed in place) must never pass
        if cached is None or not all(x.size == y.size and np.array_equal(x, y) for x, y in zip(patterns, cached[1])):
            bound = int(_sparsetools.csr_matmat_maxnnz(m, n, *patterns))
            cached = (bound, tuple(x.copy() for x in patterns))
            self._product_nnz[key] = cached
        bound = cached[0]
        if bound >= np.iinfo(index).max:
            return (A @ B).tocsr()
        indptr = np.empty(m + 1, dtype=index)
        indices = np.empty(bound, dtype=index)
        data = np.empty(bound)
        _sparsetools.csr_matmat(m, n, A.indptr, A.indices, A.data, B.indptr, B.indices, B.data, indptr, indices, data)
        nnz = int(indptr[-1])
        return sp.csr_matrix((data[:nnz], indices[:nnz], indptr), shape=(m, n))

    @property
    def levels(self) -> int:
        return len(self.A)

    def vcycle(self, b: np.ndarray, level: int = 0) -> np.ndarray:
        """One V-cycle for A x = b from x = 0.

        After the forward Gauss-Seidel sweep from zero, ``(D + L) x = b``, so the residual is ``-U x`` (U the strict
        upper triangle): half a matrix product. Products go straight to scipy's CSR kernel (it accumulates).

        On a red-black fine level (``n_red``) the forward sweep's red half is a diagonal scaling of b (x = 0 there),
        and its residual vanishes on the black rows (they were solved last, with nothing after them): the residual is
        ``b_r - A_r x`` on the red rows (``A_r`` their rows of A), restricted by R's red columns; the same operations
        without the zero terms.
        """
        if level == len(self.A) - 1:
            return np.asarray(self._coarse.solve(b))
        A = self.A[level]
        n = b.size
        nr = self.n_red if level == 0 else 0
        if nr:
            x = np.empty_like(b)
            np.multiply(b[:nr], self._inv_red, out=x[:nr])
            x[nr:] = 0.0
            pyamg.amg_core.gauss_seidel(A.indptr, A.indices, A.data, x, b, nr, n, 1)
            ux = np.zeros(nr)
            _sparsetools.csr_matvec(nr, n, A.indptr[: nr + 1], A.indices, A.data, x, ux)
            ux -= b[:nr]  # A_r x - b_r = -(residual), as U x is below
            R = self._r_red
        else:
            u_indices, u_indptr, _ = self._upper[level]
            x = np.zeros_like(b)
            pyamg.amg_core.gauss_seidel(A.indptr, A.indices, A.data, x, b, 0, n, 1)
            ux = np.zeros(n)
            _sparsetools.csr_matvec(n, n, u_indptr, u_indices, self._upper_data[level], x, ux)
            R = self.R[level]
        nc = R.shape[0]
        rc = np.zeros(nc)
        _sparsetools.csr_matvec(nc, ux.size, R.indptr, R.indices, R.data, ux, rc)
        np.negative(rc, out=rc)  # R (b - A x) = -R U x
        ec = self.vcycle(rc, level + 1)
        P = self.P[level]
        _sparsetools.csr_matvec(n, nc, P.indptr, P.indices, P.data, ec, x)  # x += P ec
        pyamg.amg_core.gauss_seidel(A.indptr, A.indices, A.data, x, b, n - 1, -1, -1)
        return x

    def pcg(self, b: np.ndarray, x0: np.ndarray, rtol: float, maxiter: int,
            r0: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """Preconditioned CG for the fine matrix until ``||b - A x|| <= rtol ||b||``; returns (x, steps).

        ``r0``, when given, is ``b - A x0`` (computed by the caller; overwritten).
        """
        A = self.A[0]
        n = b.size
        x = np.array(x0, dtype=np.float64)
        r = b - A @ x if r0 is None else r0
        target = rtol * float(blas.dnrm2(b))
        if float(blas.dnrm2(r)) <= target:
            return x, 0
        z = self.vcycle(r)
        p = z.copy()
        rz = float(blas.ddot(r, z))
        q = np.empty(n)
        for step in range(1, maxiter + 1):
            q.fill(0.0)
            _sparsetools.csr_matvec(n, n, A.indptr, A.indices, A.data, p, q)  # q = A p
            alpha = rz / float(blas.ddot(p, q))
            x = blas.daxpy(p, x, a=alpha)  # in place (contiguous float64)
            r = blas.daxpy(q, r, a=-alpha)
            if float(blas.dnrm2(r)) <= target:
                return x, step
            z = self.vcycle(r)
            rz_new = float(blas.ddot(r, z))
            p = blas.dscal(rz_new / rz, p)
            p = blas.daxpy(z, p)
            rz = rz_new
        return x, maxiter


def _standard_aggregates(A: sp.csr_matrix) -> np.ndarray:
    """The aggregate of every row (-1: isolated) by pyamg's standard aggregation of the symmetric strength graph.

    The kernels of ``pyamg.aggregation.standard_aggregation(symmetric_strength_of_connection(A, STRENGTH_THETA))``
    without the wrappers' work on the strength values (absolute values, row scaling), which the aggregation, reading
    only the graph, does not use.
    """
    n = A.shape[0]
    sp_ptr = np.empty_like(A.indptr)
    sp_idx = np.empty_like(A.indices)
    pyamg.amg_core.symmetric_strength_of_connection(n, STRENGTH_THETA, A.indptr, A.indices, A.data, sp_ptr, sp_idx,
                                                    np.empty_like(A.data))
    aggregate = np.empty(n, dtype=A.indptr.dtype)
    roots = np.empty(n, dtype=A.indptr.dtype)
    pyamg.amg_core.standard_aggregation(n, sp_ptr, sp_idx, aggregate, roots)
    return aggregate


_NO_UPPER = (np.zeros(0, dtype=np.int32), np.zeros(1, dtype=np.int32), np.zeros(0, dtype=np.int64))


def _red_black_split(A: sp.csr_matrix, n_red: int) -> bool:
    """True when the first ``n_red`` rows of ``A`` hold their diagonal first and otherwise only columns >= n_red.

    That is ``A = [[D_r, A_rb], [A_br, A_bb]]`` with D_r diagonal (and nonzero), the form :meth:`_Multigrid.vcycle`
    exploits; ``A_bb`` must then also be diagonal for the black half of a sweep to be exact, which holds for the
    solver's red-black numbered FV matrix (faces join opposite colours), checked here as well.
    """
    n = A.shape[0]
    if not 0 < n_red < n:
        return False
    counts = np.diff(A.indptr)
    if np.any(counts == 0):
        return False
    rows = np.repeat(np.arange(n), counts)
    diag = A.indices == rows
    first = A.indptr[:-1]
    red = rows < n_red
    return bool(
        np.all(diag[first[:n_red]])
        and np.all(A.data[first[:n_red]] != 0.0)
        and np.all(diag[red] | (A.indices[red] >= n_red))
        and np.all(diag[~red] | (A.indices[~red] < n_red))
    )


def _same_array(x: np.ndarray, y: np.ndarray) -> bool:
    """Equal index arrays; the same memory (scipy wraps the fixed fine pattern in new views) without comparing."""
    return x.size == y.size and (x.ctypes.data == y.ctypes.data or bool(np.array_equal(x, y)))


def _strict_upper(A: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR pattern of the strict upper triangle of ``A``: (indices, indptr, positions of its entries in A.data)."""
    n = A.shape[0]
    rows = np.repeat(np.arange(n), np.diff(A.indptr))
    upper = np.flatnonzero(A.indices > rows)
    indptr = np.zeros(n + 1, dtype=A.indptr.dtype)
    np.cumsum(np.bincount(rows[upper], minlength=n), out=indptr[1:])
    return A.indices[upper], indptr, upper


def _needs_galerkin(c: np.ndarray, inv_c_galerkin: np.ndarray) -> bool:
    """True when the face conductances moved so far from those of the coarse operators that recomputing pays.

    ``inv_c_galerkin`` = 1 / (the conductances of the coarse operators); the measure is mean |c / c_galerkin - 1|.
    """
    if not c.size:
        return False
    ratio = c * inv_c_galerkin
    ratio -= 1.0
    np.abs(ratio, out=ratio)
    return bool(ratio.mean() > GALERKIN_CHANGE)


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
    it stalls (``AUTO_STALL_ITERATIONS`` updates without a 10 % better residual) or runs out, the face rule
    continues from its best iterate with the remaining budget, and the result with the lower residual is returned
    (``options`` of the result names the rule used).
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
    options: SolverOptions = SolverOptions(),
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
    if not isinstance(options, SolverOptions):
        raise ValueError(f"options must be SolverOptions, got {type(options).__name__}")
    if not isinstance(workspace, Workspace):
        raise ValueError(f"workspace must be a Workspace, got {type(workspace).__name__}")
    s_idx = workspace.require_free("start", start)
    g_idx = workspace.require_free("goal", goal)
    if s_idx == g_idx:
        raise ValueError(f"start {start!r} and goal {goal!r} are in the same cell {s_idx}")
    system = _System(workspace, s_idx, g_idx, options, _validate_drift(workspace, drift))
    if initial is not None:
        init = np.asarray(initial, dtype=np.float64)
        if init.shape != workspace.grid.shape:
            raise ValueError(f"initial potential shape {init.shape} does not match grid {workspace.grid.shape}")
        if not np.all(np.isfinite(init[system.active])):
            raise ValueError("initial potential has non-finite values")

    weight_final = options.drift_weight
    nonlinear = options.utility != "harmonic" and weight_final > 0.0 and system.speed_max > 0.0

    fu = system.cell_utility(system.full(np.zeros(system.n)), 0.0)
    c = system.face_conductance(fu)
    A, b = system.assemble(c)
    mg = _Multigrid(A, n_red=system.n_red)
    stats = {"cg": 0, "galerkin": 0}
    inv_c_galerkin = 1.0 / c

    def update_hierarchy(A_k: sp.csr_matrix, c_k: np.ndarray) -> None:
        nonlocal inv_c_galerkin
        galerkin = _needs_galerkin(c_k, inv_c_galerkin)
        mg.update(A_k, galerkin=galerkin)
        if galerkin:
            inv_c_galerkin = 1.0 / c_k
            stats["galerkin"] += 1

    def linear_solve(A_k: sp.csr_matrix, b_k: np.ndarray, x0: np.ndarray, rtol: float, maxiter: int,
                     r0: np.ndarray | None = None) -> np.ndarray:
        if mg.A[0] is not A_k:
            mg.update(A_k, galerkin=False)
        x_k, steps = mg.pcg(b_k, x0, rtol, maxiter, r0)
        stats["cg"] += steps
        return x_k

    history: list[float] = []
    if initial is not None:
        x = np.clip(np.asarray(initial, dtype=np.float64).ravel()[system.unknown_flat], 0.0, 1.0)
        stages = [weight_final]
    else:
        x = linear_solve(A, b, np.full(system.n, 0.5), START_TOLERANCE if nonlinear else options.linear_tolerance, 500)
        n_st = options.continuation_steps if nonlinear else 1
        stages = [weight_final * (k + 1) / n_st for k in range(n_st - 1)] + [weight_final]  # the last exactly w

    status = "converged"
    iterations = 0
    # (exact solve, iterate whose conductance it used, its nonlinear residual) when an inner solve ended the iteration
    exact_result: tuple[np.ndarray, np.ndarray, float] | None = None
    if nonlinear:
        status = "max-iterations"
        try_exact = options.damping >= 1.0  # with damping the solved conductance is not c(iterate)
        c_prev: np.ndarray | None = None
        best_r, best_x, best_at = math.inf, x, 0
        for stage_no, w_stage in enumerate(stages):
            last_stage = stage_no == len(stages) - 1
            # half the tolerance: the final exact solve moves the residual slightly
            stage_tol = 0.5 * options.tolerance if last_stage else max(options.tolerance, STAGE_TOLERANCE)
            depth = options.anderson_depth
            # Anderson history, ring buffers of rows: dF = f - f_prev and dG = (x - x_prev) + dF = g(x) - g(x_prev)
            dG = np.empty((depth, system.n))
            dF = np.empty((depth, system.n))
            gram_full = np.zeros((depth, depth))  # dF dF^T, one row and column updated per new entry
            filled = 0
            gx_prev: np.ndarray | None = None
            f_prev: np.ndarray | None = None
            while iterations < options.max_iterations:
                if cancel is not None and cancel():
                    status = "cancelled"
                    break
                c_new = system.conductance(system.full(x), w_stage)
                c = c_new if (c_prev is None or options.damping >= 1.0) else (
                    (1.0 - options.damping) * c_prev + options.damping * c_new
                )
                c_prev = c
                A, b = system.assemble(c_new)
                r, res = _residual_vector(A, b, x)
                res_of_A: np.ndarray | None = res  # b - A x of the system solved below (reused by CG)
                if options.damping < 1.0:
                    A, b = system.assemble(c)
                    res_of_A = None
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
                    if iterations - best_at > stall_iterations:
                        status = "stalled"
                        break
                update_hierarchy(A, c)  # only now: an iterate that ends a stage is never solved with
                # near the tolerance the inner solve is the exact one; when its V passes, it is the result
                exact = try_exact and last_stage and r <= EXACT_STEP_RESIDUAL * options.tolerance
                if exact:
                    try_exact = False
                    gx = linear_solve(A, b, x, options.linear_tolerance, 1000, res_of_A)
                    A_e, b_e = system.assemble(system.conductance(system.full(gx), w_stage))
                    r_e = _residual(A_e, b_e, gx)
                    if r_e <= options.tolerance:
                        exact_result = (gx, x, r_e)
                        status = "converged"
                        break
                else:
                    gx = linear_solve(
                        A, b, x, max(INNER_FORCING * r, 0.1 * options.linear_tolerance), INNER_MAXITER, res_of_A
                    )
                f = gx - x
                if depth > 0 and gx_prev is not None and f_prev is not None:
                    col = filled % depth
                    np.subtract(f, f_prev, out=dF[col])
                    np.subtract(gx, gx_prev, out=dG[col])
                    filled += 1
                    row = dF[: min(filled, depth)] @ dF[col]
                    gram_full[col, : row.size] = row
                    gram_full[: row.size, col] = row
                gx_prev, f_prev = gx, f
                gamma = None
                if filled:
                    k = min(filled, depth)
                    # least squares min ||f - dF gamma|| by the (small) normal equations
                    gram = gram_full[:k, :k] + 1e-12 * np.trace(gram_full[:k, :k]) * np.eye(k)
                    try:
                        gamma = np.linalg.solve(gram, dF[:k] @ f)
                    except np.linalg.LinAlgError:  # no change between updates (dF = 0): nothing to mix
                        filled = 0
                    if gamma is not None and not np.all(np.isfinite(gamma)):
                        gamma, filled = None, 0
                if gamma is not None:
                    # x + f - gamma (dX + dF) = g(x) - gamma dG, one matrix-vector product into a copy of g(x)
                    x = blas.dgemv(-1.0, dG[:k].T, gamma, beta=1.0, y=gx.copy(), overwrite_y=1)
                    np.clip(x, 0.0, 1.0, out=x)
                else:
                    x = gx
            if status in ("cancelled", "stalled") or iterations >= options.max_iterations:
                break
        if status != "converged" and best_r < math.inf:
            x = best_x  # the lowest-residual iterate of the final stage
    # the returned V is the exact solve for the conductance of the chosen iterate
    w_used = weight_final if nonlinear else 0.0
    if exact_result is not None:
        x, x_c, residual = exact_result
        fu_cur = system.cell_utility(system.full(x_c), w_used)
        v = system.full(x)
    else:
        v = system.full(x)
        fu_cur = system.cell_utility(v, w_used)
        c = system.face_utility(v, w_used) if options.face_rule == "face" else system.face_conductance(fu_cur)
        A, b = system.assemble(c)
        if nonlinear:
            update_hierarchy(A, c)
        x = linear_solve(A, b, x, options.linear_tolerance, 1000)
        v = system.full(x)
        if nonlinear:
            A_r, b_r = system.assemble(system.conductance(v, weight_final))
            residual = _residual(A_r, b_r, x)
        else:
            residual = _residual(A, b, x)
    converged = residual <= options.tolerance
    if status == "converged" and not converged:
        status = "max-iterations" if iterations >= options.max_iterations else "tolerance-not-reached"
    seconds = time.perf_counter() - t0
    _LOG.info(
        "solve %s: %s after %d iterations (%d CG steps, %d AMG levels, %d Galerkin updates), residual %.3g, %.3f s",
        workspace.grid.shape, status, iterations, stats["cg"], mg.levels, stats["galerkin"], residual, seconds,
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
