"""The finite-volume system of eq. 10/11 and the utility Fu(grad V, Psi) of eq. 8 with its monotone envelope.

Finite volumes on cell centres, float64. A face between two cells carries the conductance
``c_f = Fu(g_f, Psi_f)``: the face gradient ``g_f`` has the compact difference ``(V_b - V_a)/h`` as its
normal part and the mean of the two cell gradients as its tangential part, ``Psi_f`` is the mean drift of
the two cells (option ``face_rule="cell-harmonic"``: harmonic mean of the cells' Fu instead). Cell gradients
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

import numpy as np
import scipy.sparse as sp
from scipy import ndimage

from ..workspace import Workspace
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


class FiniteVolumeSystem:
    """Finite-volume structure of one workspace with fixed Dirichlet cells (no per-cell loops)."""

    def __init__(self, ws: Workspace, start: tuple[int, ...], goal: tuple[int, ...], options: SolverOptions,
                 drift: np.ndarray | None = None) -> None:
        self.shape = ws.grid.shape
        self.ndim = ws.grid.ndim
        self.h = ws.grid.resolution_m
        self.options = options
        # the solve's drift Psi (ndim, *shape), |Psi| and Psi / |Psi| (0 where |Psi| <= DIRECTION_EPS max |Psi|)
        self.drift = np.zeros((self.ndim, *self.shape)) if drift is None else drift
        self.speed = np.sqrt(np.sum(self.drift * self.drift, axis=0))
        self.speed_max = float(self.speed.max(initial=0.0))
        ok = self.speed > DIRECTION_EPS * max(self.speed_max, 1e-300)
        self.unit_drift = np.where(ok, self.drift / np.where(ok, self.speed, 1.0), 0.0)
        free = ws.free
        if options.boundary == "neumann":
            labels, _ = ndimage.label(free)
            if labels[start] != labels[goal]:
                raise ValueError(f"start cell {start} is not connected to goal cell {goal} through free space")
            active = labels == labels[goal]
        else:
            active = np.ones(self.shape, dtype=bool)
        self.active = active
        self.free_active = active & free
        self.obstacle_in_system = active & ~free
        n_cells = active.size
        is_dir = np.zeros(self.shape, dtype=bool)
        is_dir[start] = True
        is_dir[goal] = True
        self.v_dir = np.zeros(self.shape)
        self.v_dir[start] = 1.0
        unknown = active & ~is_dir
        self.unknown = unknown
        # unknowns numbered red-black: the cells of even coordinate sum first, then the odd ones, each in flat order.
        # Faces join cells of opposite colours, so the matrix is [[D_r, A_rb], [A_br, D_b]] and a lexicographic
        # Gauss-Seidel sweep is a red-black one: no row depends on the row just updated (2.5x faster per sweep than
        # flat order, where each row waits for its predecessor), and a sweep smooths as well.
        cells = np.flatnonzero(unknown)
        red = np.sum(np.unravel_index(cells, self.shape), axis=0) % 2 == 0
        self.unknown_flat = np.concatenate([cells[red], cells[~red]])
        self.n = self.unknown_flat.size
        self.n_red = int(np.count_nonzero(red))
        uidx = np.full(n_cells, -1, dtype=np.int64)
        uidx[self.unknown_flat] = np.arange(self.n)
        # faces along every array axis between two active cells
        flat = np.arange(n_cells).reshape(self.shape)
        self.face_open: list[np.ndarray] = []
        fa, fb = [], []
        for ax in range(self.ndim):
            lo = [slice(None)] * self.ndim
            hi = [slice(None)] * self.ndim
            lo[ax] = slice(0, -1)
            hi[ax] = slice(1, None)
            open_ = active[tuple(lo)] & active[tuple(hi)]
            self.face_open.append(open_)
            fa.append(flat[tuple(lo)][open_])
            fb.append(flat[tuple(hi)][open_])
        self._face_counts = [f.size for f in fa]  # open faces per array axis, in the order of fa/fb
        self.fa = np.concatenate(fa)
        self.fb = np.concatenate(fb)
        self.face_obstacle = (~free.ravel()[self.fa]) | (~free.ravel()[self.fb])
        self._build_maps(uidx)
        self._full_base = np.where(self.active, self.v_dir, 1.0).ravel()  # full() fills in the unknowns
        self._open_scale = [f * (0.5 / self.h) for f in self.face_open]  # 0.5/h on open faces, 0 on closed
        self._envelopes: dict[float, np.ndarray | None] = {}  # weight -> log Fu envelope table (None: monotone)

    # -------------------------------------------------------------- assembly
    def _build_maps(self, uidx: np.ndarray) -> None:
        """The fixed CSR pattern of A and the index maps face conductance -> CSR data of A and -> b.

        Built straight from the grid, no sort: an unknown's neighbours have the other colour and, within a colour,
        unknowns are numbered in flat order, so by increasing column a row holds its lower neighbours along axes 0,
        1, ..., then its upper ones along the last axis back to axis 0, with the diagonal first in a red row and
        last in a black one (red unknowns are numbered before black ones). Each CSR entry takes ``ext[src]``,
        ext = [-c (faces), diagonal (unknowns)]; the diagonal is the sum of the conductances of a cell's open faces
        (Dirichlet neighbours included), through an incidence matrix (a CSR product streams, where a bincount
        scatters).
        """
        nf, n, shape = self.fa.size, self.n, self.shape
        uf = self.unknown_flat
        strides = [int(np.prod(shape[ax + 1:], dtype=np.int64)) for ax in range(self.ndim)]
        # face ids per cell: up[ax] = the face to the cell + e_ax, down[ax] = the face to the cell - e_ax (-1: none)
        up, down = [], []
        first = 0
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            ids = np.full(self.face_open[ax].shape, -1, dtype=np.int64)
            ids[self.face_open[ax]] = np.arange(first, first + self._face_counts[ax])
            first += self._face_counts[ax]
            u = np.full(shape, -1, dtype=np.int64)
            u[lo] = ids
            d = np.full(shape, -1, dtype=np.int64)
            d[hi] = ids
            up.append(u.ravel()[uf])
            down.append(d.ravel()[uf])
        rows = np.arange(n)
        index = np.int32 if max(n, nf + n) < np.iinfo(np.int32).max else np.int64  # scipy's index type
        # neighbour slots by increasing column: (face, column) per unknown, -1 where there is no entry
        faces = [down[ax] for ax in range(self.ndim)] + [up[ax] for ax in reversed(range(self.ndim))]
        offsets = [-strides[ax] for ax in range(self.ndim)] + [strides[ax] for ax in reversed(range(self.ndim))]
        cols = [np.where(f >= 0, uidx[np.where(f >= 0, uf + off, 0)], -1) for f, off in zip(faces, offsets)]
        red = rows < self.n_red  # the diagonal: first in a red row, last in a black one
        cols = [np.where(red, rows, -1), *cols, np.where(red, -1, rows)]
        faces = [nf + rows, *faces, nf + rows]
        # (short-axis reductions are slow in numpy: row counts as sums of the slots' masks)
        self.pattern = _csr_from_slots(cols, [c >= 0 for c in cols], (n, n), index)
        self.pattern.has_sorted_indices = True
        self._src = np.stack(faces, axis=1)[np.stack([c >= 0 for c in cols], axis=1)]
        # the diagonal's faces by increasing face id (the summation order): lower then upper face, axis by axis
        diag_faces = [f for ax in range(self.ndim) for f in (down[ax], up[ax])]
        self._diag_map = _csr_from_slots(diag_faces, [f >= 0 for f in diag_faces], (n, nf), index)
        self._diag_map.data[:] = 1.0
        # b: conductance times the Dirichlet value across the faces between an unknown and a Dirichlet cell
        ua, ub = uidx[self.fa], uidx[self.fb]
        ra, rb = np.flatnonzero((ua >= 0) & (ub < 0)), np.flatnonzero((ua < 0) & (ub >= 0))
        vd = self.v_dir.ravel()
        rhs_vals = np.concatenate([vd[self.fb[ra]], vd[self.fa[rb]]])
        self._rhs_map = sp.csr_matrix((rhs_vals, (np.concatenate([ua[ra], ub[rb]]), np.concatenate([ra, rb]))),
                                      shape=(n, nf))

    def assemble(self, c: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """A(c) and b(c) for face conductances ``c`` (one per open face): fixed CSR pattern, new data."""
        n = self.n
        ext = np.empty(c.size + n)
        np.negative(c, out=ext[: c.size])
        ext[c.size :] = self._diag_map @ c
        A = sp.csr_matrix((ext[self._src], self.pattern.indices, self.pattern.indptr), shape=(n, n))
        return A, self._rhs_map @ c

    def full(self, x: np.ndarray) -> np.ndarray:
        """V on the grid from the unknowns (inactive cells = 1)."""
        v = self._full_base.copy()
        v[self.unknown_flat] = x
        return v.reshape(self.shape)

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
            d *= self._open_scale[ax]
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
        return out

    def cell_cos(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cos(grad V, Psi) at cells and |grad V| (cos = 0 where either direction is undefined)."""
        gnorm = np.sqrt(np.einsum("i...,i...->...", g, g))
        gmax = float(gnorm.max(initial=0.0))
        dot = np.einsum("i...,i...->...", g, self.unit_drift)
        ok = gnorm > DIRECTION_EPS * max(gmax, 1e-300)
        cos = np.divide(dot, gnorm, out=np.zeros_like(dot), where=ok)
        np.clip(cos, -1.0, 1.0, out=cos)
        return cos, gnorm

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
        opt = self.options
        floor = opt.min_conductance
        if opt.utility == "harmonic" or weight == 0.0:
            fu = np.ones(self.shape)
        else:
            cos, _ = self.cell_cos(self.gradient(v))
            fu = self.utility_of_cos(cos, self.speed, weight)
        fu = np.maximum(fu, floor)
        if opt.boundary == "zero-utility":
            fu = np.where(self.obstacle_in_system, floor * OBSTACLE_CONDUCTANCE_FACTOR, fu)
        return fu

    @functools.cached_property
    def _face_drift(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean drift of the two cells at every open face: unit direction and magnitude.

        Unit direction (ndim, faces), 0 where |Psi_f| is below DIRECTION_EPS of the largest; magnitude (faces,).
        Fixed per solve; computed on first use.
        """
        d = self.drift.reshape(self.ndim, -1)
        p = d[:, self.fa]
        p += d[:, self.fb]
        p *= 0.5
        speed = np.sqrt(np.einsum("i...,i...->...", p, p))
        ok = speed > DIRECTION_EPS * max(float(speed.max(initial=0.0)), 1e-300)
        unit = np.divide(p, speed, out=np.zeros_like(p), where=ok)
        return unit, speed

    def face_gradient(self, v: np.ndarray) -> np.ndarray:
        """The gradient of V at every open face (ndim, faces; order of ``fa``/``fb``; world order).

        Normal part: the compact difference ``(V_b - V_a)/h``; tangential part: the mean of the two cell gradients.
        """
        gc = self.gradient(v)
        out = np.empty((self.ndim, self.fa.size))
        start = 0
        for ax in range(self.ndim):
            lo, hi = self._slices(ax)
            open_ = self.face_open[ax]
            stop = start + self._face_counts[ax]
            normal = self.ndim - 1 - ax
            for k in range(self.ndim):
                if k == normal:
                    out[k, start:stop] = (v[hi][open_] - v[lo][open_]) / self.h
                else:
                    out[k, start:stop] = 0.5 * (gc[k][lo][open_] + gc[k][hi][open_])
            start = stop
        return out

    def face_utility(self, v: np.ndarray, weight: float) -> np.ndarray:
        """Fu evaluated at every open face from the face gradient and the face drift."""
        opt = self.options
        if opt.utility == "harmonic" or weight == 0.0:
            c = np.ones(self.fa.size)
        else:
            g = self.face_gradient(v)
            unit, speed = self._face_drift
            gnorm = np.sqrt(np.einsum("i...,i...->...", g, g))
            ok = gnorm > DIRECTION_EPS * max(float(gnorm.max(initial=0.0)), 1e-300)
            dot = np.einsum("i...,i...->...", g, unit)
            cos = np.divide(dot, gnorm, out=np.zeros_like(dot), where=ok)
            np.clip(cos, -1.0, 1.0, out=cos)
            c = np.maximum(self.utility_of_cos(cos, speed, weight), opt.min_conductance)
        if opt.boundary == "zero-utility":
            c = np.where(self.face_obstacle, opt.min_conductance * OBSTACLE_CONDUCTANCE_FACTOR, c)
        return c

    def conductance(self, v: np.ndarray, weight: float) -> np.ndarray:
        """Face conductances c(V) by the configured rule."""
        if self.options.face_rule == "face":
            return self.face_utility(v, weight)
        return self.face_conductance(self.cell_utility(v, weight))

    def face_conductance(self, fu: np.ndarray) -> np.ndarray:
        """Harmonic mean of the two cells' Fu (> 0) at every open face (order of ``fa``/``fb``): 2 / (1/a + 1/b)."""
        inv = np.reciprocal(np.asarray(fu, dtype=np.float64).ravel())
        c = inv[self.fa]
        c += inv[self.fb]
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


def _csr_from_slots(slots: list[np.ndarray], present: list[np.ndarray], shape: tuple[int, int],
                    index: type) -> sp.csr_matrix:
    """CSR matrix with, in row r, the columns ``slots[k][r]`` where ``present[k][r]``, in slot order (data 0)."""
    counts: np.ndarray = np.zeros(shape[0], dtype=index)
    for m in present:
        counts += m
    indptr: np.ndarray = np.zeros(shape[0] + 1, dtype=index)
    np.cumsum(counts, out=indptr[1:])
    indices = np.stack(slots, axis=1)[np.stack(present, axis=1)].astype(index)
    return sp.csr_matrix((np.zeros(indices.size), indices, indptr), shape=shape)
