"""The hyper-state control law of eq. 15-18 with bounded controls.

ROS-free. The controls u are a state of their own (eq. 15)::

    u-dot = Q + chi(u),   Q = K_u J_u^T [ K_lambda J_lambda^T (v_des - G(lambda)) - F(lambda, u) ]

``J_u = dF/du``, ``J_lambda = dG/dlambda`` (eq. 16), chi the barrier of eq. 17 and u the
integral of u-dot (eq. 18). ``K_u`` and ``K_lambda`` are positive DIAGONAL gains (one per
control, one per lambda component; the paper's scalars are the special case).

Discrete time, bounds exact at every step
-----------------------------------------
One controller step of length h (the integration of eq. 18 by the explicit Euler rule) is::

    Q~      = clip(Q, -K, +K)                    # rate limit: K >= max |Q~| holds by construction
    u_{k+1} = clip(u_k + h Q~, u-, u+)
    chi_k   = (u_{k+1} - u_k) / h - Q~

``chi_k`` is zero unless the step would cross a bound; then it points inward and
``|chi_k| <= |Q~| <= K``: it is eq. 17's barrier (-K at u+, +K at u-) applied for the part of
the step that lies beyond the bound. By induction from ``u_0`` in [u-, u+], every u_k lies in
[u-, u+] EXACTLY (np.clip returns the bound itself, no rounding past it), at every step, for
any gains, states or guidance. Between controller steps the plant holds u (zero-order hold),
so no integration stage ever sees a control outside its bounds.

The desired velocity
--------------------
``v_des`` = cruise ground speed x the guidance direction in x-y (the paper uses -grad V
itself), plus for 3-D motion an altitude-hold rate ``clip(k_h (z_target - z), +-w_max)``.
A 3-D guidance direction ``(gx, gy, gz)`` (a 3-D plan, issue 22) replaces the altitude hold:
``v_des`` = cruise x the 3-D direction, its flight-path angle ``atan2(gz, |g_xy|)``. The
fixed-wing is climb-limited: that angle is clipped to +-``max_flight_path_angle_rad`` and the
climb/sink rate to +-``max_climb_rate_mps`` (the horizontal part keeps its direction, the
speed stays the cruise speed); the spherical model (eq. 22) flies the direction unclipped.
With wind compensation (default) the law aims the AIR-relative velocity G(lambda) at the
air vector that makes the ground track follow the guidance (the wind triangle, airspeed
held inside [v_air_min, v_air_max]); without it ``v_des`` is compared with G(lambda)
directly, the paper's exact law (eq. 15), and the wind pushes the vehicle off the field.

Two forms of the lambda-demand
------------------------------
``law="paper"``: ``F* = K_lambda J_lambda^T (v_des - G)``, eq. 15 exactly. Its heading
channel ``~ v cos(gamma) (e . lateral)`` vanishes when the demand is exactly behind the
vehicle and its speed channel ``e . along-track`` asks to slow down during large turns.
``law="stabilised"`` (default): ``F* = K_lambda J_lambda^T J_lambda (lambda_des - lambda)``
with the heading error wrapped to (-pi, pi] and lambda_des from the air demand, each component
clipped to the rate the airframe can sustain (``model.lambda_rate_limit``). Both
models' J_lambda have orthogonal columns, so ``J^T J`` is diagonal and for small errors
this is the paper's law to first order (same gains); it differs only for large errors, where
it turns the short way round and holds the demanded airspeed. This is the one inner
stabilisation added to fly the fixed-wing; the u-dynamics (eq. 15-18) are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .models import FixedWingModel, SphericalModel, VehicleModel
from .state import VehicleOdometry

__all__ = [
    "ControllerConfig",
    "ControlStep",
    "HyperStateController",
    "air_demand",
    "desired_velocity",
    "lambda_from_odometry",
    "loiter_controls",
]

LAWS = ("paper", "stabilised")
#: What the cruise speed is: the ground speed along the guidance, or the airspeed flown.
SPEED_REFERENCES = ("ground", "air")


def _positive_vector(name: str, value: tuple[float, ...] | None, n: int) -> None:
    if value is None:
        return
    arr = np.asarray(value, float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(f"{name} must be {n} finite values > 0, got {value}")


@dataclass(frozen=True)
class ControllerConfig:
    """Options of the hyper-state controller.

    Attributes
    ----------
    cruise_speed_mps : float
        The cruise speed, m/s: the ground speed demanded along the guidance direction
        (``speed_reference`` ``ground``) or the airspeed flown (``air``).
    target_altitude_m : float or None
        Altitude to climb to and hold, m; None: no vertical demand (hold the flight-path angle at 0).
    altitude_gain_per_s : float
        k_h of the altitude-hold rate, 1/s.
    max_climb_rate_mps : float
        w_max, the largest demanded climb/sink rate, m/s (the altitude hold, and a climb-limited 3-D demand).
    max_flight_path_angle_rad : float
        gamma_max of a climb-limited vehicle (the fixed-wing) following a 3-D guidance, rad in (0, pi/2).
    gain_lambda : tuple of float or None
        Diagonal K_lambda (one per lambda component); None = the model's defaults.
    gain_u : tuple of float or None
        Diagonal K_u (one per control); None = the model's defaults.
    rate_limit : tuple of float or None
        K of eq. 17 per control (units of u per s); Q is clipped to +-K. None = the model's defaults.
    law : str
        ``stabilised`` (default) or ``paper`` (eq. 15 exactly), see the module docstring.
    wind_compensation : bool
        Aim the air-relative velocity through the wind triangle (True) or ignore the wind (False, paper).
    min_air_speed_mps, max_air_speed_mps : float or None
        Airspeed range of the air demand with wind compensation, m/s. None: from the model and the
        cruise speed, ``max(0.75 cruise, 1.375 stall)`` and ``1.5 max(cruise, min)``.
    speed_reference : str
        ``ground`` (default, the paper's ``v_des = cruise x guidance``: the airspeed changes so that the
        ground speed is the cruise speed) or ``air`` (with wind compensation: fly the cruise AIRSPEED
        and let the wind triangle give the ground speed along the guidance, the Zermelo kinematics the
        planner times its pass times with; the time-optimal and the ``optimal`` breakaway plans assume it).
    """

    cruise_speed_mps: float = 15.0
    target_altitude_m: float | None = 50.0
    altitude_gain_per_s: float = 0.3
    max_climb_rate_mps: float = 2.5
    max_flight_path_angle_rad: float = 0.26
    gain_lambda: tuple[float, ...] | None = None
    gain_u: tuple[float, ...] | None = None
    rate_limit: tuple[float, ...] | None = None
    law: str = "stabilised"
    wind_compensation: bool = True
    min_air_speed_mps: float | None = None
    max_air_speed_mps: float | None = None
    speed_reference: str = "ground"

    def __post_init__(self) -> None:
        for name in ("cruise_speed_mps", "altitude_gain_per_s", "max_climb_rate_mps", "min_air_speed_mps",
                     "max_air_speed_mps"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not (np.isfinite(self.max_flight_path_angle_rad) and 0 < self.max_flight_path_angle_rad < np.pi / 2):
            raise ValueError(f"max_flight_path_angle_rad must be in (0, pi/2), got {self.max_flight_path_angle_rad}")
        lo, hi = self.min_air_speed_mps, self.max_air_speed_mps
        if lo is not None and hi is not None and not hi > lo:
            raise ValueError(f"max_air_speed_mps {self.max_air_speed_mps} must exceed min_air_speed_mps "
                             f"{self.min_air_speed_mps}")
        if self.target_altitude_m is not None and not np.isfinite(self.target_altitude_m):
            raise ValueError(f"target_altitude_m must be finite or None, got {self.target_altitude_m}")
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {self.law!r}")
        if self.speed_reference not in SPEED_REFERENCES:
            raise ValueError(f"speed_reference must be one of {SPEED_REFERENCES}, got {self.speed_reference!r}")
        _positive_vector("gain_lambda", self.gain_lambda, 3)
        for name in ("gain_u", "rate_limit"):
            value = getattr(self, name)
            if value is not None:
                _positive_vector(name, value, len(value))


@dataclass(frozen=True)
class ControlStep:
    """One controller step: the new bounded controls and what produced them.

    Attributes
    ----------
    u : ndarray
        u_{k+1}, inside [u-, u+].
    u_dot : ndarray
        Effective rate (u_{k+1} - u_k) / h = Q~ + chi.
    q : ndarray
        Q~, the rate-limited eq. 15 term.
    barrier : ndarray
        chi_k, eq. 17 as applied (zero away from the bounds).
    v_des : ndarray (3,)
        Desired ground velocity, m/s.
    air_demand : ndarray (3,)
        Air-relative velocity the law aims G(lambda) at, m/s.
    """

    u: np.ndarray
    u_dot: np.ndarray
    q: np.ndarray
    barrier: np.ndarray
    v_des: np.ndarray
    air_demand: np.ndarray


def desired_velocity(direction: np.ndarray, position: np.ndarray, config: ControllerConfig,
                     fallback_heading_rad: float = 0.0, *, climb_limited: bool = True) -> np.ndarray:
    """v_des (3,) from a 2-D guidance direction (x-y, plus the altitude hold) or a 3-D one (x, y, z).

    2 components: cruise x the direction in x-y, plus the altitude-hold rate. 3 components: cruise x the
    3-D direction, its flight-path angle clipped to +-``max_flight_path_angle_rad`` and its vertical rate to
    +-``max_climb_rate_mps`` when ``climb_limited`` (the fixed-wing), the direction as it is when not (the
    spherical model). Where the guidance vanishes (target, obstacle interior) the vehicle keeps its heading,
    level (3-D) or on the altitude hold (2-D); a 3-D direction straight up or down keeps the heading too.
    """
    raw = np.asarray(direction, float).reshape(-1)
    c = config
    if raw.size >= 3:
        d3 = raw[:3]
        n3 = float(np.linalg.norm(d3))
        if n3 <= 1e-9:
            return c.cruise_speed_mps * np.array([np.cos(fallback_heading_rad), np.sin(fallback_heading_rad), 0.0])
        d3 = d3 / n3
        h = float(np.hypot(d3[0], d3[1]))
        unit = d3[:2] / h if h > 1e-9 else np.array([np.cos(fallback_heading_rad), np.sin(fallback_heading_rad)])
        if not climb_limited:
            return c.cruise_speed_mps * (d3 if h > 1e-9 else np.array([0.0, 0.0, np.sign(d3[2])]))
        limit = c.max_flight_path_angle_rad
        gamma = float(np.clip(np.arctan2(d3[2], h), -limit, limit))
        vz = float(np.clip(c.cruise_speed_mps * np.sin(gamma), -c.max_climb_rate_mps, c.max_climb_rate_mps))
        vh = float(np.sqrt(max(c.cruise_speed_mps ** 2 - vz * vz, 0.0)))
        return np.array([vh * unit[0], vh * unit[1], vz])
    d = raw[:2]
    n = float(np.hypot(d[0], d[1]))
    d = d / n if n > 1e-9 else np.array([np.cos(fallback_heading_rad), np.sin(fallback_heading_rad)])
    if c.target_altitude_m is None:
        vz = 0.0
    else:
        vz = float(np.clip(c.altitude_gain_per_s * (c.target_altitude_m - position[2]),
                           -c.max_climb_rate_mps, c.max_climb_rate_mps))
    return np.array([c.cruise_speed_mps * d[0], c.cruise_speed_mps * d[1], vz])


def air_demand(v_des: np.ndarray, wind: np.ndarray, config: ControllerConfig) -> np.ndarray:
    """Air-relative velocity whose sum with the wind moves along v_des's horizontal direction.

    The wind triangle: horizontal air speed A = clip(|v_des_h - w_h|, min, max) (``speed_reference``
    ``air``: A = clip(cruise, min, max), the cruise airspeed whatever the wind); the ground
    speed g along the unit track d solves |g d - w_h| = A, g = w.d + sqrt(A^2 - |w x d|^2). If the
    cross wind exceeds A the track cannot be held and the demand points straight into the
    cross wind component (crab at 90 degrees). Vertical: ``v_des_z - w_z``.
    """
    if not config.wind_compensation:
        return np.asarray(v_des, float).copy()
    vh, w = np.asarray(v_des, float)[:2], np.asarray(wind, float)
    speed = float(np.hypot(vh[0], vh[1]))
    d = vh / speed if speed > 1e-9 else np.array([1.0, 0.0])
    raw = vh - w[:2]
    lo = 0.75 * config.cruise_speed_mps if config.min_air_speed_mps is None else config.min_air_speed_mps
    hi = 1.5 * config.cruise_speed_mps if config.max_air_speed_mps is None else config.max_air_speed_mps
    wanted = config.cruise_speed_mps if config.speed_reference == "air" else float(np.hypot(raw[0], raw[1]))
    air = float(np.clip(wanted, lo, hi))
    along = float(w[0] * d[0] + w[1] * d[1])
    cross = w[:2] - along * d
    cross2 = float(cross @ cross)
    if cross2 < air * air:
        g = along + np.sqrt(air * air - cross2)
        a_h = g * d - w[:2]
    else:
        a_h = -cross / np.sqrt(cross2) * air
    return np.array([a_h[0], a_h[1], float(v_des[2] - w[2])])


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


class HyperStateController:
    """Eq. 15-18 for one vehicle model; :meth:`step` advances u by one control period."""

    def __init__(self, model: VehicleModel | FixedWingModel | SphericalModel, config: ControllerConfig | None = None):
        self.model = model
        self.config = config or ControllerConfig()
        m = len(model.control_names)
        c = self.config
        if c.min_air_speed_mps is None or c.max_air_speed_mps is None:
            stall = model.stall_speed_mps or 0.0
            lo = max(0.75 * c.cruise_speed_mps, 1.375 * stall) if c.min_air_speed_mps is None else c.min_air_speed_mps
            hi = 1.5 * max(c.cruise_speed_mps, lo) if c.max_air_speed_mps is None else c.max_air_speed_mps
            if not hi > lo:
                raise ValueError(f"air speed range [{lo}, {hi}] m/s is empty for cruise {c.cruise_speed_mps} m/s")
            self.config = c = replace(c, min_air_speed_mps=lo, max_air_speed_mps=hi)
        self.gain_lambda = np.asarray(c.gain_lambda if c.gain_lambda is not None else model.default_gain_lambda, float)
        self.gain_u = np.asarray(c.gain_u if c.gain_u is not None else model.default_gain_u, float)
        self.rate_limit = np.asarray(c.rate_limit if c.rate_limit is not None else model.default_rate_limit, float)
        for name in ("gain_u", "rate_limit"):
            if getattr(self, name).shape != (m,):
                raise ValueError(f"{name} needs {m} entries for controls {model.control_names}, "
                                 f"got {getattr(self, name).tolist()}")

    def lambda_demand(self, lam: np.ndarray, u: np.ndarray, demand: np.ndarray) -> np.ndarray:
        """F*, the lambda-rate the law asks for (``K_lambda J_lambda^T (v_des - G)`` or its stabilised form)."""
        jl = self.model.J_lambda(lam)
        if self.config.law == "paper":
            return self.gain_lambda * (jl.T @ (demand - self.model.G(lam)))
        lam_des = self.model.lambda_from_air_velocity(demand)
        err = lam_des - lam
        k = self.model.heading_index
        err[k] = _wrap(err[k])
        metric = np.sum(jl * jl, axis=0)  # diag(J^T J): columns are orthogonal
        limit = self.model.lambda_rate_limit(lam)
        # asking for more than the airframe can give would let a saturated channel (a reversal's
        # heading rate) dominate the least-squares balance of eq. 15 and starve the others
        return np.clip(self.gain_lambda * metric * err, -limit, limit)

    def step(self, position: np.ndarray, lam: np.ndarray, u: np.ndarray, direction: np.ndarray,
             wind: np.ndarray, dt_s: float) -> ControlStep:
        """One step of eq. 15-18: u_{k+1} from u_k (bounded exactly, see the module docstring).

        Parameters
        ----------
        position : ndarray (3,)
            X, m.
        lam : ndarray (3,)
            lambda (air-relative), as the model defines it.
        u : ndarray (m,)
            u_k, inside the bounds.
        direction : ndarray (2,) or (3,)
            Guidance unit vector at X (zero at the target / inside obstacles): x-y (2-D guidance, the altitude
            hold gives the vertical demand) or x, y, z (3-D guidance, climb-limited for the fixed-wing).
        wind : ndarray (3,)
            Wind at X the law compensates (the forecast), m/s; ignored when compensation is off.
        dt_s : float
            h, s.
        """
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        lam = np.asarray(lam, float)
        u = np.asarray(u, float)
        model = self.model
        ground_heading = float(lam[model.heading_index])
        v_des = desired_velocity(direction, position, self.config, ground_heading,
                                 climb_limited=isinstance(model, FixedWingModel))
        demand = air_demand(v_des, wind, self.config)
        f_star = self.lambda_demand(lam, u, demand)
        q = self.gain_u * (model.J_u(lam, u).T @ (f_star - model.F(lam, u)))
        q = np.clip(np.nan_to_num(q, nan=0.0), -self.rate_limit, self.rate_limit)
        u_next = np.clip(u + dt_s * q, model.lower, model.upper)
        u_dot = (u_next - u) / dt_s
        return ControlStep(u=u_next, u_dot=u_dot, q=q, barrier=u_dot - q, v_des=v_des, air_demand=demand)


def lambda_from_odometry(model: VehicleModel | FixedWingModel | SphericalModel, odom: VehicleOdometry,
                         wind: np.ndarray) -> np.ndarray:
    """Lambda (air-relative) from odometry and the wind estimate at the vehicle.

    The air velocity is ``X-dot - Psi`` (eq. 4). nav_msgs/Odometry carries no airspeed, so with a
    forecast wind that differs from the truth this estimate is off by the forecast error; the
    fixed-wing's heading is taken from the attitude (yaw = psi exactly) and only the along-heading
    part of the air velocity is used, which removes the cross-heading part of that error. If
    ``odom.airspeed_mps`` is known it sets v.
    """
    air = np.asarray(odom.velocity, float) - np.asarray(wind, float)
    if isinstance(model, FixedWingModel):
        psi = odom.yaw_rad
        along = float(air[0] * np.cos(psi) + air[1] * np.sin(psi))
        v = float(np.hypot(along, air[2])) if odom.airspeed_mps is None else float(odom.airspeed_mps)
        gamma = float(np.arctan2(air[2], along)) if odom.airspeed_mps is None else float(
            np.arcsin(np.clip(air[2] / max(v, 1e-9), -1.0, 1.0)))
        return np.array([v, gamma, psi])
    lam = model.lambda_from_air_velocity(air)
    if odom.airspeed_mps is not None:
        lam[0] = odom.airspeed_mps
    return lam


def loiter_controls(model: VehicleModel | FixedWingModel | SphericalModel, airspeed_mps: float,
                    bank_rad: float) -> np.ndarray:
    """The failsafe loiter: level, constant bank inside the bounds, trim thrust (an offboard-loss circle).

    For the fixed-wing, the level-turn trim at ``airspeed_mps`` and ``bank_rad`` (clipped into the
    bank bounds); for the spherical model, its level trim with a constant azimuth rate ``bank_rad`` per s
    through u6. The result lies inside the control bounds.
    """
    if isinstance(model, FixedWingModel):
        bank = float(np.clip(bank_rad, model.lower[2] * 0.95, model.upper[2] * 0.95))
        return np.clip(model.trim(airspeed_mps, bank).u, model.lower, model.upper)
    u = model.trim(airspeed_mps).u
    if isinstance(model, SphericalModel):
        u[5] = u[5] + float(bank_rad)
    return np.clip(u, model.lower, model.upper)
