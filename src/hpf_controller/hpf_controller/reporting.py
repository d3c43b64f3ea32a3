"""How the ROS-free cores speak: log lines and diagnostics go to callables the caller hands them.

A core (:class:`~hpf_controller.flight_modes.FlightModes`, :class:`~hpf_controller.vehicle_sim.VehicleSim`)
says a line with ``say(level, text)`` (``logging`` levels) and reports a diagnostic with
``report(message, level, values)`` (level OK=0, WARN=1, ERROR=2; ``values`` taken when it is said). Run
without a node, a core logs through ``logging`` and reports nowhere; a node passes :func:`ros_say` of its
logger and a function that publishes the diagnostic.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

__all__ = ["Report", "Say", "no_report", "ros_say"]

#: ``say(level, text)``: one log line at a ``logging`` level.
Say = Callable[[int, str], None]
#: ``report(message, level, values)``: one diagnostic (level 0 OK, 1 WARN, 2 ERROR).
Report = Callable[[str, int, dict[str, object]], None]


def no_report(message: str, level: int, values: dict[str, object]) -> None:
    """A :data:`Report` that drops the diagnostic (a core run without a node)."""


def ros_say(logger: Any) -> Say:
    """A :data:`Say` that writes to an rclpy logger (``info``, ``warning``, ``error``).

    One call site per severity: rclpy keys a logger's filters and its severity on the calling line, and
    refuses a line that logs at two severities.
    """
    def say(level: int, text: str) -> None:
        if level >= logging.ERROR:
            logger.error(text)
        elif level >= logging.WARNING:
            logger.warning(text)
        else:
            logger.info(text)

    return say
