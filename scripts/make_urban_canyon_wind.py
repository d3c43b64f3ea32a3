"""Write the urban_canyon scenario's wind: ``src/drift_forecast/config/maps/terrain/urban_canyon_wind.npz``.

A diagnostic, mass-consistent urban wind over the sixteen blocks of ``urban.yaml`` (the Roeckle / QUIC-URB
approach: an empirical first guess around the buildings, then the nearest divergence-free flow):

1. **Approach flow**: a west-south-westerly (blowing TOWARD ``DIRECTION_DEG`` = 20 degrees north of east) with the
   urban power law ``U(z) = U_REF (z / 100 m)^0.3`` above the street level (3.4 m/s at 10 m, 4.8 at 30 m, 6.0 at
   100 m, 6.3 at 120 m).
2. **Lee shelter per component** (Roeckle's cavity and wake, along each horizontal axis): a free cell's x (y)
   component is the approach flow's unless a building taller than the cell stands upwind of it along x (y) within
   the wake ellipse ``(d / 3 L_r)^2 + (z / H)^2 < 1`` (``d`` the distance to that building's lee wall, ``H`` its
   roof). Inside it the component is ``-0.2 (1 - d / L_r)`` of the approach flow in the cavity (``d < L_r``: the
   weak reversed flow of a street vortex) and ``1 - (L_r / d)^1.5`` of it in the wake. ``L_r = 1.8 W / ((L / H)^0.3
   (1 + 0.24 W / H))`` (Fackrell 1984, the cavity length of a block of width ``W`` across and length ``L`` along
   the component: 59 m behind a 30 m block, 105 m behind a 90 m one). So in a street ALONG a component the
   component passes (the street is open upwind) and the other one, across the street, is sheltered by the
   buildings beside it: the canyon flow turns along the street (channelling); a street across the wind is a
   sheltered cavity; the flow over a lower roof behind a taller block is a wake.
3. **Roof layer**: above a roof the flow restarts, ``min(1, ((z - H) / 20 m)^0.3)`` of the above.
4. **Mass consistency** (Sherman 1978): ``u = u0 + grad(lambda)`` with ``div u = 0`` on a staggered grid of the
   map's 10 m cells (no flow through the walls, the roofs and the street level; lambda = 0 on the open sides and
   the top of a domain padded by 100 m around the map and up to 240 m), solved with AMG + CG. The blocked flow
   goes round the blocks and over them: faster along the streets in the wind, updrafts at the windward walls.

The result, interpolated to the cell centres of ``urban.yaml``'s voxels (zero inside the buildings; the face next
to a wall counts zero, so the cells along a wall are slower), is a 3-D template ``(u, v, w)`` on that grid: the
planner, the controller's forecast and the simulator's truth fly the same wind. Deterministic (no random draw).
Run from the repository root::

    .venv/bin/python scripts/make_urban_canyon_wind.py
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyamg
import scipy.sparse as sp
from drift_forecast.sources import save_npz
from drift_forecast.terrain import load_terrain
from hpf_common.template import DriftTemplate

TERRAIN = Path("src/drift_forecast/config/maps/terrain")
OUT = TERRAIN / "urban_canyon_wind.npz"
U_REF_MPS, REFERENCE_M, EXPONENT = 6.0, 100.0, 0.3
DIRECTION_DEG = 20.0  # toward, counter-clockwise from east (ENU): a west-south-westerly
CAVITY_REVERSED = 0.2  # the reversed flow at a lee wall, fraction of the approach flow
WAKE_LENGTHS = 3.0  # the wake ends at 3 cavity lengths
ROOF_LAYER_M, ROOF_EXPONENT = 20.0, 0.3
PAD_CELLS, TOP_M = 10, 240.0
BLOCK_M = 60.0  # the blocks' side (W and L of Fackrell's formula)


def approach_speed(z_m: np.ndarray) -> np.ndarray:
    """U(z), m/s: the power law above the street level (0 at and below it)."""
    return U_REF_MPS * (np.maximum(z_m, 0.0) / REFERENCE_M) ** EXPONENT


def cavity_length_m(height_m: np.ndarray, width_m: float = BLOCK_M, length_m: float = BLOCK_M) -> np.ndarray:
    """Fackrell's (1984) lee cavity length of a block, m."""
    h = np.maximum(height_m, 1e-6)
    return 1.8 * width_m / ((length_m / h) ** 0.3 * (1.0 + 0.24 * width_m / h))


def lee_factor(solid: np.ndarray, roof_m: np.ndarray, z_m: np.ndarray, h: float, axis: int, sign: int) -> np.ndarray:
    """The shelter factor of the component along ``axis`` (2 = x, 1 = y) blowing toward ``sign``, per cell.

    Marching upwind from every cell along the axis at its own height: the first solid cell is the building that
    shelters it (its roof ``roof_m`` of that column); none within the domain = 1.
    """
    n = solid.shape[axis]
    dist = np.full(solid.shape, np.inf)  # from each cell centre to the lee wall of the first solid cell upwind
    roof = np.zeros(solid.shape)  # that solid cell's roof
    plane = [s for a, s in enumerate(solid.shape) if a != axis]
    last_wall = np.full(plane, -1, dtype=int)
    last_roof = np.zeros(plane)
    roof3 = np.broadcast_to(roof_m, solid.shape)
    for idx in (range(n) if sign > 0 else range(n - 1, -1, -1)):
        sl = [slice(None)] * 3
        sl[axis] = idx
        at = tuple(sl)
        seen = last_wall >= 0
        dist[at] = np.where(seen, (np.abs(idx - last_wall) - 0.5) * h, np.inf)
        roof[at] = last_roof
        last_wall = np.where(solid[at], idx, last_wall)
        last_roof = np.where(solid[at], roof3[at], last_roof)
    lr = cavity_length_m(roof)
    inside = np.isfinite(dist) & ((dist / (WAKE_LENGTHS * lr)) ** 2 + (z_m / np.maximum(roof, 1e-6)) ** 2 < 1.0)
    cavity = -CAVITY_REVERSED * (1.0 - dist / lr)
    wake = 1.0 - (lr / np.maximum(dist, 1e-6)) ** 1.5
    return np.where(inside, np.where(dist < lr, cavity, wake), 1.0)


def first_guess(solid: np.ndarray, roof_m: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The empirical (u0, v0) on the cell centres (zero in the solids)."""
    nz = solid.shape[0]
    z = ((np.arange(nz) + 0.5) * h)[:, None, None] * np.ones(solid.shape)
    speed = approach_speed(z)
    above_roof = np.clip((z - roof_m[None]) / ROOF_LAYER_M, 0.0, None)
    speed = np.where(roof_m[None] > 0, speed * np.minimum(1.0, above_roof ** ROOF_EXPONENT), speed)
    th = math.radians(DIRECTION_DEG)
    ux, uy = math.cos(th), math.sin(th)
    fx = lee_factor(solid, roof_m, z, h, axis=2, sign=1 if ux >= 0 else -1)
    fy = lee_factor(solid, roof_m, z, h, axis=1, sign=1 if uy >= 0 else -1)
    u0 = np.where(solid, 0.0, speed * ux * fx)
    v0 = np.where(solid, 0.0, speed * uy * fy)
    return u0, v0


def mass_consistent(solid: np.ndarray, u0: np.ndarray, v0: np.ndarray, h: float) -> list[np.ndarray]:
    """The divergence-free face velocities nearest (u0, v0, 0): [u on x faces, v on y faces, w on z faces].

    Faces next to a solid cell and the bottom face carry no flow; lambda = 0 on the other boundary faces (open).
    """
    nz, ny, nx = solid.shape
    free = ~solid
    index = -np.ones(solid.shape, dtype=np.int64)
    index[free] = np.arange(int(free.sum()))
    n = int(free.sum())
    rows, cols, vals = [], [], []
    rhs = np.zeros(n)
    faces = []
    w0 = np.zeros_like(u0)
    for axis, c0 in ((2, u0), (1, v0), (0, w0)):
        m = solid.shape[axis]
        shape = list(solid.shape)
        shape[axis] = m + 1
        # first guess on the faces: the mean of the two sides (a boundary face: its one cell)
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, m - 1), slice(1, m)
        f0 = np.zeros(shape)
        inner = [slice(None)] * 3
        inner[axis] = slice(1, m)
        both = free[tuple(lo)] & free[tuple(hi)]
        f0[tuple(inner)] = np.where(both, 0.5 * (c0[tuple(lo)] + c0[tuple(hi)]), 0.0)
        first = [slice(None)] * 3
        first[axis] = slice(0, 1)
        last = [slice(None)] * 3
        last[axis] = slice(m, m + 1)
        c_first = [slice(None)] * 3
        c_first[axis] = slice(0, 1)
        c_last = [slice(None)] * 3
        c_last[axis] = slice(m - 1, m)
        f0[tuple(first)] = np.where(free[tuple(c_first)], c0[tuple(c_first)], 0.0)
        f0[tuple(last)] = np.where(free[tuple(c_last)], c0[tuple(c_last)], 0.0)
        if axis == 0:
            f0[tuple(first)] = 0.0  # the street level: no flow through it
        faces.append(f0)
        # the divergence of the first guess, into the right-hand side: div(grad lambda) = -div u0
        div = (f0[tuple(inner[:axis] + [slice(1, m + 1)] + inner[axis + 1:])]
               - f0[tuple(inner[:axis] + [slice(0, m)] + inner[axis + 1:])]) / h
        rhs -= div[free]
        # Laplacian couplings through interior faces between two free cells
        a = index[tuple(lo)][both]
        b = index[tuple(hi)][both]
        k = 1.0 / h**2
        rows += [a, b, a, b]
        cols += [a, b, b, a]
        vals += [np.full(a.size, -k), np.full(b.size, -k), np.full(a.size, k), np.full(b.size, k)]
        # Dirichlet lambda = 0 at the open boundary faces (half a cell away); not the street level
        for end, c_sl in ((0, c_first), (1, c_last)):
            if axis == 0 and end == 0:
                continue
            cells = index[tuple(c_sl)][free[tuple(c_sl)]]
            rows.append(cells)
            cols.append(cells)
            vals.append(np.full(cells.size, -2.0 / h**2))
    lap = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    ml = pyamg.smoothed_aggregation_solver(-lap, symmetry="symmetric")
    lam_free = ml.solve(-rhs, tol=1e-12, accel="cg", maxiter=500)
    lam = np.zeros(solid.shape)
    lam[free] = lam_free
    out = []
    for axis, f0 in zip((2, 1, 0), faces):
        m = solid.shape[axis]
        f = f0.copy()
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, m - 1), slice(1, m)
        inner = [slice(None)] * 3
        inner[axis] = slice(1, m)
        both = free[tuple(lo)] & free[tuple(hi)]
        f[tuple(inner)] += np.where(both, (lam[tuple(hi)] - lam[tuple(lo)]) / h, 0.0)
        c_first = [slice(None)] * 3
        c_first[axis] = slice(0, 1)
        c_last = [slice(None)] * 3
        c_last[axis] = slice(m - 1, m)
        first = [slice(None)] * 3
        first[axis] = slice(0, 1)
        last = [slice(None)] * 3
        last[axis] = slice(m, m + 1)
        if axis != 0:
            f[tuple(first)] += np.where(free[tuple(c_first)], (lam[tuple(c_first)] - 0.0) / (h / 2), 0.0)
        f[tuple(last)] += np.where(free[tuple(c_last)], (0.0 - lam[tuple(c_last)]) / (h / 2), 0.0)
        out.append(f)
    return out


def divergence(faces: list[np.ndarray], h: float) -> np.ndarray:
    """The discrete divergence of face velocities per cell, 1/s."""
    u, v, w = faces
    return (np.diff(u, axis=2) + np.diff(v, axis=1) + np.diff(w, axis=0)) / h


def urban_canyon_wind() -> tuple[DriftTemplate, dict[str, float]]:
    """The template on ``urban.yaml``'s voxel grid and the divergence check of the padded solve."""
    vm = load_terrain(TERRAIN / "urban.yaml")
    grid = vm.grid
    h = grid.spacing_m[0]
    if not grid.spacing_m[0] == grid.spacing_m[1] == grid.spacing_m[2]:
        raise ValueError(f"cubic cells expected, got {grid.spacing_m}")
    nz, ny, nx = grid.shape
    p = PAD_CELLS
    nz_pad = int(round((TOP_M - grid.origin[2]) / h))
    solid = np.zeros((nz_pad, ny + 2 * p, nx + 2 * p), dtype=bool)
    solid[:nz, p:p + ny, p:p + nx] = vm.occupied
    # the roof of every column: the top of its occupied voxels (the solid the flow sees)
    roof = np.zeros(solid.shape[1:])
    counts = solid.sum(axis=0)
    roof[:] = grid.origin[2] + counts * h
    roof[counts == 0] = 0.0
    u0, v0 = first_guess(solid, roof, h)
    faces = mass_consistent(solid, u0, v0, h)
    div = divergence(faces, h)[~solid]
    u, v, w = faces
    centre = [0.5 * (u[..., 1:] + u[..., :-1]), 0.5 * (v[:, 1:] + v[:, :-1]), 0.5 * (w[1:] + w[:-1])]
    crop = (slice(0, nz), slice(p, p + ny), slice(p, p + nx))
    comps = np.stack([np.where(vm.occupied, 0.0, c[crop]) for c in centre])
    comps = np.round(comps, 3)  # mm/s: the file compresses, the flow is unchanged to far below its accuracy
    tpl = DriftTemplate(grid, comps, name="urban_canyon")
    return tpl, {"max_abs_divergence_per_s": float(np.abs(div).max()),
                 "max_speed_mps": float(np.linalg.norm(comps, axis=0).max())}


def main() -> None:
    tpl, check = urban_canyon_wind()
    print(save_npz(OUT, tpl), check)


if __name__ == "__main__":
    main()
