"""Time-optimal (Zermelo) guidance from ONE linear PDE solve.

Reference: J. F. Bonnans, G. Bonnet, J.-M. Mirebeau, "A linear finite-difference scheme
for approximating Randers distances on Cartesian grids" (2021, HAL hal-03125879).

Zermelo's problem: a vehicle flying at airspeed ``va`` through a wind ``w(x)`` (the air
mass velocity, the direction it moves TOWARD, m/s, ENU) reaches, in unit time, the disk
of radius ``va`` centred on ``w``. The time-cost of a displacement ``v`` is the Randers
metric ``F(v) = sqrt(v^T M v) + <omega, v>`` with ``lambda = va^2 - |w|^2``,
``M = (lambda I + w w^T) / lambda^2`` and ``omega = -w / lambda``; its dual norm is
``F*(p) = va |p| + <w, p>``. The minimum flight time T(x) FROM x TO the target solves the
Randers eikonal equation ``va |grad T| - <w, grad T> = 1``.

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
term uses the same offsets, ``w = sum_k rho_k <A^{-1} w, e_k> e_k``, centred where that keeps
the scheme monotone (``|<A^{-1} w, e_k>| <= eps``) and upwind elsewhere. The matrix is then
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

import functools
import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from drift_forecast.grid import GridSpec
from drift_forecast.template import DriftTemplate
from scipy.sparse.csgraph import dijkstra

from .guidance import GuidanceField
from .navigation import drop_into_blocked

__all__ = [
    "TimeOptimalOptions",
    "TimeOptimalSolution",
    "GridSearchResult",
    "solve_time_optimal",
    "time_optimal_guidance",
    "zermelo_grid_search",
    "selling_decomposition",
    "auto_epsilon",
    "zermelo_ground_speed",
]

_LOG = logging.getLogger(__name__)

#: Default diffusion length ``eps * va`` in cells at 200 cells across the domain (see auto_epsilon).
DIFFUSION_CELLS_AT_200 = 1.2
#: Offsets of the 8- and 16-connected grid graphs, (dx, dy) in cells.
_OFFSETS_8 = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)]
_OFFSETS_16 = _OFFSETS_8 + [(2, 1), (-2, -1), (2, -1), (-2, 1), (1, 2), (-1, -2), (1, -2), (-1, 2)]
_SOLVERS = ("direct", "amg")
#: eps grows like (1 - max|w|/va)^-WIND_EXPONENT (see auto_epsilon).
WIND_EXPONENT = 0.75
#: Largest diffusion length ``eps * va``, as a fraction of the domain, the automatic rule may reach.
MAX_AUTO_DIFFUSION_FRACTION = 0.1
#: Gaussian smoothing of the guidance, standard deviation in diffusion lengths ``eps * va`` (see time_optimal_guidance).
GUIDANCE_SMOOTHING = 0.5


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
    rtol : float
        Relative residual target of the ``"amg"`` solver.
    """

    airspeed_mps: float = 15.0
    epsilon: float | None = None
    wind_clip_ratio: float = 0.95
    solver: str = "direct"
    rtol: float = 1e-10

    def __post_init__(self) -> None:
        if not (np.isfinite(self.airspeed_mps) and self.airspeed_mps > 0):
            raise ValueError(f"airspeed_mps must be finite and > 0, got {self.airspeed_mps!r}")
        if self.epsilon is not None and not (np.isfinite(self.epsilon) and self.epsilon > 0):
            raise ValueError(f"epsilon must be None or finite and > 0 (seconds), got {self.epsilon!r}")
        if not (0.0 < self.wind_clip_ratio < 1.0):
            raise ValueError(f"wind_clip_ratio must be in (0, 1), got {self.wind_clip_ratio!r}")
        if self.solver not in _SOLVERS:
            raise ValueError(f"solver must be one of {_SOLVERS}, got {self.solver!r}")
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
        0-2 eps, see docs/time_optimal.md).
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


@dataclass(frozen=True, eq=False)
class GridSearchResult:
    """Result of :func:`zermelo_grid_search`: exact Zermelo edge times on a grid graph.

    Attributes
    ----------
    travel_time_s : ndarray
        Shortest flight time from each cell to the goal, s (inf in obstacles / unreachable).
    predecessor : ndarray
        Flat index of the next cell towards the goal (-9999 at the goal and unreachable cells).
    connectivity : int
        8 or 16.
    seconds : float
        Wall time (graph build + Dijkstra), s.
    goal_index : tuple of int
        Array index of the goal cell.
    """

    travel_time_s: np.ndarray
    predecessor: np.ndarray
    connectivity: int
    seconds: float
    goal_index: tuple[int, ...]

    def path_indices(self, start_index: tuple[int, int]) -> np.ndarray:
        """Cells (k, 2) in array order (row, col) from ``start_index`` to the goal; empty if unreachable."""
        ny, nx = self.travel_time_s.shape
        flat = int(start_index[0]) * nx + int(start_index[1])
        if not np.isfinite(self.travel_time_s.flat[flat]):
            return np.zeros((0, 2), dtype=np.int64)
        out = [flat]
        goal = self.goal_index[0] * nx + self.goal_index[1]
        while out[-1] != goal and len(out) <= ny * nx:
            out.append(int(self.predecessor[out[-1]]))
        arr = np.asarray(out, dtype=np.int64)
        return np.stack([arr // nx, arr % nx], axis=1)


# --------------------------------------------------------------------------- helpers


def auto_epsilon(grid: GridSpec, airspeed_mps: float, max_wind_mps: float = 0.0) -> float:
    """Relaxation time tied to the grid and the wind, s.

    ``eps = c h^(2/3) L^(1/3) / (va (1 - max|w|/va)^p)``, ``p = WIND_EXPONENT`` (0.75):
    ``h`` the cell size, ``L`` the domain's larger side. The paper's consistency analysis
    balances the Varadhan bias O(eps) against the discretisation error O(h^2/eps^2), hence
    ``eps ~ h^(2/3)``; ``L^(1/3)`` makes the rule scale-free (the same grid in cells gives the
    same eps in cells). Against the wind T grows by ``h / (va - |w|)`` per cell, which the
    scheme resolves when ``eps (va - |w|) >~ h`` (p = 1); optimal paths avoid strong headwinds,
    so p = 0.75 trades some accuracy of T far upwind for sharper paths (benchmark: worst
    planned-time ratio 1.016 against 1.033 with p = 1 in a 0.9 va jet). ``c`` makes
    ``eps * va = DIFFUSION_CELLS_AT_200`` cells in still air on a 200-cell grid.
    """
    h = float(min(grid.spacing_m))
    big = float(max(grid.size_m))
    ground = float(airspeed_mps) - float(max_wind_mps)
    if not ground > 0:
        raise ValueError(f"max_wind_mps {max_wind_mps!r} must be below airspeed_mps {airspeed_mps!r}")
    c = DIFFUSION_CELLS_AT_200 * (1.0 / 200.0) ** (1.0 / 3.0)
    va = float(airspeed_mps)
    return c * h ** (2.0 / 3.0) * big ** (1.0 / 3.0) / (va * (ground / va) ** WIND_EXPONENT)


def zermelo_ground_speed(wind: np.ndarray, direction: np.ndarray, airspeed_mps: float) -> np.ndarray:
    """Ground speed along unit ``direction`` through ``wind`` (both (..., 2)): ``w.e + sqrt(va^2 - |w x e|^2)``.

    Negative or NaN means the direction cannot be flown (wind stronger than the airspeed).
    """
    along = np.sum(wind * direction, axis=-1)
    cross = wind[..., 0] * direction[..., 1] - wind[..., 1] * direction[..., 0]
    disc = airspeed_mps**2 - cross**2
    return np.where(disc >= 0, along + np.sqrt(np.maximum(disc, 0.0)), np.nan)


def selling_decomposition(tensors: np.ndarray, *, max_iter: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Selling's decomposition of 2x2 symmetric positive definite tensors.

    ``D = sum_k rho_k e_k e_k^T`` with rho_k >= 0 and e_k integer vectors (the three
    perpendiculars of an obtuse superbase). Vectorised over cells.

    Parameters
    ----------
    tensors : ndarray
        (n, 2, 2) symmetric positive definite.
    max_iter : int
        Superbase updates allowed (the count grows like the log of the anisotropy).

    Returns
    -------
    weights : ndarray
        (n, 3) rho_k >= 0.
    offsets : ndarray
        (n, 3, 2) int64 e_k in (x, y) order.
    """
    d = np.asarray(tensors, dtype=np.float64)
    if d.ndim != 3 or d.shape[1:] != (2, 2):
        raise ValueError(f"tensors must have shape (n, 2, 2), got {d.shape}")
    n = d.shape[0]
    base = np.broadcast_to(np.array([[1, 0], [0, 1], [-1, -1]], dtype=np.int64), (n, 3, 2)).copy()
    pairs = ((0, 1), (0, 2), (1, 2))
    tol = 1e-12 * np.maximum(np.abs(d).reshape(n, 4).max(axis=1), 1e-300)
    rows = np.arange(n)
    for _ in range(max_iter):
        dots = np.stack([np.einsum("ni,nij,nj->n", base[:, i], d, base[:, j]) for i, j in pairs], axis=1)
        bad = dots > tol[:, None]
        todo = np.flatnonzero(bad.any(axis=1))
        if todo.size == 0:
            break
        which = np.argmax(bad[todo], axis=1)
        ii = np.array([p[0] for p in pairs])[which]
        jj = np.array([p[1] for p in pairs])[which]
        kk = 3 - ii - jj
        ei = base[todo, ii].copy()
        ej = base[todo, jj].copy()
        base[todo, ii] = -ei
        base[todo, kk] = ei - ej
    else:
        raise ValueError("Selling decomposition did not terminate: tensors not positive definite?")
    weights = np.empty((n, 3))
    offsets = np.empty((n, 3, 2), dtype=np.int64)
    for k, (i, j) in enumerate(((1, 2), (0, 2), (0, 1))):
        weights[:, k] = -np.einsum("ni,nij,nj->n", base[:, i], d, base[:, j])
        ek = base[:, k]
        offsets[:, k, 0] = -ek[:, 1]
        offsets[:, k, 1] = ek[:, 0]
    del rows
    return np.maximum(weights, 0.0), offsets


def _workspace_parts(workspace: Any) -> tuple[GridSpec, np.ndarray]:
    grid = workspace.grid
    free = np.asarray(workspace.free, dtype=bool)
    if grid.ndim != 2:
        raise ValueError(f"time-optimal mode is 2-D only, got a {grid.ndim}-D workspace")
    if free.shape != grid.shape:
        raise ValueError(f"workspace.free shape {free.shape} does not match grid {grid.shape}")
    return grid, free


def _goal_cell(workspace: Any, grid: GridSpec, free: np.ndarray, goal: Any) -> tuple[int, int]:
    g = np.asarray(goal, dtype=np.float64).reshape(-1)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise ValueError(f"goal must be a finite (x, y) point, got {goal!r}")
    if hasattr(workspace, "require_free"):
        workspace.require_free("goal", g)
    if not bool(grid.contains(g[None])[0]):
        raise ValueError(f"goal {tuple(g)} is outside the grid {grid.origin}..{grid.upper}")
    idx = grid.cell_index(g[None])[0]
    r = int(np.clip(idx[0], 0, grid.shape[0] - 1))
    c = int(np.clip(idx[1], 0, grid.shape[1] - 1))
    if not free[r, c]:
        raise ValueError(f"goal {tuple(g)} lies in an obstacle cell ({r}, {c})")
    return r, c


def _prepare_wind(
    drift: DriftTemplate | None, grid: GridSpec, free: np.ndarray, va: float, clip_ratio: float
) -> tuple[np.ndarray, float, float, float]:
    """Wind (2, ny, nx) on the grid with the magnitude clipped; (wind, max ratio, uncontrollable, clipped)."""
    if drift is None:
        return np.zeros((2, *grid.shape)), 0.0, 0.0, 0.0
    if not isinstance(drift, DriftTemplate):
        raise ValueError(f"drift must be a DriftTemplate or None, got {type(drift).__name__}")
    wind = np.array(drift.on_grid(grid).components[:2], dtype=np.float64)
    speed = np.hypot(wind[0], wind[1])
    nfree = max(int(free.sum()), 1)
    ratio = speed / va
    max_ratio = float(ratio[free].max()) if free.any() else 0.0
    uncontrollable = float(np.count_nonzero((ratio >= 1.0) & free)) / nfree
    over = ratio > clip_ratio
    clipped = float(np.count_nonzero(over & free)) / nfree
    scale = np.where(over, clip_ratio / np.maximum(ratio, 1e-300), 1.0)
    return wind * scale, max_ratio, uncontrollable, clipped


@functools.lru_cache(maxsize=256)
def _segment_shifts(ox: int, oy: int) -> tuple[tuple[int, int], ...]:
    """Cell shifts (drow, dcol) a straight segment from a cell centre to centre + (ox, oy) cells touches.

    Conservative: a sample on a cell border counts the cells on both sides (no corner cutting).
    """
    shifts = set()
    steps = 4 * max(abs(ox), abs(oy), 1)
    for t in np.linspace(0.0, 1.0, steps + 1):
        fr, fc = t * oy, t * ox
        for dr in (-1e-9, 1e-9):
            for dc in (-1e-9, 1e-9):
                shifts.add((int(np.floor(fr + 0.5 + dr)), int(np.floor(fc + 0.5 + dc))))
    return tuple(sorted(shifts))


def _clear_for_offset(free: np.ndarray, ox: int, oy: int) -> np.ndarray:
    """Boolean ``free.shape``: the segment from each cell to cell + (ox, oy) stays in free cells."""
    ny, nx = free.shape
    pad = max(abs(ox), abs(oy)) + 1
    padded = np.pad(free, pad, constant_values=False)
    ok = free.copy()
    for dr, dc in _segment_shifts(ox, oy):
        ok &= padded[pad + dr : pad + dr + ny, pad + dc : pad + dc + nx]
    return ok


def _segment_clear(free: np.ndarray, rows: np.ndarray, cols: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """True where the straight segment from cell (rows, cols) to (rows+dy, cols+dx) stays in free cells."""
    ok = np.zeros(rows.shape, dtype=bool)
    if rows.size == 0:
        return ok
    code = (np.asarray(dx, dtype=np.int64) + 512) * 1024 + (np.asarray(dy, dtype=np.int64) + 512)
    for value in np.unique(code):
        sel = code == value
        ox, oy = int(value // 1024) - 512, int(value % 1024) - 512
        ok[sel] = _clear_for_offset(free, ox, oy)[rows[sel], cols[sel]]
    return ok


# --------------------------------------------------------------------------- grid search


def zermelo_grid_search(
    workspace: Any,
    drift: DriftTemplate | None,
    goal: Any,
    *,
    airspeed_mps: float = 15.0,
    connectivity: int = 16,
    wind_clip_ratio: float = 0.95,
) -> GridSearchResult:
    """Minimum flight time to ``goal`` on the 8- or 16-connected grid graph (Dijkstra).

    Edge time from cell a to b (displacement d, length L, unit e): ``L/2 (1/gs_a + 1/gs_b)``
    with the Zermelo ground speed ``gs = w.e + sqrt(va^2 - |w x e|^2)`` (exact for a wind
    constant on each half edge). Edges whose segment touches an obstacle are removed. This is
    the current-aware grid search of the seed paper's reference [8] (scipy's compiled
    Dijkstra), and the log-domain scaling of :func:`solve_time_optimal`.
    """
    t0 = time.perf_counter()
    grid, free = _workspace_parts(workspace)
    if connectivity not in (8, 16):
        raise ValueError(f"connectivity must be 8 or 16, got {connectivity!r}")
    if not (np.isfinite(airspeed_mps) and airspeed_mps > 0):
        raise ValueError(f"airspeed_mps must be finite and > 0, got {airspeed_mps!r}")
    goal_rc = _goal_cell(workspace, grid, free, goal)
    wind, _, _, _ = _prepare_wind(drift, grid, free, float(airspeed_mps), wind_clip_ratio)
    times = _edge_graph(grid, free, wind, float(airspeed_mps), _OFFSETS_16 if connectivity == 16 else _OFFSETS_8)
    ny, nx = grid.shape
    goal_flat = goal_rc[0] * nx + goal_rc[1]
    # dist from the goal in the transposed graph = time from each cell TO the goal
    dist, pred = dijkstra(times.T.tocsr(), directed=True, indices=goal_flat, return_predecessors=True)
    return GridSearchResult(
        travel_time_s=dist.reshape(grid.shape),
        predecessor=pred,
        connectivity=connectivity,
        seconds=time.perf_counter() - t0,
        goal_index=goal_rc,
    )


def _edge_graph(
    grid: GridSpec, free: np.ndarray, wind: np.ndarray, va: float, offsets: list[tuple[int, int]]
) -> sp.csr_matrix:
    ny, nx = grid.shape
    dxm, dym = grid.spacing_m[0], grid.spacing_m[1]
    rows, cols = np.nonzero(free)
    src_all, dst_all, w_all = [], [], []
    for ox, oy in offsets:
        r2, c2 = rows + oy, cols + ox
        ok = (r2 >= 0) & (r2 < ny) & (c2 >= 0) & (c2 < nx)
        r1, c1, r2, c2 = rows[ok], cols[ok], r2[ok], c2[ok]
        clear = _clear_for_offset(free, ox, oy)[r1, c1]
        r1, c1, r2, c2 = r1[clear], c1[clear], r2[clear], c2[clear]
        d = np.array([ox * dxm, oy * dym])
        length = float(np.hypot(*d))
        e = d / length
        gs_a = zermelo_ground_speed(np.stack([wind[0, r1, c1], wind[1, r1, c1]], axis=-1), e, va)
        gs_b = zermelo_ground_speed(np.stack([wind[0, r2, c2], wind[1, r2, c2]], axis=-1), e, va)
        t = 0.5 * length * (1.0 / gs_a + 1.0 / gs_b)
        good = np.isfinite(t) & (gs_a > 0) & (gs_b > 0)
        src_all.append(r1[good] * nx + c1[good])
        dst_all.append(r2[good] * nx + c2[good])
        w_all.append(t[good])
    src = np.concatenate(src_all)
    dst = np.concatenate(dst_all)
    wts = np.concatenate(w_all)
    return sp.csr_matrix((wts, (src, dst)), shape=(ny * nx, ny * nx))


# --------------------------------------------------------------------------- the linear scheme


def _assemble(
    grid: GridSpec, free: np.ndarray, wind: np.ndarray, va: float, eps_rule: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Monotone scheme for ``u - eps^2 Tr(A Hess u) - 2 eps <w, grad u>`` on the free cells.

    ``eps_rule(c_max)`` picks eps given the largest drift coefficient (the centred scheme
    is monotone where ``|c_k| <= eps``). Returns (cell flat index, neighbour flat index,
    off-diagonal coefficient <= 0) triplets, the diagonal (flat, all cells), eps and the
    fraction of upwinded stencil terms; neighbours in obstacles / outside are dropped (u = 0).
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
    for k in range(3):
        ex, ey = off[:, k, 0], off[:, k, 1]
        c = drift_c[:, k]
        r = rho[:, k]
        centred = np.abs(c) <= eps
        upwinded += int(np.count_nonzero(~centred & (r > 0)))
        plus = np.where(centred, eps * r * (eps + c), eps * r * (eps + 2.0 * np.maximum(c, 0.0)))
        minus = np.where(centred, eps * r * (eps - c), eps * r * (eps + 2.0 * np.maximum(-c, 0.0)))
        for sign, coef in ((1, plus), (-1, minus)):
            dx, dy = sign * ex, sign * ey
            r2, c2 = rows + dy, cols + dx
            inside = (r2 >= 0) & (r2 < ny) & (c2 >= 0) & (c2 < nx)
            clear = np.zeros(rows.shape, dtype=bool)
            clear[inside] = _segment_clear(free, rows[inside], cols[inside], dx[inside], dy[inside])
            np.add.at(diag, centre, coef)  # row sum of the second/first-order part is 0
            keep = clear & (coef > 0)
            src_all.append(centre[keep])
            dst_all.append((r2 * nx + c2)[keep])
            val_all.append(-coef[keep])
    frac = upwinded / max(int(np.count_nonzero(rho > 0)), 1)
    return np.concatenate(src_all), np.concatenate(dst_all), np.concatenate(val_all), diag, eps, frac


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
    grid, free = _workspace_parts(workspace)
    va = float(options.airspeed_mps)
    goal_rc = _goal_cell(workspace, grid, free, goal)
    wind, max_ratio, uncontrollable, clipped = _prepare_wind(drift, grid, free, va, options.wind_clip_ratio)
    max_wind = float(np.hypot(wind[0], wind[1])[free].max()) if free.any() else 0.0
    eps_auto = auto_epsilon(grid, va, max_wind)
    eps_cap = MAX_AUTO_DIFFUSION_FRACTION * float(max(grid.size_m)) / va

    def eps_rule(c_max: float) -> float:
        if options.epsilon is not None:
            return float(options.epsilon)
        return float(min(max(eps_auto, c_max), max(eps_cap, eps_auto)))

    notes = []
    if uncontrollable > 0:
        notes.append(
            f"not controllable: |wind| >= airspeed in {100 * uncontrollable:.1f}% of free cells"
            f" (max |w|/va = {max_ratio:.2f}); wind clipped to {options.wind_clip_ratio:.2f} va"
        )
        _LOG.warning("time-optimal: %s", notes[-1])
    elif clipped > 0:
        notes.append(f"wind clipped to {options.wind_clip_ratio:.2f} va in {100 * clipped:.1f}% of free cells")
        _LOG.info("time-optimal: %s", notes[-1])

    # log-domain scaling from the 16-connected Dijkstra estimate (also finds the goal's component)
    ny, nx = grid.shape
    goal_flat = goal_rc[0] * nx + goal_rc[1]
    graph = _edge_graph(grid, free, wind, va, _OFFSETS_16)
    t0 = dijkstra(graph.T.tocsr(), directed=True, indices=goal_flat).reshape(-1)
    reach = np.isfinite(t0) & free.reshape(-1)
    nfree = max(int(free.sum()), 1)
    unreachable = float(np.count_nonzero(free.reshape(-1) & ~reach)) / nfree
    if unreachable > 0:
        notes.append(f"{100 * unreachable:.1f}% of free cells are not connected to the goal (T = inf)")

    src, dst, val, diag, eps, upwind_frac = _assemble(grid, reach.reshape(grid.shape), wind, va, eps_rule)
    if eps * va > MAX_AUTO_DIFFUSION_FRACTION * float(max(grid.size_m)):
        notes.append(
            f"diffusion length eps*va = {eps * va:.0f} m is over {100 * MAX_AUTO_DIFFUSION_FRACTION:.0f}% of the domain"
            " (strong wind): paths keep wide clearance and narrow gaps look slow"
        )
    if upwind_frac > 0:
        notes.append(
            f"drift term upwinded in {100 * upwind_frac:.1f}% of stencil terms (eps = {eps:.3g} s too small for"
            " the centred scheme in strong wind): travel times there are biased low"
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
        notes.append(f"linear solve gave {bad} non-finite or non-positive values; grid-search times used there")
        converged = False
        v = np.where(np.isfinite(v) & (v > 0), v, 1.0)
    log_v = np.log(v)
    if log_v.max() > 600.0 or log_v.min() < -600.0 or not np.isfinite(residual):
        notes.append(
            f"epsilon {eps:.3g} s is too small for this grid (scaled solution spans 1e{log_v.min() / np.log(10):.0f}"
            f"..1e{log_v.max() / np.log(10):.0f}); use the automatic epsilon"
        )
        converged = False
    raw = np.full(ny * nx, np.inf)
    raw[cells] = np.maximum(t0[cells] - eps * log_v, 0.0)
    raw[goal_flat] = 0.0
    raw = raw.reshape(grid.shape)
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


# --------------------------------------------------------------------------- guidance


def time_optimal_guidance(
    workspace: Any,
    solution: TimeOptimalSolution,
    *,
    valid_from_s: float | None = None,
    template_index: int = 0,
    smoothing: float = GUIDANCE_SMOOTHING,
) -> GuidanceField:
    """Guidance of a :class:`TimeOptimalSolution`: the unit GROUND-TRACK direction of the optimal flight.

    Zermelo's optimal heading is ``h = -grad T / |grad T|``; the vehicle then moves along its
    ground velocity ``va h + w``, and ``dT/dt = -va |grad T| + <w, grad T> <= -(va - |w|) |grad T| < 0``
    along it: T strictly decreases, so the field has no local minima. This is what a
    drift-aware HPF controller tracks (the direction of motion); in still air it is ``-grad T``.
    (Following ``-grad T`` itself in a wind is NOT time-optimal: 8% slower in the jet scenario.)

    grad T by central differences where both neighbours along an axis are finite, one-sided
    otherwise; no component towards a blocked 4-neighbour (no flux into obstacles); zero in
    obstacles and at the goal.

    ``smoothing`` (default :data:`GUIDANCE_SMOOTHING` = 0.5; 0 = off): the unit ground-track
    directions are averaged with a Gaussian of standard deviation ``smoothing * eps * va``
    (over reachable cells only), blended back to the raw directions within 3 standard
    deviations of the goal (the point source) and within 2 of obstacles and the map edge
    (where the raw field points away from the wall), before the obstacle clamps below. The scheme
    resolves directions only at the diffusion length, so this removes grid-scale kinks; in
    strong wind (large eps) it widens with eps and keeps the ground track's curvature across
    a wind shear inside a fixed-wing's turn radius (benchmark jet at 0.9 va: 0.029 -> 0.022
    1/m, r_min = 39.7 m), at a cost of under 0.1 % in planned flight time elsewhere.
    """
    if not (np.isfinite(smoothing) and smoothing >= 0):
        raise ValueError(f"smoothing must be finite and >= 0 (diffusion lengths), got {smoothing!r}")
    grid, free = _workspace_parts(workspace)
    t = np.asarray(solution.travel_time_s, dtype=np.float64)
    if t.shape != grid.shape:
        raise ValueError(f"solution travel_time_s shape {t.shape} does not match workspace grid {grid.shape}")
    finite = np.isfinite(t) & free
    grads = []
    for axis, h in ((1, grid.spacing_m[0]), (0, grid.spacing_m[1])):
        fwd = np.roll(t, -1, axis=axis)
        bwd = np.roll(t, 1, axis=axis)
        fok = np.roll(finite, -1, axis=axis)
        bok = np.roll(finite, 1, axis=axis)
        if axis == 1:
            fok[:, -1] = False
            bok[:, 0] = False
        else:
            fok[-1, :] = False
            bok[0, :] = False
        with np.errstate(invalid="ignore"):
            g = np.where(
                fok & bok,
                (fwd - bwd) / (2 * h),
                np.where(fok, (fwd - t) / h, np.where(bok, (t - bwd) / h, 0.0)),
            )
        grads.append(np.where(finite, g, 0.0))
    d = -np.stack(grads)
    if solution.wind_mps is not None:
        # Zermelo: the optimal HEADING is -grad T / |grad T|; the vehicle moves along its ground
        # velocity va * heading + w, along which dT/dt = -va |grad T| + <w, grad T> < 0 for |w| < va
        gnorm = np.hypot(d[0], d[1])
        heading = np.where(gnorm > 0, d / np.where(gnorm > 0, gnorm, 1.0), 0.0)
        d = np.where(gnorm > 0, solution.airspeed_mps * heading + solution.wind_mps, 0.0)
    goal_mask = np.zeros(grid.shape, dtype=bool)
    if solution.goal_index:
        goal_mask[solution.goal_index] = True
    sigma_m = smoothing * solution.epsilon * solution.airspeed_mps
    if sigma_m > 0:
        d = _smooth_directions(d, finite, goal_mask, grid, sigma_m)
    # no flux into obstacles: no component towards a blocked 4-neighbour (T = inf there)
    d = drop_into_blocked(d, finite)
    ny, nx = grid.shape
    norm = np.hypot(d[0], d[1])
    # where clamping cancelled the gradient (a pocket), head for the lowest free 8-neighbour
    stuck = finite & ~goal_mask & (norm <= 1e-12 * np.max(norm, initial=1.0))
    if np.any(stuck):
        tpad = np.pad(np.where(finite, t, np.inf), 1, constant_values=np.inf)
        best = np.where(finite, t, np.inf)
        step = np.zeros((2, *grid.shape))
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr or dc:
                    nb = tpad[1 + dr : 1 + dr + ny, 1 + dc : 1 + dc + nx]
                    better = nb < best
                    best = np.where(better, nb, best)
                    vec = np.array([dc * grid.spacing_m[0], dr * grid.spacing_m[1]])
                    step = np.where(better, (vec / np.hypot(*vec))[:, None, None], step)
        d = np.where(stuck, step, d)
        norm = np.hypot(d[0], d[1])
    d = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), 0.0)
    d[:, goal_mask] = 0.0
    potential = np.where(np.isfinite(solution.potential), solution.potential, 1.0)
    return GuidanceField(grid, potential, d, valid_from_s=valid_from_s, template_index=template_index,
                         goal_cell=tuple(solution.goal_index) or None)


def _smooth_directions(
    d: np.ndarray, finite: np.ndarray, goal_mask: np.ndarray, grid: GridSpec, sigma_m: float
) -> np.ndarray:
    """Gaussian average (std ``sigma_m``) of the unit directions over the reachable cells; raw near the goal."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    norm = np.hypot(d[0], d[1])
    unit = np.where(finite & (norm > 0), d / np.where(norm > 0, norm, 1.0), 0.0)
    sigma = (sigma_m / grid.spacing_m[1], sigma_m / grid.spacing_m[0])  # (rows, cols) in cells
    weight = gaussian_filter(finite.astype(np.float64), sigma, mode="constant")
    avg = np.stack([gaussian_filter(unit[k], sigma, mode="constant") for k in range(2)])
    avg = np.where(weight > 1e-12, avg / np.maximum(weight, 1e-12), 0.0)
    if goal_mask.any():
        x, y = grid.cell_centres()
        gr, gc = np.argwhere(goal_mask)[0]
        dist = np.hypot(x - x[gr, gc], y - y[gr, gc])
        blend = np.clip((dist - 3.0 * sigma_m) / (3.0 * sigma_m), 0.0, 1.0)
    else:
        blend = np.ones(grid.shape)
    # raw directions next to obstacles and the map edge (they point away from walls; an average
    # around a convex corner could point into it): full smoothing from 2 standard deviations out
    wall = distance_transform_edt(np.pad(finite, 1, constant_values=False), sampling=grid.spacing_m[::-1])[1:-1, 1:-1]
    blend = blend * np.clip((wall - sigma_m) / sigma_m, 0.0, 1.0)
    out = blend * avg + (1.0 - blend) * unit
    # where the average nearly cancels (opposing directions), keep the raw direction
    keep_raw = np.hypot(out[0], out[1]) < 0.1
    return np.where(finite & ~keep_raw, out, unit)


def solve_as_potential(workspace: Any, drift: DriftTemplate | None, start: Any, goal: Any, options: Any) -> Any:
    """The time-optimal mode behind the common solver interface (``SolverOptions(utility="time-optimal")``).

    Returns a :class:`hpf_planner.solver.PotentialSolution` whose ``potential`` is the
    normalised travel time (0 at the goal), ``direction`` the ground-track guidance of
    :func:`time_optimal_guidance`, ``travel_time_s`` the flight time to the goal and
    ``conductance`` the reachable ground speed along the guidance over the airspeed (the
    mode's "utility", for figure 10). ``start`` is checked but plays no part: the time field
    holds from every cell. Uncontrollable wind is reported in ``status``.
    """
    import time as _time

    from .cost_to_go import ground_speed
    from .solver import PotentialSolution

    t0 = _time.perf_counter()
    s_idx = workspace.require_free("start", start)
    g_idx = workspace.require_free("goal", goal)
    grid_drift = drift.on_grid(workspace.grid) if drift is not None else None
    sol = solve_time_optimal(workspace, grid_drift, goal, TimeOptimalOptions(airspeed_mps=float(options.airspeed_mps)))
    field = time_optimal_guidance(workspace, sol)
    reach = np.isfinite(sol.travel_time_s) & workspace.free
    speed = np.zeros(workspace.grid.shape)
    if grid_drift is not None:
        g = ground_speed(field.direction, grid_drift.components, float(options.airspeed_mps))
        speed = np.where(reach, np.clip(g / float(options.airspeed_mps), 0.0, None), 0.0)
    else:
        speed = reach.astype(np.float64)
    status = "converged" if sol.converged else "tolerance-not-reached"
    if not sol.controllable or sol.status != "ok":
        status += f" ({sol.status})"
    return PotentialSolution(
        potential=np.where(np.isfinite(sol.potential), sol.potential, 1.0), conductance=speed,
        converged=bool(sol.converged), iterations=int(sol.iterations), residual=float(sol.residual),
        seconds=_time.perf_counter() - t0, status=status, residual_history=(float(sol.residual),),
        start_index=tuple(int(i) for i in s_idx), goal_index=tuple(int(i) for i in g_idx), reachable=reach,
        options=options, direction=field.direction, travel_time_s=sol.travel_time_s,
    )

