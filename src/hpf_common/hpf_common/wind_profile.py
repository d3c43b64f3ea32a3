"""Wind that changes with height: 3-D drift templates from a 2-D field and a profile, or from stacked layers.

Drift vector = velocity of the air mass, the direction it moves TOWARD, m/s, ENU (u east, v north, w up).
Every function returns a 3-D :class:`~hpf_common.template.DriftTemplate` (components ``(u, v, w)`` on a
``(nz, ny, nx)`` grid).

Vertical profiles (``z`` = height above the profile's reference, see ``height_reference``):

- log law (neutral surface layer): ``u(z) = u_ref ln(z / z0) / ln(z_ref / z0)`` for ``z > z0``, 0 below;
- power law: ``u(z) = u_ref (z / z_ref)^alpha`` for ``z > 0``, 0 below (alpha ~ 1/7 over open land,
  0.1 over water, 0.25-0.4 over cities).

Both scale the horizontal wind (u, v) and keep its direction; ``top_m`` (optional) holds the factor constant
above that height (the top of the boundary layer, where the wind stops growing).

``height_reference``: ``"terrain"`` (default for profiles) measures ``z`` from the local ground of each column
(``ground_m``, e.g. :attr:`hpf_common.workspace.VoxelMap.ground_m`): the surface layer follows the terrain, so
over a ridge the wind at a given altitude is weaker than over the valley. ``"datum"`` measures it from a fixed
height ``datum_m`` (e.g. sea level or the grid floor), as pressure-level forecasts are. Cells at or below the
ground get zero wind either way.

Layers (:func:`layered_drift`): per-level 2-D fields (u, v[, w]) at given heights, e.g. an ERA5 export on
pressure levels converted to geopotential heights (:func:`geopotential_height_m`, or :func:`isa_height_m` from
the pressure alone), interpolated LINEARLY in height between levels; above the top level the top level holds;
below the lowest level the lowest holds, or, with ``below=profile``, decays to the ground along that profile's
shape anchored at the lowest level (``u(z) = u_1 f(z) / f(z_1)``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .grid import GridSpec
from .template import DriftTemplate

__all__ = [
    "PROFILE_KINDS",
    "HEIGHT_REFERENCES",
    "WindProfile",
    "profile_drift",
    "layered_drift",
    "orographic_w",
    "geopotential_height_m",
    "isa_height_m",
    "omega_to_w_mps",
    "STANDARD_GRAVITY",
]

PROFILE_KINDS = ("log", "power")
HEIGHT_REFERENCES = ("terrain", "datum")

#: Standard gravity (WMO), m/s^2: geopotential height = geopotential / STANDARD_GRAVITY.
STANDARD_GRAVITY = 9.80665
#: Specific gas constant of dry air, J/(kg K).
_R_DRY = 287.05287
#: ICAO standard atmosphere: sea-level pressure (hPa), temperature (K), lapse rate (K/m), tropopause (m).
_ISA_P0_HPA = 1013.25
_ISA_T0_K = 288.15
_ISA_LAPSE = 0.0065
_ISA_TROPOPAUSE_M = 11000.0


@dataclass(frozen=True)
class WindProfile:
    """A vertical wind profile ``u(z) = u_ref f(z)`` (log or power law; module docstring).

    Parameters
    ----------
    kind : str
        ``"log"`` or ``"power"``.
    reference_height_m : float
        z_ref, the height of the given (reference) wind, m above the reference (> 0; 10 m for a u10 field).
    roughness_length_m : float
        z0 of the log law, m (0 < z0 < z_ref): ~0.0002 water, 0.03 open land, 0.1 crops, 1 city centres.
    exponent : float
        alpha of the power law (0 <= alpha <= 1).
    height_reference : str
        ``"terrain"`` (z above the local ground) or ``"datum"`` (z above ``datum_m``).
    datum_m : float
        The datum for ``height_reference="datum"``, m.
    top_m : float or None
        Above this height (same reference) the factor is held constant; None = no cap.
    """

    kind: str = "power"
    reference_height_m: float = 10.0
    roughness_length_m: float = 0.03
    exponent: float = 1.0 / 7.0
    height_reference: str = "terrain"
    datum_m: float = 0.0
    top_m: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in PROFILE_KINDS:
            raise ValueError(f"kind must be one of {PROFILE_KINDS}, got {self.kind!r}")
        if self.height_reference not in HEIGHT_REFERENCES:
            raise ValueError(f"height_reference must be one of {HEIGHT_REFERENCES}, got {self.height_reference!r}")
        _check("reference_height_m", self.reference_height_m, low=0.0)
        _check("datum_m", self.datum_m)
        _check("exponent", self.exponent, low=0.0, high=1.0, closed=True)
        _check("roughness_length_m", self.roughness_length_m, low=0.0)
        if self.kind == "log" and not self.roughness_length_m < self.reference_height_m:
            raise ValueError(f"roughness_length_m {self.roughness_length_m!r} must be below reference_height_m"
                             f" {self.reference_height_m!r}")
        if self.top_m is not None:
            _check("top_m", self.top_m, low=0.0)

    def factor(self, height_m: np.ndarray) -> np.ndarray:
        """``f(z) = u(z) / u_ref`` at heights ``z`` above the reference (0 at and below the ground / z0)."""
        z = np.asarray(height_m, dtype=np.float64)
        if self.top_m is not None:
            z = np.minimum(z, float(self.top_m))
        if self.kind == "log":
            z0 = float(self.roughness_length_m)
            ok = z > z0
            ratio = np.log(np.where(ok, z, z0 * math.e) / z0) / math.log(float(self.reference_height_m) / z0)
            return np.where(ok, ratio, 0.0)
        ok = z > 0
        return np.where(ok, np.where(ok, z, 1.0) / float(self.reference_height_m), 0.0) ** float(self.exponent) * ok


def profile_drift(
    horizontal: DriftTemplate,
    grid: GridSpec,
    profile: WindProfile,
    *,
    ground_m: np.ndarray | None = None,
    orographic_decay_m: float | None = None,
) -> DriftTemplate:
    """A 2-D wind at the profile's reference height, extended over a 3-D grid by the profile.

    ``u(x, y, z) = u_2d(x, y) f(z_above)``, the same for v; w = 0, or the orographic lift of
    :func:`orographic_w` when ``orographic_decay_m`` is given (needs ``ground_m``).

    Parameters
    ----------
    horizontal : DriftTemplate
        2-D (u, v), resampled bilinearly onto the grid's columns (zero outside its extent, with a warning).
    grid : GridSpec
        The 3-D planning grid ``(nz, ny, nx)``.
    profile : WindProfile
        The vertical profile.
    ground_m : ndarray, optional
        ``(ny, nx)`` ground height of every column, m above datum; needed for ``height_reference="terrain"``.
    orographic_decay_m : float, optional
        e-folding height of the orographic lift, m (> 0).

    Raises
    ------
    ValueError
        A 3-D ``horizontal``, a 2-D ``grid``, a missing or mis-shaped ``ground_m``.
    """
    if not isinstance(horizontal, DriftTemplate) or horizontal.grid.ndim != 2:
        raise ValueError("horizontal must be a 2-D DriftTemplate")
    if not isinstance(profile, WindProfile):
        raise ValueError(f"profile must be a WindProfile, got {type(profile).__name__}")
    flat = _columns(grid)
    ground = _ground(grid, ground_m, profile.height_reference == "terrain" or orographic_decay_m is not None)
    uv = horizontal.on_grid(flat).components
    z_above = _height_above(grid, profile, ground)
    f = profile.factor(z_above)
    comps = np.zeros((3, *grid.shape))
    comps[0] = uv[0][None] * f
    comps[1] = uv[1][None] * f
    if orographic_decay_m is not None:
        assert ground is not None
        comps[2] = orographic_w(grid, comps[0], comps[1], ground, decay_m=orographic_decay_m)
    return DriftTemplate(grid, comps, horizontal.valid_from_s, f"{horizontal.name}+{profile.kind}-profile")


def layered_drift(
    layers: Sequence[tuple[float, np.ndarray, np.ndarray] | tuple[float, np.ndarray, np.ndarray, np.ndarray]],
    layer_grid: GridSpec,
    grid: GridSpec,
    *,
    height_reference: str,
    datum_m: float = 0.0,
    ground_m: np.ndarray | None = None,
    below: WindProfile | None = None,
    valid_from_s: float | None = None,
    name: str = "layers",
) -> DriftTemplate:
    """A 3-D drift from per-level 2-D fields, linear in height between the levels (module docstring).

    Parameters
    ----------
    layers : sequence of (height_m, u, v) or (height_m, u, v, w)
        Level heights (any order, all different) and their ``layer_grid.shape`` fields, m/s.
    layer_grid : GridSpec
        The 2-D grid of the layers' fields.
    grid : GridSpec
        The 3-D planning grid; every layer is resampled bilinearly onto its columns.
    height_reference : str
        ``"datum"`` (level heights and grid z above ``datum_m``: pressure levels) or ``"terrain"`` (above the local
        ground ``ground_m``: height-above-ground levels).
    datum_m : float
        Datum of ``height_reference="datum"``, m.
    ground_m : ndarray, optional
        ``(ny, nx)`` ground of the planning grid's columns, m above datum (needed for ``"terrain"``; with
        ``"datum"`` cells below it get zero wind).
    below : WindProfile, optional
        Shape of the wind below the lowest level (its reference height is not used); None = hold the lowest.
    valid_from_s, name
        Passed to the template.

    Raises
    ------
    ValueError
        Fewer than 1 layer, equal or non-finite heights, shapes that do not match ``layer_grid``, non-finite
        values, an unknown ``height_reference``.
    """
    if height_reference not in HEIGHT_REFERENCES:
        raise ValueError(f"height_reference must be one of {HEIGHT_REFERENCES}, got {height_reference!r}")
    if layer_grid.ndim != 2:
        raise ValueError(f"layer_grid must be 2-D, got shape {layer_grid.shape}")
    if len(layers) < 1:
        raise ValueError("layered_drift needs at least one layer")
    heights, stacks = [], []
    flat = _columns(grid)
    for k, layer in enumerate(layers):
        if len(layer) not in (3, 4):
            raise ValueError(f"layer {k} must be (height_m, u, v) or (height_m, u, v, w), got {len(layer)} items")
        h = float(layer[0])
        if not math.isfinite(h):
            raise ValueError(f"layer {k}: height {layer[0]!r} is not finite")
        arrays = [np.asarray(a, dtype=np.float64) for a in layer[1:]]
        for cname, a in zip("uvw", arrays):
            if a.shape != layer_grid.shape:
                raise ValueError(f"layer {k} (height {h} m): {cname} has shape {a.shape}, layer_grid is"
                                 f" {layer_grid.shape}")
        w = arrays[2] if len(arrays) == 3 else np.zeros(layer_grid.shape)
        try:
            tpl = DriftTemplate.from_uv(layer_grid, arrays[0], arrays[1], name=f"{name}@{h:g}m")
            wt = DriftTemplate.from_uv(layer_grid, w, np.zeros_like(w), name=f"{name}@{h:g}m (w)")
        except ValueError as exc:
            raise ValueError(f"layer {k} (height {h} m): {exc}") from None
        uv = tpl.on_grid(flat).components
        stacks.append(np.stack([uv[0], uv[1], wt.on_grid(flat).components[0]]))
        heights.append(h)
    order = np.argsort(heights)
    hs = np.asarray(heights)[order]
    if np.any(np.diff(hs) <= 0):
        dup = float(hs[1:][np.diff(hs) <= 0][0])
        raise ValueError(f"layer heights must all differ, {dup} m appears twice")
    values = np.stack([stacks[i] for i in order], axis=1)  # (3, L, ny, nx)
    ref = WindProfile(height_reference=height_reference, datum_m=datum_m)
    ground = _ground(grid, ground_m, height_reference == "terrain")
    z = _height_above(grid, ref, ground)  # (nz, ny, nx)
    n_levels = hs.size
    upper = np.clip(np.searchsorted(hs, z, side="right"), 1, max(n_levels - 1, 1))
    lower = upper - 1
    if n_levels == 1:
        t = np.zeros(z.shape)
        upper = lower
    else:
        t = np.clip((z - hs[lower]) / (hs[upper] - hs[lower]), 0.0, 1.0)
    comps = np.empty((3, *grid.shape))
    for c in range(3):
        lo = np.take_along_axis(values[c], lower, axis=0)
        hi = np.take_along_axis(values[c], upper, axis=0)
        comps[c] = lo + t * (hi - lo)
    if below is not None:
        scale = np.where(z < hs[0], below.factor(z) / max(float(below.factor(np.asarray(hs[0]))), 1e-300), 1.0)
        comps *= scale[None]
    comps[:, _below_ground(grid, z, ground)] = 0.0
    return DriftTemplate(grid, comps, valid_from_s, name)


def orographic_w(grid: GridSpec, u: np.ndarray, v: np.ndarray, ground_m: np.ndarray, *, decay_m: float) -> np.ndarray:
    """Kinematic orographic lift ``w = (u dh/dx + v dh/dy) exp(-z_agl / decay_m)`` on a 3-D grid.

    At the ground the flow is tangent to the surface (w = U . grad h); the lift decays with the height above the
    ground with e-folding height ``decay_m``. A kinematic approximation, not a mass-conserving flow model.
    ``grad h`` by central differences (one-sided at the map edge). Zero at and below the ground.
    """
    _check("decay_m", decay_m, low=0.0)
    ground = np.asarray(ground_m, dtype=np.float64)
    if ground.shape != grid.shape[1:]:
        raise ValueError(f"ground_m shape {ground.shape} does not match the grid's columns {grid.shape[1:]}")
    dhdy, dhdx = (np.asarray(np.gradient(ground, grid.spacing_m[1 - ax], axis=ax)) if ground.shape[ax] > 1
                  else np.zeros_like(ground) for ax in (0, 1))
    z_agl = grid.axis_centres()[2][:, None, None] - ground[None]
    w = (np.asarray(u) * dhdx[None] + np.asarray(v) * dhdy[None]) * np.exp(-np.maximum(z_agl, 0.0) / float(decay_m))
    return np.where(z_agl > 0, w, 0.0)


def geopotential_height_m(geopotential_m2s2: np.ndarray) -> np.ndarray:
    """Geopotential height (m above mean sea level) of ERA5's geopotential ``z`` (m^2/s^2): ``z / g0``."""
    return np.asarray(geopotential_m2s2, dtype=np.float64) / STANDARD_GRAVITY


def isa_height_m(pressure_hpa: np.ndarray) -> np.ndarray:
    """Pressure altitude of the ICAO standard atmosphere, m, for pressures down to the tropopause and above.

    ``h = T0/L (1 - (p/p0)^(R L / g0))`` below 11 km, isothermal above; use the geopotential height of the
    forecast itself where it has one (the real atmosphere departs from ISA by up to a few hundred metres).
    """
    p = np.asarray(pressure_hpa, dtype=np.float64)
    if np.any(~np.isfinite(p)) or np.any(p <= 0):
        raise ValueError("pressure_hpa must be finite and > 0")
    expo = _R_DRY * _ISA_LAPSE / STANDARD_GRAVITY
    h = _ISA_T0_K / _ISA_LAPSE * (1.0 - (p / _ISA_P0_HPA) ** expo)
    t11 = _ISA_T0_K - _ISA_LAPSE * _ISA_TROPOPAUSE_M
    p11 = _ISA_P0_HPA * (t11 / _ISA_T0_K) ** (1.0 / expo)
    upper = _ISA_TROPOPAUSE_M + _R_DRY * t11 / STANDARD_GRAVITY * np.log(p11 / np.where(p < p11, p, p11))
    return np.where(p < p11, upper, h)


def omega_to_w_mps(omega_pa_s: np.ndarray, pressure_hpa: np.ndarray, temperature_k: np.ndarray) -> np.ndarray:
    """Vertical wind (m/s, up) from the pressure velocity omega (Pa/s, ERA5 ``w``): ``w = -omega / (rho g0)``.

    ``rho = p / (R_d T)`` (dry air; the hydrostatic approximation, good to a few per cent).
    """
    p_pa = 100.0 * np.asarray(pressure_hpa, dtype=np.float64)
    rho = p_pa / (_R_DRY * np.asarray(temperature_k, dtype=np.float64))
    return -np.asarray(omega_pa_s, dtype=np.float64) / (rho * STANDARD_GRAVITY)


# ---------------------------------------------------------------------------------------------- helpers
def _check(name: str, value: object, *, low: float | None = None, high: float | None = None,
           closed: bool = False) -> None:
    """Raise ValueError naming ``name`` unless ``value`` is a finite real (> low, <= high; >= low if ``closed``)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer) \
            or not math.isfinite(float(value)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    v = float(value)
    if low is not None and (v < low if closed else v <= low):
        raise ValueError(f"{name} must be {'>=' if closed else '>'} {low}, got {value!r}")
    if high is not None and v > high:
        raise ValueError(f"{name} must be <= {high}, got {value!r}")


def _columns(grid: GridSpec) -> GridSpec:
    """The horizontal (2-D) grid of a 3-D grid's columns."""
    if not isinstance(grid, GridSpec) or grid.ndim != 3:
        raise ValueError(f"grid must be a 3-D GridSpec, got {grid!r}")
    return GridSpec(grid.origin[:2], grid.spacing_m[:2], grid.shape[1:])


def _ground(grid: GridSpec, ground_m: np.ndarray | None, required: bool) -> np.ndarray | None:
    if ground_m is None:
        if required:
            raise ValueError("ground_m (the ground height of every column) is needed for heights above the terrain")
        return None
    ground = np.asarray(ground_m, dtype=np.float64)
    if ground.shape != grid.shape[1:]:
        raise ValueError(f"ground_m shape {ground.shape} does not match the grid's columns {grid.shape[1:]}")
    if not np.all(np.isfinite(ground)):
        raise ValueError("ground_m must be finite")
    return ground


def _height_above(grid: GridSpec, profile: WindProfile, ground: np.ndarray | None) -> np.ndarray:
    """Cell-centre heights above the profile's reference, ``grid.shape``."""
    zc = grid.axis_centres()[2][:, None, None]
    if profile.height_reference == "terrain":
        assert ground is not None
        return np.broadcast_to(zc - ground[None], grid.shape)
    out = np.broadcast_to(zc - float(profile.datum_m), grid.shape)
    if ground is not None:  # under the terrain: below zero, so that every profile gives 0 there
        out = np.where(zc > ground[None], out, -1.0)
    return out


def _below_ground(grid: GridSpec, z_above: np.ndarray, ground: np.ndarray | None) -> np.ndarray:
    """Cells whose centre is at or below the ground (no wind there)."""
    if ground is None:
        return np.zeros(grid.shape, dtype=bool)
    return grid.axis_centres()[2][:, None, None] <= ground[None]
