"""Messages <-> core types for drift_forecast (the package's one codec module).

Organized grid PointCloud2 (DESIGN.md 5.1): ``height`` = ny (nz*ny in 3-D, levels
stacked bottom-up), ``width`` = nx, row-major with the row index = y, little-endian
float32 fields, ``is_dense`` true, ``header.stamp`` = the instant the template
becomes valid. Data are copied through numpy buffers, never Python lists.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointCloud2, PointField

from .grid import GridSpec
from .template import DriftTemplate

__all__ = [
    "CodecError",
    "grid_to_cloud",
    "grid_from_cloud",
    "template_to_msg",
    "template_from_msg",
    "stamp_to_seconds",
    "seconds_to_stamp",
]

_FLOAT32 = PointField.FLOAT32


class CodecError(ValueError):
    """A message that does not follow the contract; the text says what is wrong."""


def seconds_to_stamp(seconds: float | None) -> Time:
    """builtin_interfaces/Time from seconds (None -> 0)."""
    t = 0.0 if seconds is None else float(seconds)
    if not np.isfinite(t) or t < 0:
        raise CodecError(f"stamp must be finite and >= 0 s, got {seconds!r}")
    sec = int(np.floor(t))
    nanosec = int(round((t - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(sec=sec, nanosec=nanosec)


def stamp_to_seconds(stamp: Time) -> float:
    """Seconds from builtin_interfaces/Time."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _coord_names(ndim: int) -> tuple[str, ...]:
    return ("x", "y", "z")[:ndim]


def grid_to_cloud(
    grid: GridSpec, fields: dict[str, np.ndarray], *, stamp_s: float | None, frame_id: str
) -> PointCloud2:
    """Encode cell-centred arrays on ``grid`` as an organized PointCloud2.

    The coordinate fields (x, y[, z]) come first, then ``fields`` in their order.
    Each array has ``grid.shape``.
    """
    names = list(_coord_names(grid.ndim)) + list(fields)
    if len(set(names)) != len(names):
        raise CodecError(f"duplicate field names {names}")
    ncell = int(np.prod(grid.shape))
    packed = np.empty((*grid.shape, len(names)), dtype="<f4")
    for k, axis in enumerate(grid.axis_centres()):
        # broadcast the 1-D axis along its array dimension (x is the last one)
        view = [None] * grid.ndim
        view[grid.ndim - 1 - k] = slice(None)
        packed[..., k] = axis[tuple(view)]
    for k, (name, values) in enumerate(fields.items(), start=grid.ndim):
        arr = np.asarray(values)
        if arr.shape != grid.shape:
            raise CodecError(f"field {name!r} has shape {arr.shape}, grid is {grid.shape}")
        packed[..., k] = arr
    msg = PointCloud2()
    msg.header.frame_id = frame_id
    msg.header.stamp = seconds_to_stamp(stamp_s)
    nx = grid.shape[-1]
    msg.height = ncell // nx
    msg.width = nx
    msg.fields = [PointField(name=n, offset=4 * k, datatype=_FLOAT32, count=1) for k, n in enumerate(names)]
    msg.is_bigendian = False
    msg.point_step = 4 * len(names)
    msg.row_step = msg.point_step * nx
    msg.is_dense = True
    msg.data = packed.tobytes()
    return msg


def grid_from_cloud(
    msg: PointCloud2, required: tuple[str, ...], *, frame_id: str | None = "map", ndim: int | None = None
) -> tuple[GridSpec, dict[str, np.ndarray], float]:
    """Decode an organized grid PointCloud2; returns (grid, {field: array of grid.shape}, stamp_s).

    ``required`` names the data fields (besides the coordinates). 3-D is recognised by a
    ``z`` field. Raises ``CodecError`` saying what is wrong: frame, field names/types,
    sizes, non-finite values, coordinates that are not a regular grid.
    """
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise CodecError(f"frame_id is {msg.header.frame_id!r}, expected {frame_id!r}")
    if msg.is_bigendian:
        raise CodecError("big-endian point clouds are not supported (contract: little-endian float32)")
    offsets = {}
    for f in msg.fields:
        if f.datatype != _FLOAT32 or f.count != 1:
            raise CodecError(f"field {f.name!r} must be float32 with count 1 (datatype {f.datatype}, count {f.count})")
        offsets[f.name] = int(f.offset)
    has_z = "z" in offsets
    dims = 3 if has_z else 2
    if ndim is not None and dims != ndim:
        raise CodecError(f"expected a {ndim}-D grid, message is {dims}-D")
    coords = _coord_names(dims)
    missing = [n for n in (*coords, *required) if n not in offsets]
    if missing:
        raise CodecError(f"missing fields {missing}; message has {sorted(offsets)}")
    height, width, step = int(msg.height), int(msg.width), int(msg.point_step)
    if height < 1 or width < 2:
        raise CodecError(f"not an organized grid: height={height}, width={width}")
    if step < 4 * len(offsets) or any(o + 4 > step or o % 4 for o in offsets.values()):
        raise CodecError(f"point_step {step} does not fit the fields at offsets {offsets}")
    if int(msg.row_step) != step * width:
        raise CodecError(f"row_step {msg.row_step} != point_step*width = {step * width}")
    nbytes = height * int(msg.row_step)
    data = msg.data
    if len(data) != nbytes:
        raise CodecError(f"data has {len(data)} bytes, expected {nbytes} (height*row_step)")
    raw = np.frombuffer(memoryview(data).cast("B"), dtype="<f4")
    table = raw.reshape(height * width, step // 4)
    columns = {n: table[:, offsets[n] // 4].astype(np.float64) for n in (*coords, *required)}
    for n, col in columns.items():
        if not np.all(np.isfinite(col)):
            raise CodecError(f"field {n!r} has {int(np.count_nonzero(~np.isfinite(col)))} non-finite values")
    if dims == 2:
        shape: tuple[int, ...] = (height, width)
    else:
        zcol = columns["z"].reshape(height, width)
        nz = int(np.unique(np.round(zcol[:, 0], 3)).size)
        if nz < 2 or height % nz:
            raise CodecError(f"3-D cloud: height {height} is not nz*ny (found {nz} distinct z levels)")
        shape = (nz, height // nz, width)
    arrays = {n: c.reshape(shape) for n, c in columns.items()}
    axes = [arrays["x"][(0,) * (dims - 1)], arrays["y"][(0,) * (dims - 2) + (slice(None), 0)]]
    if dims == 3:
        axes.append(arrays["z"][:, 0, 0])
    scale = max(float(np.max(np.abs(a))) for a in axes) if axes else 0.0
    atol = 8 * float(np.finfo(np.float32).eps) * max(scale, 1.0)
    try:
        grid = GridSpec.from_centres(*axes, atol=atol)
    except ValueError as exc:
        raise CodecError(f"coordinates do not form a regular grid: {exc}") from None
    for n, expected in zip(coords, grid.cell_centres()):
        tol = 1e-3 * min(grid.spacing_m) + atol
        if np.max(np.abs(arrays[n] - expected)) > tol:
            raise CodecError(f"coordinate field {n!r} is not a regular row-major grid (row index = y)")
    return grid, {n: arrays[n] for n in required}, stamp_to_seconds(msg.header.stamp)


def template_to_msg(template: DriftTemplate, *, frame_id: str = "map") -> PointCloud2:
    """Drift template -> PointCloud2 (fields x, y, u, v; 3-D: x, y, z, u, v, w)."""
    names = ("u", "v", "w")[: template.grid.ndim]
    fields = {n: template.components[k] for k, n in enumerate(names)}
    return grid_to_cloud(template.grid, fields, stamp_s=template.valid_from_s, frame_id=frame_id)


def template_from_msg(msg: PointCloud2, *, frame_id: str | None = "map") -> DriftTemplate:
    """PointCloud2 -> drift template; ``CodecError`` on anything off-contract."""
    ndim = 3 if any(f.name == "z" for f in msg.fields) else 2
    names = ("u", "v", "w")[:ndim]
    grid, arrays, stamp_s = grid_from_cloud(msg, names, frame_id=frame_id, ndim=ndim)
    return DriftTemplate(grid, np.stack([arrays[n] for n in names]), valid_from_s=stamp_s, name="msg")
