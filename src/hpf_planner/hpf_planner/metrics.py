"""Path quality: length, the paper's cost U (eq. 2 with eq. 3), flight time through the wind, smoothness.

Flight time uses the Zermelo ground speed: an aircraft of airspeed ``va`` that holds the
ground track ``d`` (unit) in a wind ``w`` reaches the ground speed

    g = w.d + sqrt(va^2 - |w - (w.d) d|^2),

impossible (infinite time) when the crosswind exceeds the airspeed or ``g <= 0``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from hpf_common.template import DriftTemplate
from hpf_common.timeline import zermelo_ground_speed
from hpf_common.workspace import Workspace

__all__ = ["PathMetrics", "path_metrics", "segment_flight_times", "segment_costs", "ground_speed"]

#: Wind speeds below this (m/s) count as no drift (Fc = 1/2, eq. 3).
CALM_MPS = 1e-9


@dataclass(frozen=True)
class PathMetrics:
    """Numbers describing one path.

    Attributes
    ----------
    length_m : float
        Path length.
    cost_U : float
        Eq. 2 with eq. 3 (K = 1): sum of Fc ds, Fc = (1 - cos(angle(motion, drift)))/2, 1/2 in calm air, m.
    flight_time_s : float
        At ``airspeed_mps`` through the wind; inf when any segment is impassable.
    impassable_segments : int
        Segments the aircraft cannot fly: no heading gives a ground speed > 0 along them
        (headwind >= sqrt(airspeed^2 - crosswind^2), or crosswind > airspeed).
    total_turning_rad : float
        Sum of the heading changes between segments.
    max_curvature_per_m : float
        Largest heading change per unit length.
    min_clearance_m : float
        Smallest distance from the path (its segments, sampled every quarter cell) to an obstacle cell or the
        map edge; 0 when the path crosses an obstacle.
    airspeed_mps : float
        The airspeed used.
    """

    length_m: float
    cost_U: float
    flight_time_s: float
    impassable_segments: int
    total_turning_rad: float
    max_curvature_per_m: float
    min_clearance_m: float
    airspeed_mps: float

    def to_dict(self) -> dict[str, float | int | None]:
        """JSON-ready dict (inf becomes None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def _segments(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 1 or p.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (n, 2) or (n, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain non-finite values")
    delta = np.diff(p, axis=0)
    length = np.sqrt(np.sum(delta * delta, axis=1))
    direction = delta / np.where(length > 0, length, 1.0)[:, None]
    mid = 0.5 * (p[1:] + p[:-1])
    return p, length, direction, mid


def _wind(drift: DriftTemplate | None, mid: np.ndarray) -> np.ndarray:
    if drift is None or mid.shape[0] == 0:
        return np.zeros_like(mid)
    if drift.grid.ndim != mid.shape[1]:
        raise ValueError(f"drift is {drift.grid.ndim}-D but the path is {mid.shape[1]}-D")
    return np.asarray(drift.sample(mid))


#: Zermelo ground speed (n,) along unit directions (n, d) in winds (n, d); -inf where impassable: the one rule the
#: forecast's pass times use too (DESIGN.md 8 (b)).
ground_speed = zermelo_ground_speed


def segment_flight_times(points: np.ndarray, drift: DriftTemplate | None, *, airspeed_mps: float) -> np.ndarray:
    """Time (s) to fly each segment of ``points`` at ``airspeed_mps`` through the wind at its midpoint.

    Infinite where the segment is impassable; 0 for zero-length segments.
    """
    if not (math.isfinite(airspeed_mps) and airspeed_mps > 0):
        raise ValueError(f"airspeed_mps must be > 0, got {airspeed_mps!r}")
    _, length, direction, mid = _segments(points)
    gs = ground_speed(direction, _wind(drift, mid), float(airspeed_mps))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(gs > 0, length / np.where(gs > 0, gs, 1.0), np.inf)
    return np.where(length > 0, t, 0.0)


def segment_costs(points: np.ndarray, drift: DriftTemplate | None) -> np.ndarray:
    """Fc ds of every segment (eq. 3 with K = 1, eq. 2's integrand)."""
    _, length, direction, mid = _segments(points)
    return _costs(length, direction, mid, drift)


def chord_costs(a: np.ndarray, b: np.ndarray, drift: DriftTemplate | None) -> np.ndarray:
    """Fc ds of the separate segments ``a[i] -> b[i]`` ((n, d) each): :func:`segment_costs` of each, to the bit."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"segment ends must both have shape (n, 2) or (n, 3), got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("points contain non-finite values")
    delta = b - a
    length = np.sqrt(np.sum(delta * delta, axis=1))
    direction = delta / np.where(length > 0, length, 1.0)[:, None]
    return _costs(length, direction, 0.5 * (b + a), drift)


def _costs(length: np.ndarray, direction: np.ndarray, mid: np.ndarray, drift: DriftTemplate | None) -> np.ndarray:
    wind = _wind(drift, mid)
    speed = np.sqrt(np.sum(wind * wind, axis=1))
    cos = np.where(speed > CALM_MPS, np.sum(wind * direction, axis=1) / np.maximum(speed, CALM_MPS), 0.0)
    return 0.5 * (1.0 - np.clip(cos, -1.0, 1.0)) * length


def _min_clearance(points: np.ndarray, workspace: Workspace) -> float:
    grid = workspace.grid
    spacing = np.asarray(grid.spacing_m)
    h = float(spacing.min())
    if len(points) > 1:  # the segments, not only their ends: every quarter cell
        seg = np.diff(points, axis=0)
        counts = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / (0.25 * h)).astype(np.int64))
        start = np.repeat(points[:-1], counts, axis=0)
        first = np.repeat(np.cumsum(counts) - counts, counts)  # index of each sample's segment start
        frac = (np.arange(int(counts.sum())) - first) / np.repeat(counts, counts)
        points = np.vstack([start + frac[:, None] * np.repeat(seg, counts, axis=0), points[-1:]])
    lo, hi = np.asarray(grid.origin), np.asarray(grid.upper)
    edge = float(np.min(np.minimum(points - lo, hi - points))) if points.size else math.inf
    occ = np.argwhere(workspace.occupied)
    if occ.size == 0:
        return max(edge, 0.0)
    from scipy.spatial import cKDTree  # (here: scipy.spatial is 25 ms of hpf-plan's start-up, an open map needs none)

    centres = lo + (occ[:, ::-1] + 0.5) * spacing
    tree = cKDTree(centres)
    # the nearest box is among the nearest centres; on layers of another thickness among more of them
    k = min(2 ** (grid.ndim + 1) * (1 if workspace.isotropic else 4), len(centres))
    _, idx = tree.query(points, k=k)
    idx = np.atleast_2d(np.asarray(idx).reshape(len(points), k))
    c = centres[idx]  # (n, k, d)
    gap = np.maximum(np.abs(points[:, None, :] - c) - 0.5 * spacing, 0.0)
    box = float(np.sqrt(np.sum(gap * gap, axis=2)).min())
    return max(min(box, edge), 0.0)


def path_metrics(
    points: np.ndarray, drift: DriftTemplate | None, workspace: Workspace, *, airspeed_mps: float
) -> PathMetrics:
    """Length, cost U (eq. 2, eq. 3 with K = 1), flight time, turning and clearance of a path.

    Parameters
    ----------
    points : ndarray
        (n, ndim) world points.
    drift : DriftTemplate or None
        The wind the path is flown in (toward-convention, m/s).
    workspace : Workspace
        For the clearance.
    airspeed_mps : float
        Airspeed for the flight time, > 0.
    """
    p, length, direction, _ = _segments(points)
    times = segment_flight_times(p, drift, airspeed_mps=airspeed_mps)
    costs = segment_costs(p, drift)
    moving = length > 0
    d = direction[moving]
    seg_len = length[moving]
    if d.shape[0] >= 2:
        cosang = np.clip(np.sum(d[1:] * d[:-1], axis=1), -1.0, 1.0)
        turn = np.arccos(cosang)
        curvature = turn / (0.5 * (seg_len[1:] + seg_len[:-1]))
        total_turn, max_curv = float(turn.sum()), float(curvature.max())
    else:
        total_turn, max_curv = 0.0, 0.0
    return PathMetrics(
        length_m=float(length.sum()),
        cost_U=float(costs.sum()),
        flight_time_s=float(times.sum()),
        impassable_segments=int(np.count_nonzero(np.isinf(times))),
        total_turning_rad=total_turn,
        max_curvature_per_m=max_curv,
        min_clearance_m=_min_clearance(p, workspace),
        airspeed_mps=float(airspeed_mps),
    )
