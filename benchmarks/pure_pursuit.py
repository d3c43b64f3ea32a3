"""Flying a guidance field with the vehicle core; the pure-pursuit field over a path (from the core).

Used by ``bench_path_quality.py`` to fly every planner's output with the same fixed-wing
model and the same controller in the same wind: the harmonic family and the time-optimal
mode give a :class:`GuidanceField` directly; the grid searches and the HFM geodesic give
only a path, turned into a field by ``hpf_planner.pursuit.pure_pursuit_field`` (re-exported
here with ``resample``).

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
from hpf_common.guidance import GuidanceField
from hpf_common.workspace import Workspace
from hpf_planner.pursuit import pure_pursuit_field, resample

__all__ = ["Flight", "fly", "pure_pursuit_field", "resample"]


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
