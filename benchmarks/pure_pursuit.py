"""Pure-pursuit guidance field over a planned path, and flying a guidance field with the vehicle core.

Used by ``bench_path_quality.py`` to fly every planner's output with the same fixed-wing
model and the same controller in the same wind: the harmonic family and the time-optimal
mode give a :class:`GuidanceField` directly; the grid searches and the HFM geodesic give
only a path, turned into a field here.

Pure pursuit (vectorised): the path is resampled every ``h`` (one cell); each cell centre
finds its nearest path point with a KD-tree (``scipy.spatial.cKDTree``), and its direction
is the unit vector from the cell centre to the point ``lookahead_m`` further along the path
(clamped at the goal). A vehicle on the path is thus steered at a carrot ``lookahead_m``
ahead; off the path it converges back at a shallow angle. The carrot is limited by line of
sight: for cells within one look-ahead of the path it is the farthest path point, up to the
look-ahead, whose straight segment from the cell crosses no obstacle cell (sampled every
h/2; at least the next path point), so the chord does not cut through the corner a grid
path grazes (a plain carrot took every search path into the vortex wall at its gap,
look-ahead 1-3 turn radii). Obstacle cells get a zero
direction. The potential stored with the field is the remaining path length from the
nearest point plus the distance to it (it is not used by the controller).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hpf_planner.guidance import GuidanceField
from hpf_planner.workspace import Workspace
from scipy.spatial import cKDTree


def resample(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` along a polyline (ends kept) and their arc lengths."""
    p = np.asarray(points, dtype=np.float64)[:, :2]
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    p = p[np.r_[True, seg > 1e-9]]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    n = max(int(np.ceil(s[-1] / spacing)), 1) + 1
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], axis=1), t


def pure_pursuit_field(points: np.ndarray, ws: Workspace, lookahead_m: float) -> GuidanceField:
    """Guidance field whose direction at each cell points at the path ``lookahead_m`` ahead of the nearest point.

    Parameters
    ----------
    points : ndarray
        (n, 2) planned path, start to goal, world metres.
    ws : Workspace
        Grid and obstacles of the plan; the field lives on ``ws.grid``.
    lookahead_m : float
        Look-ahead distance along the path, m (> 0).
    """
    if not (np.isfinite(lookahead_m) and lookahead_m > 0):
        raise ValueError(f"lookahead_m must be finite and > 0, got {lookahead_m}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] < 2:
        raise ValueError(f"points must be (n >= 2, 2), got shape {pts.shape}")
    grid = ws.grid
    h = grid.resolution_m
    path, s = resample(pts, h)
    x, y = grid.cell_centres()
    cells = np.stack([x.ravel(), y.ravel()], axis=1)
    dist, idx = cKDTree(path).query(cells)
    k_max = max(int(np.ceil(lookahead_m / h)), 1)
    last = path.shape[0] - 1
    ahead = np.minimum(idx + k_max, last)
    near = np.flatnonzero(dist <= lookahead_m)
    if np.any(ws.occupied) and near.size:
        best = np.minimum(idx[near] + 1, last)
        for k in range(2, k_max + 1):
            target = np.minimum(idx[near] + k, last)
            seg = path[target] - cells[near]
            n_s = int(np.ceil(np.max(np.linalg.norm(seg, axis=1)) / (0.5 * h))) + 1
            frac = np.linspace(0.0, 1.0, n_s)
            samples = cells[near, None, :] + frac[None, :, None] * seg[:, None, :]
            rc = grid.cell_index(samples.reshape(-1, 2)).reshape(near.size, n_s, 2)
            ny, nx = grid.shape
            inside = (rc[..., 0] >= 0) & (rc[..., 0] < ny) & (rc[..., 1] >= 0) & (rc[..., 1] < nx)
            blocked = ~inside
            blocked[inside] = ws.occupied[rc[..., 0][inside], rc[..., 1][inside]]
            free = ~np.any(blocked, axis=1)
            best = np.where(free, target, best)
        ahead[near] = best
    vec = path[ahead] - cells
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    unit = np.where(norm > 1e-9, vec / np.maximum(norm, 1e-9), 0.0)
    unit[ws.occupied.ravel()] = 0.0
    direction = unit.T.reshape(2, *grid.shape)
    potential = (s[-1] - s[idx] + dist).reshape(grid.shape)
    return GuidanceField(grid, potential, direction)


@dataclass(frozen=True)
class Flight:
    """Outcome of one closed-loop flight.

    Attributes
    ----------
    status : str
        ``reached``, ``timeout``, or the first event (``obstacle``, ``left_workspace``, ``ground``, ``stall``).
    time_s : float
        Simulated time at the end (the flown time when reached), s.
    track : ndarray
        (n, 3) flown positions, one per controller step.
    """

    status: str
    time_s: float
    track: np.ndarray


def fly(field: GuidanceField, start: tuple[float, float], heading_rad: float, goal: tuple[float, float], drift,
        ws: Workspace, *, airspeed_mps: float, altitude_m: float, goal_radius_m: float, duration_s: float) -> Flight:
    """Fly ``field`` with the fixed-wing model and the stabilised hyper-state law (wind-compensated).

    The airspeed range of the wind triangle is pinned to ``airspeed_mps`` +- 0.1 % so that the
    vehicle flies the Zermelo problem the planners solve (fixed airspeed, ground speed from the
    wind triangle) instead of holding a ground speed with a variable airspeed; the altitude is
    held at ``altitude_m``. The controller knows the wind (forecast = truth, no forecast error).
    """
    from hpf_controller.control_law import ControllerConfig, HyperStateController
    from hpf_controller.models import FixedWingModel
    from hpf_controller.simulation import SimulationConfig, WindModel, simulate_closed_loop

    cfg = ControllerConfig(cruise_speed_mps=airspeed_mps, target_altitude_m=altitude_m,
                           min_air_speed_mps=0.999 * airspeed_mps, max_air_speed_mps=1.001 * airspeed_mps)
    ctl = HyperStateController(FixedWingModel(), cfg)
    r = simulate_closed_loop(
        ctl, field, (start[0], start[1], altitude_m), heading_rad, wind=WindModel([drift]), workspace=ws,
        config=SimulationConfig(goal_xy=goal, goal_radius_m=goal_radius_m, duration_s=duration_s),
        initial_airspeed_mps=airspeed_mps,
    )
    return Flight(r.status, float(r.t[-1]), np.asarray(r.X))
