"""The parameter names each node declares, and the check that a scenario or parameter file uses only those.

rclpy ignores a parameter-file key that the node does not declare, without a word: a key renamed since the
file was written (``cruise_airspeed`` is ``cruise_airspeed_mps`` now) would fly on the default. So
``hpf-mission`` refuses such a file where it enters (``ros_mission.check_inputs``), with one line that names
the node, the key and the closest declared name.

The names come from each node's own parameter table (the one its ``__init__`` declares from); importing a
node module creates no ROS entity. rclpy and :class:`hpf_common.ros.node.ManagedNode` declare a few more on
every node (:data:`ROS_PARAMETERS`). ``qos_overrides.*`` is not among them: rclpy declares those only for
publishers and subscriptions made with ``qos_overriding_options``, and no hpf-nav node makes one, so such a
key would be ignored like any other undeclared one.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Mapping
from functools import cache
from typing import Any

__all__ = ["ROS_PARAMETERS", "SUPERVISOR_PARAMETERS", "declared_parameters", "parameter_name_errors"]

#: Declared on every node: ``use_sim_time`` (rclpy's TimeSource), ``start_type_description_service``
#: (rclpy's type description service), ``autostart`` (ManagedNode).
ROS_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service", "autostart"})

#: The keys of the supervisor's section (``hpf_mission``) that ``hpf-mission`` reads.
SUPERVISOR_PARAMETERS = frozenset({"description", "goal", "time_limit_s", "target_radius_m", "lockstep",
                                   "take_off_along_plan"})

#: node name: (module, attribute) of the table the node declares its parameters from.
_TABLES: dict[str, tuple[str, str]] = {
    "map_node": ("drift_forecast.map_node", "_PARAMS"),
    "forecast_node": ("drift_forecast.forecast_node", "PARAMS"),
    "planner_node": ("hpf_planner.planner_params", "PARAMETERS"),
    "controller_node": ("hpf_controller.controller_node", "PARAMS"),
    "simulator_node": ("hpf_controller.simulator_node", "PARAMS"),
    "mavlink_bridge_node": ("hpf_controller.mavlink_bridge_node", "PARAMS"),
}
_SUPERVISOR = "hpf_mission"
_EVERY_NODE = "/**"


@cache
def declared_parameters(node: str) -> frozenset[str]:
    """Every parameter name ``node`` declares (its table and :data:`ROS_PARAMETERS`); KeyError for another node."""
    if node == _SUPERVISOR:
        return SUPERVISOR_PARAMETERS
    module, attribute = _TABLES[node]
    return frozenset(getattr(importlib.import_module(module), attribute)) | ROS_PARAMETERS


def _unknown(key: str, names: frozenset[str]) -> str:
    close = difflib.get_close_matches(key, sorted(names), n=1)
    return f"'{key}' (did you mean '{close[0]}'?)" if close else f"'{key}' (docs/parameters.md lists the names)"


def parameter_name_errors(parameters: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One sentence per key that no node would read: ``{node: {key: value}}`` as in a ``--params-file``.

    A node's section may hold only what that node declares; ``/**`` (every node) what at least one node
    declares. Sections of nodes that hpf-nav does not run are not checked (``load_scenario`` refuses them).
    """
    problems: list[str] = []
    for node, values in parameters.items():
        if node == _EVERY_NODE:
            anywhere = frozenset().union(*(declared_parameters(n) for n in _TABLES))
            problems += [f"'/**' sets {_unknown(key, anywhere)} that no node declares"
                         for key in values if key not in anywhere]
        elif node in _TABLES or node == _SUPERVISOR:
            names = declared_parameters(node)
            problems += [f"{node} has no parameter {_unknown(key, names)}" for key in values if key not in names]
    return problems
