"""Coordinate axes of drift files: 1-D cell-centre axes checked and turned into a regular grid.

Shared by the ``.npz`` reader (:mod:`drift_forecast.sources`) and the NetCDF reader (:mod:`drift_forecast.netcdf`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hpf_common.grid import GridSpec

__all__ = ["regular_axis", "grid_from_axes"]


def regular_axis(values: Any, name: str, where: str) -> tuple[np.ndarray, bool]:
    """Validate a 1-D coordinate axis; returns it increasing and whether it was flipped.

    Raises ``ValueError`` naming ``where`` and the axis when it is not 1-D, has fewer
    than 2 values, is not finite or not strictly monotonic.
    """
    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{where}: coordinate {name!r} must be 1-D, got shape {a.shape}")
    if a.size < 2:
        raise ValueError(f"{where}: coordinate {name!r} needs at least 2 values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: coordinate {name!r} has non-finite values")
    d = np.diff(a)
    if np.all(d > 0):
        return a, False
    if np.all(d < 0):
        return a[::-1].copy(), True
    raise ValueError(f"{where}: coordinate {name!r} is not strictly monotonic")


def grid_from_axes(where: str, *axes: tuple[str, Any]) -> tuple[GridSpec, list[bool]]:
    """Regular grid from named 1-D centre axes in (x, y[, z]) order; also which axes were flipped."""
    increasing, flipped = [], []
    for name, values in axes:
        a, f = regular_axis(values, name, where)
        increasing.append(a)
        flipped.append(f)
    try:
        grid = GridSpec.from_centres(*increasing)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    return grid, flipped
