"""Messages <-> core types for drift_forecast (the package's one codec module).

Organized grid PointCloud2 (DESIGN.md 5.1): ``height`` = ny (nz*ny in 3-D, levels
stacked bottom-up), ``width`` = nx, row-major with the row index = y, little-endian
float32 fields, ``is_dense`` true, ``header.stamp`` = the instant the template
becomes valid. Data are copied through numpy buffers, never Python lists.

nav_msgs/OccupancyGrid <-> :class:`hpf_common.workspace.OccupancyMap` as nav2's
map_server publishes it: int8 cells row-major from the bottom row (row 0 at
``info.origin``), 100 occupied, 0 free, -1 unknown; ``info.origin`` the lower-left
corner of cell (0, 0). Thresholds and ``negate`` are applied when the map YAML is
read (``maps.load_map_yaml``), exactly once, as map_server does.

``map_3d`` (docs/contract_changes.md) <-> :class:`hpf_common.workspace.VoxelMap`: the organized grid
PointCloud2 above with one point per voxel (``height`` = nz*ny, layers stacked bottom-up, ``width`` = nx),
float32 fields ``x, y, z, occupancy, ground``: ``occupancy`` as in an OccupancyGrid (0 free, 100 occupied,
-1 unknown; >= ``OCCUPIED_THRESHOLD`` is an obstacle), ``ground`` the column's ground height in m (the same on
every layer; optional on decode, else the top of the occupied run at the bottom of the column).

Also the CDR (de)serialization used for rosbag2 (``rclpy.serialization``), so that a
bag holds exactly the message a node publishes, and the forecast-bag helpers that
tie :mod:`drift_forecast.bags` (ROS-free) to these messages.
"""

from __future__ import annotations

import array
import logging
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from hpf_common.grid import GridSpec
from hpf_common.liveness import Beat
from hpf_common.ros.stamps import CodecError, seconds_to_stamp, stamp_to_seconds
from hpf_common.template import DriftTemplate
from hpf_common.workspace import OCCUPIED_THRESHOLD, OccupancyMap, VoxelMap
from nav_msgs.msg import OccupancyGrid
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField

if TYPE_CHECKING:  # the bag module (rosbags) is imported where a bag is read or written: nodes start without it
    from . import bags

from .maps import load_map_yaml, save_map_yaml

__all__ = [
    "CodecError",
    "POINTCLOUD2_TYPE",
    "OCCUPANCY_GRID_TYPE",
    "grid_to_cloud",
    "grid_from_cloud",
    "template_to_msg",
    "template_from_msg",
    "template_to_cdr",
    "template_from_cdr",
    "occupancy_to_msg",
    "occupancy_from_msg",
    "voxels_to_msg",
    "voxels_from_msg",
    "map_yaml_to_msg",
    "msg_to_map_yaml",
    "stamp_to_seconds",
    "seconds_to_stamp",
    "write_forecast_bag",
    "forecast_times",
    "bag_qos",
    "read_forecast_bag",
    "heartbeat_to_msg",
    "heartbeat_from_msg",
]

_LOG = logging.getLogger(__name__)
_FLOAT32 = PointField.FLOAT32
_TYPE_NAMES = {1: "int8", 2: "uint8", 3: "int16", 4: "uint16", 5: "int32", 6: "uint32", 7: "float32", 8: "float64"}
#: rosbag2 type names of the messages this module makes.
POINTCLOUD2_TYPE = "sensor_msgs/msg/PointCloud2"
OCCUPANCY_GRID_TYPE = "nav_msgs/msg/OccupancyGrid"
#: Largest |coordinate| / spacing ratio a float32 cloud can carry without cells merging.
_MAX_COORD_TO_SPACING = 2.0**20


def _coord_names(ndim: int) -> tuple[str, ...]:
    return ("x", "y", "z")[:ndim]


def _check_frame(frame_id: str) -> None:
    if not isinstance(frame_id, str) or not frame_id.strip():
        raise CodecError(f"frame_id must be a non-empty string, got {frame_id!r}")


def grid_to_cloud(
    grid: GridSpec, fields: dict[str, np.ndarray], *, stamp_s: float | None, frame_id: str
) -> PointCloud2:
    """Encode cell-centred arrays on ``grid`` as an organized PointCloud2.

    The coordinate fields (x, y[, z]) come first, then ``fields`` in their order.
    Each array has ``grid.shape`` and finite values (a decoder rejects anything else,
    so the encoder does too). Every axis needs at least 2 cells: the spacing of a
    1-cell axis cannot be recovered from its coordinates.
    """
    _check_frame(frame_id)
    names = list(_coord_names(grid.ndim)) + list(fields)
    if len(set(names)) != len(names):
        raise CodecError(f"duplicate field names {names}")
    if min(grid.shape) < 2:
        raise CodecError(f"grid shape {grid.shape} has an axis with < 2 cells; its spacing could not be decoded")
    ratio = max(max(abs(o), abs(u)) / s for o, u, s in zip(grid.origin, grid.upper, grid.spacing_m))
    if ratio > _MAX_COORD_TO_SPACING:
        raise CodecError(
            f"grid origin {grid.origin} is too far from 0 for its spacing {grid.spacing_m} in float32"
            " coordinates; shift the frame"
        )
    packed = np.empty((*grid.shape, len(names)), dtype="<f4")
    for k, axis in enumerate(grid.axis_centres()):
        # broadcast the 1-D axis along its array dimension (x is the last one)
        view: list[slice | None] = [None] * grid.ndim
        view[grid.ndim - 1 - k] = slice(None)
        packed[..., k] = axis[tuple(view)]
    for k, (name, values) in enumerate(fields.items(), start=grid.ndim):
        arr = np.asarray(values)
        if arr.shape != grid.shape:
            raise CodecError(f"field {name!r} has shape {arr.shape}, grid is {grid.shape}")
        with np.errstate(over="ignore", invalid="ignore"):  # out-of-range values become inf: reported below
            packed[..., k] = arr
        if not np.all(np.isfinite(packed[..., k])):
            bad = int(np.count_nonzero(~np.isfinite(packed[..., k])))
            raise CodecError(f"field {name!r} has {bad} values that are not finite in float32")
    msg = PointCloud2()
    msg.header.frame_id = frame_id
    msg.header.stamp = seconds_to_stamp(stamp_s)
    nx = grid.shape[-1]
    msg.height = packed.size // (nx * len(names))
    msg.width = nx
    msg.fields = [PointField(name=n, offset=4 * k, datatype=_FLOAT32, count=1) for k, n in enumerate(names)]
    msg.is_bigendian = False
    msg.point_step = 4 * len(names)
    msg.row_step = msg.point_step * nx
    msg.is_dense = True
    data = array.array("B")
    data.frombytes(packed.data.cast("B"))  # one copy, straight from the numpy buffer
    msg.data = data
    return msg


def _field_offsets(msg: PointCloud2) -> dict[str, int]:
    offsets: dict[str, int] = {}
    for f in msg.fields:
        if f.name in offsets:
            raise CodecError(f"field {f.name!r} appears twice")
        if f.datatype != _FLOAT32 or f.count != 1:
            kind = _TYPE_NAMES.get(int(f.datatype), f"datatype {f.datatype}")
            raise CodecError(f"field {f.name!r} must be float32 with count 1, got {kind} with count {f.count}")
        if f.offset % 4:
            raise CodecError(f"field {f.name!r} has offset {f.offset}, not a multiple of 4")
        offsets[f.name] = int(f.offset)
    used = sorted(offsets.values())
    if len(set(used)) != len(used):
        raise CodecError(f"fields overlap: offsets {offsets}")
    return offsets


def _z_levels(z_rows: np.ndarray) -> int:
    """Number of z levels of a 3-D cloud: levels are blocks of ny rows with one z each."""
    changes = np.flatnonzero(z_rows != z_rows[0])
    ny = int(changes[0]) if changes.size else z_rows.size
    return z_rows.size // ny if ny and z_rows.size % ny == 0 else 0


def grid_from_cloud(
    msg: PointCloud2, required: tuple[str, ...], *, frame_id: str | None = "map", ndim: int | None = None
) -> tuple[GridSpec, dict[str, np.ndarray], float]:
    """Decode an organized grid PointCloud2; returns (grid, {field: array of grid.shape}, stamp_s).

    ``required`` names the data fields (besides the coordinates); other fields are
    ignored. 3-D is recognised by a ``z`` field. Raises ``CodecError`` saying what is
    wrong: frame, field names/types/offsets, sizes, non-finite values, coordinates
    that are not a regular row-major grid (row index = y).
    """
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise CodecError(f"frame_id is {msg.header.frame_id!r}, expected {frame_id!r}")
    if msg.is_bigendian:
        raise CodecError("big-endian point clouds are not supported (contract: little-endian float32)")
    offsets = _field_offsets(msg)
    dims = 3 if "z" in offsets else 2
    if ndim is not None and dims != ndim:
        raise CodecError(f"expected a {ndim}-D grid, message is {dims}-D")
    coords = _coord_names(dims)
    missing = [n for n in (*coords, *required) if n not in offsets]
    if missing:
        raise CodecError(f"missing fields {missing}; message has {sorted(offsets)}")
    height, width, step = int(msg.height), int(msg.width), int(msg.point_step)
    if height < 2 or width < 2:
        raise CodecError(f"not an organized grid: height={height}, width={width} (both must be >= 2)")
    if step < 4 * len(offsets) or any(o + 4 > step for o in offsets.values()):
        raise CodecError(f"point_step {step} does not fit the fields at offsets {offsets}")
    if step % 4:
        raise CodecError(f"point_step {step} is not a multiple of 4")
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
        bad = int(np.count_nonzero(~np.isfinite(col)))
        if bad:
            raise CodecError(f"field {n!r} has {bad} non-finite values")
    if dims == 2:
        shape: tuple[int, ...] = (height, width)
    else:
        nz = _z_levels(table[::width, offsets["z"] // 4])
        if nz < 2:
            raise CodecError(f"3-D cloud: height {height} is not nz*ny with >= 2 z levels of equal row counts")
        shape = (nz, height // nz, width)
    arrays = {n: c.reshape(shape) for n, c in columns.items()}
    level0_x = arrays["x"].reshape(-1, shape[-2], width)[0]  # the first z level (the only one in 2-D)
    level0_y = arrays["y"].reshape(-1, shape[-2], width)[0]
    axes = [level0_x[0, :], level0_y[:, 0]]
    if dims == 3:
        axes.append(arrays["z"][:, 0, 0])
        if shape[1] < 2:
            raise CodecError(f"3-D cloud: each z level has {shape[1]} row(s); need >= 2")
    scale = max(float(np.max(np.abs(a))) for a in axes)
    atol = 8 * float(np.finfo(np.float32).eps) * max(scale, 1.0)
    try:
        grid = GridSpec.from_centres(*axes, atol=atol)
    except ValueError as exc:
        raise CodecError(f"coordinates do not form a regular grid: {exc}") from None
    tol = 1e-3 * min(grid.spacing_m) + atol
    for n, axis, k in zip(coords, grid.axis_centres(), range(dims)):
        view: list[slice | None] = [None] * dims
        view[dims - 1 - k] = slice(None)
        err = float(np.max(np.abs(arrays[n] - axis[tuple(view)])))
        if err > tol:
            raise CodecError(
                f"coordinate field {n!r} is not a regular row-major grid (row index = y): off by up to {err:.3g} m"
            )
    return grid, {n: arrays[n] for n in required}, stamp_to_seconds(msg.header.stamp)


def template_to_msg(template: DriftTemplate, *, frame_id: str = "map") -> PointCloud2:
    """Drift template -> PointCloud2 (fields x, y, u, v; 3-D: x, y, z, u, v, w); stamp = valid-from (None -> 0)."""
    names = ("u", "v", "w")[: template.grid.ndim]
    fields = {n: template.components[k] for k, n in enumerate(names)}
    return grid_to_cloud(template.grid, fields, stamp_s=template.valid_from_s, frame_id=frame_id)


def template_from_msg(msg: PointCloud2, *, frame_id: str | None = "map", name: str = "msg") -> DriftTemplate:
    """PointCloud2 -> drift template; ``CodecError`` on anything off-contract."""
    ndim = 3 if any(f.name == "z" for f in msg.fields) else 2
    names = ("u", "v", "w")[:ndim]
    grid, arrays, stamp_s = grid_from_cloud(msg, names, frame_id=frame_id, ndim=ndim)
    return DriftTemplate(grid, np.stack([arrays[n] for n in names]), valid_from_s=stamp_s, name=name)


def template_to_cdr(template: DriftTemplate, *, frame_id: str = "map") -> bytes:
    """The CDR bytes of :func:`template_to_msg` (what a rosbag2 bag stores)."""
    return bytes(serialize_message(template_to_msg(template, frame_id=frame_id)))


def _deserialize(data: bytes, msg_type: Any, what: str) -> Any:
    try:
        return deserialize_message(bytes(data), msg_type)
    except Exception as exc:  # noqa: BLE001 - the CDR layer raises assorted types
        raise CodecError(f"{what}: {len(data)} bytes are not a valid CDR {msg_type.__name__} ({exc})") from None


def template_from_cdr(data: bytes, *, frame_id: str | None = "map", name: str = "bag") -> DriftTemplate:
    """Drift template from CDR bytes of a PointCloud2; ``CodecError`` if malformed or off-contract."""
    return template_from_msg(_deserialize(data, PointCloud2, "drift template"), frame_id=frame_id, name=name)


def occupancy_to_msg(occ: OccupancyMap, *, frame_id: str = "map", stamp_s: float | None = None) -> OccupancyGrid:
    """OccupancyMap -> nav_msgs/OccupancyGrid as nav2's map_server publishes it.

    ``info.origin`` = the lower-left corner of cell (0, 0), identity orientation;
    ``data`` row-major from the bottom row; ``stamp_s`` sets ``header.stamp`` and
    ``info.map_load_time``.
    """
    _check_frame(frame_id)
    grid: GridSpec = occ.grid
    if grid.ndim != 2:
        raise CodecError(f"an OccupancyGrid is 2-D; map grid is {grid.ndim}-D")
    cells = np.asarray(occ.data)
    if cells.shape != grid.shape:
        raise CodecError(f"map data shape {cells.shape} does not match its grid {grid.shape}")
    _check_cells(cells)
    msg = OccupancyGrid()
    msg.header.frame_id = frame_id
    msg.header.stamp = seconds_to_stamp(stamp_s)
    msg.info.map_load_time = msg.header.stamp
    msg.info.resolution = float(grid.resolution_m)
    msg.info.height, msg.info.width = grid.shape
    msg.info.origin.position.x, msg.info.origin.position.y = (float(o) for o in grid.origin)
    msg.info.origin.orientation.w = 1.0
    msg.data = array.array("b", np.ascontiguousarray(cells, dtype=np.int8).tobytes())
    return msg


def _check_cells(cells: np.ndarray) -> None:
    bad = (cells < -1) | (cells > 100)
    if np.any(bad):
        raise CodecError(
            f"occupancy values must be -1 (unknown) or 0..100; found {int(bad.sum())} outside, e.g."
            f" {int(cells[bad].ravel()[0])}"
        )


def occupancy_from_msg(msg: OccupancyGrid, *, frame_id: str | None = "map") -> OccupancyMap:
    """nav_msgs/OccupancyGrid -> OccupancyMap; ``CodecError`` when off-contract.

    Rejects: another frame, a non-positive or non-finite resolution, an empty grid,
    ``len(data) != width*height``, values outside -1..100, a non-finite origin, and a
    rotated origin (the map grid is axis-aligned in ``map``).
    """
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise CodecError(f"frame_id is {msg.header.frame_id!r}, expected {frame_id!r}")
    info = msg.info
    res = float(info.resolution)
    if not math.isfinite(res) or res <= 0:
        raise CodecError(f"resolution must be finite and > 0, got {res!r}")
    width, height = int(info.width), int(info.height)
    if width < 1 or height < 1:
        raise CodecError(f"empty map: width={width}, height={height}")
    if len(msg.data) != width * height:
        raise CodecError(f"data has {len(msg.data)} cells, expected width*height = {width * height}")
    pos, q = info.origin.position, info.origin.orientation
    if not all(math.isfinite(v) for v in (pos.x, pos.y, pos.z, q.x, q.y, q.z, q.w)):
        raise CodecError("map origin has non-finite values")
    norm = math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)
    if norm < 1e-9 or abs(abs(q.w) / norm - 1.0) > 1e-6:
        yaw = 2.0 * math.atan2(q.z, q.w)
        raise CodecError(f"map origin is rotated (yaw {yaw:.4g} rad, quaternion {q}); only axis-aligned maps")
    cells = np.frombuffer(memoryview(msg.data).cast("B"), dtype=np.int8).reshape(height, width)
    _check_cells(cells)
    grid = GridSpec.square((float(pos.x), float(pos.y)), res, (height, width))
    return OccupancyMap(grid, cells.copy())


def voxels_to_msg(voxels: VoxelMap, *, frame_id: str = "map", stamp_s: float | None = None) -> PointCloud2:
    """VoxelMap -> the ``map_3d`` PointCloud2 (module docstring): occupancy 0 / 100 and the ground of every column."""
    if not isinstance(voxels, VoxelMap):
        raise CodecError(f"voxels_to_msg needs a VoxelMap, got {type(voxels).__name__}")
    grid = voxels.grid
    occupancy = np.where(voxels.occupied, 100.0, 0.0)
    ground = np.broadcast_to(voxels.ground_m, grid.shape)
    return grid_to_cloud(grid, {"occupancy": occupancy, "ground": ground}, stamp_s=stamp_s, frame_id=frame_id)


def voxels_from_msg(msg: PointCloud2, *, frame_id: str | None = "map", unknown_is_obstacle: bool = True) -> VoxelMap:
    """The ``map_3d`` PointCloud2 -> VoxelMap; ``CodecError`` naming what is off-contract.

    Besides :func:`grid_from_cloud`'s checks: a cloud without ``z`` (not a voxel grid), occupancy values that are
    not -1 or integers 0..100, and a ``ground`` that changes along a column. Unknown voxels (-1) are obstacles
    unless ``unknown_is_obstacle`` is False.
    """
    names = {f.name for f in msg.fields}
    if "z" not in names:
        raise CodecError(f"map_3d needs a 3-D voxel grid with fields x, y, z, occupancy; message has {sorted(names)}")
    required = ("occupancy", "ground") if "ground" in names else ("occupancy",)
    grid, arrays, _ = grid_from_cloud(msg, required, frame_id=frame_id, ndim=3)
    values = arrays["occupancy"]
    bad = (values != np.round(values)) | (values < -1) | (values > 100)
    if np.any(bad):
        raise CodecError(f"occupancy must be -1 (unknown) or an integer 0..100; {int(bad.sum())} voxels are not,"
                         f" e.g. {float(values[bad].ravel()[0]):g}")
    occupied = values >= OCCUPIED_THRESHOLD
    if unknown_is_obstacle:
        occupied |= values < 0
    if "ground" not in arrays:
        return VoxelMap.from_occupied(grid, occupied)
    ground = arrays["ground"]
    spread = float(np.max(np.ptp(ground, axis=0)))
    if spread > 1e-6 * max(1.0, float(np.max(np.abs(ground)))):
        raise CodecError(f"field 'ground' must be the same on every layer of a column; it varies by up to"
                         f" {spread:.3g} m")
    return VoxelMap(grid, occupied, ground[0])


def map_yaml_to_msg(path: str | Path, *, frame_id: str = "map", stamp_s: float | None = None) -> OccupancyGrid:
    """A nav2 map YAML (+ image) as the OccupancyGrid nav2's map_server publishes for it."""
    return occupancy_to_msg(load_map_yaml(path), frame_id=frame_id, stamp_s=stamp_s)


def msg_to_map_yaml(
    msg: OccupancyGrid, path: str | Path, *, mode: str = "trinary", frame_id: str | None = "map"
) -> Path:
    """Save an OccupancyGrid as nav2's map_saver does (YAML + image); ``raw`` mode keeps every value exactly."""
    return save_map_yaml(path, occupancy_from_msg(msg, frame_id=frame_id), mode=mode)


def bag_qos(profile: QoSProfile) -> bags.BagQos:
    """The offered QoS to record for a publisher with this rclpy profile (``bags.BagRecorder.write``)."""
    from . import bags

    return bags.BagQos(
        reliable=profile.reliability != ReliabilityPolicy.BEST_EFFORT,
        transient_local=profile.durability == DurabilityPolicy.TRANSIENT_LOCAL,
        depth=max(1, int(profile.depth)),
    )


def write_forecast_bag(
    path: str | Path,
    templates: Sequence[DriftTemplate],
    *,
    storage: str = "mcap",
    topic: str = "/drift/templates",
    frame_id: str = "map",
) -> Path:
    """Write templates to a new rosbag2 bag, one PointCloud2 per template.

    The log time of message i is its valid-from stamp (so ``ros2 bag play`` keeps the
    original relative timing); the connection's offered QoS is reliable + transient
    local, depth 32, so the replay is latched like the forecast node's topic.
    """
    from . import bags

    if not templates:
        raise ValueError("no templates to write")
    with bags.BagRecorder(path, storage=storage) as rec:
        for t in templates:
            stamp = seconds_to_stamp(t.valid_from_s)
            rec.write(topic, POINTCLOUD2_TYPE, template_to_cdr(t, frame_id=frame_id),
                      stamp.sec * 1_000_000_000 + stamp.nanosec, qos=bags.FORECAST_QOS)
    return Path(path)


def _pick_topic(topics: dict[str, bags.TopicSummary], topic: str | None, path: Path) -> str:
    from . import bags

    clouds = sorted(n for n, s in topics.items() if s.type_name == POINTCLOUD2_TYPE)
    wanted = [topic] if topic else ["drift/templates"]
    for name in wanted:
        for cand in (name, "/" + name.lstrip("/"), name.lstrip("/")):
            if cand in clouds:
                return cand
    if topic is None and len(clouds) == 1:
        return clouds[0]
    if topic is not None and topic in topics:
        raise bags.BagError(f"{path}: topic {topic!r} has type {topics[topic].type_name}, not {POINTCLOUD2_TYPE}")
    raise bags.BagError(
        f"{path}: no {POINTCLOUD2_TYPE} topic {'named ' + repr(topic) if topic else 'drift/templates'}"
        f" (PointCloud2 topics: {clouds or 'none'}; all topics: {sorted(topics) or 'none'})"
    )


def read_forecast_bag(
    path: str | Path, *, topic: str | None = None, frame_id: str | None = "map"
) -> list[DriftTemplate]:
    """Drift templates from a rosbag2 bag (MCAP or sqlite3, ours or ``ros2 bag record``'s).

    The topic is ``topic`` (with or without the leading slash), else ``drift/templates``,
    else the bag's only PointCloud2 topic. Templates come sorted by valid-from stamp; a
    later message with the same stamp replaces the earlier one (DESIGN.md 5.1). Raises
    ``ValueError`` (``bags.BagError`` or ``CodecError``) naming the bag and the problem.
    """
    from . import bags

    bag = Path(path)
    summary = bags.bag_summary(bag)
    name = _pick_topic(summary.topics, topic, bag)
    by_stamp: dict[float, DriftTemplate] = {}
    count = 0
    for k, m in enumerate(bags.read_bag(bag, topics=[name])):
        count += 1
        try:
            t = template_from_cdr(m.data, frame_id=frame_id, name=f"{bag.name}#{k}")
        except CodecError as exc:
            raise CodecError(f"{bag}: message {k} on {name}: {exc}") from None
        by_stamp[float(t.valid_from_s or 0.0)] = t
    if not by_stamp:
        raise bags.BagError(f"{bag}: topic {name} holds no messages")
    if count < summary.topics[name].count:
        raise bags.BagError(f"{bag} is truncated: its index lists {summary.topics[name].count} messages on {name},"
                            f" only {count} could be read")
    return [by_stamp[s] for s in sorted(by_stamp)]


def forecast_times(templates: Iterable[DriftTemplate]) -> list[float]:
    """Valid-from times (s) of templates, None read as 0."""
    return [float(t.valid_from_s or 0.0) for t in templates]




def heartbeat_to_msg(beat: Beat) -> DiagnosticStatus:
    """A heartbeat as diagnostic_msgs/DiagnosticStatus: name = node, hardware_id = instance, message = output."""
    st = DiagnosticStatus()
    st.level = DiagnosticStatus.OK
    st.name, st.hardware_id, st.message = beat.node, beat.instance, beat.output
    st.values = [KeyValue(key="seq", value=str(int(beat.seq)))]
    return st


def heartbeat_from_msg(msg: DiagnosticStatus) -> Beat:
    """The :class:`~hpf_common.liveness.Beat` a heartbeat carries (CodecError without an instance)."""
    if not msg.hardware_id:
        raise CodecError("heartbeat without an instance id (hardware_id)")
    seq = next((kv.value for kv in msg.values if kv.key == "seq"), "0")
    try:
        n = int(seq)
    except ValueError:
        raise CodecError(f"heartbeat seq {seq!r} is not an integer") from None
    return Beat(msg.name, msg.hardware_id, msg.message, n)
