"""Smoothed-aggregation algebraic multigrid for the solver's SPD finite-volume M-matrices, and its PCG.

One hierarchy serves a whole nonlinear solve: aggregated once for the harmonic matrix and built in CSR; for a
new conductance the fine matrix is replaced and the Galerkin coarse operators ``P^T A P`` are recomputed only
once the conductances moved on average by more than ``GALERKIN_CHANGE`` (:func:`needs_galerkin`).
"""

from __future__ import annotations

import weakref

import numpy as np
import pyamg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import blas
from scipy.sparse import _sparsetools

__all__ = ["Multigrid", "MultigridSolves", "RedBlackMatrix", "needs_galerkin", "red_black_split", "standard_aggregates",
           "GALERKIN_CHANGE", "STRENGTH_THETA"]

#: For a new conductance the AMG hierarchy keeps its aggregation; its coarse operators R A P are recomputed only
#: when the face conductances moved, on average, by more than this (mean |c / c_galerkin - 1|) since they were
#: last computed; otherwise only the fine-level matrix is replaced. Measured (256^2 double gyre and vortex):
#: 3-4 Galerkin updates instead of 8-13 with a max-norm rule at 0.1, and the same CG step counts. The preconditioner
#: stays a symmetric V-cycle either way.
GALERKIN_CHANGE = 0.05
#: Strength-of-connection threshold of the aggregation (pyamg's symmetric measure |a_ij| >= theta sqrt(a_ii a_jj)).
#: The fine level is the same for any theta below 0.25 (all five-point couplings between free cells are strong; with
#: ``boundary="zero-utility"`` the obstacle couplings, ~sqrt(floor) weaker, are dropped: measured harmless, the same or
#: fewer CG steps); on the coarse levels it drops the weak far couplings that the prolongation smoothing adds, so
#: the aggregates stay compact. Measured, PCG
#: steps of the demo-map harmonic solve to 1e-10 at 256^2 / 512^2 / 1024^2: theta 0: 20 / 20 / 27; 0.03-0.1:
#: 14-16 / 15-17 / 15-17; 0.12: 16 / 16 / 25; the drift-aware solves of the six convergence drifts at 256^2 fail
#: from 0.15 on (the hierarchy, aggregated once, no longer fits their conductances).
STRENGTH_THETA = 0.05
#: A Galerkin product whose entries cancelled below this fraction of its structural count is copied out of its buffer.
SLACK_TRIM = 0.9
#: A level with at least this many rows (the fine one; from ~600^2 cells the first coarse one too) keeps no
#: restriction R = P^T (the V-cycle restricts with P's columns) and computes its Galerkin product in
#: GALERKIN_BLOCKS blocks of coarse rows (:meth:`Multigrid._galerkin_blocked`): neither ``R`` (but during the product)
#: nor ``A P`` is held whole. Measured at 512^2 / 1024^2: 1.3-1.5x the time of the single product, 40-80 bytes per cell
#: less at the solve's peak (``A P`` alone is ~48).
GALERKIN_BLOCK_ROWS = 1 << 16
GALERKIN_BLOCKS = 8


class RedBlackMatrix:
    """An SPD matrix of the red-black form ``[[D_r, A_rb], [A_rb^T, D_b]]`` (D diagonal) without its black rows.

    Held: the diagonal (all rows, red first) and ``A_rb`` in CSR (the red rows' off-diagonal entries, columns
    counted from the first black row), about half of the whole CSR's arrays (34 instead of 64 bytes a cell for the
    solver's 2-D fine matrix). Every operation on it gives the numbers the whole CSR gives, bit for bit: a black
    row's sum runs over its red columns in increasing order (the order in which the transposed scatter of A_rb
    adds them), then its diagonal; a red row's starts from its diagonal. :meth:`rows` makes rows of the whole CSR
    (the Galerkin product's), :meth:`tocsr` all of it.
    """

    def __init__(self, diag: np.ndarray, indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
                 n_red: int) -> None:
        self.diag = diag
        self.indptr, self.indices, self.data = indptr, indices, data
        self.n_red = n_red
        n = diag.size
        self.shape = (n, n)
        self.dtype = np.dtype(np.float64)
        self._transposed: sp.csr_matrix | None = None  # A_rb^T while rows of the whole CSR are made (one update)

    @property
    def nnz(self) -> int:
        """Entries of the whole CSR."""
        return self.diag.size + 2 * self.indices.size

    @classmethod
    def from_csr(cls, A: sp.csr_matrix, n_red: int, indptr: np.ndarray, indices: np.ndarray) -> RedBlackMatrix:
        """The form of a CSR ``A`` that has it (:func:`red_black_split`), on the given pattern of ``A_rb`` (checked).

        Block by block of rows (no copy of A's index arrays).
        """
        n = A.shape[0]
        if not (A.shape == (n, n) and 0 < n_red < n and indptr.size == n_red + 1
                and int(A.indptr[n_red]) - n_red == indices.size == int(indptr[-1])):
            raise ValueError("the matrix does not have the given red-black pattern")
        diag = np.empty(n)
        data = np.empty(indices.size)
        for lo in range(0, n, _PRODUCT_BLOCK):
            hi = min(n, lo + _PRODUCT_BLOCK)
            ends = A.indptr[lo + 1 : hi + 1].astype(np.intp)
            starts = A.indptr[lo:hi].astype(np.intp)
            red = min(hi, n_red) - lo  # the block's red rows (their diagonal first), then its black ones (last)
            if red > 0:
                diag[lo : lo + red] = A.data[starts[:red]]
                begin, stop = int(A.indptr[lo]), int(A.indptr[lo + red])
                keep = np.ones(stop - begin, dtype=bool)
                keep[starts[:red] - begin] = False
                at = slice(int(indptr[lo]) + 0, int(indptr[lo + red]))
                if not (np.array_equal(A.indices[begin:stop][keep], indices[at].astype(A.indices.dtype) + n_red)
                        and np.array_equal(A.indices[starts[:red]], np.arange(lo, lo + red))):
                    raise ValueError("the matrix does not have the given red-black pattern")
                data[at] = A.data[begin:stop][keep]
            if red < hi - lo:
                last = ends[max(red, 0) :] - 1
                if not np.array_equal(A.indices[last], np.arange(max(lo, n_red), hi)):
                    raise ValueError("the matrix does not have the given red-black pattern")
                diag[max(lo, n_red) : hi] = A.data[last]
        return cls(diag, indptr, indices, data, n_red)

    def blank(self) -> RedBlackMatrix:
        """A matrix of the same pattern, diagonal and data not set."""
        return RedBlackMatrix(np.empty_like(self.diag), self.indptr, self.indices, np.empty_like(self.data),
                              self.n_red)

    def matvec(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``y = A x`` (x, y: contiguous float64 of n; y not x) as the whole CSR's kernel computes it."""
        nr, n = self.n_red, self.diag.size
        nb = n - nr
        y_r, y_b = y[:nr], y[nr:]
        np.multiply(self.diag[:nr], x[:nr], out=y_r)
        y_r += 0.0  # (a row's sum starts at +0: the CSR kernel's 0 + d x)
        _sparsetools.csr_matvec(nr, nb, self.indptr, self.indices, self.data, x[nr:], y_r)
        y_b.fill(0.0)
        _sparsetools.csc_matvec(nb, nr, self.indptr, self.indices, self.data, x[:nr], y_b)
        _add_products(y_b, self.diag[nr:], x[nr:])
        return y

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != (self.diag.size,):
            raise ValueError(f"matrix of shape {self.shape} times a vector of shape {x.shape}")
        return self.matvec(x, np.empty(self.diag.size))

    def black_sums(self, x_red: np.ndarray) -> np.ndarray:
        """``A_br x_r`` (one per black row), as a Gauss-Seidel sweep sums a black row without its diagonal."""
        out = np.zeros(self.diag.size - self.n_red)
        _sparsetools.csc_matvec(out.size, self.n_red, self.indptr, self.indices, self.data, x_red, out)
        return out

    def red_sums(self, x_black: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``A_rb x_b`` added to ``out`` (zeros: one per red row), as a sweep sums a red row without its diagonal."""
        out = np.zeros(self.n_red) if out is None else out
        _sparsetools.csr_matvec(self.n_red, x_black.size, self.indptr, self.indices, self.data, x_black, out)
        return out

    def begin_rows(self) -> None:
        """Keep ``A_rb^T`` for :meth:`rows` until :meth:`end_rows` (one transposition for many blocks of rows)."""
        nr, nb = self.n_red, self.diag.size - self.n_red
        index = self.indptr.dtype
        t_ptr = np.empty(nb + 1, dtype=index)
        t_idx = np.empty(self.indices.size, dtype=index)
        t_data = np.empty(self.indices.size)
        _sparsetools.csr_tocsc(nr, nb, self.indptr, self.indices, self.data, t_ptr, t_idx, t_data)
        self._transposed = sp.csr_matrix((t_data, t_idx, t_ptr), shape=(nb, nr))

    def end_rows(self) -> None:
        """Drop the ``A_rb^T`` of :meth:`begin_rows`."""
        self._transposed = None

    def rows(self, rows: np.ndarray | None = None) -> sp.csr_matrix:
        """The rows ``rows`` (increasing; None: all) of the whole CSR, each in its column order.

        A red row: its diagonal first, then its black columns; a black row: its red columns, then its diagonal.
        """
        nr, n = self.n_red, self.diag.size
        if rows is None:
            return self._whole()
        index = self.indptr.dtype
        transposed = self._transposed
        if transposed is None:
            self.begin_rows()
            transposed = self._transposed
            self._transposed = None
        assert transposed is not None
        A_rb = sp.csr_matrix((self.data, self.indices, self.indptr), shape=(nr, n - nr))
        rows = np.asarray(rows)
        split = int(np.searchsorted(rows, nr))
        red, black = rows[:split], rows[split:] - nr
        count_top = np.diff(self.indptr)[red]
        count_bottom = np.diff(transposed.indptr)[black]
        indptr = np.zeros(rows.size + 1, dtype=index)
        np.cumsum(count_top + 1, out=indptr[1 : split + 1])
        end_top = int(indptr[split])
        np.cumsum(count_bottom + 1, out=indptr[split + 1 :])
        indptr[split + 1 :] += end_top
        size = int(indptr[-1])
        indices = np.empty(size, dtype=index)
        data = np.empty(size)
        # the off-diagonal entries' places: k + (its row + 1) in the red rows (the diagonal first), end_top + k + its
        # row in the black ones (the diagonal last); one half at a time (scipy's row copies keep each row's order)
        for part, counts, offset, shift in ((A_rb, count_top, 1, nr), (transposed, count_bottom, 0, 0)):
            sub = part[red] if part is A_rb else part[black]
            place = np.repeat(np.arange(offset, offset + counts.size, dtype=np.intp), counts)
            place += np.arange(0 if part is A_rb else end_top, (0 if part is A_rb else end_top) + place.size,
                               dtype=np.intp)
            indices[place] = sub.indices
            if shift:
                indices[place] += shift
            data[place] = sub.data
            del sub, place
        del transposed, A_rb
        first = indptr[:split]  # a red row's diagonal
        last = indptr[split + 1 :] - 1  # a black row's
        indices[first] = red
        data[first] = self.diag[red]
        indices[last] = black + nr
        data[last] = self.diag[nr:][black]
        return sp.csr_matrix((data, indices, indptr), shape=(rows.size, n))

    def _whole(self) -> sp.csr_matrix:
        """The whole CSR by two transpositions straight into its arrays (scipy's csr_tocsc keeps row order).

        Its red rows are the columns of ``[D_r; A_br]`` (row r: the diagonal, then the black rows), its black rows
        the columns of ``[A_rb; D_b]`` (the red rows, then row nr + c: the diagonal); the row numbers of these are
        the whole matrix's column numbers.
        """
        nr, n = self.n_red, self.diag.size
        nb = n - nr
        index = self.indptr.dtype.type
        m = self.indices.size
        end_red = nr + m
        indptr = np.empty(n + 1, dtype=index)
        indices = np.empty(end_red + m + nb, dtype=index)
        data = np.empty(indices.size)
        t_ptr = np.empty(nb + 1, dtype=index)
        t_idx = np.empty(m, dtype=index)
        t_data = np.empty(m)
        _sparsetools.csr_tocsc(nr, nb, self.indptr, self.indices, self.data, t_ptr, t_idx, t_data)  # A_br
        ptr = np.concatenate([np.arange(nr + 1, dtype=index), t_ptr[1:] + index(nr)])
        idx = np.concatenate([np.arange(nr, dtype=index), t_idx])
        values = np.concatenate([self.diag[:nr], t_data])
        del t_ptr, t_idx, t_data
        _sparsetools.csr_tocsc(n, nr, ptr, idx, values, indptr[: nr + 1], indices[:end_red], data[:end_red])
        del ptr, idx, values
        ptr = np.concatenate([self.indptr, np.arange(m + 1, m + nb + 1, dtype=index)])
        idx = np.concatenate([self.indices, np.arange(nb, dtype=index)])
        values = np.concatenate([self.data, self.diag[nr:]])
        black_ptr = np.empty(nb + 1, dtype=index)
        _sparsetools.csr_tocsc(n, nb, ptr, idx, values, black_ptr, indices[end_red:], data[end_red:])
        del ptr, idx, values
        np.add(black_ptr[1:], index(end_red), out=indptr[nr + 1 :])
        return sp.csr_matrix((data, indices, indptr), shape=(n, n))

    def tocsr(self) -> sp.csr_matrix:
        """The whole CSR."""
        return self.rows()


def _add_products(y: np.ndarray, d: np.ndarray, x: np.ndarray) -> None:
    """``y += d * x`` block by block (no temporary of y's size; the same numbers)."""
    for lo in range(0, y.size, _PRODUCT_BLOCK):
        hi = lo + _PRODUCT_BLOCK
        y[lo:hi] += d[lo:hi] * x[lo:hi]


_PRODUCT_BLOCK = 1 << 16


class Multigrid:
    """Smoothed-aggregation multigrid for an SPD FV M-matrix: hierarchy built in CSR, lean V-cycle, PCG.

    The hierarchy is the one of ``pyamg.smoothed_aggregation_solver(A, symmetry="symmetric",
    smooth=("jacobi", {"omega": 4/3, "weighting": "local"}), improve_candidates=None, max_coarse=400)``:
    symmetric strength with theta = ``STRENGTH_THETA``, pyamg's standard aggregation, the tentative prolongator of
    the constant candidate carried level to level, one Jacobi smoothing step with the Gershgorin row weights
    ``omega / sum_j |a_ij|`` (no eigenvalue estimate), Galerkin coarse operators, an exact LU on the coarsest
    level. pyamg's generic path holds every operator as 1x1-block BSR, whose ``abs`` and products cost 3x this
    setup here, and its cycle computes two extra fine-level residuals per application; here pyamg supplies the
    aggregation and Gauss-Seidel kernels and the products are CSR. The V-cycle starts from zero with a forward
    Gauss-Seidel sweep and ends with a backward one, so it is a symmetric positive definite preconditioner
    (as CG needs) at half the smoothing work of symmetric sweeps. On the solver's red-black numbered fine matrix
    (:class:`~hpf_planner.solver.system.FiniteVolumeSystem`) these sweeps are red-black ones.

    For a new conductance, :meth:`update` replaces the fine matrix and recomputes the coarse operators
    ``R A P`` (keeping the aggregation) only when asked to.
    """

    def __init__(self, A: sp.csr_matrix, max_coarse: int = 400, omega: float = 4.0 / 3.0, n_red: int = 0) -> None:
        self.A: list[sp.csr_matrix] = [A]
        self._source: weakref.ref | None = None  # the CSR the fine RedBlackMatrix was made from (see update)
        self.P: list[sp.csr_matrix] = []
        self._R: list[sp.csr_matrix | None] = []  # R = P^T per level (None: a large level, see _galerkin_blocked)
        # the Galerkin products by kind: (structural entries, copies of the factors' index arrays it was counted for)
        self._product_nnz: dict[int, tuple[int, tuple[np.ndarray, ...]]] = {}
        # the blocked Galerkin products of large levels: (per block the counts of A_k P and R_k (A_k P), the patterns)
        self._block_bounds: dict[int, tuple[list[tuple[int, int]], tuple[np.ndarray, ...]]] = {}
        self._block_rows = GALERKIN_BLOCK_ROWS  # fixed for this hierarchy (its block counts are per block)
        cand = np.ones(A.shape[0])
        while A.shape[0] > max_coarse:
            n = A.shape[0]
            aggregate = standard_aggregates(A)
            n_agg = int(aggregate.max(initial=-1)) + 1
            if n_agg == 0 or n_agg >= n:
                break  # nothing left to coarsen
            # tentative prolongator: cell i -> its aggregate, the candidate normalised per aggregate (none if isolated)
            kept = aggregate >= 0
            norm = np.sqrt(np.bincount(aggregate[kept], weights=cand[kept] ** 2, minlength=n_agg))
            t_indptr = np.zeros(n + 1, dtype=A.indptr.dtype)
            np.cumsum(kept, out=t_indptr[1:])
            t_indices = aggregate[kept]
            tent = sp.csr_matrix((cand[kept] / norm[t_indices], t_indices, t_indptr), shape=(n, n_agg))
            cand = norm
            absrow = np.zeros(A.shape[0])  # sum_j |a_ij| as a product with |A| (abs(A).sum copies A twice)
            _sparsetools.csr_matvec(A.shape[0], A.shape[1], A.indptr, A.indices, np.abs(A.data), np.ones(A.shape[1]),
                                    absrow)
            weight = np.divide(omega, absrow, out=np.zeros_like(absrow), where=absrow > 0)
            smooth = (A @ tent).tocsr()
            np.negative(weight, out=weight)  # -omega D^-1 A T: rows scaled in place (scipy's kernel, no repeat)
            _sparsetools.csr_scale_rows(smooth.shape[0], smooth.shape[1], smooth.indptr, smooth.indices,
                                        smooth.data, weight)
            P = (tent + smooth).tocsr()
            del tent, smooth, weight, absrow
            if P.data.base is not None:  # the sum's buffers hold room for nnz(T) + nnz(smooth) entries: trim them
                P = sp.csr_matrix((P.data.copy(), P.indices.copy(), P.indptr), shape=P.shape)
            _freeze(P.indptr, P.indices, P.data)  # fixed for the hierarchy's life
            if n >= self._block_rows:  # a large level (the fine one, a large first coarse one): R = P^T only
                self._R.append(None)  # while its product is computed
            else:
                R = P.T.tocsr()
                _freeze(R.indptr, R.indices, R.data)
                self._R.append(R)
            self.P.append(P)
            A = self._galerkin(len(self.P) - 1, A)
            _freeze(A.indptr, A.indices)  # (its product counts are then keyed by identity, no copies kept)
            self.A.append(A)
        # a red-black fine level (see ``n_red``): the inverse diagonal of its red rows (a large one offered in the
        # red-black form is held so from the end of its first solve on: :meth:`lean`)
        self.n_red = n_red if len(self.A) > 1 and red_black_split(self.A[0], n_red) else 0
        if self.n_red:
            self._inv_red = 1.0 / _red_diagonal(self.A[0], self.n_red)
        # strict upper triangle U of every smoothed level (not needed on a red-black fine level): its CSR pattern
        # (indices, indptr, positions in A.data), the pattern of A it was taken from, and its data
        self._upper: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._upper_of: list[tuple[np.ndarray, np.ndarray]] = []
        self._upper_data: list[np.ndarray] = []
        for level in range(len(self.A) - 1):
            A = self.A[level]
            self._upper.append(_strict_upper(A) if level or not self.n_red else _NO_UPPER)
            self._upper_of.append((A.indices, A.indptr))
            self._upper_data.append(A.data[self._upper[level][2]])
        self._factor()

    def _lean(self, A: sp.csr_matrix) -> sp.csr_matrix | RedBlackMatrix:
        """``A`` as a :class:`RedBlackMatrix` where it offers that form and the level is large; else ``A``."""
        pattern = _red_black_pattern(A)
        if pattern is None or not isinstance(A, sp.csr_matrix) or A.shape[0] < self._block_rows or not self.n_red:
            return A
        lean = RedBlackMatrix.from_csr(A, self.n_red, *pattern)
        self._source = weakref.ref(A)
        return lean

    def lean(self) -> None:
        """Hold the fine matrix in the red-black form (:class:`RedBlackMatrix`) if it offers that form.

        A CSR from ``FiniteVolumeSystem.assemble`` of a large system offers it (``red_black_pattern``, the
        system's pattern of A_rb); kept whole until now, so that the caller's CSR and its copy are not both held
        while the hierarchy is built and the first solve runs.
        """
        A = self.A[0]
        lean = self._lean(A)
        if lean is not A:
            self.A[0] = lean
            if len(self._upper_of):
                self._upper_of[0] = (lean.indices, lean.indptr)
            # (the blocked Galerkin product's counts are keyed by the form's pattern: they hold for both)

    def holds(self, A: object) -> bool:
        """Whether ``A`` is the fine matrix (or the CSR its red-black form was made from)."""
        return A is self.A[0] or (self._source is not None and self._source() is A)

    def _factor(self) -> None:
        self._coarse = spla.splu(self.A[-1].tocsc())

    def _same_pattern(self, level: int) -> bool:
        """Whether ``A[level]`` has the pattern its U (or, on a red-black fine level, its split) was taken from."""
        A = self.A[level]
        indices, indptr = self._upper_of[level]
        return _same_array(A.indptr, indptr) and _same_array(A.indices, indices)

    def _refresh_upper(self, level: int) -> None:
        """U's data for a new ``A[level]`` (its pattern again only if A's pattern changed)."""
        A = self.A[level]
        if not self._same_pattern(level):
            self._upper[level] = _strict_upper(A)
            self._upper_of[level] = (A.indices, A.indptr)
        self._upper_data[level] = A.data[self._upper[level][2]]

    def update(self, A: sp.csr_matrix, *, galerkin: bool) -> None:
        """Use ``A`` as the fine matrix; with ``galerkin`` also recompute every coarse operator."""
        if not self.holds(A):  # (a whole CSR is held as given until its solve has run: :meth:`lean`)
            self._source = None
        else:
            A = self.A[0]
        self.A[0] = A
        if len(self.A) > 1:
            if isinstance(A, RedBlackMatrix) or _red_black_pattern(A) is not None:  # (red-black by its form)
                self._upper_of[0] = (A.indices, A.indptr)
            elif self.n_red and not self._same_pattern(0):
                if red_black_split(A, self.n_red):
                    self._upper_of[0] = (A.indices, A.indptr)
                else:  # a new pattern without the split: the general cycle (its U is built just below)
                    self.n_red = 0
            if self.n_red:
                self._inv_red = 1.0 / _red_diagonal(A, self.n_red)
            else:
                self._refresh_upper(0)
        if galerkin:
            # the old coarse operators are not needed for the new ones: only their (read-only) patterns are kept,
            # to be reused by a new operator of the same pattern (so that the product counts keyed by them hold)
            patterns = [(M.indptr, M.indices) for M in self.A[1:]]
            del self.A[1:]
            self._upper_data[1:] = [_NO_DATA] * (len(self._upper_data) - 1)
            del self._coarse
            for k in range(len(self.P)):
                self.A.append(_reuse_pattern(self._galerkin(k, self.A[k]), *patterns[k]))
                if k + 1 < len(self.P):
                    self._refresh_upper(k + 1)
            del patterns
            self._factor()

    @property
    def R(self) -> list[sp.csr_matrix]:
        """The restrictions ``R = P^T`` of every level (those of large levels are built on each access)."""
        return [P.T.tocsr() if R is None else R for P, R in zip(self.P, self._R)]

    def _galerkin(self, level: int, A: sp.csr_matrix) -> sp.csr_matrix:
        """The coarse operator ``R A P`` of ``level`` for its matrix ``A`` (the product's counts kept, see below)."""
        P, R = self.P[level], self._R[level]
        if R is None or isinstance(A, RedBlackMatrix):
            return self._galerkin_blocked(level, A)
        AP = self._product(2 * level, A, P)
        if _frozen(A.indptr, A.indices):
            # AP's pattern is a subset of the structural product of A's and P's (fixed) patterns, whatever entries
            # cancelled: the structural count of R times that pattern bounds every R (A P) of them
            key = 2 * level + 1
            cached = self._product_nnz.get(key)
            factors = (A.indptr, A.indices, P.indptr, P.indices, R.indptr, R.indices)
            if cached is None or not _same_arrays(factors, cached[1]):
                S = _structure(A) @ _structure(P)  # positive entries: none cancels
                self._product_nnz[key] = cached = (
                    int(_sparsetools.csr_matmat_maxnnz(R.shape[0], S.shape[1], R.indptr, R.indices, S.indptr,
                                                       S.indices)),
                    factors,
                )
                del S
            return self._fill_product(R, AP, cached[0])
        return self._product(2 * level + 1, R, AP)

    def _galerkin_blocked(self, level: int, A: sp.csr_matrix) -> sp.csr_matrix:
        """``R A P`` block of coarse rows by block: rows ``I`` of it are ``R[I] (A[J] P)``, J the fine rows R[I] reads.

        Neither ``R = P^T`` nor ``A P`` is held whole: a block's rows of R are taken from P's columns I
        (:func:`_restriction_rows`, the rows ``P.T.tocsr()`` has) and a block's ``A[J] P`` is formed for it alone.
        Every row is the one the single product gives, entry for entry (the kernel sums row I's terms in the order
        of R's row, the same here; the blocks' rows of ``A`` and their columns keep their order). The blocks'
        structural counts are kept as in :meth:`_galerkin`, keyed by the read-only patterns of A and P; once they
        are known, the blocks are written straight into the result's arrays (no copy of the whole product).
        """
        P = self.P[level]
        n, nc = A.shape[0], P.shape[1]
        index = P.indptr.dtype
        step = -(-nc // GALERKIN_BLOCKS)  # coarse rows per block
        starts = list(range(0, nc, step))
        # (a whole CSR offered in the red-black form and that form have the same rows: keyed by the form's pattern)
        factors = (*(_red_black_pattern(A) or (A.indptr, A.indices)), P.indptr, P.indices)
        cached = self._block_bounds.get(level)
        fresh = cached is None or not _frozen(*factors) or not _same_arrays(factors, cached[1])
        bounds: list[tuple[int, int]] = [] if fresh else cached[0]  # type: ignore[index]
        reads = np.zeros(n, dtype=bool)  # the fine rows a block of R reads (reset after each block)
        position = np.empty(n, dtype=index)  # a fine row's position among them (read only where set)
        indptr = np.zeros(nc + 1, dtype=index)
        room = 0 if fresh else sum(b for _, b in bounds)
        if room >= np.iinfo(index).max:
            fresh, bounds, room = True, [], 0
        out_indices, out_data = np.empty(room, dtype=index), np.empty(room)  # (blocks' parts while fresh)
        indices_parts: list[np.ndarray] = []
        data_parts: list[np.ndarray] = []
        offset = 0
        lean = isinstance(A, RedBlackMatrix)
        if lean:
            A.begin_rows()  # (A_rb^T for the black rows, during this product only)
        for k, lo in enumerate(starts):
            hi = min(nc, lo + step)
            R_rows = _restriction_rows(P, lo, hi)
            reads[R_rows.indices] = True
            rows = np.flatnonzero(reads).astype(index)
            reads[rows] = False
            position[rows] = np.arange(rows.size, dtype=index)
            R_local = sp.csr_matrix((R_rows.data, position[R_rows.indices], R_rows.indptr), shape=(hi - lo, rows.size))
            del R_rows
            A_local = A.rows(rows) if lean else A[rows]  # the rows in order, each row's columns in A's order
            del rows
            if fresh:
                S = _structure(A_local) @ _structure(P)  # A_local P's pattern whatever cancels
                bounds.append((_max_entries(A_local, P), _max_entries(R_local, S)))
                del S
            AP = self._fill_product(A_local, P, bounds[k][0])
            del A_local
            if fresh:
                part = self._fill_product(R_local, AP, bounds[k][1])
                indptr[lo + 1 : hi + 1] = part.indptr[1:] + offset
                indices_parts.append(part.indices)
                data_parts.append(part.data)
                nnz = part.nnz
                del part
            elif all(x.dtype == index for x in (R_local.indptr, R_local.indices, AP.indptr, AP.indices)):
                # into the result's arrays from ``offset`` on (room: the bounds of this block and the later ones)
                block_ptr = np.empty(hi - lo + 1, dtype=index)
                _sparsetools.csr_matmat(hi - lo, nc, R_local.indptr, R_local.indices, R_local.data, AP.indptr,
                                        AP.indices, AP.data, block_ptr, out_indices[offset:], out_data[offset:])
                indptr[lo + 1 : hi + 1] = block_ptr[1:] + offset
                nnz = int(block_ptr[-1])
            else:  # (index types scipy chose otherwise: the product, copied in)
                part = (R_local @ AP).tocsr()
                nnz = part.nnz
                indptr[lo + 1 : hi + 1] = part.indptr[1:] + offset
                out_indices[offset : offset + nnz] = part.indices
                out_data[offset : offset + nnz] = part.data
                del part
            del AP, R_local
            offset += nnz
        if lean:
            A.end_rows()
        if fresh:
            if _frozen(*factors):
                self._block_bounds[level] = (bounds, factors)
            out_indices, out_data = np.concatenate(indices_parts), np.concatenate(data_parts)
        elif offset < SLACK_TRIM * room:  # entries cancelled: do not keep the unused room
            out_indices, out_data = out_indices[:offset].copy(), out_data[:offset].copy()
        return sp.csr_matrix((out_data[:offset], out_indices[:offset], indptr), shape=(nc, nc))

    def _product(self, key: int, A: sp.csr_matrix, B: sp.csr_matrix) -> sp.csr_matrix:
        """``A @ B`` (CSR) through scipy's kernels, for the Galerkin updates of fixed factor patterns.

        scipy counts the product's structural entries (a symbolic pass), then fills it and drops the exact zeros.
        The count depends on the patterns only, so it is kept per kind of product (``key``) with the factor patterns
        it was made for, and a later product of the same patterns runs only the filling kernel (the same result).
        A pattern is recognised by identity when its arrays are read-only (the fine level's, P's, R's: fixed for the
        hierarchy's life), otherwise by content, against private copies.
        """
        if A.shape[1] != B.shape[0]:  # the kernel does not check (it would read past B's row pointers)
            raise ValueError(f"matrix product of shapes {A.shape} and {B.shape}")
        m, n = A.shape[0], B.shape[1]
        patterns = (A.indptr, A.indices, B.indptr, B.indices)
        index = A.indptr.dtype
        if any(x.dtype != index for x in patterns):
            return (A @ B).tocsr()
        cached = self._product_nnz.get(key)
        # the kernel writes up to ``bound`` entries, so a stale count (a factor pattern changed in place) must never
        # pass: writable patterns are compared by content with private copies
        if cached is None or not _same_arrays(patterns, cached[1]):
            bound = int(_sparsetools.csr_matmat_maxnnz(m, n, *patterns))
            cached = (bound, tuple(x if _frozen(x) else x.copy() for x in patterns))
            self._product_nnz[key] = cached
        return self._fill_product(A, B, cached[0])

    @staticmethod
    def _fill_product(A: sp.csr_matrix, B: sp.csr_matrix, bound: int) -> sp.csr_matrix:
        """``A @ B`` by scipy's filling kernel into buffers of ``bound`` entries (>= its structural count)."""
        m, n = A.shape[0], B.shape[1]
        index = A.indptr.dtype
        if bound >= np.iinfo(index).max or any(x.dtype != index for x in (A.indices, B.indptr, B.indices)):
            return (A @ B).tocsr()
        indptr = np.empty(m + 1, dtype=index)
        indices = np.empty(bound, dtype=index)
        data = np.empty(bound)
        _sparsetools.csr_matmat(m, n, A.indptr, A.indices, A.data, B.indptr, B.indices, B.data, indptr, indices, data)
        nnz = int(indptr[-1])
        if nnz < SLACK_TRIM * bound:  # entries cancelled: do not keep the unused buffer
            indices, data = indices[:nnz].copy(), data[:nnz].copy()
        return sp.csr_matrix((data[:nnz], indices[:nnz], indptr), shape=(m, n))

    @property
    def levels(self) -> int:
        """Levels of the hierarchy (1: the fine matrix only, solved by LU)."""
        return len(self.A)

    def vcycle(self, b: np.ndarray, level: int = 0, out: np.ndarray | None = None) -> np.ndarray:
        """One V-cycle for A x = b from x = 0 (into ``out`` when given: float64, b's size, not b).

        After the forward Gauss-Seidel sweep from zero, ``(D + L) x = b``, so the residual is ``-U x`` (U the strict
        upper triangle): half a matrix product. Products go straight to scipy's CSR kernel (it accumulates).

        On a red-black fine level (``n_red``) the forward sweep's red half is a diagonal scaling of b (x = 0 there),
        and its residual vanishes on the black rows (they were solved last, with nothing after them): the residual is
        ``b_r - A_r x`` on the red rows (``A_r`` their rows of A), restricted by R's red columns; the same operations
        without the zero terms.
        """
        if level == len(self.A) - 1:
            if out is not None:
                out[...] = self._coarse.solve(b)
                return out
            return np.asarray(self._coarse.solve(b))
        A = self.A[level]
        n = b.size
        nr = self.n_red if level == 0 else 0
        if isinstance(A, RedBlackMatrix):  # the sweeps below without the black rows' arrays (the same numbers)
            x = np.empty_like(b) if out is None else out
            np.multiply(b[:nr], self._inv_red, out=x[:nr])
            _black_half_sweep(A, x, b)
            ux = np.multiply(A.diag[:nr], x[:nr])
            ux += 0.0  # (the red row's sum from +0)
            A.red_sums(x[nr:], out=ux)
            ux -= b[:nr]  # A_r x - b_r = -(residual), as below
        elif nr:
            x = np.empty_like(b) if out is None else out
            np.multiply(b[:nr], self._inv_red, out=x[:nr])
            x[nr:] = 0.0
            pyamg.amg_core.gauss_seidel(A.indptr, A.indices, A.data, x, b, nr, n, 1)
            ux = np.zeros(nr)
            _sparsetools.csr_matvec(nr, n, A.indptr[: nr + 1], A.indices, A.data, x, ux)
            ux -= b[:nr]  # A_r x - b_r = -(residual), as U x is below
        else:
            u_indices, u_indptr, _ = self._upper[level]
            if out is None:
                x = np.zeros_like(b)
            else:
                x = out
                x.fill(0.0)
            pyamg.amg_core.gauss_seidel(A.indptr, A.indices, A.data, x, b, 0, n, 1)
            ux = np.zeros(n)
            _sparsetools.csr_matvec(n, n, u_indptr, u_indices, self._upper_data[level], x, ux)
        P = self.P[level]
        nc = P.shape[1]
        rc = np.zeros(nc)
        # R ux = P^T ux: P's rows (of the ux.size rows that hold ux) as the columns of R, scattered in row order (the
        # order in which a product with R's rows would sum them)
        _sparsetools.csc_matvec(nc, ux.size, P.indptr[: ux.size + 1], P.indices, P.data, ux, rc)
        np.negative(rc, out=rc)  # R (b - A x) = -R U x
        ec = self.vcycle(rc, level + 1)
        _sparsetools.csr_matvec(n, nc, P.indptr, P.indices, P.data, ec, x)  # x += P ec
        if isinstance(A, RedBlackMatrix):  # the backward sweep: the black rows, then the red ones
            _black_half_sweep(A, x, b)
            sums = A.red_sums(x[nr:])
            np.subtract(b[:nr], sums, out=sums)
            np.divide(sums, A.diag[:nr], out=x[:nr])
        else:
            pyamg.amg_core.gauss_seidel(A.indptr, A.indices, A.data, x, b, n - 1, -1, -1)
        return x

    def pcg(self, b: np.ndarray | None, x0: np.ndarray, rtol: float, maxiter: int,
            r0: np.ndarray | None = None, b_norm: float | None = None) -> tuple[np.ndarray, int]:
        """Preconditioned CG for the fine matrix until ``||b - A x|| <= rtol ||b||``; returns (x, steps).

        ``r0``, when given, is ``b - A x0`` (computed by the caller; overwritten); with it and ``b_norm`` (``||b||``
        as ``blas.dnrm2`` gives it), ``b`` itself is not needed (None: the caller need not hold it). Four vectors
        besides x: r, p, and one for both ``A p`` and the preconditioned residual (each is dead when the other is
        formed).
        """
        A = self.A[0]
        x = np.array(x0, dtype=np.float64)
        n = x.size
        if r0 is None or b_norm is None:
            if b is None:
                raise ValueError("pcg needs b, or both r0 and b_norm")
            r = b - A @ x if r0 is None else r0
            b_norm = float(blas.dnrm2(b))
        else:
            r = r0
        target = rtol * b_norm
        if float(blas.dnrm2(r)) <= target:
            return x, 0
        q = self.vcycle(r, out=np.empty(n))  # z, the preconditioned residual (then A p, in the same vector)
        p = q.copy()
        rz = float(blas.ddot(r, q))
        for step in range(1, maxiter + 1):
            if isinstance(A, RedBlackMatrix):
                A.matvec(p, q)  # q = A p
            else:
                q.fill(0.0)
                _sparsetools.csr_matvec(n, n, A.indptr, A.indices, A.data, p, q)  # q = A p
            alpha = rz / float(blas.ddot(p, q))
            x = blas.daxpy(p, x, a=alpha)  # in place (contiguous float64)
            r = blas.daxpy(q, r, a=-alpha)
            if float(blas.dnrm2(r)) <= target:
                return x, step
            z = self.vcycle(r, out=q)  # A p is not needed any more
            rz_new = float(blas.ddot(r, z))
            p = blas.dscal(rz_new / rz, p)
            p = blas.daxpy(z, p)
            rz = rz_new
        return x, maxiter


class MultigridSolves:
    """The linear solves of one nonlinear solve: one multigrid hierarchy, kept across conductances, and its PCG."""

    def __init__(self, A: sp.csr_matrix, c: np.ndarray, n_red: int) -> None:
        self.mg = Multigrid(A, n_red=n_red)
        self.cg_steps = 0
        self.galerkin_updates = 0
        self._inv_c_galerkin = _reciprocal32(c)  # 1 / the face conductances the coarse operators were computed for
        self._stale = False  # the fine matrix was handed out to be overwritten (:meth:`spare_matrix`)
        self._galerkin_due = False  # :meth:`schedule` found the coarse operators due (the reference already moved)

    def spare_matrix(self) -> sp.csr_matrix:
        """The hierarchy's fine matrix, for the caller to overwrite (``FiniteVolumeSystem.assemble(out=...)``).

        The hierarchy counts as stale until the next :meth:`update_hierarchy` or :meth:`solve`, which refresh it.
        """
        self._stale = True
        return self.mg.A[0]

    def galerkin_due(self, c: np.ndarray) -> bool:
        """Whether face conductances ``c`` moved enough for new coarse operators (:func:`needs_galerkin`; no change)."""
        return needs_galerkin(c, self._inv_c_galerkin)

    def schedule(self, c: np.ndarray, due: bool | None = None) -> bool:
        """Whether the next :meth:`update_hierarchy` recomputes the coarse operators, for face conductances ``c``.

        True once ``c`` moved enough since the coarse operators were computed (``due``: :meth:`galerkin_due` of
        ``c``, computed by the caller at a leaner moment; None: computed here); ``c`` is then taken as their new
        reference right away, so that the caller can drop ``c`` (and whatever else it can rebuild) before the
        update, the solve's largest transient.
        """
        if not self._galerkin_due and (needs_galerkin(c, self._inv_c_galerkin) if due is None else due):
            np.divide(1.0, c, out=self._inv_c_galerkin)  # (in place: the float32 reference, as _reciprocal32)
            self._galerkin_due = True
        return self._galerkin_due

    def update_hierarchy(self, A: sp.csr_matrix, c: np.ndarray | None = None) -> None:
        """Make ``A`` (face conductances ``c``) the fine matrix; the coarse operators too once ``c`` moved enough.

        ``c`` may be left out when :meth:`schedule` was called with it.
        """
        if c is not None:
            self.schedule(c)
        galerkin = self._galerkin_due
        self.mg.update(A, galerkin=galerkin)
        self._stale = False
        if galerkin:
            self._galerkin_due = False
            self.galerkin_updates += 1

    def solve(self, A: sp.csr_matrix, b: np.ndarray | None, x0: np.ndarray, rtol: float, maxiter: int,
              r0: np.ndarray | None = None, b_norm: float | None = None) -> np.ndarray:
        """PCG for ``A x = b`` from ``x0`` to ``rtol`` (``r0`` = ``b - A x0`` when known).

        With ``r0`` and ``b_norm`` = ``||b||``, ``b`` may be None (:meth:`Multigrid.pcg`).
        """
        if self._stale or not self.mg.holds(A):
            self.mg.update(A, galerkin=False)
            self._stale = False
        x, steps = self.mg.pcg(b, x0, rtol, maxiter, r0, b_norm)
        self.mg.lean()
        self.cg_steps += steps
        return x


def standard_aggregates(A: sp.csr_matrix) -> np.ndarray:
    """The aggregate of every row (-1: isolated) by pyamg's standard aggregation of the symmetric strength graph.

    The kernels of ``pyamg.aggregation.standard_aggregation(symmetric_strength_of_connection(A, STRENGTH_THETA))``
    without the wrappers' work on the strength values (absolute values, row scaling), which the aggregation, reading
    only the graph, does not use.
    """
    n = A.shape[0]
    sp_ptr = np.empty_like(A.indptr)
    sp_idx = np.empty_like(A.indices)
    pyamg.amg_core.symmetric_strength_of_connection(n, STRENGTH_THETA, A.indptr, A.indices, A.data, sp_ptr, sp_idx,
                                                    np.empty_like(A.data))
    aggregate = np.empty(n, dtype=A.indptr.dtype)
    roots = np.empty(n, dtype=A.indptr.dtype)
    pyamg.amg_core.standard_aggregation(n, sp_ptr, sp_idx, aggregate, roots)
    return aggregate


_NO_UPPER = (np.zeros(0, dtype=np.int32), np.zeros(1, dtype=np.int32), np.zeros(0, dtype=np.int64))
_NO_DATA = np.zeros(0)


def red_black_split(A: sp.csr_matrix, n_red: int) -> bool:
    """True when the first ``n_red`` rows of ``A`` hold their diagonal first and otherwise only columns >= n_red.

    That is ``A = [[D_r, A_rb], [A_br, A_bb]]`` with D_r diagonal (and nonzero), the form :meth:`Multigrid.vcycle`
    exploits; ``A_bb`` must then also be diagonal for the black half of a sweep to be exact, which holds for the
    solver's red-black numbered FV matrix (faces join opposite colours), checked here as well. Without a row index
    per entry: the red rows' entries are checked in one pass, and only the black rows' entries in black columns
    (their diagonals: one a row) are located by their row.
    """
    n = A.shape[0]
    if not 0 < n_red < n:
        return False
    indptr, indices = A.indptr, A.indices
    if np.any(indptr[1:] == indptr[:-1]):  # an empty row
        return False
    first = indptr[:n_red]
    if not (np.array_equal(indices[first], np.arange(n_red)) and np.all(A.data[first] != 0.0)):
        return False
    end_red = int(indptr[n_red])
    red_ok = indices[:end_red] >= n_red  # a red row's other entries: black columns
    red_ok[first] = True
    if not red_ok.all():
        return False
    del red_ok
    black_in_black = np.flatnonzero(indices[end_red:] >= n_red) + end_red  # must be the black rows' diagonals
    rows = np.searchsorted(indptr, black_in_black, side="right") - 1
    return bool(np.array_equal(indices[black_in_black], rows))


def _red_black_pattern(A: object) -> tuple[np.ndarray, np.ndarray] | None:
    """The pattern of A_rb (indptr, indices) of a CSR offered in the red-black form (FiniteVolumeSystem), or None."""
    if isinstance(A, RedBlackMatrix):
        return A.indptr, A.indices
    return getattr(A, "red_black_pattern", None)


def _red_diagonal(A: sp.csr_matrix | RedBlackMatrix, n_red: int) -> np.ndarray:
    """The diagonal of the red rows of a red-black matrix (each red row's first entry)."""
    if isinstance(A, RedBlackMatrix):
        return A.diag[:n_red]
    return A.data[A.indptr[:n_red]]


def _black_half_sweep(A: RedBlackMatrix, x: np.ndarray, b: np.ndarray) -> None:
    """Gauss-Seidel on the black rows of ``A`` (each depends on the red unknowns only): ``(b - A_br x_r) / d``."""
    nr = A.n_red
    sums = A.black_sums(x[:nr])
    np.subtract(b[nr:], sums, out=sums)
    np.divide(sums, A.diag[nr:], out=x[nr:])


def _frozen(*arrays: np.ndarray) -> bool:
    """True when every array and the memory it views are read-only (their content cannot change in place)."""
    for x in arrays:
        view: np.ndarray | None = x
        while view is not None:
            if view.flags.writeable:
                return False
            view = view.base if isinstance(view.base, np.ndarray) else None
    return True


def _max_entries(A: sp.csr_matrix, B: sp.csr_matrix) -> int:
    """The structural entry count of ``A @ B`` (scipy's symbolic pass)."""
    return int(_sparsetools.csr_matmat_maxnnz(A.shape[0], B.shape[1], A.indptr, A.indices, B.indptr, B.indices))


def _restriction_rows(P: sp.csr_matrix, lo: int, hi: int) -> sp.csr_matrix:
    """Rows ``lo:hi`` of ``R = P^T`` (CSR) from P's columns ``lo:hi``, without R whole.

    Each row's fine columns in increasing order: the arrays ``P.T.tocsr()[lo:hi]`` has (scipy's kernels: the column
    block of P, then its transpose).
    """
    n, m = P.shape[0], hi - lo
    sub_ptr, sub_idx, sub_data = _sparsetools.get_csr_submatrix(n, P.shape[1], P.indptr, P.indices, P.data, 0, n,
                                                                lo, hi)
    indptr = np.empty(m + 1, dtype=sub_ptr.dtype)
    indices = np.empty(sub_idx.size, dtype=sub_ptr.dtype)
    data = np.empty(sub_idx.size)
    _sparsetools.csr_tocsc(n, m, sub_ptr, sub_idx, sub_data, indptr, indices, data)
    return sp.csr_matrix((data, indices, indptr), shape=(m, n))


def _reuse_pattern(A: sp.csr_matrix, indptr: np.ndarray, indices: np.ndarray) -> sp.csr_matrix:
    """``A`` on the given (read-only) pattern arrays when they equal its own; otherwise ``A``, its pattern frozen."""
    if _same_array(A.indptr, indptr) and _same_array(A.indices, indices):
        return sp.csr_matrix((A.data, indices, indptr), shape=A.shape)
    _freeze(A.indptr, A.indices)
    return A


def _freeze(*arrays: np.ndarray) -> None:
    """Make every array and the memory it views read-only (product counts are then keyed by identity)."""
    for x in arrays:
        view: np.ndarray | None = x
        while view is not None:
            view.flags.writeable = False
            view = view.base if isinstance(view.base, np.ndarray) else None


def _same_arrays(xs: tuple[np.ndarray, ...], ys: tuple[np.ndarray, ...]) -> bool:
    """Pairwise the same index arrays: the same read-only memory, or equal content."""
    return all(
        x.dtype == y.dtype and x.size == y.size
        and ((x.ctypes.data == y.ctypes.data and _frozen(x, y)) or bool(np.array_equal(x, y)))
        for x, y in zip(xs, ys)
    )


def _structure(A: sp.csr_matrix) -> sp.csr_matrix:
    """A's pattern with every entry 1 (a product of such has all its structural entries)."""
    return sp.csr_matrix((np.ones(A.indices.size), A.indices, A.indptr), shape=A.shape)


def _same_array(x: np.ndarray, y: np.ndarray) -> bool:
    """Equal index arrays; the same memory (scipy wraps the fixed fine pattern in new views) without comparing."""
    return x.size == y.size and (x.ctypes.data == y.ctypes.data or bool(np.array_equal(x, y)))


def _strict_upper(A: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR pattern of the strict upper triangle of ``A``: (indices, indptr, positions of its entries in A.data)."""
    n = A.shape[0]
    rows = np.repeat(np.arange(n), np.diff(A.indptr))
    upper = np.flatnonzero(A.indices > rows)
    indptr = np.zeros(n + 1, dtype=A.indptr.dtype)
    np.cumsum(np.bincount(rows[upper], minlength=n), out=indptr[1:])
    return A.indices[upper], indptr, upper.astype(A.indptr.dtype)  # (positions in A's index type: half the bytes)


def _reciprocal32(c: np.ndarray) -> np.ndarray:
    """``1 / c`` in float32 (the Galerkin trigger's reference: 6e-8 relative against its 5 % threshold)."""
    return np.divide(1.0, c, out=np.empty(c.size, dtype=np.float32))


def needs_galerkin(c: np.ndarray, inv_c_galerkin: np.ndarray) -> bool:
    """True when the face conductances moved so far from those of the coarse operators that recomputing pays.

    ``inv_c_galerkin`` = 1 / (the conductances of the coarse operators); the measure is mean |c / c_galerkin - 1|.
    """
    if not c.size:
        return False
    ratio = c * inv_c_galerkin
    ratio -= 1.0
    np.abs(ratio, out=ratio)
    return bool(ratio.mean() > GALERKIN_CHANGE)
