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
    so the vehicle is on its circle from the first instant. Otherwise the nearest fitting cell
    centre whose way in keeps the margin too: a unicycle at the vehicle's position and heading,
    turning as tight as the law lets the airframe (:data:`APPROACH_BANK_FACTOR`), is flown onto each
    candidate circle along eq. 2. No centre fits: ``ValueError`` with the reason.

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

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from hpf_planner.workspace import Workspace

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
#: Candidate centres whose approach is modelled at once (nearest first), and at most in all.
APPROACH_BATCH = 256
APPROACH_CANDIDATES = 1024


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


def loiter_direction(points: npt.ArrayLike, centre: npt.ArrayLike, radius_m: float, *, clockwise: bool = False,
                     band_m: float | None = None) -> np.ndarray:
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
    or one centre per point (n, 2). At a centre: (1, 0).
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
    sense = -1.0 if clockwise else 1.0
    tangent = sense * np.stack([-d[:, 1], d[:, 0]], axis=1) / safe
    out = np.cos(theta)[:, None] * inward + np.sin(theta)[:, None] * tangent
    out[r < 1e-9] = (1.0, 0.0)
    return out


def _approach_clearance(clear: ClearanceMap, start: np.ndarray, heading_rad: float | None, centres: np.ndarray,
                        radius_m: float, clockwise: bool, turn_radius_m: float) -> np.ndarray:
    """Least clearance (n,) along the way from ``start`` onto each circle, m (a kinematic model of eq. 2).

    A unicycle at the start position and heading follows eq. 2 with its curvature capped at
    1 / ``turn_radius_m``, in steps of half a cell, until it is on the circle and along it (or has gone
    a lap past the farthest centre). Without a heading it starts along the field.
    """
    n = centres.shape[0]
    ds = 0.5 * float(min(clear.grid.spacing_m))
    x = np.full(n, float(start[0]))
    y = np.full(n, float(start[1]))
    if heading_rad is None or not np.isfinite(heading_rad):
        d0 = loiter_direction(np.stack([x, y], axis=1), centres, radius_m, clockwise=clockwise)
        psi = np.arctan2(d0[:, 1], d0[:, 0])
    else:
        psi = np.full(n, float(heading_rad))
    least = clear.at(np.stack([x, y], axis=1))
    active = np.ones(n, dtype=bool)
    far = float(np.max(np.hypot(centres[:, 0] - start[0], centres[:, 1] - start[1])))
    max_turn = ds / float(turn_radius_m)
    for _ in range(int(np.ceil((far + 2.5 * np.pi * radius_m) / ds))):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        q = np.stack([x[idx], y[idx]], axis=1)
        d = loiter_direction(q, centres[idx], radius_m, clockwise=clockwise)
        err = (np.arctan2(d[:, 1], d[:, 0]) - psi[idx] + np.pi) % (2.0 * np.pi) - np.pi
        psi[idx] += np.clip(err, -max_turn, max_turn)
        x[idx] += ds * np.cos(psi[idx])
        y[idx] += ds * np.sin(psi[idx])
        q = np.stack([x[idx], y[idx]], axis=1)
        least[idx] = np.minimum(least[idx], clear.at(q))
        r = np.hypot(q[:, 0] - centres[idx, 0], q[:, 1] - centres[idx, 1])
        active[idx[(np.abs(r - radius_m) < ds) & (np.abs(err) < 0.05)]] = False
    return least


@dataclass(frozen=True)
class FailsafeOrbit:
    """The circle the failsafe loiter tracks, and how safely it is reached.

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
    """

    centre: np.ndarray
    radius_m: float
    clockwise: bool
    through_position: bool
    clearance_m: float
    approach_clearance_m: float
    margin_m: float
    bank_rad: float

    @property
    def approach_clear(self) -> bool:
        """Whether the way onto the circle keeps the margin too (not only the circle)."""
        return self.approach_clearance_m >= self.margin_m

    def direction(self, position: npt.ArrayLike) -> np.ndarray:
        """Unit ground-track direction (2,) that joins and follows this circle (eq. 2)."""
        return loiter_direction(np.asarray(position, dtype=np.float64)[:2], self.centre, self.radius_m,
                                clockwise=self.clockwise)[0]

    def deviation_m(self, position: npt.ArrayLike) -> float:
        """Distance of a point from the circle, m."""
        p = np.asarray(position, dtype=np.float64)[:2]
        return abs(float(np.hypot(*(p - self.centre))) - self.radius_m)


def choose_failsafe_orbit(workspace: Workspace, position: npt.ArrayLike, heading_rad: float | None, *, margin_m: float,
                          max_wind_mps: float, airspeed_mps: float, max_bank_rad: float, clockwise: bool = False,
                          radius_m: float | None = None, tracking_allowance_m: float = TRACKING_ALLOWANCE_M,
                          safety_factor: float = BANK_SAFETY_FACTOR) -> FailsafeOrbit:
    """The failsafe circle: flyable in the wind (eq. 1), clear of the margin, and near the vehicle.

    Parameters
    ----------
    workspace : Workspace
        The map (2-D): its obstacles and its edge are kept ``margin_m`` away.
    position : array_like
        The vehicle (x, y[, z]), m.
    heading_rad : float or None
        Its ground-track heading (ENU, rad from east); None or not finite: no circle through the position.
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

    Returns
    -------
    FailsafeOrbit
        "Fits": the conservative clearance at the centre (:class:`hold.ClearanceMap`) is at least
        ``R + margin_m + tracking_allowance_m``. The circle through the position and tangent to the
        track where one fits (``clockwise`` first); else, of the ``APPROACH_CANDIDATES`` fitting cell
        centres nearest to the vehicle (on a lattice of ``CANDIDATE_SPACING_RADII`` R), the nearest whose modelled
        approach (a unicycle on eq. 2 turning as tight as eq. 1 with s = ``APPROACH_BANK_FACTOR``) keeps
        ``margin_m + tracking_allowance_m``, or what the vehicle has where it has less (``clockwise``
        first at equal distance); else, where no approach keeps it, the fitting circle whose approach
        keeps the most.

    Raises
    ------
    ValueError
        A 3-D workspace, a position that is not finite, a parameter out of range, or no centre where
        the circle fits (the message gives the clearance needed and the largest in the map).
    """
    if workspace.grid.ndim != 2:
        raise ValueError(f"a failsafe orbit needs a 2-D workspace, got {workspace.grid.ndim}-D")
    p = np.asarray(position, dtype=np.float64).ravel()
    if p.size < 2 or not np.all(np.isfinite(p[:2])):
        raise ValueError(f"position must be a finite (x, y[, z]), got {position!r}")
    p = p[:2]
    for name, value in (("margin_m", margin_m), ("tracking_allowance_m", tracking_allowance_m)):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    radius = loiter_radius_m(airspeed_mps, max_wind_mps, max_bank_rad, safety_factor=safety_factor)
    if radius_m is not None:
        if not (np.isfinite(radius_m) and radius_m > 0):
            raise ValueError(f"radius_m must be finite and > 0, got {radius_m!r}")
        radius = max(radius, float(radius_m))
    bank = loiter_bank_rad(radius, float(airspeed_mps) + float(max_wind_mps))
    # the way onto the circle may use the bank the law allows itself (the model's heading-rate limit)
    turn = min(radius, loiter_radius_m(airspeed_mps, max_wind_mps, max_bank_rad, safety_factor=APPROACH_BANK_FACTOR))
    keep = float(margin_m) + float(tracking_allowance_m)
    clear = ClearanceMap(workspace)
    heading = float(heading_rad) if heading_rad is not None and np.isfinite(heading_rad) else None

    def orbit(centre: np.ndarray, cw: bool, through: bool, approach: float) -> FailsafeOrbit:
        c = float(clear.at(centre)[0]) - radius
        return FailsafeOrbit(np.asarray(centre, dtype=np.float64).copy(), radius, cw, through, c,
                             min(approach, c), float(margin_m), bank)

    if heading is not None:
        left = np.array([-np.sin(heading), np.cos(heading)])  # a counter-clockwise orbit's centre side
        for cw in (clockwise, not clockwise):
            centre = p + (-radius if cw else radius) * left
            if clear.at(centre)[0] >= radius + keep:
                return orbit(centre, cw, True, np.inf)
    centres = workspace.grid.points()
    c = clear.at(centres)
    # candidates on a lattice of about R / 10 (the nearest centre to within R / 14, 4x fewer approaches on 5 m cells)
    stride = max(1, round(CANDIDATE_SPACING_RADII * radius / workspace.resolution_m))
    rows, cols = np.divmod(np.arange(centres.shape[0]), workspace.grid.shape[1])
    fits = np.flatnonzero((c >= radius + keep) & (rows % stride == 0) & (cols % stride == 0))
    if fits.size == 0:
        fits = np.flatnonzero(c >= radius + keep)  # a fitting region narrower than the lattice
    if fits.size == 0:
        raise ValueError(f"no room for the failsafe orbit: a {radius:.0f} m circle (wind {float(max_wind_mps):g} m/s, "
                         f"airspeed {float(airspeed_mps):g} m/s) needs {radius + keep:.0f} m of clearance at its "
                         f"centre, the map has at most {float(np.max(c)):.0f} m")
    dist = np.hypot(centres[fits, 0] - p[0], centres[fits, 1] - p[1])
    order = fits[np.argsort(dist, kind="stable")][:APPROACH_CANDIDATES]
    # a vehicle already nearer than that to an obstacle or the edge cannot do better than where it is (less a
    # cell: the lookup's steps from cell to cell along a path parallel to a wall)
    path_keep = min(keep, float(clear.at(p)[0]) - workspace.resolution_m)
    best: tuple[float, int, bool] = (-np.inf, int(order[0]), bool(clockwise))  # every approach may leave the map
    for batch in np.array_split(order, max(1, int(np.ceil(order.size / APPROACH_BATCH)))):
        for cw in (clockwise, not clockwise):
            least = _approach_clearance(clear, p, heading, centres[batch], radius, cw, turn)
            ok = np.flatnonzero(least >= path_keep)
            if ok.size:  # the batch is in distance order: its first clear approach is the nearest (this sense)
                k = int(ok[0])
                if best[0] < path_keep or np.hypot(*(centres[batch[k]] - p)) < np.hypot(*(centres[best[1]] - p)):
                    best = (float(least[k]), int(batch[k]), cw)
            elif best[0] < path_keep and float(np.max(least)) > best[0]:
                k = int(np.argmax(least))
                best = (float(least[k]), int(batch[k]), cw)
        if best[0] >= path_keep:
            break
    return orbit(centres[best[1]], best[2], False, best[0])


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
    """

    def __init__(self, model: VehicleModel | FixedWingModel | SphericalModel, orbit: FailsafeOrbit, *,
                 airspeed_mps: float | None = None, altitude_m: float | None = None, speed_reference: str = "air",
                 lookahead_s: float = LOOKAHEAD_S) -> None:
        if not (np.isfinite(lookahead_s) and lookahead_s >= 0):
            raise ValueError(f"lookahead_s must be finite and >= 0, got {lookahead_s!r}")
        self.orbit = orbit
        self.lookahead_s = float(lookahead_s)
        airspeed = _cruise_airspeed(model) if airspeed_mps is None else float(airspeed_mps)
        self.controller = HyperStateController(model, ControllerConfig(
            cruise_speed_mps=airspeed, target_altitude_m=altitude_m, wind_compensation=True,
            speed_reference=speed_reference))

    @classmethod
    def choose(cls, model: VehicleModel | FixedWingModel | SphericalModel, workspace: Workspace,
               position: npt.ArrayLike, heading_rad: float | None, *, margin_m: float, max_wind_mps: float,
               airspeed_mps: float | None = None, clockwise: bool = False, hold_altitude: bool = True,
               radius_m: float | None = None, speed_reference: str = "air",
               lookahead_s: float = LOOKAHEAD_S) -> FailsafeLoiter:
        """Choose the orbit for ``model`` (:func:`choose_failsafe_orbit`, its bank limit) and fly it.

        ``hold_altitude``: hold the altitude of ``position`` (when it has a z); ``ValueError`` as
        :func:`choose_failsafe_orbit`.
        """
        airspeed = _cruise_airspeed(model) if airspeed_mps is None else float(airspeed_mps)
        orbit = choose_failsafe_orbit(workspace, position, heading_rad, margin_m=margin_m, max_wind_mps=max_wind_mps,
                                      airspeed_mps=airspeed, max_bank_rad=_max_bank_rad(model, airspeed),
                                      clockwise=clockwise, radius_m=radius_m)
        p = np.asarray(position, dtype=np.float64).ravel()
        altitude = float(p[2]) if hold_altitude and p.size >= 3 else None
        return cls(model, orbit, airspeed_mps=airspeed, altitude_m=altitude, speed_reference=speed_reference,
                   lookahead_s=lookahead_s)

    def direction(self, position: npt.ArrayLike, ground_velocity: npt.ArrayLike | None = None) -> np.ndarray:
        """Unit ground-track direction (2,) to follow now (the orbit field one lag ahead when the velocity is given)."""
        p = np.asarray(position, dtype=np.float64)[:2]
        if ground_velocity is not None and self.lookahead_s > 0:
            # one lag further round, at the SAME distance from the centre: the field's radial part is
            # unchanged and only its tangent turns (a point straight ahead lies outside the circle and
            # would pull the vehicle inside)
            c = self.orbit.centre
            r = float(np.hypot(*(p - c)))
            ahead = p + self.lookahead_s * np.asarray(ground_velocity, dtype=np.float64)[:2] - c
            n = float(np.hypot(*ahead))
            if r > 1e-9 and n > 1e-9:
                p = c + ahead * (r / n)
        return self.orbit.direction(p)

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
