"""``main()`` of every hpf-nav node: init, spin, exit quietly on Ctrl-C, shut down.

Bad parameters at start-up exit with status 2 and one clear log line; a callback cut off by a
shutdown signal is not an error; anything else is a bug and is raised. Teardown goes through
:func:`close_executor` (also used by ``hpf-mission``): the executor first, then the nodes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from typing import Any

import rclpy
from rclpy.exceptions import InvalidHandle, ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

__all__ = ["close_executor", "run_node"]

_LOG = logging.getLogger(__name__)


def close_executor(executor: Any, nodes: Iterable[Node] = (), *, timeout_s: float = 10.0) -> None:
    """Stop ``executor``, let the callbacks it still runs finish, then destroy ``nodes``, in that order.

    rclpy's (Jazzy) ``Executor.shutdown()`` does not wait for the callbacks a MultiThreadedExecutor's
    thread pool still runs or has queued, and it destroys the guard condition each of them triggers
    when it ends; a node destroyed before the executor lets go of it fails the same way. Either makes
    the callback raise ``InvalidHandle`` ("cannot use Destroyable because destruction was requested")
    into its Task, which nobody reads any more, and rclpy prints "The following exception was never
    retrieved" at interpreter exit. So: queued callbacks are cancelled, running ones finish (on live
    nodes), their outcome is read, the executor is shut down (the EventsExecutor detaches its
    callbacks from every entity here), and only then are the nodes destroyed.
    """
    pool = getattr(executor, "_executor", None)  # MultiThreadedExecutor's ThreadPoolExecutor: no public handle
    if pool is not None:
        # no deadline: a callback that never returns would hold the interpreter's exit anyway (it joins the pool)
        pool.shutdown(wait=True, cancel_futures=True)
    stopping = not executor.context.ok()  # Ctrl-C or an external shutdown: a callback cut off by it is no bug
    for task in list(getattr(executor, "_futures", ())):
        error = task.exception() if task.done() else None  # read: a Task's unread exception is printed at exit
        if error is not None and not stopping and not isinstance(error, InvalidHandle):
            _LOG.error("a callback failed while the executor stopped: %s: %s", type(error).__name__, error)
    executor.shutdown(timeout_sec=timeout_s)
    for node in nodes:
        node.destroy_node()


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
    executor: Any = None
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
        if executor is not None:
            close_executor(executor, [node] if node is not None else [])
        elif node is not None:  # rclpy.spin's executor has let go of it already
            node.destroy_node()
        rclpy.try_shutdown()
