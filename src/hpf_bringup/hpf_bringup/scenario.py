"""Mission scenarios: ROS 2 parameter YAML files with one section per node.

A scenario file is an ordinary ``--params-file`` (``<node>: ros__parameters: ...``,
``/**`` for parameters every node shares) plus the section ``hpf_mission`` that the
mission supervisor reads (goal, time limit, description). ``$(find-pkg-share PKG)``
in string values is replaced by the package's share folder, as launch_ros does with
``ParameterFile(allow_substs=True)``, so the same file serves ``hpf-mission``, the
launch file and the compose services.
"""

from __future__ import annotations

import copy
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "NODES",
    "Scenario",
    "ScenarioError",
    "share_dir",
    "scenario_dir",
    "list_scenarios",
    "load_scenario",
]

#: (package, executable, node name) of every node a mission runs, in start order.
NODES: tuple[tuple[str, str, str], ...] = (
    ("drift_forecast", "map_node", "map_node"),
    ("drift_forecast", "forecast_node", "forecast_node"),
    ("hpf_planner", "planner_node", "planner_node"),
    ("hpf_controller", "controller_node", "controller_node"),
    ("hpf_controller", "simulator_node", "simulator_node"),
)
MAVLINK_NODE = ("hpf_controller", "mavlink_bridge_node", "mavlink_bridge_node")
SUPERVISOR = "hpf_mission"

_SUBST = re.compile(r"\$\(find-pkg-share ([A-Za-z0-9_]+)\)")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the problem."""


def share_dir(package: str) -> Path:
    """The share folder of ``package``: the ament index when sourced, else the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(package))
    except (LookupError, ValueError, OSError, ImportError):
        pass
    try:
        module = __import__(package)
        src = Path(module.__file__).resolve().parents[1]  # type: ignore[arg-type]
        if (src / "package.xml").is_file():
            return src
    except ImportError:
        pass
    candidate = Path(sys.prefix) / "share" / package
    if candidate.is_dir():
        return candidate
    raise ScenarioError(f"package '{package}' not found (no ament index entry, source tree or {candidate})")


def scenario_dir() -> Path:
    """Folder of the built-in scenario files."""
    return share_dir("hpf_bringup") / "config" / "scenarios"


def list_scenarios() -> list[str]:
    """Names of the built-in scenarios."""
    return sorted(p.stem for p in scenario_dir().glob("*.yaml"))


def _substitute(value: Any) -> Any:
    if isinstance(value, str):
        return _SUBST.sub(lambda m: str(share_dir(m.group(1))), value)
    if isinstance(value, list):
        return [_substitute(v) for v in value]
    if isinstance(value, dict):
        return {k: _substitute(v) for k, v in value.items()}
    return value


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario: per-node parameters (substituted) and the supervisor's settings."""

    name: str
    path: Path
    parameters: dict[str, dict[str, Any]]
    description: str = ""
    mission: dict[str, Any] = field(default_factory=dict)

    def node_parameters(self, node: str) -> dict[str, Any]:
        """The node's own parameters merged over the ``/**`` ones."""
        merged = dict(self.parameters.get("/**", {}))
        merged.update(self.parameters.get(node, {}))
        return merged

    def with_overrides(self, overrides: dict[str, dict[str, Any]]) -> "Scenario":
        """A copy with ``{node: {param: value}}`` applied."""
        params = copy.deepcopy(self.parameters)
        for node, values in overrides.items():
            params.setdefault(node, {}).update(values)
        sim = overrides.get("simulator_node", {})
        if "start_x_m" in sim and "start_y_m" in sim:
            planner = params.setdefault("planner_node", {})
            planner["start_m"] = _planner_start(planner, {**params.get("simulator_node", {}), **sim})
        mission = dict(self.mission)
        mission.update(overrides.get(SUPERVISOR, {}))
        return Scenario(self.name, self.path, params, self.description, mission)

    def write_params_file(self, path: Path) -> Path:
        """Write the effective parameters as a ``--params-file`` every node reads."""
        doc = {node: {"ros__parameters": values} for node, values in self.parameters.items()}
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
        return path


def _planner_start(planner: dict[str, Any], sim: dict[str, Any]) -> list[float]:
    """The planner's ``start_m`` from the simulator's start: [x, y], with ``dimensions`` 3 [x, y, z]."""
    start = [float(sim["start_x_m"]), float(sim["start_y_m"])]
    if int(planner.get("dimensions", 2)) == 3:
        start.append(float(sim.get("start_z_m", 50.0)))  # simulator_node's default start altitude
    return start


def load_scenario(name_or_path: str) -> Scenario:
    """Load a built-in scenario by name or a scenario YAML file by path.

    Raises
    ------
    ScenarioError
        Unknown name, unreadable file, YAML error, or a section without ``ros__parameters``.
    """
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml") or os.sep in name_or_path:
        path = candidate
    else:
        path = scenario_dir() / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ScenarioError(f"unknown scenario '{name_or_path}' (built-in: {', '.join(list_scenarios())})")
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {path}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "syntax error"
        raise ScenarioError(f"scenario file {path} is not valid YAML: {first}") from None
    if not isinstance(doc, dict) or not doc:
        raise ScenarioError(f"scenario file {path} must map node names to 'ros__parameters' sections")
    params: dict[str, dict[str, Any]] = {}
    for node, section in doc.items():
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ScenarioError(f"scenario file {path}: section '{node}' has no 'ros__parameters' mapping")
        params[str(node)] = _substitute(section["ros__parameters"])
    known = {n for _, _, n in NODES} | {MAVLINK_NODE[2], SUPERVISOR, "/**"}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ScenarioError(f"scenario file {path}: unknown node section(s) {unknown} (known: {sorted(known)})")
    sim = params.get("simulator_node", {})
    planner = params.setdefault("planner_node", {})
    if "start_m" not in planner and "start_x_m" in sim and "start_y_m" in sim:
        # the first plan starts where the vehicle will take off (odometry takes over once it flies)
        planner["start_m"] = _planner_start(planner, sim)
    mission = dict(params.get(SUPERVISOR, {}))
    return Scenario(path.stem, path, params, str(mission.get("description", "")), mission)
