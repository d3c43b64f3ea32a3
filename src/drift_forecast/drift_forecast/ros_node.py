"""``main()`` of every hpf-nav node: init, spin, exit quietly on Ctrl-C, shut down.

Bad parameters at start-up exit with status 2 and one clear log line; a callback cut off by a
shutdown signal is not an error; anything else is a bug and is raised.
"""

from __future__ import annotations

from collections.abc import Callable

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

__all__ = ["run_node"]


def run_node(factory: Callable[[], Node], args: list[str] | None = None, *, name: str, threads: int = 1) -> None:
    """Create the node with ``factory`` and spin it until Ctrl-C or shutdown.

    Parameters
    ----------
    factory : callable
        Builds the node (after ``rclpy.init``).
    args : list of str, optional
        Command-line arguments (``--ros-args ...``).
    name : str
        Logger name for the start-up error line.
    threads : int
        1: ``rclpy.spin``; more: a MultiThreadedExecutor with that many threads. A node whose ``lockstep``
        parameter is true spins on rclpy's EventsExecutor instead (one thread: the lockstep's callbacks are short).
    """
    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        if node.has_parameter("lockstep") and bool(node.get_parameter("lockstep").value):
            # the deterministic lockstep trades many small messages: rclpy's events executor dispatches them
            # without rebuilding a wait set per callback (its spin() delivers nothing in this rclpy build; spin_once
            # does)
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
            executor.add_node(node)
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        elif threads > 1:
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:
        if node is not None:
            raise
        rclpy.logging.get_logger(name).fatal(f"cannot start: {exc}")
        raise SystemExit(2) from None
    except Exception:
        if rclpy.ok():  # a callback cut off by a shutdown signal fails to publish; anything else is a bug
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
