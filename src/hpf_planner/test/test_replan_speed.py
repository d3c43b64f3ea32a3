"""Issue 23's re-plan speed-ups change no plan: each faster piece against the computation it replaced.

- the cost-to-go system solved by forward substitution (pyamg's Gauss-Seidel sweep) against SuperLU's triangular
  solve, and the stencil corners written as ranks against the flat cells mapped by ``rank``;
- the one-step characteristics computed in place over every row of a block against the candidates alone
  (the rows they do not select are rewritten);
- the streamline tracer's compacted state: paths traced in one batch against each traced alone;
- ``metrics.chord_costs`` against ``segment_costs`` of the interleaved points, to the bit.
"""

from __future__ import annotations

import hpf_planner.cost_to_go as ctg_mod
import numpy as np
import pytest
import scipy.sparse as sp
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_planner.cost_to_go import cost_to_go
from hpf_planner.metrics import chord_costs, segment_costs
from hpf_planner.streamline import trace_paths
from scipy.sparse.linalg import spsolve_triangular

FIELDS = ("cost", "length_m", "time_s", "reachable")


@pytest.fixture(scope="module")
def policy():
    """A drift-aware policy round a block and a thin wall (one-step, stepped, one-ring and fallback rows)."""
    from drift_forecast.scenarios import make_scenario
    from hpf_planner.navigation import guidance_field
    from hpf_planner.solver import SolverOptions, solve_potential

    grid = GridSpec.square((0.0, 0.0), 1.0, (64, 72))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[24:40, 28:42] = True
    occ[9, 4:22] = True
    ws = Workspace(grid, occ)
    start, goal = np.array([5.5, 3.5]), np.array([66.5, 58.5])
    drift = make_scenario("vortex:direction=ccw,strength=6", grid, valid_from_s=0.0)
    sol = solve_potential(ws, drift, start, goal, SolverOptions())
    return ws, guidance_field(ws, sol), drift, start, goal


def test_forward_substitution_equals_superlu(monkeypatch, policy) -> None:
    """The Gauss-Seidel forward sweep solves ``(I - P) U = c`` as SuperLU does, to a few units in the last place."""
    ws, field, drift, _, goal = policy
    got = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    seen = []

    def superlu(system: sp.csr_matrix, b: list[np.ndarray]) -> list[np.ndarray]:
        seen.append(system.nnz)
        sol = spsolve_triangular(system, np.stack(b, axis=1), lower=True, unit_diagonal=True)
        sol = np.asarray(sol).reshape(-1, len(b))
        return [sol[:, j] for j in range(len(b))]

    monkeypatch.setattr(ctg_mod, "_solve", superlu)
    ref = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    assert seen
    assert np.array_equal(got.reachable, ref.reachable)
    for name in ("cost", "length_m", "time_s"):
        a, b = getattr(got, name), getattr(ref, name)
        assert np.array_equal(np.isfinite(a), np.isfinite(b)), name
        ok = np.isfinite(a)
        np.testing.assert_allclose(a[ok], b[ok], rtol=1e-14, atol=0, err_msg=name)


def test_ranked_stencil_system_equals_the_flat_one() -> None:
    """``_system(ranked=True)`` on corner ranks builds the CSR that the flat corner cells mapped by rank build."""
    rng = np.random.default_rng(5)
    n_all, k = 40, 4
    free = rng.random(n_all) > 0.2
    order = rng.permutation(np.flatnonzero(free)).astype(np.int32)
    rank = np.full(n_all, -1, dtype=np.int32)
    rank[order] = np.arange(order.size, dtype=np.int32)
    movers = np.sort(order[3:])  # the three lowest are the targets
    own = rank[movers]
    cidx = rng.integers(0, n_all, (movers.size, k)).astype(np.int32)
    cw = np.where(rng.random((movers.size, k)) < 0.3, 0.0, rng.random((movers.size, k)))
    cw[rank[cidx] < 0] = 0.0
    flat = ctg_mod._system(order.size, own, rank, cidx, cw)
    ranked = ctg_mod._system(order.size, own, rank, rank[cidx], cw, ranked=True)
    for a, b in ((flat.indptr, ranked.indptr), (flat.indices, ranked.indices), (flat.data, ranked.data)):
        assert np.array_equal(a, b)


def test_in_place_one_step_rows_equal_the_candidates_alone(monkeypatch, policy) -> None:
    """Blocks of any size (rows computed in place, unselected rows rewritten): the same system to the bit."""
    ws, field, drift, _, goal = policy
    captured = []
    real = ctg_mod._system_of  # (what cost_to_go builds its system with)

    def keep(*args, **kwargs):
        system = real(*args, **kwargs)
        captured.append((system.indptr.copy(), system.indices.copy(), system.data.copy()))
        return system

    monkeypatch.setattr(ctg_mod, "_system_of", keep)
    whole = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    monkeypatch.setattr(ctg_mod, "BLOCK_CELLS", 13)
    blocked = cost_to_go(ws, field, drift, goal, airspeed_mps=15.0)
    assert len(captured) == 2
    for a, b in zip(*captured):
        assert np.array_equal(a, b)
    for name in FIELDS:
        assert np.array_equal(getattr(whole, name), getattr(blocked, name)), name


def test_paths_traced_together_equal_paths_traced_alone(policy) -> None:
    """The tracer's compacted state (paths leave it as they arrive, collide, stall): batch == one by one."""
    ws, field, _, _, goal = policy
    rng = np.random.default_rng(11)
    free = np.argwhere(ws.free)
    pick = free[rng.choice(len(free), size=36, replace=False)]
    starts = np.asarray(ws.grid.origin) + (pick[:, ::-1] + rng.random((36, 2))) * ws.resolution_m
    # in the block, off the map, in the wall; under the wall (the obstacle guard moves these)
    starts = np.vstack([starts, [[31.0, 30.0], [-5.0, 2.0], [10.2, 9.6], [4.5, 8.5], [6.5, 8.5], [7.5, 13.5]]])
    together = trace_paths(field, ws, starts, goal)
    statuses = set()
    for p, res in zip(starts, together):
        alone = trace_paths(field, ws, p[None], goal)[0]
        assert np.array_equal(res.points, alone.points)
        assert (res.reached, res.status, res.steps, res.guard_moves) == (
            alone.reached, alone.status, alone.steps, alone.guard_moves)
        statuses.add(res.status)
    assert {"reached", "collision"} <= statuses
    assert sum(r.guard_moves for r in together) > 0


def test_chord_costs_equal_segment_costs_of_interleaved_points() -> None:
    from drift_forecast.scenarios import make_scenario

    grid = GridSpec.square((0.0, 0.0), 5.0, (40, 40))
    drift = make_scenario("double-gyre", grid, valid_from_s=0.0)
    rng = np.random.default_rng(2)
    a = rng.uniform(0.0, 200.0, (257, 2))
    b = a + rng.normal(0.0, 3.0, a.shape)
    b[::17] = a[::17]  # zero-length chords
    pts = np.empty((2 * a.shape[0], 2))
    pts[0::2], pts[1::2] = a, b
    assert np.array_equal(chord_costs(a, b, drift), segment_costs(pts, drift)[0::2])
    assert np.array_equal(chord_costs(a, b, None), segment_costs(pts, None)[0::2])
