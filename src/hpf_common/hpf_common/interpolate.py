"""Vectorised multilinear interpolation of cell-centred grid data."""

from __future__ import annotations

import itertools

import numpy as np

from .grid import GridSpec

__all__ = ["PointSampler", "interpolate"]


def interpolate(grid: GridSpec, values: np.ndarray, points: np.ndarray, *, outside: float | None = None) -> np.ndarray:
    """Bilinear (trilinear in 3-D) interpolation of cell-centred data at world points.

    Parameters
    ----------
    grid : GridSpec
        Geometry of ``values``.
    values : ndarray
        Shape ``grid.shape`` or ``(k, *grid.shape)`` for k components.
    points : ndarray
        (n, ndim) world coordinates in (x, y[, z]) order.
    outside : float, optional
        Value for points outside the grid's extent; ``None`` clamps to the edge.

    Returns
    -------
    ndarray
        (n,) or (n, k).
    """
    vals = np.asarray(values, dtype=np.float64)
    multi = vals.ndim == grid.ndim + 1
    if vals.shape[-grid.ndim:] != grid.shape:
        raise ValueError(f"values shape {vals.shape} does not match grid shape {grid.shape}")
    comps = vals if multi else vals[None]
    f = grid.fractional_index(points)
    n = f.shape[0]
    shape = np.asarray(grid.shape)
    f_cl = np.clip(f, 0.0, shape - 1.0)
    lo = np.minimum(np.floor(f_cl).astype(np.int64), np.maximum(shape - 2, 0))
    t = f_cl - lo
    out = np.zeros((comps.shape[0], n))
    for corner in itertools.product((0, 1), repeat=grid.ndim):
        idx = np.minimum(lo + np.asarray(corner), shape - 1)
        w = np.prod(np.where(np.asarray(corner) == 1, t, 1.0 - t), axis=1)
        out += comps[(slice(None), *idx.T)] * w
    if outside is not None:
        out[:, ~grid.contains(points)] = outside
    return out.T if multi else out[0]


class PointSampler:
    """Multilinear interpolation of cell-centred components at ONE point, with scalar arithmetic.

    The same rule as :func:`hpf_common.interpolate.interpolate` (clamped to the outermost cell
    centres inside the extent, ``outside`` beyond it), without its per-call array overhead: the
    simulator samples the wind four times per RK4 step.
    """

    def __init__(self, grid: GridSpec, components: np.ndarray, outside: float = 0.0) -> None:
        self.ndim = grid.ndim
        self.origin = tuple(float(o) for o in grid.origin)
        self.spacing = tuple(float(s) for s in grid.spacing_m)
        self.upper = tuple(float(u) for u in grid.upper)
        self.counts = tuple(int(n) for n in grid.shape[::-1])  # (nx, ny[, nz])
        comps = np.asarray(components, dtype=np.float64)
        self.k = comps.shape[0]
        # values[..., c] in array order, flattened for scalar indexing
        self.flat = np.moveaxis(comps, 0, -1).reshape(-1, self.k)
        self.rows = np.ascontiguousarray(self.flat).data  # rows[i, c]: a Python float, no copy of the field
        self.strides = tuple(int(np.prod(grid.shape[::-1][:i])) for i in range(self.ndim))  # x fastest
        self.outside = float(outside)

    def __call__(self, point: np.ndarray) -> np.ndarray:
        """(k,) values at ``point`` (x, y[, z])."""
        if self.ndim == 2:
            return np.array(self.bilinear(float(point[0]), float(point[1])))
        base = 0
        weights = [(0, 1.0)]
        for axis in range(self.ndim):
            p = float(point[axis])
            if not (self.origin[axis] <= p <= self.upper[axis]):
                return np.full(self.k, self.outside)
            n = self.counts[axis]
            f = min(max((p - self.origin[axis]) / self.spacing[axis] - 0.5, 0.0), n - 1.0)
            lo = min(int(f), max(n - 2, 0))
            t = f - lo
            stride = self.strides[axis]
            base += lo * stride
            step = stride if n > 1 else 0
            weights = [(o, w * (1.0 - t)) for o, w in weights] + [(o + step, w * t) for o, w in weights]
        out = np.zeros(self.k)
        for offset, w in weights:
            if w != 0.0:
                out += w * self.flat[base + offset]
        return out

    def bilinear(self, x: float, y: float) -> tuple[float, ...]:
        """2-D grids: the values at (x, y) as Python floats."""
        ox, oy = self.origin
        if not (ox <= x <= self.upper[0] and oy <= y <= self.upper[1]):
            return (self.outside,) * self.k
        nx, ny = self.counts
        fx = min(max((x - ox) / self.spacing[0] - 0.5, 0.0), nx - 1.0)
        fy = min(max((y - oy) / self.spacing[1] - 0.5, 0.0), ny - 1.0)
        ix, iy = min(int(fx), max(nx - 2, 0)), min(int(fy), max(ny - 2, 0))
        tx, ty = fx - ix, fy - iy
        b = iy * nx + ix
        sx = 1 if nx > 1 else 0
        sy = nx if ny > 1 else 0
        b10, b01, b11 = b + sx, b + sy, b + sx + sy
        w00, w10, w01, w11 = (1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty
        r = self.rows
        return tuple(w00 * r[b, c] + w10 * r[b10, c] + w01 * r[b01, c] + w11 * r[b11, c] for c in range(self.k))
