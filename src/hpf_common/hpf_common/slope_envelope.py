"""The slope envelope of a height field: the lowest surface above it that a climb-limited vehicle can follow.

Shared by the terrain files (:func:`drift_forecast.terrain.slope_limited`, on a ``HeightMap``) and the planner's
climb limit (:mod:`hpf_planner.climb_limit`, on the voxels' ground heights); ROS-free, numpy only.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["slope_envelope", "CHAMFER_16_MAX_RATIO", "CHAMFER_16_OFFSETS"]

#: The 16-neighbour offsets (rows, cols): (1, 0), (1, 1), (2, 1) and their symmetries.
CHAMFER_16_OFFSETS = tuple((di, dj) for di in range(-2, 3) for dj in range(-2, 3)
                           if (di, dj) != (0, 0) and min(abs(di), abs(dj)) <= 1
                           and (abs(di), abs(dj)) not in ((2, 0), (0, 2)))
#: The largest ratio of their chamfer distance (exact step lengths 1, sqrt 2, sqrt 5) to the Euclidean one (between
#: the (1, 0) and (2, 1) directions).
CHAMFER_16_MAX_RATIO = 1.0274863


def slope_envelope(height_m: np.ndarray, resolution_m: float, max_grade: float) -> np.ndarray:
    """The lowest surface at or above ``height_m`` (``(ny, nx)``, m) whose slope nowhere exceeds ``max_grade``.

    ``h'(p) = max_q (h(q) - g |p - q|)``, the upper envelope of cones of slope g on every column, by relaxation over
    :data:`CHAMFER_16_OFFSETS` (exact step lengths), whose chamfer distance overestimates the Euclidean one by at most
    :data:`CHAMFER_16_MAX_RATIO` (2.7 %); the cones' slope is ``max_grade / CHAMFER_16_MAX_RATIO``, so the result's
    slope is <= ``max_grade`` in every direction (and up to 2.7 % gentler than needed along the axes). A path that
    follows it never climbs or descends more steeply than a vehicle of flight-path angle ``atan(max_grade)`` can.
    Unknown columns (+inf) stay unknown and do not spread.

    Raises
    ------
    ValueError
        ``max_grade`` not a finite number > 0.
    """
    if isinstance(max_grade, bool) or not isinstance(max_grade, int | float | np.floating | np.integer) \
            or not math.isfinite(max_grade) or max_grade <= 0:
        raise ValueError(f"max_grade must be a finite number > 0, got {max_grade!r}")
    heights = np.asarray(height_m, dtype=np.float64)
    known = np.isfinite(heights)
    if not known.any():
        return heights.copy()
    h = np.where(known, heights, -np.inf)
    drop = float(max_grade) / CHAMFER_16_MAX_RATIO * float(resolution_m)
    ny, nx = h.shape
    rise = float(h[known].max() - h[known].min())
    for _ in range(int(math.ceil(rise / drop)) + 2):  # every pass carries a cone one cell further
        new = h.copy()
        for di, dj in CHAMFER_16_OFFSETS:
            dst = (slice(max(di, 0), ny + min(di, 0)), slice(max(dj, 0), nx + min(dj, 0)))
            src = (slice(max(-di, 0), ny + min(-di, 0)), slice(max(-dj, 0), nx + min(-dj, 0)))
            np.maximum(new[dst], h[src] - drop * math.hypot(di, dj), out=new[dst])
        if np.array_equal(new, h):
            break
        h = new
    return np.where(known, h, np.inf)
