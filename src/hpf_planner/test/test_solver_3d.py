"""3-D planning numerics on terrain: the drift-aware solve, guidance, the time-optimal mode and climb limits.

Phase 1 of issue 22, ROS-free. What the existing n-D code does in 3-D is tested directly (the solver, the guidance
field, path integration). Two pieces are PROTOTYPES kept here until their owners take them over (docs/three_d.md):

- a 3-D time-optimal mode (``_time_optimal_3d``): the Varadhan/Randers scheme of ``hpf_planner.time_optimal``
  with the 3-D Selling decomposition (the package refuses 3-D workspaces today), compared with a 26-connected
  Zermelo grid search (``_grid_search_26``);
- the climb limit as a vertical conductance ``k^2`` (``_climb_limited``): the isotropic solver on a grid whose
  physical layers are ``k`` times thinner than its cells are wide, an exact change of variables z' = z / k.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from drift_forecast.terrain import HeightMap, VerticalLimits, load_terrain, voxelize
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.wind_profile import WindProfile, profile_drift
from hpf_common.workspace import VoxelMap, Workspace
from hpf_planner.navigation import descent_direction_cells, guidance_field, integrate_path, integrate_paths
from hpf_planner.solver import SolverOptions, solve_potential
from hpf_planner.time_optimal import auto_epsilon
from hpf_planner.walls import drop_into_blocked
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from hpf_planner import plan_mode

REPO = Path(__file__).resolve().parents[3]
TERRAIN = REPO / "src" / "drift_forecast" / "config" / "maps" / "terrain"
VA = 15.0
OFFSETS_26 = [o for o in itertools.product((-1, 0, 1), repeat=3) if any(o)]  # (dx, dy, dz) in cells


# =============================================================================================== helpers
def _workspace(vm: VoxelMap) -> Workspace:
    return Workspace(vm.grid, vm.occupied)


def _shear_over(vm: VoxelMap, u10: float, v10: float, exponent: float = 0.3, lift_m: float | None = 60.0
                ) -> DriftTemplate:
    """A power-law shear over the terrain (height above the local ground) with orographic lift."""
    cols = GridSpec(vm.grid.origin[:2], vm.grid.spacing_m[:2], vm.grid.shape[1:])
    base = DriftTemplate.from_uv(cols, np.full(cols.shape, u10), np.full(cols.shape, v10))
    return profile_drift(base, vm.grid, WindProfile("power", 10.0, exponent=exponent), ground_m=vm.ground_m,
                         orographic_decay_m=lift_m)


def _assert_paths_stay_free(ws: Workspace, paths: list[np.ndarray]) -> None:
    """Every path stays in free voxels: its points, and every segment with the box of cells it can cross.

    Segments are cut into pieces of at most h/4 (the integration steps of h/2 into 2, the last step to the goal into
    up to 8); a straight piece between points in cells at most one apart per axis lies in the box of cells between
    them (its convex hull does), so checking every cell of those boxes sees any cut through an edge or a corner.
    """
    grid = ws.grid
    h = ws.resolution_m
    a = np.concatenate([p[:-1] for p in paths])
    b = np.concatenate([p[1:] for p in paths])
    pieces = np.clip(np.ceil(np.linalg.norm(b - a, axis=1) / (0.25 * h)).astype(np.int64), 1, None)
    assert pieces.max() <= 8, "a path step longer than two cells"
    for k in np.unique(pieces):
        sel = pieces == k
        t = np.linspace(0.0, 1.0, int(k) + 1)[None, :, None]
        pts = (a[sel][:, None] * (1.0 - t) + b[sel][:, None] * t).reshape(-1, 3)
        assert np.all(grid.contains(pts)), "a path leaves the grid"
        cells = np.clip(grid.cell_index(pts), 0, np.asarray(grid.shape) - 1).reshape(-1, int(k) + 1, 3)
        assert not np.any(ws.occupied[tuple(cells.reshape(-1, 3).T)]), "a path point lies in an occupied voxel"
        c0, c1 = cells[:, :-1].reshape(-1, 3), cells[:, 1:].reshape(-1, 3)
        assert np.all(np.abs(c1 - c0) <= 1)
        for corner in itertools.product((False, True), repeat=3):
            mid = np.where(np.asarray(corner)[None] & (c1 != c0), c1, c0)
            assert not np.any(ws.occupied[tuple(mid.T)]), "a path cuts through an occupied voxel's edge or corner"


def _flight_time_s(points: np.ndarray, drift: DriftTemplate | None, va: float = VA) -> float:
    """Zermelo flight time along a polyline: ground speed ``w.e + sqrt(va^2 - |w|^2 + (w.e)^2)`` per segment."""
    d = np.diff(points, axis=0)
    length = np.linalg.norm(d, axis=1)
    keep = length > 0
    d, length = d[keep], length[keep]
    e = d / length[:, None]
    w = np.zeros_like(e) if drift is None else drift.sample(0.5 * (points[:-1][keep] + points[1:][keep]))
    along = np.sum(w * e, axis=1)
    disc = va * va - np.sum(w * w, axis=1) + along**2
    gs = along + np.sqrt(np.maximum(disc, 0.0))
    if np.any(gs <= 0):
        return math.inf
    return float(np.sum(length / gs))


def _zermelo_speed(wind: np.ndarray, e: np.ndarray, va: float) -> np.ndarray:
    """Ground speed along unit ``e`` (3,) through ``wind`` (n, 3); NaN where it cannot be flown."""
    along = wind @ e
    disc = va * va - np.sum(wind * wind, axis=1) + along**2
    gs = along + np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0) & (gs > 0), gs, np.nan)


@lru_cache(maxsize=256)
def _segment_shifts(offset: tuple[int, int, int]) -> tuple[tuple[int, int, int], ...]:
    """Array shifts (dz, dy, dx) of every cell a straight segment from a cell centre to centre + offset touches.

    Conservative: a sample on a cell border counts the cells on both sides (no edge or corner cutting).
    """
    o = np.asarray(offset[::-1], dtype=np.float64)  # array order
    shifts = set()
    for t in np.linspace(0.0, 1.0, 8 * int(np.max(np.abs(o))) + 1):
        for eps in itertools.product((-1e-9, 1e-9), repeat=3):
            shifts.add(tuple(int(v) for v in np.floor(t * o + 0.5 + np.asarray(eps))))
    return tuple(sorted(shifts))


def _clear_for_offset(free: np.ndarray, offset: tuple[int, int, int]) -> np.ndarray:
    """Boolean ``free.shape``: the segment from each cell to cell + offset (x, y, z cells) stays in free cells."""
    pad = int(max(abs(v) for v in offset)) + 1
    padded = np.pad(free, pad, constant_values=False)
    ok = free.copy()
    nz, ny, nx = free.shape
    for dz, dy, dx in _segment_shifts(offset):
        ok &= padded[pad + dz: pad + dz + nz, pad + dy: pad + dy + ny, pad + dx: pad + dx + nx]
    return ok


# =============================================================================================== 26-connected search
def _grid_search_26(ws: Workspace, wind: np.ndarray, goal_cell: tuple[int, int, int], va: float = VA) -> np.ndarray:
    """Minimum flight time (s) from every cell TO the goal on the 26-connected grid graph (Dijkstra).

    Edge time ``L/2 (1/gs_a + 1/gs_b)`` with the Zermelo ground speed of each end cell's wind (exact for a wind
    constant on each half edge); an edge whose segment touches an occupied voxel (edges and corners included) is
    left out. The search of the seed paper's reference [8], in 3-D.
    """
    grid, free = ws.grid, ws.free
    h = ws.resolution_m
    shape = np.asarray(grid.shape)
    flat_wind = wind.reshape(3, -1).T
    src_all, dst_all, t_all = [], [], []
    cells = np.argwhere(free)
    for off in OFFSETS_26:
        step = np.asarray(off[::-1])
        nb = cells + step
        ok = np.all((nb >= 0) & (nb < shape), axis=1)
        a, b = cells[ok], nb[ok]
        clear = _clear_for_offset(free, off)[tuple(a.T)]
        a, b = a[clear], b[clear]
        fa = np.ravel_multi_index(tuple(a.T), grid.shape)
        fb = np.ravel_multi_index(tuple(b.T), grid.shape)
        e = np.asarray(off, dtype=np.float64) / np.linalg.norm(off)
        length = h * float(np.linalg.norm(off))
        t = 0.5 * length * (1.0 / _zermelo_speed(flat_wind[fa], e, va) + 1.0 / _zermelo_speed(flat_wind[fb], e, va))
        good = np.isfinite(t)
        src_all.append(fa[good])
        dst_all.append(fb[good])
        t_all.append(t[good])
    n = free.size
    graph = sp.csr_matrix((np.concatenate(t_all), (np.concatenate(src_all), np.concatenate(dst_all))), shape=(n, n))
    goal_flat = int(np.ravel_multi_index(goal_cell, grid.shape))
    return dijkstra(graph.T.tocsr(), directed=True, indices=goal_flat).reshape(grid.shape)


# =============================================================================================== 3-D time-optimal
def _selling_3d(tensors: np.ndarray, max_iter: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Selling's decomposition of 3x3 SPD tensors: ``D = sum_k rho_k e_k e_k^T``, rho_k >= 0, 6 integer offsets.

    Superbase (b0..b3) of Z^3, sum 0; while some ``b_i^T D b_j > 0``: ``b_i -> -b_i``, ``b_k -> b_k + b_i``,
    ``b_l -> b_l + b_i`` (k, l the other two). Then ``rho_ij = -b_i^T D b_j`` and ``e_ij = b_k x b_l``.
    Returns weights (n, 6) and offsets (n, 6, 3) in (x, y, z) order.
    """
    d = np.asarray(tensors, dtype=np.float64)
    n = d.shape[0]
    base = np.broadcast_to(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, -1, -1]], dtype=np.int64), (n, 4, 3)).copy()
    pairs = list(itertools.combinations(range(4), 2))
    others = [tuple(k for k in range(4) if k not in p) for p in pairs]
    tol = 1e-12 * np.abs(d).reshape(n, 9).max(axis=1)

    def dots() -> np.ndarray:
        return np.stack([np.einsum("ni,nij,nj->n", base[:, i], d, base[:, j]) for i, j in pairs], axis=1)

    for _ in range(max_iter):
        dt = dots()
        bad = dt > tol[:, None]
        todo = np.flatnonzero(bad.any(axis=1))
        if todo.size == 0:
            break
        which = np.argmax(bad[todo], axis=1)
        ii = np.array([p[0] for p in pairs])[which]
        kk = np.array([o[0] for o in others])[which]
        ll = np.array([o[1] for o in others])[which]
        bi = base[todo, ii].copy()
        base[todo, ii] = -bi
        base[todo, kk] += bi
        base[todo, ll] += bi
    else:
        raise AssertionError("Selling's algorithm did not terminate")
    dt = dots()
    offsets = np.stack([np.cross(base[:, k], base[:, ll]) for k, ll in others], axis=1)
    return np.maximum(-dt, 0.0), offsets


def _time_optimal_3d(ws: Workspace, drift: DriftTemplate | None, goal: tuple[float, float, float], va: float = VA
                     ) -> tuple[np.ndarray, GuidanceField, float]:
    """PROTOTYPE of the 3-D time-optimal mode: travel time T (s), its ground-track guidance and eps.

    The linear scheme of ``hpf_planner.time_optimal.varadhan`` (BBM 2021) in 3-D:
    ``u - eps^2 Tr(A Hess u) - 2 eps <w, grad u> = 0``, ``A = va^2 I - w w^T``, u = 1 at the goal, 0 in obstacles,
    ``T = -eps log u``; Tr(A Hess u) by the 3-D Selling decomposition, the drift term centred on the same offsets
    where monotone (``|<A^-1 w, e_k>| <= eps``), upwind elsewhere. Without the log-domain scaling of the 2-D code
    (these grids keep u above 1e-300). Guidance: the ground-track direction ``va h + w``, h = -grad T / |grad T|.
    """
    grid, free = ws.grid, ws.free
    h = ws.resolution_m
    goal_cell = ws.require_free("goal", goal)
    labels, _ = ndimage.label(free)
    reach = labels == labels[goal_cell]
    wind = np.zeros((3, *grid.shape)) if drift is None else np.array(drift.on_grid(grid).components)
    cells = np.argwhere(reach)
    w = wind[:, reach].T  # (n, 3) in cell order of argwhere (row-major)
    lam = va * va - np.sum(w * w, axis=1)
    assert np.all(lam > 0), "prototype: wind must stay below the airspeed"
    tensors = va * va * np.eye(3)[None] - w[:, :, None] * w[:, None, :]
    rho, off = _selling_3d(tensors / (h * h))
    drift_c = np.einsum("ni,nki->nk", w / lam[:, None], off * h)  # <A^-1 w, h e_k>, s
    max_wind = float(np.sqrt(np.max(np.sum(w * w, axis=1), initial=0.0)))
    eps = auto_epsilon(grid, va, max_wind)  # the 2-D rule: eps * va ~ 0.7-1.3 cells on these grids
    flat = np.ravel_multi_index(tuple(cells.T), grid.shape)
    pos = np.full(reach.size, -1, dtype=np.int64)
    pos[flat] = np.arange(flat.size)
    diag = np.ones(flat.size)
    rows, cols, vals = [], [], []
    shape = np.asarray(grid.shape)
    clear_cache: dict[tuple[int, int, int], np.ndarray] = {}
    for k in range(6):
        r, c = rho[:, k], drift_c[:, k]
        centred = np.abs(c) <= eps
        plus = np.where(centred, eps * r * (eps + c), eps * r * (eps + 2.0 * np.maximum(c, 0.0)))
        minus = np.where(centred, eps * r * (eps - c), eps * r * (eps + 2.0 * np.maximum(-c, 0.0)))
        for sign, coef in ((1, plus), (-1, minus)):
            step = sign * off[:, k, ::-1]  # array order
            nb = cells + step
            inside = np.all((nb >= 0) & (nb < shape), axis=1)
            ok = inside.copy()
            for o in {tuple(int(v) for v in s) for s in (sign * off[inside, k])}:
                if o not in clear_cache:
                    clear_cache[o] = _clear_for_offset(reach, o)
                sel = inside & np.all(sign * off[:, k] == np.asarray(o), axis=1)
                ok[sel] = clear_cache[o][tuple(cells[sel].T)]
            diag += coef
            keep = ok & (coef > 0)
            rows.append(np.flatnonzero(keep))
            cols.append(pos[np.ravel_multi_index(tuple(nb[keep].T), grid.shape)])
            vals.append(-coef[keep])
    r_all, c_all, v_all = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    g = int(pos[np.ravel_multi_index(goal_cell, grid.shape)])
    keep = r_all != g
    diag[g] = 1.0
    n = flat.size
    mat = sp.csr_matrix((np.concatenate([v_all[keep], diag]), (np.concatenate([r_all[keep], np.arange(n)]),
                                                               np.concatenate([c_all[keep], np.arange(n)]))),
                        shape=(n, n))
    rhs = np.zeros(n)
    rhs[g] = 1.0
    lu = spla.splu(mat.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    u = lu.solve(rhs)
    assert np.all(u > 1e-300), f"prototype: u underflows (min {u.min():.3g}); needs the log-domain scaling"
    travel = np.full(grid.shape, np.inf)
    travel[reach] = -eps * np.log(u)
    travel[goal_cell] = 0.0
    return travel, _ground_track_guidance(ws, travel, wind, va, goal_cell), eps


def _ground_track_guidance(ws: Workspace, travel: np.ndarray, wind: np.ndarray, va: float,
                           goal_cell: tuple[int, ...]) -> GuidanceField:
    """Unit ground-track direction ``va h + w`` (h the optimal heading -grad T/|grad T|), no part into walls."""
    finite = np.isfinite(travel) & ws.free
    grads = []
    for ax in range(3):
        fwd, bwd = np.roll(travel, -1, axis=ax), np.roll(travel, 1, axis=ax)
        fok, bok = np.roll(finite, -1, axis=ax), np.roll(finite, 1, axis=ax)
        edge_hi = [slice(None)] * 3
        edge_lo = [slice(None)] * 3
        edge_hi[ax], edge_lo[ax] = slice(-1, None), slice(0, 1)
        fok[tuple(edge_hi)] = False
        bok[tuple(edge_lo)] = False
        with np.errstate(invalid="ignore"):
            g = np.where(fok & bok, (fwd - bwd) / 2, np.where(fok, fwd - travel, np.where(bok, travel - bwd, 0.0)))
        grads.append(np.where(finite, g, 0.0) / ws.resolution_m)
    heading = -np.stack(grads[::-1])  # world order
    norm = np.sqrt(np.sum(heading**2, axis=0))
    heading = np.where(norm > 0, heading / np.where(norm > 0, norm, 1.0), 0.0)
    d = np.where(norm > 0, va * heading + wind, 0.0)
    d = drop_into_blocked(d, finite)
    potential = np.where(finite, travel / (np.max(travel[finite]) * (1 + 1e-6)), 1.0)
    norm = np.sqrt(np.sum(d**2, axis=0))
    stuck = finite & (norm <= 1e-12 * max(float(norm.max()), 1.0))
    stuck[goal_cell] = False
    if np.any(stuck):
        d = np.where(stuck[None], descent_direction_cells(potential, finite, goal_cell), d)
        norm = np.sqrt(np.sum(d**2, axis=0))
    d = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), 0.0)
    d[:, goal_cell[0], goal_cell[1], goal_cell[2]] = 0.0
    return GuidanceField(ws.grid, potential, d, goal_cell=goal_cell)


# =============================================================================================== climb limit
def _climb_limited(heights: HeightMap, ceiling_m: float, k: float) -> tuple[Workspace, GridSpec]:
    """PROTOTYPE of the climb limit: the vertical conductance ``k^2`` as a change of variables z' = z / k.

    The terrain is voxelised with layers ``k h`` thick (h the horizontal cell); the solver sees cubic cells of side h
    (z' = z / k), where ``div(Fu grad' V) = 0`` is ``div(Fu diag(1, 1, k^2) grad V) = 0`` in physical coordinates
    (FV face coefficients: x faces ``dy dz / dx = k h``, z faces ``k^2 dx dy / dz = k h``: the same matrix). Returns
    the stretched workspace and the physical grid.
    """
    h = heights.grid.resolution_m
    vm = voxelize(heights, VerticalLimits(0.0, ceiling_m, k * h))
    stretched = GridSpec(vm.grid.origin[:2] + (vm.grid.origin[2] / k,), (h, h, h), vm.grid.shape)
    return Workspace(stretched, vm.occupied), vm.grid


def _stretch(points: np.ndarray, k: float, *, inverse: bool = False) -> np.ndarray:
    """Physical points -> stretched ones (z' = z / k), or back."""
    p = np.array(points, dtype=np.float64)
    p[..., 2] = p[..., 2] * k if inverse else p[..., 2] / k
    return p


def _stretch_drift(drift: DriftTemplate, stretched: GridSpec, k: float) -> DriftTemplate:
    """The physical drift on the stretched grid: a velocity, so w' = w / k (u, v unchanged)."""
    comps = np.array(drift.components)
    comps[2] /= k
    return DriftTemplate(stretched, comps, drift.valid_from_s, drift.name + " (stretched)")


def _flight_path_angles(points: np.ndarray, window_m: float) -> np.ndarray:
    """|gamma| (rad) of a physical path over consecutive pieces of ``window_m`` of horizontal distance.

    (Over a window rather than per integration step: the steps follow the voxel staircase of the terrain layers.)
    """
    d = np.diff(points, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])
    marks = np.arange(0.0, s[-1], window_m)
    z = np.interp(np.append(marks, s[-1]), s, points[:, 2])
    run = np.diff(np.append(marks, s[-1]))
    keep = run > 0.25 * window_m
    return np.arctan2(np.abs(np.diff(z))[keep], run[keep])


# =============================================================================================== (a) analytic slab
SLAB_M = 640.0


def _slab(n: int, drift: str, utility: str, weight: float = 0.85) -> tuple[float, float]:
    """A 4 x 4 cell box along x between Neumann planes, start at x = 0, goal at x = 640 m.

    Away from the point-like start and goal cells (their transverse modes decay like exp(-pi x / 4 cells)) the
    solution is 1-D: ``-(Fu V')' = 0`` with Fu a function of x only (grad V = V' e_x, so cos(grad V, Psi) =
    -u / |Psi| for the goal at +x), hence ``V = a - b G(x)``, ``G(x) = int_0^x dx' / Fu(x')``. a, b (the end
    resistances) are fitted by least squares on the middle half. Returns (max deviation from the fitted 1-D
    solution, max transverse spread), both relative to the V range of the middle half.
    """
    h = SLAB_M / n
    grid = GridSpec.square((0.0, 0.0, 0.0), h, (4, 4, n))
    x3 = grid.cell_centres()[0]
    if drift == "uniform":
        def along(x: np.ndarray) -> np.ndarray:
            return np.full_like(x, 6.0)
        cross, up = 3.0, 1.5
    else:
        def along(x: np.ndarray) -> np.ndarray:
            return 6.0 * np.sin(2.0 * np.pi * x / SLAB_M)
        cross, up = 3.0, 1.0
    tpl = DriftTemplate.from_uv(grid, along(x3), np.full(grid.shape, cross), np.full(grid.shape, up))
    c = 1.5 * h
    sol = solve_potential(Workspace.empty(grid), tpl, (0.5 * h, c, c), (SLAB_M - 0.5 * h, c, c),
                          SolverOptions(utility=utility, drift_weight=weight))
    assert sol.converged, sol.status
    xs = np.linspace(0.0, SLAB_M, 200001)
    u = along(xs)
    if utility == "harmonic":
        fu = np.ones_like(xs)
    elif utility == "paper":
        fu = 1.0 + weight * u / np.sqrt(u**2 + cross**2 + up**2)  # eq. 8 with cos = -u / |Psi|, times K = 2
    else:  # ground speed along +x through the wind: the vehicle crabs against the cross and vertical wind
        fu = 1.0 - weight + weight * (u + np.sqrt(VA**2 - cross**2 - up**2)) / VA
    integrand = 1.0 / fu
    g = np.concatenate([[0.0], np.cumsum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(xs))])
    x = grid.axis_centres()[0]
    mid = (x > 0.25 * SLAB_M) & (x < 0.75 * SLAB_M)
    v_mid = sol.potential[:, :, mid]
    line = v_mid.mean(axis=(0, 1))
    design = np.stack([np.ones(mid.sum()), np.interp(x[mid], xs, g)], axis=1)
    coef, *_ = np.linalg.lstsq(design, line, rcond=None)
    span = line.max() - line.min()
    spread = float((v_mid.max(axis=(0, 1)) - v_mid.min(axis=(0, 1))).max())
    return float(np.abs(design @ coef - line).max() / span), spread / span


@pytest.mark.parametrize("utility", ["harmonic", "paper", "ground-speed"])
def test_slab_uniform_drift_gives_the_linear_1d_profile(utility):
    # a uniform drift (with cross and vertical parts) leaves Fu uniform along the slab: V is exactly linear there
    error, spread = _slab(64, "uniform", utility)
    assert error < 1e-6 and spread < 2e-6, (error, spread)


@pytest.mark.parametrize("utility", ["paper", "ground-speed"])
def test_slab_varying_drift_converges_to_the_analytic_1d_solution(utility):
    # u(x) = 6 sin(2 pi x / L): Fu varies along the slab and V is the nonlinear profile a - b G(x); the FV solve
    # (harmonic face means of Fu) is a trapezoid rule for G: second order. Measured (paper): 3.1e-4, 7.7e-5, 1.9e-5.
    errors = [_slab(n, "varying", utility)[0] for n in (64, 128, 256)]
    assert errors[2] < 5e-5, errors
    assert errors[0] / errors[1] > 3.5 and errors[1] / errors[2] > 3.5, errors  # order ~2


# =============================================================================================== (b, c) every voxel
@pytest.mark.parametrize(
    "name, start, goal, wind, sample",
    [
        ("ridge", (30.0, 470.0, 30.0), (930.0, 490.0, 30.0), (4.0, 1.0), None),  # every free voxel
        ("urban", (20.0, 20.0, 5.0), (460.0, 460.0, 5.0), (3.0, 3.0), 4000),  # a random sample of 4000
    ],
)
def test_every_free_voxel_reaches_the_goal_and_no_path_enters_the_terrain(name, start, goal, wind, sample):
    vm = load_terrain(TERRAIN / f"{name}.yaml")
    ws = _workspace(vm)
    drift = _shear_over(vm, *wind)
    sol = plan_mode.solve_potential(ws, drift, start, goal, SolverOptions())
    assert sol.converged, sol.status
    reach = ws.free & sol.reachable
    assert reach.sum() == ws.free.sum()  # the shipped maps have no enclosed pockets
    # no local minima: every reachable voxel but the goal has a face neighbour with a lower V
    v = np.where(reach, sol.potential, np.inf)
    lower = np.zeros(v.shape, dtype=bool)
    for ax in range(3):
        for off in (-1, 1):
            nb = np.full(v.shape, np.inf)
            src = [slice(None)] * 3
            dst = [slice(None)] * 3
            src[ax], dst[ax] = (slice(1, None), slice(0, -1)) if off > 0 else (slice(0, -1), slice(1, None))
            nb[tuple(dst)] = v[tuple(src)]
            lower |= nb < v
    lower[sol.goal_index] = True
    assert lower[reach].all()
    gf = guidance_field(ws, sol)
    starts = ws.grid.points()[reach.ravel()]
    if sample is not None:
        starts = starts[np.random.default_rng(22).choice(len(starts), sample, replace=False)]
    results = integrate_paths(gf, ws, starts, goal)
    statuses = [r.status for r in results]
    assert statuses.count("reached") == len(results), {s: statuses.count(s) for s in set(statuses)}
    _assert_paths_stay_free(ws, [r.points for r in results])


def test_no_path_through_the_ridge_it_climbs_over_or_through_the_col():
    vm = load_terrain(TERRAIN / "ridge.yaml")
    ws = _workspace(vm)
    drift = _shear_over(vm, -3.0, 0.0)  # a headwind, strongest aloft: the low route through the col pays
    start, goal = (30.0, 150.0, 10.0), (930.0, 810.0, 10.0)
    sol = solve_potential(ws, drift, start, goal, SolverOptions())
    path = integrate_path(guidance_field(ws, sol), ws, start, goal, drift=drift)
    assert path.reached
    _assert_paths_stay_free(ws, [path.points])
    crest = np.argmin(np.abs(path.points[:, 0] - 480.0))
    x, y, z = path.points[crest]
    ground = vm.ground_m[int(y // 20.0), int(x // 20.0)]
    assert z > ground  # above the terrain where it crosses the ridge line
    with pytest.raises(ValueError, match="inside an obstacle"):
        integrate_path(guidance_field(ws, sol), ws, (490.0, 490.0, 30.0), goal)  # a start inside the ridge


# =============================================================================================== (d) time-optimal
def _flat_box() -> VoxelMap:
    g2 = GridSpec.square((0.0, 0.0), 10.0, (32, 32))
    return voxelize(HeightMap(g2, np.zeros(g2.shape)), VerticalLimits(0.0, 80.0))


def _small_ridge() -> VoxelMap:
    g2 = GridSpec.square((0.0, 0.0), 10.0, (32, 32))
    x = g2.cell_centres()[0]
    return voxelize(HeightMap(g2, 50.0 * np.exp(-((x - 160.0) / 40.0) ** 2)), VerticalLimits(0.0, 100.0))


def _small_town() -> VoxelMap:
    from drift_forecast.terrain import buildings_height_map

    g2 = GridSpec.square((0.0, 0.0), 10.0, (32, 32))
    blocks = [(40, 40, 110, 110, 50), (150, 40, 220, 110, 30), (40, 150, 110, 220, 70), (150, 150, 220, 220, 40),
              (250, 60, 300, 280, 60)]
    return voxelize(buildings_height_map(g2, blocks), VerticalLimits(0.0, 80.0))


def _uniform(vm: VoxelMap, u: float, v: float, w: float) -> DriftTemplate:
    shape = vm.grid.shape
    return DriftTemplate.from_uv(vm.grid, np.full(shape, u), np.full(shape, v), np.full(shape, w))


TIME_OPTIMAL_CASES = {
    # name: (voxels, drift of the voxels, start, goal); measured plan / 26-search ratios 0.92, 1.006, 0.94, 1.016, 0.99
    "diagonal tailwind, climbing": (_flat_box, lambda vm: _uniform(vm, 6.0, 2.0, 0.0), (25.0, 25.0, 15.0),
                                    (295.0, 255.0, 65.0)),
    "headwind with an updraft": (_flat_box, lambda vm: _uniform(vm, -6.0, 0.0, 1.0), (25.0, 155.0, 15.0),
                                 (295.0, 155.0, 15.0)),
    "ridge, tailwind shear": (_small_ridge, lambda vm: _shear_over(vm, 4.0, 0.0, 0.35), (25.0, 155.0, 15.0),
                              (295.0, 155.0, 15.0)),
    "ridge, headwind shear": (_small_ridge, lambda vm: _shear_over(vm, -4.0, 0.0, 0.35), (25.0, 155.0, 15.0),
                              (295.0, 155.0, 15.0)),
    "town, quartering shear": (_small_town, lambda vm: _shear_over(vm, 3.0, 3.0, 0.25, None), (15.0, 15.0, 5.0),
                               (305.0, 305.0, 5.0)),
}


@pytest.mark.parametrize("case", list(TIME_OPTIMAL_CASES))
def test_time_optimal_3d_plan_within_3_percent_of_a_26_connected_search(case):
    make_voxels, make_drift, start, goal = TIME_OPTIMAL_CASES[case]
    vm = make_voxels()
    ws = _workspace(vm)
    drift = make_drift(vm)
    travel, guidance, eps = _time_optimal_3d(ws, drift, goal)
    path = integrate_path(guidance, ws, start, goal)
    assert path.reached, path.status
    _assert_paths_stay_free(ws, [path.points])
    planned = _flight_time_s(path.points, drift)
    searched = _grid_search_26(ws, np.asarray(drift.components), ws.require_free("goal", goal))
    best_graph = float(searched[ws.require_free("start", start)])
    # the 26-connected graph overestimates off-lattice directions by up to 8 % (a (2, 1, 0) move costs 1 + sqrt 2
    # instead of sqrt 5), so the continuous plan may be faster; it must not be more than 3 % slower
    assert planned <= 1.03 * best_graph, (planned, best_graph)
    assert planned >= 0.9 * best_graph, (planned, best_graph)  # no plan beats the optimum by more than that
    assert np.all(np.isfinite(travel[ws.free]))


def test_time_optimal_3d_climbs_into_the_tailwind_aloft():
    vm = _small_ridge()
    ws = _workspace(vm)
    start, goal = (25.0, 155.0, 15.0), (295.0, 155.0, 15.0)
    tops = {}
    for sign in (1.0, -1.0):  # the shear makes the wind grow with height: climb for a tailwind, stay low in a headwind
        drift = _shear_over(vm, 4.0 * sign, 0.0, 0.35)
        _, guidance, _ = _time_optimal_3d(ws, drift, goal)
        path = integrate_path(guidance, ws, start, goal)
        assert path.reached
        tops[sign] = float(path.points[:, 2].max())
    assert tops[1.0] > tops[-1.0] + 10.0, tops  # measured 72 m and 58 m over a 50 m ridge


def test_selling_3d_decomposition_is_exact():
    rng = np.random.default_rng(3)
    w = rng.normal(size=(500, 3))
    w *= (rng.uniform(0.0, 0.9, 500) * VA / np.linalg.norm(w, axis=1))[:, None]
    tensors = VA**2 * np.eye(3)[None] - w[:, :, None] * w[:, None, :]
    rho, off = _selling_3d(tensors)
    assert np.all(rho >= 0)
    rebuilt = np.einsum("nk,nki,nkj->nij", rho, off.astype(float), off.astype(float))
    np.testing.assert_allclose(rebuilt, tensors, atol=1e-9 * VA**2)


@pytest.mark.xfail(raises=ValueError, strict=True,
                   reason="hpf_planner.time_optimal is 2-D only (workspace_parts, Selling 2x2, 16-neighbour Dijkstra);"
                          " the 3-D prototype above is what it needs (docs/three_d.md)")
def test_time_optimal_mode_accepts_a_3d_workspace():
    vm = _flat_box()
    plan_mode.solve_potential(_workspace(vm), _uniform(vm, 3.0, 0.0, 0.0), (25.0, 25.0, 15.0), (295.0, 255.0, 65.0),
                              SolverOptions(utility="time-optimal"))


# =============================================================================================== climb limit
def _anisotropic_reference(occupied: np.ndarray, spacing: tuple[float, float, float], k: float,
                           start: tuple[int, ...], goal: tuple[int, ...]) -> np.ndarray:
    """Independent FV solve of ``div(diag(1, 1, k^2) grad V) = 0`` on cells (dx, dy, dz), Neumann walls, spsolve."""
    dx, dy, dz = spacing
    coef = {2: dy * dz / dx, 1: dx * dz / dy, 0: k * k * dx * dy / dz}  # array axis -> face coefficient
    free = ~occupied
    idx = np.full(occupied.shape, -1)
    idx[free] = np.arange(free.sum())
    rows, cols, vals = [], [], []
    for ax in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax], hi[ax] = slice(0, -1), slice(1, None)
        both = free[tuple(lo)] & free[tuple(hi)]
        a, b = idx[tuple(lo)][both], idx[tuple(hi)][both]
        c = coef[ax]
        rows += [a, b, a, b]
        cols += [a, b, b, a]
        vals += [np.full(a.size, c), np.full(a.size, c), np.full(a.size, -c), np.full(a.size, -c)]
    n = int(free.sum())
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tolil()
    rhs = np.zeros(n)
    for cell, value in ((start, 1.0), (goal, 0.0)):
        r = idx[cell]
        A.rows[r], A.data[r] = [r], [1.0]
        rhs[r] = value
    out = np.full(occupied.shape, np.nan)
    out[free] = spla.spsolve(A.tocsr(), rhs)
    return out


def test_climb_stretch_is_exactly_an_anisotropic_vertical_conductance():
    g2 = GridSpec.square((0.0, 0.0), 20.0, (16, 20))
    x = g2.cell_centres()[0]
    hm = HeightMap(g2, 40.0 * np.exp(-((x - 200.0) / 50.0) ** 2))
    k = math.tan(math.radians(15.0))
    ws, physical = _climb_limited(hm, 80.0, k)
    assert physical.spacing_m == pytest.approx((20.0, 20.0, 20.0 * k)) and ws.grid.spacing_m == (20.0, 20.0, 20.0)
    start, goal = np.array([30.0, 150.0, 10.0]), np.array([370.0, 170.0, 30.0])
    sol = solve_potential(ws, None, _stretch(start, k), _stretch(goal, k), SolverOptions(utility="harmonic"))
    ref = _anisotropic_reference(ws.occupied, physical.spacing_m, k, sol.start_index, sol.goal_index)
    free = ws.free
    np.testing.assert_allclose(sol.potential[free], ref[free], atol=1e-8)
    # and it is not the isotropic solution on the same physical cells
    iso = _anisotropic_reference(ws.occupied, physical.spacing_m, 1.0, sol.start_index, sol.goal_index)
    assert np.abs(iso[free] - ref[free]).max() > 0.05


def test_climb_limit_keeps_the_flight_path_angle_over_a_ridge():
    from drift_forecast.terrain import slope_limited

    gamma = math.radians(15.0)
    k = math.tan(gamma)
    g2 = GridSpec.square((0.0, 0.0), 25.0, (32, 32))
    x = g2.cell_centres()[0]
    hm = HeightMap(g2, np.where(x > 0, 60.0 * np.exp(-((x - 400.0) / 50.0) ** 2), 0.0))  # 46 degree flanks
    hm = HeightMap(g2, np.where(hm.height_m < 1.0, 0.0, hm.height_m))
    start, goal = np.array([30.0, 410.0, 10.0]), np.array([770.0, 390.0, 10.0])
    worst = {}
    for label, heights, kk in (("isotropic", hm, 1.0), ("conductance only", hm, k),
                               ("conductance + slope envelope", slope_limited(hm, k), k)):
        ws, physical = _climb_limited(heights, 150.0, kk)
        drift = _stretch_drift(DriftTemplate.from_uv(physical, np.full(physical.shape, 4.0), np.zeros(physical.shape),
                                                     np.zeros(physical.shape)), ws.grid, kk)
        s0, g0 = _stretch(start, kk), _stretch(goal, kk)
        sol = solve_potential(ws, drift, s0, g0, SolverOptions())
        path = integrate_path(guidance_field(ws, sol), ws, s0, g0, drift=drift)
        assert path.reached
        _assert_paths_stay_free(ws, [path.points])
        angles = _flight_path_angles(_stretch(path.points, kk, inverse=True), 25.0)
        worst[label] = math.degrees(float(angles.max()))
    # measured (over 25 m of ground track): 27, 21 and 16 degrees. The conductance k^2 = tan^2 gamma_max alone lets
    # the path follow a flank steeper than gamma_max; over the slope envelope it climbs at ~45 degrees in the
    # stretched coordinates, i.e. at ~gamma_max
    assert worst["isotropic"] > 25.0, worst
    assert worst["conductance + slope envelope"] <= 15.0 + 2.0, worst
    assert worst["conductance only"] > worst["conductance + slope envelope"], worst
