"""The managed (lifecycle) nodes, driven from a plain rclpy client over real DDS.

Each node runs as its own process with ``autostart:=false``; the test calls the standard
``<node>/get_state`` and ``<node>/change_state`` services (lifecycle_msgs) as any ROS 2 client would
(``ros2 lifecycle set``, Nav2's lifecycle manager) and checks what the node does in each state:
nothing published while unconfigured or inactive, its topics while active, its publishers gone after
cleanup. A configure that fails says why and leaves the node unconfigured, and a later one succeeds.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from ros_harness import VENV_BIN, wait_for

DEADLINE = 30.0


class LifecycleClient:
    """get_state / change_state of one node, plus a counter of what arrives on one of its topics."""

    def __init__(self, context, node_name: str, topic: str, msg_type: type, qos) -> None:
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.node import Node

        self.node = Node("lifecycle_probe", context=context)
        self.name = node_name
        self.topic = topic
        self.received: list[float] = []
        self.node.create_subscription(msg_type, topic, lambda _m: self.received.append(time.monotonic()), qos)
        self.get = self.node.create_client(GetState, f"/{node_name}/get_state")
        self.change = self.node.create_client(ChangeState, f"/{node_name}/change_state")
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def _call(self, client, request):
        assert client.wait_for_service(timeout_sec=DEADLINE), f"no {client.srv_name}"
        future = client.call_async(request)
        wait_for(future.done, DEADLINE, f"{client.srv_name} to answer", poll=self.spin)
        return future.result()

    def state(self) -> str:
        from lifecycle_msgs.srv import GetState

        return self._call(self.get, GetState.Request()).current_state.label

    def transition(self, transition_id: int) -> bool:
        from lifecycle_msgs.srv import ChangeState

        req = ChangeState.Request()
        req.transition.id = transition_id
        return bool(self._call(self.change, req).success)

    def publishers(self) -> int:
        return self.node.count_publishers(self.topic)

    def count_for(self, seconds: float) -> int:
        """Messages on the topic during the next ``seconds``."""
        start = len(self.received)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin()
        return len(self.received) - start


@pytest.mark.dds
@pytest.mark.slow
def test_controller_lifecycle_from_a_plain_client(launch, rclpy_context) -> None:
    """unconfigured -> inactive -> active -> inactive -> unconfigured -> finalized, what each state publishes."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from hpf_common.ros.qos import qos
    from lifecycle_msgs.msg import Transition

    proc = launch([str(VENV_BIN / "controller_node"), "--ros-args", "-p", "autostart:=false"], "controller_node")
    probe = LifecycleClient(rclpy_context, "controller_node", "uav/controller_heartbeat", DiagnosticStatus,
                            qos("uav/controller_heartbeat"))
    try:
        assert probe.state() == "unconfigured"
        assert probe.publishers() == 0  # nothing made before configure
        assert probe.transition(Transition.TRANSITION_CONFIGURE)
        assert probe.state() == "inactive"
        wait_for(lambda: probe.publishers() == 1, DEADLINE, "the heartbeat publisher after configure", probe.spin)
        assert probe.count_for(1.0) == 0, "an inactive node published its heartbeat"
        assert probe.transition(Transition.TRANSITION_ACTIVATE)
        assert probe.state() == "active"
        beats = probe.count_for(1.0)
        assert beats >= 5, f"{beats} heartbeats in 1 s while active (10 Hz expected)"
        assert probe.transition(Transition.TRANSITION_DEACTIVATE)
        assert probe.state() == "inactive"
        probe.count_for(0.3)  # in flight when it deactivated
        assert probe.count_for(1.0) == 0, "a deactivated node kept publishing"
        assert probe.transition(Transition.TRANSITION_CLEANUP)
        assert probe.state() == "unconfigured"
        wait_for(lambda: probe.publishers() == 0, DEADLINE, "cleanup to destroy the publisher", probe.spin)
        # a second configure/activate cycle works on the same process
        assert probe.transition(Transition.TRANSITION_CONFIGURE)
        assert probe.transition(Transition.TRANSITION_ACTIVATE)
        assert probe.count_for(1.0) >= 5
        assert probe.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert probe.state() == "finalized"
        assert probe.count_for(1.0) == 0
        assert proc.alive(), proc.output()[-2000:]
    finally:
        probe.node.destroy_node()


@pytest.mark.dds
@pytest.mark.slow
def test_failed_configure_says_why_and_stays_unconfigured(launch, rclpy_context) -> None:
    """A planner with an unknown utility refuses configure with the reason; fixed parameters let it configure."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from hpf_common.ros.qos import qos
    from lifecycle_msgs.msg import Transition
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    proc = launch([str(VENV_BIN / "planner_node"), "--ros-args", "-p", "autostart:=false",
                   "-p", "utility:=no-such-utility"], "planner_node")
    probe = LifecycleClient(rclpy_context, "planner_node", "hpf/heartbeat", DiagnosticStatus, qos("hpf/heartbeat"))
    try:
        assert probe.state() == "unconfigured"
        assert not probe.transition(Transition.TRANSITION_CONFIGURE)
        assert probe.state() == "unconfigured"
        assert probe.publishers() == 0, "a failed configure left its publishers behind"
        wait_for(lambda: "configure failed" in proc.output() and "no-such-utility" in proc.output(), DEADLINE,
                 "the reason in the node's log", probe.spin)
        assert proc.alive()
        setter = probe.node.create_client(SetParameters, "/planner_node/set_parameters")
        req = SetParameters.Request()
        req.parameters = [Parameter("utility", value="paper").to_parameter_msg()]
        result = probe._call(setter, req)
        assert result.results[0].successful, result.results[0].reason
        assert probe.transition(Transition.TRANSITION_CONFIGURE)
        assert probe.transition(Transition.TRANSITION_ACTIVATE)
        assert probe.state() == "active"
        assert probe.count_for(1.0) >= 5
    finally:
        probe.node.destroy_node()


@pytest.mark.dds
def test_autostart_node_is_active_by_itself(launch, rclpy_context) -> None:
    """Run on its own (no manager) a node configures and activates itself: the plain-node behaviour."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from hpf_common.ros.qos import qos

    launch([str(VENV_BIN / "controller_node")], "controller_node")
    probe = LifecycleClient(rclpy_context, "controller_node", "uav/controller_heartbeat", DiagnosticStatus,
                            qos("uav/controller_heartbeat"))
    try:
        assert probe.state() == "active"
        assert probe.count_for(1.0) >= 5
    finally:
        probe.node.destroy_node()


@pytest.mark.dds
def test_manager_waits_out_a_slow_configure_on_a_multithreaded_node(rclpy_context) -> None:
    """A configure slower than the manager's call timeout, on a node that answers get_state meanwhile.

    The manager's request times out after ``CALL_TIMEOUT_S``; it asks the state and hears "configuring". It must
    wait for the transition, not send configure again (refused from "configuring") and fail the bring-up: the
    sweep's five missions at once made exactly this happen. The node configures once and ends active.
    """
    import threading

    from hpf_bringup.ros_lifecycle import CALL_TIMEOUT_S, LifecycleManager
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from rclpy.lifecycle import Node as LifecycleNode
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.node import Node

    configures: list[float] = []

    class Slow(LifecycleNode):
        def on_configure(self, state):
            configures.append(time.monotonic())
            time.sleep(2.5 * CALL_TIMEOUT_S)
            return TransitionCallbackReturn.SUCCESS

    slow = Slow("slow_configure", context=rclpy_context)
    served = MultiThreadedExecutor(num_threads=3, context=rclpy_context)
    served.add_node(slow)
    spinner = threading.Thread(target=served.spin, daemon=True)
    spinner.start()
    boss = Node("lifecycle_boss", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(boss)
    lines: list[str] = []
    manager = LifecycleManager(boss, lines.append, service_timeout_s=DEADLINE)
    manager.queue("slow_configure", "configure", "activate")
    try:
        end = time.monotonic() + DEADLINE
        while manager.busy and manager.failed is None and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
            manager.poll()
        assert manager.failed is None, lines
        assert not manager.busy, lines
        assert manager.states == {"slow_configure": "active"}
        assert len(configures) == 1  # never asked twice
        assert [(e["transition"], e["ok"]) for e in manager.log] == [("configure", True), ("activate", True)]
        assert manager.log[0]["wall_s"] >= 2.5 * CALL_TIMEOUT_S - 0.1
    finally:
        served.shutdown()
        spinner.join(timeout=5)
        slow.destroy_node()
        boss.destroy_node()


@pytest.mark.dds
def test_live_bag_replay_paces_from_activation_not_configure(launch, rclpy_context, tmp_path) -> None:
    """A bag replayed live at 60x, configured and activated 2 s later: its templates keep their 1 s spacing.

    The replay clock starts at activation (as ``ros2 bag play`` starts when it runs). Paced from configure, the
    first two would be overdue at activation and go out together.
    """
    from drift_forecast.bag_cli import main as drift_bag
    from hpf_common.ros.qos import qos
    from lifecycle_msgs.msg import Transition
    from sensor_msgs.msg import PointCloud2

    bag = tmp_path / "fc"
    assert drift_bag(["record", "--source", "double-gyre", "uniform:u=-2,v=5", "random:seed=7,scale=80",
                      "--template-times", "0", "60", "120", "--size", "200", "200", "--resolution", "40",
                      "--out", str(bag)]) == 0
    proc = launch([str(VENV_BIN / "forecast_node"), "--ros-args", "-p", "autostart:=false", "-p",
                   f"source:=['bag:{bag}']", "-p", "mode:=live", "-p", "bag_rate:=60.0"], "forecast_node")
    probe = LifecycleClient(rclpy_context, "forecast_node", "drift/templates", PointCloud2, qos("drift/templates"))
    try:
        assert probe.transition(Transition.TRANSITION_CONFIGURE)
        probe.count_for(2.0)
        assert probe.received == []  # inactive: nothing out
        activated = time.monotonic()
        assert probe.transition(Transition.TRANSITION_ACTIVATE)
        wait_for(lambda: len(probe.received) == 3, DEADLINE, "the three templates", probe.spin)
        arrived = np.array(probe.received) - activated
        # due 0, 1 and 2 s after activation; arrivals never early, and the gaps stay near 1 s
        assert np.all(arrived > np.array([-0.5, 0.75, 1.75])), arrived
        assert np.all(np.diff(arrived) > 0.6), arrived
    finally:
        probe.node.destroy_node()
    assert proc.alive()
