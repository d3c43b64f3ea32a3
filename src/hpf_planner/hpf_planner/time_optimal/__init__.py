"""Time-optimal (Zermelo) guidance from ONE linear PDE solve.

Reference: J. F. Bonnans, G. Bonnet, J.-M. Mirebeau, "A linear finite-difference scheme
for approximating Randers distances on Cartesian grids" (2021, HAL hal-03125879).

Zermelo's problem: a vehicle flying at airspeed ``va`` through a wind ``w(x)`` (the air
mass velocity, the direction it moves TOWARD, m/s, ENU) reaches, in unit time, the disk
of radius ``va`` centred on ``w``. The time-cost of a displacement ``v`` is the Randers
metric ``F(v) = sqrt(v^T M v) + <omega, v>`` with ``lambda = va^2 - |w|^2``,
``M = (lambda I + w w^T) / lambda^2`` and ``omega = -w / lambda``; its dual norm is
``F*(p) = va |p| + <w, p>``. The minimum flight time T(x) FROM x TO the target solves the
Randers eikonal equation ``va |grad T| - <w, grad T> = 1``.

One subject a module:

- :mod:`.zermelo`: the problem on a grid (the wind, clipped where ``|w| >= va``; ground speeds; the goal cell;
  segments that stay in free cells);
- :mod:`.selling`: Selling's decomposition of the tensor ``A = va^2 I - w w^T`` into stencil offsets;
- :mod:`.dijkstra`: the grid search with exact Zermelo edge times (a planner, and the solve's log-domain scale);
- :mod:`.varadhan`: the travel time ``T`` from ONE linear PDE solve (the generalised Varadhan formula);
- :mod:`.guidance`: the guidance field of a solution, the unit ground-track direction of the optimal flight;
- :mod:`.varadhan_3d`: the same solve and guidance on a 3-D grid (3-D Selling decomposition, 26 directions).

This package knows nothing of the harmonic solver; :func:`hpf_planner.plan_mode.solve_potential` picks between
the two modes.
"""

from .dijkstra import OFFSETS_16, GridSearchResult, edge_graph, zermelo_grid_search
from .guidance import GUIDANCE_SMOOTHING as GUIDANCE_SMOOTHING
from .guidance import time_optimal_guidance
from .selling import selling_decomposition, selling_decomposition_3d
from .varadhan import WIND_EXPONENT as WIND_EXPONENT
from .varadhan import (
    TimeOptimalOptions,
    TimeOptimalSolution,
    assemble,
    auto_epsilon,
    min_epsilon,
    solve_time_optimal,
)
from .varadhan_3d import solve_time_optimal_3d, time_optimal_guidance_3d
from .zermelo import prepare_wind, zermelo_ground_speed

__all__ = [
    "TimeOptimalOptions",
    "TimeOptimalSolution",
    "GridSearchResult",
    "solve_time_optimal",
    "solve_time_optimal_3d",
    "time_optimal_guidance",
    "time_optimal_guidance_3d",
    "zermelo_grid_search",
    "selling_decomposition",
    "selling_decomposition_3d",
    "auto_epsilon",
    "min_epsilon",
    "zermelo_ground_speed",
]

# The internals as arrival.py and the tests reach them (the names of the one-module time_optimal).
_OFFSETS_16 = OFFSETS_16
_edge_graph = edge_graph
_prepare_wind = prepare_wind
_assemble = assemble
