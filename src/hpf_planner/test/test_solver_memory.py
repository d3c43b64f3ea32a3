"""The solver's memory-lean paths give the results of the plain ones, and its memory per cell stays bounded.

- A and b assembled into a matrix already in use equal a fresh assembly; a hierarchy whose fine matrix was
  overwritten that way is refreshed before it solves;
- the Galerkin product of a large fine level, block of coarse rows by block without R = P^T or A P held whole,
  is the single product entry for entry (the whole hierarchy and its PCG iterates are the same);
- Anderson mixing with float32 histories follows the float64 one;
- the traced peak of a drift-aware solve per cell (deterministic: allocations, not timings).
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_planner.solver import SolverOptions, solve_potential
from hpf_planner.solver import multigrid as mg_mod
from hpf_planner.solver.anderson import Anderson
from hpf_planner.solver.multigrid import Multigrid, MultigridSolves
from hpf_planner.solver.system import FiniteVolumeSystem


def _system(ndim: int, seed: int, boundary: str = "neumann") -> FiniteVolumeSystem:
    rng = np.random.default_rng(seed)
    shape = (47, 41) if ndim == 2 else (13, 11, 9)
    occ = rng.random(shape) < 0.12
    start, goal = (1,) * ndim, tuple(s - 2 for s in shape)
    occ[start] = occ[goal] = False
    occ[tuple(slice(0, 3) for _ in shape)] = False
    occ[tuple(slice(s - 3, s) for s in shape)] = False
    ws = Workspace(GridSpec.square((0.0,) * ndim, 1.0, shape), occ)
    if boundary == "neumann":  # the goal's component only; the start must be in it
        from scipy import ndimage

        labels, _ = ndimage.label(~occ)
        occ |= labels != labels[goal]
        ws = Workspace(ws.grid, occ)
    return FiniteVolumeSystem(ws, start, goal, SolverOptions(boundary=boundary), None)


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("boundary", ["neumann", "zero-utility"])
def test_assembly_into_a_used_matrix_equals_a_fresh_one(ndim: int, boundary: str) -> None:
    system = _system(ndim, 3 + ndim, boundary)
    rng = np.random.default_rng(ndim)
    A, _ = system.assemble(rng.uniform(0.01, 1.0, system.n_faces))
    c = rng.uniform(0.01, 1.0, system.n_faces)
    fresh, b_fresh = system.assemble(c)
    again, b_again = system.assemble(c, out=A)
    assert again is A
    np.testing.assert_array_equal(again.data, fresh.data)
    np.testing.assert_array_equal(again.indices, fresh.indices)
    np.testing.assert_array_equal(b_again, b_fresh)
    # the pattern every A(c) shares is read-only (the multigrid keys its product counts by its identity)
    with pytest.raises(ValueError):
        A.indices[0] = 0


def test_a_hierarchy_whose_fine_matrix_was_overwritten_is_refreshed_before_it_solves() -> None:
    system = _system(2, 7)
    rng = np.random.default_rng(8)
    c0 = rng.uniform(0.01, 1.0, system.n_faces)
    A0, _ = system.assemble(c0)
    inner = MultigridSolves(A0, c0, system.n_red)
    c1 = rng.uniform(0.01, 1.0, system.n_faces)
    A1, b1 = system.assemble(c1, out=inner.spare_matrix())  # A0's data now holds A(c1)
    assert A1 is A0
    x = inner.solve(A1, b1, np.full(system.n, 0.5), 1e-10, 200)
    assert np.linalg.norm(b1 - A1 @ x) <= 1e-10 * np.linalg.norm(b1)
    ref = MultigridSolves(system.assemble(c0)[0], c0, system.n_red)
    np.testing.assert_array_equal(x, ref.solve(system.assemble(c1)[0], b1, np.full(system.n, 0.5), 1e-10, 200))


@pytest.mark.parametrize("red_black", [False, True])
def test_the_blocked_galerkin_product_is_the_single_product_entry_for_entry(
    monkeypatch: pytest.MonkeyPatch, red_black: bool
) -> None:
    # built on unit conductances (exact cancellations, dropped by scipy), then updated with random ones (more
    # entries): every coarse operator, the V-cycle and the PCG iterates equal those of the single product
    system = _system(2, 11)
    A1, _ = system.assemble(np.ones(system.n_faces))
    n_red = system.n_red if red_black else 0
    single = Multigrid(A1, max_coarse=40, n_red=n_red)
    monkeypatch.setattr(mg_mod, "GALERKIN_BLOCK_ROWS", 200)
    monkeypatch.setattr(mg_mod, "GALERKIN_BLOCKS", 5)
    blocked = Multigrid(system.assemble(np.ones(system.n_faces))[0], max_coarse=40, n_red=n_red)
    assert blocked._R[0] is None and single._R[0] is not None  # no restriction kept for the blocked level
    rng = np.random.default_rng(12)
    for _ in range(3):
        A, b = system.assemble(rng.uniform(0.01, 1.0, system.n_faces))
        single.update(A, galerkin=True)
        blocked.update(A, galerkin=True)
        assert blocked.levels == single.levels >= 3
        for k in range(1, single.levels):
            np.testing.assert_array_equal(blocked.A[k].indptr, single.A[k].indptr)
            np.testing.assert_array_equal(blocked.A[k].indices, single.A[k].indices)
            np.testing.assert_array_equal(blocked.A[k].data, single.A[k].data)
        r = rng.normal(size=b.size)
        np.testing.assert_array_equal(blocked.vcycle(r), single.vcycle(r))
        x_b, steps_b = blocked.pcg(b, np.zeros_like(b), 1e-10, 200)
        x_s, steps_s = single.pcg(b, np.zeros_like(b), 1e-10, 200)
        assert steps_b == steps_s
        np.testing.assert_array_equal(x_b, x_s)
    ref = (blocked.R[0] @ (A @ blocked.P[0])).tocsr()  # R on demand for the blocked level
    assert abs(blocked.A[1] - ref).max() <= 1e-14 * abs(ref).max()


def test_float32_anderson_histories_follow_the_float64_ones() -> None:
    # a linear contraction (spread spectrum, rate 0.9): the float32 histories change the iterates by rounding only
    rng = np.random.default_rng(4)
    n = 60
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    m = q @ np.diag(np.linspace(-0.9, 0.9, n)) @ q.T
    fixed = rng.uniform(0.2, 0.8, n)
    c = fixed - m @ fixed
    iterates = {}
    for dtype in (np.float32, np.float64):
        acc = Anderson(5, n, history_dtype=dtype)
        x = np.full(n, 0.5)
        for _ in range(60):
            x = acc.step(x, m @ x + c)
        iterates[dtype] = x
    e64 = float(np.linalg.norm(iterates[np.float64] - fixed))
    e32 = float(np.linalg.norm(iterates[np.float32] - fixed))
    assert e64 < 1e-5 and e32 < 1.5 * e64 + 1e-9  # measured 3.3e-7 both (plain Picard: 0.9^60 = 2e-3 of the error)


def test_the_drift_aware_solve_holds_at_most_450_bytes_per_cell() -> None:
    # traced allocations (numpy, scipy; not the interpreter) of one default solve on an open 256^2 map with a
    # double gyre, the drift template included: measured 417 (the solver before its memory work: 849)
    n = 256
    grid = GridSpec.square((0.0, 0.0), 5.0, (n, n))
    ws = Workspace.empty(grid)
    tracemalloc.start()
    try:
        drift = make_scenario("double-gyre", grid)
        sol = solve_potential(ws, drift, (80.0, 80.0), (1200.0, 1200.0))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert sol.converged
    assert peak / (n * n) <= 450, f"{peak / (n * n):.0f} bytes per cell"
