"""Holding for a policy's window: a wind-compensated orbit around a clear point (ROS-free).

A guidance message's stamp is the instant its policy becomes active (DESIGN.md 5.2). In the
planner's ``time-aware`` breakaway mode a switch to a later policy before its window opens is a
planned WAIT (the paper's "wait at the start point till Psi_1 is over"): the guidance arrives
stamped in the future. A fixed-wing cannot stop, so it holds on an orbit until the stamp.

The failsafe loiter (a constant bank, :func:`control_law.loiter_controls`) drifts with the wind:
about 280 m in 40 s of a 7 m/s wind. The hold instead TRACKS a circle: the ground-track direction
of the Lyapunov guidance vector field of Lawrence, Frew and Pisano ("Lyapunov vector fields for
autonomous unmanned aircraft flight control", J. Guidance, Control, and Dynamics 31(5), 2008),
flown by the same hyper-state law and wind triangle as the planner's guidance, so the orbit stays
put in a wind below the airspeed.

Where the hold starts (the FIX: the launch point or a breakaway point) the vehicle is on its plan.
The orbit therefore passes through the fix, tangent to the vehicle's heading there, like an
aircraft's holding pattern, and the vehicle leaves it AT the fix: on the pass nearest the stamp
(within half a lap of it), heading as it arrived, so the flight after the hold is the one it would
have flown without it. The radius is cut (down to ``min_radius_m``) until the circle, on either
side of the track, keeps ``HOLD_CLEARANCE_FACTOR - 1`` radii (at least ``MIN_CLEARANCE_M``) from
obstacles and the map edge. Where no such circle fits, the orbit is centred ON the fix (the disc
around the fix is free, so the vehicle never has to cross anything to reach it) and is left at the
stamp; where not even that fits, there is no room to hold (ValueError: the caller tracks at once).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.workspace import Workspace

__all__ = ["HOLD_MIN_S", "HOLD_CLEARANCE_FACTOR", "MIN_CLEARANCE_M", "ClearanceMap", "HoldOrbit", "orbit_direction",
           "hold_orbit"]

#: A guidance stamped less than this ahead of the vehicle's clock is tracked at once (clock jitter), s.
HOLD_MIN_S = 1.0
#: The hold centre keeps this many orbit radii from obstacles and the map edge.
HOLD_CLEARANCE_FACTOR = 1.5
#: ... and the circle at least this far from them, m.
MIN_CLEARANCE_M = 20.0
#: Leaving at the fix: within this many radii of it (at least FIX_TOLERANCE_M), within FIX_HEADING_RAD of its heading.
FIX_TOLERANCE_RADII = 0.3
FIX_TOLERANCE_M = 15.0
FIX_HEADING_RAD = 1.0


class ClearanceMap:
    """Clearance of a 2-D workspace's free space, looked up conservatively at any point.

    :meth:`at` is the workspace's clearance (:meth:`Workspace.clearance_m`: to the nearest obstacle
    surface or the map edge) at the cell under the point, less one cell diagonal (``slack_m``): the
    point lies within half a diagonal of that cell's centre, and the cell-centre distance transform
    errs by less than another half toward a corner. So a circle of radius r about a point whose
    :meth:`at` is c keeps at least c - r from every obstacle and the map edge. Outside the map: -inf.
    """

    def __init__(self, workspace: Workspace) -> None:
        if workspace.grid.ndim != 2:
            raise ValueError(f"a clearance map needs a 2-D workspace, got {workspace.grid.ndim}-D")
        self.grid = workspace.grid
        self.values = workspace.clearance_m()
        self.slack_m = float(np.linalg.norm(self.grid.spacing_m))

    def at(self, points: np.ndarray) -> np.ndarray:
        """Conservative clearance (n,) at points (n, 2) (or one point (2,): shape (1,)), m."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
        idx = self.grid.cell_index(p)
        rows, cols = idx[:, 0], idx[:, 1]
        inside = (rows >= 0) & (rows < self.values.shape[0]) & (cols >= 0) & (cols < self.values.shape[1])
        out = np.full(p.shape[0], -np.inf)
        out[inside] = self.values[rows[inside], cols[inside]] - self.slack_m
        return out


@dataclass(frozen=True)
class HoldOrbit:
    """Where to hold and when to leave.

    Attributes
    ----------
    centre : ndarray
        (x, y) of the orbit's centre, m.
    radius_m : float
        Orbit radius, m.
    clockwise : bool
        Sense of the orbit.
    fix : ndarray or None
        (x, y) the orbit passes through and is left at (None: centred on a clear point, left anywhere).
    fix_heading_rad : float
        Ground-track heading (ENU, rad from east) on the orbit at the fix.
    reduced : bool
        The radius is below the one asked for (no room for it).
    speed_mps : float
        Ground speed along the orbit, m/s (the controller's cruise ground speed): sets the lap.
    """

    centre: np.ndarray
    radius_m: float
    clockwise: bool = False
    fix: np.ndarray | None = None
    fix_heading_rad: float = 0.0
    reduced: bool = False
    speed_mps: float = 15.0

    @property
    def period_s(self) -> float:
        """One lap at ``speed_mps`` (the ground speed the law holds), s."""
        return 2.0 * np.pi * self.radius_m / max(self.speed_mps, 1e-9)

    def direction(self, position: np.ndarray) -> np.ndarray:
        """Unit ground-track direction that converges to this orbit."""
        return orbit_direction(position, self.centre, self.radius_m, clockwise=self.clockwise)

    def release(self, position: np.ndarray, heading_rad: float, ahead_s: float) -> bool:
        """True when the vehicle should leave the orbit, ``ahead_s`` before its guidance becomes active.

        With a fix: on the pass through it (near it, heading as it arrived) once ``ahead_s`` is under
        half a lap (:attr:`period_s`), or in any case a lap after the stamp; without one: at the stamp.
        """
        if self.fix is None:
            return ahead_s <= 0.0
        lap = self.period_s
        if ahead_s <= -lap:
            return True
        if ahead_s > 0.5 * lap:
            return False
        p = np.asarray(position, dtype=np.float64)[:2]
        near = float(np.hypot(*(p - self.fix))) <= max(FIX_TOLERANCE_RADII * self.radius_m, FIX_TOLERANCE_M)
        turn = abs((float(heading_rad) - self.fix_heading_rad + np.pi) % (2.0 * np.pi) - np.pi)
        return near and turn <= FIX_HEADING_RAD


def orbit_direction(position: np.ndarray, centre: np.ndarray, radius_m: float, *,
                    clockwise: bool = False) -> np.ndarray:
    """Unit ground-track direction (2,) that converges to the circle of ``radius_m`` about ``centre``.

    Lawrence et al. (2008): with d = p - c, r = |d|, R = radius,
    ``v = -(d (r^2 - R^2) + s 2 r R J d) / (r (r^2 + R^2))``, J d = (-d_y, d_x), s = -1 counter-clockwise
    and +1 clockwise. Its norm is exactly 1 for r > 0; it points inward outside the circle,
    outward inside, and along the tangent on it. At the centre itself: (1, 0).
    """
    d = np.asarray(position, dtype=np.float64)[:2] - np.asarray(centre, dtype=np.float64)[:2]
    r = float(np.hypot(d[0], d[1]))
    if r < 1e-9:
        return np.array([1.0, 0.0])
    big_r = float(radius_m)
    k, c = r * r - big_r * big_r, 2.0 * r * big_r * (1.0 if clockwise else -1.0)
    jd = np.array([-d[1], d[0]])
    v = -(d * k + c * jd) / (r * (r * r + big_r * big_r))
    return v / max(float(np.hypot(v[0], v[1])), 1e-300)


def hold_orbit(field: GuidanceField, position: np.ndarray, radius_m: float, *, heading_rad: float | None = None,
               clockwise: bool = False, min_radius_m: float | None = None, speed_mps: float = 15.0) -> HoldOrbit:
    """The orbit to hold on over a 2-D guidance field.

    Free cells are those with a non-zero guidance direction (the planner publishes zero in
    obstacles; its clearance margin is guided, so it counts as free here).

    Parameters
    ----------
    field : GuidanceField
        The guidance the vehicle holds for (2-D).
    position : array_like
        The vehicle (x, y[, z]) when the hold begins: the fix, m.
    radius_m : float
        Orbit radius wanted, m (> 0).
    heading_rad : float or None
        The vehicle's ground-track heading at the fix (ENU, rad); None: no orbit through the fix.
    clockwise : bool
        Preferred sense (the other is tried when it does not fit).
    min_radius_m : float or None
        Smallest radius tried (default half of ``radius_m``).
    speed_mps : float
        Ground speed along the orbit, m/s (sets :attr:`HoldOrbit.period_s`).

    Returns
    -------
    HoldOrbit
        Through the fix where a circle of at least ``min_radius_m`` fits (the largest that does, in
        steps of 5 % of ``radius_m``); else centred on the fix (the largest radius that fits,
        ``fix`` None: left at the stamp). "Fits": the circle keeps ``max(0.5 r, MIN_CLEARANCE_M)``
        from every blocked cell and the map edge (measured at the centre's cell, less one cell
        diagonal for the lookup).

    Raises
    ------
    ValueError
        A 3-D field, no free cell, a radius that is not finite and positive, or no room to hold.
    """
    if not (np.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m must be finite and > 0, got {radius_m!r}")
    if field.grid.ndim != 2:
        raise ValueError(f"a hold orbit needs a 2-D guidance field, got {field.grid.ndim}-D")
    free = np.hypot(field.direction[0], field.direction[1]) > 0
    if not free.any():
        raise ValueError("no free cell to hold over")
    clear = ClearanceMap(Workspace(field.grid, ~free))  # to the nearest blocked cell or the map edge
    p = np.asarray(position, dtype=np.float64)[:2]
    radius = float(radius_m)
    smallest = 0.5 * radius if min_radius_m is None else float(min_radius_m)

    def clearance_at(q: np.ndarray) -> float:
        return float(clear.at(q)[0])

    def need(r: float) -> float:
        return max(HOLD_CLEARANCE_FACTOR * r, r + MIN_CLEARANCE_M)

    radii = [r for r in radius * (1.0 - 0.05 * np.arange(21)) if r >= smallest - 1e-9]
    if heading_rad is not None and np.isfinite(heading_rad):
        left = np.array([-np.sin(heading_rad), np.cos(heading_rad)])  # centre of a counter-clockwise orbit
        for r in radii:
            for cw in (clockwise, not clockwise):
                centre = p + (-r if cw else r) * left
                if clearance_at(centre) >= need(r):
                    return HoldOrbit(centre, r, cw, p.copy(), float(heading_rad), reduced=r < radius,
                                     speed_mps=speed_mps)
    here = clearance_at(p)
    for r in radii:
        if here >= need(r):
            return HoldOrbit(p.copy(), r, clockwise, reduced=r < radius, speed_mps=speed_mps)
    raise ValueError(f"no room to hold: {here:.0f} m clear of obstacles and the map edge at the hold point, an orbit"
                     f" of {smallest:.0f} m needs {need(smallest):.0f} m")
