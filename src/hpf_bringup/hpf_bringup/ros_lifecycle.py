"""``hpf-mission``'s lifecycle manager: it brings managed nodes up in order, as Nav2's lifecycle manager does.

Every step is a standard lifecycle service call (``<node>/change_state``, ``<node>/set_parameters``), made
asynchronously from the mission's own node, so the executor keeps serving the nodes while a transition runs
(in one process the same executor runs the service the call waits for). :meth:`LifecycleManager.poll` advances
one node's steps at a time, in the order the nodes were queued; a node waits until the one before it is active.

A step that fails ends the bring-up: ``failed`` names the node and the transition, and the node stays in the
state the lifecycle left it in (a failed ``configure`` leaves it ``unconfigured``; its log says why).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter

__all__ = ["LifecycleManager", "TRANSITIONS"]

#: transition label -> lifecycle_msgs/Transition id
TRANSITIONS = {
    "configure": Transition.TRANSITION_CONFIGURE,
    "activate": Transition.TRANSITION_ACTIVATE,
    "deactivate": Transition.TRANSITION_DEACTIVATE,
    "cleanup": Transition.TRANSITION_CLEANUP,
    "shutdown": Transition.TRANSITION_ACTIVE_SHUTDOWN,
}


#: transition label -> the state it ends in
_TARGET = {"configure": "inactive", "activate": "active", "deactivate": "inactive", "cleanup": "unconfigured",
           "shutdown": "finalized"}
#: Wall seconds a request may go unanswered before it is sent again.
CALL_TIMEOUT_S = 1.0
#: the lifecycle's transition states: a node that reports one is still making a transition (a multi-threaded
#: node answers get_state while its configure runs), so the manager asks again after ``_RETRY_S``
_TRANSITIONAL = frozenset({"configuring", "activating", "deactivating", "cleaningup", "shuttingdown",
                           "errorprocessing"})
_RETRY_S = 0.1


@dataclass
class _Job:
    node: str
    steps: list[tuple[str, Any]]  # ("set_parameters", {name: value}) or (transition label, None)
    on_done: Callable[[], None] | None = None
    step_wall: float = field(default_factory=time.monotonic)  # when the current step began (wall)
    state_known: bool = False  # get_state answered for the current step: the transition is due
    refused: bool = False  # the transition was refused: get_state decides (a repeated request that came late)
    retry_wall: float = 0.0  # no request before this wall time (a node in a transition state is asked again)


class LifecycleManager:
    """Queues (node, steps) and runs them through the lifecycle services, one node at a time.

    Parameters
    ----------
    node : rclpy Node
        The node the service clients are made on (``hpf-mission``'s supervisor).
    log : callable
        One line per transition (``[mission] planner_node: active``).
    service_timeout_s : float
        Wall seconds a node's service may take to appear (its process starting) or a call to answer.
    """

    def __init__(self, node: Node, log: Callable[[str], None], *, service_timeout_s: float = 60.0) -> None:
        self._node = node
        self._log = log
        self._timeout = float(service_timeout_s)
        self._clients: dict[tuple[str, str], Any] = {}
        self._jobs: list[_Job] = []
        self._future: Any = None
        self._pending_client: Any = None
        self._step_started = 0.0
        self.states: dict[str, str] = {}  # node -> the state it reached last (this manager's view)
        self.failed: str | None = None  # "<node>: <transition> failed ..." once a step failed
        self.log: list[dict[str, Any]] = []  # every transition: node, transition, ok, wall seconds

    def _client(self, node: str, kind: str) -> Any:
        key = (node, kind)
        if key not in self._clients:
            srv = {"change_state": ChangeState, "get_state": GetState, "set_parameters": SetParameters}[kind]
            self._clients[key] = self._node.create_client(srv, f"/{node}/{kind}")
        return self._clients[key]

    def queue(self, node: str, *steps: str | tuple[str, Any], on_done: Callable[[], None] | None = None) -> None:
        """Run ``steps`` on ``node`` after what is queued already.

        A step is a label of :data:`TRANSITIONS` or ``("set_parameters", {name: value})``.
        """
        parsed = [(s, None) if isinstance(s, str) else (s[0], s[1]) for s in steps]
        for label, _ in parsed:
            if label != "set_parameters" and label not in TRANSITIONS:
                raise ValueError(f"unknown lifecycle step {label!r}")
        # the clients are made now, not when the node's turn comes: their matching with the node's services then
        # runs while the nodes before it make their transitions
        for label, _ in parsed:
            for kind in ("set_parameters",) if label == "set_parameters" else ("get_state", "change_state"):
                self._client(node, kind)
        self._jobs.append(_Job(node, parsed, on_done))

    @property
    def busy(self) -> bool:
        """Steps are queued or in flight."""
        return bool(self._jobs)

    def poll(self) -> None:
        """Advance the queue without blocking (call it from the spin loop).

        A transition step asks ``get_state`` first and skips a transition the node has made already, so a
        request that is lost (a node restarted while DDS still knows its predecessor's service, which answers
        nothing) is simply asked again after ``CALL_TIMEOUT_S``; the whole step fails after ``service_timeout_s``.
        """
        if self.failed is not None or not self._jobs:
            return
        job = self._jobs[0]
        label, arg = job.steps[0]
        now = time.monotonic()
        if now - job.step_wall > self._timeout:
            self._future = None
            self._fail(job, label, f"no answer from /{job.node} after {self._timeout:.0f} s")
            return
        if self._future is None and now < job.retry_wall:
            return
        if self._future is not None:
            if not self._future.done():
                if now - self._step_started > CALL_TIMEOUT_S:  # lost, or slow: ask the state again
                    self._pending_client.remove_pending_request(self._future)
                    self._future = None
                    job.state_known = False
                return
            result, self._future = self._future.result(), None
            self._answer(job, label, result, now)
            return
        if label == "set_parameters":
            kind = "set_parameters"
        else:
            kind = "change_state" if job.state_known else "get_state"
        client = self._client(job.node, kind)
        if not client.service_is_ready():
            return
        if kind == "set_parameters":
            req: Any = SetParameters.Request()
            req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in arg.items()]
        elif kind == "get_state":
            req = GetState.Request()
        else:
            req = ChangeState.Request()
            req.transition.id = TRANSITIONS[label]
            req.transition.label = label
        self._future = client.call_async(req)
        self._pending_client = client
        self._step_started = now

    def _answer(self, job: _Job, label: str, result: Any, now: float) -> None:
        if isinstance(result, GetState.Response):
            if result.current_state.label == _TARGET[label]:  # made already (an answer that was lost)
                self._done(job, label, True, now)
            elif result.current_state.label in _TRANSITIONAL:  # a transition still runs: ask again shortly
                job.retry_wall = now + _RETRY_S
            elif job.refused:
                self._done(job, label, False, now, self._refusal(job.node, result.current_state.label))
            else:
                job.state_known = True
            return
        if label == "set_parameters":
            bad = [r.reason for r in result.results if not r.successful]
            if bad:
                self._done(job, label, False, now, "; ".join(bad))
            else:
                self._done(job, label, True, now)
            return
        job.state_known = False  # the next step asks again
        if result.success:
            self._done(job, label, True, now)
        else:
            # a request asked again after CALL_TIMEOUT_S may find the first one's transition made (a slow
            # configure under load): the node's state says whether the step is done or refused
            job.refused = True

    def _refusal(self, node: str, state: str) -> str:
        """Why a transition was refused, as far as the graph tells: two servers mean a namesake on the domain."""
        servers = self._node.count_services(f"/{node}/change_state")
        if servers > 1:
            return (f"{servers} nodes answer /{node}/change_state (it is {state}): another process on this ROS "
                    "domain runs a node of that name")
        return f"the node refused it and is {state} (its log says why)"

    def _done(self, job: _Job, label: str, ok: bool, now: float, why: str = "") -> None:
        self.log.append({"node": job.node, "transition": label, "ok": ok, "wall_s": now - job.step_wall})
        if not ok:
            self._fail(job, label, why)
            return
        if label != "set_parameters":
            self.states[job.node] = _TARGET[label]
        job.steps.pop(0)
        job.state_known = job.refused = False
        job.step_wall = time.monotonic()
        if not job.steps:
            self._jobs.pop(0)
            self._log(f"[mission] {job.node}: {self.states.get(job.node, 'parameters set')}")
            if job.on_done is not None:
                job.on_done()
            if self._jobs:
                self._jobs[0].step_wall = time.monotonic()

    def _fail(self, job: _Job, label: str, why: str) -> None:
        self.failed = f"{job.node}: {label} failed: {why}"
        self._jobs.clear()
        self._log(f"[mission] {self.failed}")

    def wind_down(self, nodes: list[str], spin: Callable[[float], None], *, timeout_s: float = 2.0) -> None:
        """Deactivate the active ``nodes`` in the order given (best effort, ``timeout_s`` each): the end of a run."""
        for name in nodes:
            if self.states.get(name) != "active":
                continue
            client = self._client(name, "change_state")
            if not client.service_is_ready():
                continue
            req = ChangeState.Request()
            req.transition.id = TRANSITIONS["deactivate"]
            future = client.call_async(req)
            deadline = time.monotonic() + timeout_s
            while not future.done() and time.monotonic() < deadline:
                spin(0.02)
            if future.done() and future.result() is not None and future.result().success:
                self.states[name] = "inactive"
