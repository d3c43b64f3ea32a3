"""Built-in drift field scenarios (the Psi of the paper, eq. 3 and sec. VI).

A scenario is named by a SPEC string, ``name[:key=value,key=value...]``, e.g.
``vortex:direction=ccw,strength=6`` or ``random:seed=7,scale=80``. Every scenario is
in metres and m/s, deterministic (seeded where random) and vectorised over the grid.
Defaults suit a 1 km workspace and a 15 m/s fixed-wing: winds up to about half the
airspeed (6 m/s).

Drift vector = velocity of the air (or water) mass, the direction it moves TOWARD,
m/s, ENU (x east, y north).

Scenarios (``SCENARIOS`` holds the options and their documentation):

- ``none``: zero drift.
- ``uniform``: a constant wind ``(u, v[, w])``.
- ``vortex``: a Rankine or Lamb-Oseen vortex, counter-clockwise or clockwise (paper
  figures 7 and 11), with its maximum tangential speed = ``strength``.
- ``double-gyre``: the time-dependent double gyre of Shadden, Lekien and Marsden (2005),
  "Definition and properties of Lagrangian coherent structures from finite-time
  Lyapunov exponents in two-dimensional aperiodic flows", Physica D 212, 271-304,
  with its domain [0, 2] x [0, 1] stretched onto the workspace and the velocity
  scaled so that its maximum speed = ``strength``.
- ``random``: a divergence-free random field (paper figure 12): white noise from
  ``np.random.default_rng(seed)``, smoothed by a Gaussian of standard deviation
  ``scale`` m, taken as a streamfunction.
- ``jet``: a straight band of uniform flow with smooth (raised-cosine) edges.

On a 3-D grid every scenario gives the same horizontal field at every level and
w = 0, except ``uniform`` which takes ``w``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate

__all__ = ["SCENARIOS", "ScenarioInfo", "make_scenario", "parse_spec", "scenario_help"]

_LOG = logging.getLogger(__name__)

#: Default wind speed of the built-in scenarios, m/s (about half a 15 m/s airspeed).
DEFAULT_STRENGTH_MPS = 6.0

#: Lamb-Oseen: the tangential speed ~ (1 - exp(-s^2)) / s, s = r / core_radius, peaks at
#: the root of 1 + 2 s^2 = exp(s^2).
_LAMB_OSEEN_PEAK_S = 1.1209064
_LAMB_OSEEN_PEAK = (1.0 - math.exp(-(_LAMB_OSEEN_PEAK_S**2))) / _LAMB_OSEEN_PEAK_S

#: Resolution of the fixed reference lattice on which the double gyre's peak speed is found,
#: so that its scaling does not depend on the planning grid.
_GYRE_REFERENCE_SHAPE = (201, 401)


@dataclass(frozen=True)
class ScenarioInfo:
    """Documentation of one built-in scenario.

    Parameters
    ----------
    summary : str
        One line: what the field is.
    options : Mapping[str, str]
        Option name -> its meaning, unit and default.
    """

    summary: str
    options: Mapping[str, str]


SCENARIOS: Mapping[str, ScenarioInfo] = MappingProxyType(
    {
        "none": ScenarioInfo("zero drift", MappingProxyType({})),
        "uniform": ScenarioInfo(
            "constant wind everywhere",
            MappingProxyType(
                {
                    "u": "eastward component, m/s (default 5)",
                    "v": "northward component, m/s (default 0)",
                    "w": "upward component on 3-D grids, m/s (default 0)",
                }
            ),
        ),
        "vortex": ScenarioInfo(
            "a Rankine or Lamb-Oseen vortex (paper fig. 7 ccw, fig. 11 cw)",
            MappingProxyType(
                {
                    "direction": "ccw (counter-clockwise, positive curl) or cw (default ccw)",
                    "strength": f"maximum tangential speed, m/s (default {DEFAULT_STRENGTH_MPS:g})",
                    "core_radius": "radius of the solid-body core, m (default 0.3 x the smaller workspace side)",
                    "cx": "centre x, m (default: grid centre)",
                    "cy": "centre y, m (default: grid centre)",
                    "model": "rankine (solid core, 1/r outside) or lamb-oseen (Gaussian core) (default rankine)",
                }
            ),
        ),
        "double-gyre": ScenarioInfo(
            "Shadden et al. (2005) double gyre, [0,2]x[0,1] stretched onto the workspace",
            MappingProxyType(
                {
                    "strength": f"maximum speed, m/s (default {DEFAULT_STRENGTH_MPS:g})",
                    "epsilon": "amplitude of the gyres' oscillation, dimensionless (default 0.25)",
                    "omega": "angular frequency of the oscillation, rad per time unit (default 2 pi / 10)",
                    "t": "time in the model's units (default 0)",
                }
            ),
        ),
        "random": ScenarioInfo(
            "divergence-free random field from a Gaussian-smoothed random streamfunction (paper fig. 12)",
            MappingProxyType(
                {
                    "seed": "integer seed of np.random.default_rng (default 0)",
                    "scale": "standard deviation of the smoothing Gaussian ~ correlation length, m (default 100)",
                    "strength": f"maximum (norm=max) or rms (norm=rms) speed, m/s (default {DEFAULT_STRENGTH_MPS:g})",
                    "norm": "max or rms: what strength sets (default max)",
                }
            ),
        ),
        "jet": ScenarioInfo(
            "a straight band of uniform flow with smooth edges",
            MappingProxyType(
                {
                    "u": f"eastward flow in the band, m/s (default {DEFAULT_STRENGTH_MPS:g})",
                    "v": "northward flow in the band, m/s (default 0)",
                    "width": "full width of the band (between the half-speed lines), m (default 0.3 x workspace side)",
                    "center": "offset of the band's centre line from the grid centre, to the LEFT of the flow, m"
                    " (default 0)",
                    "edge": "width of the smooth edge (raised cosine) on each side, m (default 0.25 x width)",
                }
            ),
        ),
    }
)


def scenario_help() -> str:
    """All scenarios and their options as text (for ``--help`` and docs)."""
    lines = []
    for name, info in SCENARIOS.items():
        lines.append(f"{name}: {info.summary}")
        for key, doc in info.options.items():
            lines.append(f"    {key}= {doc}")
    return "\n".join(lines)


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Split a scenario SPEC into its name and options.

    Parameters
    ----------
    spec : str
        ``name`` or ``name:key=value,key=value``; whitespace around names, keys and
        values is ignored, names are case-insensitive.

    Returns
    -------
    tuple of (str, dict of str to str)
        The scenario name and its raw option strings.

    Raises
    ------
    ValueError
        On an empty spec, a malformed ``key=value``, a repeated key, an unknown
        scenario or an option the scenario does not have.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"drift spec must be a non-empty string, got {spec!r}")
    name, _, rest = spec.partition(":")
    name = name.strip().lower()
    if name not in SCENARIOS:
        raise ValueError(f"unknown drift scenario {name!r} in spec {spec!r}; known: {', '.join(SCENARIOS)}")
    options: dict[str, str] = {}
    if rest.strip():
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            key, value = key.strip().lower(), value.strip()
            if not eq or not key or not value:
                raise ValueError(f"drift spec {spec!r}: option {item.strip()!r} is not key=value")
            if key in options:
                raise ValueError(f"drift spec {spec!r}: option {key!r} given twice")
            if key not in SCENARIOS[name].options:
                known = ", ".join(SCENARIOS[name].options) or "none"
                raise ValueError(f"drift spec {spec!r}: {name} has no option {key!r}; its options: {known}")
            options[key] = value
    return name, options


def make_scenario(spec: str, grid: GridSpec, *, valid_from_s: float | None = None) -> DriftTemplate:
    """Build the drift template of a built-in scenario on a grid.

    Parameters
    ----------
    spec : str
        Scenario SPEC, see :func:`parse_spec` and ``SCENARIOS``.
    grid : GridSpec
        Planning grid (2-D or 3-D); the workspace is its extent.
    valid_from_s : float, optional
        Validity start T_i of the template (paper sec. IV).

    Returns
    -------
    DriftTemplate
        The field Psi at the grid's cell centres, named ``spec``.

    Raises
    ------
    ValueError
        On a bad spec or an option value out of range (naming the option).
    """
    if not isinstance(grid, GridSpec):
        raise ValueError(f"grid must be a GridSpec, got {type(grid).__name__}")
    name, raw = parse_spec(spec)
    opts = _Options(spec, raw)
    if name == "uniform":
        comps = _uniform(grid, opts)
    else:
        flat = grid if grid.ndim == 2 else GridSpec(grid.origin[:2], grid.spacing_m[:2], grid.shape[1:])
        u, v = _BUILDERS_2D[name](flat, opts)
        comps = np.stack([u, v]) if grid.ndim == 2 else _extrude(u, v, grid.shape[0])
    opts.check_all_used()
    return DriftTemplate(grid, comps, valid_from_s, spec.strip())


class _Options:
    """Typed access to a spec's raw option strings, with range checks naming the option."""

    def __init__(self, spec: str, raw: dict[str, str]) -> None:
        self._spec = spec
        self._raw = raw
        self._used: set[str] = set()

    def number(self, key: str, default: float, *, minimum: float | None = None, positive: bool = False) -> float:
        self._used.add(key)
        if key not in self._raw:
            return float(default)
        text = self._raw[key]
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"drift spec {self._spec!r}: {key}={text!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"drift spec {self._spec!r}: {key}={text!r} must be finite")
        if positive and value <= 0:
            raise ValueError(f"drift spec {self._spec!r}: {key}={text!r} must be > 0")
        if minimum is not None and value < minimum:
            raise ValueError(f"drift spec {self._spec!r}: {key}={text!r} must be >= {minimum:g}")
        return value

    def integer(self, key: str, default: int) -> int:
        self._used.add(key)
        if key not in self._raw:
            return default
        text = self._raw[key]
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"drift spec {self._spec!r}: {key}={text!r} is not an integer") from None
        if value < 0:
            raise ValueError(f"drift spec {self._spec!r}: {key}={text!r} must be >= 0")
        return value

    def choice(self, key: str, default: str, allowed: tuple[str, ...]) -> str:
        self._used.add(key)
        value = self._raw.get(key, default).lower()
        if value not in allowed:
            raise ValueError(f"drift spec {self._spec!r}: {key}={value!r} must be one of {', '.join(allowed)}")
        return value

    def check_all_used(self) -> None:
        unused = set(self._raw) - self._used
        if unused:  # an option documented but not read by the builder: a bug here, not the user's
            raise ValueError(f"drift spec {self._spec!r}: options {sorted(unused)} do not apply")


def _extrude(u: np.ndarray, v: np.ndarray, nz: int) -> np.ndarray:
    comps = np.zeros((3, nz, *u.shape))
    comps[0] = u[None]
    comps[1] = v[None]
    return comps


def _uniform(grid: GridSpec, opts: _Options) -> np.ndarray:
    u = opts.number("u", 5.0)
    v = opts.number("v", 0.0)
    w = opts.number("w", 0.0)
    values = [u, v] + ([w] if grid.ndim == 3 else [])
    if grid.ndim == 2 and w != 0.0:
        raise ValueError(f"drift spec {opts._spec!r}: w={w:g} needs a 3-D grid")
    return np.stack([np.full(grid.shape, c) for c in values])


def _none(grid: GridSpec, opts: _Options) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(grid.shape), np.zeros(grid.shape)


def _centre(grid: GridSpec) -> tuple[float, float]:
    return (grid.origin[0] + 0.5 * grid.size_m[0], grid.origin[1] + 0.5 * grid.size_m[1])


def _vortex(grid: GridSpec, opts: _Options) -> tuple[np.ndarray, np.ndarray]:
    """Rankine: u_theta = S r/rc inside, S rc/r outside; Lamb-Oseen: S (1 - e^{-s^2})/s / peak, s = r/rc."""
    cx0, cy0 = _centre(grid)
    direction = opts.choice("direction", "ccw", ("ccw", "cw"))
    strength = opts.number("strength", DEFAULT_STRENGTH_MPS, minimum=0.0)
    core = opts.number("core_radius", 0.3 * min(grid.size_m), positive=True)
    cx = opts.number("cx", cx0)
    cy = opts.number("cy", cy0)
    model = opts.choice("model", "rankine", ("rankine", "lamb-oseen"))
    x, y = grid.cell_centres()
    dx, dy = x - cx, y - cy
    r = np.hypot(dx, dy)
    s = r / core
    if model == "rankine":
        speed = strength * np.where(s <= 1.0, s, 1.0 / np.maximum(s, 1.0))
    else:
        with np.errstate(invalid="ignore", divide="ignore"):
            profile = np.where(s > 1e-12, -np.expm1(-(s**2)) / np.where(s > 1e-12, s, 1.0), s)
        speed = strength * profile / _LAMB_OSEEN_PEAK
    sign = 1.0 if direction == "ccw" else -1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(r > 0, sign * speed / np.where(r > 0, r, 1.0), 0.0)
    return -dy * scale, dx * scale


def _gyre_velocity(xn: np.ndarray, yn: np.ndarray, a_scale: float, eps: float, omega: float, t: float, lx: float,
                   ly: float) -> tuple[np.ndarray, np.ndarray]:
    """Physical velocity of psi = sin(pi f(x', t)) sin(pi y'), x' = 2 (x - x0)/Lx, y' = (y - y0)/Ly.

    u = -d psi/dy, v = d psi/dx in physical coordinates, so the field stays divergence-free
    after the (anisotropic) stretch onto the workspace.
    """
    a_t = eps * math.sin(omega * t)
    b_t = 1.0 - 2.0 * a_t
    f = a_t * xn**2 + b_t * xn
    dfdx = 2.0 * a_t * xn + b_t
    u = -math.pi * np.sin(math.pi * f) * np.cos(math.pi * yn) / ly
    v = math.pi * np.cos(math.pi * f) * np.sin(math.pi * yn) * dfdx * (2.0 / lx)
    return a_scale * u, a_scale * v


def _double_gyre(grid: GridSpec, opts: _Options) -> tuple[np.ndarray, np.ndarray]:
    strength = opts.number("strength", DEFAULT_STRENGTH_MPS, minimum=0.0)
    eps = opts.number("epsilon", 0.25, minimum=0.0)
    omega = opts.number("omega", 2.0 * math.pi / 10.0)
    t = opts.number("t", 0.0)
    if eps >= 0.5:  # f(x', t) must map [0, 2] onto itself monotonically
        raise ValueError(f"drift spec {opts._spec!r}: epsilon={eps:g} must be < 0.5")
    lx, ly = grid.size_m[0], grid.size_m[1]
    ref_y, ref_x = np.meshgrid(
        np.linspace(0.0, 1.0, _GYRE_REFERENCE_SHAPE[0]), np.linspace(0.0, 2.0, _GYRE_REFERENCE_SHAPE[1]), indexing="ij"
    )
    ru, rv = _gyre_velocity(ref_x, ref_y, 1.0, eps, omega, t, lx, ly)
    peak = float(np.max(np.hypot(ru, rv)))
    x, y = grid.axis_centres()[:2]  # separable: the trigonometry per column and per row, broadcast (same values)
    xn = 2.0 * (x[None, :] - grid.origin[0]) / lx
    yn = (y[:, None] - grid.origin[1]) / ly
    return _gyre_velocity(xn, yn, strength / peak, eps, omega, t, lx, ly)


def _random(grid: GridSpec, opts: _Options) -> tuple[np.ndarray, np.ndarray]:
    """Velocity u = d psi/dy, v = -d psi/dx by central differences (np.gradient).

    The discrete divergence with the same central differences is zero to round-off,
    because the x and y difference operators act on different axes and commute.
    """
    seed = opts.integer("seed", 0)
    scale = opts.number("scale", 100.0, positive=True)
    strength = opts.number("strength", DEFAULT_STRENGTH_MPS, minimum=0.0)
    norm = opts.choice("norm", "max", ("max", "rms"))
    if grid.shape[0] < 2 or grid.shape[1] < 2:
        raise ValueError(f"random drift needs at least 2 x 2 cells, grid shape is {grid.shape}")
    dx, dy = grid.spacing_m[0], grid.spacing_m[1]
    noise = np.random.default_rng(seed).standard_normal(grid.shape)
    from scipy.ndimage import gaussian_filter  # here: only the random drift needs scipy.ndimage

    psi = gaussian_filter(noise, sigma=(scale / dy, scale / dx), mode="reflect", truncate=4.0)
    dpsi_dy, dpsi_dx = np.gradient(psi, dy, dx)
    u, v = dpsi_dy, -dpsi_dx
    speed = np.hypot(u, v)
    ref = float(speed.max()) if norm == "max" else float(np.sqrt(np.mean(speed**2)))
    if not ref > 0.0:  # only for a constant streamfunction (a 1-cell-wide smoothing of nothing)
        return np.zeros(grid.shape), np.zeros(grid.shape)
    return u * (strength / ref), v * (strength / ref)


def _jet(grid: GridSpec, opts: _Options) -> tuple[np.ndarray, np.ndarray]:
    """Speed profile: 1 for |d| <= w/2 - e/2, 0 for |d| >= w/2 + e/2, raised cosine between."""
    u0 = opts.number("u", DEFAULT_STRENGTH_MPS)
    v0 = opts.number("v", 0.0)
    width = opts.number("width", 0.3 * min(grid.size_m), positive=True)
    center = opts.number("center", 0.0)
    edge = opts.number("edge", 0.25 * width, minimum=0.0)
    if edge > width:
        raise ValueError(f"drift spec {opts._spec!r}: edge={edge:g} must be <= width={width:g}")
    speed0 = math.hypot(u0, v0)
    if speed0 == 0.0:
        raise ValueError(f"drift spec {opts._spec!r}: a jet needs a nonzero flow (u, v)")
    ex, ey = u0 / speed0, v0 / speed0
    cx, cy = _centre(grid)
    x, y = grid.cell_centres()
    d = np.abs((x - cx) * -ey + (y - cy) * ex - center)  # distance across the flow from the centre line
    lo, hi = 0.5 * width - 0.5 * edge, 0.5 * width + 0.5 * edge
    if edge > 0:
        ramp = 0.5 * (1.0 + np.cos(math.pi * np.clip((d - lo) / edge, 0.0, 1.0)))
    else:
        ramp = (d <= hi).astype(np.float64)
    return u0 * ramp, v0 * ramp


_BUILDERS_2D: Mapping[str, Callable[[GridSpec, _Options], tuple[np.ndarray, np.ndarray]]] = MappingProxyType(
    {"none": _none, "vortex": _vortex, "double-gyre": _double_gyre, "random": _random, "jet": _jet}
)
