"""Solver numerics: analytic solutions, an independent direct solve, maximum principle, no local minima."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.solver import SolverOptions, solve_potential
from scipy import ndimage
from scipy.sparse.linalg import spsolve


def _laplacian_reference(
    occupied: np.ndarray, start: tuple[int, int], goal: tuple[int, int], fu: np.ndarray | None = None
) -> np.ndarray:
    """Independent 5-point FV system with Neumann walls, V=1/0 at start/goal, solved by spsolve.

    Face conductance: the harmonic mean of the two cells' ``fu`` (1 everywhere when None: the Laplacian).
    """
    fu = np.ones(occupied.shape) if fu is None else fu
    ny, nx = occupied.shape
    free = ~occupied
    idx = -np.ones(occupied.shape, dtype=int)
    cells = [(i, j) for i in range(ny) for j in range(nx) if free[i, j]]
    for k, c in enumerate(cells):
        idx[c] = k
    rows, cols, vals = [], [], []
    b = np.zeros(len(cells))
    for k, (i, j) in enumerate(cells):
        if (i, j) in (start, goal):
            rows.append(k)
            cols.append(k)
            vals.append(1.0)
            b[k] = 1.0 if (i, j) == start else 0.0
            continue
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, c = i + di, j + dj
            if 0 <= a < ny and 0 <= c < nx and free[a, c]:
                g = 2.0 * fu[i, j] * fu[a, c] / (fu[i, j] + fu[a, c])
                rows += [k, k]
                cols += [k, idx[a, c]]
                vals += [g, -g]
    A = sp.csr_matrix((vals, (rows, cols)), shape=(len(cells), len(cells)))
    x = spsolve(A.tocsc(), b)
    out = np.full(occupied.shape, np.nan)
    out[free] = x
    return out


@pytest.fixture
def walled() -> Workspace:
    grid = GridSpec.square((0.0, 0.0), 1.0, (18, 24))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[3:14, 8] = True
    occ[6:18, 15] = True
    occ[12, 2:6] = True
    return Workspace(grid, occ)


START, GOAL = (1.5, 1.5), (22.5, 16.5)


@pytest.mark.parametrize(
    "drift_kind, options",
    [
        ("none", SolverOptions()),
        ("zeros", SolverOptions()),
        ("vortex", SolverOptions(utility="harmonic")),
        ("vortex", SolverOptions(drift_weight=0.0)),
        ("vortex", SolverOptions(utility="ground-speed", drift_weight=0.0)),
    ],
)
def test_solver_zero_drift_matches_direct_laplacian(walled: Workspace, drift_kind: str, options: SolverOptions) -> None:
    grid = walled.grid
    drift = {
        "none": None,
        "zeros": DriftTemplate.zeros(grid),
        "vortex": make_scenario("vortex:direction=ccw,strength=6", grid),
    }[drift_kind]
    sol = solve_potential(walled, drift, START, GOAL, options)
    ref = _laplacian_reference(walled.occupied, sol.start_index, sol.goal_index)
    free = walled.free
    assert sol.converged and sol.status == "converged"
    assert np.max(np.abs(sol.potential[free] - ref[free])) < 1e-8
    assert sol.potential[sol.start_index] == 1.0 and sol.potential[sol.goal_index] == 0.0


@pytest.mark.parametrize("weight", [0.0, 0.5, 0.85])
@pytest.mark.parametrize("utility", ["paper", "ground-speed"])
@pytest.mark.parametrize("rule", ["face", "cell-harmonic"])
def test_solver_one_dimensional_channel_closed_form(weight: float, utility: str, rule: str) -> None:
    # A 1-cell-high corridor: flux q is the same through every face, so with face conductance
    # c_f, V_j = sum_{f >= j} 1/c_f / sum_f 1/c_f (continuous: V(x) = int_x^L dx/Fu / int_0^L dx/Fu).
    # Motion is +x (toward the goal): paper Fu = 1 + w u/|Psi| (eq. 8 scaled by K = 2);
    # ground speed Fu = 1 - w + w g/va with g = u + sqrt(va^2 - v^2). The face rule evaluates Fu
    # with the mean drift of the two cells; the cell rule takes the harmonic mean of the cells' Fu.
    n = 40
    grid = GridSpec.square((0.0, 0.0), 10.0, (1, n))
    ws = Workspace.empty(grid)
    x = grid.axis_centres()[0]
    u = 6.0 * np.sin(2 * np.pi * x / 400.0)  # tailwind, headwind, tailwind...
    v = np.full_like(u, 2.0)
    drift = DriftTemplate.from_uv(grid, u[None], v[None])
    opts = SolverOptions(utility=utility, drift_weight=weight, airspeed_mps=15.0, tolerance=1e-10, face_rule=rule)
    sol = solve_potential(ws, drift, (x[0], 5.0), (x[-1], 5.0), opts)

    def fu(uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
        if utility == "paper":
            return 1.0 + weight * uu / np.hypot(uu, vv)
        return 1.0 - weight + weight * (uu + np.sqrt(15.0**2 - vv**2)) / 15.0

    if rule == "face":
        cf = fu(0.5 * (u[1:] + u[:-1]), 0.5 * (v[1:] + v[:-1]))
    else:
        fc = fu(u, v)
        cf = 2.0 * fc[1:] * fc[:-1] / (fc[1:] + fc[:-1])
    resist = np.concatenate([np.cumsum((1.0 / cf)[::-1])[::-1], [0.0]])
    expected = resist / resist[0]
    assert sol.converged
    np.testing.assert_allclose(sol.potential[0], expected, atol=1e-9)
    if weight == 0.0:
        np.testing.assert_allclose(sol.potential[0], np.linspace(1.0, 0.0, n), atol=1e-12)


DRIFT_CASES = [
    "vortex:direction=ccw,strength=6",
    "vortex:direction=cw,strength=6",
    "double-gyre:strength=6",
    "uniform:u=-5,v=2",
    "random:seed=7,scale=5,strength=6",
]


def _lower_neighbour_everywhere(v: np.ndarray, mask: np.ndarray, goal: tuple[int, ...]) -> np.ndarray:
    """Cells of ``mask`` other than the goal that have NO strictly lower axis neighbour in ``mask``."""
    has_lower = np.zeros(v.shape, dtype=bool)
    for ax in range(v.ndim):
        for off in (-1, 1):
            nb_v = np.full(v.shape, np.inf)
            nb_m = np.zeros(v.shape, dtype=bool)
            src = [slice(None)] * v.ndim
            dst = [slice(None)] * v.ndim
            src[ax] = slice(1, None) if off > 0 else slice(0, -1)
            dst[ax] = slice(0, -1) if off > 0 else slice(1, None)
            nb_v[tuple(dst)] = v[tuple(src)]
            nb_m[tuple(dst)] = mask[tuple(src)]
            has_lower |= nb_m & (nb_v < v)
    bad = mask & ~has_lower
    bad[goal] = False
    return bad


@pytest.mark.parametrize("spec", DRIFT_CASES)
@pytest.mark.parametrize("max_iterations", [100, 2])
def test_solver_maximum_principle_and_no_local_minima(walled: Workspace, spec: str, max_iterations: int) -> None:
    # holds for every returned iterate, converged or not (a frozen-conductance exact solve)
    drift = make_scenario(spec, walled.grid)
    sol = solve_potential(walled, drift, START, GOAL, SolverOptions(max_iterations=max_iterations))
    mask = walled.free & sol.reachable
    v = sol.potential
    assert v[mask].min() == 0.0 and v[mask].max() == 1.0
    assert v[sol.goal_index] == 0.0 and v[sol.start_index] == 1.0
    bad = _lower_neighbour_everywhere(v, mask, sol.goal_index)
    assert not bad.any(), f"local minima at {np.argwhere(bad)[:5].tolist()}"
    assert np.all(sol.conductance[mask] >= SolverOptions().min_conductance)
    if max_iterations == 2:
        assert sol.iterations <= 2


@pytest.mark.parametrize("spec", ["vortex:direction=cw,strength=6", "double-gyre:strength=8"])
@pytest.mark.parametrize("max_iterations", [100, 3])
def test_solver_returns_the_exact_solve_of_its_conductance(walled: Workspace, spec: str, max_iterations: int) -> None:
    # converged (the last update's exact inner solve is the result) or not (a final exact solve): either way the
    # returned V solves the FV system of the returned cell Fu, checked against an independent direct solve
    drift = make_scenario(spec, walled.grid)
    opts = SolverOptions(face_rule="cell-harmonic", max_iterations=max_iterations)
    sol = solve_potential(walled, drift, START, GOAL, opts)
    assert sol.iterations <= max_iterations
    if max_iterations == 100:
        assert sol.converged and sol.residual <= SolverOptions().tolerance
    ref = _laplacian_reference(walled.occupied, sol.start_index, sol.goal_index, sol.conductance)
    free = walled.free
    np.testing.assert_allclose(sol.potential[free], ref[free], atol=1e-8)


@pytest.mark.parametrize("boundary", ["neumann", "zero-utility"])
def test_solver_double_gyre_converges_with_decreasing_residual(walled: Workspace, boundary: str) -> None:
    drift = make_scenario("double-gyre:strength=8", walled.grid)
    opts = SolverOptions(boundary=boundary, tolerance=1e-7, max_iterations=60)
    seen: list[tuple[int, float]] = []
    sol = solve_potential(walled, drift, START, GOAL, opts, progress=lambda k, r: seen.append((k, r)))
    assert sol.converged and sol.status == "converged"
    assert sol.residual <= 1e-7 and sol.iterations < 60
    hist = np.asarray(sol.residual_history)
    assert len(seen) == len(hist)
    # the final stage's residual falls by orders of magnitude
    assert hist[-1] < 1e-3 * hist.max()
    assert sol.seconds > 0


def test_solver_warm_start_and_cancel(walled: Workspace) -> None:
    drift = make_scenario("vortex:direction=ccw,strength=6", walled.grid)
    first = solve_potential(walled, drift, START, GOAL)
    again = solve_potential(walled, drift, START, GOAL, initial=first.potential)
    assert again.converged and again.iterations <= 2
    np.testing.assert_allclose(again.potential[walled.free], first.potential[walled.free], atol=1e-5)
    stopped = solve_potential(walled, drift, START, GOAL, cancel=lambda: True)
    assert stopped.status == "cancelled" and not stopped.converged
    mask = walled.free & stopped.reachable
    assert not _lower_neighbour_everywhere(stopped.potential, mask, stopped.goal_index).any()


def test_solver_zero_utility_boundary_eq11(walled: Workspace) -> None:
    sol = solve_potential(walled, None, START, GOAL, SolverOptions(boundary="zero-utility"))
    neu = solve_potential(walled, None, START, GOAL)
    free = walled.free
    # Fu -> 0 in obstacles approaches the Neumann solution (leakage ~ the obstacle conductance)
    assert np.max(np.abs(sol.potential[free] - neu.potential[free])) < 1e-3
    assert not _lower_neighbour_everywhere(sol.potential, free, sol.goal_index).any()


def test_solver_three_dimensional_grid() -> None:
    grid = GridSpec.square((0.0, 0.0, 0.0), 1.0, (6, 12, 12))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[:5, 4:8, 5:7] = True  # a pillar that leaves the top layer open
    ws = Workspace(grid, occ)
    x, y, z = grid.cell_centres()
    drift = DriftTemplate(grid, np.stack([-(y - 6.0) * 0.4, (x - 6.0) * 0.4, 0.2 * np.ones_like(z)]))
    sol = solve_potential(ws, drift, (1.5, 6.5, 1.5), (10.5, 6.5, 1.5))
    assert sol.converged
    mask = ws.free & sol.reachable
    assert not _lower_neighbour_everywhere(sol.potential, mask, sol.goal_index).any()
    harm = solve_potential(ws, drift, (1.5, 6.5, 1.5), (10.5, 6.5, 1.5), SolverOptions(utility="harmonic"))
    assert np.max(np.abs(sol.potential - harm.potential)[mask]) > 1e-3  # the drift matters


def test_solver_unreachable_pocket_left_out() -> None:
    grid = GridSpec.square((0.0, 0.0), 1.0, (10, 10))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[6, 6:] = True
    occ[6:, 6] = True  # encloses the corner (7..9, 7..9)
    ws = Workspace(grid, occ)
    sol = solve_potential(ws, None, (0.5, 0.5), (5.5, 0.5))
    assert not sol.reachable[8, 8] and sol.reachable[0, 0]
    with pytest.raises(ValueError, match="not connected"):
        solve_potential(ws, None, (8.5, 8.5), (0.5, 0.5))


def _face_utility_reference(occupied: np.ndarray, v: np.ndarray, drift: np.ndarray, h: float, weight: float,
                            floor: float, boundary: str) -> dict[tuple[tuple[int, ...], tuple[int, ...]], float]:
    """Paper Fu at every open face by a loop over cells.

    Normal part of grad V: the compact difference; tangential part: the mean of the two cells' gradients (each the
    mean of its two face differences, a closed face counting 0); drift: the mean of the two cells'.
    """
    shape, nd = occupied.shape, occupied.ndim
    free = ~occupied
    active = free if boundary == "neumann" else np.ones(shape, dtype=bool)  # eq. 11 keeps obstacle cells

    def open_face(a: tuple[int, ...], b: tuple[int, ...]) -> bool:
        return all(0 <= i < s for i, s in zip(b, shape)) and bool(active[a]) and bool(active[b])

    def cell_grad(c: tuple[int, ...]) -> np.ndarray:
        g = np.zeros(nd)  # world order: array axis ax is world axis nd - 1 - ax
        for ax in range(nd):
            for sgn in (1, -1):
                nb = tuple(i + (sgn if k == ax else 0) for k, i in enumerate(c))
                if open_face(c, nb):
                    g[nd - 1 - ax] += 0.5 * sgn * (v[nb] - v[c]) / h
        return g

    out = {}
    for a in zip(*np.nonzero(active)):
        for ax in range(nd):
            b = tuple(i + (1 if k == ax else 0) for k, i in enumerate(a))
            if not open_face(a, b):
                continue
            if not (free[a] and free[b]):  # eq. 11: Fu = 0 (floor x 1e-3) on every face of an obstacle cell
                out[(a, b)] = floor * 1e-3
                continue
            g = 0.5 * (cell_grad(a) + cell_grad(b))
            g[nd - 1 - ax] = (v[b] - v[a]) / h
            p = 0.5 * (drift[(slice(None), *a)] + drift[(slice(None), *b)])
            cos = float(g @ p / (np.linalg.norm(g) * np.linalg.norm(p)))
            out[(a, b)] = max(1.0 - weight * cos, floor)
    return out


@pytest.mark.parametrize("boundary", ["neumann", "zero-utility"])
@pytest.mark.parametrize("ndim", [2, 3])
def test_face_rule_utility_matches_a_per_face_loop(walled: Workspace, ndim: int, boundary: str) -> None:
    # the vectorised face rule (Fu from the face gradient and the face drift) against a plain loop over faces
    from hpf_planner import solver as solver_mod

    rng = np.random.default_rng(4)
    if ndim == 2:
        ws = walled
    else:
        grid = GridSpec.square((0.0, 0.0, 0.0), 1.0, (5, 7, 9))
        occ = np.zeros(grid.shape, dtype=bool)
        occ[:4, 2:5, 4] = True
        ws = Workspace(grid, occ)
    shape = ws.grid.shape
    drift = rng.normal(size=(ndim, *shape))
    start = next(zip(*np.nonzero(ws.free)))
    goal = tuple(np.argwhere(ws.free)[-1])
    system = solver_mod._System(ws, start, goal, SolverOptions(face_rule="face", boundary=boundary), drift)
    v = rng.random(shape) if boundary == "zero-utility" else np.where(ws.free, rng.random(shape), 1.0)
    c = system.face_utility(v, 0.85)
    ref = _face_utility_reference(ws.occupied, v, drift, ws.grid.resolution_m, 0.85, SolverOptions().min_conductance,
                                  boundary)
    assert c.size == len(ref)
    flat = np.arange(v.size).reshape(shape)
    got = {}
    for k in range(c.size):
        a = tuple(int(i) for i in np.argwhere(flat == system.fa[k])[0])
        b = tuple(int(i) for i in np.argwhere(flat == system.fb[k])[0])
        got[(a, b)] = c[k]
    assert got.keys() == ref.keys()
    np.testing.assert_allclose([got[f] for f in ref], list(ref.values()), rtol=1e-12)


def test_auto_rule_hands_over_to_the_face_rule_when_the_cell_rule_stalls() -> None:
    # a headwind on the demo map at 128^2: the cell rule's residual wanders near 1e-2; "auto" hands over to the face
    # rule after AUTO_STALL_ITERATIONS updates without progress and converges (it took 48 updates with the 15-update
    # stall window)
    from drift_forecast.maps import DEMO_MAP_BOXES, occupancy_from_boxes

    grid = GridSpec.square((0.0, 0.0), 1000.0 / 128, (128, 128))
    ws = Workspace.from_occupancy(grid, occupancy_from_boxes(grid, DEMO_MAP_BOXES).data)
    drift = make_scenario("uniform:u=-6,v=-6", grid)
    sol = solve_potential(ws, drift, (60.0, 60.0), (940.0, 940.0))
    assert sol.converged and sol.options.face_rule == "face"
    assert sol.iterations < 30
    assert not _lower_neighbour_everywhere(sol.potential, ws.free & sol.reachable, sol.goal_index).any()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_monotone_envelope_is_the_smallest_log_lipschitz_majorant(seed: int) -> None:
    # against the definition, max_j (f_j - slope |k - j| step), by brute force
    from hpf_planner.solver import monotone_envelope

    rng = np.random.default_rng(seed)
    f = np.cumsum(rng.normal(scale=0.3, size=(3, 200)), axis=1)
    step, slope = 0.02, 1.7
    env = monotone_envelope(f, step, slope)
    k = np.arange(f.shape[1])
    brute = np.max(f[:, None, :] - slope * step * np.abs(k[:, None] - k[None, :]), axis=2)
    np.testing.assert_allclose(env, brute, atol=1e-12)
    assert np.all(env >= f - 1e-15)
    assert np.all(np.abs(np.diff(env, axis=1)) <= slope * step + 1e-12)
    smooth = 0.5 * slope * step * k  # already within the slope: unchanged
    np.testing.assert_allclose(monotone_envelope(smooth, step, slope), smooth, atol=1e-12)


#: Angle from the drift beyond which the paper utility's envelope is eq. 8 itself (the tangent point, + 1 degree).
_PAPER_TANGENT_DEG = {0.95: 56.0, 1.0: 62.0}


@pytest.mark.parametrize("utility", ["paper", "ground-speed"])
@pytest.mark.parametrize("weight", [0.5, 0.85, 0.95, 1.0])
def test_utility_is_its_monotone_envelope(walled: Workspace, utility: str, weight: float) -> None:
    # Fu(theta) as the solver evaluates it, at wind speeds between the table's rows (up to 1.33 va): never below the
    # utility, |d log Fu / d theta| below 2 (the flux Fu grad V is then strongly monotone; the table itself keeps
    # MONOTONE_LOG_SLOPE), and exactly the utility wherever nothing needs raising (the paper's default w = 0.85)
    from hpf_planner import solver as solver_mod

    va = 15.0
    drift = np.zeros((2, *walled.grid.shape))
    drift[0] = np.linspace(0.0, 20.0, drift[0].size).reshape(drift[0].shape)  # 0 .. 1.33 va
    opts = SolverOptions(utility=utility, drift_weight=weight, airspeed_mps=va)
    system = solver_mod._System(walled, (0, 0), (17, 23), opts, drift)
    theta = np.linspace(0.0, np.pi, 20001)
    cos = np.cos(theta)
    floor = opts.min_conductance
    raised = False
    for speed in (3.1, 9.87, 13.93, 14.99, 15.2, 17.77, 20.0):
        s = np.full_like(cos, speed)
        raw = np.maximum(system.raw_utility_of_cos(cos, s, weight), floor)
        fu = np.maximum(system.utility_of_cos(cos, s, weight), floor)
        assert np.all(fu >= raw)
        slope = np.abs(np.diff(np.log(fu))) / (theta[1] - theta[0])
        limit = 1.01 * solver_mod.MONOTONE_LOG_SLOPE if utility == "paper" else 1.9
        assert slope.max() <= limit, f"log-slope {slope.max():.3f} at {speed} m/s"
        raised |= bool(np.any(fu > 1.01 * raw))
        if utility == "paper" and weight in _PAPER_TANGENT_DEG:
            tail = theta > np.radians(_PAPER_TANGENT_DEG[weight])
            np.testing.assert_allclose(fu[tail], raw[tail], rtol=1e-9)
    if utility == "paper":
        assert raised == (weight > 0.862)
        if not raised:
            np.testing.assert_array_equal(fu, raw)  # eq. 8 itself, bit for bit
    else:
        assert raised  # above the airspeed the ground-speed utility drops to the floor: always raised


@pytest.mark.parametrize("spec", DRIFT_CASES)
def test_solver_converges_at_full_drift_weight(walled: Workspace, spec: str) -> None:
    # w = 1 (the paper's Fu) is not monotone; its monotone envelope converges, with the HPF guarantees
    drift = make_scenario(spec, walled.grid)
    sol = solve_potential(walled, drift, START, GOAL, SolverOptions(drift_weight=1.0))
    assert sol.converged and sol.residual <= SolverOptions().tolerance
    mask = walled.free & sol.reachable
    assert not _lower_neighbour_everywhere(sol.potential, mask, sol.goal_index).any()


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("red_black", [False, True])
def test_vcycle_matches_the_textbook_cycle_and_cg_converges(ndim: int, red_black: bool) -> None:
    # the V-cycle's residual shortcut (-U x after the forward sweep from zero) against the plain cycle with b - A x;
    # with red_black, the fine level's shortcuts too (the red half of the forward sweep a diagonal scaling, the
    # residual and the restriction over the red rows only)
    import pyamg

    from hpf_planner import solver as solver_mod

    shape = (60, 70) if ndim == 2 else (18, 16, 14)
    grid = GridSpec.square((0.0,) * ndim, 1.0, shape)
    occ = np.zeros(grid.shape, dtype=bool)
    occ[(slice(3 * shape[0] // 16, 13 * shape[0] // 16), slice(shape[1] // 2 - 1, shape[1] // 2 + 2))] = True
    ws = Workspace(grid, occ)
    rng = np.random.default_rng(5 + ndim)
    system = solver_mod._System(ws, (2,) * ndim, tuple(s - 3 for s in shape), SolverOptions(), None)
    A, b = system.assemble(rng.uniform(0.01, 1.0, system.fa.size))
    mg = solver_mod._Multigrid(A, max_coarse=50, n_red=system.n_red if red_black else 0)
    assert mg.levels >= 3
    assert mg.n_red == (system.n_red if red_black else 0)

    def textbook(rhs: np.ndarray, level: int = 0) -> np.ndarray:
        if level == mg.levels - 1:
            return np.asarray(mg._coarse.solve(rhs))
        Al = mg.A[level]
        x = np.zeros_like(rhs)
        pyamg.amg_core.gauss_seidel(Al.indptr, Al.indices, Al.data, x, rhs, 0, rhs.size, 1)
        x += mg.P[level] @ textbook(mg.R[level] @ (rhs - Al @ x), level + 1)
        pyamg.amg_core.gauss_seidel(Al.indptr, Al.indices, Al.data, x, rhs, rhs.size - 1, -1, -1)
        return x

    r = rng.normal(size=b.size)
    np.testing.assert_allclose(mg.vcycle(r), textbook(r), rtol=0, atol=1e-12 * np.abs(textbook(r)).max())
    # a new fine matrix (same pattern) and new coarse operators: the triangles follow
    A2, b2 = system.assemble(rng.uniform(0.01, 1.0, system.fa.size))
    mg.update(A2, galerkin=True)
    np.testing.assert_allclose(mg.vcycle(r), textbook(r), rtol=0, atol=1e-12 * np.abs(textbook(r)).max())
    x, steps = mg.pcg(b2, np.zeros_like(b2), 1e-10, 200)
    assert np.linalg.norm(b2 - A2 @ x) <= 1e-10 * np.linalg.norm(b2) and steps < 60
    if red_black:
        # a fine matrix of another pattern without the red-black split (the same operator, unknowns in flat order):
        # the cycle falls back to the general one, and stays the textbook cycle
        flat = np.argsort(system.unknown_flat)
        A3 = A2[flat][:, flat].tocsr()
        assert not solver_mod._red_black_split(A3, system.n_red)
        mg.update(A3, galerkin=False)
        assert mg.n_red == 0
        np.testing.assert_allclose(mg.vcycle(r), textbook(r), rtol=0, atol=1e-12 * np.abs(textbook(r)).max())


def test_standard_aggregates_are_pyamgs() -> None:
    # the aggregation kernels called directly give pyamg's standard aggregation of its symmetric strength graph,
    # on unit and on random conductances (weak couplings included)
    import pyamg
    import scipy.sparse as sp

    from hpf_planner import solver as solver_mod

    grid = GridSpec.square((0.0, 0.0), 1.0, (45, 52))
    occ = np.random.default_rng(2).random(grid.shape) < 0.1
    occ[0, 0] = occ[-1, -1] = False
    labels, _ = ndimage.label(~occ)
    occ |= labels != labels[0, 0]
    ws = Workspace(grid, occ)
    system = solver_mod._System(ws, (0, 0), (44, 51), SolverOptions(), None)
    rng = np.random.default_rng(3)
    for c in (np.ones(system.fa.size), rng.uniform(1e-4, 1.0, system.fa.size)):
        A, _ = system.assemble(c)
        strength = pyamg.strength.symmetric_strength_of_connection(A, theta=solver_mod.STRENGTH_THETA)
        agg = sp.csr_matrix(pyamg.aggregation.standard_aggregation(strength)[0])
        ref = np.full(A.shape[0], -1)
        ref[np.repeat(np.arange(A.shape[0]), np.diff(agg.indptr))] = agg.indices
        got = solver_mod._standard_aggregates(A)
        np.testing.assert_array_equal(got, ref)
        assert got.max() + 1 == agg.shape[1] < A.shape[0]


def test_galerkin_update_equals_the_triple_product_after_cancellations() -> None:
    # the hierarchy built on unit conductances (whose products hold exact cancellations, dropped by scipy), then
    # updated with random ones (no cancellations, more entries): every coarse operator is R A P, entry for entry
    from hpf_planner import solver as solver_mod

    grid = GridSpec.square((0.0, 0.0), 1.0, (48, 40))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[8:40, 18:21] = True
    ws = Workspace(grid, occ)
    system = solver_mod._System(ws, (1, 1), (46, 38), SolverOptions(), None)
    A1, _ = system.assemble(np.ones(system.fa.size))
    mg = solver_mod._Multigrid(A1, max_coarse=40)
    assert mg.levels >= 3
    rng = np.random.default_rng(11)
    for _ in range(3):
        A, b = system.assemble(rng.uniform(0.01, 1.0, system.fa.size))
        mg.update(A, galerkin=True)
        for k in range(mg.levels - 1):
            ref = (mg.R[k] @ (mg.A[k] @ mg.P[k])).tocsr()
            assert abs(mg.A[k + 1] - ref).max() <= 1e-14 * abs(ref).max()
        x, _ = mg.pcg(b, np.zeros_like(b), 1e-10, 200)
        assert np.linalg.norm(b - A @ x) <= 1e-10 * np.linalg.norm(b)
    with pytest.raises(ValueError, match="shapes"):  # the raw kernel is never called with mismatched factors
        mg._product(0, mg.A[1], mg.P[0])


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("boundary", ["neumann", "zero-utility"])
def test_assembly_is_the_sum_of_face_contributions(ndim: int, boundary: str) -> None:
    # A and b against an independent construction: A = sum over open faces of c (e_a - e_b)(e_a - e_b)^T on the
    # unknowns, b = sum over faces from an unknown to the start cell of c * 1 (V = 1 there, 0 at the goal)
    from hpf_planner import solver as solver_mod

    rng = np.random.default_rng(ndim * 10 + len(boundary))
    shape = (23, 19) if ndim == 2 else (9, 8, 7)
    occ = rng.random(shape) < 0.2
    start = (0,) * ndim
    occ[start] = False
    labels, _ = ndimage.label(~occ)  # the goal: the last free cell connected to the start
    goal = tuple(int(i) for i in np.argwhere(labels == labels[start])[-1])
    assert goal != start
    ws = Workspace(GridSpec.square((0.0,) * ndim, 1.0, shape), occ)
    system = solver_mod._System(ws, start, goal, SolverOptions(boundary=boundary), None)
    c = rng.uniform(0.01, 1.0, system.fa.size)
    A, b = system.assemble(c)
    for r in range(A.shape[0]):  # columns strictly increasing in every row
        assert np.all(np.diff(A.indices[A.indptr[r]:A.indptr[r + 1]]) > 0)
    cells = np.prod(shape)
    uid = np.full(cells, -1)
    uid[system.unknown_flat] = np.arange(system.n)
    dense = np.zeros((system.n, system.n))
    rhs = np.zeros(system.n)
    vdir = np.zeros(cells)
    vdir[np.ravel_multi_index(start, shape)] = 1.0
    for fa, fb, cf in zip(system.fa, system.fb, c):  # every face between two cells of the system
        ia, ib = uid[fa], uid[fb]
        for i, j, other in ((ia, ib, fb), (ib, ia, fa)):
            if i < 0:
                continue
            dense[i, i] += cf
            if j >= 0:
                dense[i, j] -= cf
            else:
                rhs[i] += cf * vdir[other]
    np.testing.assert_allclose(A.toarray(), dense, rtol=1e-13, atol=0)
    np.testing.assert_allclose(b, rhs, rtol=1e-13, atol=0)
    # red-black numbering: the first n_red unknowns have an even coordinate sum, the others an odd one, each part in
    # flat order, and no entry off the diagonal joins two unknowns of one colour
    parity = np.sum(np.unravel_index(system.unknown_flat, shape), axis=0) % 2
    assert np.all(parity[: system.n_red] == 0) and np.all(parity[system.n_red :] == 1)
    for part in (system.unknown_flat[: system.n_red], system.unknown_flat[system.n_red :]):
        assert np.all(np.diff(part) > 0)
    coo = A.tocoo()
    off = coo.row != coo.col
    assert np.all((coo.row[off] < system.n_red) != (coo.col[off] < system.n_red))


@pytest.mark.parametrize("ndim", [2, 3])
def test_gauss_seidel_sweep_on_the_fine_matrix_is_red_black(ndim: int) -> None:
    # the fine level's lexicographic sweep (pyamg's kernel, as the V-cycle runs it) equals a Jacobi update of all red
    # unknowns followed by one of all black unknowns, forward; black then red backward
    import pyamg

    from hpf_planner import solver as solver_mod

    rng = np.random.default_rng(40 + ndim)
    shape = (31, 26) if ndim == 2 else (11, 9, 8)
    occ = rng.random(shape) < 0.15
    start, goal = (0,) * ndim, tuple(s - 1 for s in shape)
    occ[start] = occ[goal] = False
    ws = Workspace(GridSpec.square((0.0,) * ndim, 1.0, shape), occ)
    system = solver_mod._System(ws, start, goal, SolverOptions(boundary="zero-utility"), None)
    A, _ = system.assemble(rng.uniform(0.01, 1.0, system.fa.size))
    d = A.diagonal()
    red = np.arange(system.n) < system.n_red
    x0, rhs = rng.normal(size=system.n), rng.normal(size=system.n)
    for step, order in ((1, (red, ~red)), (-1, (~red, red))):
        x = x0.copy()
        first, stop = (0, system.n) if step == 1 else (system.n - 1, -1)
        pyamg.amg_core.gauss_seidel(A.indptr, A.indices, A.data, x, rhs, first, stop, step)
        ref = x0.copy()
        for colour in order:
            ref[colour] += ((rhs - A @ ref) / d)[colour]
        np.testing.assert_allclose(x, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_anderson_survives_updates_that_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    # inner solves that stop at once (forcing 1) give f = 0 twice: a zero Anderson Gram matrix. The solve must not
    # raise; it ends without convergence, and its V (the exact solve for the best iterate's conductance) still has
    # no local minima
    from hpf_planner.solver import loop as solver_mod

    monkeypatch.setattr(solver_mod, "INNER_FORCING", 1.0)
    ws = Workspace(GridSpec.square((0.0, 0.0), 1.0, (30, 30)), np.zeros((30, 30), dtype=bool))
    drift = make_scenario("uniform:u=0.5,v=0.2", ws.grid)
    sol = solve_potential(ws, drift, (3.5, 3.5), (26.5, 26.5), SolverOptions(face_rule="cell-harmonic"))
    assert not sol.converged and sol.status in ("stalled", "max-iterations")
    assert not _lower_neighbour_everywhere(sol.potential, ws.free, sol.goal_index).any()
