"""3-D planning numerics on terrain: the drift-aware solve, guidance, the time-optimal mode and climb limits.

ROS-free. What the n-D code does in 3-D is tested directly (the solver, the guidance field, path integration).
The 3-D time-optimal mode (``hpf_planner.time_optimal.varadhan_3d``, through ``plan_mode.solve_potential``) is
compared with an independent 26-connected Zermelo grid search (``_grid_search_26``). The climb limit as a vertical
conductance ``k^2`` is ``hpf_planner.climb_limit``'s (the exact change of variables z' = z / k; tested here against
an independent anisotropic solve, and through ``plan_3d`` in test_plan_3d.py).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from drift_forecast.terrain import HeightMap, VerticalLimits, load_terrain, voxelize
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.wind_profile import WindProfile, profile_drift
from hpf_common.workspace import VoxelMap, Workspace
from hpf_planner.navigation import guidance_field, integrate_path, integrate_paths
from hpf_planner.solver import SolverOptions, solve_potential
from hpf_planner.time_optimal.zermelo import clear_for_offset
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
        clear = clear_for_offset(free, *off, samples_per_cell=8)[tuple(a.T)]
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


def _time_optimal_3d(ws: Workspace, drift: DriftTemplate | None, goal: tuple[float, float, float],
                     start: tuple[float, float, float]) -> tuple[np.ndarray, GuidanceField]:
    """The planner's 3-D time-optimal mode: travel time T (s) and its guidance, through ``plan_mode``."""
    sol = plan_mode.solve_potential(ws, drift, start, goal, SolverOptions(utility="time-optimal", airspeed_mps=VA))
    return sol.travel_time_s, guidance_field(ws, sol)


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
def test_every_free_voxel_reaches_the_goal_and_no_path_enters_the_terrain(name, start, goal, wind, sample,
                                                                          assert_paths_free):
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
    assert_paths_free(ws, [r.points for r in results], max_step_cells=2)


def test_no_path_through_the_ridge_it_climbs_over_or_through_the_col(assert_paths_free):
    vm = load_terrain(TERRAIN / "ridge.yaml")
    ws = _workspace(vm)
    drift = _shear_over(vm, -3.0, 0.0)  # a headwind, strongest aloft: the low route through the col pays
    start, goal = (30.0, 150.0, 10.0), (930.0, 810.0, 10.0)
    sol = solve_potential(ws, drift, start, goal, SolverOptions())
    path = integrate_path(guidance_field(ws, sol), ws, start, goal, drift=drift)
    assert path.reached
    assert_paths_free(ws, [path.points], max_step_cells=2)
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
    # name: (voxels, drift of the voxels, start, goal); measured plan / 26-search: 0.918, 1.003, 0.936, 0.990, 0.958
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
    # strong wind, where the scheme's drift term is upwind on many offsets: measured 1.004 and 0.945
    "headwind at 0.72 va": (_flat_box, lambda vm: _uniform(vm, -10.8, 0.0, 0.0), (25.0, 155.0, 15.0),
                            (295.0, 155.0, 15.0)),
    "ridge, strong tailwind shear (9 m/s at 10 m)": (_small_ridge, lambda vm: _shear_over(vm, 9.0, 0.0, 0.35),
                                                     (25.0, 155.0, 15.0), (295.0, 155.0, 15.0)),
}


@pytest.mark.parametrize("case", list(TIME_OPTIMAL_CASES))
def test_time_optimal_3d_plan_within_3_percent_of_a_26_connected_search(case, assert_paths_free):
    make_voxels, make_drift, start, goal = TIME_OPTIMAL_CASES[case]
    vm = make_voxels()
    ws = _workspace(vm)
    drift = make_drift(vm)
    travel, guidance = _time_optimal_3d(ws, drift, goal, start)
    path = integrate_path(guidance, ws, start, goal)
    assert path.reached, path.status
    assert_paths_free(ws, [path.points], max_step_cells=2)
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
        _, guidance = _time_optimal_3d(ws, drift, goal, start)
        path = integrate_path(guidance, ws, start, goal)
        assert path.reached
        tops[sign] = float(path.points[:, 2].max())
    assert tops[1.0] > tops[-1.0] + 10.0, tops  # measured 72 m and 58 m over a 50 m ridge


# =============================================================================================== climb limit
@pytest.mark.parametrize("layer_m", [20.0 * math.tan(math.radians(15.0)), 10.0])
def test_climb_stretch_is_exactly_an_anisotropic_vertical_conductance(layer_m, fv_reference):
    """``climb_limit.stretched_workspace`` (z' = z / k) solved isotropically IS div(diag(1, 1, k^2) grad V) = 0 on the
    physical voxels, on layers of k h (cubic stretched cells) and of any other thickness; guidance maps back."""
    from hpf_planner.climb_limit import physical_guidance, stretch_points, stretched_workspace

    g2 = GridSpec.square((0.0, 0.0), 20.0, (16, 20))
    x = g2.cell_centres()[0]
    hm = HeightMap(g2, 40.0 * np.exp(-((x - 200.0) / 50.0) ** 2))
    k = math.tan(math.radians(15.0))
    vm = voxelize(hm, VerticalLimits(0.0, 80.0, layer_m))
    physical = Workspace(vm.grid, vm.occupied)
    ws = stretched_workspace(physical, k)
    assert ws.grid.spacing_m == pytest.approx((20.0, 20.0, layer_m / k)) and np.array_equal(ws.occupied, vm.occupied)
    start, goal = np.array([30.0, 150.0, 10.0]), np.array([370.0, 170.0, 30.0])
    sol = solve_potential(ws, None, stretch_points(start, k), stretch_points(goal, k),
                          SolverOptions(utility="harmonic"))
    assert sol.start_index == physical.require_free("start", start)
    ref = fv_reference(ws.occupied, physical.grid.spacing_m, sol.start_index, sol.goal_index, vertical=k * k)
    free = ws.free
    np.testing.assert_allclose(sol.potential[free], ref[free], atol=1e-8)
    # and it is not the isotropic solution on the same physical cells
    iso = fv_reference(ws.occupied, physical.grid.spacing_m, sol.start_index, sol.goal_index)
    assert np.abs(iso[free] - ref[free]).max() > 0.05
    # the physical guidance is the flux direction of the anisotropic equation, -diag(1, 1, k^2) grad V, unit
    phys = physical_guidance(guidance_field(ws, sol, weighting="gradient"), physical.grid, k)
    inner = free.copy()
    for ax in range(3):
        inner &= np.roll(free, 1, ax) & np.roll(free, -1, ax)
        edge = [slice(None)] * 3
        for end in (0, -1):
            edge[ax] = end
            inner[tuple(edge)] = False
    inner[sol.start_index] = inner[sol.goal_index] = False
    dz, dy, dx = (physical.grid.spacing_m[2], 20.0, 20.0)
    grad = [(np.roll(ref, -1, ax) - np.roll(ref, 1, ax)) / (2 * d) for ax, d in ((2, dx), (1, dy), (0, dz))]
    flux = -np.stack([grad[0], grad[1], k * k * grad[2]])
    flux /= np.linalg.norm(flux, axis=0, keepdims=True)
    cos = np.sum(flux[:, inner] * phys.direction[:, inner], axis=0)
    assert cos.min() > 1.0 - 1e-9 and np.allclose(np.linalg.norm(phys.direction[:, inner], axis=0), 1.0)
