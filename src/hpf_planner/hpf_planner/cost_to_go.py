"""Cost-to-go maps U_i(x) of a navigation policy (paper eq. 2 with eq. 3, section IV).

For a policy ``-grad V`` (unit direction d) and a drift template Psi, the cost to go
from x to the target along the policy's trajectory rho(x) is (eq. 2 with ``|grad V| dt
= ds``)::

    U(x) = integral over rho(x) of Fc ds,   Fc = (1 - cos Theta) / 2   (eq. 3, K = 1)

with Theta the angle between the motion direction and Psi (Fc = 1/2 where Psi = 0).
Instead of integrating a path from every cell, U solves the transport equation
``d . grad U = -Fc`` with U = 0 on the target, discretised semi-Lagrangian on the
cell's neighbour ring: from the centre x the ray along d leaves the ring of
neighbours at the foot ``y = x + s d`` (s = the step at which the dominant axis moves
exactly one cell), and ``U(x) = s Fc + U(y)`` with U(y) interpolated multilinearly from
the 2 (2-D) or 4 (3-D) neighbours around y. Every neighbour used lies lower in V, so in
order of increasing V the system ``(I - P) U = c`` (P = interpolation weights) is
triangular and one sparse triangular solve gives U on every free cell. The travel time
along the policy at a cruise airspeed is the same transport with ``dt = ds / g`` (g =
the Zermelo ground speed along d through the drift).

Characteristics: the one-ring step interpolates U once per cell of travel, and that
numerical diffusion biases U on curved trajectories (about +8 % against path
integration on a vortex at 48x48). So every cell first follows the policy for
``substeps`` half-cell midpoint steps, exactly as ``integrate_path`` does, accumulating
Fc ds (and ds / g) with the drift at the step midpoints, and interpolates U only at the
end of that characteristic (multilinear over the 2^ndim cells around it, all lower in V).
A cell whose characteristic cannot move, or ends without a usable stencil, keeps the
one-ring discretisation. Both are rows of the same triangular system.

Monotonicity guard: a neighbour of the foot that is an obstacle, outside the map or not
lower in V is dropped and the rest renormalised; a cell with none left steps to its
lowest-V free neighbour (steepest descent). A cell with no lower neighbour at all
(a stagnation cell, which a harmonic V only has at the target) is unreachable, and so is
every cell that drains mostly (``STALL_MASS_LIMIT``) into such cells: U = inf there.
"""

from __future__ import annotations

import itertools
import logging
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from drift_forecast.grid import GridSpec
from drift_forecast.interpolate import interpolate
from drift_forecast.template import DriftTemplate
from scipy.sparse.linalg import spsolve_triangular

from .guidance import GuidanceField
from .workspace import Workspace

__all__ = [
    "CostToGo",
    "cost_to_go",
    "point_cost",
    "ground_speed",
    "MIN_GROUND_SPEED_FRACTION",
    "ZERO_DRIFT_MPS",
]

_LOG = logging.getLogger(__name__)

#: Drift speeds below this (m/s) count as no drift: Fc = 1/2 (eq. 3 is undefined at Psi = 0).
ZERO_DRIFT_MPS = 1e-9
#: Ground speed floor as a fraction of the airspeed where the wind makes a direction
#: infeasible (crosswind above the airspeed or a headwind stronger than it); keeps times finite.
MIN_GROUND_SPEED_FRACTION = 0.05
#: Default characteristic length in half-cell steps (``cost_to_go(substeps=...)``).
DEFAULT_SUBSTEPS = 6
#: A cell is unreachable when at least this fraction of its interpolation mass ends in a stagnation
#: cell (the sweep's absorption probability); below it, U is the cost over the chains that arrive.
STALL_MASS_LIMIT = 0.5
#: Unit directions shorter than this count as "no direction" (target, obstacle interior).
_MIN_DIRECTION = 0.5


@dataclass(frozen=True, eq=False)
class CostToGo:
    """Cost-to-go map of one policy.

    Attributes
    ----------
    grid : GridSpec
        Planner grid.
    cost : ndarray
        U (eq. 2, K = 1), metres of path weighted by Fc; ``inf`` on obstacles and cells
        that do not reach the target.
    time_s : ndarray or None
        Travel time to the target along the policy at ``airspeed_mps`` through the drift
        (``inf`` where unreachable); None without an airspeed.
    length_m : ndarray
        Path length to the target along the policy (``inf`` where unreachable).
    reachable : ndarray of bool
        Free cells whose policy trajectory reaches the target.
    template_index : int
        Which template's policy.
    airspeed_mps : float or None
        Cruise airspeed of ``time_s``.
    fallback_cells : int
        Cells that used the monotonicity guard (steepest neighbour step).
    seconds : float
        Wall time of the computation.
    status : str
        ``"ok"`` (every free cell reaches the target) or ``"partial"``.
    """

    grid: GridSpec
    cost: np.ndarray
    time_s: np.ndarray | None
    length_m: np.ndarray
    reachable: np.ndarray
    template_index: int = 0
    airspeed_mps: float | None = None
    fallback_cells: int = 0
    seconds: float = 0.0
    status: str = "ok"

    def cost_at(self, points: np.ndarray) -> np.ndarray:
        """U at world points (n, ndim), interpolated over reachable cells only; inf where none."""
        return _masked_interp(self.grid, self.cost, self.reachable, points)

    def time_at(self, points: np.ndarray) -> np.ndarray:
        """Travel time (s) to the target at world points; ``ValueError`` without an airspeed."""
        if self.time_s is None:
            raise ValueError("this cost-to-go map was computed without airspeed_mps; no travel times")
        return _masked_interp(self.grid, self.time_s, self.reachable, points)


def point_cost(direction: np.ndarray, drift: np.ndarray) -> np.ndarray:
    """Fc of eq. 3 with K = 1: ``(1 - cos Theta) / 2``, Theta between motion and drift.

    Parameters
    ----------
    direction : ndarray
        ``(ndim, ...)`` motion directions (any length > 0; normalised here).
    drift : ndarray
        ``(ndim, ...)`` drift vectors, m/s. Where |drift| < ``ZERO_DRIFT_MPS`` or the
        direction vanishes, Fc = 1/2.
    """
    d = np.asarray(direction, dtype=np.float64)
    w = np.asarray(drift, dtype=np.float64)
    dn = np.sqrt(np.sum(d * d, axis=0))
    wn = np.sqrt(np.sum(w * w, axis=0))
    ok = (dn > 1e-12) & (wn > ZERO_DRIFT_MPS)
    cos = np.where(ok, np.sum(d * w, axis=0) / np.where(ok, dn * wn, 1.0), 0.0)
    return 0.5 * (1.0 - np.clip(cos, -1.0, 1.0))


def ground_speed(direction: np.ndarray, drift: np.ndarray, airspeed_mps: float) -> np.ndarray:
    """Zermelo ground speed along unit ``direction`` (ndim, ...) through ``drift`` at ``airspeed_mps``.

    The vehicle crabs so that its ground track is along d: ``g = w.d + sqrt(va^2 - |w_perp|^2)``.
    Where no heading achieves that (crosswind above va, or g <= 0) the result is the floor
    ``MIN_GROUND_SPEED_FRACTION * va``.
    """
    va = float(airspeed_mps)
    if not np.isfinite(va) or va <= 0:
        raise ValueError(f"airspeed_mps must be > 0, got {airspeed_mps!r}")
    d = np.asarray(direction, dtype=np.float64)
    w = np.asarray(drift, dtype=np.float64)
    along = np.sum(d * w, axis=0)
    cross2 = np.maximum(np.sum(w * w, axis=0) - along**2, 0.0)
    disc = va * va - cross2
    g = along + np.sqrt(np.maximum(disc, 0.0))
    floor = MIN_GROUND_SPEED_FRACTION * va
    return np.where((disc > 0) & (g > floor), g, floor)


def cost_to_go(
    ws: Workspace,
    field: GuidanceField,
    drift: DriftTemplate,
    goal: np.ndarray,
    *,
    target_radius_m: float | None = None,
    airspeed_mps: float | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
) -> CostToGo:
    """U_i(x) (eq. 2, eq. 3 with K = 1) on every free cell for the policy in ``field``.

    Parameters
    ----------
    ws : Workspace
        Obstacles; ``field.grid`` must equal ``ws.grid``.
    field : GuidanceField
        The policy: unit ``-grad V`` and V (used for the sweep order).
    drift : DriftTemplate
        Psi_i; resampled onto the grid if needed.
    goal : array_like
        Target point (ndim,).
    target_radius_m : float, optional
        Cells whose centre is within this distance of the goal (and the goal's cell) are
        the target, U = 0. Default: one cell diagonal (``integrate_path``'s default).
    airspeed_mps : float, optional
        Cruise airspeed for the travel-time map; None skips it.
    substeps : int
        Characteristic length in half-cell steps (see the module docstring); 0 = the one-ring
        scheme only. Longer characteristics interpolate U less often (less numerical diffusion).

    Returns
    -------
    CostToGo
    """
    t0 = time.perf_counter()
    grid = ws.grid
    if field.grid != grid:
        raise ValueError(f"guidance grid {field.grid} differs from the workspace grid {grid}")
    if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 0:
        raise ValueError(f"substeps must be an integer >= 0, got {substeps!r}")
    if airspeed_mps is not None and (not np.isfinite(airspeed_mps) or airspeed_mps <= 0):
        raise ValueError(f"airspeed_mps must be > 0, got {airspeed_mps!r}")
    res = ws.resolution_m
    radius = res * np.sqrt(grid.ndim) if target_radius_m is None else float(target_radius_m)
    if not np.isfinite(radius) or radius < 0:
        raise ValueError(f"target_radius_m must be >= 0, got {target_radius_m!r}")
    goal_cell = ws.require_free("goal", goal)
    goal_pt = np.asarray(goal, dtype=np.float64).ravel()
    wind = drift.on_grid(grid).components  # (ndim, *shape), x-first
    ndim = grid.ndim
    shape = np.asarray(grid.shape)
    free = ws.free
    n_all = int(np.prod(grid.shape))

    direction = field.direction  # x-first
    dnorm = np.sqrt(np.sum(direction**2, axis=0))
    has_dir = (dnorm > _MIN_DIRECTION) & free
    centres = grid.cell_centres()
    dist_goal = np.sqrt(sum((c - g) ** 2 for c, g in zip(centres, goal_pt)))
    target = free & (dist_goal <= radius)
    target[goal_cell] = True

    # sweep order: rank in increasing V over free cells, ties broken by flat index (stable)
    flat_free = np.flatnonzero(free.ravel())
    vflat = field.potential.ravel()
    order = flat_free[np.argsort(vflat[flat_free], kind="stable")]
    rank = np.full(n_all, -1, dtype=np.int64)
    rank[order] = np.arange(order.size)

    movers = free & ~target
    idx = np.argwhere(movers)  # (m, ndim) array order
    m = idx.shape[0]
    flat_m = np.asarray(np.ravel_multi_index(idx.T, grid.shape) if m else np.zeros(0), dtype=np.int64)
    h_arr = np.asarray(grid.spacing_m[::-1])  # array-order spacing
    d_arr = np.stack([direction[ndim - 1 - a].ravel()[flat_m] for a in range(ndim)], axis=1)  # (m, ndim)
    has = has_dir.ravel()[flat_m]

    # foot of the ray on the neighbour ring: the dominant axis moves exactly one cell
    with np.errstate(divide="ignore", invalid="ignore"):
        steps = np.where(np.abs(d_arr) > 1e-12, h_arr / np.abs(d_arr), np.inf)
    s = np.min(steps, axis=1)
    s = np.where(has & np.isfinite(s), s, 0.0)
    off = np.clip(s[:, None] * d_arr / h_arr, -1.0, 1.0)
    lo = np.clip(np.floor(off), -1, 0)
    frac = off - lo

    corner_idx = []
    corner_w = []
    for corner in itertools.product((0, 1), repeat=ndim):
        c = np.asarray(corner)
        nb = idx + lo.astype(np.int64) + c
        w = np.prod(np.where(c == 1, frac, 1.0 - frac), axis=1)
        inside = np.all((nb >= 0) & (nb < shape), axis=1)
        nb_flat = np.where(inside, np.ravel_multi_index(np.clip(nb, 0, shape - 1).T, grid.shape), 0)
        ok = inside & has & (w > 1e-12) & (rank[nb_flat] >= 0) & (rank[nb_flat] < rank[flat_m])
        corner_idx.append(nb_flat)
        corner_w.append(np.where(ok, w, 0.0))
    cidx = np.stack(corner_idx, axis=1)  # (m, 2^ndim)
    cw = np.stack(corner_w, axis=1)
    wsum = cw.sum(axis=1)
    guarded = wsum < 1.0 - 1e-9
    use_ring = wsum > 1e-9
    cw = np.where(use_ring[:, None], cw / np.where(use_ring, wsum, 1.0)[:, None], 0.0)

    # steepest-neighbour fallback where nothing on the foot's stencil is usable
    need = ~use_ring
    if np.any(need):
        best = np.full(int(need.sum()), -1, dtype=np.int64)
        best_v = np.full(best.size, np.inf)
        sub = idx[need]
        own = rank[flat_m[need]]
        for offs in itertools.product((-1, 0, 1), repeat=ndim):
            if not any(offs):
                continue
            nb = sub + np.asarray(offs)
            inside = np.all((nb >= 0) & (nb < shape), axis=1)
            nb_flat = np.where(inside, np.ravel_multi_index(np.clip(nb, 0, shape - 1).T, grid.shape), 0)
            ok = inside & (rank[nb_flat] >= 0) & (rank[nb_flat] < own)
            v = np.where(ok, vflat[nb_flat], np.inf)
            better = ok & (v < best_v)
            best = np.where(better, nb_flat, best)
            best_v = np.where(better, v, best_v)
        fb_idx = np.zeros_like(cidx[need])
        fb_w = np.zeros_like(cw[need])
        fb_idx[:, 0] = np.maximum(best, 0)
        fb_w[:, 0] = (best >= 0).astype(np.float64)
        cidx[need] = fb_idx
        cw[need] = fb_w
    stuck = cw.sum(axis=1) < 0.5
    n_fallback = int(np.count_nonzero(need & ~stuck))

    # actual displacement to the (renormalised) foot, world x-first
    cidx_nd = np.stack(np.unravel_index(cidx, grid.shape), axis=-1)  # (m, k, ndim) array order
    disp_arr = np.sum(cw[..., None] * (cidx_nd - idx[:, None, :]), axis=1) * h_arr  # (m, ndim)
    ds = np.sqrt(np.sum(disp_arr**2, axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        motion = np.where(ds[:, None] > 0, disp_arr / np.where(ds > 0, ds, 1.0)[:, None], 0.0)
    motion_x = motion[:, ::-1].T  # (ndim, m) x-first
    wind_m = np.stack([wind[k].ravel()[flat_m] for k in range(ndim)])

    # trapezoid rule: own point cost with the motion direction, foot from the neighbours' own directions
    fc_self = point_cost(motion_x, wind_m)
    fc_cell = point_cost(direction, wind).ravel()
    fc_nb = np.where(has_dir.ravel()[cidx], fc_cell[cidx], fc_self[:, None])
    c_cost = ds * 0.5 * (fc_self + np.sum(cw * fc_nb, axis=1))
    rhs = [c_cost, ds]
    if airspeed_mps is not None:
        inv_self = 1.0 / ground_speed(motion_x, wind_m, airspeed_mps)
        inv_cell = 1.0 / ground_speed(direction, wind, airspeed_mps).ravel()
        inv_nb = np.where(has_dir.ravel()[cidx], inv_cell[cidx], inv_self[:, None])
        rhs.append(ds * 0.5 * (inv_self + np.sum(cw * inv_nb, axis=1)))
    if substeps > 0 and m:
        chain = _characteristics(
            grid, field, wind, free, target, rank, flat_m, has & ~stuck, goal_pt, radius, substeps, airspeed_mps
        )
        sel, c_idx, c_w, c_rhs = chain
        cidx[sel], cw[sel] = c_idx, c_w
        for k, col in enumerate(c_rhs):
            rhs[k][sel] = col
        n_chain = int(sel.sum())
    else:
        n_chain = 0
    rhs.append(stuck.astype(np.float64))

    nfree = order.size
    rows = np.repeat(rank[flat_m], cidx.shape[1])
    cols = rank[cidx.ravel()]
    vals = -cw.ravel()
    keep = vals != 0.0
    lower = sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(nfree, nfree))
    system = (sp.identity(nfree, format="csr") + lower).tocsr()
    b = np.zeros((nfree, len(rhs)))
    for k, r in enumerate(rhs):
        b[rank[flat_m], k] = np.where(stuck, 0.0, r) if k < len(rhs) - 1 else r
    sol = spsolve_triangular(system, b, lower=True) if nfree else b
    sol = np.asarray(sol).reshape(nfree, len(rhs))

    reach_flat = np.zeros(n_all, dtype=bool)
    reach_flat[order] = sol[:, -1] < STALL_MASS_LIMIT
    reachable = reach_flat.reshape(grid.shape)

    def _field(col: int) -> np.ndarray:
        out = np.full(n_all, np.inf)
        out[order] = sol[:, col]
        out[~reach_flat] = np.inf
        return out.reshape(grid.shape)

    cost = _field(0)
    length = _field(1)
    travel = _field(2) if airspeed_mps is not None else None
    n_unreach = int(np.count_nonzero(free & ~reachable))
    status = "ok" if n_unreach == 0 else "partial"
    if n_unreach:
        _LOG.warning("policy %d: %d free cells do not reach the target (U = inf)", field.template_index, n_unreach)
    seconds = time.perf_counter() - t0
    _LOG.debug(
        "cost-to-go of policy %d on %s: %.3f s, %d on characteristics, %d guarded, %d fallback",
        field.template_index, grid.shape, seconds, n_chain, int(np.count_nonzero(guarded)), n_fallback,
    )
    return CostToGo(
        grid=grid,
        cost=cost,
        time_s=travel,
        length_m=length,
        reachable=reachable,
        template_index=field.template_index,
        airspeed_mps=None if airspeed_mps is None else float(airspeed_mps),
        fallback_cells=n_fallback,
        seconds=seconds,
        status=status,
    )


def _characteristics(
    grid: GridSpec,
    field: GuidanceField,
    wind: np.ndarray,
    free: np.ndarray,
    target: np.ndarray,
    rank: np.ndarray,
    flat_m: np.ndarray,
    usable: np.ndarray,
    goal: np.ndarray,
    radius: float,
    substeps: int,
    airspeed_mps: float | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """Follow the policy from every cell for ``substeps`` half-cell midpoint steps (as ``integrate_path``).

    Returns (selected rows, corner indices, weights, [cost, length(, time)] along the chain) for the
    cells whose chain moved and whose end point has a usable multilinear stencil (free corners lower
    in V) or entered the target; the others keep the one-ring discretisation.
    """
    ndim = grid.ndim
    shape = np.asarray(grid.shape)
    step = 0.5 * min(grid.spacing_m)
    centres = np.stack([c.ravel()[flat_m] for c in grid.cell_centres()], axis=1)
    pos = centres.copy()
    active = usable.copy()
    hit = np.zeros(active.shape, dtype=bool)
    moved = np.zeros(active.shape, dtype=np.int64)
    acc_cost = np.zeros(active.shape)
    acc_len = np.zeros(active.shape)
    acc_time = np.zeros(active.shape)
    # one (ncell, 2 ndim) table: the guidance direction and the drift, interpolated with shared weights
    table = np.concatenate([field.direction.reshape(ndim, -1), wind.reshape(ndim, -1)]).T.copy()
    for _ in range(substeps):
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        p = pos[rows]
        d1 = _unit(_gather(grid, table[:, :ndim], p))
        mid_vals = _gather(grid, table, p + 0.5 * step * d1)
        d2 = _unit(mid_vals[:, :ndim])
        d2 = np.where(np.linalg.norm(d2, axis=1, keepdims=True) > _MIN_DIRECTION, d2, d1)
        q = p + step * d2
        cell = grid.cell_index(q)
        inside = np.all((cell >= 0) & (cell < shape), axis=1)
        ok = inside & (np.linalg.norm(d2, axis=1) > _MIN_DIRECTION)
        ok[ok] = free[tuple(cell[ok].T)]
        wind_mid = mid_vals[:, ndim:].T
        fc = point_cost(d2.T, wind_mid)
        acc_cost[rows[ok]] += fc[ok] * step
        acc_len[rows[ok]] += step
        if airspeed_mps is not None:
            acc_time[rows[ok]] += step / ground_speed(d2.T, wind_mid, airspeed_mps)[ok]
        pos[rows[ok]] = q[ok]
        moved[rows[ok]] += 1
        active[rows[~ok]] = False
        arrived = ok & (np.linalg.norm(q - goal, axis=1) <= radius)
        hit[rows[arrived]] = True
        active[rows[arrived]] = False
        into_target = np.zeros_like(ok)
        into_target[ok] = target[tuple(cell[ok].T)]
        active[rows[into_target]] = False  # end on the target cells' stencil (U = 0 there)
    # multilinear stencil at the chain's end
    frac_idx = grid.fractional_index(pos)
    lo = np.clip(np.floor(frac_idx).astype(np.int64), 0, np.maximum(shape - 2, 0))
    t = np.clip(frac_idx - lo, 0.0, 1.0)
    own = rank[flat_m]
    corner_idx, corner_w = [], []
    for corner in itertools.product((0, 1), repeat=ndim):
        c = np.asarray(corner)
        nb = np.minimum(lo + c, shape - 1)
        w = np.prod(np.where(c == 1, t, 1.0 - t), axis=1)
        nb_flat = np.ravel_multi_index(nb.T, grid.shape)
        ok = (w > 1e-12) & (rank[nb_flat] >= 0) & (rank[nb_flat] < own)
        corner_idx.append(nb_flat)
        corner_w.append(np.where(ok, w, 0.0))
    cidx = np.stack(corner_idx, axis=1)
    cw = np.stack(corner_w, axis=1)
    wsum = cw.sum(axis=1)
    good = (moved > 0) & (hit | (wsum > 0.5))
    cw = np.where(hit[:, None], 0.0, cw / np.where(wsum > 0, wsum, 1.0)[:, None])
    rhs = [acc_cost[good], acc_len[good]] + ([acc_time[good]] if airspeed_mps is not None else [])
    return good, cidx[good], cw[good], rhs


def _gather(grid: GridSpec, table: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Multilinear interpolation of a (ncell, C) cell table at (n, ndim) points (clamped to the edge)."""
    shape = np.asarray(grid.shape)
    f = np.clip(grid.fractional_index(points), 0.0, shape - 1.0)
    lo = np.minimum(np.floor(f).astype(np.int64), np.maximum(shape - 2, 0))
    t = f - lo
    strides = np.array([int(np.prod(shape[k + 1 :])) for k in range(grid.ndim)])  # row-major, in cells
    out = np.zeros((points.shape[0], table.shape[1]))
    for corner in itertools.product((0, 1), repeat=grid.ndim):
        c = np.asarray(corner)
        flat = (np.minimum(lo + c, shape - 1) * strides).sum(axis=1)
        w = np.prod(np.where(c == 1, t, 1.0 - t), axis=1)
        out += table[flat] * w[:, None]
    return out


def _unit(d: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return np.where(n > 1e-12, d / np.maximum(n, 1e-12), 0.0)


def _masked_interp(grid: GridSpec, values: np.ndarray, mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Multilinear interpolation using only cells in ``mask`` (weights renormalised); inf where none."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    finite = np.where(mask, values, 0.0)
    num = interpolate(grid, finite, pts, outside=0.0)
    den = interpolate(grid, mask.astype(np.float64), pts, outside=0.0)
    ok = den > 1e-9
    return np.where(ok, num / np.where(ok, den, 1.0), np.inf)
