"""hpf_planner's core stays ROS-free and off drift_forecast; the two replanners share their input handlers.

The core is every module except the applications (``cli*.py``), the nodes (``*_node.py``) and the codec (a
topic's codec is shared by design): it builds on hpf_common only, so it imports neither rclpy nor drift_forecast,
at module level or deferred inside a function (read from the source with ``ast``).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from hpf_planner.replan_inputs import ReplanInputs
from hpf_planner.replanner import Replanner
from hpf_planner.replanner_3d import Replanner3D

PACKAGE = Path(__file__).resolve().parents[1] / "hpf_planner"
FORBIDDEN = ("rclpy", "drift_forecast")


def _core_modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name.startswith("cli") or path.name.endswith("_node.py") or path.name == "codec.py":
            continue
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out[".".join(parts)] = path
    return out


def _absolute_imports(tree: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("module", sorted(_core_modules()))
def test_a_core_module_imports_neither_rclpy_nor_drift_forecast(module: str) -> None:
    path = _core_modules()[module]
    bad = sorted(n for n in _absolute_imports(ast.parse(path.read_text(), str(path)))
                 if n.split(".")[0] in FORBIDDEN)
    assert not bad, f"{module} imports {bad}"


def test_the_core_loads_without_rclpy_or_drift_forecast() -> None:
    modules = sorted(_core_modules())
    code = (
        "import importlib, sys\n"
        "for name in ('rclpy', 'drift_forecast'):\n"
        "    sys.modules[name] = None  # importing it raises\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("handler", ["now", "reject", "on_template", "on_goal", "on_odometry", "republish",
                                     "publish_status", "_error", "_set_status", "_start", "_inputs_version"])
def test_the_replanners_share_one_copy_of_each_input_handler(handler: str) -> None:
    assert handler in vars(ReplanInputs)
    for cls in (Replanner, Replanner3D):
        assert handler not in vars(cls), f"{cls.__name__} has its own {handler}"
