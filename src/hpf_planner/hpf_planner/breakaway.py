"""Breakaway switching between the policies of a drift template sequence (paper section IV).

Templates Psi_i hold in the windows ``[T_i, T_{i+1})`` (eq. 12), the last one forever.
Policy i is ``-grad V_i``; U_i(x) is the eq. 2 cost of following policy i from x to the
target (a cost-to-go map, so every test below is a lookup). The procedure:

1. start at beta_0 = X_s and select the policy with the LOWEST U_i(beta_0) (the seed's
   step 5 writes ``U_j >= U_i``, which would pick the most expensive; the text around
   it, "proceeding along the lowest cost trajectory", and figures 15/16 need the lowest);
2. follow it, checking at every path point p the later policies k > j;
3. at the first point where ``U_k(p) < U_j(p) - margin`` set a breakaway point beta and
   continue on the lowest such k; repeat until the target.

``margin = max(hysteresis_m, hysteresis_fraction * U_j(p))`` is a small hysteresis so
that a cost difference at the level of the discretisation error (about a cell of cost)
does not produce a breakaway; ``hysteresis_m = hysteresis_fraction = 0`` is the seed's
strict inequality.

Modes
-----
``paper``
    Exactly the procedure above, time-agnostic: every later policy may be taken at any
    point. Pass times are reported at the cruise airspeed through each segment's own
    template (the paper's implicit assumption that the agent flies segment j in window j).
``time-aware`` (default)
    Pass times are integrated along the path at the cruise airspeed with the Zermelo
    ground speed through the template that holds at that time. At a point passed at t
    only policies whose window has not ended (``T_{k+1} > t``) are candidates; a switch
    to a later policy k whose window has not opened yet waits for it: the vehicle holds
    (loiters) at the breakaway point until T_k, as the paper prescribes for the start
    ("the agent will have to wait at the start point till Psi_1 is over"). A policy must
    be left when its window ends: at the first point passed at ``t >= T_{j+1}`` the
    plan switches to the lowest-cost policy among those still valid, whatever the margin.
    The start policy is the one that ARRIVES first (its wait plus its path flown through the
    forecast), not the one with the lowest U (U knows nothing of the wait).
``optimal``
    The earliest arrival through the time-varying forecast (:mod:`hpf_planner.arrival`): the
    forward arrival-time field gives the optimal route, its position when each window ends (the
    breakaway points) and where it waits; per window, a dense time-optimal policy of that window's
    template toward the window's end point (the goal for the last) is solved and followed
    (:func:`plan_optimal`).

Times, in every mode
--------------------
Pass times are flown through the forecast: each leg in the template that holds when it is flown
(:meth:`hpf_common.timeline.Forecast.flight_times`), waits included, whatever the mode (the
paper mode only CHOOSES its switches time-agnostically). ``arrival_time_s`` is the time from the
plan's start to the goal, waits included; ``wait_s`` the holds; ``airborne_s`` the rest.
``flight_time_s`` means the same as ``arrival_time_s``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace

from .cost_to_go import ground_speed, point_cost
from .policies import Policy, PolicySolver
from .solver import SolverOptions
from .streamline import trace_path

__all__ = [
    "MODES", "BreakawayOptions", "Segment", "BreakawayPlan", "StartChoice", "start_policy", "plan_breakaway",
    "plan_multi", "MultiPlan", "plan_optimal",
]

_LOG = logging.getLogger(__name__)

MODES = ("time-aware", "paper", "optimal")


@dataclass(frozen=True)
class BreakawayOptions:
    """Options of :func:`plan_breakaway`.

    Parameters
    ----------
    mode : str
        ``"time-aware"`` (default), ``"paper"`` or ``"optimal"`` (module docstring).
    airspeed_mps : float
        Cruise airspeed for pass times, > 0.
    start_time_s : float
        Time at the start point (same clock as the templates' T_i).
    hysteresis_m : float
        Absolute switching margin in cost units (m of Fc-weighted path), >= 0.
    hysteresis_fraction : float
        Relative switching margin (fraction of the current U), in [0, 1).
    target_radius_m, step_m : float or None
        Passed to ``streamline.trace_path`` (None = its defaults).
    max_steps : int or None
        Passed to ``streamline.trace_path``.
    max_switches : int
        Bound on the number of segments - 1, >= 0.
    """

    mode: str = "time-aware"
    airspeed_mps: float = 15.0
    start_time_s: float = 0.0
    hysteresis_m: float = 0.5
    hysteresis_fraction: float = 0.02
    target_radius_m: float | None = None
    step_m: float | None = None
    max_steps: int | None = None
    max_switches: int = 64

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"breakaway mode must be one of {MODES}, got {self.mode!r}")
        for name, lo, hi in (
            ("airspeed_mps", 0.0, math.inf),
            ("hysteresis_m", 0.0, math.inf),
            ("hysteresis_fraction", 0.0, 1.0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < lo or v >= hi:
                raise ValueError(f"{name} must be in [{lo}, {hi}), got {v!r}")
        if self.airspeed_mps <= 0:
            raise ValueError(f"airspeed_mps must be > 0, got {self.airspeed_mps!r}")
        if not math.isfinite(self.start_time_s):
            raise ValueError(f"start_time_s must be finite, got {self.start_time_s!r}")
        for name in ("target_radius_m", "step_m"):
            v = getattr(self, name)
            if v is not None and (not math.isfinite(v) or v <= 0):
                raise ValueError(f"{name} must be > 0 or None, got {v!r}")
        if isinstance(self.max_switches, bool) or not isinstance(self.max_switches, int) or self.max_switches < 0:
            raise ValueError(f"max_switches must be an integer >= 0, got {self.max_switches!r}")


@dataclass(frozen=True)
class Segment:
    """A stretch of the stitched path on one policy: ``points[start_index:end_index + 1]``.

    ``start_time_s`` is when the segment's policy becomes active (after ``wait_s`` of holding
    at its first point); ``cost_U`` is eq. 2 with eq. 3 (K = 1) through the segment's template;
    ``flight_time_s`` its airborne time (the wait not included) flown through the forecast.
    ``policy`` is the position of the segment's policy in ``MultiPlan.policies`` (the template's
    index in the paper and time-aware modes; the window's own policy in the optimal mode).
    """

    template: int
    start_index: int
    end_index: int
    start_time_s: float
    wait_s: float
    cost_U: float
    length_m: float
    flight_time_s: float
    policy: int = -1

    def __post_init__(self) -> None:
        if self.policy < 0:
            object.__setattr__(self, "policy", self.template)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (DESIGN.md 6 ``segments`` entry plus the numbers)."""
        return {
            "template": self.template,
            "policy": self.policy,
            "start_index": self.start_index,
            "end_index": self.end_index,
            "start_time_s": self.start_time_s,
            "wait_s": self.wait_s,
            "cost_U": self.cost_U,
            "length_m": self.length_m,
            "flight_time_s": self.flight_time_s,
        }


@dataclass(frozen=True, eq=False)
class BreakawayPlan:
    """The stitched multi-template path.

    Attributes
    ----------
    status : str
        ``"reached"``, or why not (``"not-reached: ..."``).
    reached : bool
        The path ends within the target radius.
    mode : str
        Breakaway mode used.
    points : ndarray
        (n, ndim) path points, start first.
    pass_times_s : ndarray
        (n,) planned time at each point (holds at breakaway points included).
    point_template : ndarray of int
        (n,) policy followed from each point on (the last point repeats the last policy).
    segments : tuple of Segment
    breakaway_indices : tuple of int
        Path indices of the breakaway points beta_1, beta_2, ...
    start_costs : tuple of float
        U_i(X_s) of every policy (step 4): the cost of the path integrated from the start for the
        candidate policies, the cost-to-go map's value for the others.
    cost_U, length_m, wait_s : float
        Totals: eq. 2 cost, length, time holding for windows.
    start_time_s : float
        When the plan starts (the forecast's clock).
    arrival_time_s : float
        From the start to the goal flown through the forecast, waits included (inf if not reached).
    airborne_s : float
        ``arrival_time_s - wait_s``.
    flight_time_s : float
        The same as ``arrival_time_s`` (module docstring, "Times").
    """

    status: str
    reached: bool
    mode: str
    points: np.ndarray
    pass_times_s: np.ndarray
    point_template: np.ndarray
    segments: tuple[Segment, ...]
    breakaway_indices: tuple[int, ...]
    start_costs: tuple[float, ...]
    cost_U: float
    length_m: float
    wait_s: float
    start_time_s: float = 0.0
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def arrival_time_s(self) -> float:
        """Start to goal through the forecast, waits included (inf when not reached)."""
        if not self.reached or self.pass_times_s.size == 0:
            return math.inf
        return float(self.pass_times_s[-1] - self.start_time_s)

    @property
    def flight_time_s(self) -> float:
        """The same as :attr:`arrival_time_s`."""
        return self.arrival_time_s

    @property
    def airborne_s(self) -> float:
        """Time in the air: the arrival less the holds."""
        return self.arrival_time_s - self.wait_s

    @property
    def breakaway_points(self) -> np.ndarray:
        """(k, ndim) beta_1, beta_2, ..."""
        return self.points[list(self.breakaway_indices)].reshape(-1, self.points.shape[1])

    @property
    def initial_template(self) -> int:
        """The policy selected at the start (step 5)."""
        return self.segments[0].template

    def segment_of(self, index: int) -> int:
        """Number of the segment that path point ``index`` is flown on (a breakaway point opens the next one)."""
        for k, seg in enumerate(self.segments):
            if index < seg.end_index:
                return k
        return len(self.segments) - 1

    def progress(self, position: np.ndarray, previous: int = 0, window: int = 200) -> int:
        """Index of the path point nearest ``position`` at or after ``previous`` (monotone progress)."""
        pos = np.asarray(position, dtype=np.float64).ravel()[: self.points.shape[1]]
        lo = max(0, int(previous))
        hi = min(self.points.shape[0], lo + max(1, int(window)))
        d = np.linalg.norm(self.points[lo:hi] - pos, axis=1)
        return lo + int(np.argmin(d)) if d.size else lo

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the plan.json keys of DESIGN.md 6 that come from this plan)."""
        return {
            "path": self.points.tolist(),
            "pass_times_s": self.pass_times_s.tolist(),
            "length_m": self.length_m,
            "cost_U": self.cost_U,
            "start_time_s": self.start_time_s,
            "arrival_time_s": _finite(self.arrival_time_s),
            "flight_time_s": _finite(self.flight_time_s),
            "wait_s": self.wait_s,
            "airborne_s": _finite(self.airborne_s),
            "reached": self.reached,
            "breakaway_mode": self.mode,
            "segments": [s.as_dict() for s in self.segments],
            "breakaway_points": self.breakaway_points.tolist(),
            "start_costs": [c if math.isfinite(c) else None for c in self.start_costs],
            **self.extras,
        }


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _forecast_of(policies: Sequence[Policy], forecast: Forecast | None) -> Forecast:
    """The forecast the policies were solved for (their templates, in time order, unless given)."""
    if forecast is not None:
        return forecast
    starts = np.array([p.valid_from_s for p in policies], dtype=np.float64)
    if np.any(np.diff(starts) <= 0):
        raise ValueError(f"policies must be in strictly increasing time order, got T = {starts.tolist()}")
    return Forecast([p.template for p in policies])


def _windows(policies: Sequence[Policy]) -> np.ndarray:
    return _forecast_of(policies, None).bounds


def _segment_numbers(points: np.ndarray, drift: DriftTemplate, airspeed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Per path segment: eq. 3 cost Fc*ds (midpoint drift) and flight time ds/g (Zermelo)."""
    if points.shape[0] < 2:
        return np.zeros(0), np.zeros(0)
    step = np.diff(points, axis=0)
    ds = np.linalg.norm(step, axis=1)
    motion = (step / np.maximum(ds, 1e-12)[:, None]).T
    wind = drift.sample(0.5 * (points[1:] + points[:-1])).T
    fc = point_cost(motion, wind)
    g = ground_speed(motion, wind, airspeed_mps)
    return fc * ds, np.where(ds > 0, ds / g, 0.0)


def _checked_inputs(
    ws: Workspace, policies: Sequence[Policy], start: object, goal: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start and goal as free world points, and the template windows (ValueError otherwise)."""
    if not policies:
        raise ValueError("no policies to stitch")
    p0 = np.asarray(start, dtype=np.float64).ravel()
    ws.require_free("start", p0)
    goal_pt = np.asarray(goal, dtype=np.float64).ravel()
    ws.require_free("goal", goal_pt)
    return p0, goal_pt, _windows(policies)


def _by_time(policies: Sequence[Policy]) -> bool:
    """The time-optimal mode's cost is flight time (its cost-to-go maps hold seconds, see policies)."""
    return all(p.solution.options is not None and p.solution.options.utility == "time-optimal" for p in policies)


def _numbers(
    points: np.ndarray, drift: DriftTemplate, options: BreakawayOptions, by_time: bool
) -> tuple[np.ndarray, np.ndarray]:
    cost, dt = _segment_numbers(points, drift, options.airspeed_mps)
    return (dt, dt) if by_time else (cost, dt)


def _follow(ws: Workspace, policy: Policy, point: np.ndarray, goal: np.ndarray, options: BreakawayOptions) -> Any:
    return trace_path(
        policy.field, ws, point, goal, target_radius_m=options.target_radius_m, step_m=options.step_m,
        max_steps=options.max_steps, drift=policy.template,
    )


@dataclass(frozen=True, eq=False)
class StartChoice:
    """Steps 3-5 of section IV: the policy flown first from the start (:func:`start_policy`).

    Attributes
    ----------
    index : int
        Position of the chosen policy in the policy sequence.
    wait_s : float
        Hold at the start until its window opens (time-aware mode; 0 in paper mode).
    start_time_s : float
        When the first segment begins (planning time + ``wait_s``): the guidance message's stamp.
    planned_from_s : float
        ``options.start_time_s`` the choice was made for.
    start_point : ndarray
        The start X_s it was made for.
    mode : str
        Breakaway mode it was made for.
    start_costs : tuple of float
        U_i(X_s) of every policy: the integrated path's cost for each candidate (inf where it does not
        arrive), the cost-to-go map's value for the others (the policies whose window is over).
    arrivals : tuple of float
        Per policy, the time from the start to the goal when it is flown first (its wait plus its
        path flown through the forecast; inf where not scored or not reached). The time-aware mode
        chooses by this.
    scored : bool
        False when there was only one candidate: nothing had to be integrated to choose it.
    paths : dict
        Candidate index -> the PathResult integrated from the start (reused for segment 1).
    """

    index: int
    wait_s: float
    start_time_s: float
    planned_from_s: float
    start_point: np.ndarray
    mode: str
    start_costs: tuple[float, ...]
    scored: bool
    paths: dict[int, Any] = field(default_factory=dict)
    arrivals: tuple[float, ...] = ()


def start_policy(
    ws: Workspace,
    policies: Sequence[Policy],
    start: object,
    goal: object,
    options: BreakawayOptions = BreakawayOptions(),
    forecast: Forecast | None = None,
) -> StartChoice:
    """Select the policy flown first from the start (steps 3-5).

    Candidates are the policies whose window has not ended at ``options.start_time_s``
    (time-aware mode; every policy in paper mode). With one candidate it is the choice whatever its
    cost; its path is integrated from the start (kept in ``paths``: :func:`plan_breakaway` flies it
    first) and gives its cost, so no cost-to-go map is read. With several, each
    candidate's path is integrated from the start (the start is the solves' point source, V = 1,
    where the map's one-cell value is ill-defined; the integrated path's launch fan picks the best
    leaving direction). The paper mode takes the lowest U_i(X_s), the cost of that path (step 5);
    the time-aware mode the earliest ARRIVAL: the wait for the candidate's window plus its path
    flown through ``forecast`` (default: the policies' templates).

    Parameters
    ----------
    ws, policies, start, goal, options
        As for :func:`plan_breakaway`.

    Returns
    -------
    StartChoice
    """
    p0, goal_pt, bounds = _checked_inputs(ws, policies, start, goal)
    fc = _forecast_of(policies, forecast)
    n_pol = len(policies)
    aware = options.mode == "time-aware"
    by_time = _by_time(policies)
    t = float(options.start_time_s)
    arrivals = np.full(n_pol, math.inf)
    active0 = int(np.searchsorted(bounds[:-1], t, side="right") - 1) if aware else 0
    cand0 = np.arange(max(active0, 0), n_pol)
    paths: dict[int, Any] = {}
    scored = cand0.size > 1
    only = -1 if scored else int(cand0[0])
    # the only candidate's start cost is its traced path's (below), so its cost-to-go map is not read (a lazy map
    # of a one-template plan is never computed)
    start_costs = np.array([math.nan if k == only else float(p.cost.cost_at(p0[None])[0])
                            for k, p in enumerate(policies)])
    if not scored:  # its path from the start, which plan_breakaway flies first (the same trace, passed on)
        res0 = _follow(ws, policies[only], p0, goal_pt, options)
        paths[only] = res0
        pts0 = np.asarray(res0.points, dtype=np.float64).reshape(-1, ws.grid.ndim)
        if pts0.shape[0] == 0 or np.linalg.norm(pts0[0] - p0) > 1e-9:
            pts0 = np.vstack([p0[None], pts0])
        start_costs[only] = (float(_numbers(pts0, policies[only].template, options, by_time)[0].sum())
                             if res0.reached else math.inf)
    if scored:
        for k in cand0:
            res0 = _follow(ws, policies[int(k)], p0, goal_pt, options)
            paths[int(k)] = res0
            pts0 = np.asarray(res0.points, dtype=np.float64).reshape(-1, ws.grid.ndim)
            start_costs[k] = float(_numbers(pts0, policies[int(k)].template, options, by_time)[0].sum())
            wait_k = max(0.0, float(bounds[k]) - t)
            arrivals[k] = wait_k + float(fc.flight_times(pts0, t + wait_k, options.airspeed_mps)[-1] - (t + wait_k))
            if not res0.reached:
                start_costs[k] = arrivals[k] = math.inf
        if not np.any(np.isfinite(start_costs[cand0])):
            raise ValueError(f"start {p0.tolist()} reaches the target under no policy (U = inf for all)")
    by_arrival = aware and np.any(np.isfinite(arrivals[cand0]))
    score = arrivals if by_arrival else start_costs
    j = int(cand0[np.argmin(score[cand0])]) if scored else int(cand0[0])
    wait = float(max(0.0, bounds[j] - t)) if aware else 0.0
    return StartChoice(
        index=j, wait_s=wait, start_time_s=t + wait, planned_from_s=t, start_point=p0, mode=options.mode,
        start_costs=tuple(float(c) for c in start_costs), scored=scored, paths=paths,
        arrivals=tuple(float(a) for a in arrivals),
    )


def plan_breakaway(
    ws: Workspace,
    policies: Sequence[Policy],
    start: object,
    goal: object,
    options: BreakawayOptions = BreakawayOptions(),
    start_choice: StartChoice | None = None,
    forecast: Forecast | None = None,
) -> BreakawayPlan:
    """Stitch the multi-template path of section IV (steps 2-7).

    Parameters
    ----------
    ws : Workspace
        Obstacles (the policies' grid).
    policies : sequence of Policy
        One per template, in time order (``PolicySolver.solve``).
    start, goal : array_like
        World points; start must be free.
    options : BreakawayOptions
        Mode, cruise airspeed, hysteresis.
    start_choice : StartChoice, optional
        Steps 3-5 already done by :func:`start_policy` for this start, start time and mode (the
        planner node publishes the chosen policy's guidance before stitching the rest); default:
        made here.

    Returns
    -------
    BreakawayPlan
    """
    if options.mode == "optimal":
        raise ValueError("the optimal mode plans with plan_optimal (plan_multi dispatches it)")
    p0, goal_pt, bounds = _checked_inputs(ws, policies, start, goal)
    fc = _forecast_of(policies, forecast)
    n_pol = len(policies)
    aware = options.mode == "time-aware"
    by_time = _by_time(policies)

    def numbers(points: np.ndarray, drift: DriftTemplate) -> tuple[np.ndarray, np.ndarray]:
        return _numbers(points, drift, options, by_time)
    t = float(options.start_time_s)

    def follow(k: int, point: np.ndarray) -> Any:
        return _follow(ws, policies[k], point, goal_pt, options)

    choice = start_policy(ws, policies, p0, goal_pt, options, fc) if start_choice is None else start_choice
    if choice.start_point.shape != p0.shape or not np.allclose(choice.start_point, p0) or (
        choice.planned_from_s != t or choice.mode != options.mode
    ):
        raise ValueError("start_choice was made for another start point, start time or mode")
    j = choice.index
    start_costs = np.array(choice.start_costs, dtype=np.float64)
    first_paths = dict(choice.paths)
    wait = choice.wait_s
    t += wait

    pts: list[np.ndarray] = [p0[None]]
    times: list[np.ndarray] = [np.array([t - wait])]
    tmpl: list[np.ndarray] = []
    segments: list[Segment] = []
    breaks: list[int] = []
    here = p0
    seg_wait = wait
    reached = False
    status = "not-reached: switch budget exhausted"
    for _ in range(options.max_switches + 1):
        pol = policies[int(j)]
        res = first_paths.pop(int(j)) if not segments and int(j) in first_paths else follow(int(j), here)
        path = np.asarray(res.points, dtype=np.float64).reshape(-1, ws.grid.ndim)
        if path.shape[0] == 0 or np.linalg.norm(path[0] - here) > 1e-9:
            path = np.vstack([here[None], path])
        seg_cost, _ = numbers(path, pol.template)
        ptimes = fc.flight_times(path, t, options.airspeed_mps)  # flown through the forecast, in every mode
        seg_dt = np.diff(ptimes)
        if not segments and not choice.scored:  # the only candidate: its start cost is this path's
            start_costs[j] = float(seg_cost.sum()) if res.reached else math.inf
            if not res.reached:
                raise ValueError(f"start {p0.tolist()} reaches the target under no policy (U = inf for all)")
        switch_at, target = None, None
        later = np.arange(j + 1, n_pol)
        if later.size and path.shape[0] > 1:
            u_cur = pol.cost.cost_at(path)
            u_later = np.stack([policies[int(k)].cost.cost_at(path) for k in later])
            u_fin = np.where(np.isfinite(u_cur), u_cur, 0.0)
            margin = np.maximum(options.hysteresis_m, options.hysteresis_fraction * u_fin)
            better = u_later < (u_cur - margin)[None]
            if aware:
                alive = bounds[later + 1][:, None] > ptimes[None]  # window of k not over when passed
                better &= alive
            better[:, 0] = False
            hits = np.flatnonzero(np.any(better, axis=0))
            forced = np.flatnonzero(ptimes >= bounds[j + 1]) if aware else np.zeros(0, dtype=np.int64)
            forced = forced[forced >= 1]
            first_hit = int(hits[0]) if hits.size else None
            first_forced = int(forced[0]) if forced.size else None
            if first_forced is not None and (first_hit is None or first_forced <= first_hit):
                switch_at = first_forced
                ok = bounds[later + 1] > ptimes[switch_at]
                costs = np.where(ok, u_later[:, switch_at], np.inf)
                if not np.any(ok):
                    switch_at = None  # unreachable: the last window never ends
                else:
                    target = int(later[np.argmin(costs)])
            elif first_hit is not None:
                switch_at = first_hit
                costs = np.where(better[:, switch_at], u_later[:, switch_at], np.inf)
                target = int(later[np.argmin(costs)])
        end = path.shape[0] - 1 if switch_at is None else switch_at
        offset = sum(len(a) for a in pts) - 1
        if end > 0:
            pts.append(path[1 : end + 1])
            times.append(ptimes[1 : end + 1])
        tmpl.append(np.full(end, j, dtype=np.int64))
        length = float(np.sum(np.linalg.norm(np.diff(path[: end + 1], axis=0), axis=1)))
        segments.append(
            Segment(
                template=pol.index, start_index=offset, end_index=offset + end, start_time_s=t, wait_s=seg_wait,
                cost_U=float(np.sum(seg_cost[:end])), length_m=length, flight_time_s=float(np.sum(seg_dt[:end])),
            )
        )
        if switch_at is None or target is None:
            reached = bool(res.reached)
            status = "reached" if reached else f"not-reached: {res.status}"
            break
        breaks.append(offset + end)
        here = path[end]
        t = float(ptimes[end])
        seg_wait = max(0.0, bounds[target] - t) if aware else 0.0
        t += seg_wait
        if seg_wait > 0:
            _LOG.info("breakaway to policy %d at %s holds %.1f s for its window", target, here.tolist(), seg_wait)
        j = target
    points = np.vstack(pts)
    pass_times = np.concatenate(times)
    # holding makes the pass time at a breakaway point the hold's end for the points after it
    point_template = np.concatenate([*tmpl, [j]]) if tmpl else np.array([j])
    return BreakawayPlan(
        status=status,
        reached=reached,
        mode=options.mode,
        points=points,
        pass_times_s=pass_times,
        point_template=point_template[: points.shape[0]],
        segments=tuple(segments),
        breakaway_indices=tuple(breaks),
        start_costs=tuple(float(c) for c in start_costs),
        cost_U=float(sum(s.cost_U for s in segments)),
        length_m=float(sum(s.length_m for s in segments)),
        wait_s=float(sum(s.wait_s for s in segments)),
        start_time_s=float(options.start_time_s),
    )


@dataclass(frozen=True, eq=False)
class MultiPlan:
    """Policies + stitched plan, what ``hpf-plan`` and the planner node need."""

    policies: tuple[Policy, ...]
    plan: BreakawayPlan
    seconds: float = 0.0
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        """Every policy's solve converged."""
        return all(p.solution.converged for p in self.policies)

    def as_dict(self) -> dict[str, Any]:
        """plan.json keys: the plan's plus solver numbers (``solve_seconds``, ``converged``, ``iterations``)."""
        out = self.plan.as_dict()
        out.update(
            {
                "solve_seconds": self.seconds,
                "converged": self.converged,
                "iterations": max(p.solution.iterations for p in self.policies),
                "policies": [
                    {
                        "template": p.index,
                        "valid_from_s": p.template.valid_from_s,
                        "converged": p.solution.converged,
                        "iterations": p.solution.iterations,
                        "residual": p.solution.residual,
                        "solve_seconds": p.solution.seconds,
                        "cost_at_start": p.cost.cost_at(self.plan.points[:1])[0].item(),
                    }
                    for p in self.policies
                ],
            }
        )
        return out


def plan_multi(
    ws: Workspace,
    templates: Sequence[DriftTemplate] | Forecast,
    start: object,
    goal: object,
    *,
    solver: SolverOptions | None = None,
    breakaway: BreakawayOptions = BreakawayOptions(),
    pool: PolicySolver | None = None,
    policies: Sequence[Policy] | None = None,
    on_start: Any = None,
    cancel: Any = None,
) -> MultiPlan:
    """THE plan pipeline: workspace, forecast, start, goal, options -> policies and the stitched plan.

    ``hpf-plan``, ``planner_node`` and the mission report all plan through this function.

    Parameters
    ----------
    ws : Workspace
        Obstacles (the planning grid).
    templates : Forecast or sequence of DriftTemplate
        Psi_i with their ``valid_from_s`` (T_i); a sequence is made a Forecast here.
    start, goal : array_like
        World points in free space.
    solver : SolverOptions, optional
        PDE options (eq. 10/11); default ``SolverOptions()``.
    breakaway : BreakawayOptions
        Mode, cruise airspeed, start time, hysteresis.
    pool : PolicySolver, optional
        A persistent solver to reuse (warm starts, live worker processes, the optimal mode's
        per-window cache); default: a temporary one, closed on return.
    policies : sequence of Policy, optional
        Per-template policies already solved for this workspace, forecast and goal (paper and
        time-aware modes: a re-plan that needs no solve).
    on_start : callable, optional
        ``on_start(policies, StartChoice)`` after the start choice and before the stitching (paper
        and time-aware modes): the planner node publishes the first guidance there.
    cancel : callable, optional
        Returns True when the plan is superseded (``PolicyCancelled`` is raised).

    Returns
    -------
    MultiPlan
    """
    import time

    from .policies import PolicyCancelled

    t0 = time.perf_counter()
    forecast = templates if isinstance(templates, Forecast) else Forecast(templates)
    options = solver or SolverOptions()
    own = pool is None
    solver_pool = PolicySolver() if pool is None else pool
    try:
        if breakaway.mode == "optimal":
            pols, plan = plan_optimal(ws, forecast, start, goal, solver=options, breakaway=breakaway,
                                      pool=solver_pool, cancel=cancel)
            return MultiPlan(tuple(pols), plan, time.perf_counter() - t0)
        if policies is None:
            policies = solver_pool.solve(
                ws, forecast, np.asarray(start, float), np.asarray(goal, float), options,
                target_radius_m=breakaway.target_radius_m, airspeed_mps=breakaway.airspeed_mps, cancel=cancel,
            )
    finally:
        if own:
            solver_pool.close()
    fc = forecast.on_grid(ws.grid)
    choice = start_policy(ws, policies, start, goal, breakaway, fc)
    if cancel is not None and cancel():
        raise PolicyCancelled("superseded")
    if on_start is not None:
        on_start(policies, choice)
    plan = plan_breakaway(ws, policies, start, goal, breakaway, start_choice=choice, forecast=fc)
    return MultiPlan(tuple(policies), plan, time.perf_counter() - t0)


#: Reach radius of an intermediate window end point (a breakaway point) when stitching, in cells.
WINDOW_TARGET_CELLS = 1.5
#: A re-plan keeps a window's cached policy (no new solve) when the window's end point moved at most this, cells.
REUSE_TARGET_CELLS = 3.0


def plan_optimal(
    ws: Workspace,
    forecast: Forecast,
    start: object,
    goal: object,
    *,
    solver: SolverOptions,
    breakaway: BreakawayOptions,
    pool: PolicySolver,
    cancel: Any = None,
) -> tuple[list[Policy], BreakawayPlan]:
    """The ``optimal`` breakaway mode: earliest arrival through the forecast (module docstring).

    1. The forward arrival-time field from the start at ``breakaway.start_time_s``
       (:func:`hpf_planner.arrival.arrival_field`) gives the optimal route and where it is when each
       window ends (the window end points) and whether it waits there.
    2. Per window the route flies in, one dense policy of that window's template with the window's end
       point as its target, the goal for the last window: the time-optimal linear PDE (Zermelo) whatever
       ``solver.utility`` says (its other options apply); every free cell's field line reaches the
       window's target.
    3. The plan follows window k's policy from its start to its end point; where the route waits
       (a hold for the next window) the next segment starts when its window opens, elsewhere at once.
       Pass times are flown through the forecast.

    Returns
    -------
    (policies, BreakawayPlan)
        One policy per segment (``Segment.policy`` indexes them); the plan's extras carry
        ``optimal_arrival_s`` (the arrival-time field's own optimum) and ``arrival_field_seconds``.
    """
    from .arrival import arrival_field

    p0 = np.asarray(start, dtype=np.float64).ravel()
    goal_pt = np.asarray(goal, dtype=np.float64).ravel()
    ws.require_free("start", p0)
    ws.require_free("goal", goal_pt)
    fc = forecast.on_grid(ws.grid)
    t0 = float(breakaway.start_time_s)
    va = float(breakaway.airspeed_mps)
    field_ = arrival_field(ws, fc, p0, goal_pt, start_time_s=t0, airspeed_mps=va)
    if not field_.reached:
        raise ValueError(f"the goal {goal_pt.tolist()} cannot be reached from {p0.tolist()} through the forecast")
    h = ws.resolution_m
    legs: list[tuple[int, np.ndarray, np.ndarray, bool]] = []  # (template, from, to, hold before)
    here, hold = p0, False
    for n, wend in enumerate(field_.ends):
        last = n == len(field_.ends) - 1
        target = goal_pt if last else np.asarray(wend.point, dtype=np.float64)
        if not last and np.linalg.norm(target - here) < WINDOW_TARGET_CELLS * h:
            hold = hold or wend.waits  # nothing to fly in this window: the route holds through it
            continue
        legs.append((wend.template, here, target, hold))
        here, hold = target, wend.waits
    # a re-plan reuses a window's cached policy when its end point moved by at most REUSE_TARGET_CELLS
    jobs = [(fc[k], k, a, b, 0.0 if n == len(legs) - 1 else REUSE_TARGET_CELLS * h)
            for n, (k, a, b, _) in enumerate(legs)]
    # the window policies are time-optimal fields whatever the solver's utility: the earliest arrival is a time
    # criterion, and the paper's utility toward a window's end point rides the drift round it (measured 3.05-3.20x
    # the time-dependent optimum on two of the six time-varying benchmark scenarios)
    window_solver = dataclasses.replace(solver, utility="time-optimal", airspeed_mps=va)
    solved = pool.solve_targets(ws, jobs, window_solver, airspeed_mps=va, target_radius_m=breakaway.target_radius_m,
                                cancel=cancel)
    policies = [p for p, _ in solved]
    legs = [(k, a, t, hold) for (k, a, _, hold), (_, t) in zip(legs, solved)]
    pts: list[np.ndarray] = [p0[None]]
    times: list[np.ndarray] = [np.array([t0])]
    tmpl: list[np.ndarray] = []
    segments: list[Segment] = []
    breaks: list[int] = []
    t, here = t0, p0
    status, reached = "reached", True
    for i, ((k, _, target, hold), pol) in enumerate(zip(legs, policies)):
        last = i == len(legs) - 1
        wait = max(0.0, fc.window(k)[0] - t) if hold else 0.0
        t += wait
        radius = breakaway.target_radius_m if last else WINDOW_TARGET_CELLS * h
        res = trace_path(pol.field, ws, here, target, target_radius_m=radius, step_m=breakaway.step_m,
                         max_steps=breakaway.max_steps, drift=pol.template)
        path = np.asarray(res.points, dtype=np.float64).reshape(-1, ws.grid.ndim)
        if path.shape[0] == 0 or np.linalg.norm(path[0] - here) > 1e-9:
            path = np.vstack([here[None], path])
        # a leg the route reaches while it cannot be flown (a gale above the airspeed) is held until the window in
        # which it can: the optimum's wait before a closed gap, counted in the segment's wait
        ptimes, held = fc.fly(path, t, va, hold_impassable=True)
        seg_cost = _segment_numbers(path, pol.template, va)[0]
        offset = sum(len(x) for x in pts) - 1
        end = path.shape[0] - 1
        if end > 0:
            pts.append(path[1:])
            times.append(ptimes[1:])
        tmpl.append(np.full(end, i, dtype=np.int64))
        segments.append(Segment(
            template=k, start_index=offset, end_index=offset + end, start_time_s=t, wait_s=wait + held,
            cost_U=float(np.sum(seg_cost)), length_m=float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))),
            flight_time_s=float(ptimes[-1] - t - held), policy=i,
        ))
        if not res.reached:
            status, reached = f"not-reached: window {k} policy {res.status}", False
            break
        if not last:
            breaks.append(offset + end)
        here, t = path[-1], float(ptimes[-1])
    points = np.vstack(pts)
    point_template = np.concatenate([*tmpl, [len(segments) - 1]])
    return list(policies), BreakawayPlan(
        status=status, reached=reached, mode="optimal", points=points, pass_times_s=np.concatenate(times),
        point_template=point_template[: points.shape[0]], segments=tuple(segments), breakaway_indices=tuple(breaks),
        start_costs=(), cost_U=float(sum(sg.cost_U for sg in segments)),
        length_m=float(sum(sg.length_m for sg in segments)), wait_s=float(sum(sg.wait_s for sg in segments)),
        start_time_s=t0,
        extras={"optimal_arrival_s": field_.goal_arrival_s - t0, "arrival_field_seconds": field_.seconds,
                "policies_reused": pool.cache_hits},
    )
