"""The forecast in time: an ordered sequence of drift templates and the windows in which each holds.

This is the ONE place that says which template holds when (paper sec. IV, eq. 12). Every consumer
(planner, breakaway stitching, controller, simulator, mission report, ``hpf-plan``) asks a
:class:`Forecast` instead of keeping its own copy of the rule.

The rule
--------
Template i holds in its window ``[T_i, T_{i+1})``; the last one holds for ever after its stamp.
**Before the first stamp the first template holds** (it is the forecast's best estimate of the
present: a forecast whose first field is stamped a few seconds after the vehicle starts must not
mean "no wind" until then). A template without a stamp (``valid_from_s`` None) holds from the start
of the mission: it sorts before every stamped one, and at most one may be unstamped. Two templates
with the same stamp are an error in the constructor; :meth:`Forecast.with_template` replaces the one
with the same stamp, as a new message with the same stamp does on the wire (DESIGN.md 5.1).

Wind/drift vectors are the velocity of the air (or water) mass, the direction it moves TOWARD, m/s,
ENU, frame ``map``.

Flight times
------------
:meth:`Forecast.flight_times` times a polyline flown from a start time at a cruise airspeed: each leg
in the template that holds when the leg is STARTED (the vehicle crabs so its ground track is the leg,
Zermelo ground speed ``g = w.e + sqrt(va^2 - |w x e|^2)``). A leg that cannot be flown (crosswind
above the airspeed, or ``g <= 0``) takes infinite time, the same rule as ``hpf_planner.metrics``.
No rclpy here.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterator, Sequence

import numpy as np

from .grid import GridSpec
from .template import DriftTemplate

__all__ = ["Forecast", "stamp_of", "zermelo_ground_speed"]


def stamp_of(template: DriftTemplate) -> float:
    """T_i of a template: its ``valid_from_s``, -inf for an unstamped one (holds from the start)."""
    return -math.inf if template.valid_from_s is None else float(template.valid_from_s)


def zermelo_ground_speed(direction: np.ndarray, wind: np.ndarray, airspeed_mps: float) -> np.ndarray:
    """Ground speed (n,) along unit ``direction`` (n, d) through ``wind`` (n, d); -inf where impassable."""
    d = np.asarray(direction, dtype=np.float64)
    w = np.asarray(wind, dtype=np.float64)
    along = np.sum(w * d, axis=1)
    cross = w - along[:, None] * d
    disc = float(airspeed_mps) ** 2 - np.sum(cross * cross, axis=1)
    gs = along + np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0.0) & (gs > 0.0), gs, -np.inf)


class Forecast:
    """Drift templates in time order with their validity windows (module docstring: the rule).

    Parameters
    ----------
    templates : sequence of DriftTemplate
        In any order; sorted by stamp here. ``ValueError`` for two with the same stamp, or for more
        than one unstamped template.

    A Forecast is immutable: :meth:`with_template` and :meth:`on_grid` return new ones.
    """

    __slots__ = ("_templates", "_starts", "_grids")

    def __init__(self, templates: Sequence[DriftTemplate] = ()) -> None:
        ordered = sorted(templates, key=stamp_of)
        starts = [stamp_of(t) for t in ordered]
        for a, b in zip(starts, starts[1:]):
            if a == b:
                what = "unstamped (valid from the start)" if math.isinf(a) else f"valid from {a} s"
                raise ValueError(f"two drift templates are {what}; a forecast needs one per stamp")
        self._templates: tuple[DriftTemplate, ...] = tuple(ordered)
        self._starts: tuple[float, ...] = tuple(starts)
        self._grids: dict[GridSpec, Forecast] = {}

    # ------------------------------------------------------------------ the sequence
    @property
    def templates(self) -> tuple[DriftTemplate, ...]:
        """Templates in time order."""
        return self._templates

    @property
    def starts(self) -> np.ndarray:
        """(n,) T_i in time order (-inf for an unstamped first template)."""
        return np.array(self._starts, dtype=np.float64)

    @property
    def bounds(self) -> np.ndarray:
        """(n + 1,) window bounds: ``[T_0, T_1, ..., T_{n-1}, inf]``."""
        return np.append(self.starts, math.inf)

    def __len__(self) -> int:
        return len(self._templates)

    def __iter__(self) -> Iterator[DriftTemplate]:
        return iter(self._templates)

    def __getitem__(self, k: int) -> DriftTemplate:
        return self._templates[k]

    def __bool__(self) -> bool:
        return bool(self._templates)

    def __repr__(self) -> str:
        return f"Forecast({len(self)} templates, T = {list(self._starts)})"

    def window(self, k: int) -> tuple[float, float]:
        """``(T_k, T_{k+1})`` (inf for the last) of template k."""
        if not 0 <= k < len(self):
            raise IndexError(f"template {k} of a {len(self)}-template forecast")
        end = self._starts[k + 1] if k + 1 < len(self) else math.inf
        return self._starts[k], end

    def index_at(self, t: float) -> int:
        """The template that holds at time t (0 before the first stamp); ``ValueError`` when empty."""
        if not self._templates:
            raise ValueError("the forecast has no templates")
        return max(bisect.bisect_right(self._starts, float(t)) - 1, 0)

    def indices_at(self, times: np.ndarray) -> np.ndarray:
        """:meth:`index_at` for an array of times."""
        if not self._templates:
            raise ValueError("the forecast has no templates")
        return np.maximum(np.searchsorted(self.starts, np.asarray(times, dtype=np.float64), side="right") - 1, 0)

    def template_at(self, t: float) -> DriftTemplate:
        """The template that holds at time t."""
        return self._templates[self.index_at(t)]

    def next_change_after(self, t: float) -> float:
        """The first stamp strictly after t (inf if none): when the wind next changes."""
        k = bisect.bisect_right(self._starts, float(t))
        return self._starts[k] if k < len(self._starts) else math.inf

    # ------------------------------------------------------------------ changes
    def with_template(self, template: DriftTemplate) -> Forecast:
        """A new forecast with ``template`` added, replacing the one with the same stamp."""
        s = stamp_of(template)
        return Forecast([*(t for t in self._templates if stamp_of(t) != s), template])

    def keep_latest(self, count: int) -> Forecast:
        """The ``count`` latest templates (the depth of a latched topic)."""
        return self if len(self) <= count else Forecast(self._templates[len(self) - count:])

    def on_grid(self, grid: GridSpec, *, rtol: float = 1e-5) -> Forecast:
        """Every template on ``grid``, done once per grid (cached).

        A template that already lies on ``grid`` up to float32 rounding (templates decoded from the
        wire) is relabelled, anything else resampled bilinearly (``DriftTemplate.on_grid``: cells
        outside its extent get zero drift, with a warning).
        """
        cached = self._grids.get(grid)
        if cached is None:
            cached = Forecast([_snap(t, grid, rtol) for t in self._templates])
            cached._grids[grid] = cached
            self._grids[grid] = cached
        return cached

    # ------------------------------------------------------------------ sampling
    def sample(self, points: np.ndarray, times: float | np.ndarray) -> np.ndarray:
        """Drift (n, ndim) at world points (n, ndim), each at its time (or all at one time).

        Bilinear in space, zero outside a template's extent; the template that holds at the time.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if not self._templates:
            raise ValueError("the forecast has no templates")
        tt = np.broadcast_to(np.asarray(times, dtype=np.float64), (pts.shape[0],))
        idx = self.indices_at(tt)
        out = np.zeros((pts.shape[0], self._templates[0].grid.ndim))
        for k in np.unique(idx):
            sel = idx == k
            out[sel] = self._templates[int(k)].sample(pts[sel])
        return out

    def leg_times(self, points: np.ndarray, airspeed_mps: float) -> np.ndarray:
        """(n_templates, n - 1) time of each leg of the polyline in each template (inf = impassable)."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if not (math.isfinite(airspeed_mps) and airspeed_mps > 0):
            raise ValueError(f"airspeed_mps must be > 0, got {airspeed_mps!r}")
        step = np.diff(pts, axis=0)
        ds = np.linalg.norm(step, axis=1)
        unit = step / np.maximum(ds, 1e-12)[:, None]
        mid = 0.5 * (pts[1:] + pts[:-1])
        out = np.empty((len(self), ds.size))
        for k, tpl in enumerate(self._templates):
            wind = tpl.sample(mid[:, : tpl.grid.ndim]) if ds.size else np.zeros((0, tpl.grid.ndim))
            if wind.shape[1] != unit.shape[1]:
                w = np.zeros_like(unit)
                m = min(w.shape[1], wind.shape[1])
                w[:, :m] = wind[:, :m]
                wind = w
            gs = zermelo_ground_speed(unit, wind, airspeed_mps)
            with np.errstate(divide="ignore"):
                out[k] = np.where(ds > 0, ds / np.where(gs > 0, gs, 1.0), 0.0)
            out[k] = np.where((ds > 0) & ~(gs > 0), math.inf, out[k])
        return out

    def flight_times(self, points: np.ndarray, start_time_s: float, airspeed_mps: float) -> np.ndarray:
        """(n,) pass time at each point of a polyline flown from ``start_time_s`` without stopping.

        Each leg is flown in the template that holds when it is started (module docstring); an
        impassable leg makes every later pass time inf.
        """
        return self.fly(points, start_time_s, airspeed_mps, hold_impassable=False)[0]

    def fly(
        self, points: np.ndarray, start_time_s: float, airspeed_mps: float, *, hold_impassable: bool = True
    ) -> tuple[np.ndarray, float]:
        """Pass times (n,) along a polyline flown from ``start_time_s``, and the time held on the way.

        Like :meth:`flight_times`; with ``hold_impassable`` a leg that cannot be flown when it is reached
        (a gale above the airspeed) is held at its start until the first later window in which it can
        be flown (inf if none), and that hold is returned.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        n = pts.shape[0]
        out = np.full(n, float(start_time_s))
        if n < 2:
            return out, 0.0
        if not self._templates:
            raise ValueError("the forecast has no templates")
        legs = self.leg_times(pts, airspeed_mps)
        bounds = self.bounds
        held = 0.0
        i, t = 0, float(start_time_s)
        while i < n - 1 and math.isfinite(t):
            k = self.index_at(t)
            if hold_impassable and not math.isfinite(legs[k, i]):
                later = [j for j in range(k + 1, len(self)) if math.isfinite(legs[j, i])]
                if not later:
                    break
                held += bounds[later[0]] - t
                t = float(bounds[later[0]])  # the pass time at point i stays its arrival; it departs at t
                continue
            cum = t + np.cumsum(legs[k, i:])
            # legs started before the window ends are flown in template k; the first one started at or
            # after the end is flown in the next template
            started = np.concatenate([[t], cum[:-1]])
            inside = int(np.searchsorted(started, bounds[k + 1], side="left"))
            inside = max(inside, 1)  # at least one leg (the current one starts inside the window)
            if hold_impassable:
                bad = np.flatnonzero(~np.isfinite(legs[k, i: i + inside]))
                if bad.size:
                    inside = max(int(bad[0]), 0)
                    if inside == 0:
                        continue  # the current leg: held above
            out[i + 1: i + 1 + inside] = cum[:inside]
            i += inside
            t = float(out[i])
        if i < n - 1:
            out[i + 1:] = math.inf
        return out, held


def _snap(template: DriftTemplate, grid: GridSpec, rtol: float) -> DriftTemplate:
    tg = template.grid
    if tg == grid:
        return template
    if tg.shape == grid.shape:
        res = min(grid.spacing_m)
        close_origin = np.allclose(tg.origin, grid.origin, rtol=0.0, atol=rtol * max(res, 1.0) * 10)
        close_spacing = np.allclose(tg.spacing_m, grid.spacing_m, rtol=rtol, atol=0.0)
        if close_origin and close_spacing:
            return DriftTemplate(grid, template.components, template.valid_from_s, template.name)
    return template.on_grid(grid)
