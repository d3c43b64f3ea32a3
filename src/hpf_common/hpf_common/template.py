"""The drift template: one forecast of the drift (wind or current) field.

Drift vector = velocity of the air (or water) mass, the direction it moves TOWARD,
m/s, ENU. Template i is valid from ``valid_from_s`` (T_i, paper sec. IV) until the
next template's start; the last one forever.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .grid import GridSpec
from .interpolate import interpolate

__all__ = ["DriftTemplate"]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class DriftTemplate:
    """A drift vector field on a regular grid.

    Parameters
    ----------
    grid : GridSpec
        Where the field is sampled (cell centres).
    components : ndarray
        ``(ndim, *grid.shape)`` float64: (u, v[, w]) in m/s, ENU, toward.
    valid_from_s : float or None
        Time (s) from which the template holds; None = from the start of the mission.
    name : str
        Human-readable origin (scenario spec or file).
    """

    grid: GridSpec
    components: np.ndarray
    valid_from_s: float | None = None
    name: str = field(default="")

    def __post_init__(self) -> None:
        comps = np.asarray(self.components, dtype=np.float64)
        expected = (self.grid.ndim, *self.grid.shape)
        if comps.shape != expected:
            raise ValueError(f"drift components shape {comps.shape} does not match grid, expected {expected}")
        if not np.all(np.isfinite(comps)):
            bad = int(np.count_nonzero(~np.isfinite(comps)))
            raise ValueError(f"drift field '{self.name}' has {bad} non-finite (NaN/inf) values")
        if self.valid_from_s is not None and not np.isfinite(self.valid_from_s):
            raise ValueError(f"valid_from_s must be finite, got {self.valid_from_s!r}")
        comps.setflags(write=False)
        object.__setattr__(self, "components", comps)

    @classmethod
    def from_uv(
        cls, grid: GridSpec, u: np.ndarray, v: np.ndarray, w: np.ndarray | None = None, **kw: object
    ) -> "DriftTemplate":
        """Build from separate component arrays of ``grid.shape``."""
        comps = [u, v] + ([w] if w is not None else [])
        arrays = [np.asarray(c, dtype=np.float64) for c in comps]
        for name, a in zip("uvw", arrays):
            if a.shape != grid.shape:
                raise ValueError(f"drift component {name} has shape {a.shape}, grid is {grid.shape}")
        return cls(grid, np.stack(arrays), **kw)  # type: ignore[arg-type]

    @classmethod
    def zeros(cls, grid: GridSpec, **kw: object) -> "DriftTemplate":
        """The no-drift field on ``grid``."""
        return cls(grid, np.zeros((grid.ndim, *grid.shape)), **kw)  # type: ignore[arg-type]

    @property
    def u(self) -> np.ndarray:
        """Eastward component, m/s."""
        return self.components[0]

    @property
    def v(self) -> np.ndarray:
        """Northward component, m/s."""
        return self.components[1]

    @property
    def w(self) -> np.ndarray | None:
        """Upward component (3-D only), m/s."""
        return self.components[2] if self.grid.ndim == 3 else None

    @property
    def speed(self) -> np.ndarray:
        """|Psi|, m/s."""
        return np.sqrt(np.sum(self.components**2, axis=0))

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Drift at world points (n, ndim), bilinear, zero outside the grid's extent."""
        return interpolate(self.grid, self.components, points, outside=0.0)

    def on_grid(self, grid: GridSpec) -> "DriftTemplate":
        """Resample bilinearly onto another grid; cells outside this extent get zero (with a warning)."""
        if grid == self.grid:
            return self
        if grid.ndim != self.grid.ndim:
            if grid.ndim == 3 and self.grid.ndim == 2:
                return self._extrude(grid)
            raise ValueError(f"cannot resample a {self.grid.ndim}-D drift onto a {grid.ndim}-D grid")
        pts = grid.points()
        inside = self.grid.contains(pts)
        if not np.all(inside):
            _LOG.warning(
                "drift '%s' covers %.1f%% of the planning grid; cells outside get zero drift",
                self.name,
                100.0 * inside.mean(),
            )
        comps = self.sample(pts).T.reshape(grid.ndim, *grid.shape)
        return DriftTemplate(grid, comps, self.valid_from_s, self.name)

    def _extrude(self, grid: GridSpec) -> "DriftTemplate":
        """A 2-D field used on a 3-D grid: same horizontal wind at every level, w = 0."""
        flat = GridSpec(grid.origin[:2], grid.spacing_m[:2], grid.shape[1:])
        horiz = self.on_grid(flat).components
        comps = np.zeros((3, *grid.shape))
        comps[0] = horiz[0][None]
        comps[1] = horiz[1][None]
        return DriftTemplate(grid, comps, self.valid_from_s, self.name)

    def with_time(self, valid_from_s: float | None) -> "DriftTemplate":
        """Same field, another validity start."""
        return DriftTemplate(self.grid, self.components, valid_from_s, self.name)
