"""Time-optimal (Zermelo) guidance from the linear Randers scheme: physics and numerics."""

from __future__ import annotations

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.time_optimal import (
    GUIDANCE_SMOOTHING,
    TimeOptimalOptions,
    auto_epsilon,
    selling_decomposition,
    solve_time_optimal,
    time_optimal_guidance,
    zermelo_grid_search,
    zermelo_ground_speed,
)

VA = 15.0


def make_ws(grid, occupied=None):
    occ = np.zeros(grid.shape, bool) if occupied is None else np.asarray(occupied, bool)
    return Workspace(grid, occ)


def uniform(grid, u, v):
    return DriftTemplate.from_uv(grid, np.full(grid.shape, float(u)), np.full(grid.shape, float(v)))


def vortex(grid, centre, strength, direction=1.0):
    x, y = grid.cell_centres()
    dx, dy = x - centre[0], y - centre[1]
    r = np.hypot(dx, dy) + 1e-9
    profile = strength * (r / 150.0) * np.exp(0.5 * (1 - (r / 150.0) ** 2))
    return DriftTemplate.from_uv(grid, -direction * profile * dy / r, direction * profile * dx / r)


def open_square(n=80, size=400.0):
    grid = GridSpec.square((0.0, 0.0), size / n, (n, n))
    h = size / n
    goal = (size / 2 + h / 2, size / 2 + h / 2)
    return grid, goal


def exact_uniform_time(grid, goal, w):
    x, y = grid.cell_centres()
    d = np.stack([goal[0] - x, goal[1] - y], axis=-1)
    dist = np.linalg.norm(d, axis=-1)
    e = d / np.maximum(dist, 1e-12)[..., None]
    gs = zermelo_ground_speed(np.broadcast_to(np.asarray(w, float), e.shape), e, VA)
    return dist / gs, dist


def interior_mask(grid, goal, dist, margin=60.0, near=60.0):
    x, y = grid.cell_centres()
    lo, hi = np.asarray(grid.origin), np.asarray(grid.upper)
    border = np.minimum.reduce([x - lo[0], y - lo[1], hi[0] - x, hi[1] - y])
    return (border > margin) & (dist > near)


def steepest_descent_reaches_goal(t, free, goal_rc):
    """Follow the strictly lowest 8-neighbour from every free cell; True where the walk ends at the goal."""
    ny, nx = t.shape
    big = np.where(free & np.isfinite(t), t, np.inf)
    pad = np.pad(big, 1, constant_values=np.inf)
    nxt = np.arange(ny * nx).reshape(ny, nx)
    best = big.copy()
    idx = np.arange(ny * nx).reshape(ny, nx)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == 0 and dc == 0:
                continue
            nb = pad[1 + dr : 1 + dr + ny, 1 + dc : 1 + dc + nx]
            better = nb < best
            best = np.where(better, nb, best)
            shifted = np.clip(idx + dr * nx + dc, 0, ny * nx - 1)
            nxt = np.where(better, shifted, nxt)
    flat = nxt.reshape(-1)
    cur = flat.copy()
    for _ in range(int(np.ceil(np.log2(ny * nx))) + 2):
        cur = cur[cur]
    goal_flat = goal_rc[0] * nx + goal_rc[1]
    return (cur == goal_flat).reshape(ny, nx), (best < big) | (idx == goal_flat)


# ----------------------------------------------------------------------------- Selling


def test_selling_decomposition_reconstructs_tensors_with_nonnegative_weights():
    rng = np.random.default_rng(3)
    m = rng.normal(size=(500, 2, 2))
    d = m @ m.transpose(0, 2, 1) + 1e-3 * np.eye(2)
    w, off = selling_decomposition(d)
    rec = np.einsum("nk,nki,nkj->nij", w, off, off)
    assert np.all(w >= 0)
    assert off.dtype.kind == "i"
    np.testing.assert_allclose(rec, d, atol=1e-9 * np.abs(d).max())


def test_selling_of_the_zermelo_tensor_stays_short_at_the_clip_ratio():
    w = 0.95 * VA * np.array([np.cos(0.3), np.sin(0.3)])
    a = VA**2 * np.eye(2) - np.outer(w, w)
    weights, off = selling_decomposition(a[None])
    assert np.abs(off).max() <= 6
    np.testing.assert_allclose(np.einsum("nk,nki,nkj->ij", weights, off, off), a, rtol=1e-10)


# ----------------------------------------------------------------------------- analytic times


def test_still_air_time_is_euclidean_distance_over_airspeed():
    grid, goal = open_square()
    sol = solve_time_optimal(make_ws(grid), None, goal, TimeOptimalOptions(airspeed_mps=VA))
    t_exact, dist = exact_uniform_time(grid, goal, (0.0, 0.0))
    m = interior_mask(grid, goal, dist)
    err = sol.travel_time_s[m] - t_exact[m]
    # residual Varadhan bias after the point-source correction: within 4% + 0.5 eps
    assert np.all(np.abs(err) <= 0.04 * t_exact[m] + 0.5 * sol.epsilon)
    assert sol.status == "ok" and sol.controllable and sol.converged
    assert sol.residual < 1e-10


@pytest.mark.parametrize("wind", [(5.0, 0.0), (-3.0, 4.0), (7.0, 7.0)])
def test_uniform_wind_time_matches_analytic_zermelo_time(wind):
    grid, goal = open_square()
    sol = solve_time_optimal(make_ws(grid), uniform(grid, *wind), goal)
    t_exact, dist = exact_uniform_time(grid, goal, wind)
    m = interior_mask(grid, goal, dist)
    err = sol.travel_time_s[m] - t_exact[m]
    # the bias is additive, -0.5..1.5 eps (measured, docs/time_optimal.md; eps grows with the wind, see auto_epsilon)
    assert np.all(err >= -0.02 * t_exact[m] - 0.5 * sol.epsilon)
    assert np.all(err <= 0.02 * t_exact[m] + 1.5 * sol.epsilon)
    # the ordering of flight times (what the guidance follows) matches the analytic one
    corr = np.corrcoef(sol.travel_time_s[m], t_exact[m])[0, 1]
    assert corr > 0.995


@pytest.mark.parametrize("ratio", [0.3, 0.5, 0.72, 0.9])
def test_bias_in_strong_uniform_wind_stays_within_two_eps_upwind_crosswind_and_downwind(ratio):
    # 1 km, 200 cells of 5 m, goal at the centre, wind along +x at ratio * va; the Zermelo time is
    # |d| / (w.e + sqrt(va^2 - |w x e|^2)) in closed form. The centred stencil was 4.2 eps too slow upwind at
    # 0.72 va and 15.8 eps at 0.9 va (its plane waves decay at the wrong rate once eps (va - |w|) ~ h); the
    # plane-wave fitted stencil: -0.86..+1.02 eps (measured: docs/time_optimal.md, bench_path_quality.py --bias).
    n, size = 200, 1000.0
    grid = GridSpec.square((0.0, 0.0), size / n, (n, n))
    goal = (size / 2 + 2.5, size / 2 + 2.5)
    wind = (ratio * VA, 0.0)
    sol = solve_time_optimal(make_ws(grid), uniform(grid, *wind), goal)
    t_exact, dist = exact_uniform_time(grid, goal, wind)
    x, y = grid.cell_centres()
    angle = np.degrees(np.arctan2(y - goal[1], x - goal[0]))
    ring = (dist > 150.0) & (dist < 300.0)
    for name, centre in (("upwind", 0.0), ("crosswind", 90.0), ("downwind", 180.0)):
        m = ring & (np.abs((angle - centre + 180.0) % 360.0 - 180.0) < 10.0)
        bias = float(np.mean(sol.travel_time_s[m] - t_exact[m])) / sol.epsilon
        assert -1.0 < bias < 2.0, (name, bias)


def test_travel_time_around_a_wall_matches_the_geodesic():
    n, size = 80, 400.0
    grid = GridSpec.square((0.0, 0.0), size / n, (n, n))
    occ = np.zeros(grid.shape, bool)
    occ[10:60, 39:41] = True  # wall x in [195, 205], y in [50, 300]
    goal = (102.5, 152.5)
    sol = solve_time_optimal(make_ws(grid, occ), None, goal)
    x, y = grid.cell_centres()
    routes = []
    for cy in (50.0, 300.0):  # around either end of the wall: goal -> (195, cy) -> (205, cy) -> cell
        routes.append(np.hypot(195.0 - goal[0], cy - goal[1]) + 10.0 + np.hypot(x - 205.0, y - cy))
    geo = np.minimum(*routes) / VA
    behind = (x > 260) & (x < 340) & (y > 60) & (y < 200)
    err = sol.travel_time_s[behind] - geo[behind]
    # detour clearance (u = 0 on walls, a layer ~ eps va) and the corner's point-source term: within 5% + 3 eps
    # (measured 1.5-2.2 s = 3.3-4.9 eps at eps = 0.45 s, the min_epsilon floor on this grid), never
    # shorter than the geodesic - 2%
    assert np.all(err >= -0.02 * geo[behind])
    assert np.all(err <= 0.05 * geo[behind] + 3.0 * sol.epsilon)
    assert np.all(np.isinf(sol.travel_time_s[occ]))


def test_error_decreases_as_the_grid_is_refined():
    errors = []
    for n in (40, 80, 160):
        grid = GridSpec.square((0.0, 0.0), 800.0 / n, (n, n))
        goal = (400.0 + 400.0 / n, 400.0 + 400.0 / n)
        sol = solve_time_optimal(make_ws(grid), uniform(grid, 6.0, 2.0), goal)
        t_exact, dist = exact_uniform_time(grid, goal, (6.0, 2.0))
        m = interior_mask(grid, goal, dist, margin=150.0, near=100.0)
        errors.append(float(np.mean(np.abs(sol.travel_time_s[m] - t_exact[m]) / t_exact[m])))
    # error O(eps) ~ h^(2/3): about 0.79x per halving of h (docs/time_optimal.md has the table)
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.05


# ----------------------------------------------------------------------------- HPF guarantees


def _cluttered_case():
    n = 70
    grid = GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n))
    occ = np.zeros(grid.shape, bool)
    occ[20:50, 30:33] = True
    occ[10:13, 5:40] = True
    occ[55:58, 20:65] = True
    occ[30:40, 50:60] = True
    goal = grid.cell_centres()[0][35, 15], grid.cell_centres()[1][35, 15]
    return grid, occ, goal


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_no_local_minima_and_every_free_cell_descends_to_the_goal(direction):
    grid, occ, goal = _cluttered_case()
    ws = make_ws(grid, occ)
    sol = solve_time_optimal(ws, vortex(grid, (500.0, 500.0), 6.0, direction), goal)
    free = ~occ
    reached, has_lower = steepest_descent_reaches_goal(sol.travel_time_s, free, sol.goal_index)
    assert np.all(np.isfinite(sol.travel_time_s[free]))
    assert np.all(has_lower[free]), "a free cell has no strictly lower 8-neighbour"
    assert np.all(reached[free]), "a steepest-descent walk did not reach the goal"


def test_guidance_is_unit_in_free_space_zero_in_obstacles_and_at_goal_and_never_points_into_walls():
    grid, occ, goal = _cluttered_case()
    ws = make_ws(grid, occ)
    sol = solve_time_optimal(ws, vortex(grid, (500.0, 500.0), 6.0), goal)
    field = time_optimal_guidance(ws, sol, valid_from_s=5.0, template_index=2)
    norm = np.hypot(field.direction[0], field.direction[1])
    free = ~occ
    gr, gc = sol.goal_index
    mask = free.copy()
    mask[gr, gc] = False
    np.testing.assert_allclose(norm[mask], 1.0, atol=1e-12)
    assert np.all(norm[occ] == 0) and norm[gr, gc] == 0
    assert field.valid_from_s == 5.0 and field.template_index == 2
    # a free cell next to a wall (4-neighbour) never has guidance pointing into that wall
    for dr, dc, comp, sign in ((0, 1, 0, 1), (0, -1, 0, -1), (1, 0, 1, 1), (-1, 0, 1, -1)):
        nb = np.roll(occ, (-dr, -dc), axis=(0, 1))
        edge = np.zeros_like(occ)
        if dc == 1:
            edge[:, -1] = True
        if dc == -1:
            edge[:, 0] = True
        if dr == 1:
            edge[-1, :] = True
        if dr == -1:
            edge[0, :] = True
        touching = mask & nb & ~edge
        assert np.all(sign * field.direction[comp][touching] <= 1e-12)
    assert np.all((field.potential >= 0) & (field.potential <= 1))


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_integrated_paths_from_every_free_cell_reach_the_goal_without_entering_obstacles(direction):
    from hpf_planner import navigation as nav
    grid, occ, goal = _cluttered_case()
    ws = make_ws(grid, occ)
    sol = solve_time_optimal(ws, vortex(grid, (500.0, 500.0), 9.0, direction), goal)
    field = time_optimal_guidance(ws, sol)
    x, y = grid.cell_centres()
    starts = np.stack([x[~occ], y[~occ]], axis=1)
    results = nav.integrate_paths(field, ws, starts, goal)
    assert all(r.reached for r in results), {r.status for r in results if not r.reached}
    assert sum(r.guard_moves for r in results) == 0  # the field alone keeps out of obstacles
    pts = np.concatenate([r.points for r in results])
    cells = grid.cell_index(pts)
    assert not np.any(occ[cells[:, 0], cells[:, 1]])


# ----------------------------------------------------------------------------- controllability, log domain


def test_uncontrollable_wind_is_detected_clipped_and_still_safe():
    grid, occ, goal = _cluttered_case()
    x, _ = grid.cell_centres()
    u = np.where(x > 700.0, 20.0, 3.0)  # a 20 m/s band, stronger than the 15 m/s airspeed
    drift = DriftTemplate.from_uv(grid, u, np.zeros(grid.shape))
    sol = solve_time_optimal(make_ws(grid, occ), drift, goal)
    free = ~occ
    expected = np.count_nonzero((x > 700.0) & free) / np.count_nonzero(free)
    assert not sol.controllable
    assert sol.max_wind_ratio == pytest.approx(20.0 / 15.0)
    assert sol.uncontrollable_fraction == pytest.approx(expected)
    assert "not controllable" in sol.status
    reached, has_lower = steepest_descent_reaches_goal(sol.travel_time_s, free, sol.goal_index)
    assert np.all(reached[free]) and np.all(has_lower[free])


def test_log_domain_solve_does_not_underflow_where_u_would():
    # a serpentine: 12 lanes of 600 m, about 7 km of flight from the far end to the goal
    n = 120
    grid = GridSpec.square((0.0, 0.0), 5.0, (n, n))
    occ = np.zeros(grid.shape, bool)
    for k, row in enumerate(range(10, n, 10)):
        occ[row, :] = True
        if k % 2:
            occ[row, :8] = False
        else:
            occ[row, -8:] = False
    goal = (2.5, 2.5)
    ws = make_ws(grid, occ)
    sol = solve_time_optimal(ws, None, goal)
    free = ~occ
    assert sol.min_log10_u < -307  # exp(-T/eps) itself would underflow float64
    assert np.all(np.isfinite(sol.travel_time_s[free]))
    lo, hi = sol.scaled_log10_range
    assert -60 < lo <= hi < 60  # the scaled unknown stays representable (u itself is ~1e-400)
    assert sol.converged and sol.status == "ok"
    search = zermelo_grid_search(ws, None, goal, connectivity=16)
    far = free & (search.travel_time_s > 100.0)
    rel = sol.travel_time_s[far] / search.travel_time_s[far] - 1.0
    # absorbing walls slow a corridor of width W by ~sqrt(1 + (pi eps va / W)^2): ~+10% here (45 m lanes)
    assert np.all(rel > -0.03) and np.all(rel < 0.15)
    reached, has_lower = steepest_descent_reaches_goal(sol.travel_time_s, free, sol.goal_index)
    assert np.all(reached[free]) and np.all(has_lower[free])


def test_an_unresolvable_epsilon_is_reported_not_hidden():
    grid = GridSpec.square((0.0, 0.0), 10.0, (60, 60))
    sol = solve_time_optimal(make_ws(grid), uniform(grid, 10.0, 0.0), (5.0, 305.0), TimeOptimalOptions(epsilon=0.05))
    assert not sol.converged and "too small" in sol.status
    assert np.all(sol.travel_time_s >= 0)


def test_scaled_solve_equals_the_plain_varadhan_solve_where_that_one_is_representable():
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from hpf_planner import time_optimal as to

    grid, goal = open_square(40, 400.0)
    drift = uniform(grid, 4.0, -2.0)
    eps = 1.0
    sol = solve_time_optimal(make_ws(grid), drift, goal, TimeOptimalOptions(epsilon=eps, stencil="centred"))
    free = np.ones(grid.shape, bool)
    wind = drift.components
    src, dst, val, diag, _, _ = to._assemble(grid, free, wind, VA, lambda c: eps)
    g = sol.goal_index[0] * grid.shape[1] + sol.goal_index[1]
    keep = src != g
    diag[g] = 1.0
    n = grid.shape[0] * grid.shape[1]
    mat = sp.csr_matrix((np.r_[val[keep], diag], (np.r_[src[keep], np.arange(n)], np.r_[dst[keep], np.arange(n)])))
    rhs = np.zeros(n)
    rhs[g] = 1.0
    u = spla.spsolve(mat.tocsc(), rhs)
    assert np.all(u > 0) and u.min() > 1e-200
    np.testing.assert_allclose(sol.raw_travel_time_s.reshape(-1), -eps * np.log(u), rtol=1e-9, atol=1e-9)


def test_amg_solver_agrees_with_direct():
    import pyamg  # a pinned dependency (the solver imports it): missing, this fails instead of skipping

    assert pyamg.__version__
    grid, occ, goal = _cluttered_case()
    ws = make_ws(grid, occ)
    drift = vortex(grid, (500.0, 500.0), 6.0)
    direct = solve_time_optimal(ws, drift, goal)
    amg = solve_time_optimal(ws, drift, goal, TimeOptimalOptions(solver="amg"))
    free = ~occ
    assert amg.converged and amg.iterations > 1
    np.testing.assert_allclose(amg.travel_time_s[free], direct.travel_time_s[free], rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- grid search, validation


@pytest.mark.parametrize(("connectivity", "bound"), [(8, 0.0824), (16, 0.0277)])
def test_grid_search_metrication_error_is_the_known_bound(connectivity, bound):
    grid, goal = open_square(60, 300.0)
    res = zermelo_grid_search(make_ws(grid), None, goal, airspeed_mps=VA, connectivity=connectivity)
    t_exact, dist = exact_uniform_time(grid, goal, (0.0, 0.0))
    m = dist > 0
    rel = (res.travel_time_s[m] - t_exact[m]) / t_exact[m]
    assert rel.min() >= -1e-9 and rel.max() <= bound
    path = res.path_indices((0, 0))
    assert tuple(path[-1]) == res.goal_index and len(path) > 2


def test_invalid_inputs_raise_value_error_naming_the_value():
    grid, goal = open_square(20, 100.0)
    ws = make_ws(grid)
    with pytest.raises(ValueError, match="airspeed_mps"):
        TimeOptimalOptions(airspeed_mps=0.0)
    with pytest.raises(ValueError, match="epsilon"):
        TimeOptimalOptions(epsilon=-1.0)
    with pytest.raises(ValueError, match="wind_clip_ratio"):
        TimeOptimalOptions(wind_clip_ratio=1.0)
    with pytest.raises(ValueError, match="solver"):
        TimeOptimalOptions(solver="cg")
    with pytest.raises(ValueError, match="goal"):
        solve_time_optimal(ws, None, (1e4, 0.0))
    occ = np.zeros(grid.shape, bool)
    occ[10, 10] = True
    with pytest.raises(ValueError, match="goal"):
        solve_time_optimal(make_ws(grid, occ), None, (52.5, 52.5))
    g3 = GridSpec.square((0.0, 0.0, 0.0), 10.0, (3, 4, 4))
    from types import SimpleNamespace

    with pytest.raises(ValueError, match="2-D"):
        solve_time_optimal(SimpleNamespace(grid=g3, free=np.ones(g3.shape, bool)), None, (5.0, 5.0, 5.0))
    with pytest.raises(ValueError, match="max_wind_mps"):
        auto_epsilon(grid, VA, 15.0)


def test_auto_epsilon_scales_like_h_to_the_two_thirds():
    g1 = GridSpec.square((0.0, 0.0), 10.0, (100, 100))
    g2 = GridSpec.square((0.0, 0.0), 1.25, (800, 800))
    assert auto_epsilon(g1, VA) / auto_epsilon(g2, VA) == pytest.approx(8.0 ** (2.0 / 3.0))
    # eps ~ (1 - max|w|/va)^-WIND_EXPONENT: 10 m/s of wind at 15 m/s airspeed -> 3^0.75
    from hpf_planner.time_optimal import WIND_EXPONENT

    assert auto_epsilon(g1, VA, 10.0) == pytest.approx(3.0**WIND_EXPONENT * auto_epsilon(g1, VA))
    assert auto_epsilon(g1, VA, 14.0) > auto_epsilon(g1, VA, 10.0)


@pytest.mark.parametrize("wind", [(0.0, 0.0), (6.0, -3.0), (-9.0, 4.0)])
def test_guidance_in_uniform_wind_is_the_straight_ground_track_to_the_goal(wind):
    # Zermelo in a uniform wind: the optimal ground track is the straight line to the goal
    grid, goal = open_square()
    ws = make_ws(grid)
    sol = solve_time_optimal(ws, uniform(grid, *wind), goal)
    field = time_optimal_guidance(ws, sol)
    _, dist = exact_uniform_time(grid, goal, wind)
    x, y = grid.cell_centres()
    to_goal = np.stack([goal[0] - x, goal[1] - y]) / np.maximum(dist, 1e-12)
    m = interior_mask(grid, goal, dist, margin=40.0, near=40.0)
    cos = np.sum(field.direction * to_goal, axis=0)[m]
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert angle.max() < 6.0 and np.median(angle) < 2.5


def test_travel_time_strictly_decreases_along_the_guidance():
    grid, occ, goal = _cluttered_case()
    ws = make_ws(grid, occ)
    sol = solve_time_optimal(ws, vortex(grid, (500.0, 500.0), 9.0, -1.0), goal)
    field = time_optimal_guidance(ws, sol)
    free = ~occ
    free[sol.goal_index] = False
    x, y = grid.cell_centres()
    pts = np.stack([x[free], y[free]], axis=1)
    ahead = pts + 0.5 * grid.resolution_m * field.direction[:, free].T
    from hpf_common.interpolate import interpolate

    t = np.where(np.isfinite(sol.travel_time_s), sol.travel_time_s, 1e9)
    t_here = sol.travel_time_s[free]
    t_ahead = interpolate(grid, t, ahead)
    assert np.mean(t_ahead < t_here) > 0.99


def test_core_imports_without_ros():
    import subprocess
    import sys

    code = "import sys; sys.modules['rclpy'] = None; import hpf_planner.time_optimal"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


def test_guidance_smoothing_is_optional_validated_and_keeps_the_wall_and_goal_rules():
    grid, occ, goal = _cluttered_case()
    ws = make_ws(grid, occ)
    sol = solve_time_optimal(ws, vortex(grid, (500.0, 500.0), 6.0), goal)
    raw = time_optimal_guidance(ws, sol, smoothing=0.0)
    smooth = time_optimal_guidance(ws, sol)
    free = ~occ
    mask = free.copy()
    mask[sol.goal_index] = False
    np.testing.assert_allclose(np.hypot(*smooth.direction)[mask], 1.0, atol=1e-12)
    gr, gc = sol.goal_index
    assert np.all(smooth.direction[:, occ] == 0) and np.all(smooth.direction[:, gr, gc] == 0)
    # raw next to walls and at the goal; smoothed (but close) in the open
    x, y = grid.cell_centres()
    gx, gy = x[sol.goal_index], y[sol.goal_index]
    from scipy.ndimage import distance_transform_edt

    dist_wall = distance_transform_edt(np.pad(free, 1, constant_values=False))[1:-1, 1:-1] * grid.resolution_m
    sigma = GUIDANCE_SMOOTHING * sol.epsilon * sol.airspeed_mps
    near = mask & ((dist_wall <= sigma) | (np.hypot(x - gx, y - gy) <= 3 * sigma))
    np.testing.assert_allclose(smooth.direction[:, near], raw.direction[:, near], atol=1e-12)
    cos = np.sum(smooth.direction * raw.direction, axis=0)[mask]
    # within 30 degrees but on a ridge of T (where the routes around an obstacle split: 1 cell of 4469 here, the
    # raw directions of its neighbours point apart), median within 2 degrees
    assert np.mean(cos > np.cos(np.radians(30.0))) > 0.999 and np.median(cos) > np.cos(np.radians(2.0))
    with pytest.raises(ValueError, match="smoothing"):
        time_optimal_guidance(ws, sol, smoothing=-1.0)
