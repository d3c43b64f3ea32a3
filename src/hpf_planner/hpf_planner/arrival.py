"""Earliest arrival through a time-varying forecast: the forward arrival-time field (breakaway ``optimal``).

The vehicle leaves the start X_s at time t_0 and flies at its cruise airspeed through the forecast's
templates, each holding in its window ``[T_k, T_{k+1})`` (:class:`hpf_common.timeline.Forecast`).
The forward arrival-time field A(x) is the earliest time the vehicle can be at x. It is causal: the
time at x depends only on earlier times, so one ordered sweep through the windows computes it:

* Discretisation: the 16-connected grid graph over free cells with exact Zermelo edge times
  (``time_optimal._edge_graph``: edge a -> b takes ``L/2 (1/g_a + 1/g_b)``, g the ground speed
  along the edge; an edge whose segment touches an obstacle, or that cannot be flown, is absent).
  An edge is flown in the template that holds when it is STARTED.
* Waiting is allowed: in a wind that is constant within a window, waiting pays off only until the
  next switch time, so a node reached at A(a) < T_k may depart at T_k.
* Window k is one static multi-source Dijkstra (scipy's compiled one) in template k: every node
  reached so far is a source, departing at ``max(A(a), T_k)`` (a virtual root with edge weights
  ``max(A(a), T_k) - T_k``). Nodes reached before T_{k+1} are final (their paths depart inside the
  window); one vectorised relaxation then gives the nodes reached by an edge started before T_{k+1}
  and finished after it (they become sources of window k+1 with their own offsets). The arrival
  function is FIFO (waits are allowed), so this label-setting sweep is exact for the discretisation.

The optimal route is read off the predecessor tree; its position at each window's end T_{k+1} is the
window's end point (a breakaway point chosen by the optimum, not by comparing cost maps), and whether
the route WAITS there says whether the vehicle should hold for the next window. The planner then
solves, per window, a dense policy toward that end point (:func:`hpf_planner.breakaway.plan_optimal`).
No rclpy here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from hpf_common.grid import GridSpec
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace
from scipy.sparse.csgraph import dijkstra

from .time_optimal import _OFFSETS_16, _edge_graph, _prepare_wind

__all__ = ["ArrivalField", "WindowEnd", "arrival_field", "WAIT_MIN_S"]

#: A route that stays at a node for less than this before departing is not "waiting" (s).
WAIT_MIN_S = 0.5
#: Virtual-root edge weight added to every source (scipy drops explicit zero-weight edges).
_EPS = 1e-9


@dataclass(frozen=True)
class WindowEnd:
    """Where the optimal route is when a window ends.

    Attributes
    ----------
    template : int
        The window (template index) that ends.
    time_s : float
        T_{k+1}, or the arrival at the goal for the last window flown.
    node : int
        Flat cell index of the route's node at (or first after) that time.
    point : ndarray
        (2,) the node's cell centre (a free cell: the next window's policy starts here).
    waits : bool
        The route holds at this node until the next window opens (a true wait, >= WAIT_MIN_S).
    """

    template: int
    time_s: float
    node: int
    point: np.ndarray
    waits: bool


@dataclass(frozen=True, eq=False)
class ArrivalField:
    """The forward arrival-time field and the optimal route through it.

    Attributes
    ----------
    arrival_s : ndarray
        (ny, nx) earliest time at each cell (inf: not reached; on the forecast's clock).
    start_time_s : float
    start_index, goal_index : tuple of int
    route : ndarray
        (m,) flat cell indices start .. goal of the optimal route (empty if the goal is not reached).
    route_arrival_s, route_departure_s : ndarray
        (m,) arrival at and departure from each route node (the goal's departure = its arrival).
    ends : tuple of WindowEnd
        One per window the route flies in, in time order; the last is at the goal.
    seconds : float
        Wall time of the sweep, s.
    """

    arrival_s: np.ndarray
    start_time_s: float
    start_index: tuple[int, int]
    goal_index: tuple[int, int]
    route: np.ndarray
    route_arrival_s: np.ndarray
    route_departure_s: np.ndarray
    ends: tuple[WindowEnd, ...]
    seconds: float

    @property
    def reached(self) -> bool:
        """The goal is reachable."""
        return self.route.size > 0

    @property
    def goal_arrival_s(self) -> float:
        """Earliest arrival at the goal (forecast clock), inf when unreachable."""
        return float(self.arrival_s[self.goal_index])

    @property
    def wait_s(self) -> float:
        """Total time the optimal route holds."""
        return float(np.sum(self.route_departure_s - self.route_arrival_s))


def _cell(ws: Workspace, point: np.ndarray, what: str) -> tuple[int, int]:
    idx = ws.require_free(what, point)
    return int(idx[0]), int(idx[1])


def arrival_field(
    ws: Workspace,
    forecast: Forecast,
    start: object,
    goal: object,
    *,
    start_time_s: float = 0.0,
    airspeed_mps: float = 15.0,
    stop_at_goal: bool = True,
    wind_clip_ratio: float = math.inf,
) -> ArrivalField:
    """Forward arrival-time field from ``start`` at ``start_time_s`` through ``forecast`` (module docstring).

    Parameters
    ----------
    ws : Workspace
        2-D obstacles (the planning grid).
    forecast : Forecast
        Templates in time order; put on ``ws.grid`` here (cached by the Forecast).
    start, goal : array_like
        Free world points.
    start_time_s : float
        When the vehicle is at the start (forecast clock).
    airspeed_mps : float
        Cruise airspeed, > 0.
    stop_at_goal : bool
        Stop the sweep once the goal is final (cells reached later keep inf).
    wind_clip_ratio : float
        Wind above this fraction of the airspeed is scaled down to it (default: none: an edge that
        cannot be flown in a window, e.g. against a gale above the airspeed, is absent there, and the
        route waits for a window where it can be flown).

    Returns
    -------
    ArrivalField
    """
    t_wall = time.perf_counter()
    if ws.grid.ndim != 2:
        raise ValueError(f"the optimal breakaway mode is 2-D only, got a {ws.grid.ndim}-D workspace")
    if not forecast:
        raise ValueError("no drift templates to plan with")
    if not (math.isfinite(airspeed_mps) and airspeed_mps > 0):
        raise ValueError(f"airspeed_mps must be finite and > 0, got {airspeed_mps!r}")
    t0 = float(start_time_s)
    if not math.isfinite(t0):
        raise ValueError(f"start_time_s must be finite, got {start_time_s!r}")
    s_rc = _cell(ws, np.asarray(start, dtype=np.float64).ravel(), "start")
    g_rc = _cell(ws, np.asarray(goal, dtype=np.float64).ravel(), "goal")
    grid = ws.grid
    ny, nx = grid.shape
    n = ny * nx
    s_flat, g_flat = s_rc[0] * nx + s_rc[1], g_rc[0] * nx + g_rc[1]
    free = np.asarray(ws.free, dtype=bool)
    fc = forecast.on_grid(grid)
    bounds = fc.bounds
    k0 = fc.index_at(t0)

    label = np.full(n, np.inf)
    pred = np.full(n, -1, dtype=np.int64)
    depart = np.full(n, np.nan)  # departure time from pred[b] on the way to b
    label[s_flat] = t0
    for k in range(k0, len(fc)):
        t_open = t0 if k == k0 else float(bounds[k])
        t_end = float(bounds[k + 1])
        wind, *_ = _prepare_wind(fc[k], grid, free, float(airspeed_mps), wind_clip_ratio)
        graph = _edge_graph(grid, free, wind, float(airspeed_mps), _OFFSETS_16).tocoo()
        src = np.flatnonzero(np.isfinite(label))
        offset = np.maximum(label[src], t_open) - t_open + _EPS
        root = n
        rows = np.concatenate([graph.row, np.full(src.size, root)])
        cols = np.concatenate([graph.col, src])
        data = np.concatenate([graph.data, offset])
        aug = sp.csr_matrix((data, (rows, cols)), shape=(n + 1, n + 1))
        limit = (t_end - t_open) + _EPS if math.isfinite(t_end) else np.inf
        dist, p = dijkstra(aug, directed=True, indices=root, return_predecessors=True, limit=limit)
        dist = dist[:n] - _EPS
        p = p[:n]
        here = t_open + dist  # departure-capable time of each node in window k (>= its label)
        # nodes first reached (or reached earlier) inside the window through a window-k edge
        better = (here < label - 1e-12) & (p >= 0) & (p < n)
        pred[better] = p[better]
        depart[better] = here[p[better]]
        label[better] = here[better]
        if not math.isfinite(t_end):
            break
        # edges started inside the window and finished after it
        ok = np.isfinite(here[graph.row])
        cand = here[graph.row[ok]] + graph.data[ok]
        dst, srcn = graph.col[ok], graph.row[ok]
        over = cand >= t_end
        cand, dst, srcn = cand[over], dst[over], srcn[over]
        if cand.size:
            order = np.lexsort((cand, dst))
            first = np.ones(order.size, dtype=bool)
            first[1:] = dst[order][1:] != dst[order][:-1]
            sel = order[first]
            d, c, a = dst[sel], cand[sel], srcn[sel]
            imp = c < label[d] - 1e-12
            d, c, a = d[imp], c[imp], a[imp]
            label[d] = c
            pred[d] = a
            depart[d] = here[a]
        if stop_at_goal and label[g_flat] < t_end:
            break

    route, arr, dep = _backtrack(label, pred, depart, s_flat, g_flat)
    ends = _window_ends(fc, grid, route, arr, dep, k0)
    return ArrivalField(
        arrival_s=label.reshape(grid.shape), start_time_s=t0, start_index=s_rc, goal_index=g_rc, route=route,
        route_arrival_s=arr, route_departure_s=dep, ends=ends, seconds=time.perf_counter() - t_wall,
    )


def _backtrack(
    label: np.ndarray, pred: np.ndarray, depart: np.ndarray, s: int, g: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not np.isfinite(label[g]):
        return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0)
    nodes = [g]
    deps = [float(label[g])]
    while nodes[-1] != s:
        b = nodes[-1]
        a = int(pred[b])
        if a < 0 or len(nodes) > label.size:
            raise RuntimeError("arrival field: broken predecessor chain")
        deps.append(float(depart[b]))
        nodes.append(a)
    route = np.array(nodes[::-1], dtype=np.int64)
    dep = np.array(deps[::-1])
    return route, label[route].astype(np.float64), dep


def _window_ends(
    fc: Forecast, grid: GridSpec, route: np.ndarray, arr: np.ndarray, dep: np.ndarray, k0: int
) -> tuple[WindowEnd, ...]:
    if route.size == 0:
        return ()
    centres = grid.points()[route]
    bounds = fc.bounds
    t_goal = float(arr[-1])
    ends: list[WindowEnd] = []
    for k in range(k0, len(fc)):
        t_end = float(bounds[k + 1])
        if t_end >= t_goal:
            ends.append(WindowEnd(k, t_goal, int(route[-1]), centres[-1], False))
            break
        # the first node the route is at, at or after t_end: a node it waits at over t_end, else the
        # first node it arrives at after t_end
        at = np.flatnonzero((arr <= t_end) & (dep >= t_end))
        if at.size:
            i = int(at[0])
            waits = bool(dep[i] - arr[i] >= WAIT_MIN_S)
        else:
            i = int(np.searchsorted(arr, t_end, side="left"))
            waits = False
        ends.append(WindowEnd(k, t_end, int(route[i]), centres[i], waits))
    return tuple(ends)
