"""``main()`` of every hpf-nav node and the managed (lifecycle) node they share.

Bad parameters at start-up exit with status 2 and one clear log line; a callback cut off by a
shutdown signal is not an error; anything else is a bug and is raised. Teardown goes through
:func:`close_executor` (also used by ``hpf-mission``): the executor first, then the nodes.

:class:`ManagedNode` is Nav2's managed-node convention on ``rclpy.lifecycle``: parameters are
declared at construction; ``configure`` validates them and makes the publishers, subscriptions
and timers; ``activate`` starts the timers and the publishing; ``deactivate`` stops both;
``cleanup`` destroys what ``configure`` made. With ``autostart`` (the default) the node
configures and activates itself at start, so a node run on its own behaves as a plain node;
``hpf-mission`` starts its nodes with ``autostart: false`` and drives the transitions through the
standard ``<node>/change_state`` service (docs/runtime.md).
"""

from __future__ import annotations

import atexit
import gc
import logging
from collections.abc import Callable, Iterable
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidHandle, ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node

__all__ = ["ManagedNode", "close_executor", "core_property", "run_node", "spin_once"]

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


def core_property(name: str, doc: str | None = None) -> property:
    """A read-only node attribute that is its ``core``'s attribute ``name`` (what in-process tests and tools read)."""
    return property(lambda self: getattr(self.core, name), doc=doc or f"The core's ``{name}``.")


class ManagedNode(LifecycleNode):
    """A lifecycle node whose ``configure`` makes its resources and whose ``cleanup`` destroys them.

    A subclass declares its parameters in ``__init__``, ends it with :meth:`start_managed`, and puts
    the rest into hooks:

    - :meth:`configure_node`: validate the parameters and make publishers, subscriptions and timers.
      Raise ``ValueError`` (or anything else) to fail the transition: the node logs why, destroys
      what it made so far and stays ``unconfigured``.
    - :meth:`activate_node` / :meth:`deactivate_node`: extra work on (de)activation, for example
      re-publishing a latched output.
    - :meth:`release_node`: stop threads and free what is not a ROS entity (cleanup, shutdown, destroy).

    Publishers made during ``configure`` are lifecycle publishers (they publish only while active);
    timers made during ``configure`` run only while active; subscriptions deliver from ``configure``
    on, so latched inputs that arrive before activation are kept.
    """

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        self._configuring = self._configured = self._active = False  # read by create_* during Node.__init__
        self._owned: list[Any] = []  # (kind, entity) made from configure on
        super().__init__(node_name, **kwargs)
        self.declare_parameter("autostart", True, ParameterDescriptor(
            description="configure and activate at start; false: wait for <node>/change_state (hpf-mission's "
                        "lifecycle manager drives it)", read_only=True))
        self.transition_error = ""  # why the last transition failed ("" when it did not)
        self._failure_reason = ""
        self._quiet_failures = False

    # ------------------------------------------------------------------ hooks for subclasses
    def configure_node(self) -> None:
        """Validate parameters and make the node's entities (raise to fail)."""

    def activate_node(self) -> None:
        """Extra work when the node becomes active (its timers and publishers are enabled already)."""

    def deactivate_node(self) -> None:
        """Extra work when the node becomes inactive."""

    def release_node(self) -> None:
        """Stop threads and free resources that are not ROS entities (cleanup, shutdown, destroy)."""

    # ------------------------------------------------------------------ start
    def start_managed(self) -> None:
        """End of ``__init__``: with ``autostart``, configure and activate now (a failure raises ``ValueError``)."""
        if not bool(self.get_parameter("autostart").value):
            self.get_logger().info("unconfigured: waiting for change_state (autostart is false)")
            return
        # a failure here ends the process with one "cannot start: <reason>" line (run_node), not a second one
        self._quiet_failures = True
        try:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ValueError(self._failure_reason or "configure failed")
            if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                raise ValueError(self._failure_reason or "activate failed")
        finally:
            self._quiet_failures = False

    @property
    def lifecycle_state(self) -> str:
        """The current state's label (``unconfigured``, ``inactive``, ``active``, ``finalized``)."""
        return str(self._state_machine.current_state[1])

    # ------------------------------------------------------------------ entity tracking
    # What the node makes from configure until cleanup belongs to the configuration: cleanup destroys it,
    # its publishers publish only while active, its timers run only while active.
    def create_publisher(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 (rclpy's)
        if not (self._configuring or self._configured):
            return super().create_publisher(*args, **kwargs)
        pub = self.create_lifecycle_publisher(*args, **kwargs)
        if self._active:
            pub.on_activate(None)  # made while active: publishing at once
        self._owned.append(("publisher", pub))
        return pub

    def destroy_publisher(self, publisher: Any) -> bool:  # noqa: D102 (rclpy's)
        self._owned = [(k, e) for k, e in self._owned if e is not publisher]
        self._managed_entities.discard(publisher)
        return super().destroy_publisher(publisher)

    def _own(self, kind: str, entity: Any) -> Any:
        if self._configuring or self._configured:
            self._owned.append((kind, entity))
            if kind == "timer" and not self._active:
                entity.cancel()
        return entity

    def create_subscription(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 (rclpy's)
        return self._own("subscription", super().create_subscription(*args, **kwargs))

    def create_timer(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 (rclpy's)
        return self._own("timer", super().create_timer(*args, **kwargs))

    def create_service(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 (rclpy's)
        return self._own("service", super().create_service(*args, **kwargs))

    def create_client(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 (rclpy's)
        return self._own("client", super().create_client(*args, **kwargs))

    def create_guard_condition(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 (rclpy's)
        return self._own("guard_condition", super().create_guard_condition(*args, **kwargs))

    def _timers_owned(self) -> list[Any]:
        return [e for kind, e in self._owned if kind == "timer"]

    def _destroy_owned(self) -> None:
        owned, self._owned = self._owned, []
        for kind, entity in reversed(owned):
            if kind == "publisher":
                self._managed_entities.discard(entity)
            getattr(self, f"destroy_{kind}")(entity)

    def _enable_publishers(self, on: bool) -> None:
        # over a copy: a worker thread of the node may make or destroy a publisher meanwhile
        for entity in list(self._managed_entities):
            if on:
                entity.on_activate(None)
            else:
                entity.on_deactivate(None)

    def _release(self) -> None:
        if self._configured:
            self._configured = False
            self.release_node()

    # ------------------------------------------------------------------ transitions
    def _fail(self, transition: str, exc: BaseException) -> TransitionCallbackReturn:
        self._failure_reason = str(exc)
        self.transition_error = f"{transition} failed: {exc}"
        if not self._quiet_failures:
            self.get_logger().error(self.transition_error)
        return TransitionCallbackReturn.FAILURE

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:  # noqa: D102
        # rclpy turns an exception out of a transition callback into ERROR without a word: say it
        self.get_logger().error(f"a lifecycle transition raised from state {state.label}; the node is unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:  # noqa: D102
        self.transition_error = ""
        self._configuring = True
        try:
            self.configure_node()
            self._configured = True
        except Exception as exc:  # a failed configure leaves the node unconfigured, with nothing made
            self._configuring = False
            self._configured = True  # release what configure_node made before it failed
            self._release()
            self._destroy_owned()
            return self._fail("configure", exc)
        finally:
            self._configuring = False
        self.get_logger().debug("configured (inactive)")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:  # noqa: D102
        self.transition_error = ""
        self._enable_publishers(True)
        ret = TransitionCallbackReturn.SUCCESS
        self._active = True
        for timer in self._timers_owned():
            timer.reset()
        try:
            self.activate_node()
        except Exception as exc:
            self._active = False
            self._enable_publishers(False)
            for timer in self._timers_owned():
                timer.cancel()
            return self._fail("activate", exc)
        self.get_logger().debug("active")
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:  # noqa: D102
        self.transition_error = ""
        self._active = False
        for timer in self._timers_owned():
            timer.cancel()
        try:
            self.deactivate_node()
        except Exception as exc:  # still inactive: its publishers and timers are off
            self.get_logger().error(f"deactivate: {exc}")
        self._enable_publishers(False)
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:  # noqa: D102
        self.transition_error = ""
        self._release()
        self._destroy_owned()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:  # noqa: D102
        self._active = False
        for timer in self._timers_owned():
            timer.cancel()
        self._release()
        self._destroy_owned()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        """Release the node's threads and resources, then destroy it."""
        self._release()
        super().destroy_node()


def spin_once(executor: Any, timeout_sec: float) -> None:
    """``executor.spin_once``, less rclpy's race of a timer cancelled while its wait set held it ready.

    A lifecycle deactivation cancels the node's timers (:class:`ManagedNode`); a MultiThreadedExecutor that had
    already found one ready then fails in ``call_timer`` ("timer is canceled") and raises from ``spin_once``,
    ending the spin of every node it serves. That timer simply does not fire; any other error is raised.
    """
    try:
        executor.spin_once(timeout_sec=timeout_sec)
    except _rclpy.RCLError as exc:
        if "timer is canceled" not in str(exc):
            raise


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

    From the command line (``args`` None) the interpreter's exit skips its final garbage collections
    (``gc.freeze`` at exit): they traverse every object of numpy, scipy and rclpy once more, a few tenths of a
    second that a mission's teardown waits for.
    """
    if args is None:
        atexit.register(gc.freeze)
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
            while rclpy.ok():  # executor.spin(), less the race of a timer cancelled on deactivation
                spin_once(executor, 0.1)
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
