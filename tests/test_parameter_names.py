"""Every parameter name a shipped scenario or parameter file sets is one its node declares.

rclpy ignores an undeclared key in a parameter file without a word, so a stale name (renamed since, CHANGELOG
issue 21) would fly on the default; ``hpf-mission`` refuses it (``parameter_names``, test_mission_inputs.py).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PARAMETER_FILES = sorted(REPO.glob("src/*/config/*.yaml"))
SCENARIO_FILES = sorted((REPO / "src/hpf_bringup/config/scenarios").glob("*.yaml"))

#: (node, old name, new name) of the issue-21 renames (CHANGELOG 2026-12-21, "parameter names carry their units").
RENAMED = [
    ("planner_node", "cruise_airspeed", "cruise_airspeed_mps"),
    ("planner_node", "target_radius", "target_radius_m"),
    ("planner_node", "inflation_radius", "inflation_radius_m"),
    ("planner_node", "planning_resolution", "planning_resolution_m"),
    ("planner_node", "launch_lookahead", "launch_lookahead_m"),
    ("planner_node", "launch_radius", "launch_radius_m"),
    ("planner_node", "replan_timing_error", "replan_timing_error_s"),
    ("planner_node", "start", "start_m"),
    ("forecast_node", "grid_origin", "grid_origin_m"),
    ("forecast_node", "grid_resolution", "grid_resolution_m"),
    ("forecast_node", "grid_size", "grid_size_m"),
    ("forecast_node", "template_times", "template_times_s"),
    ("simulator_node", "start_x", "start_x_m"),
    ("simulator_node", "start_y", "start_y_m"),
    ("simulator_node", "start_z", "start_z_m"),
    ("simulator_node", "start_heading", "start_heading_rad"),
]


def _sections(path: Path) -> dict[str, dict]:
    doc = yaml.safe_load(path.read_text())
    return {node: section["ros__parameters"] for node, section in doc.items()}


def test_files_found() -> None:
    assert len(PARAMETER_FILES) >= 6 and len(SCENARIO_FILES) >= 9


@pytest.mark.parametrize("path", PARAMETER_FILES + SCENARIO_FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_file_sets_only_declared_names(path: Path) -> None:
    from hpf_bringup.parameter_names import parameter_name_errors

    assert parameter_name_errors(_sections(path)) == []


@pytest.mark.parametrize(("node", "old", "new"), RENAMED, ids=[f"{n}.{o}" for n, o, _ in RENAMED])
def test_old_name_is_refused_with_the_new_one(node: str, old: str, new: str) -> None:
    from hpf_bringup.parameter_names import declared_parameters, parameter_name_errors

    assert new in declared_parameters(node) and old not in declared_parameters(node)
    assert parameter_name_errors({node: {old: 1.0}}) == [f"{node} has no parameter '{old}' (did you mean '{new}'?)"]


def test_every_node_section_and_supervisor() -> None:
    from hpf_bringup.parameter_names import parameter_name_errors

    assert parameter_name_errors({"/**": {"use_sim_time": True, "lockstep": True}}) == []
    assert parameter_name_errors({"/**": {"use_sim_tme": True}}) == [
        "'/**' sets 'use_sim_tme' (did you mean 'use_sim_time'?) that no node declares"]
    assert parameter_name_errors({"hpf_mission": {"time_limit": 10.0}}) == [
        "hpf_mission has no parameter 'time_limit' (did you mean 'time_limit_s'?)"]
    assert parameter_name_errors({"map_node": {"zzz": 1}}) == [
        "map_node has no parameter 'zzz' (docs/parameters.md lists the names)"]
    # qos_overrides.* is declared only for entities made with qos_overriding_options: none here, so it is ignored
    assert parameter_name_errors({"map_node": {"qos_overrides./map.publisher.depth": 1}})


def test_tables_are_what_the_nodes_declare(rclpy_context) -> None:
    """The names the check allows are exactly those each node has once constructed (ROS's own included)."""
    from hpf_bringup.parameter_names import declared_parameters
    from hpf_bringup.ros_mission import node_class
    from hpf_bringup.scenario import MAVLINK_NODE, NODES
    from rclpy.parameter import Parameter

    for pkg, exe, name in (*NODES, MAVLINK_NODE):
        node = node_class(pkg, exe)(context=rclpy_context,
                                    parameter_overrides=[Parameter("autostart", value=False)])
        try:
            assert set(node._parameters) == declared_parameters(name), name
        finally:
            node.destroy_node()
