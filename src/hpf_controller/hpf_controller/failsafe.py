"""The failsafe loiter: a wind-compensated orbit inside the map and out of the clearance margin (ROS-free).

A constant-bank loiter (:func:`control_law.loiter_controls`) circles in the AIR: in a wind W it drifts
with the air mass at W (7 m/s: 420 m a minute), out of the map or into an obstacle. The failsafe
loiter instead TRACKS a circle fixed on the ground, flown through the wind triangle by the
hyper-state law (eq. 15-18) as an autopilot's loiter mode does, and chooses that circle so that it
can be flown and is safe.

Radius (flyable in the wind)
    A coordinated level turn of radius R at ground speed Vg in a steady wind needs
    ``g tan(sigma) = Vg^2 / R`` at the downwind point, where the air and ground tracks line up and
    Vg = Va + W is largest (e.g. Beard and McLain, "Small Unmanned Aircraft", 2012)::

        R = (Va + W)^2 / (g tan(s sigma_max))                                          (1)

    with the safety factor s < 1 (:data:`BANK_SAFETY_FACTOR`) keeping headroom under the bank limit
    for the tracking law's corrections. At W = Va / 2 (15 m/s, 0.7 rad, s = 0.7): 97 m.

Centre (geofenced)
    The whole circle keeps ``margin_m + tracking_allowance_m`` from every obstacle and from the map
    edge: the conservative clearance at the centre (:class:`hold.ClearanceMap`, the workspace's
    clearance less a cell diagonal) is at least ``R + margin_m + tracking_allowance_m``. Preferred:
    the circle through the vehicle, tangent to its ground track (either sense, ``clockwise`` first),
    so the vehicle is on its circle from the first instant. Otherwise a fitting centre reached along
    a way in that keeps the margin too. No centre fits: ``ValueError`` with the reason.

Way in (a route through the free space, then eq. 2)
    A fixed-wing cannot stop, and in a corridor narrower than its turn it cannot turn back: flying
    east along the 80 m south corridor of the demo map with the vortex behind it, the vehicle must fly
    on to the corridor's end before any circle can be reached (the straight way onto the nearest
    circle, behind it, turned it into the block beside the corridor). So the chooser grows a tree of
    shortest ways from the vehicle (Dijkstra over the cells that keep the margin, 16 neighbours; a
    metre through clearance c costs ``1 + w max(0, 1 - c / c_pref)^2``, so the ways keep to a
    corridor's middle), with the vehicle's two turning circles (its tightest turn on the ground in the
    local wind) and the strip behind it closed: a way back goes round a turn the vehicle can fly. The
    fitting centres are taken in the order of their ways, ``ROUTE_BATCH`` distinct ones at a time, one
    per branch of the tree (where the ways part at first: left or right, on or back) before a second
    of any. The way to each, cut where it enters the circle, is flown by pure pursuit
    (``ROUTE_LOOKAHEAD_M`` ahead along it), then eq. 2 takes over.

Model of the way in (:class:`_Flyer`)
    Each candidate, in both senses, is flown by a model of the vehicle and its law: a unicycle whose
    AIR heading turns at ``k (psi_demand - psi)`` (the stabilised law's heading channel, the wind
    triangle giving psi_demand), capped at the law's turn rate ``g tan(0.95 sigma_max) / Va``
    (:data:`APPROACH_BANK_FACTOR`) and lagging its demand by the bank's dynamics, drifting with the
    forecast's LOCAL wind (``wind``); without a forecast, in calm air at ``Va + W``, which turns on the
    ground no tighter than the vehicle does at its downwind point. Chosen: the candidate on its circle
    soonest whose modelled flight keeps ``margin_m + tracking_allowance_m`` (or what the vehicle has
    where it has less); else the margin itself as the conservative lookup sees it (a corridor's
    middle); else the one that keeps the most. At most ``MAX_BATCHES`` batches and
    ``CHOOSER_BUDGET_S``: the chooser runs once, at failsafe entry, in a callback.

Guidance (eq. 2, :func:`loiter_direction`)
    Near and inside the circle, the Lyapunov vector field of Lawrence, Frew and Pisano (2008,
    :func:`hold.orbit_direction`); farther out, a straight line to the circle's tangent point (the
    Lyapunov spiral sweeps round the whole centre before it closes in). The field is sampled one
    lag ahead along the circle (``lookahead_s`` x the ground velocity, at the vehicle's own distance
    from the centre): the law follows the direction at X with a lag that on a curved track leaves
    the vehicle outside the circle (3 m at R = 93 m in 7 m/s); one lag ahead cancels most of it.
    Speed reference ``air`` (fly the loiter airspeed, the wind gives the ground speed): the ground
    speed then peaks at Va + W, what eq. 1 is sized for, and the airspeed never sags toward the
    stall on the downwind side.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from hpf_common.grid import GridSpec
from hpf_common.interpolate import interpolate
from hpf_common.workspace import Workspace

from .control_law import ControllerConfig, ControlStep, HyperStateController
from .hold import ClearanceMap
from .models import STANDARD_GRAVITY_MPS2, FixedWingModel, SphericalModel, VehicleModel
from .simulation import WindModel

__all__ = [
    "APPROACH_BANK_FACTOR",
    "BANK_SAFETY_FACTOR",
    "LOOKAHEAD_S",
    "TRACKING_ALLOWANCE_M",
    "FailsafeLoiter",
    "FailsafeOrbit",
    "choose_failsafe_orbit",
    "loiter_bank_rad",
    "loiter_direction",
    "loiter_radius_m",
    "peak_wind_mps",
]

#: s of eq. 1: the circle needs at most this fraction of the bank limit at the largest wind.
BANK_SAFETY_FACTOR = 0.7
#: The circle keeps this much more than the margin from obstacles and the map edge, for the tracking error, m.
TRACKING_ALLOWANCE_M = 5.0
#: The orbit direction is sampled this far ahead along the ground velocity (the law's lag), s.
LOOKAHEAD_S = 0.25
#: The modelled approach turns at this fraction of the bank limit (the law's heading-rate limit, 0.95 sigma+).
APPROACH_BANK_FACTOR = 0.95
#: Candidate centres away from the vehicle lie on a lattice of this many radii (at least a cell).
CANDIDATE_SPACING_RADII = 0.1
#: Distinct candidate circles whose ways in are modelled at once (both senses each), nearest along the way first.
ROUTE_BATCH = 6
#: The way in aims at its route's point this far beyond the vehicle's projection on it (pure pursuit), m.
ROUTE_LOOKAHEAD_M = 30.0
#: A metre of route through clearance c costs 1 + w max(0, 1 - c / c_pref)^2: routes keep to a corridor's middle.
ROUTE_CLEARANCE_WEIGHT = 4.0
#: The turning circles closed to the route at the start, in radii of the law's tightest turn.
BARRIER_FACTOR = 1.2
#: The modelled heading channel: the stabilised law's gain (K_lambda,psi v^2 of the fixed-wing at 15 m/s), 1/s,
APPROACH_HEADING_GAIN_PER_S = 4.5
#: ... and the lag of the turn rate behind its demand (the bank's own dynamics), s.
APPROACH_TURN_LAG_S = 0.3
#: Step of the modelled flight, s, and its longest horizon, s.
MODEL_STEP_S = 0.2
MODEL_HORIZON_S = 150.0
#: Ways in branch apart where they are this far along (at least), or this many of the law's tightest turns, m.
BRANCH_REACH_M = 100.0
BRANCH_REACH_TURNS = 3.0
#: The chooser models at most this many batches, and none after CHOOSER_BUDGET_S (it runs in a callback), s.
MAX_BATCHES = 6
CHOOSER_BUDGET_S = 1.0


def loiter_bank_rad(radius_m: float, ground_speed_mps: float, *, gravity_mps2: float = STANDARD_GRAVITY_MPS2
                    ) -> float:
    """Bank of a level turn of ``radius_m`` on the ground at ``ground_speed_mps``: ``atan(Vg^2 / (g R))``, rad."""
    if not (np.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m must be finite and > 0, got {radius_m!r}")
    return float(np.arctan(float(ground_speed_mps) ** 2 / (gravity_mps2 * float(radius_m))))


def loiter_radius_m(airspeed_mps: float, max_wind_mps: float, max_bank_rad: float, *,
                    safety_factor: float = BANK_SAFETY_FACTOR, gravity_mps2: float = STANDARD_GRAVITY_MPS2) -> float:
    """Smallest circle flyable at ``airspeed_mps`` in winds up to ``max_wind_mps`` (eq. 1), m.

    Parameters
    ----------
    airspeed_mps : float
        Va, the loiter airspeed, m/s (> 0).
    max_wind_mps : float
        W, the largest wind speed expected on the circle, m/s (>= 0, below Va: a wind at or above the
        airspeed carries any aircraft away).
    max_bank_rad : float
        sigma_max, the airframe's bank limit, rad (in (0, pi/2)).
    safety_factor : float
        s in (0, 1]: the circle needs at most ``s sigma_max`` at the downwind point.
    gravity_mps2 : float
        g, m/s^2.

    Returns
    -------
    float
        ``(Va + W)^2 / (g tan(s sigma_max))``.

    Raises
    ------
    ValueError
        A parameter out of its range (named with its value).
    """
    va, w, bank, s = float(airspeed_mps), float(max_wind_mps), float(max_bank_rad), float(safety_factor)
    if not (np.isfinite(va) and va > 0):
        raise ValueError(f"airspeed_mps must be finite and > 0, got {airspeed_mps!r}")
    if not (np.isfinite(w) and 0 <= w < va):
        raise ValueError(f"max_wind_mps must be in [0, airspeed {va:g}) m/s, got {max_wind_mps!r}")
    if not (np.isfinite(bank) and 0 < bank < np.pi / 2):
        raise ValueError(f"max_bank_rad must be in (0, pi/2), got {max_bank_rad!r}")
    if not (np.isfinite(s) and 0 < s <= 1):
        raise ValueError(f"safety_factor must be in (0, 1], got {safety_factor!r}")
    return float((va + w) ** 2 / (gravity_mps2 * np.tan(s * bank)))


def peak_wind_mps(wind: WindModel) -> float:
    """Largest horizontal wind speed over all of a wind model's templates (0 when calm), m/s.

    The forecast's peak: a truth perturbed by a :class:`simulation.ForecastError` may exceed it.
    """
    peak = 0.0
    for template in wind.templates:
        c = np.asarray(template.components, dtype=np.float64)
        peak = max(peak, float(np.max(np.hypot(c[0], c[1]))))
    return peak


def loiter_direction(points: npt.ArrayLike, centre: npt.ArrayLike, radius_m: float, *,
                     clockwise: bool | npt.ArrayLike = False, band_m: float | None = None) -> np.ndarray:
    """Unit ground-track directions (n, 2) at points (n, 2) that join and follow the circle (eq. 2).

    With d = p - c, r = |d|, the direction is ``cos(theta) (-d/r) + sin(theta) t``, t the unit tangent of
    the orbit's sense, and theta the angle from the inward radial::

        theta_L = atan2(2 r R, r^2 - R^2)                         (Lawrence et al. 2008)
        theta_T = asin(R / r)                                     (r >= R: straight to the tangent point)
        theta   = theta_L                                          r <= R
                = (1 - w) theta_L + w theta_T, w = min((r - R) / band, 1)   r > R          (2)

    Inside the circle and near it this is :func:`hold.orbit_direction` to first order in (r - R);
    beyond ``band_m`` (default R / 2) outside, a straight line to the circle's tangent point instead
    of Lawrence's spiral (which at r = 2R still runs 53 degrees off the radial and sweeps round the
    whole centre). theta < pi/2 outside and > pi/2 inside: r moves monotonically to R. ``centre`` is (2,)
    or one centre per point (n, 2), ``clockwise`` one sense or one per point. At a centre: (1, 0).
    """
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
    d = p - np.atleast_2d(np.asarray(centre, dtype=np.float64))[:, :2]
    r = np.hypot(d[:, 0], d[:, 1])
    big_r = float(radius_m)
    band = 0.5 * big_r if band_m is None else float(band_m)
    theta = np.arctan2(2.0 * r * big_r, r * r - big_r * big_r)
    outside = r > big_r
    if np.any(outside):
        ro = r[outside]
        w = np.minimum((ro - big_r) / max(band, 1e-9), 1.0)
        theta[outside] = (1.0 - w) * theta[outside] + w * np.arcsin(big_r / ro)
    safe = np.maximum(r, 1e-300)[:, None]
    inward = -d / safe
    sense = np.where(np.asarray(clockwise, dtype=bool), -1.0, 1.0).reshape(-1, 1)
    tangent = sense * np.stack([-d[:, 1], d[:, 0]], axis=1) / safe
    out = np.cos(theta)[:, None] * inward + np.sin(theta)[:, None] * tangent
    out[r < 1e-9] = (1.0, 0.0)
    return out


#: Route segments searched for the vehicle's projection at each step (2 look-aheads of half-cell steps).
_WINDOW = 32
#: The route graph's neighbours (row, column offsets): the 8 around and the 8 knight's moves.
_NEIGHBOURS = np.array([(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3)
                        if (dy, dx) != (0, 0) and np.gcd(abs(dy), abs(dx)) == 1])


def _wind_on_grid(grid: GridSpec, wind: WindModel | None, time_s: float, altitude_m: float) -> np.ndarray | None:
    """The forecast wind (ny, nx, 2) at a 2-D grid's cell centres at ``time_s``, m/s (None: no wind model)."""
    if wind is None:
        return None
    k = wind.active_index(float(time_s))
    if k is None:
        return np.zeros((*grid.shape, 2))
    tpl = wind.templates[k]
    if tpl.grid.ndim == 2:  # resampled once per grid and kept by the forecast
        comps = np.asarray(wind.timeline.on_grid(grid).templates[k].components, dtype=np.float64)
        return np.moveaxis(comps[:2], 0, -1)
    pts = np.column_stack([grid.points(), np.full(grid.points().shape[0], float(altitude_m))])
    w = interpolate(tpl.grid, np.asarray(tpl.components, dtype=np.float64), pts, outside=0.0)
    return np.asarray(w[:, :2], dtype=np.float64).reshape(*grid.shape, 2)


def _air_heading(direction: np.ndarray, wind: np.ndarray, airspeed_mps: float) -> np.ndarray:
    """Air headings (n,) whose sum with the wind moves along the unit ground directions (n, 2), rad.

    The wind triangle of :func:`control_law.air_demand` (``speed_reference`` ``air``), vectorised.
    """
    along = np.sum(wind * direction, axis=1)
    cross = wind - along[:, None] * direction
    cross2 = np.sum(cross * cross, axis=1)
    ground = along + np.sqrt(np.maximum(airspeed_mps**2 - cross2, 0.0))
    air = np.where((cross2 < airspeed_mps**2)[:, None], ground[:, None] * direction - wind, -cross)
    return np.arctan2(air[:, 1], air[:, 0])


class _Approach:
    """Guidance of n vehicles onto their circles: pure pursuit along a route, then eq. 2 (one lag ahead).

    A route is a polyline from the vehicle into its circle; the vehicle aims at the route's point
    ``ROUTE_LOOKAHEAD_M`` beyond its own projection on it (searched only a little ahead of the
    projection so far: a route that passes near itself is not short-cut) and, once its projection
    reaches the route's end, follows eq. 2 for good. No route (fewer than 2 points): eq. 2 at once.
    The state (the projection along the route) makes this stateful, like the law it feeds.
    """

    def __init__(self, centres: np.ndarray, radius_m: float, clockwise: np.ndarray, routes: list[np.ndarray],
                 lookahead_s: float) -> None:
        n = len(routes)
        self.centres = np.asarray(centres, dtype=np.float64).reshape(n, 2)
        self.radius_m = float(radius_m)
        self.clockwise = np.asarray(clockwise, dtype=bool).reshape(n)
        self.lookahead_s = float(lookahead_s)
        k = max(2, max((len(r) for r in routes), default=2))
        self.points = np.zeros((n, k, 2))
        self.along = np.zeros((n, k))
        for i, r in enumerate(routes):
            r = np.asarray(r, dtype=np.float64).reshape(-1, 2)
            if len(r) == 0:
                continue
            self.points[i, :len(r)], self.points[i, len(r):] = r, r[-1]
            self.along[i, 1:len(r)] = np.cumsum(np.hypot(*np.diff(r, axis=0).T))
            self.along[i, len(r):] = self.along[i, len(r) - 1]
        self.length = self.along[:, -1].copy()
        self.progress = np.zeros(n)
        self.on_route = np.array([len(r) >= 2 for r in routes], dtype=bool) & (self.length > 0)

    def _pursue(self, idx: np.ndarray, p: np.ndarray) -> np.ndarray:
        # the segments from just behind the progress so far to 2 look-aheads beyond it (a window of at most
        # _WINDOW: the eased route's steps are at least about half a cell)
        along = self.along[idx]
        prog = self.progress[idx]
        first = np.clip(np.sum(along <= (prog - 1.0)[:, None], axis=1) - 1, 0, along.shape[1] - 2)
        seg_i = np.minimum(first[:, None] + np.arange(_WINDOW), along.shape[1] - 2)
        a = self.points[idx[:, None], seg_i]
        ab = self.points[idx[:, None], seg_i + 1] - a
        seg = np.maximum(np.sum(ab * ab, axis=2), 1e-12)
        t = np.clip(np.sum((p[:, None] - a) * ab, axis=2) / seg, 0.0, 1.0)
        s = along[np.arange(idx.size)[:, None], seg_i] + t * np.sqrt(seg)
        gap = p[:, None] - (a + t[..., None] * ab)
        d2 = np.sum(gap * gap, axis=2)
        d2[(s < prog[:, None] - 1.0) | (s > prog[:, None] + 2.0 * ROUTE_LOOKAHEAD_M)] = np.inf
        rows = np.arange(idx.size)
        best = np.argmin(d2, axis=1)
        found = np.isfinite(d2[rows, best])
        prog = np.where(found, np.maximum(prog, s[rows, best]), prog)
        self.progress[idx] = prog
        self.on_route[idx] = prog < self.length[idx] - 1e-6
        target = np.minimum(prog + ROUTE_LOOKAHEAD_M, self.length[idx])
        j = np.clip(np.sum(along <= target[:, None], axis=1) - 1, 0, along.shape[1] - 2)
        span = np.maximum(along[rows, j + 1] - along[rows, j], 1e-12)
        f = np.clip((target - along[rows, j]) / span, 0.0, 1.0)[:, None]
        carrot = (1.0 - f) * self.points[idx, j] + f * self.points[idx, j + 1]
        out = carrot - p
        return out / np.maximum(np.hypot(out[:, 0], out[:, 1]), 1e-9)[:, None]

    def direction(self, points: np.ndarray, velocity: np.ndarray | None, idx: np.ndarray | None = None
                  ) -> np.ndarray:
        """Unit ground-track directions (m, 2) at points (m, 2) of the vehicles ``idx`` (None: all n).

        ``velocity``: their ground velocities (m, 2), for the look-ahead on the circle (None: none).
        """
        which = np.arange(self.centres.shape[0]) if idx is None else np.asarray(idx)
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = np.zeros_like(p)
        routed = np.flatnonzero(self.on_route[which])
        if routed.size:
            out[routed] = self._pursue(which[routed], p[routed])
        rest = np.flatnonzero(~self.on_route[which])
        rest = rest[~np.isin(rest, routed)]  # a vehicle that just reached its route's end follows it this step
        if rest.size:
            q = p[rest].copy()
            c = self.centres[which[rest]]
            if velocity is not None and self.lookahead_s > 0:
                # one lag further round, at the SAME distance from the centre: the field's radial part is
                # unchanged and only its tangent turns (a point straight ahead lies outside the circle and
                # would pull the vehicle inside)
                r = np.hypot(*(q - c).T)
                ahead = q + self.lookahead_s * np.asarray(velocity, dtype=np.float64).reshape(-1, 2)[rest] - c
                n = np.hypot(*ahead.T)
                ok = (r > 1e-9) & (n > 1e-9)
                q[ok] = c[ok] + ahead[ok] * (r[ok] / n[ok])[:, None]
            out[rest] = loiter_direction(q, c, self.radius_m, clockwise=self.clockwise[which[rest]])
        return out


@dataclass(frozen=True)
class _Flyer:
    """The modelled vehicle of the chooser: a wind-triangle unicycle flown by the law's heading channel.

    The air heading turns at ``gain x (demanded - actual)`` (the stabilised law of
    :class:`control_law.HyperStateController`), capped at ``turn_rate``, with a first-order lag
    ``APPROACH_TURN_LAG_S`` (the bank's own dynamics), in the forecast's LOCAL wind (``wind`` on the
    clearance grid's cells). Without a forecast: calm air at ``airspeed + max wind``, which turns on
    the ground no tighter than the vehicle does at its downwind point (the old conservative model).
    """

    clear: ClearanceMap
    wind: np.ndarray | None
    airspeed_mps: float
    turn_rate: float
    gain_per_s: float = APPROACH_HEADING_GAIN_PER_S

    def wind_at(self, points: np.ndarray) -> np.ndarray:
        if self.wind is None:
            return np.zeros((points.shape[0], 2))
        idx = self.clear.grid.cell_index(points)
        ny, nx = self.wind.shape[:2]
        r, c = np.clip(idx[:, 0], 0, ny - 1), np.clip(idx[:, 1], 0, nx - 1)
        inside = (idx[:, 0] == r) & (idx[:, 1] == c)
        return np.where(inside[:, None], self.wind[r, c], 0.0)

    def air_heading(self, position: np.ndarray, track_rad: float) -> float:
        """The air heading that flies the ground track ``track_rad`` at ``position``."""
        d = np.array([[np.cos(track_rad), np.sin(track_rad)]])
        return float(_air_heading(d, self.wind_at(position[None]), self.airspeed_mps)[0])

    def fly(self, approach: _Approach, start: np.ndarray, air_heading: np.ndarray, horizon_s: float,
            trace: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Least clearance (n,) until each vehicle is on its circle (or ``horizon_s``), m, and when it is, s.

        ``trace``: gets the positions (n, 2) after every step.
        """
        n = approach.centres.shape[0]
        x = np.tile(np.asarray(start, dtype=np.float64)[:2], (n, 1))
        psi = np.asarray(air_heading, dtype=np.float64).copy()
        rate = np.zeros(n)
        least = self.clear.at(x)
        joined = np.full(n, np.inf)
        active = np.ones(n, dtype=bool)
        lag = 1.0 - np.exp(-MODEL_STEP_S / APPROACH_TURN_LAG_S)
        steps = int(np.ceil(horizon_s / MODEL_STEP_S))
        for k in range(steps):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            q = x[idx]
            w = self.wind_at(q)
            heading = np.stack([np.cos(psi[idx]), np.sin(psi[idx])], axis=1)
            d = approach.direction(q, self.airspeed_mps * heading + w, idx)
            err = (_air_heading(d, w, self.airspeed_mps) - psi[idx] + np.pi) % (2.0 * np.pi) - np.pi
            demand = np.clip(self.gain_per_s * err, -self.turn_rate, self.turn_rate)
            rate[idx] += lag * (demand - rate[idx])
            psi[idx] += rate[idx] * MODEL_STEP_S
            x[idx] = q + MODEL_STEP_S * (self.airspeed_mps * np.stack([np.cos(psi[idx]), np.sin(psi[idx])], axis=1) + w)
            least[idx] = np.minimum(least[idx], self.clear.at(x[idx]))
            if trace is not None:
                trace.append(x.copy())
            r = np.hypot(*(x[idx] - approach.centres[idx]).T)
            done = ~approach.on_route[idx] & (np.abs(r - approach.radius_m) < 3.0) & (np.abs(err) < 0.1)
            joined[idx[done]] = (k + 1) * MODEL_STEP_S
            active[idx[done]] = False
        return least, joined


def _route_tree(clear: ClearanceMap, start: np.ndarray, heading_rad: float | None, floor_m: float, prefer_m: float,
                barrier_m: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Shortest ways (Dijkstra, 16 neighbours) from the vehicle's cell to every cell that keeps ``floor_m``.

    A metre through a cell of clearance c costs ``1 + ROUTE_CLEARANCE_WEIGHT max(0, 1 - c / prefer_m)^2``:
    the ways keep to the middle of a corridor. A fixed-wing cannot turn on the spot: with a heading,
    its two turning circles (radius ``barrier_m``, tangent to its track) and the strip behind it are
    closed, so a way back goes round a turn it can fly.
    Returns (cost-to-reach per cell, predecessor per cell, the start cell).
    """
    grid = clear.grid
    ny, nx = clear.values.shape
    res = float(min(grid.spacing_m))
    c = (clear.values - clear.slack_m).ravel()
    pts = grid.points()
    src = grid.cell_index(np.asarray(start, dtype=np.float64)[None, :2])[0]
    open_ = c >= floor_m
    if heading_rad is not None:
        t = np.array([np.cos(heading_rad), np.sin(heading_rad)])
        left = np.array([-t[1], t[0]])
        rel = pts - np.asarray(start, dtype=np.float64)[:2]
        ahead, side = rel @ t, rel @ left
        shut = (ahead < -res) & (np.abs(side) <= barrier_m) & (ahead > -2.0 * barrier_m)
        for sign in (1.0, -1.0):
            gap = rel - sign * barrier_m * left
            shut |= np.hypot(gap[:, 0], gap[:, 1]) < barrier_m - 0.5 * res
        open_ &= ~shut
    inside = bool(0 <= src[0] < ny and 0 <= src[1] < nx)
    s_idx = int(src[0] * nx + src[1]) if inside else 0
    open_[s_idx] = open_[s_idx] or inside
    n = ny * nx
    if not inside:
        return np.full(n, np.inf), np.full(n, -9999), s_idx
    cost = 1.0 + ROUTE_CLEARANCE_WEIGHT * np.maximum(0.0, 1.0 - c / prefer_m) ** 2
    # the graph of the open cells only (a compact numbering), every row its 16 neighbours (inf: none)
    cells = np.flatnonzero(open_)
    compact = np.full(n, -1, dtype=np.int64)
    compact[cells] = np.arange(cells.size)
    rows, cols = np.divmod(cells, nx)
    nr, nc = rows[:, None] + _NEIGHBOURS[:, 0], cols[:, None] + _NEIGHBOURS[:, 1]
    nb = compact[np.clip(nr, 0, ny - 1) * nx + np.clip(nc, 0, nx - 1)]
    valid = (nr >= 0) & (nr < ny) & (nc >= 0) & (nc < nx) & (nb >= 0)
    nb = np.where(valid, nb, 0)
    step = res * np.hypot(_NEIGHBOURS[:, 0], _NEIGHBOURS[:, 1])
    weight = np.where(valid, step * 0.5 * (cost[cells][:, None] + cost[cells][nb]), np.inf)
    k = _NEIGHBOURS.shape[0]
    from scipy.sparse import csr_matrix  # here: the controller starts without scipy (a failsafe path needs it)
    from scipy.sparse.csgraph import dijkstra

    graph = csr_matrix((weight.ravel(), nb.ravel(), np.arange(0, nb.size + 1, k)), shape=(cells.size,) * 2)
    d, pr = dijkstra(graph, indices=int(compact[s_idx]), return_predecessors=True)
    dist, pred = np.full(n, np.inf), np.full(n, -9999, dtype=np.int64)
    dist[cells] = d
    pred[cells] = np.where(pr >= 0, cells[np.maximum(pr, 0)], -9999)
    return dist, pred, s_idx


def _branches(dist: np.ndarray, pred: np.ndarray, src: int, reach_m: float) -> np.ndarray:
    """For every cell, where its way from the start (:func:`_route_tree`) crosses ``reach_m`` (itself if nearer).

    Binary lifting over the predecessor tree: all cells at once, in log2(depth) gathers.
    """
    n = dist.size
    up = np.where(pred >= 0, pred, np.arange(n))
    up[src] = src
    levels = [up]
    while len(levels) < 32:
        nxt = levels[-1][levels[-1]]
        if np.array_equal(nxt, levels[-1]):
            break
        levels.append(nxt)
    cur = np.arange(n)
    for jump in reversed(levels):  # the farthest ancestor still beyond reach_m
        to = jump[cur]
        cur = np.where(dist[to] > reach_m, to, cur)
    return np.where(dist[cur] > reach_m, up[cur], cur)


def _route(pred: np.ndarray, src: int, cell: int, points: np.ndarray, start: np.ndarray, centre: np.ndarray,
           radius_m: float) -> np.ndarray:
    """The way (k, 2) from ``start`` along the predecessor tree toward ``cell``, up to the circle's disc, smoothed."""
    chain = [cell]
    while chain[-1] != src and pred[chain[-1]] >= 0:
        chain.append(int(pred[chain[-1]]))
    way = np.vstack([np.asarray(start, dtype=np.float64)[:2], points[chain[::-1][1:]]])
    inside = np.flatnonzero(np.hypot(*(way - centre).T) <= radius_m)
    way = way[: int(inside[0]) + 1] if inside.size else way
    for _ in range(2):  # the 16-neighbour staircase, eased (the ends stay)
        if len(way) > 2:
            way[1:-1] = 0.25 * way[:-2] + 0.5 * way[1:-1] + 0.25 * way[2:]
    return way


@dataclass(frozen=True)
class FailsafeOrbit:
    """The circle the failsafe loiter tracks, and the way the vehicle takes onto it.

    Attributes
    ----------
    centre : ndarray
        (x, y) of the centre, m.
    radius_m : float
        Radius, m (eq. 1, or the larger one asked for).
    clockwise : bool
        Sense of the orbit.
    through_position : bool
        The circle passes through the vehicle's position, tangent to its ground track.
    clearance_m : float
        A lower bound on the distance from the circle to every obstacle and the map edge, m
        (at least ``margin_m + tracking_allowance_m`` of :func:`choose_failsafe_orbit`).
    approach_clearance_m : float
        The least clearance along the modelled way onto the circle, m (the circle's own clearance
        when ``through_position``).
    margin_m : float
        The clearance margin the orbit was chosen to keep, m.
    bank_rad : float
        The bank the circle needs at its downwind point in the design wind, rad (eq. 1 inverted).
    route : ndarray
        (k, 2) the way in: from the vehicle's position along the free space into the circle, m,
        followed before eq. 2 takes over; (0, 2) when eq. 2 is followed from the start.
    join_s : float
        When the modelled vehicle is on the circle, s (0 when ``through_position``; inf: not within
        the modelled time).
    seconds : float
        How long the choice took, s.
    """

    centre: np.ndarray
    radius_m: float
    clockwise: bool
    through_position: bool
    clearance_m: float
    approach_clearance_m: float
    margin_m: float
    bank_rad: float
    route: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    join_s: float = 0.0
    seconds: float = 0.0

    @property
    def approach_clear(self) -> bool:
        """Whether the way onto the circle keeps the margin too (not only the circle)."""
        return self.approach_clearance_m >= self.margin_m

    def direction(self, position: npt.ArrayLike) -> np.ndarray:
        """Unit ground-track direction (2,) that joins and follows this circle (eq. 2, without the route)."""
        return loiter_direction(np.asarray(position, dtype=np.float64)[:2], self.centre, self.radius_m,
                                clockwise=self.clockwise)[0]

    def deviation_m(self, position: npt.ArrayLike) -> float:
        """Distance of a point from the circle, m."""
        p = np.asarray(position, dtype=np.float64)[:2]
        return abs(float(np.hypot(*(p - self.centre))) - self.radius_m)


def choose_failsafe_orbit(workspace: Workspace, position: npt.ArrayLike, heading_rad: float | None, *, margin_m: float,
                          max_wind_mps: float, airspeed_mps: float, max_bank_rad: float, clockwise: bool = False,
                          radius_m: float | None = None, tracking_allowance_m: float = TRACKING_ALLOWANCE_M,
                          safety_factor: float = BANK_SAFETY_FACTOR, wind: WindModel | None = None,
                          time_s: float = 0.0, lookahead_s: float = LOOKAHEAD_S) -> FailsafeOrbit:
    """The failsafe circle: flyable in the wind (eq. 1), clear of the margin, near the vehicle, with a clear way in.

    Parameters
    ----------
    workspace : Workspace
        The map (2-D): its obstacles and its edge are kept ``margin_m`` away.
    position : array_like
        The vehicle (x, y[, z]), m.
    heading_rad : float or None
        Its ground-track heading (ENU, rad from east); None or not finite: no circle through the position,
        and a way in that may start in any direction.
    margin_m : float
        Clearance to keep from obstacles and the map edge (the planner's inflation radius), m (>= 0).
    max_wind_mps : float
        The largest wind expected (W of eq. 1), m/s.
    airspeed_mps : float
        The loiter airspeed (Va of eq. 1), m/s.
    max_bank_rad : float
        The airframe's bank limit (sigma_max of eq. 1), rad.
    clockwise : bool
        Preferred sense (the other is tried too).
    radius_m : float or None
        A larger radius wanted (None: eq. 1's); never below eq. 1's.
    tracking_allowance_m : float
        Extra clearance for the tracking error, m (>= 0).
    safety_factor : float
        s of eq. 1.
    wind : WindModel or None
        The forecast: the way in is modelled in its LOCAL wind at ``time_s`` (None: in the conservative
        calm air at ``airspeed + max_wind``, see the module docstring).
    time_s : float
        The time the forecast is read at, s.
    lookahead_s : float
        The loiter's look-ahead (:class:`FailsafeLoiter`), s, as the model flies it.

    Returns
    -------
    FailsafeOrbit
        "Fits": the conservative clearance at the centre (:class:`hold.ClearanceMap`) is at least
        ``R + margin_m + tracking_allowance_m``. The circle through the position and tangent to the
        track where one fits (``clockwise`` first); else, of the fitting centres on a lattice of
        ``CANDIDATE_SPACING_RADII`` R, taken ``ROUTE_BATCH`` distinct ones at a time in the order of
        their ways from the vehicle (module docstring), the one reached soonest (either sense) whose
        modelled flight keeps ``margin_m + tracking_allowance_m``, or what the vehicle has where it has
        less; else, where none keeps it within ``CHOOSER_BUDGET_S``, the one whose flight keeps the most.

    Raises
    ------
    ValueError
        A 3-D workspace, a position that is not finite, a parameter out of range, or no centre where
        the circle fits (the message gives the clearance needed and the largest in the map).
    """
    began = time.perf_counter()
    if workspace.grid.ndim != 2:
        raise ValueError(f"a failsafe orbit needs a 2-D workspace, got {workspace.grid.ndim}-D")
    p3 = np.asarray(position, dtype=np.float64).ravel()
    if p3.size < 2 or not np.all(np.isfinite(p3[:2])):
        raise ValueError(f"position must be a finite (x, y[, z]), got {position!r}")
    p = p3[:2]
    for name, value in (("margin_m", margin_m), ("tracking_allowance_m", tracking_allowance_m)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    radius = loiter_radius_m(airspeed_mps, max_wind_mps, max_bank_rad, safety_factor=safety_factor)
    if radius_m is not None:
        if not (np.isfinite(radius_m) and radius_m > 0):
            raise ValueError(f"radius_m must be finite and > 0, got {radius_m!r}")
        radius = max(radius, float(radius_m))
    va, w_max = float(airspeed_mps), float(max_wind_mps)
    bank = loiter_bank_rad(radius, va + w_max)
    keep = float(margin_m) + float(tracking_allowance_m)
    clear = ClearanceMap(workspace)
    heading = float(heading_rad) if heading_rad is not None and np.isfinite(heading_rad) else None

    def orbit(centre: np.ndarray, cw: bool, through: bool, approach: float, route: np.ndarray | None = None,
              join: float = 0.0) -> FailsafeOrbit:
        c = float(clear.at(centre)[0]) - radius
        way = np.zeros((0, 2)) if route is None else np.asarray(route, dtype=np.float64).copy()
        return FailsafeOrbit(np.asarray(centre, dtype=np.float64).copy(), radius, cw, through, c,
                             min(approach, c), float(margin_m), bank, way, float(join),
                             time.perf_counter() - began)

    if heading is not None:
        left = np.array([-np.sin(heading), np.cos(heading)])  # a counter-clockwise orbit's centre side
        for cw in (clockwise, not clockwise):
            centre = p + (-radius if cw else radius) * left
            if clear.at(centre)[0] >= radius + keep:
                return orbit(centre, cw, True, np.inf)
    centres = workspace.grid.points()
    c = clear.at(centres)
    # candidates on a lattice of about R / 10 (the nearest centre to within R / 14)
    stride = max(1, round(CANDIDATE_SPACING_RADII * radius / workspace.resolution_m))
    rows, cols = np.divmod(np.arange(centres.shape[0]), workspace.grid.shape[1])
    fits = np.flatnonzero((c >= radius + keep) & (rows % stride == 0) & (cols % stride == 0))
    if fits.size == 0:
        fits = np.flatnonzero(c >= radius + keep)  # a fitting region narrower than the lattice
    if fits.size == 0:
        raise ValueError(f"no room for the failsafe orbit: a {radius:.0f} m circle (wind {w_max:g} m/s, "
                         f"airspeed {va:g} m/s) needs {radius + keep:.0f} m of clearance at its "
                         f"centre, the map has at most {float(np.max(c)):.0f} m")
    # the modelled vehicle: the law's turn rate at APPROACH_BANK_FACTOR of the bank limit
    tan_turn = np.tan(APPROACH_BANK_FACTOR * float(max_bank_rad))
    cells = _wind_on_grid(workspace.grid, wind, time_s, float(p3[2]) if p3.size >= 3 else 0.0)
    if cells is None:
        flyer = _Flyer(clear, None, va + w_max, STANDARD_GRAVITY_MPS2 * tan_turn / (va + w_max))
        turn_m = (va + w_max) ** 2 / (STANDARD_GRAVITY_MPS2 * tan_turn)
    else:
        flyer = _Flyer(clear, cells, va, STANDARD_GRAVITY_MPS2 * tan_turn / va)
        # on the ground: the turn in the air (Va^2 / (g tan)) stretched by the local wind (half of what it
        # is at the downwind point, (Va + W)^2 / (g tan))
        turn_m = va * (va + float(np.hypot(*flyer.wind_at(p[None])[0]))) / (STANDARD_GRAVITY_MPS2 * tan_turn)
    # a vehicle already nearer than that to an obstacle or the edge cannot do better than where it is (less a
    # cell: the lookup's steps from cell to cell along a path parallel to a wall) ...
    path_keep = min(keep, float(clear.at(p)[0]) - workspace.resolution_m)
    # ... and a way that keeps the margin itself (as the conservative lookup sees a point AT the margin: where
    # the planner's paths may run, a corridor's middle) is good enough where none keeps more
    enough = min(path_keep, float(margin_m) - clear.slack_m)
    floor = max(enough - workspace.resolution_m, 0.0)
    dist, pred, src = _route_tree(clear, p, heading, floor, keep + turn_m, BARRIER_FACTOR * turn_m)
    if heading is not None and not np.any(np.isfinite(dist[fits])):  # boxed in: a way back that starts anywhere
        dist, pred, src = _route_tree(clear, p, None, floor, keep + turn_m, 0.0)
    reachable = fits[np.isfinite(dist[fits])]
    if reachable.size:
        order = reachable[np.argsort(dist[reachable], kind="stable")]
    else:  # nothing reachable that keeps the floor: straight onto the nearest circles (eq. 2)
        order = fits[np.argsort(np.hypot(*(centres[fits] - p).T), kind="stable")]
    # distinct centres (R / 2 apart), nearest first, each with the branch of the tree its way takes at first: a
    # batch takes one of each branch before a second of any (left or right, on along a corridor or back)
    distinct: list[int] = []
    for k in order:
        if not distinct or np.min(np.hypot(*(centres[distinct] - centres[k]).T)) >= 0.5 * radius:
            distinct.append(int(k))
    reach = max(BRANCH_REACH_M, BRANCH_REACH_TURNS * turn_m)
    fork = _branches(dist, pred, src, reach)[distinct] if reachable.size else np.asarray(distinct)
    branch = np.floor(centres[fork] / (0.5 * reach)).astype(np.int64) @ np.array([1, 1 << 20])
    air0 = flyer.air_heading(p, heading) if heading is not None else None
    # (least clearance, join time, centre, sense, route) of the best so far: every way in may leave the map
    best: tuple[float, float, int, bool, np.ndarray] = (-np.inf, np.inf, int(order[0]), clockwise, np.zeros((0, 2)))
    best_tier = 0
    pending = list(range(len(distinct)))
    batches = 0
    while pending and batches < MAX_BATCHES and (not batches or time.perf_counter() - began < CHOOSER_BUDGET_S):
        batches += 1
        pick: list[int] = []
        for i in pending:
            if len(pick) < ROUTE_BATCH and branch[i] not in {branch[j] for j in pick}:
                pick.append(i)
        pick += [i for i in pending if i not in pick][:ROUTE_BATCH - len(pick)]
        pending = [i for i in pending if i not in pick]
        batch = [distinct[i] for i in sorted(pick)]
        routes = [_route(pred, src, k, centres, p, centres[k], radius) if reachable.size else np.zeros((0, 2))
                  for k in batch]
        senses = [clockwise, not clockwise]
        cand = [(k, cw, r) for k, r in zip(batch, routes) for cw in senses]
        approach = _Approach(centres[[k for k, _, _ in cand]], radius, np.array([cw for _, cw, _ in cand]),
                             [r for _, _, r in cand], lookahead_s)
        if air0 is None:
            d0 = approach.direction(np.tile(p, (len(cand), 1)), None)
            psi0 = np.arctan2(d0[:, 1], d0[:, 0])
        else:
            psi0 = np.full(len(cand), air0)
        longest = max(float(np.max(approach.length)), float(np.max(np.hypot(*(centres[batch] - p).T))))
        horizon = min(MODEL_HORIZON_S, (longest + 2.0 * np.pi * radius) / max(va - w_max, 0.3 * va))
        least, joined = flyer.fly(approach, p, psi0, horizon)
        # keeps path_keep, else the margin (reached soonest), else the most clearance
        tier = np.where(np.isfinite(joined), (least >= path_keep).astype(int) + (least >= enough), 0)
        rank = np.lexsort((joined, -np.where(tier > 0, 0.0, least), -tier))
        j = int(rank[0])
        better = (tier[j], -joined[j] if tier[j] else least[j]) > (best_tier, -best[1] if best_tier else best[0])
        if better:
            best_tier, best = int(tier[j]), (float(least[j]), float(joined[j]), cand[j][0], cand[j][1], cand[j][2])
        if best_tier:
            break
    return orbit(centres[best[2]], best[3], False, best[0], best[4], best[1])


def _max_bank_rad(model: VehicleModel | FixedWingModel | SphericalModel, airspeed_mps: float) -> float:
    """The bank limit (fixed-wing), else the bank of a coordinated turn at the model's heading-rate limit."""
    if isinstance(model, FixedWingModel):
        return float(min(abs(model.lower[2]), model.upper[2]))
    trim = model.trim(airspeed_mps)
    rate = float(model.lambda_rate_limit(trim.lam)[model.heading_index])
    return float(min(np.arctan(airspeed_mps * rate / STANDARD_GRAVITY_MPS2), 1.5))


def _cruise_airspeed(model: VehicleModel | FixedWingModel | SphericalModel) -> float:
    params = getattr(model, "params", None)
    for name in ("cruise_airspeed_mps", "cruise_speed_mps"):
        if params is not None and hasattr(params, name):
            return float(getattr(params, name))
    return 15.0


class FailsafeLoiter:
    """Flies a :class:`FailsafeOrbit` with a hyper-state controller of its own (an autopilot's loiter mode).

    Parameters
    ----------
    model : VehicleModel
        The vehicle.
    orbit : FailsafeOrbit
        The circle (:func:`choose_failsafe_orbit`).
    airspeed_mps : float or None
        Loiter airspeed, m/s (None: the model's cruise airspeed).
    altitude_m : float or None
        Altitude to hold, m (None: hold the flight-path angle at 0).
    speed_reference : str
        ``air`` (default: fly ``airspeed_mps``, see the module docstring) or ``ground``.
    lookahead_s : float
        Sample the orbit field this far ahead along the ground velocity, s (>= 0).

    The loiter first follows the orbit's route (when it has one), then eq. 2: :meth:`direction`
    keeps the vehicle's progress along the route, so one loiter flies one episode.
    """

    def __init__(self, model: VehicleModel | FixedWingModel | SphericalModel, orbit: FailsafeOrbit, *,
                 airspeed_mps: float | None = None, altitude_m: float | None = None, speed_reference: str = "air",
                 lookahead_s: float = LOOKAHEAD_S) -> None:
        if not (np.isfinite(lookahead_s) and lookahead_s >= 0):
            raise ValueError(f"lookahead_s must be finite and >= 0, got {lookahead_s!r}")
        self.orbit = orbit
        self.lookahead_s = float(lookahead_s)
        self.approach = _Approach(orbit.centre[None], orbit.radius_m, np.array([orbit.clockwise]), [orbit.route],
                                  self.lookahead_s)
        airspeed = _cruise_airspeed(model) if airspeed_mps is None else float(airspeed_mps)
        self.controller = HyperStateController(model, ControllerConfig(
            cruise_speed_mps=airspeed, target_altitude_m=altitude_m, wind_compensation=True,
            speed_reference=speed_reference))

    @classmethod
    def choose(cls, model: VehicleModel | FixedWingModel | SphericalModel, workspace: Workspace,
               position: npt.ArrayLike, heading_rad: float | None, *, margin_m: float, max_wind_mps: float,
               airspeed_mps: float | None = None, clockwise: bool = False, hold_altitude: bool = True,
               radius_m: float | None = None, speed_reference: str = "air",
               lookahead_s: float = LOOKAHEAD_S, wind: WindModel | None = None, time_s: float = 0.0
               ) -> FailsafeLoiter:
        """Choose the orbit for ``model`` (:func:`choose_failsafe_orbit`, its bank limit) and fly it.

        ``hold_altitude``: hold the altitude of ``position`` (when it has a z); ``wind``, ``time_s``: the
        forecast the way in is modelled in (None: the conservative calm air); ``ValueError`` as
        :func:`choose_failsafe_orbit`.
        """
        airspeed = _cruise_airspeed(model) if airspeed_mps is None else float(airspeed_mps)
        orbit = choose_failsafe_orbit(workspace, position, heading_rad, margin_m=margin_m, max_wind_mps=max_wind_mps,
                                      airspeed_mps=airspeed, max_bank_rad=_max_bank_rad(model, airspeed),
                                      clockwise=clockwise, radius_m=radius_m, wind=wind, time_s=time_s,
                                      lookahead_s=lookahead_s)
        p = np.asarray(position, dtype=np.float64).ravel()
        altitude = float(p[2]) if hold_altitude and p.size >= 3 else None
        return cls(model, orbit, airspeed_mps=airspeed, altitude_m=altitude, speed_reference=speed_reference,
                   lookahead_s=lookahead_s)

    def direction(self, position: npt.ArrayLike, ground_velocity: npt.ArrayLike | None = None) -> np.ndarray:
        """Unit ground-track direction (2,) to follow now: the route, then the orbit field (a lag ahead if moving)."""
        p = np.asarray(position, dtype=np.float64)[:2]
        v = None if ground_velocity is None else np.asarray(ground_velocity, dtype=np.float64)[None, :2]
        return self.approach.direction(p[None], v)[0]

    def step(self, position: np.ndarray, lam: np.ndarray, u: np.ndarray, wind: np.ndarray,
             dt_s: float) -> ControlStep:
        """One control period: the bounded controls (:meth:`HyperStateController.step`) that fly the orbit.

        ``wind`` is the wind at the vehicle (truth on the vehicle side, the forecast on the controller's);
        the ground velocity for the look-ahead is ``G(lambda) + wind``.
        """
        model = self.controller.model
        wind = np.asarray(wind, dtype=np.float64)
        velocity = model.G(np.asarray(lam, dtype=np.float64)) + wind
        return self.controller.step(position, lam, u, self.direction(position, velocity), wind, dt_s)
