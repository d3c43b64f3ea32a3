"""Time-optimal (Zermelo) travel times from ONE linear PDE solve.

Reference: J. F. Bonnans, G. Bonnet, J.-M. Mirebeau, "A linear finite-difference scheme
for approximating Randers distances on Cartesian grids" (2021, HAL hal-03125879).

Generalised Varadhan formula (the paper's linear scheme): with ``A = va^2 I - w w^T``
(positive definite exactly when ``|w| < va``) and a relaxation time ``eps`` > 0, the
solution of the LINEAR second-order equation

    u - eps^2 Tr(A Hess u) - 2 eps <w, grad u> = 0     in the free space,
    u = 1 at the target,  u = 0 in obstacles and outside the grid,

gives ``T_eps = -eps log u``, and ``T_eps -> T`` as ``eps -> 0`` (substituting
``u = exp(-T/eps)`` leaves ``|grad T|_A^2 - 2 <w, grad T> - 1 = eps Tr(A Hess T)``,
whose vanishing-viscosity limit is ``(1 + <w, grad T>)^2 = va^2 |grad T|^2``).

Discretisation. ``Tr(A Hess u)`` by Selling's decomposition ``A = sum_k rho_k e_k e_k^T``
(rho_k >= 0, e_k short integer offsets; 2-D): second differences along the e_k. The drift
term uses the same offsets, ``w = sum_k rho_k <A^{-1} w, e_k> e_k``. By default (``stencil="fitted"``)
each offset's symmetric coefficient is fitted so that the offset's terms are exact on the plane wave
``exp(-<p, x>/eps)`` with p the slope of the grid-search estimate T0 (see :func:`assemble`): the
centred choice makes a plane wave decay at the wrong rate once ``eps (va - |w|) ~ h``, which made
T 4 eps too slow upwind at 0.72 va and 16 eps at 0.9 va; fitted, -0.9..+1.0 eps (docs/time_optimal.md).
``stencil="centred"``: centred where that keeps the scheme monotone (``|<A^{-1} w, e_k>| <= eps``) and
upwind elsewhere. The matrix is then
an M-matrix with unit row sums of its zero-order part: the discrete maximum principle gives
``0 < u < 1`` and every free cell has a stencil neighbour with strictly larger u (no local
minimum of T).

Obstacles are Dirichlet ``u = 0`` (T = infinity): the vehicle is absorbed by a wall, so the
guidance near a wall points away from it (no flux into obstacles) and paths keep a clearance
of the order of the diffusion length ``eps * va``. Neumann walls would let paths graze walls
and would break the "never enters an obstacle" guarantee of the HPF.

Log-domain treatment. ``u = exp(-T/eps)`` underflows float64 once T/eps > ~700 (a 1 km
domain in a headwind easily gets there). We solve for ``v = u / s`` with
``s = exp(-T0/eps)`` where T0 is a cheap 16-connected Dijkstra estimate of T (exact Zermelo
edge times): the diagonal similarity ``S^{-1} A S`` keeps the M-matrix sign pattern, the right
hand side is 1 at the target, and v stays within a few orders of magnitude of 1. Then
``T = T0 - eps log v``; u itself is never formed.

Where ``|w| >= va`` the problem is not controllable (A is not positive definite, the vehicle
cannot hold position). The solver then reports ``controllable=False`` with the fraction of
such free cells and clips the wind magnitude to ``wind_clip_ratio * va`` (0.95 by default)
everywhere it exceeds that, with a warning: the plan is then a best effort in a weaker wind.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from scipy.sparse.csgraph import dijkstra

from .dijkstra import OFFSETS_16, edge_graph
from .selling import selling_decomposition
from .zermelo import goal_cell, prepare_wind, segment_clear, wind_note, workspace_parts

__all__ = ["TimeOptimalOptions", "TimeOptimalSolution", "solve_time_optimal", "auto_epsilon", "min_epsilon",
           "assemble", "WIND_EXPONENT"]

_LOG = logging.getLogger(__name__)

#: Default diffusion length ``eps * va`` in cells at 200 cells across the domain, still air (auto_epsilon; 1.2 before
#: issue 23, 1.0 until its second part).
DIFFUSION_CELLS_AT_200 = 0.7
_SOLVERS = ("direct", "amg")
_STENCILS = ("fitted", "centred")
#: Smallest automatic diffusion length ``eps * va``, in cells, on a map 200 cells across or more; on a coarser map of
#: N cells ``MIN_DIFFUSION_CELLS * (200 / N)^(1/3)``, at most ``COARSE_DIFFUSION_CELLS`` (see :func:`min_epsilon`).
MIN_DIFFUSION_CELLS = 1.0
#: ... the floor on coarse maps (1.4 cells from 73 cells across down: the floor before the second part of issue 23).
COARSE_DIFFUSION_CELLS = 1.4
#: The fitted stencil is used where the plane-wave slope ``|<p, H e_k>| / eps`` is at most this (else centred/upwind).
FIT_MAX_SLOPE = 8.0
#: ... and not within this many cells of an obstacle (the absorbing wall makes u no plane wave of T0's slope).
FIT_WALL_CELLS = 2
#: eps grows like (1 - max|w|/va)^-WIND_EXPONENT (see auto_epsilon; 0.5 until the second part of issue 23: 0.655 keeps
#: eps at 0.9 va where it was with ``DIFFUSION_CELLS_AT_200`` = 1.0, 0.7 * 0.1^-0.655 = 0.1^-0.5).
WIND_EXPONENT = 0.655
#: Largest diffusion length ``eps * va``, as a fraction of the domain, the automatic rule may reach.
MAX_AUTO_DIFFUSION_FRACTION = 0.1


@dataclass(frozen=True)
class TimeOptimalOptions:
    """Options of :func:`solve_time_optimal`.

    Parameters
    ----------
    airspeed_mps : float
        Vehicle airspeed va, m/s (> 0).
    epsilon : float or None
        Relaxation time eps of the Varadhan formula, s; None = :func:`auto_epsilon`.
    wind_clip_ratio : float
        Wind magnitudes above ``wind_clip_ratio * va`` are clipped to it (0 < ratio < 1).
    solver : str
        ``"direct"`` (SuperLU) or ``"amg"`` (pyamg Ruge-Stueben AMG + GMRES).
    stencil : str
        ``"fitted"`` (default: each Selling offset exact on the plane wave of the grid search's slope,
        monotone at any eps, see :func:`assemble`) or ``"centred"`` (centred/upwind drift; the automatic eps
        is then raised to keep it centred).
    rtol : float
        Relative residual target of the ``"amg"`` solver.
    """

    airspeed_mps: float = 15.0
    epsilon: float | None = None
    wind_clip_ratio: float = 0.95
    solver: str = "direct"
    rtol: float = 1e-10
    stencil: str = "fitted"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.airspeed_mps) and self.airspeed_mps > 0):
            raise ValueError(f"airspeed_mps must be finite and > 0, got {self.airspeed_mps!r}")
        if self.epsilon is not None and not (np.isfinite(self.epsilon) and self.epsilon > 0):
            raise ValueError(f"epsilon must be None or finite and > 0 (seconds), got {self.epsilon!r}")
        if not (0.0 < self.wind_clip_ratio < 1.0):
            raise ValueError(f"wind_clip_ratio must be in (0, 1), got {self.wind_clip_ratio!r}")
        if self.solver not in _SOLVERS:
            raise ValueError(f"solver must be one of {_SOLVERS}, got {self.solver!r}")
        if self.stencil not in _STENCILS:
            raise ValueError(f"stencil must be one of {_STENCILS}, got {self.stencil!r}")
        if not (0.0 < self.rtol < 1.0):
            raise ValueError(f"rtol must be in (0, 1), got {self.rtol!r}")


@dataclass(frozen=True, eq=False)
class TimeOptimalSolution:
    """Result of :func:`solve_time_optimal`.

    Attributes
    ----------
    travel_time_s : ndarray
        Minimum flight time from each cell to the goal, s, ``grid.shape``; inf in obstacles
        and in free cells not connected to the goal. ``T_eps - (eps/2) log(1 + T_eps/eps)``:
        the Varadhan estimate less its 2-D point-source bias (measured residual bias
        -0.9..+1.0 eps in a uniform wind up to 0.9 va, see docs/time_optimal.md).
    potential : ndarray
        ``travel_time_s / max(finite travel time)`` in [0, 1) (scaled by 1 - 1e-6 so that only
        obstacles and unreachable cells hold 1: a normalised V for code that expects the
        harmonic potential's range).
    controllable : bool
        False where some free cell has ``|w| >= va`` (the wind was then clipped).
    max_wind_ratio : float
        max |w| / va over the free cells, before clipping.
    epsilon : float
        Relaxation time used, s (diffusion length ``epsilon * airspeed``).
    seconds : float
        Wall time of the whole solve, s.
    status : str
        ``"ok"``, or what went wrong / was changed, in words.
    raw_travel_time_s : ndarray
        ``T_eps = -eps log u`` itself (no bias correction).
    converged : bool
        The linear solve met its tolerance.
    iterations : int
        Linear-solver iterations (1 for the direct solver).
    residual : float
        max-norm relative residual of the (scaled) linear system.
    uncontrollable_fraction : float
        Fraction of free cells with ``|w| >= va``.
    clipped_fraction : float
        Fraction of free cells whose wind was clipped to ``wind_clip_ratio * va``.
    unreachable_fraction : float
        Fraction of free cells not connected to the goal.
    min_log10_u : float
        log10 of the smallest u represented (what an unscaled solve would have to hold;
        below -307 it would underflow float64).
    scaled_log10_range : tuple of float
        (min, max) of log10 of the scaled unknown v actually solved for.
    goal_index : tuple of int
        Array index (row, col) of the goal cell.
    wind_mps : ndarray
        (2, ny, nx) the wind the solve used (on the grid, clipped), for the guidance.
    airspeed_mps : float
        The airspeed the solve used.
    """

    travel_time_s: np.ndarray
    potential: np.ndarray
    controllable: bool
    max_wind_ratio: float
    epsilon: float
    seconds: float
    status: str
    raw_travel_time_s: np.ndarray | None = None
    converged: bool = True
    iterations: int = 1
    residual: float = 0.0
    uncontrollable_fraction: float = 0.0
    clipped_fraction: float = 0.0
    unreachable_fraction: float = 0.0
    min_log10_u: float = 0.0
    scaled_log10_range: tuple[float, float] = (0.0, 0.0)
    goal_index: tuple[int, ...] = ()
    wind_mps: np.ndarray | None = None
    airspeed_mps: float = 15.0


def auto_epsilon(grid: GridSpec, airspeed_mps: float, max_wind_mps: float = 0.0, *,
                 cells_at_200: float | None = None, wind_exponent: float | None = None) -> float:
    """Relaxation time tied to the grid and the wind, s.

    ``eps = c h^(2/3) L^(1/3) / (va (1 - max|w|/va)^p)``, ``p = WIND_EXPONENT`` (0.655; ``wind_exponent``):
    ``h`` the cell size, ``L`` the domain's larger side. The paper's consistency analysis
    balances the Varadhan bias O(eps) against the discretisation error O(h^2/eps^2), hence
    ``eps ~ h^(2/3)``; ``L^(1/3)`` makes the rule scale-free (the same grid in cells gives the
    same eps in cells). Against the wind T grows by ``h / (va - |w|)`` per cell, which the
    centred scheme resolves when ``eps (va - |w|) >~ h`` (p = 1); the plane-wave fitted stencil
    removes that bias, so p = 0.5 keeps eps small where paths go (benchmark, 0.9 va jet: planned
    time 1.008 x the optimum against 1.022 with p = 0.75). ``c`` makes ``eps * va =
    DIFFUSION_CELLS_AT_200`` (0.7; ``cells_at_200``) cells in still air on a 200-cell grid. The second part of
    issue 23 lowered ``c`` from 1.0 to 0.7 and raised p from 0.5 to 0.655, which leaves eps at 0.9 va where it
    was (there the ground track's turn across a shear sets the limit) and makes it 0.7-0.8 x in light and
    moderate wind, where the absorbing walls' layer (~ eps va) held paths wide of wall ends and box corners.
    :func:`solve_time_optimal` keeps eps at least :func:`min_epsilon`. The 3-D solve passes its own
    ``cells_at_200`` and ``wind_exponent`` (the values before that change).
    """
    h = float(min(grid.spacing_m))
    big = float(max(grid.size_m))
    ground = float(airspeed_mps) - float(max_wind_mps)
    if not ground > 0:
        raise ValueError(f"max_wind_mps {max_wind_mps!r} must be below airspeed_mps {airspeed_mps!r}")
    cells = DIFFUSION_CELLS_AT_200 if cells_at_200 is None else float(cells_at_200)
    p = WIND_EXPONENT if wind_exponent is None else float(wind_exponent)
    c = cells * (1.0 / 200.0) ** (1.0 / 3.0)
    va = float(airspeed_mps)
    return c * h ** (2.0 / 3.0) * big ** (1.0 / 3.0) / (va * (ground / va) ** p)


def min_epsilon(grid: GridSpec, airspeed_mps: float) -> float:
    """Smallest automatic eps, s: ``min(1.4, max(1, (200 / N)^(1/3)))`` cells of diffusion length ``eps * va``.

    ``N = L / h`` is the map's larger side in cells; 1 = ``MIN_DIFFUSION_CELLS``, 1.4 = ``COARSE_DIFFUSION_CELLS``.
    The absorbing walls' layer must span about a cell or more, and more on a coarse map, where wall ends and the
    field's turns are fewer cells across. Measured with ``integrate_paths`` from every free cell of a cluttered
    1 km map (4 walls) in a 9 m/s vortex, both senses, with the floor binding: the integrator's guard moved paths
    next to wall ends 12-29 times on 70 cells at 1.0-1.2 cells, never at 1.4 or 1.42 cells there, at 1.26 on 100 cells,
    1.13 on 140, 1.0 on 200 and 300 cells (``test_integrated_paths_from_every_free_cell_...``).
    """
    h = float(min(grid.spacing_m))
    n_cells = float(max(grid.size_m)) / h
    cells = min(COARSE_DIFFUSION_CELLS, max(1.0, (200.0 / n_cells) ** (1.0 / 3.0))) * MIN_DIFFUSION_CELLS
    return cells * h / float(airspeed_mps)


def assemble(
    grid: GridSpec, free: np.ndarray, wind: np.ndarray, va: float, eps_rule: Any, slope: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Monotone scheme for ``u - eps^2 Tr(A Hess u) - 2 eps <w, grad u>`` on the free cells.

    ``eps_rule(c_max)`` picks eps given the largest drift coefficient (the centred scheme
    is monotone where ``|c_k| <= eps``, ``c_k = <A^-1 w, H e_k>``). Offset k contributes
    ``a+ (u(x + H e_k) - u) + a- (u(x - H e_k) - u)`` with ``a+ - a- = 2 eps rho_k c_k``.

    ``slope`` None: centred, ``a+- = eps rho_k (eps +- c_k)`` where monotone, upwind elsewhere.
    ``slope`` (2, ny, nx), grad T in s/m (NaN: not fitted there): plane-wave fitted,
    ``a+- = alpha_k +- eps rho_k c_k`` with ``alpha_k = eps rho_k (eps s^2/2 + c_k (sinh s - s)) / (cosh s - 1)``,
    ``s = <p, H e_k> / eps``, which makes the offset's terms exact on ``u = exp(-<p, x>/eps)`` (the centred
    form replaces ``cosh s - 1`` by ``s^2/2`` and ``sinh s`` by ``s``); clipped to ``alpha_k >= eps rho_k |c_k|``
    (monotone, counted as upwinded), centred/upwind where ``|s| > FIT_MAX_SLOPE``.

    Returns (cell flat index, neighbour flat index, off-diagonal coefficient <= 0) triplets, the
    diagonal (flat, all cells), eps and the fraction of upwinded stencil terms; neighbours in obstacles /
    outside are dropped (u = 0).
    """
    ny, nx = grid.shape
    rows, cols = np.nonzero(free)
    wx, wy = wind[0, rows, cols], wind[1, rows, cols]
    a = np.empty((rows.size, 2, 2))
    a[:, 0, 0] = va**2 - wx * wx
    a[:, 1, 1] = va**2 - wy * wy
    a[:, 0, 1] = a[:, 1, 0] = -wx * wy
    hx, hy = grid.spacing_m[0], grid.spacing_m[1]
    # decompose in index units: A' = H^-1 A H^-1, offsets e_k in cells, H e_k in metres
    scaled = a / np.array([[hx * hx, hx * hy], [hx * hy, hy * hy]])
    rho, off = selling_decomposition(scaled)
    lam = va**2 - (wx * wx + wy * wy)
    ainv_w = np.stack([wx / lam, wy / lam], axis=1)  # A^-1 w = w / (va^2 - |w|^2)
    # <A^-1 w, H e_k> (seconds): the centred drift term is monotone iff |c_k| <= eps
    drift_c = ainv_w[:, None, 0] * off[:, :, 0] * hx + ainv_w[:, None, 1] * off[:, :, 1] * hy
    eps = eps_rule(float(np.max(np.abs(drift_c), initial=0.0)))
    diag = np.ones(ny * nx)
    src_all, dst_all, val_all = [], [], []
    centre = rows * nx + cols
    upwinded = 0
    px = py = None
    if slope is not None:
        px, py = slope[0, rows, cols], slope[1, rows, cols]  # grad T, s/m
    for k in range(3):
        ex, ey = off[:, k, 0], off[:, k, 1]
        c = drift_c[:, k]
        r = rho[:, k]
        centred = np.abs(c) <= eps
        plus = np.where(centred, eps * r * (eps + c), eps * r * (eps + 2.0 * np.maximum(c, 0.0)))
        minus = np.where(centred, eps * r * (eps - c), eps * r * (eps + 2.0 * np.maximum(-c, 0.0)))
        if px is not None:
            # plane-wave fitted: exact on exp(-T/eps) for the slope p (s = <p, H e_k> / eps), within FIT_MAX_SLOPE
            slope_k = (px * ex * hx + py * ey * hy) / eps
            fit = np.isfinite(slope_k) & (np.abs(slope_k) <= FIT_MAX_SLOPE)
            alpha = _fitted_alpha(eps, r, c, np.where(fit, slope_k, 0.0))
            low = eps * r * np.abs(c)
            clipped_fit = fit & (alpha < low)
            alpha = np.maximum(alpha, low)
            plus = np.where(fit, alpha + eps * r * c, plus)
            minus = np.where(fit, alpha - eps * r * c, minus)
            centred = centred | (fit & ~clipped_fit)
        upwinded += int(np.count_nonzero(~centred & (r > 0)))
        for sign, coef in ((1, plus), (-1, minus)):
            dx, dy = sign * ex, sign * ey
            r2, c2 = rows + dy, cols + dx
            inside = (r2 >= 0) & (r2 < ny) & (c2 >= 0) & (c2 < nx)
            clear = np.zeros(rows.shape, dtype=bool)
            clear[inside] = segment_clear(free, rows[inside], cols[inside], dx[inside], dy[inside])
            np.add.at(diag, centre, coef)  # row sum of the second/first-order part is 0
            keep = clear & (coef > 0)
            src_all.append(centre[keep])
            dst_all.append((r2 * nx + c2)[keep])
            val_all.append(-coef[keep])
    frac = upwinded / max(int(np.count_nonzero(rho > 0)), 1)
    return np.concatenate(src_all), np.concatenate(dst_all), np.concatenate(val_all), diag, eps, frac


def _fitted_alpha(eps: float, r: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Symmetric coefficient making offset k's terms exact on the plane wave exp(-T/eps), slope s = p.He_k/eps."""
    s = np.clip(s, -30.0, 30.0)
    small = np.abs(s) < 1e-3
    ss = np.where(small, 1.0, s)
    exact = eps * r * (0.5 * eps * ss * ss + c * (np.sinh(ss) - ss)) / (np.cosh(ss) - 1.0)
    series = eps * r * (eps + c * s / 3.0) * (1.0 - s * s / 12.0)
    return np.where(small, series, exact)


@dataclass(frozen=True, eq=False)
class _Pass:
    """One scaled linear solve of :func:`_varadhan_pass`."""

    log_v: np.ndarray
    eps: float
    upwind_frac: float
    iterations: int
    converged: bool
    residual: float
    notes: list


def _varadhan_pass(grid: GridSpec, reach: np.ndarray, wind: np.ndarray, va: float, eps_rule: Any,
                   t0: np.ndarray, goal_flat: int, options: "TimeOptimalOptions", slope: np.ndarray | None) -> _Pass:
    """One linear solve, scaled by ``exp(-t0/eps)``: log v with T = t0 - eps log v on the reachable cells."""
    ny, nx = grid.shape
    notes: list[str] = []
    src, dst, val, diag, eps, upwind_frac = assemble(grid, reach.reshape(grid.shape), wind, va, eps_rule, slope)
    if eps * va > MAX_AUTO_DIFFUSION_FRACTION * float(max(grid.size_m)):
        notes.append(
            f"diffusion length eps*va = {eps * va:.0f} m is over {100 * MAX_AUTO_DIFFUSION_FRACTION:.0f}% of the domain"
            " (strong wind): paths keep wide clearance and narrow gaps look slow"
        )
    if upwind_frac > 0 and slope is None:
        notes.append(
            f"drift term upwinded in {100 * upwind_frac:.1f}% of stencil terms (eps = {eps:.3g} s too small for"
            " the centred scheme in strong wind): travel times there are biased low"
        )
    elif upwind_frac > 0:
        notes.append(
            f"fitted stencil clipped to upwind in {100 * upwind_frac:.1f}% of stencil terms (strong wind for"
            f" eps = {eps:.3g} s): travel times there are less accurate"
        )
    cells = np.flatnonzero(reach)
    pos = np.full(ny * nx, -1, dtype=np.int64)
    pos[cells] = np.arange(cells.size)
    # goal row: u = 1 (Dirichlet); drop its off-diagonals
    keep = src != goal_flat
    src, dst, val = src[keep], dst[keep], val[keep]
    diag[goal_flat] = 1.0
    # similarity scaling S^-1 M S with s = exp(-t0/eps): entry (i, j) times exp((t0_i - t0_j)/eps)
    val = val * np.exp((t0[src] - t0[dst]) / eps)
    n = cells.size
    mat = sp.csr_matrix(
        (np.concatenate([val, diag[cells]]), (np.concatenate([pos[src], np.arange(n)]),
                                              np.concatenate([pos[dst], np.arange(n)]))),
        shape=(n, n),
    )
    rhs = np.zeros(n)
    rhs[pos[goal_flat]] = 1.0  # 1 / s_goal = 1 since t0(goal) = 0
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            v, iterations, converged = _linear_solve(mat, rhs, options)
            residual = float(np.max(np.abs(mat @ v - rhs)) / np.max(np.abs(rhs)))
    except RuntimeError as exc:  # singular factor: the scaled system is not representable
        v, iterations, converged, residual = np.ones(n), 0, False, float("inf")
        notes.append(f"linear solve failed ({exc}); travel times are the 16-connected grid search's")
    if not np.all(np.isfinite(v)) or np.any(v <= 0):
        bad = int(np.count_nonzero(~(np.isfinite(v) & (v > 0))))
        notes.append(f"linear solve gave {bad} non-finite or non-positive values; grid-search times used there"
                     f" (epsilon {eps:.3g} s too small for this grid?)")
        converged = False
        v = np.where(np.isfinite(v) & (v > 0), v, 1.0)
    log_v = np.log(v)
    if log_v.max() > 600.0 or log_v.min() < -600.0 or not np.isfinite(residual):
        notes.append(
            f"epsilon {eps:.3g} s is too small for this grid (scaled solution spans 1e{log_v.min() / np.log(10):.0f}"
            f"..1e{log_v.max() / np.log(10):.0f}); use the automatic epsilon"
        )
        converged = False
    return _Pass(log_v, eps, upwind_frac, iterations, converged, residual, notes)


def travel_time_slope(t: np.ndarray, grid: GridSpec) -> np.ndarray:
    """Grad T (2, ny, nx), s/m: central differences where both neighbours are finite, one-sided otherwise, else 0."""
    finite = np.isfinite(t)
    out = []
    for axis, h in ((1, grid.spacing_m[0]), (0, grid.spacing_m[1])):
        fwd, bwd = np.roll(t, -1, axis=axis), np.roll(t, 1, axis=axis)
        fok, bok = np.roll(finite, -1, axis=axis), np.roll(finite, 1, axis=axis)
        if axis == 1:
            fok[:, -1] = False
            bok[:, 0] = False
        else:
            fok[-1, :] = False
            bok[0, :] = False
        with np.errstate(invalid="ignore"):
            g = np.where(fok & bok, (fwd - bwd) / (2 * h),
                         np.where(fok, (fwd - t) / h, np.where(bok, (t - bwd) / h, 0.0)))
        out.append(np.where(finite, g, 0.0))
    return np.stack(out)


def solve_time_optimal(
    workspace: Any,
    drift: DriftTemplate | None,
    goal: Any,
    options: TimeOptimalOptions = TimeOptimalOptions(),
) -> TimeOptimalSolution:
    """Minimum flight time to ``goal`` through the wind by one linear solve (BBM 2021).

    Parameters
    ----------
    workspace : Workspace
        2-D planning workspace (``.grid``, ``.free``; ``.require_free`` is used when present).
    drift : DriftTemplate or None
        Wind, resampled onto the workspace grid (None = still air).
    goal : array_like
        Target (x, y), m; must lie in a free cell.
    options : TimeOptimalOptions
        Airspeed, eps, wind clipping, linear solver.

    Returns
    -------
    TimeOptimalSolution
        ``travel_time_s`` T(x) = -eps log u, with the status, residual and underflow figures.

    Raises
    ------
    ValueError
        3-D workspace, goal outside the grid or in an obstacle, bad drift.
    """
    t_start = time.perf_counter()
    grid, free = workspace_parts(workspace)
    va = float(options.airspeed_mps)
    goal_rc = goal_cell(workspace, grid, free, goal)
    wind, max_ratio, uncontrollable, clipped = prepare_wind(drift, grid, free, va, options.wind_clip_ratio)
    max_wind = float(np.hypot(wind[0], wind[1])[free].max()) if free.any() else 0.0
    # at least min_epsilon: the walls' layer must span about a cell or more
    eps_auto = max(auto_epsilon(grid, va, max_wind), min_epsilon(grid, va))
    eps_cap = MAX_AUTO_DIFFUSION_FRACTION * float(max(grid.size_m)) / va

    def eps_rule(c_max: float) -> float:
        if options.epsilon is not None:
            return float(options.epsilon)
        if options.stencil == "fitted":  # monotone at any eps (clipped to upwind where it must be)
            return float(eps_auto)
        return float(min(max(eps_auto, c_max), max(eps_cap, eps_auto)))

    note = wind_note(uncontrollable, clipped, max_ratio, options.wind_clip_ratio)
    notes = [] if note is None else [note]

    # log-domain scaling from the 16-connected Dijkstra estimate (also finds the goal's component)
    ny, nx = grid.shape
    goal_flat = goal_rc[0] * nx + goal_rc[1]
    graph = edge_graph(grid, free, wind, va, OFFSETS_16)
    t0 = dijkstra(graph.T.tocsr(), directed=True, indices=goal_flat).reshape(-1)
    reach = np.isfinite(t0) & free.reshape(-1)
    nfree = max(int(free.sum()), 1)
    unreachable = float(np.count_nonzero(free.reshape(-1) & ~reach)) / nfree
    if unreachable > 0:
        notes.append(f"{100 * unreachable:.1f}% of free cells are not connected to the goal (T = inf)")

    # the fitted stencil is exact on plane waves of the grid search's slope (see assemble)
    slope = None
    if options.stencil == "fitted":
        slope = travel_time_slope(np.where(reach, t0, np.inf).reshape(grid.shape), grid)
        if FIT_WALL_CELLS > 0:  # next to walls u is no plane wave of the grid search's slope: plain stencil there
            from scipy.ndimage import binary_dilation

            near = binary_dilation(~free, iterations=FIT_WALL_CELLS) & free
            slope[:, near] = np.nan
    pas = _varadhan_pass(grid, reach, wind, va, eps_rule, t0, goal_flat, options, slope)
    cells = np.flatnonzero(reach)
    raw_flat = np.full(ny * nx, np.inf)
    raw_flat[cells] = np.maximum(t0[cells] - pas.eps * pas.log_v, 0.0)
    raw_flat[goal_flat] = 0.0
    eps, log_v = pas.eps, pas.log_v
    iterations, converged, residual = pas.iterations, pas.converged, pas.residual
    notes.extend(pas.notes)
    raw = raw_flat.reshape(grid.shape)
    # 2-D point-source correction (Varadhan asymptotics u ~ (eps/T)^(1/2) exp(-T/eps)):
    # increasing in raw, so it changes the reported times, not the guidance directions
    travel = raw - 0.5 * eps * np.log1p(np.where(np.isfinite(raw), raw, 0.0) / eps)
    travel = np.where(np.isfinite(raw), np.maximum(travel, 0.0), np.inf)
    finite = np.isfinite(travel)
    tmax = float(travel[finite].max()) if finite.any() else 1.0
    # strictly below 1 in every reachable cell, 1 in obstacles (the harmonic V's convention)
    potential = np.where(finite, travel / max(tmax * (1.0 + 1e-6), 1e-300), 1.0)
    if not converged:
        notes.append(f"linear solve not converged (residual {residual:.2e})")
    return TimeOptimalSolution(
        travel_time_s=travel,
        potential=potential,
        raw_travel_time_s=raw,
        controllable=uncontrollable == 0.0,
        max_wind_ratio=max_ratio,
        epsilon=eps,
        seconds=time.perf_counter() - t_start,
        status="ok" if not notes else "; ".join(notes),
        converged=converged,
        iterations=iterations,
        residual=residual,
        uncontrollable_fraction=uncontrollable,
        clipped_fraction=clipped,
        unreachable_fraction=unreachable,
        min_log10_u=float(-tmax / eps / np.log(10.0)),
        scaled_log10_range=(float(log_v.min() / np.log(10.0)), float(log_v.max() / np.log(10.0))),
        goal_index=goal_rc,
        wind_mps=wind,
        airspeed_mps=va,
    )


def _linear_solve(mat: sp.csr_matrix, rhs: np.ndarray, options: TimeOptimalOptions) -> tuple[np.ndarray, int, bool]:
    if options.solver == "direct":
        # symmetric fill-reducing order and diagonal pivots: Gaussian elimination of an M-matrix
        # needs no pivoting, and its triangular solves then add only non-negative terms
        lu = spla.splu(
            mat.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )
        return lu.solve(rhs), 1, True
    import pyamg

    # classical (Ruge-Stueben) AMG suits M-matrices; GMRES for the non-symmetric drift part
    ml = pyamg.ruge_stuben_solver(mat.tocsr(), max_coarse=500)
    residuals: list[float] = []
    x = ml.solve(rhs, tol=options.rtol, accel="gmres", maxiter=400, residuals=residuals)
    rel = residuals[-1] / max(residuals[0], 1e-300) if residuals else 0.0
    return np.asarray(x), max(len(residuals) - 1, 1), bool(rel <= 10 * options.rtol)
