"""Messages <-> core types for hpf_planner (the package's one codec module).

Guidance (DESIGN.md 5.2): an organized PointCloud2 over the planner grid with float32
fields x, y, potential, gx, gy (3-D: x, y, z, potential, gx, gy, gz); (gx, gy) is the
unit vector of -grad V, zero inside obstacles and at the target; ``header.stamp`` =
when the policy becomes active.

Plan outputs (DESIGN.md 5): ``hpf/path`` nav_msgs/Path with every pose stamped with its
planned pass time; ``hpf/breakaway_points`` PoseArray; ``hpf/status`` DiagnosticArray
with one status named ``hpf_planner``; ``hpf/markers`` MarkerArray for RViz.
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from drift_forecast.codec import CodecError, grid_from_cloud, grid_to_cloud, seconds_to_stamp
from geometry_msgs.msg import Point, Pose, PoseArray
from hpf_common.guidance import GuidanceField
from hpf_common.ros.cdr import CdrWriter
from hpf_common.ros.paths import path_from_msg, path_to_cdr, path_to_msg
from hpf_common.ros.status import LEVELS, status_from_msg
from hpf_common.ros.status import status_to_msg as _status_to_msg
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from .lockstep import lockstep_from_values, lockstep_values

__all__ = [
    "guidance_digest", "lockstep_values", "lockstep_from_values",
    "guidance_to_msg",
    "guidance_from_msg",
    "path_to_msg",
    "path_to_cdr",
    "path_from_msg",
    "poses_to_msg",
    "status_to_msg",
    "status_from_msg",
    "markers_to_msg",
    "markers_to_cdr",
    "LEVELS",
    "CodecError",
]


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


# --------------------------------------------------------------------------- plan outputs
def _stamp(seconds: float) -> Time:
    """Stamps are >= 0 (builtin_interfaces/Time); earlier planned times clamp to 0."""
    return seconds_to_stamp(max(0.0, float(seconds)) if np.isfinite(seconds) else 0.0)


def _pose(x: float, y: float, z: float, qz: float = 0.0, qw: float = 1.0) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
    p.orientation.z, p.orientation.w = float(qz), float(qw)
    return p


def _xyz(points: np.ndarray) -> np.ndarray:
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if pts.shape[1] == 2:
        pts = np.hstack([pts, np.zeros((pts.shape[0], 1))])
    return pts


def poses_to_msg(points: np.ndarray, *, stamp_s: float | None = None, frame_id: str = "map") -> PoseArray:
    """Points (n, 2|3) -> geometry_msgs/PoseArray (breakaway points), identity orientation."""
    msg = PoseArray()
    msg.header.frame_id = frame_id
    msg.header.stamp = _stamp(stamp_s or 0.0)
    pts = _xyz(points) if np.size(points) else np.zeros((0, 3))
    msg.poses = [_pose(*p) for p in pts]
    return msg


def status_to_msg(
    level: str, message: str, values: dict[str, object], *, stamp_s: float | None = None, name: str = "hpf_planner"
) -> DiagnosticArray:
    """The planner's ``hpf/status``: the one status builder (:func:`hpf_common.ros.status.status_to_msg`)."""
    return _status_to_msg(level, message, values, stamp_s=stamp_s or 0.0, name=name)


def guidance_digest(msg: PointCloud2) -> str:
    """Identity of a guidance message (its stamp and content): what the deterministic lockstep matches on."""
    h = hashlib.blake2b(digest_size=8)
    h.update(int(msg.header.stamp.sec).to_bytes(8, "little", signed=True))
    h.update(int(msg.header.stamp.nanosec).to_bytes(4, "little"))
    h.update(memoryview(msg.data).cast("B") if not isinstance(msg.data, bytes) else msg.data)
    return h.hexdigest()



class _MarkerSpec(NamedTuple):
    """One marker of :func:`markers_to_msg` (``kind`` None: a DELETE of ``mid``)."""

    mid: int
    kind: int | None = None
    rgba: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    scale: float = 0.0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    points: np.ndarray | None = None  # (n, 3)


def _marker_specs(field: GuidanceField | None, points: np.ndarray | None, start: np.ndarray | None,
                  goal: np.ndarray | None, breakaway_points: np.ndarray | None, max_arrows: int) -> list[_MarkerSpec]:
    out: list[_MarkerSpec] = []
    if field is not None:
        g = field.grid
        res = min(g.spacing_m)
        stride = max(1, int(np.ceil(max(g.shape[-2:]) / max(1, max_arrows))))
        sel = tuple(slice(stride // 2, None, stride) for _ in g.shape)
        centres = np.stack([c[sel].ravel() for c in g.cell_centres()], axis=1)
        dirs = np.stack([d[sel].ravel() for d in field.direction], axis=1)
        keep = np.linalg.norm(dirs, axis=1) > 0.5
        tails, heads = centres[keep], centres[keep] + 0.8 * stride * res * dirs[keep]
        pairs = np.empty((2 * tails.shape[0], tails.shape[1]))
        pairs[0::2], pairs[1::2] = tails, heads
        out.append(_MarkerSpec(0, Marker.LINE_LIST, (0.2, 0.5, 1.0, 0.8), 0.15 * stride * res,
                               points=_xyz(pairs) if pairs.size else np.zeros((0, 3))))
        scale = 2.0 * res
    else:
        out.append(_MarkerSpec(0))
        scale = 1.0
    if points is not None and len(points) > 1:
        out.append(_MarkerSpec(1, Marker.LINE_STRIP, (1.0, 0.6, 0.0, 1.0), 0.5 * scale, points=_xyz(points)))
    else:
        out.append(_MarkerSpec(1))
    for mid, pt, rgba in ((2, start, (0.0, 0.9, 0.0, 1.0)), (3, goal, (0.9, 0.0, 0.0, 1.0))):
        if pt is None:
            out.append(_MarkerSpec(mid))
            continue
        x, y, z = _xyz(np.asarray(pt, dtype=np.float64)[None])[0].tolist()
        out.append(_MarkerSpec(mid, Marker.SPHERE, rgba, 3.0 * scale, position=(x, y, z)))
    if breakaway_points is not None and np.size(breakaway_points):
        out.append(_MarkerSpec(4, Marker.SPHERE_LIST, (1.0, 0.0, 1.0, 1.0), 2.0 * scale, points=_xyz(breakaway_points)))
    else:
        out.append(_MarkerSpec(4))
    return out


def markers_to_msg(
    field: GuidanceField | None,
    points: np.ndarray | None,
    start: np.ndarray | None,
    goal: np.ndarray | None,
    breakaway_points: np.ndarray | None,
    *,
    stamp_s: float | None = None,
    frame_id: str = "map",
    max_arrows: int = 40,
    namespace: str = "hpf",
) -> MarkerArray:
    """RViz markers: subsampled guidance arrows (LINE_LIST), path (LINE_STRIP), start/goal, breakaway points.

    Fixed ids per namespace, so each message replaces the previous markers; an absent item
    is sent as a DELETE of its id. :func:`markers_to_cdr` gives the same message as its serialized bytes.
    """
    stamp = _stamp(stamp_s or 0.0)
    out = MarkerArray()

    def to_points(arr: np.ndarray) -> list[Point]:
        made = []
        for x, y, z in arr.tolist():
            p = Point()
            p.x, p.y, p.z = x, y, z
            made.append(p)
        return made

    for spec in _marker_specs(field, points, start, goal, breakaway_points, max_arrows):
        m = Marker()
        m.header.frame_id = frame_id
        m.ns, m.id = namespace, spec.mid
        if spec.kind is None:
            m.action = Marker.DELETE
            out.markers.append(m)
            continue
        m.header.stamp = stamp
        m.type, m.action = spec.kind, Marker.ADD
        m.pose.orientation.w = 1.0
        m.pose.position.x, m.pose.position.y, m.pose.position.z = spec.position
        m.scale.x = m.scale.y = m.scale.z = float(spec.scale)
        m.color.r, m.color.g, m.color.b, m.color.a = spec.rgba
        if spec.points is not None:
            m.points = to_points(spec.points)
        out.markers.append(m)
    return out


def markers_to_cdr(
    field: GuidanceField | None,
    points: np.ndarray | None,
    start: np.ndarray | None,
    goal: np.ndarray | None,
    breakaway_points: np.ndarray | None,
    *,
    stamp_s: float | None = None,
    frame_id: str = "map",
    max_arrows: int = 40,
    namespace: str = "hpf",
) -> bytes:
    """:func:`markers_to_msg`'s MarkerArray as its serialized (CDR) bytes, for ``Publisher.publish(bytes)``.

    The arrows and the path are one array each instead of a Point object per vertex (~7 ms at 40 x 40 arrows).
    """
    st = _stamp(stamp_s or 0.0)
    t = (int(st.sec), int(st.nanosec))
    specs = _marker_specs(field, points, start, goal, breakaway_points, max_arrows)
    w = CdrWriter()
    w.u32(len(specs))
    for spec in specs:
        add = spec.kind is not None
        w.stamp(*(t if add else (0, 0)))
        w.string(frame_id)
        w.string(namespace)
        w.i32(spec.mid, spec.kind or 0, Marker.ADD if add else Marker.DELETE)
        w.f64(*spec.position, 0.0, 0.0, 0.0, 1.0)  # pose: position, orientation (a Quaternion defaults to w = 1)
        w.f64(*(3 * (float(spec.scale),)))
        w.f32(*spec.rgba)
        w.i32(0)  # lifetime: builtin_interfaces/Duration (int32 sec, uint32 nanosec)
        w.u32(0)
        w.boolean(False)  # frame_locked
        w.f64_rows(spec.points if spec.points is not None else np.zeros((0, 3)))
        w.u32(0)  # colors
        w.string("")  # texture_resource
        w.stamp(0, 0)  # texture: sensor_msgs/CompressedImage (header, format, data)
        w.string("")
        w.string("")
        w.u32(0)
        w.u32(0)  # uv_coordinates
        w.string("")  # text
        w.string("")  # mesh_resource
        w.string("")  # mesh_file: filename, data
        w.u32(0)
        w.boolean(False)  # mesh_use_embedded_materials
    return w.getvalue()
