"""3-D planning over terrain (issue 22): solve, guidance, path and metrics of one start and goal.

The 3-D counterpart of :func:`hpf_planner.planning.plan`: for one drift template the drift-aware harmonic
potential of eq. 10/11 on a voxel grid (``(nz, ny, nx)``, square horizontal cells, layers of any thickness: the
finite volumes use the per-axis spacing), the guidance ``-grad V`` (eq. 1) and the path integrated through it
(:func:`hpf_planner.navigation.integrate_path`: the 26-direction launch fan from the source cell, the obstacle
guard that never enters or cuts an occupied voxel). :class:`Plan3DResult` is what ``hpf-plan --dimensions 3``
writes (``plan.json``, ``plan.png``). No rclpy here; the voxels come from :mod:`drift_forecast.terrain`.

Several templates (paper section IV in 3-D): each template's policy is solved exactly as the one-template plan
solves its own (the same climb limit, envelope and margin: one function), its cost-to-go map U_i computed on the
flyable voxels, and the path stitched by :mod:`hpf_planner.breakaway` (the start policy, the breakaway points where
a later policy is cheaper or a window ends, the pass times flown through the forecast); ``Plan3DResult.multi`` is
the :class:`~hpf_planner.breakaway.MultiPlan` (as 2-D's ``PlanResult.multi``). Cubic voxels only (the cost-to-go
maps' semi-Lagrangian step has one cell size); the ``optimal`` breakaway mode is 2-D only.

``max_flight_path_angle_rad`` plans for a fixed-wing's climb and descent limit (:mod:`hpf_planner.climb_limit`):
the vertical conductance ``k^2``, ``k = tan gamma_max`` (the exact stretch ``z' = z / k``), on the voxels below the
terrain's slope envelope blocked (``slope_envelope``; off for buildings: the conductance only).
``inflation_radius_m`` is the clearance margin of the 2-D plan in 3-D (:func:`hpf_planner.margin.plan_workspace` on
the voxels: every free voxel closer than the radius to an occupied one or to the grid's faces blocked for the
solve, i.e. the obstacles dilated by a ball; the same goal, start and halving rules; voxels of any thickness).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.wind_profile import WindProfile, profile_drift
from hpf_common.workspace import Workspace
from scipy.spatial import cKDTree

from . import climb_limit as climb
from .breakaway import MODES as BREAKAWAY_MODES
from .breakaway import BreakawayOptions, MultiPlan, plan_breakaway, start_policy
from .climb_limit import ClimbLimit
from .cost_to_go import cost_to_go
from .margin import MarginPlan, extend_into_margin, plan_workspace
from .metrics import path_metrics, segment_flight_times
from .navigation import PathResult, guidance_field, integrate_path, segments_clear
from .plan_mode import solve_potential
from .plan_result import PlanOutcome
from .policies import Policy, PolicyCancelled
from .solver import PotentialSolution, SolverOptions
from .walls import clamp_into_free

__all__ = ["DEFAULT_WIND_EXPONENT", "DEFAULT_WIND_REFERENCE_M", "FLIGHT_PATH_WINDOW_M", "Plan3DResult",
           "drift_over_terrain", "plan_3d",
           "ground_from_voxels", "height_above_ground_m", "launch_guidance_3d"]

#: Default power-law exponent of a 2-D drift's growth with height above ground (1/7, neutral surface layer).
DEFAULT_WIND_EXPONENT = 1.0 / 7.0
#: Default height of a 2-D drift above the local ground, m (a u10 field).
DEFAULT_WIND_REFERENCE_M = 10.0
#: Horizontal distance over which plan.json's steepest flight-path angle is measured, m (at least one column).
FLIGHT_PATH_WINDOW_M = 20.0


@dataclass(frozen=True, eq=False, kw_only=True)
class Plan3DResult(PlanOutcome):
    """Everything one 3-D plan produced (what plan.json and plan.png show): :class:`PlanOutcome`'s fields and these.

    Attributes
    ----------
    ground_m : ndarray
        ``(ny, nx)`` ground height of every column, m above datum (the figure's terrain, the path's height AGL).
    climb_limit : ClimbLimit or None
        The climb limit planned with (None: none).
    planning_workspace : Workspace or None
        The voxels the solve saw, on the physical grid, where they differ from ``workspace`` (the slope envelope or
        the margin blocked); None: ``workspace``'s.
    envelope_m : ndarray or None
        ``(ny, nx)`` the slope envelope, m (None: none).
    policy_guidance : tuple of GuidanceField
        Several templates: every policy's guidance as published (the slope envelope's voxels guided up), in the
        order of ``multi.policies``; empty otherwise.

    ``workspace`` holds the voxels (3-D), ``drift`` the 3-D drift on the planning grid, ``path`` (n, 3) points and
    ``metrics`` the clearance to the voxel boxes and the grid's faces; with several templates ``path`` is the
    stitched plan's, ``solution`` and ``guidance`` its first segment's policy's.
    """

    ground_m: np.ndarray
    climb_limit: ClimbLimit | None = None
    planning_workspace: Workspace | None = None
    envelope_m: np.ndarray | None = None
    policy_guidance: tuple[GuidanceField, ...] = ()

    @property
    def breakaway_points(self) -> np.ndarray:
        """(k, 3) the breakaway points of the stitched plan (none with one template)."""
        return np.zeros((0, 3)) if self.multi is None else self.multi.plan.breakaway_points

    def pass_times_s(self, start_time_s: float = 0.0) -> np.ndarray:
        """Planned time at every path point, s: ``start_time_s`` plus the flight time of the legs before it.

        Several templates: the stitched plan's pass times (flown through the forecast, holds included), shifted by
        ``start_time_s`` less the start time it was planned for (plan with ``plan_3d(start_time_s=)``).
        """
        if self.multi is not None:
            plan = self.multi.plan
            return plan.pass_times_s + (float(start_time_s) - plan.start_time_s)
        legs = segment_flight_times(self.path.points, self.drift, airspeed_mps=self.airspeed_mps)
        return float(start_time_s) + np.concatenate([[0.0], np.cumsum(legs)])

    def steepest_flight_path_angle_rad(self, window_m: float | None = None) -> float:
        """The path's steepest ``|gamma|``, rad, over ``window_m`` of ground track.

        Default window: ``FLIGHT_PATH_WINDOW_M`` or one column, the larger (:func:`climb_limit.flight_path_angles`).
        """
        w = max(FLIGHT_PATH_WINDOW_M, self.workspace.grid.spacing_m[0]) if window_m is None else window_m
        return climb.steepest_flight_path_angle_rad(self.path.points, w)

    def to_json(self) -> dict[str, Any]:
        """plan.json content: the 2-D keys that apply, with 3-D points and the grid's per-axis spacing."""
        grid = self.workspace.grid
        pts = self.path.points
        agl = height_above_ground_m(pts, self.workspace, self.ground_m)
        limit = None if self.climb_limit is None else self.climb_limit.max_flight_path_angle_rad
        out = {
            "dimensions": 3,
            **self.common_json(),
            "min_height_above_ground_m": float(agl.min()),
            "max_altitude_m": float(pts[:, 2].max()),
            "steepest_flight_path_angle_deg": math.degrees(self.steepest_flight_path_angle_rad()),
            "max_flight_path_angle_rad": limit,
            "slope_envelope": self.envelope_m is not None,
            "grid": {"origin": list(grid.origin), "spacing_m": list(grid.spacing_m), "shape": list(grid.shape),
                     "frame_id": "map"},
        }
        return self.with_multi(out)


def drift_over_terrain(template: DriftTemplate, grid: GridSpec, ground_m: np.ndarray, *,
                       exponent: float = DEFAULT_WIND_EXPONENT,
                       reference_m: float = DEFAULT_WIND_REFERENCE_M) -> DriftTemplate:
    """The 3-D drift of one template on the voxel ``grid``.

    A 3-D template is resampled as it is; a 2-D one is the wind at ``reference_m`` above the local ground
    (``ground_m``, ``(ny, nx)``), grown with height by the power law ``u(z) = u_ref (z / z_ref)^alpha``
    (:func:`hpf_common.wind_profile.profile_drift`, zero at and below the ground).
    """
    if template.grid.ndim == 3:
        return template if template.grid == grid else template.on_grid(grid)
    return profile_drift(template, grid, WindProfile("power", reference_m, exponent=exponent), ground_m=ground_m)


def ground_from_voxels(workspace: Workspace) -> np.ndarray:
    """Top of the occupied run that starts at the bottom layer of every column, m (the grid bottom where free)."""
    occ = workspace.occupied
    run = np.argmin(np.concatenate([occ, np.zeros((1, *occ.shape[1:]), dtype=bool)]), axis=0)
    return workspace.grid.origin[2] + run * workspace.grid.spacing_m[2]


def height_above_ground_m(points: np.ndarray, workspace: Workspace, ground_m: np.ndarray) -> np.ndarray:
    """Height of every point (n, 3) above the ground of the column it is in, m."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    grid = workspace.grid
    cell = np.clip(grid.cell_index(p), 0, np.asarray(grid.shape) - 1)
    return p[:, 2] - np.asarray(ground_m)[cell[:, 1], cell[:, 2]]


def plan_3d(
    workspace: Workspace,
    drift: DriftTemplate | Sequence[DriftTemplate] | Forecast | None,
    start: object,
    goal: object,
    *,
    ground_m: np.ndarray | None = None,
    options: SolverOptions | None = None,
    airspeed_mps: float = 15.0,
    target_radius_m: float | None = None,
    max_flight_path_angle_rad: float | None = None,
    slope_envelope: bool = True,
    inflation_radius_m: float = 0.0,
    breakaway_mode: str = "time-aware",
    start_time_s: float = 0.0,
    breakaway: BreakawayOptions | None = None,
    progress: Callable[[int, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> Plan3DResult:
    """Solve eq. 10/11 on a 3-D workspace, build the guidance field and integrate the path from ``start``.

    Parameters
    ----------
    workspace : Workspace
        3-D voxels ``(nz, ny, nx)``; ``dz`` may differ from ``dx = dy``.
    drift : DriftTemplate, sequence of DriftTemplate, Forecast or None
        The drift Psi (u, v, w); resampled onto the workspace grid when it has another grid (a 2-D one is
        extruded with w = 0). Several templates (with their ``valid_from_s``, T_i): section IV in 3-D, one policy
        per template (each solved as the one-template plan is: the climb limit, the margin), their cost-to-go
        maps, and the path stitched at the breakaway points (:mod:`hpf_planner.breakaway`, ``breakaway_mode``
        from ``start_time_s``; cubic voxels). One template (alone or in a sequence) is the plan of that template.
    start, goal : array_like
        Free world points (x, y, z), m.
    ground_m : ndarray, optional
        ``(ny, nx)`` ground height (e.g. ``VoxelMap.ground_m``); default: the bottom occupied run of each column.
    options : SolverOptions, optional
        Default ``SolverOptions()`` (paper utility, w = 0.85, Neumann walls); ``utility="time-optimal"`` is the
        3-D Zermelo mode (:func:`~hpf_planner.time_optimal.solve_time_optimal_3d`).
    airspeed_mps : float
        For the flight time, > 0.
    target_radius_m : float, optional
        The path ends within this distance of the goal (default: the cell diagonal).
    max_flight_path_angle_rad : float, optional
        A fixed-wing's climb and descent limit ``gamma_max``, in (0, pi/2) rad; None or 0 = none. The solve has the
        vertical conductance ``k^2``, ``k = tan gamma_max`` (:mod:`hpf_planner.climb_limit`), and, with
        ``slope_envelope``, the voxels below the ground's slope envelope at ``k`` blocked.
    slope_envelope : bool
        With a climb limit: the terrain's slope envelope (for a height map of terrain; False for buildings, whose
        walls it would grow by ``height / k``: the conductance only, which cannot bound the angle at a wall).
    inflation_radius_m : float
        The clearance margin, m (0 = none): the solve's voxels grown by this radius
        (:func:`hpf_planner.margin.plan_workspace`: a goal in the margin keeps its way out, a start in it is moved
        to the nearest planned voxel, the radius halved where it closes every route), the guidance extended into
        the margin (:func:`hpf_planner.margin.extend_into_margin`), the path from the given start.
    breakaway_mode : str
        Several templates: ``"time-aware"`` (default) or ``"paper"`` (:mod:`hpf_planner.breakaway`; the
        ``optimal`` mode is 2-D only).
    start_time_s : float
        Several templates: the time at the start (the templates' clock).
    breakaway : BreakawayOptions, optional
        Several templates: the hysteresis and switch budget (the planner node's); its mode, airspeed, start time
        and target radius are the arguments above.
    progress : callable, optional
        ``progress(iteration, residual)`` of the nonlinear solve (of every template's).
    cancel : callable, optional
        Polled every outer iteration of the solve; True stops it with ``PolicyCancelled``.

    Returns
    -------
    Plan3DResult

    Raises
    ------
    ValueError
        A workspace that is not 3-D, a start or goal outside the free voxels or below the slope envelope, a bad
        airspeed or option, several templates on voxels that are not cubic or in the optimal mode, a start that
        reaches the goal under no policy, and whatever the solve rejects.
    PolicyCancelled
        ``cancel()`` turned True during the solve.
    """
    if not isinstance(workspace, Workspace) or workspace.grid.ndim != 3:
        shape = getattr(getattr(workspace, "grid", None), "shape", None)
        raise ValueError(f"plan_3d needs a 3-D workspace (nz, ny, nx), got grid shape {shape}")
    if not (isinstance(airspeed_mps, int | float) and math.isfinite(airspeed_mps) and airspeed_mps > 0):
        raise ValueError(f"airspeed must be > 0 m/s, got {airspeed_mps!r}")
    options = SolverOptions() if options is None else options
    s = np.asarray(start, dtype=np.float64).ravel()
    g = np.asarray(goal, dtype=np.float64).ravel()
    workspace.require_free("start", s)
    workspace.require_free("goal", g)
    grid = workspace.grid
    templates = _templates(drift)
    if len(templates) > 1:
        _require_several(workspace, breakaway_mode)
    ground = ground_from_voxels(workspace) if ground_m is None else np.asarray(ground_m, dtype=np.float64)
    if ground.shape != grid.shape[1:]:
        raise ValueError(f"ground_m shape {ground.shape} does not match the grid's columns {grid.shape[1:]}")
    vox = _voxels(workspace, ground, s, g, ClimbLimit.from_option(max_flight_path_angle_rad, slope_envelope),
                  _margin_radius(workspace, inflation_radius_m))
    if len(templates) > 1:
        return _plan_several(vox, Forecast(templates).on_grid(grid), s, g, ground, options, float(airspeed_mps),
                             target_radius_m, breakaway_mode, start_time_s, breakaway, progress, cancel)
    one = templates[0] if templates else None
    on_grid = None if one is None else (one if one.grid == grid else one.on_grid(grid))
    solution, field = _policy_field(vox, on_grid, g, options, progress, cancel)
    path = integrate_path(field, vox.flyable, s, g, drift=on_grid, target_radius_m=target_radius_m)
    field = _published(vox, field)
    metrics = path_metrics(path.points, on_grid, workspace, airspeed_mps=float(airspeed_mps))
    return Plan3DResult(workspace=workspace, ground_m=ground, drift=on_grid, start=s, goal=g, options=options,
                        solution=solution, guidance=field, path=path, metrics=metrics, airspeed_mps=float(airspeed_mps),
                        climb_limit=vox.limit, planning_workspace=vox.planning, envelope_m=vox.envelope,
                        margin=vox.margin, templates=() if on_grid is None else (on_grid,))


@dataclass(frozen=True, eq=False)
class _Voxels:
    """What every template's solve of one plan sees: the flyable voxels, the envelope, the margin, the solve's start."""

    workspace: Workspace  # the map's voxels
    limit: ClimbLimit | None
    flyable: Workspace  # the map's, or above the slope envelope: where paths are integrated
    envelope: np.ndarray | None
    margin: MarginPlan | None
    solve_ws: Workspace  # flyable, or the margin's
    solve_start: np.ndarray

    @property
    def planning(self) -> Workspace | None:
        """The voxels the solve saw where they differ from the map's (Plan3DResult.planning_workspace)."""
        return None if self.solve_ws is self.workspace else self.solve_ws


def _voxels(workspace: Workspace, ground: np.ndarray, s: np.ndarray, g: np.ndarray, limit: ClimbLimit | None,
            radius: float) -> _Voxels:
    """The climb limit's envelope and the margin on the voxels (start and goal checked against both)."""
    flyable, envelope = workspace, None  # the voxels a fixed-wing can fly: the map's, or above the envelope
    if limit is not None and limit.slope_envelope:
        flyable, envelope = climb.envelope_workspace(workspace, ground, limit.grade)
        climb.require_above_envelope(flyable, workspace, envelope, limit.grade, start=s, goal=g)
    margin = plan_workspace(flyable, radius, s, g) if radius > 0 else None
    solve_ws, solve_start = (flyable, s) if margin is None else (margin.workspace, margin.start)
    return _Voxels(workspace, limit, flyable, envelope, margin, solve_ws, solve_start)


def _policy_field(vox: _Voxels, on_grid: DriftTemplate | None, g: np.ndarray, options: SolverOptions,
                  progress: Callable[[int, float], None] | None, cancel: Callable[[], bool] | None
                  ) -> tuple[PotentialSolution, GuidanceField]:
    """One template's solve on the voxels and its guidance on the flyable voxels (the margin's extension included).

    The climb limit's conductance, the margin: as :func:`plan_3d` documents. ``PolicyCancelled`` once ``cancel()``.
    """
    grid, limit, solve_ws = vox.workspace.grid, vox.limit, vox.solve_ws
    if limit is None:
        solution = solve_potential(solve_ws, on_grid, vox.solve_start, g, options, progress=progress, cancel=cancel)
    else:  # the vertical conductance k^2: the isotropic solve in z' = z / k
        # the time-optimal mode: Zermelo with an ellipsoidal airspeed set of vertical semi-axis k va, k = sin gamma
        # (inside the climb-limited fixed-wing's reachable set, rate-exact at the maximum climb; docs/three_d.md)
        k = math.sin(math.atan(limit.grade)) if options.utility == "time-optimal" else limit.grade
        stretched = climb.stretched_workspace(solve_ws, k)
        solution = solve_potential(stretched, climb.stretch_drift(on_grid, stretched.grid, k),
                                   climb.stretch_points(vox.solve_start, k), climb.stretch_points(g, k), options,
                                   progress=progress, cancel=cancel)
    if solution.status == "cancelled":
        raise PolicyCancelled("superseded")
    if limit is None:
        field = guidance_field(solve_ws, solution)
    else:
        field = climb.physical_guidance(guidance_field(stretched, solution), grid, k)
    margin = vox.margin
    if margin is not None and margin.radius_m > 0:  # the margin's voxels are free for a fixed-wing: guided out
        field = extend_into_margin(field, vox.flyable, margin.radius_m)
    return solution, field


def _published(vox: _Voxels, field: GuidanceField) -> GuidanceField:
    """The guidance as published: the slope envelope's voxels (free on the map) guided up, where there is one."""
    if vox.envelope is not None and vox.limit is not None:
        return climb.extend_below_envelope(field, vox.flyable, vox.workspace, vox.limit.grade)
    return field


def _templates(drift: DriftTemplate | Sequence[DriftTemplate] | Forecast | None) -> tuple[DriftTemplate, ...]:
    """``plan_3d``'s drift argument as templates (none: still air)."""
    if drift is None:
        return ()
    if isinstance(drift, DriftTemplate):
        return (drift,)
    if isinstance(drift, Forecast):
        return drift.templates
    out = tuple(drift)
    if not all(isinstance(t, DriftTemplate) for t in out):
        raise ValueError("drift must be a DriftTemplate, a sequence of them, a Forecast or None")
    return out


def _require_several(workspace: Workspace, mode: str) -> None:
    """Refuse what the breakaway plan in 3-D cannot do (one ``ValueError``)."""
    if mode == "optimal":
        raise ValueError("the optimal breakaway mode is 2-D only (its arrival-time field); use time-aware or paper"
                         " with several templates in 3-D")
    if mode not in BREAKAWAY_MODES:
        raise ValueError(f"breakaway mode must be one of {BREAKAWAY_MODES}, got {mode!r}")
    if not workspace.isotropic:
        raise ValueError(f"several drift templates in 3-D need cubic voxels (the breakaway logic's cost-to-go maps are"
                         f" on cubic cells), got spacing {list(workspace.grid.spacing_m)} m; voxelise the terrain"
                         f" with vertical_resolution_m = resolution, or plan with one template")


def _plan_several(vox: _Voxels, forecast: Forecast, s: np.ndarray, g: np.ndarray, ground: np.ndarray,
                  options: SolverOptions, airspeed_mps: float, target_radius_m: float | None, mode: str,
                  start_time_s: float, breakaway: BreakawayOptions | None,
                  progress: Callable[[int, float], None] | None, cancel: Callable[[], bool] | None) -> Plan3DResult:
    """Section IV in 3-D: one policy per template (:func:`_policy_field`, as one template's plan), stitched.

    Each policy's cost-to-go map (eq. 2, :func:`hpf_planner.cost_to_go.cost_to_go`; the flight time in the
    time-optimal mode, as :func:`hpf_planner.policies.solve_policy` does) on the flyable voxels, then
    :func:`hpf_planner.breakaway.start_policy` and :func:`~hpf_planner.breakaway.plan_breakaway` on them: the
    path from the given start, its pass times flown through the forecast, the breakaway points.
    """
    t0 = time.perf_counter()
    opts = BreakawayOptions(mode=mode, airspeed_mps=airspeed_mps, start_time_s=float(start_time_s),
                            target_radius_m=target_radius_m) if breakaway is None else dataclasses.replace(
        breakaway, mode=mode, airspeed_mps=airspeed_mps, start_time_s=float(start_time_s),
        target_radius_m=target_radius_m)
    policies = []
    for i, tpl in enumerate(forecast):
        t_pol = time.perf_counter()
        solution, field = _policy_field(vox, tpl, g, options, progress, cancel)
        field = dataclasses.replace(field, valid_from_s=tpl.valid_from_s, template_index=i)
        cost = cost_to_go(vox.flyable, field, tpl, g, target_radius_m=target_radius_m, airspeed_mps=airspeed_mps)
        if options.utility == "time-optimal" and cost.time_s is not None:  # its cost is the flight time, s
            cost = dataclasses.replace(cost, cost=cost.time_s)
        policies.append(Policy(i, tpl, solution, field, cost, time.perf_counter() - t_pol))
    if cancel is not None and cancel():
        raise PolicyCancelled("superseded")
    choice = start_policy(vox.flyable, policies, s, g, opts, forecast)
    stitched = plan_breakaway(vox.flyable, policies, s, g, opts, start_choice=choice, forecast=forecast)
    multi = MultiPlan(tuple(policies), stitched, time.perf_counter() - t0)
    first = policies[stitched.segments[0].policy]
    pts = np.asarray(stitched.points, dtype=np.float64)
    path = PathResult(pts, stitched.reached, "reached" if stitched.reached else stitched.status, len(pts) - 1)
    fields = tuple(_published(vox, p.field) for p in policies)
    metrics = path_metrics(pts, first.template, vox.workspace, airspeed_mps=airspeed_mps)
    return Plan3DResult(workspace=vox.workspace, ground_m=ground, drift=first.template, start=s, goal=g,
                        options=options, solution=first.solution, guidance=fields[first.index], path=path,
                        metrics=metrics, airspeed_mps=airspeed_mps, climb_limit=vox.limit,
                        planning_workspace=vox.planning, envelope_m=vox.envelope, margin=vox.margin,
                        templates=forecast.templates, multi=multi, policy_guidance=fields)


def _margin_radius(workspace: Workspace, radius_m: float) -> float:
    """The clearance margin's radius, m, checked (finite, >= 0; any voxels: the distances use their own sizes)."""
    if isinstance(radius_m, bool) or not isinstance(radius_m, int | float | np.floating | np.integer) \
            or not math.isfinite(radius_m) or radius_m < 0:
        raise ValueError(f"inflation_radius_m must be a finite number >= 0, got {radius_m!r}")
    return float(radius_m)


def launch_guidance_3d(field: GuidanceField, workspace: Workspace, path: np.ndarray, *, radius_m: float,
                       lookahead_m: float) -> GuidanceField:
    """``field`` (3-D) with pure pursuit of ``path`` near its start: the 3-D form of ``pursuit.launch_guidance``.

    The potential's source is the start, so there every direction is a field line and a vehicle that leaves on
    another heading or climb than the path's (a fixed-wing's turn, its climb limit) flies another field line: in
    3-D most of them leave the start upward, over the roofs or the terrain. Within ``0.7 radius_m`` (3-D distance)
    of ``path[0]`` the direction is the unit vector to the carrot, the path point ``lookahead_m`` along the path
    from the cell's nearest path point (the path resampled every thinnest cell), or the farthest one before it
    whose straight segment from the cell is clear of the voxels (``navigation.segments_clear``: corners
    included; at least the next path point); between ``0.7 radius_m`` and ``radius_m`` it blends linearly into
    the field's own; beyond, and where the field is zero (obstacles, the goal), it is the field's. Components
    into blocked neighbours are removed (``walls.clamp_into_free``); a pursuit left with nothing keeps the
    field's. ``radius_m`` 0 returns ``field`` itself.
    """
    if not (np.isfinite(radius_m) and radius_m >= 0):
        raise ValueError(f"radius_m must be finite and >= 0, got {radius_m}")
    if not (np.isfinite(lookahead_m) and lookahead_m > 0):
        raise ValueError(f"lookahead_m must be finite and > 0, got {lookahead_m}")
    grid = field.grid
    if grid.ndim != 3 or workspace.grid != grid:
        raise ValueError("launch_guidance_3d needs a 3-D field on the workspace's grid")
    pts = np.asarray(path, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] < 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"path must be (n >= 2, 3) finite points, got shape {pts.shape}")
    if radius_m == 0:
        return field
    h = float(min(grid.spacing_m))
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    pts = pts[np.r_[True, seg > 1e-9]]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    t = np.linspace(0.0, arc[-1], max(int(np.ceil(arc[-1] / h)), 1) + 1)
    dense = np.stack([np.interp(t, arc, pts[:, k]) for k in range(3)], axis=1)
    # the part of the path that can be the nearest point or the carrot of a cell in the ball
    out = np.flatnonzero(np.linalg.norm(dense - dense[0], axis=1) > radius_m + lookahead_m)
    dense = dense[: max((int(out[0]) if out.size else dense.shape[0] - 1) + 1, 2)]
    centres = np.stack([c.ravel() for c in grid.cell_centres()], axis=1)
    old = field.direction.reshape(3, -1).T
    r = np.linalg.norm(centres - dense[0], axis=1)
    sel = np.flatnonzero((r < radius_m) & (np.linalg.norm(old, axis=1) > 0))
    if sel.size == 0:
        return field
    cells = centres[sel]
    _, idx = cKDTree(dense).query(cells)
    idx = np.asarray(idx, dtype=np.int64)
    last = dense.shape[0] - 1
    best = np.minimum(idx + 1, last)
    todo = np.arange(sel.size)  # the carrot is the FARTHEST clear one: from the look-ahead back, first found
    for k in range(max(int(np.ceil(lookahead_m / h)), 1), 1, -1):
        if todo.size == 0:
            break
        target = np.minimum(idx[todo] + k, last)
        clear = segments_clear(workspace, cells[todo], dense[target])
        best[todo[clear]] = target[clear]
        todo = todo[~clear]
    vec = dense[best] - cells
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    unit = np.where(norm > 1e-9, vec / np.maximum(norm, 1e-9), old[sel])
    w = np.clip((radius_m - r[sel]) / (0.3 * radius_m), 0.0, 1.0)[:, None]
    mixed = w * unit + (1.0 - w) * old[sel]
    norm = np.linalg.norm(mixed, axis=1, keepdims=True)
    new = old.copy()
    new[sel] = np.where(norm > 1e-9, mixed / np.maximum(norm, 1e-9), old[sel])
    live = np.linalg.norm(old, axis=1).reshape(grid.shape) > 0
    clamped = clamp_into_free(new.T.reshape(3, *grid.shape), workspace.free & live).reshape(3, -1).T
    keep = np.linalg.norm(clamped[sel], axis=1) > 0  # a pursuit straight into a blocked corner keeps the field's
    direction = old.copy()
    direction[sel] = np.where(keep[:, None], clamped[sel], old[sel])
    return GuidanceField(grid, field.potential, direction.T.reshape(3, *grid.shape), field.valid_from_s,
                         field.template_index, field.goal_cell)
