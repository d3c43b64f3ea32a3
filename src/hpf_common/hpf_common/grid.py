"""Regular grids in the DESIGN.md convention (nav_msgs/MapMetaData geometry).

``origin`` is the lower-left CORNER of cell 0 in world coordinates (x, y[, z]),
``spacing_m`` the cell size along (x, y[, z]) and ``shape`` the ARRAY shape,
row-major with the row index = y: ``(ny, nx)`` in 2-D, ``(nz, ny, nx)`` in 3-D.
The centre of cell (i, j) is ``origin + ((j + 0.5) dx, (i + 0.5) dy)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GridSpec", "REGULAR_RTOL"]

#: Relative tolerance on the spacing of coordinates that claim to be a regular grid.
REGULAR_RTOL = 1e-4


@dataclass(frozen=True)
class GridSpec:
    """A regular 2-D or 3-D grid.

    Parameters
    ----------
    origin : tuple of float
        World coordinates (x, y[, z]) of the lower-left corner of cell 0, m.
    spacing_m : tuple of float
        Cell size along (x, y[, z]), m, all > 0.
    shape : tuple of int
        Array shape, ``(ny, nx)`` or ``(nz, ny, nx)``.
    """

    origin: tuple[float, ...]
    spacing_m: tuple[float, ...]
    shape: tuple[int, ...]

    def __post_init__(self) -> None:
        ndim = len(self.shape)
        if ndim not in (2, 3):
            raise ValueError(f"shape must be (ny, nx) or (nz, ny, nx), got {self.shape!r}")
        if len(self.origin) != ndim or len(self.spacing_m) != ndim:
            raise ValueError(
                f"origin {self.origin!r} and spacing_m {self.spacing_m!r} must have {ndim} entries"
                f" for shape {self.shape!r}"
            )
        if any(int(n) < 1 for n in self.shape):
            raise ValueError(f"shape must be positive, got {self.shape!r}")
        if not all(np.isfinite(o) for o in self.origin):
            raise ValueError(f"origin must be finite, got {self.origin!r}")
        if not all(np.isfinite(s) and s > 0 for s in self.spacing_m):
            raise ValueError(f"spacing_m must be finite and > 0, got {self.spacing_m!r}")
        object.__setattr__(self, "origin", tuple(float(o) for o in self.origin))
        object.__setattr__(self, "spacing_m", tuple(float(s) for s in self.spacing_m))
        object.__setattr__(self, "shape", tuple(int(n) for n in self.shape))

    @classmethod
    def square(cls, origin: tuple[float, ...], resolution_m: float, shape: tuple[int, ...]) -> "GridSpec":
        """Grid with the same cell size along every axis (a map grid)."""
        return cls(tuple(origin), (float(resolution_m),) * len(shape), tuple(shape))

    @classmethod
    def from_centres(cls, *axes: np.ndarray, rtol: float = REGULAR_RTOL, atol: float = 1e-9) -> "GridSpec":
        """Grid from 1-D cell-centre coordinates in (x, y[, z]) order.

        Raises ``ValueError`` naming the axis when the coordinates are not strictly
        increasing with a constant spacing (within ``rtol * spacing + atol``).
        """
        if len(axes) not in (2, 3):
            raise ValueError(f"need 2 or 3 coordinate axes, got {len(axes)}")
        origin, spacing, shape = [], [], []
        for name, raw in zip("xyz", axes):
            c = np.asarray(raw, dtype=np.float64).ravel()
            if c.size < 2:
                raise ValueError(f"axis {name} needs at least 2 coordinates, got {c.size}")
            if not np.all(np.isfinite(c)):
                raise ValueError(f"axis {name} has non-finite coordinates")
            d = np.diff(c)
            step = float(d.mean())
            if step <= 0 or np.max(np.abs(d - step)) > rtol * abs(step) + atol:
                raise ValueError(
                    f"axis {name} is not a regular grid: spacings range {d.min():.6g}..{d.max():.6g} m"
                )
            origin.append(float(c[0]) - 0.5 * step)
            spacing.append(step)
            shape.append(c.size)
        return cls(tuple(origin), tuple(spacing), tuple(reversed(shape)))

    @property
    def ndim(self) -> int:
        """Number of spatial dimensions (2 or 3)."""
        return len(self.shape)

    @property
    def counts_xyz(self) -> tuple[int, ...]:
        """Number of cells along (x, y[, z])."""
        return tuple(reversed(self.shape))

    @property
    def resolution_m(self) -> float:
        """The cell size of an isotropic grid; ``ValueError`` if spacings differ."""
        first = self.spacing_m[0]
        if any(abs(s - first) > REGULAR_RTOL * first for s in self.spacing_m):
            raise ValueError(f"grid is not isotropic: spacing_m={self.spacing_m!r}")
        return first

    @property
    def size_m(self) -> tuple[float, ...]:
        """Extent along (x, y[, z]), m."""
        return tuple(n * s for n, s in zip(self.counts_xyz, self.spacing_m))

    @property
    def upper(self) -> tuple[float, ...]:
        """World coordinates of the upper corner (x, y[, z])."""
        return tuple(o + e for o, e in zip(self.origin, self.size_m))

    def axis_centres(self) -> list[np.ndarray]:
        """Cell-centre coordinates along (x, y[, z])."""
        return [o + (np.arange(n) + 0.5) * s for o, s, n in zip(self.origin, self.spacing_m, self.counts_xyz)]

    def cell_centres(self) -> list[np.ndarray]:
        """Cell-centre coordinate arrays X, Y[, Z], each of ``shape``."""
        axes = self.axis_centres()
        mesh = np.meshgrid(*reversed(axes), indexing="ij")  # array order (z,) y, x
        return list(reversed(mesh))

    def points(self) -> np.ndarray:
        """All cell centres as an (ncells, ndim) array in (x, y[, z]) order, row-major."""
        return np.stack([c.ravel() for c in self.cell_centres()], axis=1)

    def fractional_index(self, points: np.ndarray) -> np.ndarray:
        """Continuous index in ARRAY order ((z,) row, col) of world points (n, ndim).

        Integer values are cell centres: index k corresponds to coordinate
        ``origin + (k + 0.5) * spacing``.
        """
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if p.shape[1] != self.ndim:
            raise ValueError(f"points must have shape (n, {self.ndim}), got {p.shape}")
        o = np.asarray(self.origin)
        s = np.asarray(self.spacing_m)
        return ((p - o) / s - 0.5)[:, ::-1]

    def cell_index(self, points: np.ndarray) -> np.ndarray:
        """Integer cell index in array order of world points (n, ndim); may be outside."""
        return np.floor(self.fractional_index(points) + 0.5).astype(np.int64)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean (n,): the point lies inside the grid's extent (closed box)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        lo = np.asarray(self.origin)
        hi = np.asarray(self.upper)
        return np.all((p >= lo) & (p <= hi), axis=1)
