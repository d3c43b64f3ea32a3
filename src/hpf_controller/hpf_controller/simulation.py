"""Closed-loop simulation of a vehicle model in a drift field (ROS-free).

The plant is eq. 4/5 with the wind added to the kinematics, ``X-dot = G(lambda) + Psi(X, t)``,
``lambda-dot = F(lambda, u)``, integrated with classical RK4 at ``dt_s <= 10 ms`` while u is held
(zero-order hold, as a digital autopilot applies it). The wind is the drift template that holds at
the time (the :class:`hpf_common.timeline.Forecast` rule: templates switch at their
``valid_from_s``, the first holds before the first stamp), optionally perturbed by a seeded
forecast error so that the truth the vehicle flies in differs from the forecast the planner
and controller know. Events: entering an obstacle cell, leaving the workspace, ground contact,
stall (airspeed below the model's stall speed), each reported once when it begins. Over terrain (a
:class:`~hpf_common.workspace.VoxelMap`, ``terrain``): an occupied voxel of the ground (the occupied run at
the bottom of its column, or below the column's ground height) is ``ground``, any other occupied voxel
(an overhang, a floating obstacle) is ``obstacle``, a point outside the voxels' box is ``left_workspace``.

:func:`simulate_closed_loop` couples the plant with :class:`HyperStateController` (eq. 15-18)
and a guidance field and returns the record behind the paper's figures 18-20.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.interpolate import PointSampler
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import VoxelMap, Workspace

from .control_law import HyperStateController
from .models import FixedWingModel, SphericalModel, VehicleModel
from .state import VehicleOdometry, attitude_quaternion

__all__ = [
    "MAX_STEP_S",
    "Event",
    "ForecastError",
    "SimulationConfig",
    "SimulationResult",
    "Simulator",
    "WindModel",
    "ground_voxels",
    "path_deviation",
    "simulate_closed_loop",
]

_LOG = logging.getLogger(__name__)
#: Largest RK4 step, s.
MAX_STEP_S = 0.01
EVENT_KINDS = ("obstacle", "left_workspace", "ground", "stall")


@dataclass(frozen=True)
class ForecastError:
    """A seeded perturbation of the forecast wind: the truth the simulated vehicle flies in.

    Per template, one draw of a speed scale ``1 + N(0, speed_scale_sigma)``, a rotation
    ``N(0, direction_sigma_rad)`` and a bias ``N(0, bias_sigma_mps)`` per axis, plus a gust field of
    four plane waves (wavelength ``gust_wavelength_m``, rms ``gust_sigma_mps``) with random directions
    and phases. ``np.random.default_rng(seed)``: the same seed gives the same truth.

    Attributes
    ----------
    seed : int
        Random seed.
    speed_scale_sigma : float
        Relative speed error (dimensionless).
    direction_sigma_rad : float
        Direction error, rad.
    bias_sigma_mps : float
        Constant bias per horizontal axis, m/s.
    gust_sigma_mps : float
        Rms of the spatial gust field, m/s.
    gust_wavelength_m : float
        Its wavelength, m.
    """

    seed: int = 0
    speed_scale_sigma: float = 0.0
    direction_sigma_rad: float = 0.0
    bias_sigma_mps: float = 0.0
    gust_sigma_mps: float = 0.0
    gust_wavelength_m: float = 200.0

    def __post_init__(self) -> None:
        for name in ("speed_scale_sigma", "direction_sigma_rad", "bias_sigma_mps", "gust_sigma_mps"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (np.isfinite(self.gust_wavelength_m) and self.gust_wavelength_m > 0):
            raise ValueError(f"gust_wavelength_m must be > 0, got {self.gust_wavelength_m}")

    @property
    def enabled(self) -> bool:
        """Whether any perturbation is non-zero."""
        return any(getattr(self, n) > 0 for n in ("speed_scale_sigma", "direction_sigma_rad", "bias_sigma_mps",
                                                   "gust_sigma_mps"))


@dataclass(frozen=True)
class _Perturbation:
    scale: float
    rotation: np.ndarray
    bias: np.ndarray
    wave_vectors: np.ndarray
    amplitudes: np.ndarray
    phases: np.ndarray


class WindModel:
    """The drift templates in time order, as forecast and as truth (with :class:`ForecastError`).

    Wind is the velocity of the air mass (the direction it blows TOWARD), ENU, m/s. Which template
    holds when is the :class:`hpf_common.timeline.Forecast` rule, asked of the Forecast held
    inside (:attr:`timeline`): template i from its ``valid_from_s`` (None = from the start) until
    the next one's, the last for ever, and the FIRST template before the first stamp. Only a model
    without templates is calm. Points outside a template's grid get zero wind.
    """

    def __init__(self, templates: Sequence[DriftTemplate] | Forecast = (), error: ForecastError | None = None) -> None:
        self.error = error or ForecastError()
        if isinstance(templates, Forecast):
            forecast = templates
        else:
            forecast = Forecast()
            for t in templates:  # one by one: a later template replaces an earlier one with the same stamp
                forecast = forecast.with_template(t)
        self._forecast = Forecast()
        self._samplers: list[PointSampler] = []
        self._perturbations: list[_Perturbation] = []
        self._set(forecast)

    def add(self, template: DriftTemplate) -> None:
        """Insert a template; one with the same start time replaces the old one (DESIGN.md 5.1)."""
        self._set(self._forecast.with_template(template))

    def _set(self, forecast: Forecast) -> None:
        old = self._forecast  # alive until the samplers are rebuilt: its templates' ids stay theirs
        kept = {id(t): sampler for t, sampler in zip(old.templates, self._samplers)}
        self._forecast = forecast
        self._samplers = [kept[id(t)] if id(t) in kept else PointSampler(t.grid, t.components) for t in forecast]
        rng = np.random.default_rng(self.error.seed)
        e = self.error
        self._perturbations = []
        for _ in forecast:  # the same seed and template order give the same draws
            angle = rng.normal(0.0, e.direction_sigma_rad) if e.direction_sigma_rad > 0 else 0.0
            c, s = np.cos(angle), np.sin(angle)
            theta = rng.uniform(0, 2 * np.pi, 4)
            k = 2 * np.pi / e.gust_wavelength_m * np.stack([np.cos(theta), np.sin(theta)], axis=1)
            self._perturbations.append(_Perturbation(
                scale=1.0 + (rng.normal(0.0, e.speed_scale_sigma) if e.speed_scale_sigma > 0 else 0.0),
                rotation=np.array([[c, -s], [s, c]]),
                bias=rng.normal(0.0, e.bias_sigma_mps, 2) if e.bias_sigma_mps > 0 else np.zeros(2),
                wave_vectors=k,
                amplitudes=rng.normal(0.0, e.gust_sigma_mps / np.sqrt(2.0), (4, 2)),  # rms over 4 modes ~ sigma
                phases=rng.uniform(0, 2 * np.pi, 4),
            ))

    @property
    def timeline(self) -> Forecast:
        """The forecast in time (ordering, windows, which template holds when)."""
        return self._forecast

    @property
    def templates(self) -> tuple[DriftTemplate, ...]:
        """Templates in time order."""
        return self._forecast.templates

    def active_index(self, t: float) -> int | None:
        """Index of the template that holds at time t (:meth:`Forecast.index_at`), None without templates."""
        return self._forecast.index_at(t) if self._samplers else None  # one sampler per template

    def forecast(self, t: float, point: np.ndarray) -> np.ndarray:
        """Forecast wind (3,) at one point (x, y, z) and time t."""
        k = self.active_index(t)
        if k is None:
            return np.zeros(3)
        w = self._samplers[k](point)
        out = np.zeros(3)
        out[: w.size] = w
        return out

    def truth_xyz(self, t: float, x: float, y: float, z: float) -> tuple[float, float, float]:
        """:meth:`truth` as three Python floats (the RK4 loop's fast path)."""
        k = self.active_index(t)
        if k is None:
            return 0.0, 0.0, 0.0
        sampler = self._samplers[k]
        if sampler.ndim != 2 or self.error.enabled:
            w = self.truth(t, np.array([x, y, z]))
            return float(w[0]), float(w[1]), float(w[2])
        wx, wy = sampler.bilinear(x, y)[:2]
        return wx, wy, 0.0

    def truth(self, t: float, point: np.ndarray) -> np.ndarray:
        """The wind the vehicle flies in: the forecast perturbed by the seeded forecast error."""
        w = self.forecast(t, point)
        k = self.active_index(t)
        if k is None or not self.error.enabled:
            return w
        pert = self._perturbations[k]
        xy = np.asarray(point, float)[:2]
        gust = pert.amplitudes.T @ np.cos(pert.wave_vectors @ xy + pert.phases)
        w[:2] = pert.scale * (pert.rotation @ w[:2]) + pert.bias + gust
        return w


@dataclass(frozen=True)
class Event:
    """Something the simulator detected (reported once when it begins).

    Attributes
    ----------
    time_s : float
        When, s.
    kind : str
        ``obstacle``, ``left_workspace``, ``ground`` or ``stall``.
    position : tuple of float
        Where, m.
    detail : str
        Human-readable detail.
    """

    time_s: float
    kind: str
    position: tuple[float, float, float]
    detail: str


class Simulator:
    """The plant: RK4 on (X, lambda) with u held, wind from a :class:`WindModel`, event detection.

    Parameters
    ----------
    model : VehicleModel
        Eq. 5 or eq. 22.
    position, lam, u : ndarray
        Initial X (m), lambda and controls (clipped into the bounds).
    wind : WindModel, optional
        Truth wind source (``truth``); None = calm.
    workspace : Workspace, optional
        Obstacles (occupied cells) and the workspace extent (x-y).
    ground_altitude_m : float
        z of the ground, m.
    dt_s : float
        RK4 step, at most :data:`MAX_STEP_S`.
    terrain : VoxelMap, optional
        3-D obstacles and ground (``map_3d``): the events over terrain (module docstring); with it the 2-D
        ``workspace`` is not used for the events.
    """

    def __init__(self, model: VehicleModel | FixedWingModel | SphericalModel, position: np.ndarray,
                 lam: np.ndarray, u: np.ndarray, *, wind: WindModel | None = None,
                 workspace: Workspace | None = None, ground_altitude_m: float = 0.0, dt_s: float = MAX_STEP_S,
                 start_time_s: float = 0.0, terrain: VoxelMap | None = None) -> None:
        if not (np.isfinite(dt_s) and 0 < dt_s <= MAX_STEP_S):
            raise ValueError(f"dt_s must be in (0, {MAX_STEP_S}] s, got {dt_s}")
        self.model = model
        self.wind = wind or WindModel()
        self.workspace = workspace
        self._ground_voxels: np.ndarray | None = None
        self.terrain = terrain
        self.ground_altitude_m = float(ground_altitude_m)
        self.dt_s = float(dt_s)
        self.t = float(start_time_s)
        self.position = np.asarray(position, float).reshape(3).copy()
        self.lam = np.asarray(lam, float).reshape(3).copy()
        self.u = np.clip(np.asarray(u, float), model.lower, model.upper)
        self.u_dot = np.zeros_like(self.u)
        self._u_floats = tuple(float(c) for c in self.u)
        self.saturated_commands = 0
        self._active: set[str] = set()
        self.events: list[Event] = []
        if not (np.all(np.isfinite(self.position)) and np.all(np.isfinite(self.lam))):
            raise ValueError(f"initial state must be finite, got X={self.position}, lambda={self.lam}")
        self.check_events()

    @property
    def terrain(self) -> VoxelMap | None:
        """The 3-D map the events are checked against (None: the 2-D ``workspace`` and ``ground_altitude_m``)."""
        return self._terrain

    @terrain.setter
    def terrain(self, voxels: VoxelMap | None) -> None:
        self._terrain = voxels
        self._ground_voxels = None if voxels is None else ground_voxels(voxels)

    def set_controls(self, u: np.ndarray, u_dot: np.ndarray | None = None) -> None:
        """Hold u from now on; a command outside the bounds is saturated there (and counted)."""
        u = np.asarray(u, float)
        if u.shape != self.u.shape or not np.all(np.isfinite(u)):
            raise ValueError(f"controls must be {self.u.shape[0]} finite values, got {u}")
        clipped = np.clip(u, self.model.lower, self.model.upper)
        if np.any(clipped != u):
            self.saturated_commands += 1
        self.u = clipped
        self.u_dot = np.zeros_like(u) if u_dot is None else np.asarray(u_dot, float)

    def _derivative(self, t: float, s: Sequence[float]) -> tuple[float, ...]:
        gx, gy, gz, f1, f2, f3 = self.model.rates(s[3:], self._u_floats)
        wx, wy, wz = self.wind.truth_xyz(t, s[0], s[1], s[2])
        return gx + wx, gy + wy, gz + wz, f1, f2, f3

    def advance(self, duration_s: float) -> list[Event]:
        """Integrate for ``duration_s`` (RK4 steps of at most dt_s); returns the events that began."""
        before = len(self.events)
        remaining = float(duration_s)
        self._u_floats = tuple(float(c) for c in self.u)
        s = tuple(float(c) for c in (*self.position, *self.lam))
        f = self._derivative
        while remaining > 1e-12:
            h = min(self.dt_s, remaining)
            t = self.t
            k1 = f(t, s)
            k2 = f(t + h / 2, tuple(a + h / 2 * b for a, b in zip(s, k1)))
            k3 = f(t + h / 2, tuple(a + h / 2 * b for a, b in zip(s, k2)))
            k4 = f(t + h, tuple(a + h * b for a, b in zip(s, k3)))
            s = tuple(a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
            self.t += h
            remaining -= h
            self.position, self.lam = np.array(s[:3]), np.array(s[3:])
            self.check_events()
        return self.events[before:]

    @property
    def ground_velocity(self) -> np.ndarray:
        """X-dot = G(lambda) + Psi(X, t), m/s."""
        return self.model.G(self.lam) + self.wind.truth(self.t, self.position)

    def check_events(self) -> None:
        """Record events that begin now: obstacle, left_workspace, ground, stall."""
        now: dict[str, str] = {}
        p = self.position
        ws = self.workspace
        if self._terrain is not None:
            self._terrain_events(now)
        elif ws is not None:
            nd = ws.grid.ndim
            lo, hi = ws.grid.origin, ws.grid.upper
            if not all(lo[i] <= p[i] <= hi[i] for i in range(nd)):
                now["left_workspace"] = f"outside the workspace {ws.grid.origin}..{ws.grid.upper}"
            else:
                cell = tuple(min(int((p[i] - lo[i]) / ws.grid.spacing_m[i]), ws.grid.shape[nd - 1 - i] - 1)
                             for i in reversed(range(nd)))
                if bool(ws.occupied[cell]):
                    now["obstacle"] = f"entered occupied cell {cell}"
        if p[2] <= self.ground_altitude_m:
            now["ground"] = f"altitude {p[2]:.2f} m at or below the ground {self.ground_altitude_m:.2f} m"
        stall = self.model.stall_speed_mps
        if stall is not None and self.lam[0] < stall:
            now["stall"] = f"airspeed {self.lam[0]:.2f} m/s below the stall speed {stall:.2f} m/s"
        for kind, detail in now.items():
            if kind not in self._active:
                self.events.append(Event(self.t, kind, (float(p[0]), float(p[1]), float(p[2])), detail))
                _LOG.warning("t=%.2f s: %s: %s", self.t, kind, detail)
        self._active = set(now)

    def _terrain_events(self, now: dict[str, str]) -> None:
        """The events of the position over the 3-D map (module docstring), into ``now``."""
        vm, ground = self._terrain, self._ground_voxels
        assert vm is not None and ground is not None
        p, g = self.position, vm.grid
        lo, hi = g.origin, g.upper
        if not all(lo[i] <= p[i] <= hi[i] for i in range(3)):
            now["left_workspace"] = f"outside the 3-D map {g.origin}..{g.upper}"
            return
        cell = tuple(min(int((p[i] - lo[i]) / g.spacing_m[i]), g.shape[2 - i] - 1) for i in (2, 1, 0))
        if not bool(vm.occupied[cell]):
            return
        if bool(ground[cell]):
            now["ground"] = (f"entered ground voxel {cell} at {p[2]:.1f} m (terrain "
                             f"{float(vm.ground_m[cell[1], cell[2]]):.1f} m)")
        else:
            now["obstacle"] = f"entered occupied voxel {cell} above the ground"

    def odometry(self, stamp_s: float | None = None) -> VehicleOdometry:
        """The state as ``uav/odom`` reports it (attitude from the flight-path angles, rates approximate).

        Stamped ``stamp_s`` (default: the simulated time ``t``).
        """
        yaw, pitch, roll = self.model.attitude(self.lam, self.u)
        f = self.model.F(self.lam, self.u)
        q = attitude_quaternion(yaw, pitch, roll)
        # Body rates: the heading rate about the world vertical seen in the body frame, plus the
        # pitch and roll rates of the attitude angles (exact for small roll and pitch).
        c_r, s_r = np.cos(roll), np.sin(roll)
        yaw_rate = float(f[self.model.heading_index])
        pitch_rate = float(f[1]) if isinstance(self.model, FixedWingModel) else -float(f[1])
        roll_rate = float(self.u_dot[2]) if isinstance(self.model, FixedWingModel) else 0.0
        omega = np.array([roll_rate, -pitch_rate * c_r + yaw_rate * s_r, yaw_rate * c_r + pitch_rate * s_r])
        return VehicleOdometry(stamp_s=self.t if stamp_s is None else stamp_s, position=self.position.copy(),
                               velocity=self.ground_velocity,
                               orientation_xyzw=q, angular_velocity=omega, airspeed_mps=float(self.lam[0]))


def ground_voxels(voxels: VoxelMap) -> np.ndarray:
    """Boolean ``grid.shape``: the occupied voxels that are ground.

    The occupied run at the bottom of each column and any occupied voxel whose bottom lies below the column's ground
    height; the other occupied voxels are obstacles above the ground.
    """
    occ = np.asarray(voxels.occupied)
    run = np.logical_and.accumulate(occ, axis=0)
    g = voxels.grid
    bottoms = g.origin[2] + np.arange(g.shape[0])[:, None, None] * g.spacing_m[2]
    return occ & (run | (bottoms < np.asarray(voxels.ground_m)[None] - 1e-9))


@dataclass(frozen=True)
class SimulationConfig:
    """Options of :func:`simulate_closed_loop`.

    Attributes
    ----------
    dt_s : float
        RK4 step, s (<= 0.01).
    control_period_s : float
        Controller step h (eq. 18 integration), s; u is held in between.
    duration_s : float
        Give up after this much simulated time, s.
    goal_xy : tuple of float or None
        Target; the run ends ``reached`` within ``goal_radius_m`` of it (horizontally; a 3-D goal (x, y, z):
        in 3-D).
    goal_radius_m : float
        m.
    ground_altitude_m : float
        m.
    stop_on_event : bool
        End the run at the first event (obstacle, left_workspace, ground, stall).
    controller_wind : str
        What wind the controller compensates: ``forecast`` (default), ``truth`` or ``none``.
    """

    dt_s: float = MAX_STEP_S
    control_period_s: float = 0.02
    duration_s: float = 600.0
    goal_xy: tuple[float, ...] | None = None
    goal_radius_m: float = 10.0
    ground_altitude_m: float = 0.0
    stop_on_event: bool = True
    controller_wind: str = "forecast"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt_s) and 0 < self.dt_s <= MAX_STEP_S):
            raise ValueError(f"dt_s must be in (0, {MAX_STEP_S}] s, got {self.dt_s}")
        if not (np.isfinite(self.control_period_s) and self.control_period_s >= self.dt_s * (1 - 1e-9)):
            raise ValueError(f"control_period_s must be >= dt_s {self.dt_s}, got {self.control_period_s}")
        for name in ("duration_s", "goal_radius_m"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)}")
        if self.controller_wind not in ("forecast", "truth", "none"):
            raise ValueError(f"controller_wind must be forecast, truth or none, got {self.controller_wind!r}")


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Record of a closed-loop run (one row per controller step, the initial state first).

    Attributes
    ----------
    status : str
        ``reached``, ``timeout`` or the kind of the first event that stopped the run.
    t : ndarray (n,)
        Time, s.
    X : ndarray (n, 3)
        Position, m.
    lam : ndarray (n, 3)
        lambda.
    u : ndarray (n, m)
        Controls (inside the bounds at every row).
    u_dot : ndarray (n, m)
        Their effective rates.
    wind : ndarray (n, 3)
        Truth wind at X, m/s.
    events : tuple of Event
        Everything detected.
    saturated_commands : int
        Commands the plant had to clip (zero for the hyper-state law).
    """

    status: str
    t: np.ndarray
    X: np.ndarray
    lam: np.ndarray
    u: np.ndarray
    u_dot: np.ndarray
    wind: np.ndarray
    events: tuple[Event, ...] = field(default=())
    saturated_commands: int = 0

    @property
    def reached(self) -> bool:
        """Whether the target was reached."""
        return self.status == "reached"

    @property
    def path_length_m(self) -> float:
        """Length of the flown path, m."""
        return float(np.sum(np.linalg.norm(np.diff(self.X, axis=0), axis=1)))


def path_deviation(flown: np.ndarray, reference: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Distance (m) from each flown point to the reference polyline (both (n, k) with the same k)."""
    p = np.asarray(flown, float)
    r = np.asarray(reference, float)
    if r.shape[0] < 2:
        return np.linalg.norm(p - r[:1], axis=1)
    a, b = r[:-1], r[1:]
    ab = b - a
    ab2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    out = np.empty(p.shape[0])
    for s in range(0, p.shape[0], chunk):  # chunks bound the (n, m) temporary
        q = p[s:s + chunk, None, :]
        tt = np.clip(np.sum((q - a) * ab, axis=2) / ab2, 0.0, 1.0)
        d = q - (a + tt[..., None] * ab)
        out[s:s + chunk] = np.sqrt(np.min(np.sum(d * d, axis=2), axis=1))
    return out


#: The grid of the stand-in templates that put a guidance sequence in time order (their wind is never sampled).
_STAMP_GRID = GridSpec((0.0, 0.0), (1.0, 1.0), (1, 1))


class _GuidanceSchedule:
    """Guidance fields in time: the policy of a field holds by the Forecast rule on the fields' stamps.

    One zero stand-in template per field, named by its position in ``fields``, so that
    :class:`Forecast` orders them and says which holds at t (the first before the first stamp)
    instead of a copy of the rule here. Two fields with the same stamp: ``ValueError``.
    """

    def __init__(self, fields: Sequence[GuidanceField]) -> None:
        try:
            self.forecast = Forecast([DriftTemplate.zeros(_STAMP_GRID, valid_from_s=f.valid_from_s, name=str(k))
                                      for k, f in enumerate(fields)])
        except ValueError:
            stamps = [f.valid_from_s for f in fields]
            raise ValueError(f"two guidance fields have the same stamp (valid_from_s {stamps}); one policy per stamp"
                             ) from None
        self.fields = [fields[int(t.name)] for t in self.forecast]

    def at(self, t: float) -> GuidanceField:
        """The field whose policy holds at time t."""
        return self.fields[self.forecast.index_at(t)]


def simulate_closed_loop(
    controller: HyperStateController,
    guidance: GuidanceField | Sequence[GuidanceField],
    start: Sequence[float],
    start_heading_rad: float,
    *,
    wind: WindModel | None = None,
    workspace: Workspace | None = None,
    config: SimulationConfig | None = None,
    initial_airspeed_mps: float | None = None,
    terrain: VoxelMap | None = None,
) -> SimulationResult:
    """Fly the guidance field with the hyper-state law (eq. 15-18) through the wind.

    ``guidance``: one field, or several, each active from its ``valid_from_s`` by the
    :class:`hpf_common.timeline.Forecast` rule (the first before the first stamp; one per stamp).
    Starts in level trim at ``initial_airspeed_mps`` (default: the air speed that gives the
    cruise ground speed along the start heading, else cruise) heading ``start_heading_rad``.
    Each controller step samples the guidance direction at X (bilinear, renormalised), steps u,
    holds it and integrates the plant with RK4.

    Returns
    -------
    SimulationResult
        The record; ``status`` says how it ended.
    """
    cfg = config or SimulationConfig()
    if isinstance(guidance, GuidanceField):
        guidance = [guidance]
    if not guidance:
        raise ValueError("guidance must hold at least one GuidanceField")
    schedule = _GuidanceSchedule(guidance)
    fields = schedule.fields
    model = controller.model
    wind = wind or WindModel()
    x0 = np.asarray(start, float).reshape(-1)
    if x0.shape == (2,):
        target = controller.config.target_altitude_m
        x0 = np.array([x0[0], x0[1], 0.0 if target is None else target])
    airspeed = initial_airspeed_mps or controller.config.cruise_speed_mps
    trim = model.trim(airspeed)
    lam0 = trim.lam.copy()
    lam0[model.heading_index] = start_heading_rad
    sim = Simulator(model, x0, lam0, trim.u, wind=wind, workspace=workspace, ground_altitude_m=cfg.ground_altitude_m,
                    dt_s=cfg.dt_s, terrain=terrain)
    h = cfg.control_period_s
    n_max = int(np.ceil(cfg.duration_s / h))
    rows_t, rows_x, rows_l, rows_u, rows_ud, rows_w = [], [], [], [], [], []

    def record() -> None:
        rows_t.append(sim.t)
        rows_x.append(sim.position.copy())
        rows_l.append(sim.lam.copy())
        rows_u.append(sim.u.copy())
        rows_ud.append(sim.u_dot.copy())
        rows_w.append(wind.truth(sim.t, sim.position))

    record()
    status = "timeout"
    goal = None if cfg.goal_xy is None else np.asarray(cfg.goal_xy, float)
    samplers = {id(f): PointSampler(f.grid, f.direction) for f in fields}
    for _ in range(n_max):
        field_now = schedule.at(sim.t)
        direction = samplers[id(field_now)](sim.position)  # == field.sample_direction, renormalised below
        norm = float(np.linalg.norm(direction))
        direction = direction / norm if norm > 1e-12 else np.zeros_like(direction)
        if cfg.controller_wind == "forecast":
            w = wind.forecast(sim.t, sim.position)
        elif cfg.controller_wind == "truth":
            w = wind.truth(sim.t, sim.position)
        else:
            w = np.zeros(3)
        step = controller.step(sim.position, sim.lam, sim.u, direction, w, h)
        sim.set_controls(step.u, step.u_dot)
        new_events = sim.advance(h)
        record()
        if new_events and cfg.stop_on_event:
            status = new_events[0].kind
            break
        if goal is not None and float(np.linalg.norm(sim.position[:goal.size] - goal)) <= cfg.goal_radius_m:
            status = "reached"
            break
    return SimulationResult(status=status, t=np.asarray(rows_t), X=np.asarray(rows_x), lam=np.asarray(rows_l),
                            u=np.asarray(rows_u), u_dot=np.asarray(rows_ud), wind=np.asarray(rows_w),
                            events=tuple(sim.events), saturated_commands=sim.saturated_commands)
