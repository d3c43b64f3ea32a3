"""The guidance field: the planner's output that the controller follows.

The navigation policy of the paper is ``-grad V`` (eq. 1); the field stores its
unit vector (zero inside obstacles and at the target) together with V itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hpf_common.grid import GridSpec
from hpf_common.interpolate import PointSampler, interpolate

__all__ = ["GuidanceField"]


@dataclass(frozen=True, eq=False)
class GuidanceField:
    """Unit guidance directions on a grid.

    Parameters
    ----------
    grid : GridSpec
        Planner grid.
    potential : ndarray
        V on ``grid.shape`` (obstacle cells may hold anything; they are masked by ``direction`` = 0).
    direction : ndarray
        ``(ndim, *grid.shape)``: unit vector of ``-grad V`` in (x, y[, z]) order.
    valid_from_s : float or None
        When this policy becomes active.
    template_index : int
        Which drift template's policy this is.
    goal_cell : tuple of int or None
        Array index of the cell the field leads to (the solve's goal), when known; None for a field
        whose goal was not recorded (one decoded from a message).
    """

    grid: GridSpec
    potential: np.ndarray
    direction: np.ndarray
    valid_from_s: float | None = None
    template_index: int = 0
    goal_cell: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        pot = np.asarray(self.potential, dtype=np.float64)
        dirs = np.asarray(self.direction, dtype=np.float64)
        if pot.shape != self.grid.shape:
            raise ValueError(f"potential shape {pot.shape} does not match grid {self.grid.shape}")
        if dirs.shape != (self.grid.ndim, *self.grid.shape):
            raise ValueError(f"direction shape {dirs.shape}, expected {(self.grid.ndim, *self.grid.shape)}")
        if not (np.all(np.isfinite(dirs)) and np.all(np.isfinite(pot))):
            raise ValueError("guidance field has non-finite values")
        if self.goal_cell is not None:
            cell = tuple(int(i) for i in self.goal_cell)
            if len(cell) != self.grid.ndim or not all(0 <= i < n for i, n in zip(cell, self.grid.shape)):
                raise ValueError(f"goal_cell {self.goal_cell!r} is not a cell of the grid {self.grid.shape}")
            object.__setattr__(self, "goal_cell", cell)
        object.__setattr__(self, "potential", pot)
        object.__setattr__(self, "direction", dirs)

    def direction_at(self, point: np.ndarray) -> np.ndarray:
        """:meth:`sample_direction` at ONE point (ndim,), with scalar arithmetic (a controller's every step).

        The same numbers (the same interpolation, renormalisation and the way back from off the map), without
        the per-call array work: the sampler over the field is made on the first call and kept.
        """
        sampler = self.__dict__.get("_sampler")
        if sampler is None:
            sampler = PointSampler(self.grid, self.direction, outside=0.0)
            object.__setattr__(self, "_sampler", sampler)
        p = [float(v) for v in point[: self.grid.ndim]]
        if not all(math.isfinite(v) for v in p):
            raise ValueError(f"guidance sampled at non-finite points: {[p]}")
        lo, hi, sp = self.grid.origin, self.grid.upper, self.grid.spacing_m
        if all(lo[i] <= p[i] <= hi[i] for i in range(len(p))):
            d = sampler.bilinear(p[0], p[1]) if sampler.ndim == 2 else tuple(sampler(np.asarray(p)).tolist())
        else:  # back to the nearest point of the extent
            d = tuple(min(max(p[i], lo[i] + 0.5 * sp[i]), hi[i] - 0.5 * sp[i]) - p[i] for i in range(len(p)))
        norm = math.sqrt(sum(v * v for v in d))
        return np.array([v / norm for v in d]) if norm > 1e-12 else np.zeros(len(d))

    def sample_direction(self, points: np.ndarray) -> np.ndarray:
        """Guidance unit vectors at world points (n, ndim): interpolated, then renormalised.

        Where the interpolated vector vanishes (target, deep inside an obstacle) the
        result is zero. Outside the grid's extent (a vehicle blown or flown off the map)
        the direction points back to the nearest point of the extent, so that a vehicle
        that left the workspace is steered back into it rather than left without guidance.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        bad = ~np.all(np.isfinite(pts), axis=1)
        if np.any(bad):
            raise ValueError(f"guidance sampled at non-finite points: {pts[bad][:3].tolist()}")
        d = interpolate(self.grid, self.direction, pts, outside=0.0)
        outside = ~self.grid.contains(pts)
        if np.any(outside):
            lo, hi = np.asarray(self.grid.origin), np.asarray(self.grid.upper)
            margin = 0.5 * np.asarray(self.grid.spacing_m)
            back = np.clip(pts[outside], lo + margin, hi - margin) - pts[outside]
            d[outside] = back
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        return np.where(norm > 1e-12, d / np.maximum(norm, 1e-12), 0.0)
