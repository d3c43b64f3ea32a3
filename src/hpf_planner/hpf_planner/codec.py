"""Messages <-> core types for hpf_planner (the package's one codec module).

Guidance (DESIGN.md 5.2): an organized PointCloud2 over the planner grid with float32
fields x, y, potential, gx, gy (3-D: x, y, z, potential, gx, gy, gz); (gx, gy) is the
unit vector of -grad V, zero inside obstacles and at the target; ``header.stamp`` =
when the policy becomes active.
"""

from __future__ import annotations

import numpy as np
from drift_forecast.codec import CodecError, grid_from_cloud, grid_to_cloud
from sensor_msgs.msg import PointCloud2

from .guidance import GuidanceField

__all__ = ["guidance_to_msg", "guidance_from_msg", "CodecError"]


def guidance_to_msg(field: GuidanceField, stamp_s: float | None = None, *, frame_id: str = "map") -> PointCloud2:
    """GuidanceField -> PointCloud2; stamp defaults to the field's ``valid_from_s``."""
    names = ("gx", "gy", "gz")[: field.grid.ndim]
    fields = {"potential": field.potential}
    fields.update({n: field.direction[k] for k, n in enumerate(names)})
    stamp = field.valid_from_s if stamp_s is None else stamp_s
    return grid_to_cloud(field.grid, fields, stamp_s=stamp, frame_id=frame_id)


def guidance_from_msg(msg: PointCloud2, *, frame_id: str | None = "map") -> GuidanceField:
    """PointCloud2 -> GuidanceField; ``CodecError`` when off-contract or not unit/zero vectors."""
    ndim = 3 if any(f.name == "z" for f in msg.fields) else 2
    names = ("gx", "gy", "gz")[:ndim]
    grid, arrays, stamp_s = grid_from_cloud(msg, ("potential", *names), frame_id=frame_id, ndim=ndim)
    direction = np.stack([arrays[n] for n in names])
    norm = np.sqrt(np.sum(direction**2, axis=0))
    bad = (norm > 1e-3) & (np.abs(norm - 1.0) > 1e-3)
    if np.any(bad):
        raise CodecError(f"guidance has {int(bad.sum())} vectors that are neither unit nor zero")
    return GuidanceField(grid, arrays["potential"], direction, valid_from_s=stamp_s)
