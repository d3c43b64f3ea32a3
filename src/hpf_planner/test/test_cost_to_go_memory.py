"""The cost-to-go stage's memory cuts change no number: int32 indices, blocks, the CSR system solved as it is."""

from __future__ import annotations

import hpf_planner.cost_to_go as ctg_mod
import numpy as np
import pytest
import scipy.sparse as sp
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_planner.cost_to_go import cost_to_go
from scipy.sparse.linalg import spsolve_triangular


def _curved_policy():
    """A solved drift-aware policy round a block (curved field lines: stepped, one-step and one-ring rows)."""
    from drift_forecast.scenarios import make_scenario
    from hpf_planner.navigation import guidance_field
    from hpf_planner.solver import SolverOptions, solve_potential

    grid = GridSpec.square((0.0, 0.0), 1.0, (72, 80))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[28:44, 30:46] = True
    occ[10, 5:25] = True  # a thin wall: one-ring and fallback rows
    ws = Workspace(grid, occ)
    start, goal = np.array([6.5, 4.5]), np.array([74.5, 66.5])
    drift = make_scenario("vortex:direction=ccw,strength=6", grid, valid_from_s=0.0)
    sol = solve_potential(ws, drift, start, goal, SolverOptions())
    return ws, guidance_field(ws, sol), drift, goal


def _reference_solve(system: sp.csr_matrix, b: np.ndarray) -> np.ndarray:
    """The former solve: int64 indices, the lower triangle converted to CSC, SuperLU's forward solve."""
    lower = sp.csc_matrix(system.astype(np.float64).tocsc())
    lower.indices = lower.indices.astype(np.int64)
    lower.indptr = lower.indptr.astype(np.int64)
    sol = spsolve_triangular(lower, b.copy(), lower=True, unit_diagonal=True)
    return np.asarray(sol).reshape(b.shape)


FIELDS = ("cost", "length_m", "time_s", "reachable")


@pytest.fixture(scope="module")
def policy():
    return _curved_policy()


def test_indices_are_int32(policy) -> None:
    ws, field, _, _ = policy
    order, rank = ctg_mod._sweep_order(ws.free.ravel(), field.potential.ravel())
    assert order.dtype == np.int32 and rank.dtype == np.int32
    assert np.array_equal(rank[order], np.arange(order.size))
    assert np.all(rank[~ws.free.ravel()] == -1)


@pytest.mark.parametrize("block", [7, 97, 1 << 17], ids=["7 cells", "97 cells", "default"])
def test_blocks_give_identical_cost_to_go(monkeypatch, policy, block: int) -> None:
    """The characteristics and one-ring rows in blocks of any size: bit-identical U, length, time."""
    ws, field, drift, goal = policy
    whole = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    monkeypatch.setattr(ctg_mod, "BLOCK_CELLS", block)
    blocked = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    for name in FIELDS:
        assert np.array_equal(getattr(whole, name), getattr(blocked, name)), name
    assert whole.fallback_cells == blocked.fallback_cells


@pytest.mark.parametrize("substeps", [0, 6])
def test_transposed_csr_solve_matches_the_csc_forward_solve(monkeypatch, policy, substeps: int) -> None:
    """The int32 CSR system solved as the CSC of its transpose equals the former int64 CSC forward solve to 1e-12
    (relative), with the same reachable cells; the stagnation mass column included."""
    ws, field, drift, goal = policy
    got = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0, substeps=substeps)
    systems: list[tuple[int, int]] = []

    def reference(system: sp.csr_matrix, b: list[np.ndarray]) -> list[np.ndarray]:
        systems.append((system.indices.dtype.itemsize, system.nnz))
        sol = _reference_solve(system, np.stack(b, axis=1))
        return [sol[:, j] for j in range(sol.shape[1])]

    monkeypatch.setattr(ctg_mod, "_solve", reference)
    ref = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0, substeps=substeps)
    assert systems and systems[0][0] == 4  # int32 column indices
    assert np.array_equal(got.reachable, ref.reachable)
    ok = got.reachable
    assert ok.sum() > 0.8 * ws.free.sum()
    for name in ("cost", "length_m", "time_s"):
        a, b = getattr(got, name)[ok], getattr(ref, name)[ok]
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=name)
        assert np.all(np.isinf(getattr(got, name)[~ok]))


def test_system_rows_in_sweep_order() -> None:
    """``_system``: a mover's row holds -weights at its corners' ranks (an unused corner on the diagonal, zero),
    the unit diagonal; a target row the diagonal alone."""
    rank = np.array([2, 0, 1, -1], dtype=np.int32)  # cell 3 blocked; sweep: cell 1, cell 2, cell 0
    own = np.array([2, 1], dtype=np.int32)  # movers: cell 0 (rank 2), cell 2 (rank 1); cell 1 is the target
    cidx = np.array([[1, 2], [1, 0]], dtype=np.int32)
    cw = np.array([[0.25, 0.75], [1.0, 0.0]])
    a = ctg_mod._system(3, own, rank, cidx, cw)
    assert a.indices.dtype == np.int32 and a.indptr.dtype == np.int32
    dense = a.toarray()
    np.testing.assert_array_equal(dense, [[1.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [-0.25, -0.75, 1.0]])
    b = ctg_mod._right_hand_sides(3, own, np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([False, True]))
    assert all(col.flags.c_contiguous for col in b)
    b = np.stack(b, axis=1)
    np.testing.assert_array_equal(b, [[0.0, 0.0, 0.0], [3.0, 4.0, 1.0], [1.0, 2.0, 0.0]])
    x = np.stack(ctg_mod._solve(a.copy(), [b[:, j].copy() for j in range(3)]), axis=1)
    np.testing.assert_allclose(dense @ x, b, rtol=0, atol=1e-15)
