"""Mission record, summary and figures (ROS-free).

``MissionRecord`` keeps what the supervisor received, per topic, in arrival order.
``MissionData`` is the decoded, numpy form of a run; ``summarize`` turns it into the
numbers of ``summary.json`` and ``draw_figures`` into the paper's figures.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast

__all__ = ["MissionRecord", "MissionData", "drift_along", "summarize", "horizontal", "output_paths"]


class MissionRecord:
    """Thread-safe store of (time, message) per topic.

    A message may come in serialized (``add`` with a ``decode`` callable): it is decoded the first time it is read,
    so the lockstep's many messages nobody reads during the flight (``/clock``, ``uav/cmd``) cost no decoding then.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[str, list[list[Any]]] = defaultdict(list)  # [t, message or serialized bytes, decode]
        self._types: dict[str, str] = {}

    def add(self, topic: str, type_name: str, msg: Any, t_s: float,
            decode: Callable[[Any], Any] | None = None) -> None:
        """Append one message (``msg`` the serialized bytes when ``decode`` is given)."""
        with self._lock:
            self._items[topic].append([t_s, msg, decode, msg if decode is not None else None])
            self._types[topic] = type_name

    @staticmethod
    def _decoded(item: list[Any]) -> Any:
        if item[2] is not None:
            item[1], item[2] = item[2](item[1]), None
        return item[1]

    def last(self, topic: str) -> Any | None:
        """Most recent message on ``topic`` or None."""
        with self._lock:
            items = self._items.get(topic)
            return self._decoded(items[-1]) if items else None

    def all(self, topic: str) -> list[tuple[float, Any]]:
        """Every (time, message) received on ``topic``."""
        with self._lock:
            return [(item[0], self._decoded(item)) for item in self._items.get(topic, ())]

    def serialized(self, topic: str) -> list[tuple[float, Any]]:
        """Every (time, message) on ``topic``: the serialized bytes of those that came in serialized, none decoded.

        For readers that take bytes (the ``uav/odom`` and ``uav/cmd`` codecs read them with ``struct``).
        """
        with self._lock:
            return [(item[0], item[3] if item[3] is not None else item[1]) for item in self._items.get(topic, ())]

    def counts(self) -> dict[str, int]:
        """Messages per topic."""
        with self._lock:
            return {t: len(v) for t, v in self._items.items()}

    def types(self) -> dict[str, str]:
        """Type name per topic."""
        with self._lock:
            return dict(self._types)


@dataclass
class MissionData:
    """A run in numbers (decoded from the record)."""

    goal: np.ndarray
    occupied: np.ndarray | None = None
    workspace: Any = None  # hpf_common.workspace.Workspace
    voxels: Any = None  # hpf_common.workspace.VoxelMap of map_3d (a 3-D mission)
    templates: list[DriftTemplate] = field(default_factory=list)
    odom_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    odom_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    odom_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cmd_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cmd_names: tuple[str, ...] = ()
    cmd_values: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    planned_path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    planned_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    breakaway_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    guidance: list[GuidanceField] = field(default_factory=list)
    #: index in ``guidance`` of the field the vehicle took off on (the last received before it first moved)
    takeoff_guidance: int = 0
    solve_seconds: list[float] = field(default_factory=list)
    status_values: dict[str, str] = field(default_factory=dict)
    active_templates: list[int] = field(default_factory=list)  # the planner's active policy, each change in order
    outcome: str = ""

    @property
    def forecast(self) -> Forecast:
        """``templates`` in time, which holds when (``hpf_common.timeline``: the first before the first stamp)."""
        return Forecast(self.templates)


def drift_along(data: MissionData, points: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(n, 2) horizontal drift at each (x, y) point at its time, in the template that holds then (Forecast rule)."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
    if not data.templates:
        return np.zeros((len(pts), 2))
    return Forecast([horizontal(t) for t in data.forecast]).sample(pts, np.asarray(times, dtype=np.float64))


def takeoff_index(positions: np.ndarray) -> int:
    """Index of the take-off sample: the last before the vehicle first moves (0 if it never does).

    The simulator may hold the vehicle on the launcher, its clock running, until the controller's
    first command (``simulator_node hold_until_command``); the flight starts when it leaves.
    """
    pos = np.asarray(positions, dtype=np.float64)
    moved = np.flatnonzero(np.linalg.norm(pos - pos[0], axis=1) > 1e-6) if len(pos) else np.zeros(0, dtype=int)
    return max(int(moved[0]) - 1, 0) if moved.size else 0


def _cost_by_template(points: np.ndarray, times: np.ndarray, data: MissionData, airspeed_mps: float) -> float:
    """Cost U (eq. 2 + 3, K = 1) of a timed path, each leg in the template that holds when it is flown.

    A leg is flown up to its end point's time (after a planned wait its start point still carries the
    time before the wait), so runs of legs are grouped by the template that holds at their end times
    (:meth:`Forecast.indices_at`). (n, 3) points of a 3-D mission are costed in 3-D: in the 3-D template (a 2-D
    one extruded over the voxels with w = 0), the angle between the 3-D drift and the 3-D leg.
    """
    from hpf_planner.metrics import segment_costs

    cost = 0.0
    three_d = points.shape[1] == 3 and data.voxels is not None
    if not data.templates or (data.workspace is None and not three_d) or len(points) < 2:
        return cost
    forecast = data.forecast
    legs = forecast.indices_at(np.asarray(times, dtype=np.float64)[1:])  # leg k: points k -> k + 1
    cuts = np.flatnonzero(np.diff(legs)) + 1
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(legs)]):  # legs lo .. hi - 1
        tpl = forecast[int(legs[lo])]
        if not three_d:
            tpl = horizontal(tpl)
        elif tpl.grid.ndim == 2:
            tpl = tpl.on_grid(data.voxels.grid)
        cost += float(segment_costs(points[lo: hi + 1], tpl).sum())
    return cost


def summarize(data: MissionData, *, bounds: dict[str, tuple[float, float]], airspeed_mps: float,
              target_radius_m: float, time_limit_s: float | None = None) -> dict[str, Any]:
    """The numbers of ``summary.json``.

    Cost U is eq. 2 with eq. 3 (K = 1) along the FLOWN path, each piece in the template
    valid when it was flown. The planned numbers are the take-off plan's (the plan the vehicle took
    off on): its flight time is the planner's own (last pass time less the first, a planned wait
    included), its cost U each piece in the template valid at its pass time.
    """
    from hpf_planner.metrics import path_metrics

    out: dict[str, Any] = {"outcome": data.outcome, "reached": data.outcome == "reached"}
    pos, odom_t = data.odom_pos, data.odom_t
    if len(pos):
        # the flight ends at the first sample inside the target radius (the samples the recorder got after it, while
        # the mission stopped, are not part of it: the numbers do not depend on how fast the mission stops)
        inside = np.flatnonzero(np.hypot(*(data.goal[:2, None] - pos[:, :2].T)) <= target_radius_m)
        if inside.size:
            pos, odom_t = pos[: inside[0] + 1], odom_t[: inside[0] + 1]
        elif time_limit_s is not None:  # ... or at the first past the time limit (the supervisor's rule)
            over = np.flatnonzero(odom_t - odom_t[0] > time_limit_s)
            if over.size:
                pos, odom_t = pos[: over[0] + 1], odom_t[: over[0] + 1]
        dist = float(np.hypot(*(data.goal[:2] - pos[-1, :2])))
        out["final_distance_to_goal_m"] = dist
        out["reached"] = out["reached"] or dist <= target_radius_m
        t_off = float(odom_t[takeoff_index(pos)])
        out["time_to_target_s"] = float(odom_t[-1] - t_off) if out["reached"] else None
        out["flown_time_s"] = float(odom_t[-1] - t_off)
        steps = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
        out["path_length_m"] = float(steps.sum())
        out["cost_U"] = _cost_by_template(pos[:, :2], odom_t, data, airspeed_mps)
        if data.workspace is not None:
            from hpf_common.interpolate import interpolate

            clear = data.workspace.clearance_m()
            out["min_clearance_m"] = float(np.min(interpolate(data.workspace.grid, clear, pos[:, :2])))
        if data.voxels is not None:
            out.update(terrain_numbers(data.voxels, pos))
            out["path_length_3d_m"] = float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())
            out["cost_U"] = _cost_by_template(pos, odom_t, data, airspeed_mps)  # eq. 2 along the 3-D path
        out["final_altitude_m"] = float(pos[-1, 2])
        out["max_altitude_m"] = float(pos[:, 2].max())
        out["min_altitude_m"] = float(pos[:, 2].min())
    plan, times = data.planned_path, data.planned_times
    if len(plan) > 1 and data.voxels is not None:
        out["planned_path_length_m"] = float(np.linalg.norm(np.diff(plan, axis=0), axis=1).sum())
        out["planned_max_altitude_m"] = float(plan[:, 2].max())
        if len(times) == len(plan) and np.all(np.isfinite(times)) and times[-1] > times[0]:
            out["planned_cost_U"] = _cost_by_template(plan, times, data, airspeed_mps)
            out["flight_time_s"] = out["planned_arrival_s"] = float(times[-1] - times[0])
            if out.get("reached") and len(odom_t):
                out["flown_arrival_s"] = float(odom_t[-1] - times[0])
    elif len(plan) > 1 and data.templates and data.workspace is not None:
        out["planned_path_length_m"] = float(np.linalg.norm(np.diff(plan[:, :2], axis=0), axis=1).sum())
        if (len(times) == len(plan) and np.all(np.isfinite(times)) and np.all(np.diff(times) >= 0)
                and times[-1] > times[0]):
            # the planner's own pass times: each segment through its template's wind, a planned wait included
            out["planned_cost_U"] = _cost_by_template(plan[:, :2], times, data, airspeed_mps)
            out["flight_time_s"] = float(times[-1] - times[0])
            # the take-off plan's arrival (from its start, waits included) against the flown one on the same clock
            out["planned_arrival_s"] = out["flight_time_s"]
            if out.get("reached") and len(odom_t):
                out["flown_arrival_s"] = float(odom_t[-1] - times[0])
        else:  # no pass times: through the first template's wind
            m = path_metrics(plan[:, :2], horizontal(data.forecast[0]), data.workspace, airspeed_mps=airspeed_mps)
            out["planned_cost_U"] = m.cost_U
            out["flight_time_s"] = m.flight_time_s if np.isfinite(m.flight_time_s) else None
    controls = {}
    t_end = float(odom_t[-1]) if len(pos) else np.inf
    keep = data.cmd_t <= t_end + 1e-9 if len(data.cmd_t) else np.zeros(0, dtype=bool)
    for k, name in enumerate(data.cmd_names):
        col = data.cmd_values[keep, k]
        lo, hi = bounds.get(name, (-np.inf, np.inf))
        controls[name] = {
            "max_abs": float(np.max(np.abs(col))) if len(col) else None,
            "min": float(col.min()) if len(col) else None,
            "max": float(col.max()) if len(col) else None,
            "lower_bound": float(lo), "upper_bound": float(hi),
            "within_bounds": bool(np.all((col >= lo - 1e-9) & (col <= hi + 1e-9))),
        }
    out["controls"] = controls
    out["all_controls_within_bounds"] = all(c["within_bounds"] for c in controls.values()) if controls else None
    out["planner_solve_seconds"] = data.solve_seconds
    # switches the planner made between policies (breakaway points passed, re-plans onto another policy); the
    # last plan's own breakaway points are left once the vehicle is past them, so they count only what is ahead
    out["breakaway_switches"] = max(len(data.active_templates) - 1, 0)
    out["policies_flown"] = list(data.active_templates)
    out["planned_breakaway_points"] = int(len(data.breakaway_points))
    out["guidance_messages"] = len(data.guidance)
    out["templates"] = len(data.templates)
    return out


def terrain_numbers(voxels: Any, positions: np.ndarray) -> dict[str, Any]:
    """A 3-D flight over the voxels (``VoxelMap``) in numbers.

    The least 3-D clearance to an occupied voxel or the map's faces (trilinear in the voxels' clearance), the least
    height above the terrain of the column flown over, and how many samples lie at or below it (0 for a flight that
    never touched the ground).
    """
    from hpf_common.interpolate import interpolate
    from hpf_common.workspace import Workspace

    pos = np.atleast_2d(np.asarray(positions, dtype=np.float64))
    grid = voxels.grid
    clear = Workspace(grid, voxels.occupied).clearance_m()
    cell = np.clip(((pos[:, :2] - np.asarray(grid.origin[:2])) // np.asarray(grid.spacing_m[:2])).astype(int), 0,
                   np.asarray(grid.shape[:0:-1]) - 1)
    agl = pos[:, 2] - np.asarray(voxels.ground_m)[cell[:, 1], cell[:, 0]]
    return {"min_clearance_m": float(np.min(interpolate(grid, clear, pos))),
            "min_height_above_ground_m": float(agl.min()), "samples_at_or_below_ground": int(np.sum(agl <= 0.0))}


def horizontal(tpl: DriftTemplate) -> DriftTemplate:
    """Horizontal slice of a 3-D template (the planner's x-y problem)."""
    if tpl.grid.ndim == 2:
        return tpl
    from hpf_common.grid import GridSpec

    g = GridSpec(tpl.grid.origin[:2], tpl.grid.spacing_m[:2], tpl.grid.shape[1:])
    return DriftTemplate(g, tpl.components[:2, 0], tpl.valid_from_s, tpl.name)


def output_paths(out_dir: Path) -> dict[str, Path]:
    """Where every artefact of a mission goes."""
    out_dir = Path(out_dir)
    return {
        "summary": out_dir / "summary.json",
        "bag": out_dir / "bag",
        "params": out_dir / "params.yaml",
        "log": out_dir / "mission.log",
    }
