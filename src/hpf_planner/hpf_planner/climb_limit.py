"""The climb and descent limit of a fixed-wing in the 3-D plan (issue 22; docs/three_d.md, "Climb and descent limits").

A fixed-wing climbs and descends at most at its flight-path angle ``gamma_max``. The 3-D plan
(:func:`hpf_planner.plan_3d.plan_3d`, ``max_flight_path_angle_rad``) takes it in two parts:

1. **A vertical conductance** ``k^2``, ``k = tan gamma_max``: ``div(Fu diag(1, 1, k^2) grad V) = 0``. Solved as the
   isotropic equation in the stretched coordinate ``z' = z / k`` (:func:`stretched_workspace`: the same voxels on
   layers ``dz / k`` thick; the solver's per-axis spacing), which IS the anisotropic equation on the physical
   cells (the face coefficients ``dy dz' / dx`` and ``dx dy / dz'`` are the physical ``k^2``-weighted ones over
   ``k``: the same matrix). The drift is a velocity, so ``w' = w / k`` (:func:`stretch_drift`); the guidance
   ``-grad' V`` maps back to the physical direction of the same streamline, ``(gx, gy, k gz')``, renormalised
   (:func:`physical_guidance`): the harmonic field's 45-degree climbs become ``gamma_max`` climbs, vertical motion
   costs ``1 / k`` of horizontal motion. Every guarantee of the solve holds (an M-matrix for any conductance > 0:
   no local minima, no flux into obstacles). It is not by itself a bound on the angle: a path that follows a
   flank steeper than ``gamma_max`` climbs as steeply as the flank, and at a vertical wall nothing bounds it.
2. **The slope envelope** of the terrain (``slope_envelope=True``, for terrain from a height map):
   :func:`hpf_common.slope_envelope.slope_envelope` of the ground heights at ``k`` (as
   :func:`drift_forecast.terrain.slope_limited` on a height map), the lowest
   surface above the ground whose slope is nowhere above ``k``; the voxels below it are blocked for the solve
   (:func:`envelope_workspace`). A path over it can be flown. A start or goal inside it is refused
   (:func:`require_above_envelope`, one ``ValueError``): the vehicle could not climb out over the terrain. It
   widens a ridge by ``height / k`` on each side, so for buildings (vertical walls, tall blocks close together)
   it closes the streets: there the plan keeps the conductance only.

The envelope's voxels are free on the map: a vehicle below the planned field there gets the horizontal direction
of the first guided voxel above it in its column, climbing at ``gamma_max`` (:func:`extend_below_envelope`).
No rclpy here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.slope_envelope import slope_envelope
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace

__all__ = ["ClimbLimit", "ENVELOPE_POTENTIAL_SLOPE", "envelope_heights", "envelope_workspace",
           "extend_below_envelope", "flight_path_angles", "physical_guidance", "require_above_envelope",
           "stretch_drift", "stretch_points", "stretched_workspace", "steepest_flight_path_angle_rad"]

#: Rise of the potential below the envelope per metre of depth under the first guided voxel (V is in [0, 1]).
ENVELOPE_POTENTIAL_SLOPE = 1e-7


@dataclass(frozen=True)
class ClimbLimit:
    """A fixed-wing's climb limit for the 3-D plan.

    Parameters
    ----------
    max_flight_path_angle_rad : float
        ``gamma_max``, in (0, pi/2) rad (the controller's ``max_flight_path_angle_rad``: 0.26).
    slope_envelope : bool
        Also block the voxels below the terrain's slope envelope (terrain from a height map; off for buildings).
    """

    max_flight_path_angle_rad: float
    slope_envelope: bool = True

    def __post_init__(self) -> None:
        g = self.max_flight_path_angle_rad
        if isinstance(g, bool) or not isinstance(g, int | float | np.floating | np.integer) or not math.isfinite(g) \
                or not 0.0 < g < 0.5 * math.pi:
            raise ValueError(f"max_flight_path_angle_rad must be in (0, pi/2) rad, got {g!r}")
        object.__setattr__(self, "max_flight_path_angle_rad", float(g))
        object.__setattr__(self, "slope_envelope", bool(self.slope_envelope))

    @classmethod
    def from_option(cls, max_flight_path_angle_rad: float | None, slope_envelope: bool = True) -> "ClimbLimit | None":
        """The limit of an option value: None or 0 = off (None), else validated."""
        if max_flight_path_angle_rad is None or (not isinstance(max_flight_path_angle_rad, bool)
                                                 and max_flight_path_angle_rad == 0):
            return None
        return cls(max_flight_path_angle_rad, slope_envelope)

    @property
    def grade(self) -> float:
        """``k = tan gamma_max``: the steepest dz/dxy, and the square root of the vertical conductance."""
        return math.tan(self.max_flight_path_angle_rad)


def stretch_points(points: object, k: float, *, inverse: bool = False) -> np.ndarray:
    """Physical points (..., 3) -> stretched ones (``z' = z / k``), or back with ``inverse``."""
    p = np.array(points, dtype=np.float64)
    p[..., 2] = p[..., 2] * k if inverse else p[..., 2] / k
    return p


def stretched_workspace(workspace: Workspace, k: float) -> Workspace:
    """The same voxels on the stretched grid (origin z and layer thickness divided by ``k``)."""
    g = workspace.grid
    if g.ndim != 3:
        raise ValueError(f"the climb limit needs a 3-D grid, got shape {g.shape}")
    grid = GridSpec((g.origin[0], g.origin[1], g.origin[2] / k), (g.spacing_m[0], g.spacing_m[1], g.spacing_m[2] / k),
                    g.shape)
    return Workspace(grid, workspace.occupied)


def stretch_drift(drift: DriftTemplate | None, stretched: GridSpec, k: float) -> DriftTemplate | None:
    """The physical drift on the stretched grid: a velocity, so ``w' = w / k`` (u, v unchanged)."""
    if drift is None:
        return None
    comps = np.array(drift.components, dtype=np.float64)
    if comps.shape[0] != 3 or comps.shape[1:] != stretched.shape:
        raise ValueError(f"drift components {comps.shape} do not match the stretched grid {stretched.shape}")
    comps[2] /= k
    return DriftTemplate(stretched, comps, drift.valid_from_s, drift.name)


def physical_guidance(field: GuidanceField, grid: GridSpec, k: float) -> GuidanceField:
    """A guidance solved on the stretched grid as the physical directions on ``grid``: ``(gx, gy, k gz')``, unit."""
    d = np.array(field.direction, dtype=np.float64)
    d[2] *= k
    norm = np.sqrt(np.sum(d * d, axis=0))
    d = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), 0.0)
    return GuidanceField(grid, field.potential, d, field.valid_from_s, field.template_index, field.goal_cell)


def envelope_heights(workspace: Workspace, ground_m: np.ndarray, k: float) -> np.ndarray:
    """``(ny, nx)`` the slope envelope at grade ``k`` of the ground heights ``ground_m`` of ``workspace``, m."""
    g = workspace.grid
    ground = np.asarray(ground_m, dtype=np.float64)
    if ground.shape != g.shape[1:]:
        raise ValueError(f"ground_m shape {ground.shape} does not match the grid's columns {g.shape[1:]}")
    return slope_envelope(ground, g.spacing_m[0], k)


def envelope_workspace(workspace: Workspace, ground_m: np.ndarray, k: float) -> tuple[Workspace, np.ndarray]:
    """``workspace`` with every voxel whose centre lies below the slope envelope blocked; and the envelope, m.

    The centre, not the bottom as for the ground (:func:`drift_forecast.terrain.voxelize`: a layer the surface only
    grazes is ground): the envelope is where a fixed-wing can still fly over the terrain, not an obstacle, and a
    layer the envelope only grazes stays open (20 m layers: the ``ridge_shear`` start 70 m up, 66 m envelope).
    """
    env = envelope_heights(workspace, ground_m, k)
    g = workspace.grid
    centres = g.origin[2] + g.spacing_m[2] * (np.arange(g.shape[0]) + 0.5)
    below = centres[:, None, None] < env[None]
    return Workspace(g, workspace.occupied | below), env


def require_above_envelope(planning: Workspace, workspace: Workspace, envelope_m: np.ndarray, k: float,
                           **points: object) -> None:
    """Refuse (one ``ValueError``) a point free on ``workspace`` but inside the envelope of ``planning``."""
    for name, point in points.items():
        cell = workspace.require_free(name, point)
        if planning.occupied[cell]:
            p = np.asarray(point, dtype=np.float64).ravel()
            open_above = np.flatnonzero(~planning.occupied[cell[0]:, cell[1], cell[2]])
            grid = planning.grid
            first = (f"first planned layer from {grid.origin[2] + grid.spacing_m[2] * (cell[0] + open_above[0]):g} m"
                     if open_above.size else "no planned layer above it")
            raise ValueError(
                f"{name} {p.tolist()} is below the climb limit's slope envelope (the terrain raised to a slope of"
                f" {k:.3f} = tan {math.degrees(math.atan(k)):.1f} degrees: {float(envelope_m[cell[1], cell[2]]):.1f} m"
                f" here, {first}): a fixed-wing there cannot climb over the terrain; start higher or turn the slope"
                f" envelope off")


def extend_below_envelope(field: GuidanceField, planning: Workspace, workspace: Workspace, k: float) -> GuidanceField:
    """``field`` (on ``planning``) with guidance in the voxels free on ``workspace`` but blocked in ``planning``.

    Each takes the direction of the first guided voxel above it in its column, its vertical part raised to at
    least the climb grade ``k`` times its horizontal one (a climb at ``gamma_max`` or steeper; straight up where
    that voxel's direction is vertical or has no horizontal part), and that voxel's potential plus
    ``ENVELOPE_POTENTIAL_SLOPE`` per metre of depth. Voxels with no guided voxel above them keep zero.
    """
    if field.grid != workspace.grid or planning.grid != workspace.grid:
        raise ValueError("the guidance field, the planning workspace and the workspace must share one grid")
    todo = workspace.free & planning.occupied
    if not todo.any():
        return field
    d = np.array(field.direction, dtype=np.float64)
    live = np.sqrt(np.sum(d * d, axis=0)) > 0
    if field.goal_cell is not None:
        live[field.goal_cell] = True
    nz = d.shape[1]
    dz = workspace.grid.spacing_m[2]
    potential = np.array(field.potential, dtype=np.float64)
    # the first live voxel above each voxel of the column (nz = none), from the top down
    above = np.full(live.shape, nz, dtype=np.int64)
    nxt = np.full(live.shape[1:], nz, dtype=np.int64)
    for layer in range(nz - 1, -1, -1):
        above[layer] = nxt
        nxt = np.where(live[layer], layer, nxt)
    cells = np.argwhere(todo & (above < nz))
    if cells.size == 0:
        return field
    z, y, x = cells.T
    src = above[z, y, x]
    dirs = d[:, src, y, x]
    horiz = np.hypot(dirs[0], dirs[1])
    up = np.maximum(dirs[2], k * horiz)
    new = np.stack([dirs[0], dirs[1], np.where(horiz > 0, up, 1.0)])
    new /= np.sqrt(np.sum(new * new, axis=0))
    d[:, z, y, x] = new
    potential[z, y, x] = potential[src, y, x] + ENVELOPE_POTENTIAL_SLOPE * (src - z) * dz
    return GuidanceField(field.grid, potential, d, field.valid_from_s, field.template_index, field.goal_cell)


def flight_path_angles(points: np.ndarray, window_m: float) -> np.ndarray:
    """``|gamma|`` (rad) of a path (n, 3) over consecutive pieces of ``window_m`` of horizontal distance.

    Over a window rather than per integration step: the steps follow the voxel staircase near the terrain. A last
    piece shorter than a quarter window is left out; a path with no horizontal extent gives an empty array.
    """
    if not (math.isfinite(window_m) and window_m > 0):
        raise ValueError(f"window_m must be finite and > 0, got {window_m!r}")
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2:
        return np.zeros(0)
    d = np.diff(p, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])
    if s[-1] <= 0:
        return np.zeros(0)
    marks = np.append(np.arange(0.0, s[-1], window_m), s[-1])
    z = np.interp(marks, s, p[:, 2])
    run = np.diff(marks)
    keep = run > 0.25 * window_m
    return np.arctan2(np.abs(np.diff(z))[keep], run[keep])


def steepest_flight_path_angle_rad(points: np.ndarray, window_m: float) -> float:
    """The largest of :func:`flight_path_angles` (0 for a path with no horizontal extent)."""
    a = flight_path_angles(points, window_m)
    return float(a.max()) if a.size else 0.0
