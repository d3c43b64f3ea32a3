"""The finite-volume system of eq. 10/11 and the utility Fu(grad V, Psi) of eq. 8 with its monotone envelope.

Finite volumes on cell centres, float64. A face between two cells carries the conductance
``c_f = Fu(g_f, Psi_f)``: the face gradient ``g_f`` has the compact difference ``(V_b - V_a)/h`` as its
normal part and the mean of the two cell gradients as its tangential part, ``Psi_f`` is the mean drift of
the two cells (option ``face_rule="cell-harmonic"``: harmonic mean of the cells' Fu instead). On a 3-D grid with
layers of another thickness (``dz != dx``) differences divide by the axis' cell size and A's face coefficients
carry the FV geometry face area / centre distance (:meth:`FiniteVolumeSystem.geometric`). Cell gradients
are the mean of the two face differences along each axis (a closed face contributes 0, the Neumann
condition). The Dirichlet rows of the start and goal cells are eliminated; the matrix ``A(c)`` is symmetric
positive definite and an M-matrix for every ``c > 0``. Free cells not connected to the goal (enclosed
pockets) are left out of the system. A and b are linear in the face conductances: their CSR data are
gathered from the conductances through fixed index maps (one pattern built once).

A utility steeper in the angle than ``MONOTONE_LOG_SLOPE`` is raised to its monotone envelope (see there),
which keeps the nonlinear problem well posed.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator
from typing import NamedTuple, cast

import numpy as np
import scipy.sparse as sp
from hpf_common.workspace import Workspace
from scipy import ndimage

from .multigrid import RedBlackMatrix, _freeze
from .options import SolverOptions

__all__ = ["FiniteVolumeSystem", "monotone_envelope", "MONOTONE_LOG_SLOPE"]

#: Fu inside obstacles for eq. 11, as a fraction of ``min_conductance`` (the paper's Fu = 0, kept > 0
#: so that the matrix stays nonsingular and the obstacle cells stay in the system).
OBSTACLE_CONDUCTANCE_FACTOR = 1e-3
#: Below this fraction of the largest |grad V| (or of the largest |Psi|) a direction is undefined and cos = 0.
DIRECTION_EPS = 1e-12
#: The flux ``Fu(grad V) grad V`` is strongly monotone (the problem is well posed; measured, the iteration then
#: converges) when ``|d log Fu / d theta| < 2`` for theta the angle between grad V and Psi: the symmetric part of
#: its Jacobian has the eigenvalues ``Fu +- |dFu/dtheta| / 2``. A utility that is steeper somewhere (the paper's
#: above w = 2/sqrt(5) = 0.894, where ``1 - w cos`` -> 0 towards the headwind direction; the ground-speed utility in
#: winds above ~0.9 va) is replaced by its monotone envelope: the smallest function above it whose log has at most
#: this slope in theta. 1.7 is the paper utility's steepest log-slope at w = 0.862 (``w / sqrt(1 - w^2)``), so the
#: paper utility at the default w = 0.85 (1.61) and every smaller weight is solved unchanged (the ground-speed
#: utility at w = 0.85 is raised once a wind exceeds 0.92 va). Measured, the six convergence drifts at 128^2 and
#: 256^2: every w = 0.95 and w = 1 solve converges in 15-35 updates with 1.7 and in 17-46 with 1.85; without the
#: envelope all twelve w = 1 solves stall near a residual of 1e-2.
MONOTONE_LOG_SLOPE = 1.7
#: Angles (0..pi) of the tabulated envelope, and (ground-speed utility) the step of its wind speeds (from 0 to the
#: largest |Psi| of the map) as a fraction of va, at most ENVELOPE_MAX_SPEEDS rows: above va the utility jumps to the
#: floor at an angle that moves with the speed, and rows va/8 apart let the interpolated envelope's slope reach 2.
ENVELOPE_ANGLES = 1025
ENVELOPE_SPEED_STEP = 1.0 / 64.0
ENVELOPE_MAX_SPEEDS = 1025
#: Entries per block of the int32 gather that fills A's data (numpy copies an index block to intp: a block bounds
#: that copy; measured 64k-1M entries equally fast).
GATHER_BLOCK = 1 << 18
#: From this many unknowns (256^2 cells) A is assembled in the red-black form without its black rows
#: (:class:`~hpf_planner.solver.multigrid.RedBlackMatrix`, 34 instead of 64 bytes a cell in 2-D) for the multigrid,
#: which holds that form from GALERKIN_BLOCK_ROWS rows on; the whole CSR is made from it where asked for. From as
#: many, the index maps are held as int8 steps (:func:`_encode_sources`); a smaller system keeps them as they are.
RED_BLACK_ROWS = 1 << 16
#: Cells per block of the unit drift Psi / |Psi|, computed block by block wherever it is used (not held).
UNIT_DRIFT_BLOCK = 1 << 15


class FiniteVolumeSystem:
    """Finite-volume structure of one workspace with fixed Dirichlet cells (no per-cell loops).

    Held per cell: a few masks, the CSR pattern of A (int32 while it fits) and the map from the face conductances to
    A's data (int8 steps, :func:`_encode_sources`). Faces are numbered axis by axis, in the flat order of
    each axis' face grid (``face_open[ax]``); the face end cells ``fa``/``fb`` are computed on demand (tests and
    benchmarks), the solve works on the face grids.
    """

    def __init__(self, ws: Workspace, start: tuple[int, ...], goal: tuple[int, ...], options: SolverOptions,
                 drift: np.ndarray | None = None) -> None:
        self.shape = ws.grid.shape
        self.ndim = ws.grid.ndim
        # cell size along every ARRAY axis ((z,) y, x); ``h`` the x one. On layers of another thickness the face
        # conductance of array axis a carries the FV geometry area_a / s_a = (prod s) / s_a^2, relative to x's
        # (h / s_a)^2: folded into A and b in :meth:`assemble` (None on an isotropic grid: nothing to scale)
        self.spacing = tuple(float(s) for s in reversed(ws.grid.spacing_m))
        self.h = ws.grid.spacing_m[0]
        weights = [(self.h / s) ** 2 for s in self.spacing]
        self.axis_weight: tuple[float, ...] | None = None if all(w == 1.0 for w in weights) else tuple(weights)
        self.options = options
        self.start, self.goal = tuple(start), tuple(goal)
        # the solve's drift Psi (ndim, *shape; the caller's array, not copied; no drift: a read-only zero view);
        # Psi / |Psi| computed on each use (:attr:`unit_drift`), |Psi| on demand (:attr:`speed`: the paper utility
        # does not use it)
        self.drift = np.broadcast_to(np.zeros(()), (self.ndim, *self.shape)) if drift is None else drift
        speed = self._drift_speed()
        self.speed_max = float(speed.max(initial=0.0))
        if options.utility != "paper":
            self.__dict__["speed"] = speed
        del speed
        free = ws.free
        if options.boundary == "neumann":
            labels, _ = ndimage.label(free)
            if labels[start] != labels[goal]:
                raise ValueError(f"start cell {start} is not connected to goal cell {goal} through free space")
            active = labels == labels[goal]
            del labels
        else:
            active = np.ones(self.shape, dtype=bool)
        self.active = active
        self._occupied = ws.occupied  # (the workspace's mask, not copied: the masks below are made from it on use)
        unknown = self.unknown
        # unknowns numbered red-black: the cells of even coordinate sum first, then the odd ones, each in flat order.
        # Faces join cells of opposite colours, so the matrix is [[D_r, A_rb], [A_br, D_b]] and a lexicographic
        # Gauss-Seidel sweep is a red-black one: no row depends on the row just updated (2.5x faster per sweep than
        # flat order, where each row waits for its predecessor), and a sweep smooths as well.
        red = unknown & (_parity(self.shape) == 0)
        self.n_red = int(np.count_nonzero(red))
        unknown_flat = np.concatenate([np.flatnonzero(red), np.flatnonzero(unknown & ~red)])
        del red
        self.n = unknown_flat.size
        # the cells of the unknowns (:attr:`unknown_flat`) as int8 steps: 1 byte a cell, not 8 (a colour's cells are
        # 1-3 apart but across obstacles); decoded block by block where used, a few ms a solve at 1024^2
        self._flat_code = _encode_sources(unknown_flat, _NO_DIAGONAL, 1, plain=unknown_flat.size < RED_BLACK_ROWS)
        # faces along every array axis between two active cells (numbered axis by axis, each in flat order)
        self.face_open: list[np.ndarray] = []
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            self.face_open.append(active[lo] & active[hi])
        self._face_counts = [int(np.count_nonzero(f)) for f in self.face_open]  # open faces per array axis
        self._all_open = [count == f.size for count, f in zip(self._face_counts, self.face_open)]
        # an axis whose faces are all open: a read-only view of True (no mask held)
        self.face_open = [np.broadcast_to(np.True_, f.shape) if everywhere else f
                          for f, everywhere in zip(self.face_open, self._all_open)]
        self.n_faces = sum(self._face_counts)
        self._build_maps(unknown_flat)
        del unknown_flat
        self._envelopes: dict[float, np.ndarray | None] = {}  # weight -> log Fu envelope table (None: monotone)

    @property
    def free_active(self) -> np.ndarray:
        """The free cells in the system (made on each use)."""
        return self.active & ~self._occupied

    @property
    def obstacle_in_system(self) -> np.ndarray:
        """The obstacle cells in the system (eq. 11; made on each use)."""
        return self.active & self._occupied

    @property
    def unknown(self) -> np.ndarray:
        """The cells whose V is solved for: the cells in the system but the start and the goal (made on each use)."""
        unknown = self.active.copy()
        unknown[self.start] = False
        unknown[self.goal] = False
        return unknown

    @property
    def unit_drift(self) -> np.ndarray:
        """Psi / |Psi| at the cells (ndim, *shape), 0 where |Psi| <= DIRECTION_EPS max |Psi|.

        Computed on each use, not held (16 bytes a cell in 2-D): the expressions of the held array it replaced,
        evaluated in place, so the same numbers.
        """
        return self._unit_drift_rows(slice(None))

    def _unit_drift_rows(self, rows: slice) -> np.ndarray:
        """:attr:`unit_drift` at the cells ``rows`` of the first grid axis (each cell's numbers on their own)."""
        drift = self.drift[:, rows]
        unit = drift * drift
        speed = np.sum(unit, axis=0)
        np.sqrt(speed, out=speed)
        off = ~(speed > DIRECTION_EPS * max(self.speed_max, 1e-300))
        calm = bool(off.any())  # (usually no calm cell: the two masked copies skipped)
        if calm:
            np.copyto(speed, 1.0, where=off)
        np.divide(drift, speed, out=unit)
        if calm:
            np.copyto(unit, 0.0, where=off)
        return unit

    @functools.cached_property
    def speed(self) -> np.ndarray:
        """|Psi| at the cells (computed on first use for the paper utility, which does not need it)."""
        return self._drift_speed()

    def _utility_speed(self) -> np.ndarray:
        """|Psi| at the cells where the utility reads it; a placeholder 0 for the paper utility, which does not."""
        return np.zeros(()) if self.options.utility == "paper" else self.speed

    def _drift_speed(self) -> np.ndarray:
        return np.sqrt(np.sum(self.drift * self.drift, axis=0))

    @property
    def v_dir(self) -> np.ndarray:
        """The Dirichlet values on the grid: 1 at the start cell, 0 elsewhere."""
        v = np.zeros(self.shape)
        v[self.start] = 1.0
        return v

    def _face_cells(self, upper: bool) -> np.ndarray:
        """Flat index of the lower (``upper=False``) or upper end cell of every open face (order of the faces)."""
        flat = np.arange(int(np.prod(self.shape))).reshape(self.shape)
        return np.concatenate([flat[self._slices(ax)[int(upper)]][self.face_open[ax]] for ax in range(self.ndim)])

    @functools.cached_property
    def fa(self) -> np.ndarray:
        """Flat index of every open face's lower cell (int64; computed on first use, the solve does not)."""
        return self._face_cells(False)

    @functools.cached_property
    def fb(self) -> np.ndarray:
        """Flat index of every open face's upper cell (the cell ``fa + stride`` along the face's axis)."""
        return self._face_cells(True)

    @functools.cached_property
    def face_obstacle(self) -> np.ndarray:
        """True at the open faces with an obstacle cell on either side (eq. 11)."""
        blocked = self.obstacle_in_system
        return self._on_faces(lambda lo, hi: blocked[lo] | blocked[hi], dtype=bool)

    def _on_faces(self, pair: Callable[[tuple[slice, ...], tuple[slice, ...]], np.ndarray],
                  dtype: type = np.float64, out: np.ndarray | None = None) -> np.ndarray:
        """``pair(lo, hi)`` (a grid over one axis' faces) at the open faces, axis by axis (the face order)."""
        out = np.empty(self.n_faces, dtype=dtype) if out is None else out
        start = 0
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            stop = start + self._face_counts[ax]
            values = pair(lo, hi)
            if self._all_open[ax]:
                out[start:stop] = values.ravel()
            else:
                out[start:stop] = values[self.face_open[ax]]
            del values  # (not held while the next axis' values are computed)
            start = stop
        return out

    # -------------------------------------------------------------- assembly
    @property
    def unknown_flat(self) -> np.ndarray:
        """The flat index of every unknown's cell (intp; the red cells first, each colour in flat order).

        Decoded on each use (tests, benchmarks); the solve decodes it block by block (:meth:`_unknown_cells`).
        """
        out = np.empty(self.n, dtype=np.intp)
        for k, cells in self._unknown_cells():
            out[k : k + cells.size] = cells
        return out

    def _unknown_cells(self) -> Iterator[tuple[int, np.ndarray]]:
        """``(k, unknown_flat[k : k + m])`` block by block (a block is valid until the next one is made)."""
        return _decode_sources(self._flat_code, self.n)

    def _build_maps(self, uf: np.ndarray) -> None:
        """The fixed CSR pattern of A and the index map face conductance -> CSR data of A; b's few terms.

        Built straight from the grid, no sort: an unknown's neighbours have the other colour and, within a colour,
        unknowns are numbered in flat order, so by increasing column a row holds its lower neighbours along axes 0,
        1, ..., then its upper ones along the last axis back to axis 0, with the diagonal first in a red row and
        last in a black one (red unknowns are numbered before black ones). Each CSR entry takes ``ext[src]``,
        ext = [-c (faces), diagonal (unknowns)]; the diagonal is the sum of the conductances of a cell's open faces
        (Dirichlet neighbours included), summed on the grid (:meth:`_diagonal`).
        """
        nf, n, shape = self.n_faces, self.n, self.shape
        index = np.int32 if max(n, nf + n) < np.iinfo(np.int32).max else np.int64  # scipy's index type
        uidx = np.full(shape, -1, dtype=index)  # unknown number of every cell, -1: none
        uidx.ravel()[uf] = np.arange(n, dtype=index)
        # per unknown and per neighbour slot (ax, side): the face to that neighbour and the neighbour's unknown number
        # (-1: no face, or a Dirichlet neighbour); b's terms: the faces from the start cell to an unknown neighbour
        up_face, down_face, up_col, down_col = [], [], [], []
        self._rhs_rows, self._rhs_faces = [], []
        first = 0
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            ids = np.full(self.face_open[ax].shape, -1, dtype=index)  # face id by its lower cell
            ids[self.face_open[ax]] = np.arange(first, first + self._face_counts[ax], dtype=index)
            first += self._face_counts[ax]
            grid = np.full(shape, -1, dtype=index)
            grid[lo] = ids  # the face to the cell + e_ax
            up_face.append(grid.ravel()[uf])
            grid[lo] = uidx[hi]
            up_col.append(grid.ravel()[uf])
            grid.fill(-1)
            grid[hi] = ids  # the face to the cell - e_ax
            down_face.append(grid.ravel()[uf])
            grid[hi] = uidx[lo]
            down_col.append(grid.ravel()[uf])
            for step in (-1, 1):
                nb = list(self.start)
                nb[ax] += step
                if 0 <= nb[ax] < shape[ax] and uidx[tuple(nb)] >= 0:
                    lower = tuple(min(a, b) for a, b in zip(nb, self.start))
                    self._rhs_rows.append(int(uidx[tuple(nb)]))
                    self._rhs_faces.append(int(ids[lower]))
            del ids, grid
        del uidx
        rows: np.ndarray = np.arange(n, dtype=index)
        red = rows < self.n_red  # the diagonal: first in a red row, last in a black one
        cols = [np.where(red, rows, -1), *down_col, *reversed(up_col), np.where(red, -1, rows)]
        faces = [nf + rows, *down_face, *reversed(up_face), nf + rows]
        del red, down_col, up_col
        # (short-axis reductions are slow in numpy: row counts as sums of the slots' masks)
        present = [c >= 0 for c in cols]
        nr = self.n_red
        if n >= RED_BLACK_ROWS and 0 < nr < n:
            # a large system: A in the red-black form (:class:`RedBlackMatrix`), A_rb's pattern and faces only (the
            # red rows' off-diagonal slots; their columns are black ones, counted from the first black row)
            slots = slice(1, -1)
            self.pattern: CsrPattern | None = None
            self.red_black_pattern: CsrPattern | None = _pattern_from_slots(
                [c[:nr] - nr for c in cols[slots]], [m[:nr] for m in present[slots]], nr, index)
            del cols
            src = np.stack([f[:nr] for f in faces[slots]], axis=1)[np.stack([m[:nr] for m in present[slots]], axis=1)]
            width = 2 * self.ndim
        else:
            self.pattern = _pattern_from_slots(cols, present, n, index)
            self.red_black_pattern = None
            del cols
            src = np.stack(faces, axis=1)[np.stack(present, axis=1)]
            width = 2 * self.ndim + 1
        del faces, present
        self._src_size = src.size
        # (int8: 5 bytes a cell in 2-D, not 20; a small system's as they are)
        self._src_code = _encode_sources(src, nf, width, plain=n < RED_BLACK_ROWS)
        del src
        # b: the conductance of each face from the start cell (V = 1) to an unknown (a cell meets the start through
        # one face at most; the goal's faces add V = 0)

    @property
    def _src(self) -> np.ndarray:
        """The face of every CSR entry of A (a diagonal entry's: any face; decoded whole, for tests)."""
        out = np.empty(self._src_size, dtype=self._src_code.index)
        for k, src in _decode_sources(self._src_code, self._src_size):
            out[k : k + src.size] = src
        return out

    def _diagonal(self, c: np.ndarray, out: np.ndarray) -> None:
        """The diagonal of A(c) into ``out`` (one per unknown): the sum of the conductances of each cell's faces.

        Summed on the grid in the order lower then upper face, axis by axis (that of increasing face id; a missing
        face adds an exact 0).
        """
        d = np.zeros(self.shape)
        start = 0
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            stop = start + self._face_counts[ax]
            if self._all_open[ax]:
                cf = c[start:stop].reshape(self.face_open[ax].shape)
            else:
                cf = np.zeros(self.face_open[ax].shape)
                cf[self.face_open[ax]] = c[start:stop]
            d[hi] += cf  # the face below the cell
            d[lo] += cf  # the face above it
            start = stop
        flat = d.ravel()
        for k, cells in self._unknown_cells():
            np.take(flat, cells, out=out[k : k + cells.size], mode="clip")  # ("raise" is 10x slower with out=)

    def assemble(self, c: np.ndarray, out: sp.csr_matrix | None = None) -> tuple[sp.csr_matrix, np.ndarray]:
        """A(c) and b(c) for face conductances ``c`` (one per open face): fixed CSR pattern, new data.

        With ``out`` (a matrix from an earlier call, no longer needed), its data array is overwritten and it is
        returned as A.
        """
        n, nf = self.n, self.n_faces
        if self.axis_weight is not None:
            c = self.geometric(c)
        if self.red_black_pattern is not None:  # (the red-black form where asked for: typed as the CSR, whose
            return cast(tuple[sp.csr_matrix, np.ndarray], self._assemble_red_black(c, out))  # @ and shape it has)
        diagonal = np.empty(n)
        self._diagonal(c, diagonal)
        size = self._src_size
        pattern = self.pattern
        assert pattern is not None
        if (out is not None and out.data.size == size and out.indices.ctypes.data == pattern.indices.ctypes.data
                and out.indptr.ctypes.data == pattern.indptr.ctypes.data):
            data = out.data
        else:
            data = np.empty(size)
        # every entry ext[src] for ext = [-c, diagonal], without ext: -c[src] (src decoded block by block; a diagonal
        # entry's is any face), then the diagonal entries, first in a red row and last in a black one
        if nf:
            for k, src in _decode_sources(self._src_code, size):  # (int32 blocks bound numpy's intp copy)
                block = data[k : k + src.size]
                np.take(c, src, out=block, mode="clip")
                np.negative(block, out=block)
        indptr, nr = pattern.indptr, self.n_red
        for lo in range(0, n, GATHER_BLOCK):
            hi = min(n, lo + GATHER_BLOCK)
            if lo < nr:  # (positions as intp: numpy's index type, converted once)
                data[indptr[lo : min(hi, nr)].astype(np.intp)] = diagonal[lo : min(hi, nr)]
            if hi > nr:
                last = indptr[max(lo, nr) + 1 : hi + 1].astype(np.intp)
                last -= 1
                data[last] = diagonal[max(lo, nr) : hi]
        del diagonal
        if out is not None and data is out.data:
            A = out
        else:
            A = sp.csr_matrix((data, pattern.indices, pattern.indptr), shape=(n, n))
        return A, self._rhs(c)

    def _rhs(self, c: np.ndarray) -> np.ndarray:
        b = np.zeros(self.n)
        b[self._rhs_rows] = c[self._rhs_faces]
        return b

    def _assemble_red_black(self, c: np.ndarray, out: object) -> tuple[sp.csr_matrix | RedBlackMatrix, np.ndarray]:
        """:meth:`assemble` of a large system (A in the red-black form).

        Into ``out`` when it is a :class:`RedBlackMatrix` of this system (returned as A); otherwise the whole CSR
        (the arrays of a small system's), offered to the multigrid in the red-black form (``red_black_pattern``,
        the pattern of A_rb: its hierarchy then holds that form, :meth:`Multigrid.lean`).
        """
        pattern = self.red_black_pattern
        assert pattern is not None
        if isinstance(out, RedBlackMatrix) and out.indices is pattern.indices and out.indptr is pattern.indptr:
            A = out
        else:
            A = RedBlackMatrix(np.empty(self.n), pattern.indptr, pattern.indices, np.empty(pattern.indices.size),
                               self.n_red)
        self._diagonal(c, A.diag)
        if self.n_faces:  # A_rb's entries: -c of their faces
            for k, src in _decode_sources(self._src_code, self._src_size):
                block = A.data[k : k + src.size]
                np.take(c, src, out=block, mode="clip")
                np.negative(block, out=block)
        b = self._rhs(c)
        if A is out:
            return A, b
        whole = A.tocsr()
        del A
        _freeze(whole.indptr, whole.indices)
        whole.red_black_pattern = (pattern.indptr, pattern.indices)
        return whole, b

    def geometric(self, c: np.ndarray) -> np.ndarray:
        """Face conductances times the FV geometry of their axis, ``(h / s_a)^2`` (a copy; ``c`` on a cubic grid)."""
        if self.axis_weight is None:
            return c
        out = np.array(c, dtype=np.float64)
        start = 0
        for ax, weight in enumerate(self.axis_weight):
            stop = start + self._face_counts[ax]
            out[start:stop] *= weight
            start = stop
        return out

    def full(self, x: np.ndarray) -> np.ndarray:
        """V on the grid from the unknowns (inactive cells = 1, the start 1, the goal 0)."""
        v = np.ones(self.shape)
        v[self.goal] = 0.0
        flat = v.ravel()
        values = np.broadcast_to(np.asarray(x, dtype=np.float64), (self.n,))
        for k, cells in self._unknown_cells():
            flat[cells] = values[k : k + cells.size]
        return v

    def unknowns_of(self, v: np.ndarray) -> np.ndarray:
        """The unknowns' values of a grid array (the inverse of :meth:`full` on the unknowns)."""
        flat = np.asarray(v).ravel()
        out = np.empty(self.n, dtype=flat.dtype)
        for k, cells in self._unknown_cells():
            out[k : k + cells.size] = flat[cells]
        return out

    # -------------------------------------------------------------- Fu(grad V)
    def _slices(self, ax: int) -> tuple[tuple[slice, ...], tuple[slice, ...]]:
        lo = [slice(None)] * self.ndim
        hi = [slice(None)] * self.ndim
        lo[ax] = slice(0, -1)
        hi[ax] = slice(1, None)
        return tuple(lo), tuple(hi)

    def gradient(self, v: np.ndarray) -> np.ndarray:
        """Cell gradient (ndim, *shape) in world (x, y[, z]) order; closed faces count as 0."""
        out = np.empty((self.ndim, *self.shape))
        for ax in range(self.ndim):
            d = np.diff(v, axis=ax)
            d *= 0.5 / self.spacing[ax]
            if not self._all_open[ax]:
                d *= self.face_open[ax]  # closed faces count 0 (a product, as the old float mask: the same zeros)
            g = out[self.ndim - 1 - ax]
            # g = d padded by a zero face on both ends along ax, the two faces of every cell summed
            if self.shape[ax] < 2:
                g.fill(0.0)
                continue

            def along(sl: slice, ax: int = ax) -> tuple[slice, ...]:
                return tuple(sl if k == ax else slice(None) for k in range(self.ndim))

            np.add(d[along(slice(0, -1))], d[along(slice(1, None))], out=g[along(slice(1, -1))])
            g[along(slice(0, 1))] = d[along(slice(0, 1))]
            g[along(slice(-1, None))] = d[along(slice(-1, None))]
            del d  # (not held while the next axis' differences are taken)
        return out

    def cell_cos(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cos(grad V, Psi) at cells and |grad V| (cos = 0 where either direction is undefined)."""
        gnorm, dot = self._norm_and_dot(g)
        return _cos_in_place(dot, gnorm), gnorm

    def _norm_and_dot(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """|grad V| and grad V . Psi / |Psi| at cells, from the cell gradient ``g``."""
        gnorm = np.sqrt(np.einsum("i...,i...->...", g, g))
        dot = np.empty(self.shape)
        step = max(1, UNIT_DRIFT_BLOCK // max(1, math.prod(self.shape[1:])))  # rows of cells per block
        for lo in range(0, self.shape[0], step):  # the unit drift of a block of rows at a time (not held)
            rows = slice(lo, lo + step)
            np.einsum("i...,i...->...", g[:, rows], self._unit_drift_rows(rows), out=dot[rows])
        return gnorm, dot

    def raw_utility_of_cos(self, cos: np.ndarray, speed: np.ndarray, weight: float) -> np.ndarray:
        """Fu as a function of cos(grad V, Psi) (eq. 8 scaled to Fu = 1 in still air, or ground speed), unfloored."""
        if self.options.utility == "paper":
            # eq. 8, (1 - w cos)/2, times K = 2 so that the harmonic limit is Fu = 1; only ratios matter
            return 1.0 - weight * cos
        va = self.options.airspeed_mps
        along = -speed * cos  # drift component along the motion direction -grad V
        disc = va * va - speed * speed * (1.0 - cos * cos)
        gs = along + np.sqrt(np.maximum(disc, 0.0))
        ratio = np.where((disc >= 0.0) & (gs > 0.0), gs / va, 0.0)
        return 1.0 - weight + weight * ratio

    def _envelope_table(self, weight: float) -> np.ndarray | None:
        """Log of the floored utility's monotone envelope on (wind speeds, angles); None if nothing is raised."""
        if weight not in self._envelopes:
            theta = np.linspace(0.0, math.pi, ENVELOPE_ANGLES)
            if self.options.utility == "paper":
                speeds = np.zeros(1)
            else:
                step = ENVELOPE_SPEED_STEP * self.options.airspeed_mps
                rows = min(ENVELOPE_MAX_SPEEDS, max(2, math.ceil(self.speed_max / step) + 1))
                speeds = np.linspace(0.0, self.speed_max, rows)
            raw = self.raw_utility_of_cos(np.cos(theta)[None, :], speeds[:, None], weight)
            log_raw = np.log(np.maximum(raw, self.options.min_conductance))
            env = monotone_envelope(log_raw, theta[1] - theta[0])
            self._envelopes[weight] = env if np.any(env > log_raw + 1e-12) else None
        return self._envelopes[weight]

    def utility_of_cos(self, cos: np.ndarray, speed: np.ndarray, weight: float) -> np.ndarray:
        """Fu as a function of cos(grad V, Psi), unfloored.

        Raised to its monotone envelope where it is steeper than MONOTONE_LOG_SLOPE (see there).
        """
        raw = self.raw_utility_of_cos(cos, speed, weight)
        table = self._envelope_table(weight)
        if table is None:
            return raw
        # bilinear in (wind speed, angle) of the log table (callers pass a finite cos; NaN would index out of it)
        pos = np.arccos(np.nan_to_num(np.clip(cos, -1.0, 1.0))) * ((table.shape[1] - 1) / math.pi)
        i = np.minimum(pos.astype(np.intp), table.shape[1] - 2)
        t = pos - i
        smax = self.speed_max
        if table.shape[0] == 1 or smax <= 0.0:
            row = table[0]
            log_env = row[i] * (1.0 - t) + row[i + 1] * t
        else:
            spos = np.clip(speed * ((table.shape[0] - 1) / smax), 0.0, table.shape[0] - 1)
            j = np.minimum(spos.astype(np.intp), table.shape[0] - 2)
            u = spos - j
            flat = table.ravel()
            k = j * table.shape[1] + i
            n = table.shape[1]
            log_env = ((flat[k] * (1.0 - t) + flat[k + 1] * t) * (1.0 - u)
                       + (flat[k + n] * (1.0 - t) + flat[k + n + 1] * t) * u)
        return np.maximum(raw, np.exp(log_env))

    def cell_utility(self, v: np.ndarray, weight: float) -> np.ndarray:
        """Fu at cells from the current V (eq. 8 or ground speed), floored; obstacles per eq. 11."""
        return self._cell_utility(lambda: self.gradient(v), weight)

    def _cell_utility(self, gradient: Callable[[], np.ndarray], weight: float) -> np.ndarray:
        """:meth:`cell_utility` from ``gradient()``, the cell gradient of V (called only if needed)."""
        opt = self.options
        floor = opt.min_conductance
        if opt.utility == "harmonic" or weight == 0.0:
            fu = np.ones(self.shape)
        else:
            g = gradient()
            gnorm, cos = self._norm_and_dot(g)
            del g  # (the temporaries of Fu are the solve's largest between its Galerkin updates)
            _cos_in_place(cos, gnorm)
            del gnorm
            if opt.utility == "paper" and self._envelope_table(weight) is None:
                fu = np.multiply(cos, weight, out=cos)  # 1 - w cos (raw_utility_of_cos) in place: the same numbers
                np.subtract(1.0, fu, out=fu)
            else:
                fu = self.utility_of_cos(cos, self._utility_speed(), weight)  # a new array
            del cos
        np.maximum(fu, floor, out=fu)
        if opt.boundary == "zero-utility":
            np.copyto(fu, floor * OBSTACLE_CONDUCTANCE_FACTOR, where=self.obstacle_in_system)
        return fu

    @functools.cached_property
    def _face_drift(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean drift of the two cells at every open face: unit direction and magnitude.

        Unit direction (ndim, faces), 0 where |Psi_f| is below DIRECTION_EPS of the largest; magnitude (faces,).
        Fixed per solve; computed on first use.
        """
        # laid out face by face (the layout of the gather this replaced: einsum's sums over three components
        # round by layout)
        p = np.empty((self.n_faces, self.ndim)).T
        for k in range(self.ndim):
            self._on_faces(functools.partial(_pair_sum, self.drift[k]), out=p[k])
        p *= 0.5
        speed = np.sqrt(np.einsum("i...,i...->...", p, p))
        ok = speed > DIRECTION_EPS * max(float(speed.max(initial=0.0)), 1e-300)
        unit = np.divide(p, speed, out=np.zeros_like(p), where=ok)
        return unit, speed

    def face_gradient(self, v: np.ndarray) -> np.ndarray:
        """The gradient of V at every open face (ndim, faces; order of ``fa``/``fb``; world order).

        Normal part: the compact difference ``(V_b - V_a)/s_a`` (s_a the cell size along the face's axis); tangential
        part: the mean of the two cell gradients.
        """
        gc = self.gradient(v)
        out = np.empty((self.ndim, self.n_faces))
        start = 0
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            open_ = self.face_open[ax]
            stop = start + self._face_counts[ax]
            normal = self.ndim - 1 - ax
            for k in range(self.ndim):
                if k == normal:
                    out[k, start:stop] = (v[hi][open_] - v[lo][open_]) / self.spacing[ax]
                else:
                    out[k, start:stop] = 0.5 * (gc[k][lo][open_] + gc[k][hi][open_])
            start = stop
        return out

    def face_utility(self, v: np.ndarray, weight: float) -> np.ndarray:
        """Fu evaluated at every open face from the face gradient and the face drift."""
        return self._face_utility(lambda: self.face_gradient(v), weight)

    def _face_utility(self, face_gradient: Callable[[], np.ndarray], weight: float) -> np.ndarray:
        """:meth:`face_utility` from ``face_gradient()``, the face gradient of V (called only if needed)."""
        opt = self.options
        if opt.utility == "harmonic" or weight == 0.0:
            c = np.ones(self.n_faces)
        else:
            g = face_gradient()
            unit, speed = self._face_drift
            gnorm = np.sqrt(np.einsum("i...,i...->...", g, g))
            cos = np.einsum("i...,i...->...", g, unit)
            del g  # (the temporaries of Fu in place from here: the same numbers)
            _cos_in_place(cos, gnorm)
            del gnorm
            if opt.utility == "paper" and self._envelope_table(weight) is None:
                c = np.multiply(cos, weight, out=cos)  # 1 - w cos (raw_utility_of_cos)
                np.subtract(1.0, c, out=c)
            else:
                c = self.utility_of_cos(cos, speed, weight)
            del cos
            np.maximum(c, opt.min_conductance, out=c)
        if opt.boundary == "zero-utility":
            np.copyto(c, opt.min_conductance * OBSTACLE_CONDUCTANCE_FACTOR, where=self.face_obstacle)
        return c

    def conductance(self, v: np.ndarray, weight: float) -> np.ndarray:
        """Face conductances c(V) by the configured rule."""
        if self.options.face_rule == "face":
            return self.face_utility(v, weight)
        return self.face_conductance(self.cell_utility(v, weight))

    def conductance_of(self, x: np.ndarray, weight: float) -> np.ndarray:
        """:meth:`conductance` of the V of the unknowns ``x`` (:meth:`full`), its temporaries dropped early."""
        if self.options.face_rule == "face":
            return self._face_utility(lambda: self.face_gradient(self.full(x)), weight)
        fu = self._cell_utility(lambda: self.gradient(self.full(x)), weight)  # (V dropped once differenced)
        return self._harmonic_faces(np.reciprocal(fu, out=fu))  # (fu is this call's own: 1/Fu in its place)

    def face_conductance(self, fu: np.ndarray) -> np.ndarray:
        """Harmonic mean of the two cells' Fu (> 0) at every open face (the face order): 2 / (1/a + 1/b)."""
        return self._harmonic_faces(np.reciprocal(np.asarray(fu, dtype=np.float64).reshape(self.shape)))

    def _harmonic_faces(self, inv: np.ndarray) -> np.ndarray:
        """2 / (1/a + 1/b) at every open face from ``inv`` = 1/Fu at the cells."""
        inv = inv.reshape(self.shape)
        c = self._on_faces(lambda lo, hi: np.add(inv[lo], inv[hi]))
        np.divide(2.0, c, out=c)
        return c


def monotone_envelope(log_fu: np.ndarray, step: float, slope: float = MONOTONE_LOG_SLOPE) -> np.ndarray:
    """The smallest function >= ``log_fu`` (last axis: equally spaced angles, ``step`` apart) with slope <= ``slope``.

    ``out[k] = max_j (log_fu[j] - slope |k - j| step)``, by a running maximum in each direction.
    """
    lf = np.asarray(log_fu, dtype=np.float64)
    ramp = slope * step * np.arange(lf.shape[-1])
    forward = np.maximum.accumulate(lf + ramp, axis=-1) - ramp
    backward = (np.maximum.accumulate((lf - ramp)[..., ::-1], axis=-1))[..., ::-1] + ramp
    return np.maximum(forward, backward)


class CsrPattern(NamedTuple):
    """A CSR sparsity pattern: column indices and row pointers (read-only)."""

    indices: np.ndarray
    indptr: np.ndarray


def _pattern_from_slots(slots: list[np.ndarray], present: list[np.ndarray], rows: int, index: type) -> CsrPattern:
    """The CSR pattern with, in row r, the columns ``slots[k][r]`` where ``present[k][r]``, in slot order."""
    counts: np.ndarray = np.zeros(rows, dtype=index)
    for m in present:
        counts += m
    indptr: np.ndarray = np.zeros(rows + 1, dtype=index)
    np.cumsum(counts, out=indptr[1:])
    indices = np.stack(slots, axis=1)[np.stack(present, axis=1)].astype(index, copy=False)
    indices.flags.writeable = False  # shared by every A(c); the multigrid keys its product counts by identity
    indptr.flags.writeable = False
    return CsrPattern(indices, indptr)


#: :func:`_encode_sources` of a sequence with no diagonal entries
_NO_DIAGONAL = int(np.iinfo(np.int64).max)


class _SourceCode(NamedTuple):
    """The face of every CSR entry of A, as int8 steps along every ``width``-th entry (:func:`_encode_sources`)."""

    steps: np.ndarray  # int8, padded to a multiple of width
    where: np.ndarray  # (intp) the entries whose step does not fit int8 (their step there is 0), increasing
    jumps: np.ndarray  # (index type) their steps
    width: int
    index: type
    plain: np.ndarray | None = None  # a small system's faces as they are (read-only; no steps), else None


def _encode_sources(src: np.ndarray, n_faces: int, width: int, *, plain: bool = False) -> _SourceCode:
    """``src`` (the face of every CSR entry, >= n_faces: a diagonal entry, whose face does not matter) as steps.

    ``plain``: kept as it is instead (a diagonal entry's face: the last face), for a small system, where the steps
    would save little memory and their decoding costs time (8-17 % of a solve at 200^2-256^2).

    Laid out as rows of ``width`` entries (2 ndim + 1: a full row of A), an entry's face is the one ``width`` entries
    before plus a step: where A's rows are full, that is the same neighbour of the previous unknown of its colour, a
    step of 0-2 faces. A diagonal entry takes the face before it (step 0). The steps that do not fit int8 (rows that
    are not full, a new grid row, the other colour) are kept apart: measured at 1024^2, 0.2-0.8 % of the entries.
    Encoded block by block (no copy of ``src`` held).
    """
    index = src.dtype.type
    size = src.size
    if plain:
        kept = np.minimum(src, max(n_faces - 1, 0)) if size else src.copy()
        kept.flags.writeable = False
        none = np.zeros(0, dtype=np.intp)
        return _SourceCode(np.zeros(0, dtype=np.int8), none, none.astype(index), width, index, kept)
    padded = size + (-size) % width
    steps = np.zeros(padded, dtype=np.int8)
    where: list[np.ndarray] = [np.zeros(0, dtype=np.intp)]
    jumps: list[np.ndarray] = [np.zeros(0, dtype=index)]
    carry = np.zeros(width, dtype=np.int64)  # the faces of the row before the block
    rows = max(1, GATHER_BLOCK // width)
    for k in range(0, padded, rows * width):
        stop = min(padded, k + rows * width)
        block = np.zeros(stop - k, dtype=np.int64)
        valid = min(size, stop) - k
        block[:valid] = src[k : k + valid]
        faces = block.reshape(-1, width)
        diagonal = faces >= n_faces
        diagonal.ravel()[valid:] = True  # (the padding as a diagonal: step 0)
        if diagonal.any():
            # a diagonal entry's face: the last face above it in its column (the carry before the block)
            last = np.where(diagonal, -1, np.arange(faces.shape[0])[:, None])
            np.maximum.accumulate(last, axis=0, out=last)
            filled = np.take_along_axis(faces, np.maximum(last, 0), axis=0)
            np.copyto(filled, np.broadcast_to(carry, filled.shape), where=last < 0)
            del last
        else:  # (no diagonal entry in the block: the faces themselves)
            filled = faces
        del diagonal
        step = np.empty_like(filled)
        step[0] = filled[0] - carry
        np.subtract(filled[1:], filled[:-1], out=step[1:])
        carry = filled[-1].copy()
        step = step.ravel()
        big = np.flatnonzero((step < -128) | (step > 127))
        where.append(big + k)
        jumps.append(step[big].astype(index))
        step[big] = 0
        steps[k:stop] = step
    return _SourceCode(steps, np.concatenate(where).astype(np.intp), np.concatenate(jumps).astype(index), width, index)


def _decode_sources(code: _SourceCode, size: int) -> Iterator[tuple[int, np.ndarray]]:
    """``(k, src[k : k + m])`` block by block (about GATHER_BLOCK entries, index type) from :func:`_encode_sources`."""
    if code.plain is not None:  # (a small system's: one block, as kept)
        if size > 0:
            yield 0, code.plain[:size]
        return
    width, index = code.width, code.index
    rows = max(1, GATHER_BLOCK // width)
    buffer: np.ndarray = np.empty(rows * width, dtype=index)  # (reused: a block is valid until the next)
    carry: np.ndarray = np.zeros(width, dtype=index)
    first = 0
    for k in range(0, code.steps.size, rows * width):
        stop = min(code.steps.size, k + rows * width)
        block = buffer[: stop - k]
        np.copyto(block, code.steps[k:stop])
        last = int(np.searchsorted(code.where, stop))
        block[code.where[first:last] - k] = code.jumps[first:last]
        first = last
        faces = block.reshape(-1, width)
        faces[0] += carry
        np.cumsum(faces, axis=0, out=faces)
        carry = faces[-1].copy()
        valid = min(size, stop) - k
        if valid > 0:
            yield k, block[:valid]


def _cos_in_place(dot: np.ndarray, gnorm: np.ndarray) -> np.ndarray:
    """``dot / gnorm`` clipped to [-1, 1] into ``dot``; 0 where |grad V| is below DIRECTION_EPS of its largest."""
    ok = gnorm > DIRECTION_EPS * max(float(gnorm.max(initial=0.0)), 1e-300)
    np.divide(dot, gnorm, out=dot, where=ok)
    np.copyto(dot, 0.0, where=~ok)
    np.clip(dot, -1.0, 1.0, out=dot)
    return dot


def _pair_sum(grid: np.ndarray, lo: tuple[slice, ...], hi: tuple[slice, ...]) -> np.ndarray:
    """``grid[lo] + grid[hi]``: the two cells of every face along one axis."""
    return np.add(grid[lo], grid[hi])


def _parity(shape: tuple[int, ...]) -> np.ndarray:
    """The coordinate sum of every cell modulo 2 (uint8 grid)."""
    total = np.zeros(shape, dtype=np.uint8)
    for ax, size in enumerate(shape):
        along = [1] * len(shape)
        along[ax] = size
        total ^= (np.arange(size) & 1).astype(np.uint8).reshape(along)
    return total
