"""Direction fields at walls: no component into a blocked neighbour (the no-flux condition of eq. 10).

A direction field is ``(ndim, *shape)`` in world (x, y[, z]) order over a grid whose array axes run
((z,) y, x); a cell's neighbour along an array axis is blocked when it is missing from the mask of open
cells, and so is everything beyond the grid edge. Used by the harmonic guidance, the time-optimal
guidance and the clearance margin alike.
"""

from __future__ import annotations

import numpy as np

__all__ = ["blocked_sides", "drop_toward_blocked", "drop_into_blocked", "clamp_into_free"]


def blocked_sides(mask: np.ndarray, ax: int) -> tuple[np.ndarray, np.ndarray]:
    """For every cell: is the lower / upper neighbour along array axis ``ax`` missing from ``mask``."""
    pad = [(0, 0)] * mask.ndim
    pad[ax] = (1, 1)
    mp = np.pad(mask, pad, constant_values=False)
    lo = [slice(None)] * mask.ndim
    hi = [slice(None)] * mask.ndim
    lo[ax] = slice(0, -2)
    hi[ax] = slice(2, None)
    return ~mp[tuple(lo)], ~mp[tuple(hi)]


def drop_toward_blocked(comp: np.ndarray, lo_blocked: np.ndarray, hi_blocked: np.ndarray) -> np.ndarray:
    """The component along one axis with its part toward a blocked lower / upper neighbour removed."""
    comp = np.where(hi_blocked, np.minimum(comp, 0.0), comp)
    return np.where(lo_blocked, np.maximum(comp, 0.0), comp)


def drop_into_blocked(direction: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``direction`` without its components toward neighbours missing from ``mask`` (not renormalised).

    ``direction`` is (ndim, *shape) in world (x, y[, z]) order; beyond the grid edge counts as missing.
    """
    out = np.array(direction, dtype=np.float64)
    ndim = mask.ndim
    for ax in range(ndim):
        out[ndim - 1 - ax] = drop_toward_blocked(out[ndim - 1 - ax], *blocked_sides(mask, ax))
    return out


def clamp_into_free(direction: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Unit directions with every component that points into a neighbour missing from ``mask`` removed.

    ``direction`` is (ndim, *shape) in world (x, y[, z]) order; the result is renormalised, zero where
    nothing is left (a direction straight into a blocked corner) and outside ``mask``.
    """
    out = drop_into_blocked(direction, mask)
    norm = np.sqrt(np.sum(out * out, axis=0))
    out = np.where(norm[None] > 1e-12, out / np.maximum(norm, 1e-12)[None], 0.0)
    out[:, ~mask] = 0.0
    return out
