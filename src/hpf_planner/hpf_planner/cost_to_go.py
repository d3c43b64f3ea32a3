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
triangular and one forward substitution (a Gauss-Seidel sweep in that order) gives U on every
free cell. The travel time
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

One-step characteristics: where no blocked cell, map edge or target cell lies within reach of
a cell's characteristic and the field turns by at most ``STRAIGHT_TOLERANCE_CELLS`` over it
(with k1, k2 the unit directions at the cell and at the characteristic's midpoint, length L:
``L |k2 - k1| <=`` the tolerance, i.e. the Euler and midpoint ends differ by at most that), the
``substeps`` half-cell steps are one midpoint step of the same length L, with Fc and ds / g at
its midpoint. That is most cells of an open map (92 % at 512x512 with a central block), and it
moves the cost off the per-step loop: U agrees with the stepped characteristics to 0.01 %
(median) and 0.1 % (99th percentile) on a vortex round a block (test_cost_to_go_core). The
system is written in sweep order straight into compressed sparse rows, no COO sort.

Monotonicity guard: a neighbour of the foot that is an obstacle, outside the map or not
lower in V is dropped and the rest renormalised; a cell with none left steps to its
lowest-V free neighbour (steepest descent). A cell with no lower neighbour at all
(a stagnation cell, which a harmonic V only has at the target) is unreachable, and so is
every cell that drains mostly (``STALL_MASS_LIMIT``) into such cells: U = inf there.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.interpolate import interpolate
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from pyamg.amg_core import gauss_seidel
from scipy import ndimage
from scipy.sparse.linalg import spsolve_triangular

from .navigation import MAP_CACHE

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
#: A characteristic is one midpoint step when the field turns by at most this over it: the gap between the
#: Euler and the midpoint ends of the step, cells (about kappa L^2 / 2 on a field line of curvature kappa).
STRAIGHT_TOLERANCE_CELLS = 0.1
#: Unit directions shorter than this count as "no direction" (target, obstacle interior).
_MIN_DIRECTION = 0.5
#: Cells per block of the characteristics and the one-ring rows: their per-cell temporaries (a few hundred bytes
#: a cell) are bounded by the block, not the map. Every row is computed on its own, so blocks change no number.
BLOCK_CELLS = 1 << 17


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
    wind = drift.on_grid(grid).components.reshape(grid.ndim, -1)  # (ndim, ncell), x-first
    direction = field.direction.reshape(grid.ndim, -1)
    free = ws.free.ravel()
    n_all = free.size
    has_dir = (np.sum(direction * direction, axis=0) > _MIN_DIRECTION**2) & free
    order, rank = _sweep_order(free, field.potential.ravel())
    geometry = _Geometry.of(ws, goal_pt, goal_cell, radius, substeps, rank.dtype)
    target, movers = geometry.target, geometry.movers
    own = rank[movers]
    stuck = _no_lower_neighbour(rank, grid.shape, movers)
    tables = _Tables(grid, direction, wind, has_dir, rank, field.potential.ravel(), airspeed_mps)
    k = 2**grid.ndim
    cidx = np.zeros((movers.size, k), dtype=rank.dtype)  # the stencil corners' ranks (int32 below 2^31 cells)
    cw = np.zeros((movers.size, k))
    rhs = np.zeros((movers.size, 3 if airspeed_mps is not None else 2))
    done = np.zeros(movers.size, dtype=bool)
    n_chain = [0, 0]
    if substeps > 0 and movers.size:
        usable = has_dir[movers] & ~stuck
        reach = int(math.ceil(0.5 * substeps)) + 1
        room = MAP_CACHE.get(ws, ("cost-to-go room", reach), lambda: _room(free, grid.shape, reach))
        for lo in range(0, movers.size, BLOCK_CELLS):
            block = slice(lo, lo + BLOCK_CELLS)  # views: the block's rows are written in place
            pos, static = geometry.block(lo, tables, room)
            n_one, n_stepped = _characteristics(tables, free, target, static, movers[block], usable[block], goal_pt,
                                                radius, substeps, (cidx[block], cw[block], rhs[block], done[block]),
                                                pos)
            n_chain[0] += n_one
            n_chain[1] += n_stepped
        del room, usable
    ring = np.flatnonzero(~done)
    n_fallback = 0
    for lo in range(0, ring.size, BLOCK_CELLS):
        part = ring[lo: lo + BLOCK_CELLS]
        r_idx, r_w, r_rhs, n_part = _one_ring(tables, movers[part])
        cidx[part], cw[part], rhs[part] = np.take(rank, r_idx), r_w, r_rhs  # the corners' ranks
        n_fallback += n_part
        del r_idx, r_w, r_rhs
    del tables, movers
    stuck = np.zeros(done.size, dtype=bool)  # a characteristic that reached the goal has no weights: U(end) = 0
    stuck[ring[cw[ring].sum(axis=1) < 0.5]] = True
    rhs[stuck] = 0.0
    stencil = [cidx, cw]
    del cidx, cw  # (released inside, as soon as each is read)
    system = _system_of(order.size, own, rank, stencil, ranked=True)
    b = _right_hand_sides(order.size, own, rhs, stuck)
    del rhs, stuck, own
    sol = _solve(system, b)
    del system, b

    reach_flat = np.zeros(n_all, dtype=bool)
    reach_flat[order] = sol[-1] < STALL_MASS_LIMIT
    reachable = reach_flat.reshape(grid.shape)

    def _field(col: int) -> np.ndarray:
        out = np.full(n_all, np.inf)
        out[order] = sol[col]
        out[~reach_flat] = np.inf
        return out.reshape(grid.shape)

    cost = _field(0)
    length = _field(1)
    travel = _field(2) if airspeed_mps is not None else None
    n_unreach = int(np.count_nonzero(free & ~reach_flat))
    status = "ok" if n_unreach == 0 else "partial"
    if n_unreach:
        _LOG.warning("policy %d: %d free cells do not reach the target (U = inf)", field.template_index, n_unreach)
    seconds = time.perf_counter() - t0
    _LOG.debug(
        "cost-to-go of policy %d on %s: %.3f s, %d one-step and %d stepped characteristics, %d one-ring, %d fallback",
        field.template_index, grid.shape, seconds, n_chain[0], n_chain[1], ring.size, n_fallback,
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


class _Geometry:
    """What the cost-to-go of one map and target needs that no field or wind changes (kept in ``MAP_CACHE``).

    The target cells, the movers (the other free cells, in flat order) and per block of ``BLOCK_CELLS`` movers
    their array-order indices and the part of the one-step test that is the map's: no blocked cell nor the map edge
    within reach (``room``), the goal farther than the target radius plus the characteristic and its stencil. A
    re-plan on the same map and goal (a new template) reads them; maps above ``KEEP_CELLS`` cells compute them
    each time (the same numbers).
    """

    #: Maps of at most this many cells keep their geometry (about 22 bytes a cell in 2-D).
    KEEP_CELLS = 1 << 21

    def __init__(self, grid: GridSpec, free: np.ndarray, goal: np.ndarray, goal_cell: tuple[int, ...],
                 radius: float, substeps: int, index: np.dtype, *, keep: bool = True) -> None:
        self.grid = grid
        self.keep = keep  # keep the blocks' tables (a geometry that is itself kept)
        self.goal, self.radius, self.substeps = goal, radius, substeps
        target = _target_cells(grid, goal, radius) & free
        target[int(np.ravel_multi_index(goal_cell, grid.shape))] = True
        self.target = target
        self.movers = np.flatnonzero(free & ~target).astype(index, copy=False)
        target.setflags(write=False)
        self.movers.setflags(write=False)
        self._blocks: dict[tuple[int, int], tuple[list[np.ndarray], np.ndarray]] = {}  # (lo, block size) ->

    @classmethod
    def of(cls, ws: Workspace, goal: np.ndarray, goal_cell: tuple[int, ...], radius: float, substeps: int,
           index: np.dtype) -> "_Geometry":
        def make(keep: bool = True) -> _Geometry:
            return cls(ws.grid, ws.free.ravel(), goal, goal_cell, radius, substeps, index, keep=keep)
        if ws.occupied.size > cls.KEEP_CELLS or not MAP_CACHE.keeps:
            return make(keep=False)
        name = ("cost-to-go geometry", tuple(goal.tolist()), goal_cell, float(radius), int(substeps), str(index))
        return MAP_CACHE.get(ws, name, make)

    def block(self, lo: int, tab: "_Tables", room: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """The movers ``lo`` .. ``lo + BLOCK_CELLS``: their array-order indices and the map's part of the one-step test.

        ``room``: :func:`_room`'s mask for the characteristics' reach.
        """
        hit = self._blocks.get((lo, BLOCK_CELLS))
        if hit is not None:
            return hit
        cells = self.movers[lo: lo + BLOCK_CELLS]
        pos = tab.axes_of(cells)
        length = 0.5 * self.substeps  # cells
        g = self.goal
        dist_goal = np.sqrt(sum((p * tab.h + tab.grid.origin[tab.ndim - 1 - a] + 0.5 * tab.h - g[tab.ndim - 1 - a])
                                ** 2 for a, p in enumerate(pos)))
        static = room[cells] & (dist_goal > self.radius + (length + 2.0) * tab.h)
        if self.keep:
            for arr in (*pos, static):
                arr.setflags(write=False)
            self._blocks[(lo, BLOCK_CELLS)] = (pos, static)
        return pos, static


def _target_cells(grid: GridSpec, goal: np.ndarray, radius: float) -> np.ndarray:
    """Flat mask of the cells whose centre is within ``radius`` of ``goal`` (broadcast over the axes)."""
    dist2 = np.zeros(grid.shape)
    for k, centres in enumerate(grid.axis_centres()):  # x-first; array axis ndim - 1 - k
        shape = [1] * grid.ndim
        shape[grid.ndim - 1 - k] = centres.size
        dist2 = dist2 + ((centres - goal[k]) ** 2).reshape(shape)
    return (np.sqrt(dist2) <= radius).ravel()


def _sweep_order(free: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free cells in increasing V, ties by flat index (stable), and every cell's rank (-1 if not free).

    Both int32 below 2^31 cells (int64 above).
    """
    flat_free = np.flatnonzero(free)
    vals = v[flat_free]
    perm = np.argsort(vals)  # the fast unstable sort; the stable one only when V has ties
    if perm.size > 1 and np.any(np.diff(vals[perm]) == 0):
        perm = np.argsort(vals, kind="stable")
    index = np.int32 if free.size < 2**31 else np.int64  # cell indices and ranks
    order = flat_free[perm].astype(index)
    del perm
    rank = np.full(free.size, -1, dtype=index)
    rank[order] = np.arange(order.size, dtype=index)
    return order, rank


def _no_lower_neighbour(rank: np.ndarray, shape: tuple[int, ...], cells: np.ndarray) -> np.ndarray:
    """For ``cells``: no free neighbour (of the 3^ndim - 1) comes earlier in the sweep (a stagnation cell)."""
    big = np.iinfo(rank.dtype).max
    padded = np.pad(np.where(rank >= 0, rank, big).reshape(shape), 1, constant_values=big)
    low = np.full(shape, big, dtype=rank.dtype)
    for offs in itertools.product((0, 1, 2), repeat=len(shape)):
        if all(o == 1 for o in offs):
            continue
        low = np.minimum(low, padded[tuple(slice(o, o + n) for o, n in zip(offs, shape))])
    return low.ravel()[cells] > rank[cells]


class _Tables:
    """Flat per-cell columns in ARRAY order (axis a is world axis ndim - 1 - a) and interpolation at points."""

    def __init__(self, grid: GridSpec, direction: np.ndarray, wind: np.ndarray, has_dir: np.ndarray,
                 rank: np.ndarray, v: np.ndarray, airspeed_mps: float | None) -> None:
        self.grid = grid
        self.ndim = grid.ndim
        self.shape = np.asarray(grid.shape)
        self.strides = [int(np.prod(grid.shape[a + 1:])) for a in range(grid.ndim)]
        self.h = grid.resolution_m
        self.dir = [np.ascontiguousarray(direction[self.ndim - 1 - a]) for a in range(self.ndim)]
        self.wind = [np.ascontiguousarray(wind[self.ndim - 1 - a]) for a in range(self.ndim)]
        self._packed_dir = _pairs(self.dir)
        self._both: np.ndarray | None = None
        if self.ndim == 2:
            # the direction and the wind of a cell side by side, (x + i y) each, read together at the midpoints; the
            # direction alone is read from the same table (a column view: the wind is held once, 16 bytes a cell)
            both = np.empty((self._packed_dir[0].size, 2), dtype=np.complex128)
            both[:, 0] = self._packed_dir[0]
            both[:, 1] = _pairs(self.wind)[0]
            self._both, self._packed_dir, self._packed_wind = both, [both[:, 0]], []
        else:
            self._packed_wind = _pairs(self.wind)
        self.has_dir = has_dir
        self.rank = rank
        self.v = v
        self.airspeed_mps = airspeed_mps

    def axes_of(self, flat: np.ndarray) -> list[np.ndarray]:
        """Array-order integer index of flat cells, one array per axis."""
        out, rest = [], flat
        for stride in self.strides:
            q, rest = np.divmod(rest, stride)
            out.append(q.astype(np.float64))
        return out

    def corners(self, pos: list[np.ndarray], clamp: bool) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
        """Multilinear corners of array-order positions ``pos``: the lower corner, each corner's offset and weight.

        The lower corner's flat index, then per corner (its flat offset from it, its weight). ``clamp``: positions
        are clamped to the grid first (sampling, as ``_gather``); otherwise only the stencil's lower corner is (the
        characteristic's end, whose weights then stay as they fall). The corners in ``itertools.product`` order
        (the last axis fastest), each weight the product of its axes' factors in axis order (the factors ``1 - t``
        computed once, the products of the leading axes shared). A corner's values are read as
        ``np.take(column[offset:], base)``.
        """
        base: np.ndarray | None = None
        factors, step = [], []
        for a, p in enumerate(pos):
            n = int(self.shape[a])
            if clamp:
                f = np.minimum(np.maximum(p, 0.0), n - 1.0)
                low = np.minimum(f.astype(np.int64), max(n - 2, 0))  # f >= 0: the truncation is the floor
                t = f - low
            else:
                low_f = np.minimum(np.maximum(np.floor(p), 0.0), max(n - 2, 0))
                low = low_f.astype(np.int64)
                t = np.minimum(np.maximum(p - low_f, 0.0), 1.0)
            if self.strides[a] != 1:
                low *= self.strides[a]
            if base is None:
                base = low
            else:
                base += low
            factors.append((1.0 - t, t))
            step.append(self.strides[a] if n > 1 else 0)  # lo + 1 <= n - 1 (lo <= n - 2), or the one cell
        acc: list[tuple[int, np.ndarray | None]] = [(0, None)]
        for a in range(self.ndim):
            acc = [(off + c * step[a], factors[a][c] if w is None else w * factors[a][c])
                   for off, w in acc for c in (0, 1)]
        assert base is not None
        return base, acc  # type: ignore[return-value]

    def sample(self, pos: list[np.ndarray], wind: bool = False) -> list[np.ndarray]:
        """The direction (and the wind) interpolated multilinearly at ``pos`` (clamped to the grid's centres).

        Returns the array-order direction components, then (``wind``) the wind's. The columns are held in
        pairs as complex numbers, so one gather reads two (in 2-D with the wind, direction and wind are one
        row of two); the corner terms are summed in place.
        """
        base, corners = self.corners(pos, clamp=True)
        if wind and self._both is not None:
            both = None
            for off, w in corners:
                term = np.take(self._both[off:], base, axis=0)
                term *= w[:, None]
                if both is None:
                    both = term
                else:
                    both += term
            assert both is not None
            return [both[:, 0].real, both[:, 0].imag, both[:, 1].real, both[:, 1].imag]
        packed = self._packed_dir + (self._packed_wind if wind else [])
        acc: list = [None] * len(packed)
        for off, w in corners:
            for k, col in enumerate(packed):
                # (2-D: the direction is a column of the (direction, wind) table; np.take would copy all of it)
                term = np.take(col[off:], base) if col.flags.c_contiguous else col[off:][base]
                term *= w
                if acc[k] is None:
                    acc[k] = term
                else:
                    acc[k] += term
        out = []
        for group in (acc[: len(self._packed_dir)], acc[len(self._packed_dir):]):
            cols = []
            for a in group:
                cols += [a.real, a.imag] if np.iscomplexobj(a) else [a]
            out += cols[: self.ndim]
        return out

    def stencil(self, pos: list[np.ndarray], own: np.ndarray,
                out: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The multilinear corners of the end points ``pos``, as their ranks, and their weights (zero where not used).

        A corner is used when it comes earlier in the sweep than ``own`` (free and lower in V). (m, 2^ndim) corner
        ranks (-1: blocked; the rank's integer type) and weights, written into ``out`` when given.
        """
        m, unsigned = own.shape[0], np.dtype(f"u{self.rank.dtype.itemsize}")
        own_u = own.view(unsigned)  # own >= 0; a blocked corner's rank -1 is the largest unsigned value
        if out is None:
            idx, ws = np.empty((m, 2**self.ndim), dtype=self.rank.dtype), np.zeros((m, 2**self.ndim))
        else:
            idx, ws = out
            ws[:] = 0.0
        base, corners = self.corners(pos, clamp=False)
        for j, (off, w) in enumerate(corners):
            r = np.take(self.rank[off:], base)
            idx[:, j] = r
            use = r.view(unsigned) < own_u  # 0 <= rank < own
            use &= w > 1e-12
            np.copyto(ws[:, j], w, where=use)
        return idx, ws

    def numbers(self, d: list[np.ndarray], w: list[np.ndarray], ds: np.ndarray,
                out: np.ndarray | None = None) -> np.ndarray:
        """Columns (Fc ds, ds[, ds / g]) for motion ``d`` through wind ``w`` (array order) over lengths ``ds``.

        :func:`point_cost` and :func:`ground_speed` of the x-first vectors, the dot products they share formed
        once (the same sums in the same order). Written into ``out`` (m, columns) when given.
        """
        dx, wx = d[::-1], w[::-1]
        dd, ww, dw = dx[0] * dx[0], wx[0] * wx[0], dx[0] * wx[0]
        for a in range(1, len(dx)):
            dd += dx[a] * dx[a]
            ww += wx[a] * wx[a]
            dw += dx[a] * wx[a]
        dn, wn = np.sqrt(dd), np.sqrt(ww)
        ok = (dn > 1e-12) & (wn > ZERO_DRIFT_MPS)
        cos = np.where(ok, dw / np.where(ok, dn * wn, 1.0), 0.0)
        del dd, dn, wn, ok
        cols = 3 if self.airspeed_mps is not None else 2
        res = np.empty((ds.shape[0], cols)) if out is None else out
        res[:, 0] = 0.5 * (1.0 - np.clip(cos, -1.0, 1.0)) * ds
        res[:, 1] = ds
        if self.airspeed_mps is not None:
            va = float(self.airspeed_mps)
            disc = va * va - np.maximum(ww - dw**2, 0.0)
            g = dw + np.sqrt(np.maximum(disc, 0.0))
            floor = MIN_GROUND_SPEED_FRACTION * va
            res[:, 2] = ds / np.where((disc > 0) & (g > floor), g, floor)
        return res


def _pairs(columns: list[np.ndarray]) -> list[np.ndarray]:
    """Real columns packed two to a complex one (an odd last one stays real)."""
    return [columns[i] + 1j * columns[i + 1] if i + 1 < len(columns) else columns[i]
            for i in range(0, len(columns), 2)]


def _unit(d: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
    """Unit vectors (zero where they vanish) and the lengths."""
    n = np.sqrt(sum(c * c for c in d))
    inv = np.where(n > 1e-12, 1.0 / np.maximum(n, 1e-12), 0.0)
    return [c * inv for c in d], n


def _characteristics(
    tab: _Tables,
    free: np.ndarray,
    target: np.ndarray,
    room: np.ndarray,
    cells: np.ndarray,
    usable: np.ndarray,
    goal: np.ndarray,
    radius: float,
    substeps: int,
    out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    pos: list[np.ndarray],
) -> tuple[int, int]:
    """The characteristics of the ``usable`` ones of ``cells``; the counts of one-step and stepped ones.

    ``out`` = (corner indices, weights, numbers, done): the rows of ``cells``, written in place. ``room``: per cell
    of ``cells``, no blocked cell, map edge nor target within reach (:meth:`_Geometry.block`); ``pos``: their
    array-order indices.

    First the one-step characteristics: where no blocked cell, map edge or target cell is within reach
    of a cell and the field turns by less than ``STRAIGHT_TOLERANCE_CELLS`` over the characteristic
    (module docstring), one midpoint step of the full length. Then, for the others, the policy is
    followed in ``substeps`` half-cell midpoint steps (as ``integrate_path``). A cell is selected (``done``)
    when its characteristic moved and its end has a usable multilinear stencil (free corners lower in
    V) or entered the target; the others keep the one-ring discretisation. ``room`` is :func:`_room`'s
    mask for ``reach = ceil(substeps / 2) + 1``. The one-step is computed on every row, in place; a row it
    does not select is rewritten by the stepped characteristic or the one-ring row.
    """
    cidx, cw, rhs, done = out
    length = 0.5 * substeps  # cells
    one = usable & room & (tab.v[cells] < 1.0)
    k1 = [np.take(col, cells) for col in tab.dir]
    vals = tab.sample([p + 0.5 * length * k for p, k in zip(pos, k1)], wind=True)
    k2, norm = _unit(vals[: tab.ndim])
    one &= norm > 1e-12
    one &= length * np.sqrt(sum((a - b) ** 2 for a, b in zip(k2, k1))) <= STRAIGHT_TOLERANCE_CELLS  # the turn
    del k1, norm
    tab.stencil([p + length * k for p, k in zip(pos, k2)], np.take(tab.rank, cells), out=(cidx, cw))
    wsum = cw.sum(axis=1)
    one &= wsum > 0.5
    with np.errstate(divide="ignore", invalid="ignore"):  # rows not selected: rewritten below
        np.divide(cw, wsum[:, None], out=cw)
    del wsum
    tab.numbers(k2, vals[tab.ndim:], np.full(cells.size, length * tab.h), out=rhs)
    del k2, vals
    done |= one
    rest = np.flatnonzero(usable & ~one)
    n_stepped = 0
    if rest.size:
        s_sel, s_idx, s_w, s_rhs = _stepped(tab, free, target, cells, rest, pos, goal, radius, substeps)
        cidx[s_sel], cw[s_sel], rhs[s_sel] = s_idx, s_w, s_rhs
        done[s_sel] = True
        n_stepped = s_sel.size
    return int(np.count_nonzero(one)), n_stepped


def _room(free: np.ndarray, shape: tuple[int, ...], reach: int) -> np.ndarray:
    """Flat mask: every cell within ``reach`` cells (chessboard) is free and inside the map.

    The end stencil of a characteristic of ``length`` cells lies within ``ceil(length) + 1`` cells.
    """
    return ndimage.minimum_filter(np.pad(free.reshape(shape), 1).view(np.uint8), size=2 * reach + 1,
                                  mode="constant", cval=0)[(slice(1, -1),) * len(shape)].ravel().astype(bool)


def _stepped(
    tab: _Tables,
    free: np.ndarray,
    target: np.ndarray,
    cells: np.ndarray,
    rows: np.ndarray,
    pos_all: list[np.ndarray],
    goal: np.ndarray,
    radius: float,
    substeps: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Characteristics of ``cells[rows]`` in ``substeps`` half-cell midpoint steps (the module docstring)."""
    ndim, step = tab.ndim, 0.5  # cells
    origin = np.asarray(tab.grid.origin[::-1])  # array order
    goal_a = (goal[::-1] - origin) / tab.h - 0.5  # the goal's fractional array index
    pos = [p[rows].copy() for p in pos_all]
    m = rows.size
    active = np.ones(m, dtype=bool)
    hit = np.zeros(m, dtype=bool)
    moved = np.zeros(m, dtype=np.int64)
    acc = np.zeros((m, 3 if tab.airspeed_mps is not None else 2))
    for _ in range(substeps):
        live = np.flatnonzero(active)
        if live.size == 0:
            break
        p = [c[live] for c in pos]
        d1, _ = _unit(tab.sample(p))
        vals = tab.sample([c + 0.5 * step * d for c, d in zip(p, d1)], wind=True)
        d2, n2 = _unit(vals[:ndim])
        d2 = [np.where(n2 > _MIN_DIRECTION, a, b) for a, b in zip(d2, d1)]
        q = [c + step * d for c, d in zip(p, d2)]
        cell = [np.floor(c + 0.5).astype(np.int64) for c in q]
        inside = np.ones(live.size, dtype=bool)
        for a, c in enumerate(cell):
            inside &= (c >= 0) & (c < tab.shape[a])
        moving = np.sqrt(sum(c * c for c in d2)) > _MIN_DIRECTION
        flat = np.zeros(live.size, dtype=np.int64)
        for a, c in enumerate(cell):
            flat += np.clip(c, 0, tab.shape[a] - 1) * tab.strides[a]
        ok = inside & moving & free[flat]
        rows_ok = live[ok]
        acc[rows_ok] += tab.numbers([d[ok] for d in d2], [w[ok] for w in vals[ndim:]],
                                    np.full(int(ok.sum()), step * tab.h))
        for c, qq in zip(pos, q):
            c[rows_ok] = qq[ok]
        moved[rows_ok] += 1
        active[live[~ok]] = False
        near = ok & (np.sqrt(sum((qq - g) ** 2 for qq, g in zip(q, goal_a))) * tab.h <= radius)
        hit[live[near]] = True
        active[live[near]] = False
        active[live[ok & target[flat]]] = False  # end on the target cells' stencil (U = 0 there)
    c_idx, c_w = tab.stencil(pos, tab.rank[cells[rows]])
    wsum = c_w.sum(axis=1)
    good = (moved > 0) & (hit | (wsum > 0.5))
    c_w = np.where(hit[:, None], 0.0, c_w / np.where(wsum > 0, wsum, 1.0)[:, None])
    return rows[good], c_idx[good], c_w[good], acc[good]


def _one_ring(tab: _Tables, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The one-ring rows of ``cells`` (module docstring): corner indices, weights, numbers, fallback count."""
    ndim, shape, grid = tab.ndim, tab.shape, tab.grid
    idx = np.stack(np.unravel_index(cells, grid.shape), axis=1)  # (m, ndim) array order
    own = tab.rank[cells]
    has = tab.has_dir[cells]
    d_arr = np.stack([d[cells] for d in tab.dir], axis=1)
    # foot of the ray on the neighbour ring: the dominant axis moves exactly one cell
    with np.errstate(divide="ignore", invalid="ignore"):
        steps = np.where(np.abs(d_arr) > 1e-12, 1.0 / np.abs(d_arr), np.inf)
    s = np.min(steps, axis=1)
    s = np.where(has & np.isfinite(s), s, 0.0)
    off = np.clip(s[:, None] * d_arr, -1.0, 1.0)
    lo = np.clip(np.floor(off), -1, 0)
    frac = off - lo
    corner_idx, corner_w = [], []
    for corner in itertools.product((0, 1), repeat=ndim):
        c = np.asarray(corner)
        nb = idx + lo.astype(np.int64) + c
        w = np.prod(np.where(c == 1, frac, 1.0 - frac), axis=1)
        inside = np.all((nb >= 0) & (nb < shape), axis=1)
        nb_flat = np.where(inside, np.ravel_multi_index(np.clip(nb, 0, shape - 1).T, grid.shape), 0)
        ok = inside & has & (w > 1e-12) & (tab.rank[nb_flat] >= 0) & (tab.rank[nb_flat] < own)
        corner_idx.append(nb_flat)
        corner_w.append(np.where(ok, w, 0.0))
    cidx = np.stack(corner_idx, axis=1)
    cw = np.stack(corner_w, axis=1)
    wsum = cw.sum(axis=1)
    use_ring = wsum > 1e-9
    cw = np.where(use_ring[:, None], cw / np.where(use_ring, wsum, 1.0)[:, None], 0.0)
    # steepest-neighbour fallback where nothing on the foot's stencil is usable
    need = ~use_ring
    if np.any(need):
        best = np.full(int(need.sum()), -1, dtype=np.int64)
        best_v = np.full(best.size, np.inf)
        sub = idx[need]
        sub_rank = own[need]
        for offs in itertools.product((-1, 0, 1), repeat=ndim):
            if not any(offs):
                continue
            nb = sub + np.asarray(offs)
            inside = np.all((nb >= 0) & (nb < shape), axis=1)
            nb_flat = np.where(inside, np.ravel_multi_index(np.clip(nb, 0, shape - 1).T, grid.shape), 0)
            ok = inside & (tab.rank[nb_flat] >= 0) & (tab.rank[nb_flat] < sub_rank)
            v = np.where(ok, tab.v[nb_flat], np.inf)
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
    disp = np.sum(cw[..., None] * (cidx_nd - idx[:, None, :]), axis=1) * tab.h  # (m, ndim) array order
    ds = np.sqrt(np.sum(disp**2, axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        motion = np.where(ds[:, None] > 0, disp / np.where(ds > 0, ds, 1.0)[:, None], 0.0)
    motion_x = motion[:, ::-1].T  # (ndim, m) x-first
    wind_m = np.stack([tab.wind[ndim - 1 - k][cells] for k in range(ndim)])
    # trapezoid rule: own point cost with the motion direction, foot from the neighbours' own directions
    nb_dir = np.stack([tab.dir[ndim - 1 - k][cidx] for k in range(ndim)])  # (ndim, m, k) x-first
    nb_wind = np.stack([tab.wind[ndim - 1 - k][cidx] for k in range(ndim)])
    nb_has = tab.has_dir[cidx]
    fc_self = point_cost(motion_x, wind_m)
    fc_nb = np.where(nb_has, point_cost(nb_dir, nb_wind), fc_self[:, None])
    cols = [ds * 0.5 * (fc_self + np.sum(cw * fc_nb, axis=1)), ds]
    if tab.airspeed_mps is not None:
        inv_self = 1.0 / ground_speed(motion_x, wind_m, tab.airspeed_mps)
        inv_nb = np.where(nb_has, 1.0 / ground_speed(nb_dir, nb_wind, tab.airspeed_mps), inv_self[:, None])
        cols.append(ds * 0.5 * (inv_self + np.sum(cw * inv_nb, axis=1)))
    return cidx, cw, np.stack(cols, axis=1), n_fallback


def _system(nfree: int, own: np.ndarray, rank: np.ndarray, cidx: np.ndarray, cw: np.ndarray, *,
            ranked: bool = False) -> sp.csr_matrix:
    """``I - P`` in sweep order (lower triangular), written directly in compressed sparse rows.

    ``cidx``: the movers' stencil cells (flat indices), or their ranks with ``ranked`` (as the characteristics
    write them); ``cw`` their weights. :func:`_system_of` of ``[cidx, cw]``.
    """
    return _system_of(nfree, own, rank, [cidx, cw], ranked=ranked)


def _system_of(nfree: int, own: np.ndarray, rank: np.ndarray, stencil: list[np.ndarray], *,
               ranked: bool = False) -> sp.csr_matrix:
    """:func:`_system` of ``stencil = [cidx, cw]``, which it empties: each is released as soon as it is read.

    One row of 2^ndim + 1 entries per free cell in sweep order (rank): a mover's (``own``) stencil weights (an
    unused corner as a zero on the diagonal, which the solve skips) and the unit diagonal, last; a target cell's
    row is the diagonal alone (U = 0). Column indices are int32 (below 2^31 entries). The movers' rows are
    gathered in sweep order (``np.take``, in blocks of ``BLOCK_CELLS``) and copied run by run between the
    target rows (a few cells, the lowest in V: usually one run), row by row where the runs are many. The values
    first, then the weights are released (a caller that holds no other reference frees them here) and the
    columns are written, a zero weight's from the value it left (-0.0): the weights, the corners and both
    outputs are never all held at once.
    """
    cidx, cw = stencil
    stencil.clear()
    k = cidx.shape[1]
    index = np.int32 if (k + 1) * nfree < 2**31 else np.int64
    slot: np.ndarray = np.full(nfree, -1, dtype=index)  # row -> the mover computed for it (-1: a target row)
    slot[own] = np.arange(own.size, dtype=index)
    mover = slot >= 0
    perm = slot[mover]  # the movers in sweep order
    rows = np.flatnonzero(mover).astype(index, copy=False)
    del slot
    targets = np.flatnonzero(~mover).astype(index, copy=False)
    del mover
    blocks = []  # per block: its movers, their rows and the runs of consecutive rows (None: row by row)
    for lo in range(0, perm.size, BLOCK_CELLS):
        part, at = perm[lo: lo + BLOCK_CELLS], rows[lo: lo + BLOCK_CELLS]
        cuts = np.flatnonzero(np.diff(at) != 1) + 1  # where a target row interrupts the block's rows
        runs = None
        if cuts.size <= 64:
            runs = [(int(a), int(b), slice(int(at[a]), int(at[a]) + int(b - a)))
                    for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [at.size]]))]
        blocks.append((part, at, runs))
    vals = np.empty((nfree, k + 1))
    vals[targets, :k] = -0.0
    vals[targets, k] = 1.0
    for part, at, runs in blocks:
        w = np.take(cw, part, axis=0)
        np.negative(w, out=w)
        if runs is not None:
            for a, b, dst in runs:
                vals[dst, :k], vals[dst, k] = w[a:b], 1.0
        else:
            vals[at, :k], vals[at, k] = w, 1.0
        del w
    del cw
    cols = np.empty((nfree, k + 1), dtype=index)
    cols[targets] = targets[:, None]
    for part, at, runs in blocks:
        c = np.take(cidx, part, axis=0)
        if not ranked:
            c = np.take(rank, c)
        if runs is not None:
            for a, b, dst in runs:
                np.copyto(c[a:b], at[a:b, None], where=vals[dst, :k] == 0.0)  # an unused corner: the diagonal
                cols[dst, :k], cols[dst, k] = c[a:b], at[a:b]
        else:
            np.copyto(c, at[:, None], where=vals[at, :k] == 0.0)
            cols[at, :k], cols[at, k] = c, at
        del c
    indptr = np.arange(0, (k + 1) * nfree + 1, k + 1, dtype=index)
    return sp.csr_matrix((vals.reshape(-1), cols.reshape(-1), indptr), shape=(nfree, nfree))


def _right_hand_sides(nfree: int, own: np.ndarray, rhs: np.ndarray, stuck: np.ndarray) -> list[np.ndarray]:
    """The columns of ``rhs`` and the stagnation indicator ``stuck`` in sweep order (zero on target rows).

    One array per column, as :func:`_solve` sweeps them one by one: each a quarter of one (nfree, 4) table, so it
    can take memory the allocator already holds (the table would be a fresh mapping, +32 MB of RSS at 1024^2).
    """
    cols = []
    for j in range(rhs.shape[1] + 1):
        col = np.zeros(nfree)
        col[own] = rhs[:, j] if j < rhs.shape[1] else stuck
        cols.append(col)
    return cols


def _solve(system: sp.csr_matrix, b: list[np.ndarray]) -> list[np.ndarray]:
    """``(I - P) U = c`` (:func:`_system`, :func:`_right_hand_sides`): forward substitution, column by column.

    ``I - P`` is lower triangular with a unit diagonal in sweep order, so one forward Gauss-Seidel sweep over its
    rows (pyamg's compiled ``gauss_seidel``: ``x_i = (b_i - sum_j a_ij x_j) / a_ii``, the row's entries in
    storage order, a zero corner on the diagonal skipped) is the exact solve; it reads the CSR arrays as they are.
    Each column is solved in place (``x`` is ``b``: row i reads b_i before it writes x_i, and only the x_j, j < i,
    that it solved before), so the columns of ``b`` are overwritten and returned (below 2^31 entries).
    Equal to a sparse triangular solve (SuperLU) to a few units in the last place: only the order of the sums
    differs. Above 2^31 entries (int64 indices), SuperLU's solve of the transposed CSR. The last column of the
    result is each cell's mass that ends in a stagnation cell.
    """
    nfree = system.shape[0]
    if not nfree:
        return [np.zeros(0) for _ in b]
    if system.indices.dtype != np.int32 or system.indptr.dtype != np.int32:
        sol = spsolve_triangular(system, np.stack(b, axis=1), lower=True, unit_diagonal=True, overwrite_A=True,
                                 overwrite_b=True)
        sol = np.asarray(sol).reshape(nfree, len(b))
        return [np.ascontiguousarray(sol[:, j]) for j in range(len(b))]
    data = np.ascontiguousarray(system.data, dtype=np.float64)
    for col in b:
        gauss_seidel(system.indptr, system.indices, data, col, col, 0, nfree, 1)
    return b


def _masked_interp(grid: GridSpec, values: np.ndarray, mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Multilinear interpolation using only cells in ``mask`` (weights renormalised); inf where none."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    finite = np.where(mask, values, 0.0)
    num = interpolate(grid, finite, pts, outside=0.0)
    den = interpolate(grid, mask.astype(np.float64), pts, outside=0.0)
    ok = den > 1e-9
    return np.where(ok, num / np.where(ok, den, 1.0), np.inf)
