"""3-D planning on voxels whose layers differ in thickness from the horizontal cells (issue 22).

The finite volumes on per-axis spacing (face conductance x face area / centre distance, differences over the
axis' cell size) against analytic 1-D slab solutions and an independent sparse solve of the same operator; every
free voxel of a small terrain reaches the goal without entering the ground; a ridge is flown over; and
``hpf-plan --dimensions 3`` end to end on a height map YAML and on a voxel ``.npz``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from drift_forecast.terrain import HeightMap, VerticalLimits, save_voxels_npz, voxelize
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.wind_profile import WindProfile, profile_drift
from hpf_common.workspace import VoxelMap, Workspace
from hpf_planner.navigation import guidance_field, integrate_paths
from hpf_planner.plan_3d import height_above_ground_m, plan_3d
from hpf_planner.solver import SolverOptions, solve_potential

from hpf_planner import cli

SLAB_M = 640.0
H = 5.0  # horizontal cell of the terrains, m
DZ = 10.0  # their layers, m


# =============================================================================================== helpers
def _paper_fu(v: np.ndarray, occupied: np.ndarray, spacing: tuple[float, float, float], drift: np.ndarray,
              weight: float) -> np.ndarray:
    """Eq. 8 (times 2) at the cells from V: cell gradient = mean of the two face differences over the PHYSICAL
    cell size (a closed face counts 0), cos between it and Psi."""
    free = ~occupied
    grad = np.zeros((3, *v.shape))
    for ax in range(3):
        s = spacing[2 - ax]
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax], hi[ax] = slice(0, -1), slice(1, None)
        d = np.where(free[tuple(lo)] & free[tuple(hi)], np.diff(v, axis=ax), 0.0) / s
        g = np.zeros(v.shape)
        g[tuple(lo)] += 0.5 * d
        g[tuple(hi)] += 0.5 * d
        grad[2 - ax] = g
    gn = np.linalg.norm(grad, axis=0)
    pn = np.linalg.norm(drift, axis=0)
    cos = np.sum(grad * drift, axis=0) / np.maximum(gn * pn, 1e-300)
    return np.maximum(1.0 - weight * np.clip(cos, -1.0, 1.0), SolverOptions().min_conductance)


def _slab(axis: str, n: int, spacing_across: float, drift: str, utility: str, weight: float = 0.85
          ) -> tuple[float, float, np.ndarray, np.ndarray]:
    """A 4 x 4 cell box along ``axis`` ("x" or "z") of SLAB_M between Neumann planes, start and goal at its ends.

    Along x: cells of SLAB_M / n horizontally and layers of ``spacing_across``; along z: layers of SLAB_M / n and
    horizontal cells of ``spacing_across``. Away from the point-like end cells the solution is 1-D,
    ``-(Fu V')' = 0`` with Fu a function of the along coordinate s only: ``V = a - b G(s)``, ``G = int ds / Fu``
    (cos(grad V, Psi) = -u_along / |Psi| for the goal at +s); a, b fitted on the middle half. Returns (max deviation
    from the fitted 1-D solution, max transverse spread, both relative to the V range of the middle half; the
    middle cells' s; the middle profile scaled to 1 .. 0).
    """
    step = SLAB_M / n
    if axis == "x":
        grid = GridSpec((0.0, 0.0, 0.0), (step, step, spacing_across), (4, 4, n))
    else:
        grid = GridSpec((0.0, 0.0, 0.0), (spacing_across, spacing_across, step), (n, 4, 4))
    k = "xyz".index(axis)
    s3 = grid.cell_centres()[k]

    def along(s: np.ndarray) -> np.ndarray:
        return np.full_like(s, 6.0) if drift == "uniform" else 6.0 * np.sin(2.0 * np.pi * s / SLAB_M)

    cross_a, cross_b = 3.0, 1.5
    comps = [np.full(grid.shape, cross_a), np.full(grid.shape, cross_b)]
    comps.insert(k, along(s3)) if k < 2 else comps.append(along(s3))
    tpl = DriftTemplate(grid, np.stack(comps), None, "slab")
    centre = [1.5 * sp_ for sp_ in grid.spacing_m]
    start, goal = list(centre), list(centre)
    start[k], goal[k] = 0.5 * step, SLAB_M - 0.5 * step
    sol = solve_potential(Workspace.empty(grid), tpl, start, goal, SolverOptions(utility=utility, drift_weight=weight))
    assert sol.converged, sol.status
    ss = np.linspace(0.0, SLAB_M, 200001)
    u = along(ss)
    if utility == "harmonic":
        fu = np.ones_like(ss)
    else:  # paper: eq. 8 with cos = -u / |Psi|, times K = 2
        fu = 1.0 + weight * u / np.sqrt(u**2 + cross_a**2 + cross_b**2)
    integrand = 1.0 / fu
    g = np.concatenate([[0.0], np.cumsum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(ss))])
    s = grid.axis_centres()[k]
    mid = (s > 0.25 * SLAB_M) & (s < 0.75 * SLAB_M)
    array_axis = 2 - k
    v_mid = np.take(sol.potential, np.flatnonzero(mid), axis=array_axis)
    others = tuple(a for a in range(3) if a != array_axis)
    line = v_mid.mean(axis=others)
    design = np.stack([np.ones(mid.sum()), np.interp(s[mid], ss, g)], axis=1)
    coef, *_ = np.linalg.lstsq(design, line, rcond=None)
    span = line.max() - line.min()
    spread = float((v_mid.max(axis=others) - v_mid.min(axis=others)).max())
    scaled = (line - line.min()) / span
    return float(np.abs(design @ coef - line).max() / span), spread / span, s[mid], scaled


def _terrain(kind: str) -> VoxelMap:
    """24 x 24 columns of 5 m, 8 layers of 10 m: a hill ("hill", 45 m) or a north-south ridge ("ridge", 45 m)."""
    g2 = GridSpec.square((0.0, 0.0), H, (24, 24))
    x, y = g2.cell_centres()
    if kind == "hill":
        height = 45.0 * np.exp(-(((x - 65.0) / 18.0) ** 2 + ((y - 55.0) / 22.0) ** 2))
    else:
        height = 45.0 * np.exp(-(((x - 60.0) / 12.0) ** 2))
    return voxelize(HeightMap(g2, height), VerticalLimits(0.0, 80.0, DZ))


def _shear(vm: VoxelMap, u10: float, v10: float) -> DriftTemplate:
    cols = GridSpec(vm.grid.origin[:2], vm.grid.spacing_m[:2], vm.grid.shape[1:])
    base = DriftTemplate.from_uv(cols, np.full(cols.shape, u10), np.full(cols.shape, v10))
    return profile_drift(base, vm.grid, WindProfile("power", 10.0, exponent=0.3), ground_m=vm.ground_m,
                         orographic_decay_m=30.0)


# =============================================================================================== (1) numerics
@pytest.mark.parametrize("axis, across", [("z", 5.0), ("x", 5.0)])
@pytest.mark.parametrize("utility", ["harmonic", "paper"])
def test_anisotropic_slab_uniform_drift_gives_the_linear_1d_profile(axis, across, utility):
    # along z: 64 layers of 10 m under 5 m columns; along x: 10 m cells over 5 m layers. Uniform drift: V linear
    error, spread, _, _ = _slab(axis, 64, across, "uniform", utility)
    assert error < 1e-6 and spread < 2e-6, (error, spread)


def test_anisotropic_slab_varying_drift_converges_to_the_analytic_1d_solution():
    # w(z) = 6 sin(2 pi z / L) along a vertical slab of 5 m columns, layers of 10, 5, 2.5 m: second order in dz.
    # Measured 2.9e-4, 7.2e-5, 1.8e-5 (20 m layers: 1.2e-3); the cubic-cell slab of test_solver_3d: 3.1e-4, 7.7e-5
    errors = [_slab("z", n, 5.0, "varying", "paper")[0] for n in (64, 128, 256)]
    assert errors[2] < 5e-5, errors
    assert errors[0] / errors[1] > 3.5 and errors[1] / errors[2] > 3.5, errors


def test_anisotropic_and_isotropic_layers_give_the_same_1d_profile():
    # the vertical slab with 10 m layers and with 5 m layers (cubic cells, the code path of every 2-D map): in the
    # middle both are a + b G(z) with their own end resistances a, b, so one profile is an affine image of the
    # other, to the O(dz^2) discretisation error of the coarser one
    err_aniso, _, s_aniso, v_aniso = _slab("z", 64, 5.0, "varying", "paper")
    err_iso, _, s_iso, v_iso = _slab("z", 128, 5.0, "varying", "paper")
    inner = (s_aniso > s_iso[0]) & (s_aniso < s_iso[-1])
    design = np.stack([np.ones(int(inner.sum())), np.interp(s_aniso[inner], s_iso, v_iso)], axis=1)
    coef, *_ = np.linalg.lstsq(design, v_aniso[inner], rcond=None)
    gap = float(np.abs(design @ coef - v_aniso[inner]).max())
    assert gap < 2.0 * err_aniso + 5e-5, (gap, err_aniso, err_iso)
    # uniform drift: both exactly linear, so the profiles are the same line
    _, _, s_a, v_a = _slab("z", 64, 5.0, "uniform", "paper")
    _, _, s_i, v_i = _slab("z", 128, 5.0, "uniform", "paper")
    line_a = (s_a[-1] - s_a) / (s_a[-1] - s_a[0])
    line_i = (s_i[-1] - s_i) / (s_i[-1] - s_i[0])
    np.testing.assert_allclose(v_a, line_a, atol=2e-6)
    np.testing.assert_allclose(v_i, line_i, atol=2e-6)


def _blocks(grid: GridSpec) -> np.ndarray:
    occ = np.zeros(grid.shape, dtype=bool)
    occ[0:3, 3:8, 4:7] = True  # a block on the floor
    occ[2:5, 1:3, 9:11] = True  # one in the air
    return occ


def test_harmonic_solve_on_anisotropic_cells_equals_an_independent_sparse_solve(fv_reference):
    grid = GridSpec((0.0, 0.0, 0.0), (5.0, 5.0, 12.5), (6, 10, 14))
    ws = Workspace(grid, _blocks(grid))
    sol = solve_potential(ws, None, (7.5, 7.5, 6.0), (62.5, 42.5, 68.0), SolverOptions(utility="harmonic"))
    ref = fv_reference(ws.occupied, grid.spacing_m, sol.start_index, sol.goal_index)
    np.testing.assert_allclose(sol.potential[ws.free], ref[ws.free], atol=1e-8)
    # and it is not the solve that ignores the layer thickness (cubic-cell coefficients)
    cubic = fv_reference(ws.occupied, (5.0, 5.0, 5.0), sol.start_index, sol.goal_index)
    assert np.abs(cubic[ws.free] - ref[ws.free]).max() > 0.02


def test_drift_aware_solve_on_anisotropic_cells_is_the_fixed_point_of_the_independent_operator(fv_reference):
    grid = GridSpec((0.0, 0.0, 0.0), (5.0, 5.0, 12.5), (6, 10, 14))
    ws = Workspace(grid, _blocks(grid))
    z = grid.cell_centres()[2]
    tpl = DriftTemplate(grid, np.stack([np.full(grid.shape, 5.0), np.full(grid.shape, -2.0), 0.02 * z]), None, "d")
    weight = 0.85
    opts = SolverOptions(drift_weight=weight, face_rule="cell-harmonic", tolerance=1e-9)
    sol = solve_potential(ws, tpl, (7.5, 7.5, 6.0), (62.5, 42.5, 68.0), opts)
    assert sol.converged, sol.status
    # Fu recomputed in the test from V (physical gradient), the operator assembled in the test: V is its solution
    fu = _paper_fu(sol.potential, ws.occupied, grid.spacing_m, tpl.components, weight)
    np.testing.assert_allclose(sol.conductance[ws.free], fu[ws.free], atol=1e-6)
    ref = fv_reference(ws.occupied, grid.spacing_m, sol.start_index, sol.goal_index, fu)
    np.testing.assert_allclose(sol.potential[ws.free], ref[ws.free], atol=1e-6)


def test_solution_does_not_depend_on_the_scale_of_the_cells():
    # the PDE has no length scale: (5, 5, 12.5) m cells and (10, 10, 25) m cells give the same V
    occ = _blocks(GridSpec((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (6, 10, 14)))
    out = []
    for scale in (1.0, 2.0):
        grid = GridSpec((0.0, 0.0, 0.0), (5.0 * scale, 5.0 * scale, 12.5 * scale), (6, 10, 14))
        z = grid.cell_centres()[2] / scale
        tpl = DriftTemplate(grid, np.stack([np.full(grid.shape, 5.0), np.full(grid.shape, -2.0), 0.02 * z]), None,
                            "d")
        sol = solve_potential(Workspace(grid, occ), tpl, (7.5 * scale, 7.5 * scale, 6.0 * scale),
                              (62.5 * scale, 42.5 * scale, 68.0 * scale), SolverOptions(tolerance=1e-9))
        out.append(sol.potential)
    np.testing.assert_allclose(out[0][~occ], out[1][~occ], atol=1e-7)


def test_workspace_accepts_thicker_layers_but_not_rectangular_columns():
    Workspace.empty(GridSpec((0.0, 0.0, 0.0), (5.0, 5.0, 10.0), (4, 4, 4)))
    with pytest.raises(ValueError, match="square horizontal cells"):
        Workspace.empty(GridSpec((0.0, 0.0, 0.0), (5.0, 4.0, 10.0), (4, 4, 4)))
    with pytest.raises(ValueError, match="isotropic"):
        Workspace.empty(GridSpec((0.0, 0.0), (1.0, 2.0), (4, 4)))


# =============================================================================================== (3) terrain
def test_every_free_voxel_of_a_terrain_reaches_the_goal_without_entering_the_ground(assert_paths_free):
    vm = _terrain("hill")
    ws = Workspace(vm.grid, vm.occupied)
    assert ws.grid.spacing_m == (H, H, DZ) and ws.grid.shape == (8, 24, 24)
    goal = np.array([112.5, 112.5, 25.0])
    sol = solve_potential(ws, _shear(vm, 4.0, 2.0), (7.5, 7.5, 15.0), goal, SolverOptions())
    assert sol.converged, sol.status
    assert (ws.free & sol.reachable).sum() == ws.free.sum()
    field = guidance_field(ws, sol)
    starts = ws.grid.points()[ws.free.ravel()]
    radius = float(np.linalg.norm(ws.grid.spacing_m))  # the default target radius: one cell diagonal
    results = integrate_paths(field, ws, starts, goal)
    statuses = [r.status for r in results]
    assert statuses.count("reached") == len(results), {s: statuses.count(s) for s in set(statuses)}
    for r in results:
        assert np.allclose(r.points[-1], goal)
        assert len(r.points) == 1 or np.linalg.norm(r.points[-2] - goal) <= radius + 1e-9
    assert_paths_free(ws, [r.points for r in results])


def test_the_path_flies_over_a_ridge_it_cannot_go_round(assert_paths_free):
    vm = _terrain("ridge")  # spans the whole map north to south: over is the only way
    ws = Workspace(vm.grid, vm.occupied)
    top = float(vm.grid.origin[2] + vm.grid.spacing_m[2] * vm.occupied.sum(axis=0).max())  # the ridge's voxels
    start, goal = (10.0, 60.0, 15.0), (110.0, 60.0, 15.0)
    result = plan_3d(ws, _shear(vm, -3.0, 0.0), start, goal, ground_m=vm.ground_m)  # a headwind, stronger aloft
    assert result.path.reached, result.path.status
    pts = result.path.points
    assert_paths_free(ws, [pts])
    assert result.metrics.min_clearance_m > 0.0
    assert np.all(height_above_ground_m(pts, ws, vm.ground_m) > 0.0)
    crest = np.argmin(np.abs(pts[:, 0] - 60.0))
    assert pts[crest, 2] > top  # above the ridge's voxels where it crosses the ridge line
    assert result.metrics.length_m > 100.0 and math.isfinite(result.metrics.flight_time_s)


# =============================================================================================== (2) hpf-plan
def _write_height_map(folder: Path) -> Path:
    from PIL import Image

    vm_h = 45.0 * np.exp(-(((GridSpec.square((0.0, 0.0), H, (24, 24)).cell_centres()[0]) - 60.0) / 12.0) ** 2)
    Image.fromarray(np.round(vm_h / 80.0 * 255).astype(np.uint8)[::-1]).save(folder / "ridge.pgm")  # row 0 north
    yaml = folder / "ridge.yaml"
    yaml.write_text("image: ridge.pgm\nresolution: 5.0\norigin: [0.0, 0.0, 0.0]\nmin_height_m: 0.0\n"
                    "max_height_m: 80.0\nfloor_m: 0.0\nceiling_m: 80.0\nvertical_resolution_m: 10.0\n")
    return yaml


@pytest.mark.parametrize("source", ["yaml", "npz"])
def test_hpf_plan_dimensions_3_end_to_end(tmp_path, source):
    yaml = _write_height_map(tmp_path)
    if source == "npz":
        from drift_forecast.terrain import load_terrain

        terrain = save_voxels_npz(tmp_path / "ridge.npz", load_terrain(yaml))
    else:
        terrain = yaml
    out = tmp_path / "out"
    rc = cli.main(["--dimensions", "3", "--map", str(terrain), "--start", "10", "60", "15", "--goal", "110", "60",
                   "15", "--drift", "uniform:u=4,v=1", "--out", str(out), "-q"])
    assert rc == 0
    plan = json.loads((out / "plan.json").read_text())
    assert plan["dimensions"] == 3 and plan["reached"] and plan["converged"]
    pts = np.asarray(plan["path"])
    assert pts.shape[1] == 3 and np.allclose(pts[0], [10, 60, 15]) and np.allclose(pts[-1], [110, 60, 15])
    assert plan["grid"]["spacing_m"] == [5.0, 5.0, 10.0] and plan["grid"]["shape"] == [8, 24, 24]
    assert pts[:, 2].max() > 50.0 and plan["min_clearance_m"] > 0 and plan["min_height_above_ground_m"] > 0
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("envelope", [True, False])
def test_hpf_plan_dimensions_3_with_the_climb_limit(tmp_path, envelope):
    yaml = _write_height_map(tmp_path)
    out = tmp_path / "out"
    z = "55" if envelope else "15"  # the ridge's slope envelope covers the map up to ~45 m
    rc = cli.main(["--dimensions", "3", "--map", str(yaml), "--start", "10", "60", z, "--goal", "110", "60", z,
                   "--drift", "uniform:u=4,v=1", "--max-flight-path-angle-rad", str(GAMMA), "--out", str(out), "-q",
                   *([] if envelope else ["--no-slope-envelope"])])
    assert rc == 0
    plan = json.loads((out / "plan.json").read_text())
    assert plan["reached"] and plan["max_flight_path_angle_rad"] == GAMMA and plan["slope_envelope"] is envelope
    assert plan["steepest_flight_path_angle_deg"] > 0.0 and plan["inflation_radius_m"] == 0.0
    assert (out / "plan.png").stat().st_size > 10_000


def test_hpf_plan_dimensions_3_time_optimal(tmp_path):
    """The Zermelo mode on the ridge's voxels (layers twice the columns): the plan reaches, stays above the terrain,
    and its flight time is no longer than the paper utility's on the same map and wind."""
    yaml = _write_height_map(tmp_path)
    times = {}
    for utility in ("time-optimal", "paper"):
        out = tmp_path / utility
        rc = cli.main(["--dimensions", "3", "--map", str(yaml), "--start", "10", "60", "15", "--goal", "110", "60",
                       "15", "--drift", "uniform:u=4,v=1", "--utility", utility, "--out", str(out), "-q"])
        assert rc == 0
        plan = json.loads((out / "plan.json").read_text())
        assert plan["reached"] and plan["utility"] == utility and plan["min_height_above_ground_m"] > 0
        times[utility] = plan["flight_time_s"]
    assert times["time-optimal"] <= times["paper"] * 1.01, times


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--start", "10", "60", "--goal", "110", "60", "15"], "expected 3 arguments"),
        (["--start", "60", "60", "5", "--goal", "110", "60", "15"], "inside an obstacle"),
        (["--start", "10", "60", "15", "--goal", "110", "60", "15", "--max-flight-path-angle-rad", "0.26"],
         "below the climb limit's slope envelope"),
        (["--start", "10", "60", "55", "--goal", "110", "60", "55", "--max-flight-path-angle-rad", "1.6"],
         "--max-flight-path-angle-rad must be in"),
    ],
)
def test_hpf_plan_dimensions_3_refuses_bad_input(tmp_path, capsys, extra, message):
    yaml = _write_height_map(tmp_path)
    rc = cli.main(["--dimensions", "3", "--map", str(yaml), "--out", str(tmp_path / "out"), "-q", *extra])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and message in err[0], err
    assert not (tmp_path / "out").exists()


# =============================================================================================== (4) climb limit
GAMMA = 0.26  # the controller's max_flight_path_angle_rad (14.9 degrees)
K = math.tan(GAMMA)
#: the plans' steepest flight-path angle may exceed gamma_max by this much over a 25 m window (the path's steps
#: follow the voxel staircase of the envelope: measured 15.5 degrees of 14.9)
GAMMA_TOLERANCE_DEG = 1.5


def _steep_ridge(layer_m: float = 25.0 * K) -> VoxelMap:
    """32 x 32 columns of 25 m, a 60 m north-south ridge with 46-degree flanks, layers of ``layer_m`` up to 150 m."""
    g2 = GridSpec.square((0.0, 0.0), 25.0, (32, 32))
    x = g2.cell_centres()[0]
    h = 60.0 * np.exp(-((x - 400.0) / 50.0) ** 2)
    return voxelize(HeightMap(g2, np.where(h < 1.0, 0.0, h)), VerticalLimits(0.0, 150.0, layer_m))


def _uniform(vm: VoxelMap, u: float) -> DriftTemplate:
    return DriftTemplate.from_uv(vm.grid, np.full(vm.grid.shape, u), np.zeros(vm.grid.shape), np.zeros(vm.grid.shape))


def test_climb_limit_keeps_the_planned_flight_path_angle_over_a_ridge(assert_paths_free):
    """Through ``plan_3d``: the vertical conductance tan^2 gamma_max on the slope envelope flies over a ridge within
    gamma_max (+ GAMMA_TOLERANCE_DEG); the conductance alone and the isotropic plan climb its flanks too steeply."""
    from hpf_planner.climb_limit import steepest_flight_path_angle_rad

    vm = _steep_ridge()
    ws = Workspace(vm.grid, vm.occupied)
    start, goal = np.array([30.0, 410.0, 10.0]), np.array([770.0, 390.0, 10.0])
    worst, results = {}, {}
    for label, kw in (("isotropic", {}), ("conductance only", {"slope_envelope": False}),
                      ("conductance + slope envelope", {}),
                      ("time-optimal + slope envelope", {"options": SolverOptions(utility="time-optimal")})):
        gamma = None if label == "isotropic" else GAMMA
        r = plan_3d(ws, _uniform(vm, 4.0), start, goal, ground_m=vm.ground_m, max_flight_path_angle_rad=gamma, **kw)
        assert r.path.reached and r.solution.converged, (label, r.path.status)
        assert_paths_free(ws, [r.path.points])
        worst[label] = math.degrees(steepest_flight_path_angle_rad(r.path.points, 25.0))
        results[label] = r
    # measured: 38.6, 19.3 and 15.5 degrees (gamma_max 14.9)
    assert worst["isotropic"] > 25.0, worst
    assert worst["conductance only"] > math.degrees(GAMMA) + 3.0, worst
    assert worst["conductance + slope envelope"] <= math.degrees(GAMMA) + GAMMA_TOLERANCE_DEG, worst
    # the Zermelo mode's ellipsoidal airspeed set (vertical semi-axis va sin gamma_max) on the same envelope
    assert worst["time-optimal + slope envelope"] <= math.degrees(GAMMA) + GAMMA_TOLERANCE_DEG, worst
    env = results["conductance + slope envelope"]
    assert env.envelope_m is not None and env.planning_workspace is not None
    pts = env.path.points
    agl = height_above_ground_m(pts, ws, env.envelope_m)  # above the envelope, to half a layer (the centre rule)
    assert agl.min() > -0.5 * vm.grid.spacing_m[2], agl.min()
    plan = env.to_json()
    assert plan["max_flight_path_angle_rad"] == GAMMA and plan["slope_envelope"] is True
    assert plan["steepest_flight_path_angle_deg"] <= math.degrees(GAMMA) + GAMMA_TOLERANCE_DEG
    assert results["isotropic"].to_json()["max_flight_path_angle_rad"] is None


def _bump() -> VoxelMap:
    """16 x 16 columns of 25 m, a 40 m hill (flanks up to 54 degrees), layers of 25 k (cubic in the stretched
    coordinate) up to 100 m."""
    g2 = GridSpec.square((0.0, 0.0), 25.0, (16, 16))
    x, y = g2.cell_centres()
    h = 40.0 * np.exp(-(((x - 200.0) / 25.0) ** 2 + ((y - 200.0) / 40.0) ** 2))
    return voxelize(HeightMap(g2, np.where(h < 1.0, 0.0, h)), VerticalLimits(0.0, 100.0, 25.0 * K))


def test_every_free_voxel_reaches_the_goal_under_the_climb_limit_and_none_enters_the_terrain(assert_paths_free):
    """Every voxel above the envelope follows the climb-limited guidance to the goal without entering the terrain or
    cutting a voxel's edge; every voxel below it (free on the map) is guided up and reaches the goal as well."""
    vm = _bump()
    ws = Workspace(vm.grid, vm.occupied)
    goal = np.array([362.5, 362.5, 70.0])
    r = plan_3d(ws, _shear(vm, 4.0, 2.0), (12.5, 12.5, 40.0), goal, ground_m=vm.ground_m,
                max_flight_path_angle_rad=GAMMA)
    assert r.path.reached and r.solution.converged
    flyable = r.planning_workspace
    assert flyable is not None and flyable.free.sum() < ws.free.sum() and not np.any(flyable.free & ws.occupied)
    assert (flyable.free & r.solution.reachable).sum() == flyable.free.sum()  # no voxel cut off from the goal
    starts = flyable.grid.points()[flyable.free.ravel()]
    results = integrate_paths(r.guidance, flyable, starts, goal)
    statuses = [p.status for p in results]
    assert statuses.count("reached") == len(results), {s: statuses.count(s) for s in set(statuses)}
    assert_paths_free(flyable, [p.points for p in results])
    below = ws.free & flyable.occupied  # the envelope's voxels: guided up, on the map's voxels
    assert below.sum() > 50
    up = r.guidance.direction[2][below]
    horizontal = np.hypot(r.guidance.direction[0][below], r.guidance.direction[1][below])
    assert np.all(up >= K * horizontal - 1e-12) and np.all(up > 0)
    results = integrate_paths(r.guidance, ws, ws.grid.points()[below.ravel()], goal)
    statuses = [p.status for p in results]
    assert statuses.count("reached") == len(results), {s: statuses.count(s) for s in set(statuses)}
    assert_paths_free(ws, [p.points for p in results])


def test_a_start_or_goal_below_the_slope_envelope_is_refused():
    vm = _steep_ridge()
    ws = Workspace(vm.grid, vm.occupied)
    low, goal = np.array([300.0, 400.0, 10.0]), np.array([770.0, 390.0, 10.0])  # 100 m before a 60 m ridge, 10 m up
    with pytest.raises(ValueError, match=r"start \[300.0, 400.0, 10.0\] is below the climb limit's slope envelope"):
        plan_3d(ws, None, low, goal, ground_m=vm.ground_m, max_flight_path_angle_rad=GAMMA)
    with pytest.raises(ValueError, match=r"goal \[300.0, 400.0, 10.0\] is below the climb limit's slope envelope"):
        plan_3d(ws, None, goal, low, ground_m=vm.ground_m, max_flight_path_angle_rad=GAMMA)
    # free on the map: the conductance alone, or no limit, plans from it
    assert plan_3d(ws, None, low, goal, ground_m=vm.ground_m, max_flight_path_angle_rad=GAMMA,
                   slope_envelope=False).path.reached
    for bad in (-0.1, 1.6, math.nan, True):
        with pytest.raises(ValueError, match="max_flight_path_angle_rad"):
            plan_3d(ws, None, (30.0, 410.0, 10.0), goal, ground_m=vm.ground_m, max_flight_path_angle_rad=bad)


# =============================================================================================== (5) 3-D margin
def _blocks_map() -> VoxelMap:
    """30 x 30 columns of 10 m, 10 cubic layers up to 100 m: four blocks of 50-90 m round a crossroads, 60 m
    streets."""
    from drift_forecast.terrain import buildings_height_map

    g2 = GridSpec.square((0.0, 0.0), 10.0, (30, 30))
    blocks = [(60.0, 60.0, 120.0, 120.0, 70.0), (180.0, 60.0, 240.0, 120.0, 50.0),
              (60.0, 180.0, 120.0, 240.0, 90.0), (180.0, 180.0, 240.0, 240.0, 60.0)]
    return voxelize(buildings_height_map(g2, blocks), VerticalLimits(0.0, 100.0))


@pytest.mark.parametrize("gamma", [None, GAMMA])
def test_the_3d_margin_keeps_planned_paths_clear_of_the_voxels(gamma, assert_paths_free):
    """``inflation_radius_m``: every planned path at least the radius less half a voxel from the voxels and the
    grid's faces (without it the same plan passes closer); the margin's voxels are guided back out."""
    vm = _blocks_map()
    ws = Workspace(vm.grid, vm.occupied)
    radius, half = 20.0, 5.0
    pairs = [((150.0, 25.0, 35.0), (150.0, 275.0, 55.0)), ((25.0, 150.0, 45.0), (150.0, 275.0, 35.0)),
             ((25.0, 25.0, 35.0), (275.0, 275.0, 35.0))]
    drift = _uniform(vm, 3.0)
    closest = math.inf
    for start, goal in pairs:
        bare = plan_3d(ws, drift, start, goal, ground_m=vm.ground_m, max_flight_path_angle_rad=gamma,
                       slope_envelope=False)
        closest = min(closest, bare.metrics.min_clearance_m)
        r = plan_3d(ws, drift, start, goal, ground_m=vm.ground_m, max_flight_path_angle_rad=gamma,
                    slope_envelope=False, inflation_radius_m=radius)
        assert r.path.reached and r.margin is not None and r.margin.radius_m == radius and not r.margin.reduced
        assert_paths_free(ws, [r.path.points])
        assert r.metrics.min_clearance_m >= radius - half - 1e-9, (start, goal, r.metrics.min_clearance_m)
        assert r.to_json()["inflation_radius_m"] == radius
    assert closest < radius - half - 3.0, closest  # the same plans without the margin pass closer (3.1-16.5 m)
    # the margin's voxels (free on the map, blocked for the solve) are guided, and lead to the goal
    margin = ws.free & r.margin.workspace.occupied
    assert margin.sum() > 500
    assert np.all(np.linalg.norm(r.guidance.direction[:, margin], axis=0) > 0.99)
    results = integrate_paths(r.guidance, ws, ws.grid.points()[margin.ravel()], pairs[-1][1])
    statuses = [p.status for p in results]
    assert statuses.count("reached") == len(results), {s: statuses.count(s) for s in set(statuses)}


def test_the_3d_margin_moves_a_start_inside_it():
    vm = _blocks_map()
    ws = Workspace(vm.grid, vm.occupied)
    start, goal = np.array([125.0, 90.0, 15.0]), np.array([275.0, 150.0, 45.0])  # 5 m from a wall, 15 m up
    r = plan_3d(ws, None, start, goal, ground_m=vm.ground_m, inflation_radius_m=20.0)
    assert r.path.reached and np.allclose(r.path.points[0], start)
    assert not np.allclose(r.margin.start, start)  # solved from the nearest voxel clear of the margin
    assert r.margin.workspace.require_free("moved start", r.margin.start)
    with pytest.raises(ValueError, match="inflation_radius_m must be"):
        plan_3d(ws, None, start, goal, inflation_radius_m=-1.0)


def test_the_3d_margin_on_layers_of_another_thickness(assert_paths_free):
    """5 m columns, 10 m layers (the hill): the margin's distances are in metres on both axes, so the planned path
    keeps the radius less half a layer from the terrain, passes closer without it, and every margin voxel is guided
    to the goal."""
    hill = _terrain("hill")
    ws = Workspace(hill.grid, hill.occupied)
    start, goal = (17.5, 17.5, 35.0), (102.5, 102.5, 35.0)  # outside the margin: its clearance is the path's
    radius = 10.0
    bare = plan_3d(ws, _shear(hill, 4.0, 1.0), start, goal, ground_m=hill.ground_m)
    r = plan_3d(ws, _shear(hill, 4.0, 1.0), start, goal, ground_m=hill.ground_m, inflation_radius_m=radius)
    assert r.path.reached and r.margin is not None and r.margin.radius_m == radius
    assert_paths_free(ws, [r.path.points])
    assert r.metrics.min_clearance_m >= radius - 0.5 * DZ - 1e-9, r.metrics.min_clearance_m
    assert bare.metrics.min_clearance_m < r.metrics.min_clearance_m - 1.0
    margin = ws.free & r.margin.workspace.occupied
    assert margin.sum() > 100 and np.all(np.isfinite(r.guidance.direction))
    assert np.all(np.linalg.norm(r.guidance.direction[:, margin], axis=0) > 0.99)
    results = integrate_paths(r.guidance, ws, ws.grid.points()[margin.ravel()], goal)
    assert all(p.reached for p in results), sum(not p.reached for p in results)


# =============================================================================================== (6) several templates
# Section IV in 3-D: one policy per template, stitched at breakaway points (plan_3d with a sequence or a Forecast).
VA = 15.0
T1 = 12.0  # the second template's stamp, s


def _corridor(nz: int = 6, ny: int = 12, nx: int = 40) -> Workspace:
    """Flat ground (the bottom layer) under a corridor of cubic 10 m voxels, x along."""
    occ = np.zeros((nz, ny, nx), dtype=bool)
    occ[0] = True
    return Workspace(GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 10.0), (nz, ny, nx)), occ)


def _wind(grid: GridSpec, u: np.ndarray | float, t: float | None, name: str, v: float = 0.0) -> DriftTemplate:
    comps = np.zeros((grid.ndim, *grid.shape))
    comps[0] = u
    comps[1] = v
    return DriftTemplate(grid, comps, t, name)


def _windows_hold(plan, forecast) -> None:
    """Every segment is flown in the template whose window holds at its pass times (to the leg's rounding)."""
    for seg in plan.segments:
        lo, hi = forecast.window(seg.template)
        times = plan.pass_times_s[seg.start_index:seg.end_index]  # the points flown from on this segment
        assert np.all(times >= lo - 1e-9) and np.all(times < hi), (seg, times.min(), times.max())


def test_one_template_alone_in_a_sequence_or_a_forecast_is_todays_plan():
    """Bit for bit: the path, the potential and the published guidance, with the climb limit and the margin."""
    from hpf_common.timeline import Forecast

    ws = _corridor()
    tpl = _wind(ws.grid, 4.0, 0.0, "east", v=1.0)
    kw = dict(max_flight_path_angle_rad=GAMMA, inflation_radius_m=10.0)
    ref = plan_3d(ws, tpl, (25.0, 60.0, 25.0), (375.0, 55.0, 35.0), **kw)
    for drift in ([tpl], Forecast([tpl]), (tpl,)):
        r = plan_3d(ws, drift, (25.0, 60.0, 25.0), (375.0, 55.0, 35.0), **kw)
        assert r.multi is None and r.path.reached and len(r.breakaway_points) == 0
        assert np.array_equal(r.path.points, ref.path.points)
        assert np.array_equal(r.solution.potential, ref.solution.potential)
        assert np.array_equal(r.guidance.direction, ref.guidance.direction)
        assert r.to_json()["templates_used"] == 1 and r.to_json()["breakaway_points"] == []


def test_tailwind_then_headwind_switches_once_where_the_window_ends():
    """Uniform 5 m/s east until T1, then 5 m/s west, goal 350 m east at va 15 m/s.

    The tailwind policy is the cheap one (U_1 > U_0 everywhere ahead: no voluntary switch), so the time-aware plan
    leaves it when its window ends: one breakaway point, passed at T1 (the first point at or after it), where the
    vehicle is after T1 s at the ground speed va + 5 (x = 25 + 20 T1 = 265 m), then (350 - 240 m) at va - 5. Every
    segment in the template that holds then; no worse than either single-template plan flown through the forecast.
    """
    from hpf_common.timeline import Forecast

    ws = _corridor()
    east, west = _wind(ws.grid, 5.0, 0.0, "east"), _wind(ws.grid, -5.0, T1, "west")
    start, goal = np.array([25.0, 60.0, 25.0]), np.array([375.0, 60.0, 25.0])
    r = plan_3d(ws, [west, east], start, goal, airspeed_mps=VA)  # any order: the stamps sort them
    plan, fc = r.multi.plan, Forecast([east, west])
    assert r.path.reached and plan.reached and len(r.multi.policies) == 2
    assert [s.template for s in plan.segments] == [0, 1] and len(plan.breakaway_indices) == 1
    b = plan.breakaway_indices[0]
    assert plan.pass_times_s[b] >= T1 and plan.pass_times_s[b - 1] < T1, plan.pass_times_s[b - 1:b + 1]
    bp = r.breakaway_points
    assert bp.shape == (1, 3) and ws.require_free("breakaway point", bp[0])
    assert abs(bp[0, 0] - (start[0] + (VA + 5.0) * T1)) < 10.0, bp  # within a cell of the analytic point
    _windows_hold(plan, fc)
    analytic = T1 + (goal[0] - start[0] - (VA + 5.0) * T1) / (VA - 5.0)
    assert analytic <= plan.arrival_time_s < 1.02 * analytic, (plan.arrival_time_s, analytic)
    singles = [fc.flight_times(plan_3d(ws, t, start, goal, airspeed_mps=VA).path.points, 0.0, VA)[-1]
               for t in (east, west)]
    assert plan.arrival_time_s <= min(singles) + 0.05, (plan.arrival_time_s, singles)
    js = r.to_json()
    assert js["templates_used"] == 2 and len(js["breakaway_points"][0]) == 3 and len(js["segments"]) == 2
    assert js["arrival_time_s"] == pytest.approx(plan.arrival_time_s) and js["template_times"] == [0.0, T1]
    assert np.allclose(r.pass_times_s(0.0), plan.pass_times_s)


def test_a_shear_that_turns_climbs_into_the_tailwind_and_leaves_it_when_it_turns():
    """Wind aloft only (u ~ 9 sqrt(z_agl / 80) m/s, calm at the ground): east until T1, then west (time-optimal).

    The tailwind policy climbs into the wind aloft, the headwind one stays low. The stitched plan climbs while the
    tailwind holds and comes down after the breakaway point: faster through the forecast than either policy flown
    alone (measured 21.9 s against 22.7 and 23.3 s), a 3-D effect of the switching.
    """
    from hpf_common.timeline import Forecast

    ws = _corridor(nz=10, ny=8)
    z = ws.grid.axis_centres()[2]
    aloft = (9.0 * np.sqrt(np.clip((z - 10.0) / 80.0, 0.0, None)))[:, None, None]
    tail, head = _wind(ws.grid, aloft, 0.0, "tail aloft"), _wind(ws.grid, -aloft, T1, "head aloft")
    start, goal = np.array([25.0, 40.0, 25.0]), np.array([375.0, 40.0, 25.0])
    opts = SolverOptions(utility="time-optimal", airspeed_mps=VA)
    r = plan_3d(ws, [tail, head], start, goal, options=opts, airspeed_mps=VA)
    plan, fc = r.multi.plan, Forecast([tail, head])
    assert plan.reached and [s.template for s in plan.segments] == [0, 1]
    b = plan.breakaway_indices[0]
    assert plan.pass_times_s[b] >= T1 and plan.pass_times_s[b - 1] < T1
    _windows_hold(plan, fc)
    assert plan.points[:b + 1, 2].max() > 50.0  # up into the tailwind
    assert plan.points[b:, 2].max() <= plan.points[b, 2] + 1e-9  # and from the breakaway point down only
    singles = {t.name: plan_3d(ws, t, start, goal, options=opts, airspeed_mps=VA) for t in (tail, head)}
    assert singles["head aloft"].path.points[:, 2].max() < 30.0  # the headwind policy stays low
    through = {k: fc.flight_times(v.path.points, 0.0, VA)[-1] for k, v in singles.items()}
    assert plan.arrival_time_s < 0.98 * min(through.values()), (plan.arrival_time_s, through)


@pytest.mark.parametrize("nz", [1, 3])
def test_an_extruded_2d_map_switches_where_the_2d_plan_switches(nz):
    """A 2-D map with a block, extruded over ``nz`` layers (the start, goal and path in the middle one), the 2-D
    drift extruded with w = 0: the same segments as the 2-D plan (hpf_planner.pipeline), the breakaway point
    within a cell of the 2-D one (measured 0.04 m with one layer, 0.8 m with three), the arrival within 1 %."""
    from hpf_planner.breakaway import BreakawayOptions
    from hpf_planner.pipeline import plan_mission
    from hpf_planner.policies import PolicySolver

    h = 10.0
    g2 = GridSpec.square((0.0, 0.0), h, (16, 40))
    occ2 = np.zeros(g2.shape, dtype=bool)
    occ2[5:11, 18:22] = True
    g3 = GridSpec((0.0, 0.0, 0.0), (h, h, h), (nz, 16, 40))
    winds = [((5.0, 2.0), 0.0), ((-5.0, -3.0), 10.0)]
    s2, goal2 = np.array([25.0, 85.0]), np.array([375.0, 75.0])
    zc = 0.5 * nz * h
    with PolicySolver(max_workers=1) as pool:
        two = plan_mission(Workspace(g2, occ2), [_wind(g2, u, t, f"w{t}", v=v) for (u, v), t in winds], s2, goal2,
                           solver=SolverOptions(), breakaway=BreakawayOptions(), pool=pool).multi.plan
    three = plan_3d(Workspace(g3, np.broadcast_to(occ2, g3.shape).copy()),
                    [_wind(g3, u, t, f"w{t}", v=v) for (u, v), t in winds], (*s2, zc), (*goal2, zc)).multi.plan
    assert two.reached and three.reached
    assert [s.template for s in three.segments] == [s.template for s in two.segments] == [0, 1]
    assert np.linalg.norm(three.breakaway_points[0, :2] - two.breakaway_points[0]) < h
    assert abs(three.breakaway_points[0, 2] - zc) < 1e-3 and np.all(np.abs(three.points[:, 2] - zc) < 1e-3)
    assert three.arrival_time_s == pytest.approx(two.arrival_time_s, rel=0.01)


def _low_ridge() -> VoxelMap:
    """32 x 12 columns of 10 m, 10 cubic layers: a north-south ridge of 30 m at x = 160 m."""
    g2 = GridSpec.square((0.0, 0.0), 10.0, (12, 32))
    h = 30.0 * np.exp(-((g2.cell_centres()[0] - 160.0) / 30.0) ** 2)
    return voxelize(HeightMap(g2, np.where(h < 1.0, 0.0, h)), VerticalLimits(0.0, 100.0))


def test_every_policy_of_several_is_the_one_template_plan_with_the_climb_limit_and_the_margin(assert_paths_free):
    """With the climb limit on the slope envelope and a 10 m margin each policy's potential and published guidance
    are the one-template plan's of its template, bit for bit (one solve function), and the stitched path keeps the
    margin and stays above the envelope through the switch."""
    vm = _low_ridge()
    ws = Workspace(vm.grid, vm.occupied)
    z = vm.grid.axis_centres()[2]
    shear = (4.0 * np.clip(z / 50.0, 0.0, 1.0))[:, None, None]
    tpls = [_wind(vm.grid, shear, 0.0, "east"), _wind(vm.grid, -shear, 8.0, "west", v=1.0)]
    start, goal = (25.0, 60.0, 55.0), (295.0, 65.0, 55.0)
    kw = dict(ground_m=vm.ground_m, max_flight_path_angle_rad=GAMMA, inflation_radius_m=10.0)
    r = plan_3d(ws, tpls, start, goal, **kw)
    assert r.path.reached and len(r.multi.plan.segments) == 2 and r.envelope_m is not None
    for pol, published, tpl in zip(r.multi.policies, r.policy_guidance, tpls):
        one = plan_3d(ws, tpl, start, goal, **kw)
        assert np.array_equal(pol.solution.potential, one.solution.potential)
        assert np.array_equal(published.direction, one.guidance.direction)
        assert pol.field.valid_from_s == tpl.valid_from_s and pol.field.template_index == pol.index
    assert_paths_free(ws, [r.path.points])
    assert r.metrics.min_clearance_m >= 10.0 - 5.0 - 1e-9
    above = r.path.points[:, 2] - height_above_ground_m(r.path.points, ws, r.envelope_m)
    assert above.min() > -5.0, above.min()  # above the envelope to half a layer


def test_several_templates_need_cubic_voxels_and_a_mode_of_3d():
    hill = _terrain("hill")  # 5 m columns, 10 m layers
    ws = Workspace(hill.grid, hill.occupied)
    two = [_shear(hill, 3.0, 0.0).with_time(0.0), _shear(hill, -3.0, 0.0).with_time(30.0)]
    with pytest.raises(ValueError, match="several drift templates in 3-D need cubic voxels"):
        plan_3d(ws, two, (7.5, 7.5, 45.0), (112.5, 112.5, 45.0))
    corridor = _corridor()
    winds = [_wind(corridor.grid, 5.0, 0.0, "a"), _wind(corridor.grid, -5.0, T1, "b")]
    with pytest.raises(ValueError, match="optimal breakaway mode is 2-D only"):
        plan_3d(corridor, winds, (25.0, 60.0, 25.0), (375.0, 60.0, 25.0), breakaway_mode="optimal")
    with pytest.raises(ValueError, match="two drift templates are unstamped"):
        plan_3d(corridor, [w.with_time(None) for w in winds], (25.0, 60.0, 25.0), (375.0, 60.0, 25.0))


def test_hpf_plan_dimensions_3_with_several_templates(tmp_path, capsys):
    """``--drift`` twice with ``--template-times`` on cubic voxels: the stitched plan in plan.json; on the 5 m x 10 m
    voxels of the height map, and with a wrong number of times, one error line (exit 2)."""
    yaml = _write_height_map(tmp_path)
    cubic = tmp_path / "cubic.yaml"
    cubic.write_text(yaml.read_text().replace("vertical_resolution_m: 10.0", "vertical_resolution_m: 5.0"))
    out = tmp_path / "several"
    common = ["--dimensions", "3", "--start", "10", "60", "55", "--goal", "110", "60", "55", "--airspeed", "15",
              "--drift", "uniform:u=4,v=0", "--drift", "uniform:u=-4,v=1", "-q"]
    rc = cli.main([*common, "--map", str(cubic), "--template-times", "0", "3", "--out", str(out)])
    assert rc == 0
    js = json.loads((out / "plan.json").read_text())
    assert js["templates_used"] == 2 and js["template_times"] == [0.0, 3.0] and js["reached"]
    assert len(js["segments"]) == 2 and len(js["breakaway_points"]) == 1 and len(js["breakaway_points"][0]) == 3
    assert len(js["pass_times_s"]) == len(js["path"]) and js["pass_times_s"][js["segments"][1]["start_index"]] >= 3.0
    assert (out / "plan.png").stat().st_size > 0
    for extra, message in ((["--map", str(yaml), "--template-times", "0", "3"], "need cubic voxels"),
                           (["--map", str(cubic), "--template-times", "0"], "--template-times has 1 values for 2")):
        rc = cli.main([*common, *extra, "--out", str(tmp_path / "bad")])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "bad").exists()
