"""The planning workspace: a regular grid with an obstacle mask (the paper's Omega and O).

Cells follow the DESIGN.md convention (row index = y, origin = lower-left corner of
cell 0). Occupancy data uses nav_msgs/OccupancyGrid values: 100 occupied, 0 free,
-1 unknown; unknown cells are obstacles unless ``unknown_is_obstacle=False``.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from hpf_common.grid import REGULAR_RTOL, GridSpec

__all__ = ["OccupancyMap", "VoxelMap", "Workspace", "OCCUPIED_THRESHOLD"]

_LOG = logging.getLogger(__name__)

#: Occupancy value (0..100) from which a cell is an obstacle (nav2's default occupied_thresh 0.65).
OCCUPIED_THRESHOLD = 65


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A 2-D occupancy grid (nav_msgs/OccupancyGrid semantics).

    Parameters
    ----------
    grid : GridSpec
        2-D, isotropic; ``origin`` = the lower-left corner of cell (0, 0).
    data : ndarray
        int8 ``(ny, nx)``, row 0 = the BOTTOM row (y up); 100 occupied, 0 free, -1
        unknown, 1..99 occupancy probability in percent.
    """

    grid: GridSpec
    data: np.ndarray

    def __post_init__(self) -> None:
        if self.grid.ndim != 2:
            raise ValueError(f"an occupancy map needs a 2-D grid, got shape {self.grid.shape}")
        _ = self.grid.resolution_m  # raises on anisotropic spacing
        raw = np.asarray(self.data)
        if raw.shape != self.grid.shape:
            raise ValueError(f"map data shape {raw.shape} does not match grid shape {self.grid.shape}")
        if not np.issubdtype(raw.dtype, np.integer):
            if not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
                raise ValueError(f"map data must be integers in -1..100, got dtype {raw.dtype}")
        bad = (raw < -1) | (raw > 100)
        if np.any(bad):
            raise ValueError(f"map data has {int(np.count_nonzero(bad))} values outside -1..100")
        data = raw.astype(np.int8)
        data.setflags(write=False)
        object.__setattr__(self, "data", data)

    @property
    def resolution_m(self) -> float:
        """Cell size, m."""
        return self.grid.resolution_m

    def obstacle_mask(self, *, unknown_is_obstacle: bool = True, occupied_from: int = 65) -> np.ndarray:
        """Boolean (ny, nx): cells to treat as obstacles.

        Cells with value >= ``occupied_from`` are obstacles; unknown (-1) cells too
        unless ``unknown_is_obstacle`` is False (DESIGN.md section 5).
        """
        mask = self.data >= occupied_from
        if unknown_is_obstacle:
            mask |= self.data < 0
        return mask

    def free_mask(self, **kw: Any) -> np.ndarray:
        """Boolean (ny, nx): the complement of :meth:`obstacle_mask`."""
        return ~self.obstacle_mask(**kw)


@dataclass(frozen=True, eq=False)
class VoxelMap:
    """A 3-D occupancy: the obstacles of a 3-D workspace.

    Parameters
    ----------
    grid : GridSpec
        3-D, shape ``(nz, ny, nx)``; ``origin`` = (x, y, z) of the corner of cell (0, 0, 0).
    occupied : ndarray of bool
        ``grid.shape``; True = obstacle.
    ground_m : ndarray
        ``(ny, nx)``: the ground surface of every column, m above datum, clipped to the grid's vertical extent
        (for wind profiles over terrain). From a height map: the terrain height; from voxels: the top of the
        occupied run that starts at the bottom layer (the grid bottom where that layer is free).
    """

    grid: GridSpec
    occupied: np.ndarray
    ground_m: np.ndarray

    def __post_init__(self) -> None:
        if self.grid.ndim != 3:
            raise ValueError(f"a voxel map needs a 3-D grid, got shape {self.grid.shape}")
        occ = np.asarray(self.occupied)
        if occ.shape != self.grid.shape:
            raise ValueError(f"occupied shape {occ.shape} does not match grid shape {self.grid.shape}")
        if occ.dtype != np.bool_:
            raise ValueError(f"occupied must be boolean, got dtype {occ.dtype}")
        ground = np.array(self.ground_m, dtype=np.float64)
        if ground.shape != self.grid.shape[1:]:
            raise ValueError(f"ground_m shape {ground.shape} does not match the grid's columns {self.grid.shape[1:]}")
        if not np.all(np.isfinite(ground)):
            raise ValueError("ground_m must be finite")
        occ = occ.copy()
        occ.setflags(write=False)
        ground.setflags(write=False)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "ground_m", ground)

    @classmethod
    def from_occupied(cls, grid: GridSpec, occupied: np.ndarray) -> "VoxelMap":
        """Voxel map with ``ground_m`` derived from the occupied run at the bottom of every column."""
        occ = np.asarray(occupied, dtype=bool)
        if occ.shape != grid.shape or grid.ndim != 3:
            raise ValueError(f"occupied shape {occ.shape} does not match the 3-D grid shape {grid.shape}")
        run = np.argmin(np.concatenate([occ, np.zeros((1, *occ.shape[1:]), dtype=bool)]), axis=0)
        ground = grid.origin[2] + run * grid.spacing_m[2]
        return cls(grid, occ, ground)

    @property
    def free(self) -> np.ndarray:
        """Boolean mask of free cells."""
        return ~self.occupied

    @property
    def floor_m(self) -> float:
        """Bottom of the grid, m."""
        return self.grid.origin[2]

    @property
    def ceiling_m(self) -> float:
        """Top of the grid, m."""
        return self.grid.upper[2]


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
        from scipy import ndimage  # here: a third of a second to import, and many users never need it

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
