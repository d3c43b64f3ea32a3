"""Guidance of a time-optimal solution: the unit ground-track direction of the optimal flight."""

from __future__ import annotations

from typing import Any

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField

from ..walls import drop_into_blocked
from .varadhan import TimeOptimalSolution, travel_time_slope
from .zermelo import workspace_parts

__all__ = ["time_optimal_guidance", "GUIDANCE_SMOOTHING"]

#: Gaussian smoothing of the guidance, standard deviation in diffusion lengths ``eps * va`` (see time_optimal_guidance).
GUIDANCE_SMOOTHING = 1.0


def time_optimal_guidance(
    workspace: Any,
    solution: TimeOptimalSolution,
    *,
    valid_from_s: float | None = None,
    template_index: int = 0,
    smoothing: float = GUIDANCE_SMOOTHING,
) -> GuidanceField:
    """Guidance of a :class:`TimeOptimalSolution`: the unit GROUND-TRACK direction of the optimal flight.

    Zermelo's optimal heading is ``h = -grad T / |grad T|``; the vehicle then moves along its
    ground velocity ``va h + w``, and ``dT/dt = -va |grad T| + <w, grad T> <= -(va - |w|) |grad T| < 0``
    along it: T strictly decreases, so the field has no local minima. This is what a
    drift-aware HPF controller tracks (the direction of motion); in still air it is ``-grad T``.
    (Following ``-grad T`` itself in a wind is NOT time-optimal: 8% slower in the jet scenario.)

    grad T by central differences where both neighbours along an axis are finite, one-sided
    otherwise; no component towards a blocked 4-neighbour (no flux into obstacles); zero in
    obstacles and at the goal.

    ``smoothing`` (default :data:`GUIDANCE_SMOOTHING` = 1.0; 0 = off): the unit ground-track
    directions are averaged with a Gaussian of standard deviation ``smoothing * eps * va``
    (over reachable cells only), blended back to the raw directions within 3 standard
    deviations of the goal (the point source) and within 2 of obstacles and the map edge
    (where the raw field points away from the wall), before the obstacle clamps below. The scheme
    resolves directions only at the diffusion length, so this removes grid-scale kinks; in
    strong wind (large eps) it widens with eps and keeps the ground track's curvature across
    a wind shear inside a fixed-wing's turn radius (benchmark jet at 0.9 va: 0.034 without, 0.030 at 0.5,
    0.025 1/m at 1.0; r_min = 39.7 m), at a cost of under 0.1 % in planned flight time elsewhere.
    """
    if not (np.isfinite(smoothing) and smoothing >= 0):
        raise ValueError(f"smoothing must be finite and >= 0 (diffusion lengths), got {smoothing!r}")
    grid, free = workspace_parts(workspace)
    t = np.asarray(solution.travel_time_s, dtype=np.float64)
    if t.shape != grid.shape:
        raise ValueError(f"solution travel_time_s shape {t.shape} does not match workspace grid {grid.shape}")
    finite = np.isfinite(t) & free
    d = -travel_time_slope(np.where(free, t, np.inf), grid)  # blocked cells count as unreached
    if solution.wind_mps is not None:
        # Zermelo: the optimal HEADING is -grad T / |grad T|; the vehicle moves along its ground
        # velocity va * heading + w, along which dT/dt = -va |grad T| + <w, grad T> < 0 for |w| < va
        gnorm = np.hypot(d[0], d[1])
        heading = np.where(gnorm > 0, d / np.where(gnorm > 0, gnorm, 1.0), 0.0)
        d = np.where(gnorm > 0, solution.airspeed_mps * heading + solution.wind_mps, 0.0)
    goal_mask = np.zeros(grid.shape, dtype=bool)
    if solution.goal_index:
        goal_mask[solution.goal_index] = True
    sigma_m = smoothing * solution.epsilon * solution.airspeed_mps
    if sigma_m > 0:
        d = _smooth_directions(d, finite, goal_mask, grid, sigma_m)
    # no flux into obstacles: no component towards a blocked 4-neighbour (T = inf there)
    d = drop_into_blocked(d, finite)
    ny, nx = grid.shape
    norm = np.hypot(d[0], d[1])
    # where clamping cancelled the gradient (a pocket), head for the lowest free 8-neighbour
    stuck = finite & ~goal_mask & (norm <= 1e-12 * np.max(norm, initial=1.0))
    if np.any(stuck):
        tpad = np.pad(np.where(finite, t, np.inf), 1, constant_values=np.inf)
        best = np.where(finite, t, np.inf)
        step = np.zeros((2, *grid.shape))
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr or dc:
                    nb = tpad[1 + dr : 1 + dr + ny, 1 + dc : 1 + dc + nx]
                    better = nb < best
                    best = np.where(better, nb, best)
                    vec = np.array([dc * grid.spacing_m[0], dr * grid.spacing_m[1]])
                    step = np.where(better, (vec / np.hypot(*vec))[:, None, None], step)
        d = np.where(stuck, step, d)
        norm = np.hypot(d[0], d[1])
    d = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), 0.0)
    d[:, goal_mask] = 0.0
    potential = np.where(np.isfinite(solution.potential), solution.potential, 1.0)
    return GuidanceField(grid, potential, d, valid_from_s=valid_from_s, template_index=template_index,
                         goal_cell=tuple(solution.goal_index) or None)


def _smooth_directions(
    d: np.ndarray, finite: np.ndarray, goal_mask: np.ndarray, grid: GridSpec, sigma_m: float
) -> np.ndarray:
    """Gaussian average (std ``sigma_m``) of the unit directions over the reachable cells; raw near the goal."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    norm = np.hypot(d[0], d[1])
    unit = np.where(finite & (norm > 0), d / np.where(norm > 0, norm, 1.0), 0.0)
    sigma = (sigma_m / grid.spacing_m[1], sigma_m / grid.spacing_m[0])  # (rows, cols) in cells
    weight = gaussian_filter(finite.astype(np.float64), sigma, mode="constant")
    avg = np.stack([gaussian_filter(unit[k], sigma, mode="constant") for k in range(2)])
    avg = np.where(weight > 1e-12, avg / np.maximum(weight, 1e-12), 0.0)
    if goal_mask.any():
        x, y = grid.cell_centres()
        gr, gc = np.argwhere(goal_mask)[0]
        dist = np.hypot(x - x[gr, gc], y - y[gr, gc])
        blend = np.clip((dist - 3.0 * sigma_m) / (3.0 * sigma_m), 0.0, 1.0)
    else:
        blend = np.ones(grid.shape)
    # raw directions next to obstacles and the map edge (they point away from walls; an average
    # around a convex corner could point into it): full smoothing from 2 standard deviations out
    wall = distance_transform_edt(np.pad(finite, 1, constant_values=False), sampling=grid.spacing_m[::-1])[1:-1, 1:-1]
    blend = blend * np.clip((wall - sigma_m) / sigma_m, 0.0, 1.0)
    out = blend * avg + (1.0 - blend) * unit
    # where the average nearly cancels (opposing directions), keep the raw direction
    keep_raw = np.hypot(out[0], out[1]) < 0.1
    return np.where(finite & ~keep_raw, out, unit)
