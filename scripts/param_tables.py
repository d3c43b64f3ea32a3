"""Print the parameter tables of every node (markdown), read from the running nodes' descriptors.

Usage: ``.venv/bin/python scripts/param_tables.py > docs/parameters.md``
"""

from __future__ import annotations

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "99")

import rclpy  # noqa: E402
from hpf_bringup.ros_mission import node_class  # noqa: E402
from hpf_bringup.scenario import MAVLINK_NODE, NODES  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402

_TYPES = {v: k.replace("PARAMETER_", "").lower() for k, v in vars(ParameterType).items() if k.startswith("PARAMETER_")}


def _range(d) -> str:  # noqa: ANN001
    if d.floating_point_range:
        r = d.floating_point_range[0]
        return f"{r.from_value:g} .. {r.to_value:g}"
    if d.integer_range:
        r = d.integer_range[0]
        return f"{r.from_value} .. {r.to_value}"
    return ""


def main() -> None:
    """Instantiate each node with its defaults and print its parameter table."""
    rclpy.init()
    print("# Node parameters\n")
    print("Generated from the nodes' own parameter descriptors by `scripts/param_tables.py`.\n")
    for pkg, exe, _ in (*NODES, MAVLINK_NODE):
        node = node_class(pkg, exe)()
        names = sorted(n for n in node._parameters if n not in ("use_sim_time", "start_type_description_service"))
        print(f"## `{pkg}` / `{exe}`\n")
        print("| parameter | type | default | range | description |")
        print("|---|---|---|---|---|")
        for name, desc in zip(names, node.describe_parameters(names)):
            param = node.get_parameter_or(name, None)
            value = param.value if param is not None else None
            shown = list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value
            text = (desc.description or "").replace("|", "/")
            print(f"| `{name}` | {_TYPES.get(desc.type, desc.type)} | `{shown!r}` | {_range(desc)} | {text} |")
        print()
        node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
