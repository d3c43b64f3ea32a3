"""Helpers shared by hpf_planner's unit tests (pytest loads this file; the tests take its fixtures by name).

``recorder``: the :class:`Recorder` class, the ``PlannerOutputs`` the replanner cores (2-D and 3-D) write to in
the tests; ``imports_without_ros``: the check that a replanner core's modules load without ROS. The tests run
with ``--import-mode=importlib``, so this folder is not on ``sys.path``: a test names :class:`Recorder` for its
annotations only, under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest


class Recorder:
    """PlannerOutputs that keep every output in order; each guidance gets the digest ``digest-<n>`` (n from 1)."""

    def __init__(self) -> None:
        self.events: list[tuple] = []

    def guidance(self, field, stamp_s: float) -> str:
        self.events.append(("guidance", field, stamp_s))
        return f"digest-{len(self.guidances())}"

    def path(self, points, pass_times_s) -> None:
        self.events.append(("path", np.array(points), np.array(pass_times_s)))

    def breakaway_points(self, points, stamp_s: float) -> None:
        self.events.append(("breaks", np.array(points), stamp_s))

    def markers(self, field, path, start, goal, breakaway_points, stamp_s: float) -> None:
        self.events.append(("markers", field, stamp_s))

    def status(self, level: str, message: str, values: dict, stamp_s: float) -> None:
        self.events.append(("status", level, message, dict(values), stamp_s))

    def kinds(self) -> list[str]:
        return [e[0] for e in self.events]

    def of(self, kind: str) -> list[tuple]:
        """The outputs of one kind ('guidance', 'path', 'breaks', 'markers', 'status'), in order."""
        return [e for e in self.events if e[0] == kind]

    def guidances(self) -> list[tuple]:
        return self.of("guidance")

    def statuses(self) -> list[tuple]:
        return self.of("status")

    def last_status(self) -> tuple[str, str, dict]:
        _, level, message, values, _ = self.statuses()[-1]
        return level, message, values


@pytest.fixture
def recorder() -> type[Recorder]:
    """The :class:`Recorder` class: call it for a new, empty recorder (a test may make several cores)."""
    return Recorder


ROS_IMPORTS = ("rclpy", "sensor_msgs", "nav_msgs", "diagnostic_msgs")  # importing one raises in the check
ROS_LOADED = ("rclpy", "rcl_interfaces", "builtin_interfaces")  # no module of these may be loaded after it


@pytest.fixture
def imports_without_ros():
    """imports_without_ros(*modules): a fresh interpreter imports them with no ROS (ROS_IMPORTS) and loads none.

    It fails where one of them imports a package of ROS_IMPORTS or leaves a module of ROS_LOADED loaded.
    """

    def check(*modules: str) -> None:
        code = (f"import sys\nsys.modules.update(dict.fromkeys({ROS_IMPORTS!r}))\nimport {', '.join(modules)}\n"
                f"assert not [m for m, v in sys.modules.items() if v and m.split('.')[0] in {ROS_LOADED!r}]\n"
                "print('ok')")
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr

    return check
