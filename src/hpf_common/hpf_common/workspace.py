"""The planning workspace: a regular grid with an obstacle mask (the paper's Omega and O).

Cells follow the DESIGN.md convention (row index = y, origin = lower-left corner of
cell 0). Occupancy data uses nav_msgs/OccupancyGrid values: 100 occupied, 0 free,
-1 unknown; unknown cells are obstacles unless ``unknown_is_obstacle=False``.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from hpf_common.grid import REGULAR_RTOL, GridSpec

__all__ = ["Workspace", "OCCUPIED_THRESHOLD"]

_LOG = logging.getLogger(__name__)

#: Occupancy value (0..100) from which a cell is an obstacle (nav2's default occupied_thresh 0.65).
OCCUPIED_THRESHOLD = 65


@dataclass(frozen=True, eq=False)
class Workspace:
    """A 2-D or 3-D grid with a boolean obstacle mask.

    Parameters
    ----------
    grid : GridSpec
        Planning grid. A 2-D grid must be isotropic (``grid.resolution_m``, the map convention); a 3-D grid must
        have square horizontal cells (``dx == dy``) and may have layers of another thickness ``dz`` (terrain
        voxels: the solver and the navigation use the per-axis :attr:`spacing_m`).
    occupied : ndarray of bool
        ``grid.shape``; True = obstacle (the paper's O).
    """

    grid: GridSpec
    occupied: np.ndarray

    def __post_init__(self) -> None:
        spacing = self.grid.spacing_m
        try:
            _ = GridSpec(self.grid.origin[:2], spacing[:2], self.grid.shape[-2:]).resolution_m
        except ValueError as exc:
            what = "isotropic" if self.grid.ndim == 2 else "square horizontal cells (dx == dy)"
            raise ValueError(f"workspace grid must be {what}: {exc}") from None
        occ = np.asarray(self.occupied)
        if occ.shape != self.grid.shape:
            raise ValueError(f"occupied mask shape {occ.shape} does not match grid shape {self.grid.shape}")
        if occ.dtype != np.bool_:
            raise ValueError(f"occupied mask must be boolean, got dtype {occ.dtype}")
        occ = occ.copy()
        occ.setflags(write=False)
        object.__setattr__(self, "occupied", occ)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def empty(cls, grid: GridSpec) -> "Workspace":
        """A workspace without obstacles (walls only at the outer boundary)."""
        return cls(grid, np.zeros(grid.shape, dtype=bool))

    @classmethod
    def from_occupancy(
        cls,
        grid: GridSpec,
        data: np.ndarray,
        *,
        unknown_is_obstacle: bool = True,
        occupied_threshold: int = OCCUPIED_THRESHOLD,
    ) -> "Workspace":
        """Workspace from OccupancyGrid values (int, ``grid.shape``).

        Parameters
        ----------
        grid : GridSpec
            Geometry of ``data``.
        data : ndarray
            -1 unknown, 0..100 occupancy probability in percent.
        unknown_is_obstacle : bool
            Treat -1 as an obstacle (default, DESIGN.md section 5).
        occupied_threshold : int
            Values >= this are obstacles.
        """
        arr = np.asarray(data)
        if arr.shape != grid.shape:
            raise ValueError(f"occupancy data shape {arr.shape} does not match grid shape {grid.shape}")
        if not np.issubdtype(arr.dtype, np.integer):
            if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
                raise ValueError("occupancy data must be integers -1 or 0..100")
            arr = arr.astype(np.int64)
        bad = (arr < -1) | (arr > 100)
        if np.any(bad):
            raise ValueError(f"occupancy values must be -1 or 0..100, got {int(arr[bad].ravel()[0])}")
        occ = arr >= occupied_threshold
        if unknown_is_obstacle:
            occ |= arr < 0
        return cls(grid, occ)

    # ------------------------------------------------------------------ queries
    @property
    def free(self) -> np.ndarray:
        """Boolean mask of free cells (the paper's Omega)."""
        return ~self.occupied

    @property
    def resolution_m(self) -> float:
        """Cell size, m, of an isotropic grid (``ValueError`` when ``dz != dx``: use :attr:`spacing_m`)."""
        return self.grid.resolution_m

    @property
    def spacing_m(self) -> tuple[float, ...]:
        """Cell size along (x, y[, z]), m."""
        return self.grid.spacing_m

    @property
    def isotropic(self) -> bool:
        """Whether every axis has the same cell size (``resolution_m`` is defined)."""
        first = self.grid.spacing_m[0]
        return all(abs(s - first) <= REGULAR_RTOL * first for s in self.grid.spacing_m)

    def require_free(self, name: str, point: object) -> tuple[int, ...]:
        """Cell index (array order) of a world point that must be in free space.

        Raises
        ------
        ValueError
            Naming ``name`` and the point when it is not finite, has the wrong length,
            lies outside the map, or falls in an obstacle cell.
        """
        try:
            p = np.asarray(point, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise ValueError(f"{name} {point!r} is not a point") from None
        if p.size != self.grid.ndim:
            raise ValueError(f"{name} {p.tolist()} must have {self.grid.ndim} coordinates")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"{name} {p.tolist()} is not finite")
        if not bool(self.grid.contains(p[None])[0]):
            raise ValueError(
                f"{name} {p.tolist()} is outside the map"
                f" (x, y[, z] from {list(self.grid.origin)} to {list(self.grid.upper)})"
            )
        idx = np.minimum(self.grid.cell_index(p[None])[0], np.asarray(self.grid.shape) - 1)
        idx = np.maximum(idx, 0)
        cell = tuple(int(i) for i in idx)
        if self.occupied[cell]:
            raise ValueError(f"{name} {p.tolist()} is inside an obstacle (cell {cell})")
        return cell

    def clearance_m(self) -> np.ndarray:
        """Distance (m) from every cell centre to the nearest obstacle surface or the map edge.

        Obstacle cells get 0; a free cell next to an obstacle gets half a cell. Always finite
        (the outer boundary counts as a wall).
        """
        padded = np.pad(self.occupied, 1, mode="constant", constant_values=True)
        dist = ndimage.distance_transform_edt(~padded, sampling=self.grid.spacing_m[::-1])
        inner = np.asarray(dist)[tuple(slice(1, -1) for _ in self.grid.shape)]
        # half a cell: exact along an axis of an isotropic grid; the thickest axis' half cell on layers of
        # another thickness (conservative)
        out = np.maximum(inner - 0.5 * max(self.grid.spacing_m), 0.0)
        out[self.occupied] = 0.0
        return out

    def resampled(self, resolution_m: float) -> "Workspace":
        """The same map at another cell size (conservative: any overlap with an obstacle marks a cell).

        The new grid keeps the origin and covers at least the old extent; cells beyond the
        old map are obstacles.
        """
        res = float(resolution_m)
        if not np.isfinite(res) or res <= 0:
            raise ValueError(f"resolution_m must be > 0, got {resolution_m!r}")
        if abs(res - self.resolution_m) <= 1e-9 * res:
            return self
        old = self.grid
        counts = [max(1, int(np.ceil(s / res - 1e-9))) for s in old.size_m]
        grid = GridSpec.square(old.origin, res, tuple(reversed(counts)))
        occ = np.zeros(grid.shape, dtype=bool)
        eps = 1e-9 * min(res, self.resolution_m)
        shape_new = np.asarray(grid.shape)
        # coarse cells touched by an old obstacle cell (corners of the obstacle box)
        occ_idx = np.argwhere(self.occupied)  # array order
        if occ_idx.size:
            lo_world = np.asarray(old.origin) + occ_idx[:, ::-1] * old.spacing_m[0] + eps
            hi_world = lo_world + old.spacing_m[0] - 2 * eps
            span = int(np.ceil(self.resolution_m / res)) + 1
            lo_new = np.floor((lo_world - np.asarray(grid.origin)) / res).astype(np.int64)[:, ::-1]
            hi_new = np.floor((hi_world - np.asarray(grid.origin)) / res).astype(np.int64)[:, ::-1]
            for offs in itertools.product(range(span), repeat=old.ndim):
                cand = np.minimum(lo_new + np.asarray(offs), hi_new)
                cand = np.clip(cand, 0, shape_new - 1)
                occ[tuple(cand.T)] = True
        # new cells partly outside the old extent are obstacles
        upper_old = np.asarray(old.upper)
        for axis, centres in enumerate(grid.axis_centres()):
            outside = centres + 0.5 * res > upper_old[axis] + eps
            if np.any(outside):
                sl = [slice(None)] * grid.ndim
                sl[grid.ndim - 1 - axis] = outside  # type: ignore[call-overload]
                occ[tuple(sl)] = True
        return Workspace(grid, occ)
