"""Decode a mission's record (ROS messages) into numbers, then write summary and figures."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from drift_forecast.codec import CodecError, occupancy_from_msg, template_from_msg, voxels_from_msg
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_controller.codec import command_from_msg, odometry_rows
from hpf_planner.codec import guidance_from_msg, path_from_msg

from .report import MissionData, MissionRecord, drift_along, horizontal, summarize, takeoff_index
from .scenario import Scenario

__all__ = ["decode_record", "write_report", "controller_bounds", "odometry_track"]

_LOG = logging.getLogger("hpf_mission")


def decode_record(record: MissionRecord, scenario: Scenario, outcome: str) -> MissionData:
    """Turn the recorded messages into a MissionData (bad messages are skipped with a warning)."""
    goal = np.zeros(3)
    g = scenario.mission.get("goal", [0.0, 0.0])
    goal[: len(g)] = g[:3]
    data = MissionData(goal=goal, outcome=outcome)
    m = record.last("/map")
    if m is not None:
        from hpf_common.workspace import Workspace

        occ = occupancy_from_msg(m)
        data.workspace = Workspace.from_occupancy(occ.grid, occ.data)
        data.occupied = data.workspace.occupied
    m3 = record.last("/map_3d")
    if m3 is not None:
        try:
            data.voxels = voxels_from_msg(m3)
        except (CodecError, ValueError) as exc:
            _LOG.warning("skipping map_3d: %s", exc)
    forecast = Forecast()
    for _, msg in record.all("/drift/templates"):
        try:
            tpl = template_from_msg(msg)
        except (CodecError, ValueError) as exc:
            _LOG.warning("skipping a drift template: %s", exc)
            continue
        forecast = forecast.with_template(tpl)  # a later template with the same stamp replaces the earlier one
    data.templates = list(forecast.templates)  # in time order
    received = record.serialized("/uav/odom")  # bytes or messages: the codec reads both
    kept, rows = odometry_rows([msg for _, msg in received])
    seen: set[float] = set()
    first = []  # a re-sent odometry (the lockstep re-sends an unanswered one): one sample a stamp
    for k, t in enumerate(rows[:, 0].tolist()):
        if t not in seen:
            seen.add(t)
            first.append(k)
    odom_rx = [received[i][0] for i in kept[first]]
    odoms = len(first) > 0
    if odoms:
        rows = rows[first]
        data.odom_t, data.odom_pos, data.odom_vel = rows[:, 0].copy(), rows[:, 1:4].copy(), rows[:, 4:7].copy()
    cmds = []
    seen = set()
    for _, msg in record.serialized("/uav/cmd"):
        try:
            cmd = command_from_msg(msg)
        except ValueError:
            continue
        if cmd.stamp_s in seen:  # the answer to a re-sent odometry, sent again
            continue
        seen.add(cmd.stamp_s)
        cmds.append(cmd)
    if cmds:
        data.cmd_names = tuple(cmds[0].names)
        keep = [c for c in cmds if tuple(c.names) == data.cmd_names]
        data.cmd_t = np.array([c.stamp_s for c in keep])
        data.cmd_values = np.array([c.values for c in keep])
    # the plan the vehicle took off on: the last path (and breakaway points) received before it first moved;
    # re-plans come later (a template window opening re-plans from where the vehicle is then)
    t_off = odom_rx[takeoff_index(data.odom_pos)] if odoms else -np.inf
    plans = [(rx, *path_from_msg(msg)) for rx, msg in record.all("/hpf/path")]
    plans = [p for p in plans if len(p[1]) > 1]
    if plans:
        _, pts, stamps = _take_off_item(plans, t_off)
        data.planned_path, data.planned_times = np.asarray(pts), np.asarray(stamps)
    breaks = record.all("/hpf/breakaway_points")
    if breaks:
        b = _take_off_item(breaks, t_off)[1]
        data.breakaway_points = np.array([[q.position.x, q.position.y, q.position.z] for q in b.poses]).reshape(-1, 3)
    guidance_rx = []
    for rx, msg in record.all("/hpf/guidance"):
        try:
            data.guidance.append(guidance_from_msg(msg))
            guidance_rx.append(rx)
        except (CodecError, ValueError) as exc:
            _LOG.warning("skipping a guidance message: %s", exc)
    if odoms and guidance_rx:
        data.takeoff_guidance = _take_off_item(list(zip(guidance_rx, range(len(guidance_rx)))), t_off)[1]
    active: list[tuple[float, int]] = []
    plans_seen: set[tuple[str, str, str]] = set()  # every status repeats its plan's numbers: one entry a plan
    for rx, msg in record.all("/hpf/status"):
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            data.status_values.update(values)
            for key, val in values.items():
                plan = (values.get("inputs_version", ""), key, val)
                if "solve" in key and "second" in key and plan not in plans_seen:
                    plans_seen.add(plan)
                    try:
                        data.solve_seconds.append(float(val))
                    except ValueError:
                        pass
            try:
                active.append((rx, int(values["active_template"])))
            except (KeyError, ValueError):
                pass
    data.active_templates = _policies_flown(active, t_off)
    return data


def odometry_track(bag: Path) -> np.ndarray:
    """(n, 4) t, x, y, z of a mission bag's ``/uav/odom``, one sample per stamp (a re-sent odometry counts once)."""
    from drift_forecast.bags import read_bag
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message

    rows = {}
    for m in read_bag(bag, topics=["/uav/odom"]):
        msg = deserialize_message(m.data, Odometry)
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        p = msg.pose.pose.position
        rows[round(t, 6)] = (t, p.x, p.y, p.z)
    return np.array([rows[k] for k in sorted(rows)]).reshape(-1, 4)


def _policies_flown(active: list[tuple[float, int]], t_off: float) -> list[int]:
    """The planner's active policy at take-off, then each change after it (plans before take-off were not flown)."""
    before = [a for rx, a in active if rx <= t_off]
    seq = before[-1:] + [a for rx, a in active if rx > t_off]
    return [a for k, a in enumerate(seq) if k == 0 or a != seq[k - 1]]


def _take_off_item(items: list, t_off: float) -> Any:
    """The last (rx, ...) item received by the take-off at ``t_off``, else the first."""
    before = [item for item in items if item[0] <= t_off]
    return before[-1] if before else items[0]


def controller_bounds(scenario: Scenario, names: tuple[str, ...]) -> dict[str, tuple[float, float]]:
    """Control bounds [u-, u+] of the controller's vehicle model (the ones eq. 17 enforces)."""
    from hpf_controller.models import make_model

    model = make_model(str(scenario.node_parameters("controller_node").get("model", "fixed_wing")))
    bounds = {n: (float(lo), float(hi)) for n, lo, hi in zip(model.control_names, model.lower, model.upper)}
    return {n: bounds[n] for n in names if n in bounds}


def write_report(data: MissionData, scenario: Scenario, out_dir: Path, *, draw: bool = True) -> dict[str, Any]:
    """Compute the summary (returned) and draw the paper's figures into ``out_dir``."""
    planner = scenario.node_parameters("planner_node")
    airspeed = float(planner.get("cruise_airspeed_mps", 15.0))
    radius = float(scenario.mission.get("target_radius_m", planner.get("target_radius_m", 25.0)))
    limit = scenario.mission.get("time_limit_s")
    summary = summarize(data, bounds=controller_bounds(scenario, data.cmd_names), airspeed_mps=airspeed,
                        target_radius_m=radius, time_limit_s=None if limit is None else float(limit))
    summary["scenario"] = scenario.name
    if draw:
        try:
            summary["figures"] = [str(p) for p in draw_figures(data, out_dir, summary, scenario)]
        except Exception as exc:  # noqa: BLE001 - a figure must never lose the summary
            _LOG.warning("figures failed: %s", exc)
            summary["figures_error"] = str(exc)
    return summary


def _take_off_point(data: MissionData, scenario: Scenario) -> np.ndarray | None:
    """(x, y) the flight started from: the planner's start, else the first recorded odometry."""
    start = scenario.node_parameters("planner_node").get("start_m")
    if start:
        return np.asarray(start, dtype=np.float64)[:2]
    return data.odom_pos[0, :2].copy() if len(data.odom_pos) else None


def planner_config(scenario: Scenario) -> Any:
    """The planner node's validated configuration for this scenario (its defaults, the scenario's overrides)."""
    from hpf_planner.planner_params import PlannerConfig, default_values

    values = default_values()
    values.update(scenario.node_parameters("planner_node"))
    return PlannerConfig.from_values(values)


def _stitched_plan(data: MissionData, scenario: Scenario) -> tuple[Any, list[np.ndarray]] | None:
    """The take-off plan made again through THE plan pipeline (``hpf_planner.pipeline.plan_mission``).

    The same inputs as the planner node's: the recorded map and templates, the node's parameters
    (defaults and the scenario's), the take-off plan's start point and start time (its first pose and
    stamp). So the figure shows the plan the vehicle was given; ``offline_plan_max_deviation_m`` in the
    summary says how far the recomputed path lies from the recorded one (identical inputs: the solver's
    tolerance, the recorded path's float precision). Also gives what the wire does not carry for
    figures 15/16: each per-template policy's own path from the start.
    """
    from dataclasses import replace

    from hpf_planner.navigation import integrate_path
    from hpf_planner.pipeline import plan_mission
    from hpf_planner.policies import PolicySolver

    if data.workspace is None or len(data.planned_path) < 2 or len(data.planned_times) < 1:
        return None
    cfg = planner_config(scenario)
    ws = data.workspace.resampled(cfg.planning_resolution_m) if cfg.planning_resolution_m > 0 else data.workspace
    start = np.asarray(data.planned_path[0, :2], dtype=np.float64)
    try:
        with PolicySolver(max_workers=1) as pool:
            planned = plan_mission(
                ws, Forecast([horizontal(t) for t in data.forecast]), start, data.goal[:2], solver=cfg.solver,
                breakaway=replace(cfg.breakaway, start_time_s=float(data.planned_times[0])),
                inflation_radius_m=cfg.inflation_radius_m, pool=pool,
            )
    except ValueError as exc:
        _LOG.warning("stitched-path figure: offline plan failed: %s", exc)
        return None
    multi = planned.multi
    candidates = [] if multi.plan.mode == "optimal" else [
        integrate_path(p.field, data.workspace, start, data.goal[:2], drift=p.template).points for p in multi.policies]
    return multi.plan, candidates


def plan_deviation_m(recorded: np.ndarray, recomputed: np.ndarray) -> float:
    """Largest distance (m) between two paths point by point; inf when they differ in length."""
    a, b = np.asarray(recorded)[:, :2], np.asarray(recomputed)[:, :2]
    return float(np.max(np.linalg.norm(a - b, axis=1))) if a.shape == b.shape else float("inf")


def draw_figures(data: MissionData, out_dir: Path, summary: dict[str, Any], scenario: Scenario) -> list[Path]:
    """Every figure the data allows."""
    from . import figures as fig  # matplotlib: only a mission that draws loads it

    out = Path(out_dir)
    if data.voxels is not None:
        return _draw_figures_3d(data, out, summary)
    made: list[Path] = []
    start = _take_off_point(data, scenario)
    goal = data.goal[:2]
    if data.templates:
        tpl0 = data.forecast[0]
        made.append(fig.plot_trajectory_over_drift(out / "trajectory_drift.png", horizontal(tpl0), data.occupied,
                                                       data.odom_pos[:, :2], data.planned_path[:, :2]
                                                       if len(data.planned_path) else None, start, goal))
    if data.guidance:
        gf = data.guidance[0]
        made.append(fig.plot_policy(out / "policy.png", gf.grid, gf.direction, data.occupied, goal))
        made.append(fig.plot_potential(out / "potential.png", gf.grid, gf.potential, data.occupied))
        if data.workspace is not None and data.templates and start is not None:
            fu = _utility(data, start)
            if fu is not None:
                made.append(fig.plot_utility(out / "utility.png", gf.grid, fu, data.occupied))
        if data.workspace is not None and start is not None:
            from hpf_planner.navigation import integrate_path

            flown_on = data.guidance[data.takeoff_guidance]  # the field the vehicle took off on
            # to the point it leads to: the goal, or (optimal mode) its window's end point
            leads_to = goal if flown_on.goal_cell is None else flown_on.grid.points()[
                int(np.ravel_multi_index(tuple(flown_on.goal_cell), flown_on.grid.shape))]
            kin = integrate_path(flown_on, data.workspace, start, leads_to).points
            made.append(fig.plot_dynamic_vs_kinematic(out / "dynamic_vs_kinematic.png", gf.grid, data.occupied,
                                                          data.odom_pos[:, :2], kin))
            d = _distance_to_polyline(data.odom_pos[:, :2], kin)
            if len(d):
                summary["flown_vs_kinematic_mean_m"] = float(d.mean())
                summary["flown_vs_kinematic_max_m"] = float(d.max())
    if len(data.odom_pos) > 2 and data.templates:
        wind = drift_along(data, data.odom_pos[:, :2], data.odom_t)
        made.append(fig.plot_drift_along_trajectory(out / "drift_along_trajectory.png",
                                                    data.odom_t - data.odom_t[0], data.odom_pos, wind))
    if len(data.planned_path) and data.guidance:
        stitched = _stitched_plan(data, scenario) if len(data.templates) > 1 else None
        if stitched is not None:
            plan, candidates = stitched
            summary["offline_plan"] = {"segments": [sg.as_dict() for sg in plan.segments],
                                       "breakaway_points": plan.breakaway_points.tolist(), "cost_U": plan.cost_U,
                                       "arrival_time_s": plan.arrival_time_s, "wait_s": plan.wait_s}
            summary["offline_plan_max_deviation_m"] = plan_deviation_m(data.planned_path, plan.points)
            made.append(fig.plot_stitched_path(out / "stitched_path.png", data.guidance[0].grid, data.occupied,
                                               plan.points[:, :2], [sg.as_dict() for sg in plan.segments],
                                               plan.breakaway_points[:, :2].reshape(-1, 2), candidates,
                                               start=plan.points[0], goal=goal))
        else:
            segs = [{"template": 0, "start_index": 0, "end_index": len(data.planned_path) - 1}]
            made.append(fig.plot_stitched_path(out / "stitched_path.png", data.guidance[0].grid, data.occupied,
                                               data.planned_path[:, :2], segs, data.breakaway_points[:, :2],
                                               start=data.planned_path[0], goal=goal))
    if len(data.cmd_t):
        made.append(_plot_controls(data, out, summary))
    return made


def _plot_controls(data: MissionData, out: Path, summary: dict[str, Any]) -> Path:
    """The controls against the bounds the summary gives them (fig. 20)."""
    from . import figures as fig

    bounds = [summary["controls"].get(n, {}) for n in data.cmd_names]
    lo = np.array([b.get("lower_bound", np.nan) for b in bounds])
    hi = np.array([b.get("upper_bound", np.nan) for b in bounds])
    return fig.plot_controls(out / "controls.png", data.cmd_t - data.cmd_t[0], data.cmd_names, data.cmd_values, lo, hi)


def _layer_at(grid: Any, z_m: float) -> int:
    """The index of the 3-D grid's layer that holds height ``z_m`` (clamped to the grid)."""
    return int(np.clip((z_m - grid.origin[2]) // grid.spacing_m[2], 0, grid.shape[0] - 1))


def _draw_figures_3d(data: MissionData, out: Path, summary: dict[str, Any]) -> list[Path]:
    """A 3-D mission's figures (the paper's figures 18-20).

    The 3-D trajectory over the terrain, the altitude profile over the ground, the xy track over the drift and the
    terrain at the flight's mean altitude, the drift along it, the controls.
    """
    from . import figures as fig

    vm, pos = data.voxels, data.odom_pos
    made: list[Path] = []
    plan = data.planned_path if len(data.planned_path) and data.planned_path.shape[1] == 3 else None
    if len(pos) > 1:
        made.append(fig.plot_trajectory_3d(out / "trajectory_3d.png", vm.grid, vm.ground_m, pos, plan, data.goal))
        made.append(fig.plot_altitude_profile(out / "altitude_profile.png", vm.grid, vm.ground_m, pos, plan))
    if data.templates and len(pos):
        tpl = data.forecast[0]
        if tpl.grid.ndim == 3:  # the layer at the flight's mean altitude
            g = tpl.grid
            k = _layer_at(g, float(pos[:, 2].mean()))
            from hpf_common.grid import GridSpec

            tpl = DriftTemplate(GridSpec(g.origin[:2], g.spacing_m[:2], g.shape[1:]), tpl.components[:2, k],
                                tpl.valid_from_s, tpl.name)
        g = vm.grid
        layer = _layer_at(g, float(pos[:, 2].mean()))
        made.append(fig.plot_trajectory_over_drift(
            out / "trajectory_drift.png", tpl, np.asarray(vm.occupied[layer]), pos[:, :2],
            None if plan is None else plan[:, :2], pos[0, :2], data.goal[:2],
            title=f"Track over the drift and the terrain (grey) at {g.origin[2] + (layer + 0.5) * g.spacing_m[2]:.0f} m"
            " (fig. 19)"))
        wind = Forecast(data.templates).sample(pos, data.odom_t)
        made.append(fig.plot_drift_along_trajectory(out / "drift_along_trajectory.png", data.odom_t - data.odom_t[0],
                                                    pos, wind))
    if len(data.cmd_t):
        made.append(_plot_controls(data, out, summary))
    return made


def _utility(data: MissionData, start: np.ndarray) -> np.ndarray | None:
    """Fu of the first template's policy (recomputed with the core solver: the figure-10 field)."""
    from hpf_planner.solver import SolverOptions, solve_potential

    try:
        sol = solve_potential(data.workspace, horizontal(data.forecast[0]), tuple(start), tuple(data.goal[:2]),
                              SolverOptions())
    except ValueError as exc:
        _LOG.warning("utility figure skipped: %s", exc)
        return None
    return sol.conductance


def _distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point to the nearest point of a densely sampled polyline."""
    if len(points) == 0 or len(line) == 0:
        return np.zeros(0)
    from scipy.spatial import cKDTree

    seg = np.diff(line, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / 0.5).astype(int))
    dense = np.concatenate([line[:-1][i] + np.outer(np.arange(k) / k, seg[i]) for i, k in enumerate(n)]
                           + [line[-1:]]) if len(line) > 1 else line
    d, _ = cKDTree(dense).query(points)
    return d
