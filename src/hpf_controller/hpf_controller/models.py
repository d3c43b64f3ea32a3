"""Vehicle models in the form of eq. 4: X-dot = G(lambda) + Psi(X, t), lambda-dot = F(lambda, u).

ROS-free. Two models, each with the analytic Jacobians the hyper-state law needs
(eq. 16: ``J_lambda = dG/dlambda``, ``J_u = dF/du``):

- :class:`FixedWingModel`, eq. 5, the standard point-mass aircraft. lambda = (v, gamma, psi)
  = (true airspeed m/s, air-relative flight-path angle rad, air-relative heading rad, ENU
  from +x counter-clockwise); u = (thrust T N, angle of attack epsilon rad, bank sigma rad,
  right wing down positive). Corrections to the seed's eq. 5 (see docs/vehicle.md): the
  gamma-dot denominator is M*v (the seed prints M*v/sin(sigma)); gravity enters the force
  balance as the weight M*g (the seed writes g); the forces come from the controls:
  ``F_T = T cos(eps) - D`` along the air velocity and ``F_N = L + T sin(eps)`` normal to it, with
  ``L = q S C_L``, ``D = q S C_D``, ``q = rho v^2 / 2``, ``C_L = C_L0 + C_La eps``,
  ``C_D = C_D0 + k C_L^2``::

      x-dot = v cos(gamma) cos(psi) + Psi_x        v-dot     = F_T / M - g sin(gamma)
      y-dot = v cos(gamma) sin(psi) + Psi_y        gamma-dot = (F_N cos(sigma) - M g cos(gamma)) / (M v)
      z-dot = v sin(gamma)          + Psi_z        psi-dot   = -F_N sin(sigma) / (M v cos(gamma))

  The seed's eq. 5 measures psi clockwise (NED, from north); here psi is the ENU heading,
  counter-clockwise from +x (east), and sigma is the aviation bank, right wing down positive, so
  a positive bank turns the aircraft to the right: psi-dot carries a minus sign.

- :class:`SphericalModel`, eq. 22 with six redundant inputs, with the consistent spherical
  position rates (the seed prints cos(phi)cos(theta) and cos(theta) inconsistently):
  ``x-dot = v cos(phi) sin(theta)``, ``y-dot = v sin(phi) sin(theta)``, ``z-dot = v cos(theta)``;
  ``v-dot = u1 u4``, ``theta-dot = cos(u2) + u3^2 + u5``, ``phi-dot = cos(u2) sin(u4) + u6``.
  theta is the polar angle from +z (pi/2 = level), phi the ENU azimuth.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .state import FIXED_WING_CONTROLS, SPHERICAL_CONTROLS

__all__ = [
    "FixedWingModel",
    "FixedWingParams",
    "SphericalModel",
    "SphericalParams",
    "Trim",
    "VehicleModel",
    "make_model",
]

_LOG = logging.getLogger(__name__)
#: Standard gravity, m/s^2.
STANDARD_GRAVITY_MPS2 = 9.80665
#: ISA sea-level air density, kg/m^3.
SEA_LEVEL_DENSITY_KGPM3 = 1.225
_MIN_SPEED = 0.1  # m/s: floor on v in the 1/v terms, so a state at rest stays finite


@dataclass(frozen=True)
class Trim:
    """A steady state: ``F(lambda, u) = 0`` (level: gamma = 0; steady turn: psi-dot = const).

    Attributes
    ----------
    lam : ndarray
        lambda at trim.
    u : ndarray
        Controls at trim.
    within_bounds : bool
        Whether ``u`` lies inside the control bounds.
    residual : float
        max |F - F_target| at the returned point.
    """

    lam: np.ndarray
    u: np.ndarray
    within_bounds: bool
    residual: float


class VehicleModel(Protocol):
    """What the control law and the simulator need from a model (eq. 4, 16)."""

    control_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    stall_speed_mps: float | None
    default_gain_lambda: np.ndarray
    default_gain_u: np.ndarray
    default_rate_limit: np.ndarray
    heading_index: int

    def G(self, lam: np.ndarray) -> np.ndarray: ...  # noqa: D102, N802
    def F(self, lam: np.ndarray, u: np.ndarray) -> np.ndarray: ...  # noqa: D102, N802
    def J_lambda(self, lam: np.ndarray) -> np.ndarray: ...  # noqa: D102, N802
    def J_u(self, lam: np.ndarray, u: np.ndarray) -> np.ndarray: ...  # noqa: D102, N802
    def lambda_from_air_velocity(self, air_velocity: np.ndarray) -> np.ndarray: ...  # noqa: D102
    def lambda_rate_limit(self, lam: np.ndarray) -> np.ndarray: ...  # noqa: D102
    def rates(self, lam: Sequence[float], u: Sequence[float]) -> tuple[float, ...]: ...  # noqa: D102
    def attitude(self, lam: np.ndarray, u: np.ndarray) -> tuple[float, float, float]: ...  # noqa: D102
    def trim(self, airspeed_mps: float, bank_rad: float = 0.0) -> Trim: ...  # noqa: D102


def _check_bounds(lower: tuple[float, ...], upper: tuple[float, ...], names: tuple[str, ...]) -> None:
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    if lo.shape != (len(names),) or hi.shape != (len(names),):
        raise ValueError(f"bounds must have {len(names)} entries ({names}), got {lower} and {upper}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ValueError(f"bounds must be finite with lower < upper, got lower={lower} upper={upper}")


@dataclass(frozen=True)
class FixedWingParams:
    """Point-mass fixed-wing parameters (defaults: a ~2.5 kg, 1.8 m span foam UAV cruising at 15 m/s).

    Attributes
    ----------
    mass_kg : float
        M, kg.
    wing_area_m2 : float
        S, m^2.
    air_density_kgpm3 : float
        rho, kg/m^3.
    gravity_mps2 : float
        g, m/s^2.
    cl0 : float
        C_L0, lift coefficient at zero angle of attack.
    cl_alpha_per_rad : float
        C_La, lift slope, 1/rad.
    cd0 : float
        C_D0, zero-lift drag coefficient.
    induced_drag_k : float
        k in C_D = C_D0 + k C_L^2.
    thrust_bounds_n : tuple of float
        (T-, T+), N.
    alpha_bounds_rad : tuple of float
        (eps-, eps+), rad; eps+ is below the stall angle.
    bank_bounds_rad : tuple of float
        (sigma-, sigma+), rad.
    stall_speed_mps : float
        Minimum airspeed; the simulator reports a stall below it, m/s.
    cruise_airspeed_mps : float
        Nominal airspeed, m/s.
    """

    mass_kg: float = 2.5
    wing_area_m2: float = 0.55
    air_density_kgpm3: float = SEA_LEVEL_DENSITY_KGPM3
    gravity_mps2: float = STANDARD_GRAVITY_MPS2
    cl0: float = 0.1
    cl_alpha_per_rad: float = 5.0
    cd0: float = 0.03
    induced_drag_k: float = 0.05
    thrust_bounds_n: tuple[float, float] = (0.0, 15.0)
    alpha_bounds_rad: tuple[float, float] = (-0.15, 0.25)
    bank_bounds_rad: tuple[float, float] = (-0.7, 0.7)
    stall_speed_mps: float = 8.0
    cruise_airspeed_mps: float = 15.0

    def __post_init__(self) -> None:
        for name in ("mass_kg", "wing_area_m2", "air_density_kgpm3", "gravity_mps2", "cl_alpha_per_rad",
                     "stall_speed_mps", "cruise_airspeed_mps"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("cd0", "induced_drag_k"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not np.isfinite(self.cl0):
            raise ValueError(f"cl0 must be finite, got {self.cl0}")
        for name in ("thrust_bounds_n", "alpha_bounds_rad", "bank_bounds_rad"):
            b = tuple(float(x) for x in getattr(self, name))
            if len(b) != 2 or not (np.all(np.isfinite(b)) and b[0] < b[1]):
                raise ValueError(f"{name} must be (lower, upper) finite with lower < upper, got {getattr(self, name)}")
            object.__setattr__(self, name, b)
        if self.thrust_bounds_n[0] < 0:
            raise ValueError(f"thrust_bounds_n lower must be >= 0, got {self.thrust_bounds_n}")
        if not (-np.pi / 2 < self.bank_bounds_rad[0] and self.bank_bounds_rad[1] < np.pi / 2):
            raise ValueError(f"bank_bounds_rad must lie inside (-pi/2, pi/2), got {self.bank_bounds_rad}")
        if self.stall_speed_mps >= self.cruise_airspeed_mps:
            raise ValueError(f"stall_speed_mps {self.stall_speed_mps} must be below cruise {self.cruise_airspeed_mps}")


class FixedWingModel:
    """Eq. 5 (corrected, ENU heading), see the module docstring. Arrays: lam (3,), u (3,) = (T, eps, sigma)."""

    control_names = FIXED_WING_CONTROLS
    heading_index = 2

    def __init__(self, params: FixedWingParams | None = None) -> None:
        self.params = params or FixedWingParams()
        p = self.params
        self.lower = np.array([p.thrust_bounds_n[0], p.alpha_bounds_rad[0], p.bank_bounds_rad[0]])
        self.upper = np.array([p.thrust_bounds_n[1], p.alpha_bounds_rad[1], p.bank_bounds_rad[1]])
        self.stall_speed_mps: float | None = p.stall_speed_mps
        # Gains of eq. 15 (diagonal K_lambda, K_u) and rate limits K of eq. 17, tuned in test_closed_loop_*.
        self.default_gain_lambda = np.array([0.5, 0.004, 0.02])
        self.default_gain_u = np.array([40.0, 0.05, 20.0])
        self.default_rate_limit = np.array([20.0, 0.5, 2.0])

    # -- eq. 5 ---------------------------------------------------------------------------------------
    def G(self, lam: np.ndarray) -> np.ndarray:  # noqa: N802
        """Air-relative velocity (ENU, m/s) of eq. 5's first three rows."""
        v, gam, psi = lam
        return np.array([v * np.cos(gam) * np.cos(psi), v * np.cos(gam) * np.sin(psi), v * np.sin(gam)])

    def J_lambda(self, lam: np.ndarray) -> np.ndarray:  # noqa: N802
        """dG/dlambda (3 x 3), eq. 16; its columns are orthogonal with norms 1, v, v cos(gamma)."""
        v, gam, psi = lam
        cg, sg, cp, sp = np.cos(gam), np.sin(gam), np.cos(psi), np.sin(psi)
        return np.array([
            [cg * cp, -v * sg * cp, -v * cg * sp],
            [cg * sp, -v * sg * sp, v * cg * cp],
            [sg, v * cg, 0.0],
        ])

    def aero(self, v: float, alpha: float) -> tuple[float, float, float, float]:
        """(lift N, drag N, dL/dalpha, dD/dalpha) at airspeed v and angle of attack alpha."""
        p = self.params
        qs = 0.5 * p.air_density_kgpm3 * v * v * p.wing_area_m2
        cl = p.cl0 + p.cl_alpha_per_rad * alpha
        cd = p.cd0 + p.induced_drag_k * cl * cl
        return qs * cl, qs * cd, qs * p.cl_alpha_per_rad, qs * 2.0 * p.induced_drag_k * cl * p.cl_alpha_per_rad

    def F(self, lam: np.ndarray, u: np.ndarray) -> np.ndarray:  # noqa: N802
        """lambda-dot = (v-dot, gamma-dot, psi-dot) of eq. 5 (corrected)."""
        p = self.params
        v, gam, _ = lam
        thrust, alpha, bank = u
        lift, drag, _, _ = self.aero(v, alpha)
        normal = lift + thrust * np.sin(alpha)
        mv = p.mass_kg * max(v, _MIN_SPEED)
        return np.array([
            (thrust * np.cos(alpha) - drag) / p.mass_kg - p.gravity_mps2 * np.sin(gam),
            (normal * np.cos(bank) - p.mass_kg * p.gravity_mps2 * np.cos(gam)) / mv,
            -normal * np.sin(bank) / (mv * np.cos(gam)),
        ])

    def rates(self, lam: Sequence[float], u: Sequence[float]) -> tuple[float, ...]:
        """(G, F) as six Python floats: the same numbers as :meth:`G` and :meth:`F`, for the RK4 loop."""
        p = self.params
        v, gam, psi = lam
        thrust, alpha, bank = u
        qs = 0.5 * p.air_density_kgpm3 * v * v * p.wing_area_m2
        cl = p.cl0 + p.cl_alpha_per_rad * alpha
        drag = qs * (p.cd0 + p.induced_drag_k * cl * cl)
        normal = qs * cl + thrust * math.sin(alpha)
        mv = p.mass_kg * max(v, _MIN_SPEED)
        cg = math.cos(gam)
        return (v * cg * math.cos(psi), v * cg * math.sin(psi), v * math.sin(gam),
                (thrust * math.cos(alpha) - drag) / p.mass_kg - p.gravity_mps2 * math.sin(gam),
                (normal * math.cos(bank) - p.mass_kg * p.gravity_mps2 * cg) / mv,
                -normal * math.sin(bank) / (mv * cg))

    def J_u(self, lam: np.ndarray, u: np.ndarray) -> np.ndarray:  # noqa: N802
        """dF/du (3 x 3), eq. 16; columns thrust, angle of attack, bank."""
        p = self.params
        v, gam, _ = lam
        thrust, alpha, bank = u
        lift, _, dl, dd = self.aero(v, alpha)
        sa, ca, sb, cb = np.sin(alpha), np.cos(alpha), np.sin(bank), np.cos(bank)
        normal = lift + thrust * sa
        dn_da = dl + thrust * ca
        mv = p.mass_kg * max(v, _MIN_SPEED)
        mvc = mv * np.cos(gam)
        return np.array([
            [ca / p.mass_kg, (-thrust * sa - dd) / p.mass_kg, 0.0],
            [sa * cb / mv, dn_da * cb / mv, -normal * sb / mv],
            [-sa * sb / mvc, -dn_da * sb / mvc, -normal * cb / mvc],
        ])

    # -- conversions ---------------------------------------------------------------------------------
    def lambda_from_air_velocity(self, air_velocity: np.ndarray) -> np.ndarray:
        """(v, gamma, psi) from an air-relative velocity vector (inverse of G)."""
        a = np.asarray(air_velocity, float)
        h = float(np.hypot(a[0], a[1]))
        return np.array([float(np.linalg.norm(a)), float(np.arctan2(a[2], h)), float(np.arctan2(a[1], a[0]))])

    def lambda_rate_limit(self, lam: np.ndarray) -> np.ndarray:
        """Rates of (v, gamma, psi) the airframe can sustain near lam: g/4, 0.5 rad/s, g tan(0.95 sigma+) / v."""
        p = self.params
        v = max(float(lam[0]), p.stall_speed_mps)
        turn = p.gravity_mps2 * np.tan(0.95 * min(abs(p.bank_bounds_rad[0]), p.bank_bounds_rad[1])) / v
        return np.array([0.25 * p.gravity_mps2, 0.5, turn])

    def attitude(self, lam: np.ndarray, u: np.ndarray) -> tuple[float, float, float]:
        """(yaw, pitch_up, roll_right_down), rad: yaw = psi, pitch = gamma + eps, roll = sigma."""
        return float(lam[2]), float(lam[1] + u[1]), float(u[2])

    def trim(self, airspeed_mps: float, bank_rad: float = 0.0) -> Trim:
        """Level (gamma = 0) steady flight at ``airspeed_mps`` and bank ``bank_rad`` (a level turn if != 0).

        Solves ``T cos(eps) = D`` and ``(L + T sin(eps)) cos(sigma) = M g`` for (T, eps).

        Raises
        ------
        ValueError
            If no angle of attack inside ``alpha_bounds_rad`` (or a little beyond) balances the weight.
        """
        p = self.params
        v = float(airspeed_mps)
        if not (np.isfinite(v) and v > 0) or not np.isfinite(bank_rad) or abs(bank_rad) >= np.pi / 2:
            raise ValueError(f"trim needs airspeed > 0 and |bank| < pi/2, got {airspeed_mps}, {bank_rad}")
        weight = p.mass_kg * p.gravity_mps2

        def excess(alpha: float) -> float:
            lift, drag, _, _ = self.aero(v, alpha)
            thrust = drag / np.cos(alpha)
            return (lift + thrust * np.sin(alpha)) * np.cos(bank_rad) - weight

        lo, hi = p.alpha_bounds_rad[0] - 0.2, p.alpha_bounds_rad[1] + 0.2
        if excess(lo) * excess(hi) > 0:
            raise ValueError(f"no level trim at airspeed {v} m/s and bank {bank_rad} rad")
        from scipy.optimize import brentq  # here: scipy.optimize is a third of a node's start-up imports

        alpha = float(brentq(excess, lo, hi, xtol=1e-12))
        _, drag, _, _ = self.aero(v, alpha)
        u = np.array([drag / np.cos(alpha), alpha, float(bank_rad)])
        lam = np.array([v, 0.0, 0.0])
        f = self.F(lam, u)
        psi_dot = -weight * np.tan(bank_rad) / (p.mass_kg * v)
        residual = float(np.max(np.abs(f - np.array([0.0, 0.0, psi_dot]))))
        inside = bool(np.all(u >= self.lower) and np.all(u <= self.upper))
        return Trim(lam=lam, u=u, within_bounds=inside, residual=residual)


@dataclass(frozen=True)
class SphericalParams:
    """Bounds of the six inputs of eq. 22 (dimensionless in the paper; here u1 m/s^2 per unit u4, angles rad).

    Attributes
    ----------
    lower, upper : tuple of float
        (u1..u6) bounds.
    trim_u4 : float
        u4 at trim: kept non-zero so that v-dot = u1 u4 stays controllable through u1 (eq. 16's
        J_u row (u4, 0, 0, u1, 0, 0) vanishes at u1 = u4 = 0).
    cruise_speed_mps : float
        Nominal speed, m/s.
    """

    lower: tuple[float, ...] = (-3.0, 0.0, -1.0, -1.5, -3.0, -3.0)
    upper: tuple[float, ...] = (3.0, np.pi, 1.0, 1.5, 3.0, 3.0)
    trim_u4: float = 0.5
    cruise_speed_mps: float = 5.0
    names: tuple[str, ...] = field(default=SPHERICAL_CONTROLS)

    def __post_init__(self) -> None:
        _check_bounds(self.lower, self.upper, self.names)
        if not (self.lower[3] < self.trim_u4 < self.upper[3]) or self.trim_u4 == 0:
            raise ValueError(f"trim_u4 must be non-zero and inside the u4 bounds, got {self.trim_u4}")
        if not (np.isfinite(self.cruise_speed_mps) and self.cruise_speed_mps > 0):
            raise ValueError(f"cruise_speed_mps must be > 0, got {self.cruise_speed_mps}")


class SphericalModel:
    """Eq. 22 (corrected position rates). lam = (v, theta, phi), u = (u1..u6)."""

    control_names = SPHERICAL_CONTROLS
    heading_index = 2

    def __init__(self, params: SphericalParams | None = None) -> None:
        self.params = params or SphericalParams()
        self.lower = np.asarray(self.params.lower, float)
        self.upper = np.asarray(self.params.upper, float)
        self.stall_speed_mps: float | None = None
        self.default_gain_lambda = np.array([1.0, 0.2, 0.4])
        self.default_gain_u = np.full(6, 20.0)
        self.default_rate_limit = np.full(6, 10.0)

    def G(self, lam: np.ndarray) -> np.ndarray:  # noqa: N802
        """(v cos(phi) sin(theta), v sin(phi) sin(theta), v cos(theta))."""
        v, th, ph = lam
        return np.array([v * np.cos(ph) * np.sin(th), v * np.sin(ph) * np.sin(th), v * np.cos(th)])

    def J_lambda(self, lam: np.ndarray) -> np.ndarray:  # noqa: N802
        """dG/dlambda; orthogonal columns with norms 1, v, v sin(theta)."""
        v, th, ph = lam
        ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
        return np.array([
            [cp * st, v * cp * ct, -v * sp * st],
            [sp * st, v * sp * ct, v * cp * st],
            [ct, -v * st, 0.0],
        ])

    def F(self, lam: np.ndarray, u: np.ndarray) -> np.ndarray:  # noqa: N802
        """(u1 u4, cos(u2) + u3^2 + u5, cos(u2) sin(u4) + u6), eq. 22."""
        u1, u2, u3, u4, u5, u6 = u
        return np.array([u1 * u4, np.cos(u2) + u3 * u3 + u5, np.cos(u2) * np.sin(u4) + u6])

    def rates(self, lam: Sequence[float], u: Sequence[float]) -> tuple[float, ...]:
        """(G, F) as six Python floats, for the RK4 loop."""
        v, th, ph = lam
        u1, u2, u3, u4, u5, u6 = u
        st = math.sin(th)
        return (v * math.cos(ph) * st, v * math.sin(ph) * st, v * math.cos(th), u1 * u4,
                math.cos(u2) + u3 * u3 + u5, math.cos(u2) * math.sin(u4) + u6)

    def J_u(self, lam: np.ndarray, u: np.ndarray) -> np.ndarray:  # noqa: N802
        """dF/du (3 x 6)."""
        u1, u2, u3, u4, _, _ = u
        return np.array([
            [u4, 0.0, 0.0, u1, 0.0, 0.0],
            [0.0, -np.sin(u2), 2.0 * u3, 0.0, 1.0, 0.0],
            [0.0, -np.sin(u2) * np.sin(u4), 0.0, np.cos(u2) * np.cos(u4), 0.0, 1.0],
        ])

    def lambda_from_air_velocity(self, air_velocity: np.ndarray) -> np.ndarray:
        """(v, theta, phi) from a velocity vector."""
        a = np.asarray(air_velocity, float)
        h = float(np.hypot(a[0], a[1]))
        return np.array([float(np.linalg.norm(a)), float(np.arctan2(h, a[2])), float(np.arctan2(a[1], a[0]))])

    def lambda_rate_limit(self, lam: np.ndarray) -> np.ndarray:
        """Largest rates of (v, theta, phi) the bounded inputs reach (eq. 22 at the bounds)."""
        lo, hi = self.lower, self.upper
        u1, u3, u4 = max(abs(lo[0]), abs(hi[0])), max(abs(lo[2]), abs(hi[2])), max(abs(lo[3]), abs(hi[3]))
        return np.array([u1 * u4, 1.0 + u3 * u3 + max(abs(lo[4]), abs(hi[4])),
                         1.0 + max(abs(lo[5]), abs(hi[5]))])

    def attitude(self, lam: np.ndarray, u: np.ndarray) -> tuple[float, float, float]:
        """(yaw, pitch_up, roll) = (phi, pi/2 - theta, 0): the body x axis along the velocity."""
        return float(lam[2]), float(np.pi / 2 - lam[1]), 0.0

    def trim(self, airspeed_mps: float, bank_rad: float = 0.0) -> Trim:
        """Level straight motion (theta = pi/2): u = (0, pi/2, 0, trim_u4, 0, 0) gives F = 0 (bank unused)."""
        if not np.isfinite(airspeed_mps):
            raise ValueError(f"airspeed_mps must be finite, got {airspeed_mps}")
        u = np.array([0.0, np.pi / 2, 0.0, self.params.trim_u4, 0.0, 0.0])
        u[5] = -np.cos(u[1]) * np.sin(u[3])
        lam = np.array([float(airspeed_mps), np.pi / 2, 0.0])
        inside = bool(np.all(u >= self.lower) and np.all(u <= self.upper))
        return Trim(lam=lam, u=u, within_bounds=inside, residual=float(np.max(np.abs(self.F(lam, u)))))


def make_model(kind: str) -> FixedWingModel | SphericalModel:
    """A model with default parameters by name: ``fixed_wing`` or ``spherical``."""
    if kind == "fixed_wing":
        return FixedWingModel()
    if kind == "spherical":
        return SphericalModel()
    raise ValueError(f"model must be 'fixed_wing' or 'spherical', got {kind!r}")
