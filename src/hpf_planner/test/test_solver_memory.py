"""The solver's memory-lean paths give the results of the plain ones, and its memory per cell stays bounded.

- A and b assembled into a matrix already in use equal a fresh assembly; a hierarchy whose fine matrix was
  overwritten that way is refreshed before it solves;
- the Galerkin product of a large fine level, block of coarse rows by block without R = P^T or A P held whole,
  is the single product entry for entry (the whole hierarchy and its PCG iterates are the same);
- Anderson mixing with float32 histories follows the float64 one;
- the lean forms are the plain ones, bit for bit: A's data without the gather's [-c, diagonal] array, a block's rows
  of R = P^T from P's columns, the conductances of the unknowns without the grid V held (and the unit drift computed
  block by block), PCG without b (and its preconditioned residual in A p's vector), the red-black check without a
  row index per entry; the coarse operators keep their patterns across Galerkin updates (no private copies);
- the traced peak of a drift-aware solve per cell (deterministic: allocations, not timings).
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
import scipy.sparse as sp
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_planner.solver import SolverOptions, solve_potential
from hpf_planner.solver import multigrid as mg_mod
from hpf_planner.solver import system as system_mod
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


def _entry_faces(system: FiniteVolumeSystem, A: sp.csr_matrix) -> np.ndarray:
    """The face of every CSR entry of A from the face end cells (n_faces + row: a diagonal entry)."""
    rows = np.repeat(np.arange(system.n), np.diff(A.indptr))
    p, q = system.unknown_flat[rows], system.unknown_flat[A.indices]
    cells = int(np.prod(system.shape))
    keys = system.fa.astype(np.int64) * cells + system.fb
    order = np.argsort(keys)
    entry = np.minimum(p, q).astype(np.int64) * cells + np.maximum(p, q)
    faces = order[np.clip(np.searchsorted(keys, entry, sorter=order), 0, keys.size - 1)]
    return np.where(rows == A.indices, system.n_faces + rows, faces)


def test_assembly_equals_the_gather_from_the_negated_conductances_and_the_diagonal() -> None:
    # A's data was ext[src] for ext = [-c, diagonal]; now -c[src] (src decoded from its int8 steps) and the diagonal
    # written at its place in each row
    for ndim in (2, 3):
        for boundary in ("neumann", "zero-utility"):
            system = _system(ndim, 20 + ndim, boundary)
            c = np.random.default_rng(ndim).uniform(0.01, 1.0, system.n_faces)
            A, _ = system.assemble(c)
            ext = np.empty(system.n_faces + system.n)
            np.negative(c, out=ext[: system.n_faces])
            system._diagonal(c, ext[system.n_faces :])
            faces = _entry_faces(system, A)
            np.testing.assert_array_equal(A.data, ext[faces])
            off = faces < system.n_faces  # the decoded faces are those of the off-diagonal entries
            np.testing.assert_array_equal(system._src[off], faces[off])


@pytest.mark.parametrize("width", [5, 7])
def test_the_int8_steps_of_the_entry_faces_decode_to_the_faces(monkeypatch: pytest.MonkeyPatch, width: int) -> None:
    # random walks with steps of every size (int8 and beyond), diagonal entries (>= n_faces) anywhere, sizes that
    # are no multiple of the width, blocks of a few rows: every face comes back, a diagonal entry's is a face
    rng = np.random.default_rng(width)
    for block in (1 << 18, 3 * width, 1):
        monkeypatch.setattr(system_mod, "GATHER_BLOCK", block)
        for size in (0, 1, width, 10 * width + 3, 1001):
            n_faces = 5000
            walk = np.cumsum(rng.choice([0, 1, 2, -1, 127, -128, 128, -129, 4000], size=size)) % n_faces
            src = np.where(rng.random(size) < 0.2, n_faces + rng.integers(0, 50, size), walk).astype(np.int32)
            code = system_mod._encode_sources(src, n_faces, width)
            assert code.steps.dtype == np.int8 and code.steps.size % width == 0
            decoded = np.concatenate([np.zeros(0, np.int32)]
                                     + [b.copy() for _, b in system_mod._decode_sources(code, size)])
            assert decoded.dtype == np.int32 and decoded.size == size
            face = src < n_faces
            np.testing.assert_array_equal(decoded[face], src[face])
            assert np.all((decoded >= 0) & (decoded < n_faces))


def test_restriction_rows_from_the_prolongators_columns_are_those_of_its_transpose() -> None:
    system = _system(2, 5)
    mg = Multigrid(system.assemble(np.ones(system.n_faces))[0], max_coarse=40)
    for P in mg.P:
        R = P.T.tocsr()
        nc = P.shape[1]
        for lo, hi in ((0, nc), (0, 1), (nc // 3, 2 * nc // 3 + 1), (nc - 1, nc)):
            rows = mg_mod._restriction_rows(P, lo, hi)
            ref = R[lo:hi]
            np.testing.assert_array_equal(rows.indptr, ref.indptr)
            np.testing.assert_array_equal(rows.indices, ref.indices)
            np.testing.assert_array_equal(rows.data, ref.data)


def test_galerkin_updates_keep_the_coarse_patterns_and_no_private_copies() -> None:
    # a coarse operator of an unchanged pattern is put on the arrays of the one it replaces (read-only), so the
    # product counts are recognised by identity: every index array the hierarchy caches is a shared read-only one
    system = _system(2, 9)
    rng = np.random.default_rng(10)
    mg = Multigrid(system.assemble(rng.uniform(0.5, 1.0, system.n_faces))[0], max_coarse=40, n_red=system.n_red)
    mg.update(system.assemble(rng.uniform(0.5, 1.0, system.n_faces))[0], galerkin=True)
    before = [(M.indptr, M.indices) for M in mg.A[1:]]
    for _ in range(2):
        mg.update(system.assemble(rng.uniform(0.5, 1.0, system.n_faces))[0], galerkin=True)
    for M, (indptr, indices) in zip(mg.A[1:], before):  # the same memory (scipy may wrap it in new views)
        assert M.indptr.ctypes.data == indptr.ctypes.data and M.indices.ctypes.data == indices.ctypes.data
        assert mg_mod._frozen(M.indptr, M.indices)
    for _, arrays in mg._product_nnz.values():
        assert all(mg_mod._frozen(x) for x in arrays)


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("rule", ["cell-harmonic", "face"])
@pytest.mark.parametrize("utility", ["paper", "ground-speed"])
def test_conductances_of_the_unknowns_are_those_of_the_grid_potential(
    monkeypatch: pytest.MonkeyPatch, ndim: int, rule: str, utility: str
) -> None:
    shape = (40, 37) if ndim == 2 else (9, 11, 13)
    rng = np.random.default_rng(ndim)
    occ = rng.random(shape) < 0.1
    start, goal = (1,) * ndim, tuple(s - 2 for s in shape)
    occ[start] = occ[goal] = False
    ws = Workspace(GridSpec.square((0.0,) * ndim, 1.0, shape), occ)
    drift = rng.normal(0.0, 5.0, (ndim, *shape))
    drift[:, :3] = 0.0  # calm cells: the unit drift is 0 there
    options = SolverOptions(face_rule=rule, utility=utility, boundary="zero-utility")
    system = FiniteVolumeSystem(ws, start, goal, options, drift)
    speed = np.sqrt(np.sum(drift * drift, axis=0))
    ok = speed > 1e-12 * speed.max()
    unit = np.where(ok, drift / np.where(ok, speed, 1.0), 0.0)  # the array the system held before
    np.testing.assert_array_equal(system.unit_drift, unit)
    x = rng.uniform(0.0, 1.0, system.n)
    g = system.gradient(system.full(x))
    for block in (1 << 15, 7):  # the dot product block by block of rows is the whole einsum's
        monkeypatch.setattr(system_mod, "UNIT_DRIFT_BLOCK", block)
        gnorm, dot = system._norm_and_dot(g)
        np.testing.assert_array_equal(dot, np.einsum("i...,i...->...", g, unit))
        np.testing.assert_array_equal(gnorm, np.sqrt(np.einsum("i...,i...->...", g, g)))
    for weight in (0.0, 0.5, 0.95):
        np.testing.assert_array_equal(system.conductance_of(x, weight), system.conductance(system.full(x), weight))


def test_pcg_without_b_and_with_one_vector_for_z_and_Ap_is_the_plain_pcg() -> None:
    system = _system(2, 13)
    rng = np.random.default_rng(14)
    A, b = system.assemble(rng.uniform(0.01, 1.0, system.n_faces))
    mg = Multigrid(A, max_coarse=40, n_red=system.n_red)
    r = rng.normal(size=b.size)
    out = np.full(b.size, np.nan)
    z = mg.vcycle(r, out=out)
    assert z is out
    np.testing.assert_array_equal(z, mg.vcycle(r))
    x0 = rng.uniform(0.0, 1.0, b.size)
    x, steps = mg.pcg(b, x0, 1e-10, 200)
    x_r, steps_r = mg.pcg(None, x0, 1e-10, 200, r0=b - A @ x0, b_norm=float(np.linalg.norm(b)))
    assert steps_r == steps > 3
    np.testing.assert_array_equal(x_r, x)
    with pytest.raises(ValueError):
        mg.pcg(None, x0, 1e-10, 200)


def _red_black_split_per_entry(A: sp.csr_matrix, n_red: int) -> bool:
    """The red-black check as it was written first: a row index for every entry."""
    n = A.shape[0]
    if not 0 < n_red < n:
        return False
    counts = np.diff(A.indptr)
    if np.any(counts == 0):
        return False
    rows = np.repeat(np.arange(n), counts)
    diag = A.indices == rows
    first = A.indptr[:-1]
    red = rows < n_red
    return bool(np.all(diag[first[:n_red]]) and np.all(A.data[first[:n_red]] != 0.0)
                and np.all(diag[red] | (A.indices[red] >= n_red)) and np.all(diag[~red] | (A.indices[~red] < n_red)))


def test_the_red_black_check_agrees_with_the_per_entry_one() -> None:
    rng = np.random.default_rng(15)
    found = 0
    for _ in range(1500):
        n = int(rng.integers(2, 12))
        n_red = int(rng.integers(0, n + 1))
        cols: list[list[int]] = []
        for i in range(n):  # rows near the red-black form, then perturbed
            other = np.arange(n_red, n) if i < n_red else np.arange(0, n_red)
            row = sorted(rng.choice(other, size=min(other.size, int(rng.integers(0, 3))), replace=False).tolist())
            row = [i, *row] if i < n_red else [*row, i]
            if rng.random() < 0.15:
                row = sorted(set(row) | {int(rng.integers(0, n))})
            if rng.random() < 0.1:
                row = row[::-1]
            cols.append([] if rng.random() < 0.04 else row)
        indptr = np.zeros(n + 1, dtype=np.int32)
        np.cumsum([len(c) for c in cols], out=indptr[1:])
        indices = np.asarray([j for c in cols for j in c], dtype=np.int32)
        data = rng.normal(size=indices.size)
        if rng.random() < 0.1 and data.size:
            data[0] = 0.0
        A = sp.csr_matrix((data, indices, indptr), shape=(n, n))
        expected = _red_black_split_per_entry(A, n_red)
        assert mg_mod.red_black_split(A, n_red) == expected
        found += expected
    assert 100 < found < 1400  # both outcomes covered
    system = _system(2, 16)  # and the solver's own matrix
    assert mg_mod.red_black_split(system.assemble(np.ones(system.n_faces))[0], system.n_red)


@pytest.mark.parametrize(("n", "face_rule", "bound"), [(256, "auto", 370), (256, "face", 414), (320, "auto", 290),
                                                       (320, "face", 350)])
def test_the_drift_aware_solve_holds_at_most_its_bytes_per_cell(n: int, face_rule: str, bound: int) -> None:
    # traced allocations (numpy, scipy; not the interpreter) of one solve on an open n^2 map with a double gyre,
    # the drift template included. Measured at 256^2 (below 2^16 unknowns: the index maps kept as they are, which
    # is faster there): the default (cell rule) 367 (345 with the maps as int8 steps, 372 before them, 417 before
    # issue 23's second memory pass: no whole R = P^T, no old and new
    # coarse operators together, no held unit drift, b, residual or conductances during a Galerkin update, PCG in
    # four vectors, Fu's temporaries in place; 849 before the first); the face rule 411 (390, 416, 516). At 320^2,
    # the fine matrix in the red-black form (from 2^16 unknowns): 273 and 329 (313 and 388 before).
    grid = GridSpec.square((0.0, 0.0), 5.0, (n, n))
    ws = Workspace.empty(grid)
    tracemalloc.start()
    try:
        drift = make_scenario("double-gyre", grid)
        sol = solve_potential(ws, drift, (80.0, 80.0), (1200.0, 1200.0), SolverOptions(face_rule=face_rule))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert sol.converged
    assert peak / (n * n) <= bound, f"{peak / (n * n):.0f} bytes per cell"


def _red_black_system(monkeypatch: pytest.MonkeyPatch, ndim: int, seed: int, boundary: str) -> FiniteVolumeSystem:
    """A small system assembled in the red-black form (as a large one is)."""
    monkeypatch.setattr(system_mod, "RED_BLACK_ROWS", 0)
    return _system(ndim, seed, boundary)


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("boundary", ["neumann", "zero-utility"])
def test_the_red_black_form_is_the_whole_csr_bit_for_bit(
    monkeypatch: pytest.MonkeyPatch, ndim: int, boundary: str
) -> None:
    # a large system holds A without its black rows (RedBlackMatrix): the whole CSR made from it, its rows, its
    # products and the form made from the whole CSR are those of the plain assembly
    plain = _system(ndim, 30 + ndim, boundary)
    lean = _red_black_system(monkeypatch, ndim, 30 + ndim, boundary)
    assert plain.red_black_pattern is None and lean.pattern is None and lean.red_black_pattern is not None
    rng = np.random.default_rng(ndim)
    c = rng.uniform(0.01, 1.0, plain.n_faces)
    A, b = plain.assemble(c)
    whole, b_lean = lean.assemble(c)  # no ``out``: the whole CSR, offering the red-black form
    for name in ("indptr", "indices", "data"):
        np.testing.assert_array_equal(getattr(whole, name), getattr(A, name))
        assert getattr(whole, name).dtype == getattr(A, name).dtype
    np.testing.assert_array_equal(b_lean, b)
    form = mg_mod.RedBlackMatrix.from_csr(whole, lean.n_red, *whole.red_black_pattern)
    spare = form.blank()
    again, _ = lean.assemble(c, out=spare)  # into a red-black matrix of the system: in place
    assert again is spare
    for M in (form, again):
        np.testing.assert_array_equal(M.diag, A.diagonal())
        np.testing.assert_array_equal(M.tocsr().data, A.data)
        x = rng.normal(size=A.shape[0])
        np.testing.assert_array_equal(M @ x, A @ x)
        rows = np.sort(rng.choice(A.shape[0], size=A.shape[0] // 3, replace=False)).astype(np.int32)
        part, ref = M.rows(rows), A[rows]
        for name in ("indptr", "indices", "data"):
            np.testing.assert_array_equal(getattr(part, name), getattr(ref, name))
    with pytest.raises(ValueError):  # a CSR without that pattern
        mg_mod.RedBlackMatrix.from_csr(A[::-1], lean.n_red, *whole.red_black_pattern)


def test_a_hierarchy_on_the_red_black_form_is_the_one_on_the_whole_csr(monkeypatch: pytest.MonkeyPatch) -> None:
    # coarse operators, V-cycles and PCG iterates of a hierarchy that holds its fine matrix in the red-black form
    # (from its first solve on, and then assembled into in place) equal those on the whole CSR
    plain = _system(2, 41, "neumann")
    monkeypatch.setattr(mg_mod, "GALERKIN_BLOCK_ROWS", 200)
    monkeypatch.setattr(mg_mod, "GALERKIN_BLOCKS", 5)
    lean = _red_black_system(monkeypatch, 2, 41, "neumann")
    rng = np.random.default_rng(42)
    c0 = rng.uniform(0.5, 1.0, plain.n_faces)
    ref = MultigridSolves(plain.assemble(c0)[0], c0, plain.n_red)
    A0, b0 = lean.assemble(c0)
    inner = MultigridSolves(A0, c0, lean.n_red)
    x0 = np.full(plain.n, 0.5)
    np.testing.assert_array_equal(inner.solve(A0, b0, x0, 1e-10, 200), ref.solve(ref.mg.A[0], b0, x0, 1e-10, 200))
    assert isinstance(inner.mg.A[0], mg_mod.RedBlackMatrix) and inner.mg.holds(A0)
    for galerkin in (True, False, True):
        c = rng.uniform(0.01, 1.0, plain.n_faces)
        A, b = lean.assemble(c, out=inner.spare_matrix())
        assert A is inner.mg.A[0]
        A_ref, _ = plain.assemble(c, out=ref.spare_matrix())
        inner.mg.update(A, galerkin=galerkin)
        ref.mg.update(A_ref, galerkin=galerkin)
        assert inner.mg.levels == ref.mg.levels >= 2
        for k in range(1, ref.mg.levels):
            for name in ("indptr", "indices", "data"):
                np.testing.assert_array_equal(getattr(inner.mg.A[k], name), getattr(ref.mg.A[k], name))
        r = rng.normal(size=b.size)
        np.testing.assert_array_equal(inner.mg.vcycle(r), ref.mg.vcycle(r))
        x_l, steps_l = inner.mg.pcg(b, x0, 1e-10, 200)
        x_r, steps_r = ref.mg.pcg(b, x0, 1e-10, 200)
        assert steps_l == steps_r > 3
        np.testing.assert_array_equal(x_l, x_r)


@pytest.mark.parametrize("rule", ["cell-harmonic", "face"])
def test_a_solve_on_the_red_black_form_is_the_plain_one(monkeypatch: pytest.MonkeyPatch, rule: str) -> None:
    n = 48
    grid = GridSpec.square((0.0, 0.0), 5.0, (n, n))
    occ = np.zeros((n, n), dtype=bool)
    occ[10:20, 15:30] = True
    ws = Workspace(grid, occ)
    drift = make_scenario("double-gyre", grid)
    options = SolverOptions(face_rule=rule)
    ref = solve_potential(ws, drift, (20.0, 20.0), (220.0, 220.0), options)
    monkeypatch.setattr(system_mod, "RED_BLACK_ROWS", 0)
    monkeypatch.setattr(mg_mod, "GALERKIN_BLOCK_ROWS", 100)
    sol = solve_potential(ws, drift, (20.0, 20.0), (220.0, 220.0), options)
    assert sol.converged and sol.iterations == ref.iterations
    assert sol.residual_history == ref.residual_history
    np.testing.assert_array_equal(sol.potential, ref.potential)
