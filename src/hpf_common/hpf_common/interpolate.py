"""Vectorised multilinear interpolation of cell-centred grid data."""

from __future__ import annotations

import itertools

import numpy as np

from .grid import GridSpec

__all__ = ["interpolate"]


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
