"""Simulator + controller as subprocess nodes over real DDS, flying a fixed guidance field.

A test publisher offers the guidance; the vehicle flies to the target; taking the publisher
away triggers the loiter failsafe within the timeout (in sim time, at real time); offering it
again resumes the flight; the simulator's /clock runs faster than real time at real_time_factor 6
than at 1 (both measured in the same test). The failsafe's decision at its exact bounds (one tick
after timeout_s / guidance_max_age_s, never before) is tested in-process with a controlled clock in
tests/test_controller_failsafe.py.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from ros_harness import VENV_BIN, wait_for

TARGET = np.array([700.0, 500.0])
TIMEOUT_S = 0.5
LOITER_BANK = 0.35
#: real_time_factor of the free-running flight legs of test_sim_and_controller_fly_to_target_failsafe_and_resume
#: (set once the vehicle is placed: it starts at 3x as before, so it is still far from the target when offered it)
FAST = 6.0


def _radial_field():
    from hpf_common.grid import GridSpec
    from hpf_common.guidance import GuidanceField

    grid = GridSpec.square((0.0, 0.0), 20.0, (50, 50))
    x, y = grid.cell_centres()
    d = np.stack([TARGET[0] - x, TARGET[1] - y])
    r = np.linalg.norm(d, axis=0)
    return GuidanceField(grid, r / r.max(), d / np.maximum(r, 1e-9))


def _listener(rclpy_context, name: str):
    """A test node recording uav/odom, /clock and uav/controller_status: (node, spin, odoms, clock, statuses)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from hpf_controller.codec import odometry_from_msg
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    node = Node(name, context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    odoms, clock, statuses = [], [], []

    def on_status(msg):
        st = msg.status[0]
        statuses.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, st.message,
                         {kv.key: kv.value for kv in st.values}))

    node.create_subscription(Odometry, "uav/odom", lambda m: odoms.append(odometry_from_msg(m)), 50)
    node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec + 1e-9 * m.clock.nanosec), 50)
    node.create_subscription(DiagnosticArray, "uav/controller_status", on_status, 50)
    return node, (lambda: ex.spin_once(timeout_sec=0.02)), odoms, clock, statuses


@pytest.mark.dds
def test_sim_and_controller_fly_to_target_failsafe_and_resume(launch, rclpy_context) -> None:
    from hpf_controller.codec import command_from_msg
    from hpf_controller.state import FIXED_WING_CONTROLS
    from hpf_planner.codec import guidance_to_msg
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    sim = launch([str(VENV_BIN / "simulator_node"), "--ros-args", "-p", "use_sim_time:=true",
                  "-p", "real_time_factor:=3.0", "-p", "start_x_m:=100.0", "-p", "start_y_m:=100.0",
                  "-p", "start_z_m:=50.0", "-p", "start_heading_rad:=0.0"], name="simulator")
    ctl = launch([str(VENV_BIN / "controller_node"), "--ros-args", "-p", "use_sim_time:=true",
                  "-p", f"timeout_s:={TIMEOUT_S}", "-p", f"loiter_bank_rad:={LOITER_BANK}",
                  "-p", "target_altitude_m:=50.0",
                  "-p", "planner_timeout_s:=0.0"], name="controller")
    node, spin, odoms, clock, statuses = _listener(rclpy_context, "vehicle_dds_test")
    cmds = []
    node.create_subscription(JointState, "uav/cmd", lambda m: cmds.append(command_from_msg(m, FIXED_WING_CONTROLS)),
                             50)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    field = _radial_field()

    def offer():
        pub = node.create_publisher(type(guidance_to_msg(field)), "hpf/guidance", latched)
        pub.publish(guidance_to_msg(field, 0.0))
        return pub

    def logs() -> str:
        return (f"\n--- statuses: {statuses[-3:]}\n--- odoms: {len(odoms)} cmds: {len(cmds)} clock: {clock[-1:]}"
                f"\n--- simulator:\n{sim.output()[-3000:]}\n--- controller:\n{ctl.output()[-3000:]}")

    wait_for(lambda: len(clock) > 5 and len(odoms) > 5, 30, "the simulator's clock and odometry" + logs(), poll=spin)
    params = AsyncParameterClient(node, "simulator_node")
    wait_for(params.services_are_ready, 20, "the simulator's parameter services" + logs(), poll=spin)

    def real_time_factor(value: float) -> None:
        future = params.set_parameters([Parameter("real_time_factor", value=value)])
        wait_for(future.done, 20, f"real_time_factor {value}" + logs(), poll=spin)
        assert all(r.successful for r in future.result().results)

    # the flight to the target (and the loiter below) at FAST: it is measured against the real-time window below
    real_time_factor(FAST)
    pub = offer()
    wall0, sim0 = time.monotonic(), clock[-1]
    start = odoms[-1].position[:2].copy()
    dist = lambda: float(np.hypot(*(odoms[-1].position[:2] - TARGET)))  # noqa: E731
    wait_for(lambda: any("tracking" in s[1] for s in statuses), 20, "the controller to track" + logs(), poll=spin)
    wait_for(lambda: dist() < 40.0, 90, "the vehicle to reach the target" + logs(), poll=spin)
    assert np.hypot(*(start - TARGET)) > 500
    flown = np.array([o.position for o in odoms])
    assert np.all(np.abs(flown[:, 2] - 50.0) < 15.0), "altitude held"
    ratio_fast = (clock[-1] - sim0) / (time.monotonic() - wall0)  # sim s per wall s at real_time_factor FAST

    # the failsafe is timed at real time: the wall-clock delays of DDS discovery and scheduling then enter its
    # sim-time measurement unamplified. The same window is the baseline of the clock-rate check: at FAST the
    # simulator's clock ran faster than at 1x on this machine, under this test's own load
    real_time_factor(1.0)
    wall1, sim1 = time.monotonic(), clock[-1]
    wait_for(lambda: clock[-1] > sim1 + 2.0, 30, "2 s of sim time at real time" + logs(), poll=spin)
    ratio_real = (clock[-1] - sim1) / (time.monotonic() - wall1)
    assert ratio_fast > 1.5 * ratio_real, (ratio_fast, ratio_real)

    # take the guidance away: loiter within timeout_s of node (sim) time, level at the loiter bank. The reference
    # is the last /clock this test received before the publisher went (the wait just above spun until then: at
    # most a spin behind), the loiter's time the stamp of the controller's status saying so: both the
    # simulator's clock, no wall-clock sleeps. Measured 0.00-0.02 s; a detection 0.55 s late reads 0.55 s or more
    n_status = len(statuses)
    lost_at = clock[-1]
    node.destroy_publisher(pub)
    wait_for(lambda: any("loiter" in s[1] for s in statuses[n_status:]), 20, "the loiter failsafe" + logs(), poll=spin)
    loiter = next(s for s in statuses[n_status:] if "loiter" in s[1])
    assert "guidance lost" in loiter[1], loiter
    assert loiter[0] - lost_at <= TIMEOUT_S, (loiter, lost_at)
    real_time_factor(FAST)
    n_cmd = len(cmds)
    wait_for(lambda: len(cmds) > n_cmd + 20, 20, "loiter commands", poll=spin)
    # the failsafe loiter tracks a circle through the wind triangle: its bank varies, inside the model's bounds
    assert all(abs(c.values[2]) <= 0.7 + 1e-9 for c in cmds[n_cmd + 5:])
    assert "failsafe loiter: radius" in ctl.output()
    # a loiter is a level circle: the vehicle stays near where it lost the guidance
    lost_pos = odoms[-1].position.copy()
    wait_for(lambda: clock[-1] > lost_at + 15.0, 30, "15 s of loiter", poll=spin)
    assert float(np.hypot(*(odoms[-1].position[:2] - lost_pos[:2]))) < 150.0
    assert abs(odoms[-1].position[2] - 50.0) < 15.0

    # offer the guidance again: tracking resumes and the commands leave the loiter bank
    n_status, n_cmd = len(statuses), len(cmds)
    pub = offer()
    wait_for(lambda: any("tracking" in s[1] for s in statuses[n_status:]), 20, "tracking to resume" + logs(),
             poll=spin)
    wait_for(lambda: len(cmds) > n_cmd + 50, 20, "commands after resuming", poll=spin)
    assert any(abs(c.values[2] - LOITER_BANK) > 1e-3 for c in cmds[n_cmd:])
    assert sim.alive() and ctl.alive()
    node.destroy_node()


@pytest.mark.dds
def test_simulator_reports_obstacle_entry_and_ends_the_flight(launch, rclpy_context) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from drift_forecast.codec import occupancy_to_msg
    from hpf_common.grid import GridSpec
    from hpf_common.workspace import OccupancyMap
    from hpf_controller.codec import odometry_from_msg
    from nav_msgs.msg import OccupancyGrid, Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    # no controller: the simulator holds trim, flying east at 15 m/s into a wall 150 m ahead; at 2x real
    # time that leaves the (latched) map 5 s of wall time to reach the simulator, even on a loaded machine
    sim = launch([str(VENV_BIN / "simulator_node"), "--ros-args", "-p", "use_sim_time:=true",
                  "-p", "real_time_factor:=2.0", "-p", "start_x_m:=0.5", "-p", "start_y_m:=200.0"], name="simulator")
    node = Node("vehicle_event_test", context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    spin = lambda: ex.spin_once(timeout_sec=0.02)  # noqa: E731
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    grid = GridSpec.square((0.0, 0.0), 10.0, (40, 40))
    data = np.zeros(grid.shape, dtype=np.int8)
    data[:, 15:17] = 100  # x in [150, 170)
    pub = node.create_publisher(OccupancyGrid, "map", latched)
    pub.publish(occupancy_to_msg(OccupancyMap(grid, data)))
    statuses, odoms = [], []
    node.create_subscription(DiagnosticArray, "uav/sim_status", lambda m: statuses.append(
        (m.status[0].level, m.status[0].message, {kv.key: kv.value for kv in m.status[0].values})), 50)
    node.create_subscription(Odometry, "uav/odom", lambda m: odoms.append(odometry_from_msg(m)), 50)
    wait_for(lambda: any(s[1].startswith("obstacle") for s in statuses), 40,
             f"the obstacle event (statuses {statuses[-3:]}):\n{sim.output()[-2000:]}", poll=spin)
    event = next(s for s in statuses if s[1].startswith("obstacle"))
    assert event[0] == b"\x02"  # ERROR: the flight ended
    assert 150.0 <= float(event[2]["x"]) < 152.0
    wait_for(lambda: any(s[2].get("terminated") == "obstacle" for s in statuses), 20, "the final state", poll=spin)
    n = len(odoms)
    wait_for(lambda: len(statuses) > 0 and statuses[-1][1] == "flight ended: obstacle", 20, "the final status",
             poll=spin)
    # frozen: after the final status every odometry message (a few may still have been in flight
    # when it arrived) holds the same position
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        spin()
    late = odoms[n + 3:]  # skip at most 3 messages in flight when the final status arrived
    assert all(np.allclose(o.position, odoms[-1].position) for o in late)
    assert "obstacle" in sim.output()
    node.destroy_node()


@pytest.mark.dds
def test_node_parameters_are_validated_by_the_core(rclpy_context) -> None:
    from hpf_controller.controller_node import ControllerNode
    from hpf_controller.simulator_node import SimulatorNode
    from rclpy.parameter import Parameter

    ctl = ControllerNode(context=rclpy_context)
    try:
        assert not ctl.set_parameters([Parameter("law", value="pid")])[0].successful
        assert not ctl.set_parameters([Parameter("gain_lambda", value=[1.0, -1.0, 1.0])])[0].successful
        assert not ctl.set_parameters([Parameter("gain_u", value=[1.0, 1.0])])[0].successful
        assert ctl.set_parameters([Parameter("cruise_speed_mps", value=18.0)])[0].successful
        assert ctl.ctl.config.cruise_speed_mps == 18.0
        assert ctl.set_parameters([Parameter("law", value="paper")])[0].successful
        assert ctl.ctl.config.law == "paper"
    finally:
        ctl.destroy_node()
    sim = SimulatorNode(context=rclpy_context)
    try:
        assert not sim.set_parameters([Parameter("stall_speed_mps", value=30.0)])[0].successful  # above cruise
        assert not sim.set_parameters([Parameter("model", value="quadrotor")])[0].successful
        assert sim.set_parameters([Parameter("real_time_factor", value=4.0)])[0].successful
        assert sim.values["real_time_factor"] == 4.0
        too_short = sim.set_parameters([Parameter("max_command_lag_s", value=0.03)])[0]  # < 2 odometry periods
        assert not too_short.successful and "max_command_lag_s" in too_short.reason
        assert sim.set_parameters([Parameter("max_command_lag_s", value=0.1)])[0].successful
    finally:
        sim.destroy_node()


@pytest.mark.dds
def test_simulator_on_wall_time_switches_the_wind_at_the_templates_wall_stamps(rclpy_context) -> None:
    """Without sim time the stamps are wall time at start + simulated time: the templates' stamps are read so."""
    from drift_forecast.codec import template_to_msg
    from hpf_common.grid import GridSpec
    from hpf_common.template import DriftTemplate
    from hpf_controller.simulator_node import SimulatorNode

    sim = SimulatorNode(context=rclpy_context)
    try:
        assert not sim.sim_clock and sim.epoch > 1e9  # wall time
        grid = GridSpec.square((0.0, 0.0), 20.0, (10, 10))
        east = np.zeros((2, *grid.shape))
        east[0] = 4.0
        sim._on_template(template_to_msg(DriftTemplate.zeros(grid, valid_from_s=sim.epoch - 60.0)))
        sim._on_template(template_to_msg(DriftTemplate(grid, east, valid_from_s=sim.epoch + 5.0)))
        wind = sim.sim.wind
        assert len(wind.templates) == 2 and sim.bad_inputs == 0
        point = np.array([100.0, 100.0, 50.0])
        assert np.allclose(wind.truth(4.9, point), 0.0)  # simulated 4.9 s after the start: still calm
        assert np.allclose(wind.truth(5.1, point), [4.0, 0.0, 0.0])  # the template stamped start + 5 s
    finally:
        sim.destroy_node()


@pytest.mark.dds
def test_controller_hold_decisions_in_process(rclpy_context) -> None:
    """The node's hold state machine, driven through its callbacks (no other process): when it holds, what it keeps."""
    from drift_forecast.codec import template_to_msg
    from hpf_common.template import DriftTemplate
    from hpf_controller.codec import odometry_to_msg
    from hpf_controller.controller_node import ControllerNode
    from hpf_controller.state import VehicleOdometry, attitude_quaternion
    from hpf_planner.codec import guidance_to_msg

    field = _radial_field()

    def odom(t: float, pos=(300.0, 300.0), heading=0.0):
        v = 15.0 * np.array([np.cos(heading), np.sin(heading), 0.0])
        return odometry_to_msg(VehicleOdometry(t, np.array([*pos, 50.0]), v, attitude_quaternion(heading, 0.0, 0.0),
                                               np.zeros(3)))

    ctl = ControllerNode(context=rclpy_context)
    try:
        ctl._on_template(template_to_msg(DriftTemplate.zeros(field.grid, valid_from_s=0.0)))
        ctl._on_odom(odom(5.0))
        ctl._on_guidance(guidance_to_msg(field, 40.0))
        assert ctl._hold_ahead() == 0.0 and ctl.hold is None  # stamped ahead, but no window opens: track
        ctl._on_template(template_to_msg(DriftTemplate.zeros(field.grid, valid_from_s=40.0)))
        assert ctl._hold_ahead() == pytest.approx(35.0)  # the window at 40 s: a planned wait
        orbit = ctl.hold
        assert orbit is not None and orbit.fix is not None and np.allclose(orbit.fix, [300.0, 300.0])
        ctl._on_guidance(guidance_to_msg(field, 40.0))  # republished: the same hold
        ctl._on_guidance(guidance_to_msg(field, 40.4))  # re-planned as the window opens: the same hold
        assert ctl.hold is orbit
        ctl._on_odom(odom(20.0, (380.0, 380.0), 1.5))
        assert ctl._hold_ahead() == pytest.approx(20.4) and ctl.hold is orbit  # away from the fix: holding
        ctl._on_odom(odom(35.0, (301.0, 300.0), 0.05))
        assert ctl._hold_ahead() == 0.0 and ctl.held  # at the fix, heading as it came, within half a lap
        ctl._on_odom(odom(36.0, (380.0, 380.0), 1.5))
        assert ctl._hold_ahead() == 0.0  # released: stays released for this policy
        # a new policy far ahead (a clock mismatch): never held, even once its stamp comes within max_hold_s
        ctl._on_template(template_to_msg(DriftTemplate.zeros(field.grid, valid_from_s=700.0)))
        ctl._on_guidance(guidance_to_msg(field, 700.0))
        assert ctl.hold is None and ctl._hold_ahead() == 0.0
        ctl._on_odom(odom(150.0))
        assert ctl._hold_ahead() == 0.0 and ctl.hold is None
        assert "max_hold_s" in ctl._hold_note
        # hold_for_window off: never holds
        ctl._on_guidance(guidance_to_msg(field, 160.0))
        ctl._on_template(template_to_msg(DriftTemplate.zeros(field.grid, valid_from_s=160.0)))
        ctl.values["hold_for_window"] = False
        assert ctl._hold_ahead() == 0.0 and ctl.hold is None
    finally:
        ctl.destroy_node()


def _on_the_launcher(launch, rclpy_context, name: str, *extra: str, real_time_factor: float = 3.0):
    """A simulator on the launcher at (100, 100, 50) heading 0.5 rad, and a test node hearing its clock and odometry.

    ``real_time_factor`` is the flight's: on the launcher the clock runs at real time at most.
    """
    sim = launch([str(VENV_BIN / "simulator_node"), "--ros-args", "-p", "use_sim_time:=true",
                  "-p", f"real_time_factor:={float(real_time_factor)}", "-p", "start_x_m:=100.0",
                  "-p", "start_y_m:=100.0",
                  "-p", "start_z_m:=50.0", "-p", "start_heading_rad:=0.5", "-p", "hold_until_command:=true", *extra],
                 name="simulator")
    node, spin, odoms, clock, _ = _listener(rclpy_context, name)
    wait_for(lambda: len(clock) > 5 and len(odoms) > 5, 30, "the simulator's clock and odometry\n" + sim.output(),
             poll=spin)
    return sim, node, spin, odoms, clock


@pytest.mark.dds
def test_simulator_holds_on_the_launcher_until_the_first_command(launch, rclpy_context) -> None:
    """hold_until_command: the clock runs (at real time) and odometry flows, the vehicle stays put until a uav/cmd."""
    from hpf_controller.codec import command_to_msg
    from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand
    from sensor_msgs.msg import JointState

    sim, node, spin, odoms, clock = _on_the_launcher(launch, rclpy_context, "launcher_test")
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        spin()
    held = np.array([o.position for o in odoms])
    # the clock runs on the launcher, at real time there (not the flight's 3x): ~1.5 s in 1.5 s of wall time
    assert 0.5 < clock[-1] - clock[0] < 2.5, clock[-1] - clock[0]
    assert np.allclose(held, [100.0, 100.0, 50.0], atol=1e-9)  # but the vehicle has not moved
    pub = node.create_publisher(JointState, "uav/cmd", 10)
    n_held = len(odoms)
    trim = ControlCommand(stamp_s=clock[-1], names=FIXED_WING_CONTROLS, values=np.array([3.0, 0.05, 0.0]),
                          rates=np.zeros(3))
    wait_for(lambda: (pub.publish(command_to_msg(trim)) or True) and len(odoms) > n_held + 20
             and np.linalg.norm(odoms[-1].position[:2] - [100.0, 100.0]) > 5.0, 30,
             "the vehicle to leave the launcher after a command\n" + sim.output(), poll=spin)
    moved = odoms[-1].position[:2] - np.array([100.0, 100.0])
    assert abs(np.arctan2(moved[1], moved[0]) - 0.5) < 0.2  # off along its start heading
    assert "released" in sim.output()


@pytest.mark.dds
def test_simulator_takes_off_only_once_every_odometry_subscriber_is_matched(launch, rclpy_context) -> None:
    """launch_min_subscribers: commands alone do not release the launcher until uav/odom has that many readers."""
    from hpf_controller.codec import command_to_msg
    from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    sim, node, spin, odoms, clock = _on_the_launcher(launch, rclpy_context, "launcher_readers_test",
                                                     "-p", "launch_min_subscribers:=3")
    pub = node.create_publisher(JointState, "uav/cmd", 10)
    trim = lambda: ControlCommand(stamp_s=clock[-1], names=FIXED_WING_CONTROLS,  # noqa: E731
                                  values=np.array([3.0, 0.05, 0.0]), rates=np.zeros(3))
    wait_for(lambda: node.count_subscribers("uav/cmd") >= 1, 20, "the simulator's command subscription", poll=spin)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:  # 2 s of commands with one odometry reader: still on the launcher
        pub.publish(command_to_msg(trim()))
        spin()
    assert np.allclose(odoms[-1].position, [100.0, 100.0, 50.0], atol=1e-9)
    assert "1 of 3 uav/odom subscribers" in sim.output()
    n_before = len(odoms)
    for _ in range(2):  # two more readers: the next command releases it
        node.create_subscription(Odometry, "uav/odom", lambda m: None, 10)
    wait_for(lambda: (pub.publish(command_to_msg(trim())) or True) and len(odoms) > n_before + 20
             and np.linalg.norm(odoms[-1].position[:2] - [100.0, 100.0]) > 5.0, 30,
             "the vehicle to take off once three readers match\n" + sim.output(), poll=spin)
    assert "released" in sim.output() and "taking off anyway" not in sim.output()


@pytest.mark.dds
def test_simulator_wind_switches_at_the_template_stamp_after_time_on_the_launcher(launch, rclpy_context) -> None:
    """The truth wind runs on the clock the stamps use, also after seconds on the launcher.

    The vehicle sits on the launcher for more than 3 s of sim time in a calm template (at real time there), then
    flies on fixed trim commands at 6x; a 6 m/s wind (toward +x) then comes stamped 8 s ahead. The ground velocity
    jumps by the wind step (the airspeed is a state: it does not jump) at the template's stamp. Before the fix, the
    launcher's time was left out of the simulated time and the jump came that much later.
    """
    from drift_forecast.codec import template_to_msg
    from hpf_common.grid import GridSpec
    from hpf_common.ros.qos import qos
    from hpf_common.template import DriftTemplate
    from hpf_controller.codec import command_to_msg
    from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand
    from sensor_msgs.msg import JointState, PointCloud2

    gust = np.array([6.0, 0.0])
    sim, node, spin, odoms, clock = _on_the_launcher(launch, rclpy_context, "launcher_wind_test", real_time_factor=6.0)
    pub_tpl = node.create_publisher(PointCloud2, "drift/templates", qos("drift/templates"))
    pub = node.create_publisher(JointState, "uav/cmd", 10)
    grid = GridSpec.square((0.0, 0.0), 20.0, (50, 50))
    pub_tpl.publish(template_to_msg(DriftTemplate.zeros(grid, valid_from_s=0.0)))
    wait_for(lambda: clock[-1] > 3.5 and node.count_subscribers("uav/cmd") >= 1, 30,
             "3.5 s of sim time on the launcher\n" + sim.output(), poll=spin)
    assert np.allclose(odoms[-1].position, [100.0, 100.0, 50.0], atol=1e-9)
    trim = lambda: ControlCommand(stamp_s=clock[-1], names=FIXED_WING_CONTROLS,  # noqa: E731
                                  values=np.array([3.0, 0.05, 0.0]), rates=np.zeros(3))
    wait_for(lambda: (pub.publish(command_to_msg(trim())) or True)
             and np.linalg.norm(odoms[-1].position[:2] - [100.0, 100.0]) > 5.0, 30,
             "the vehicle to take off\n" + sim.output(), poll=spin)
    switch_s = float(np.ceil(clock[-1])) + 8.0  # 1.3 s of wall time at 6x for the template to arrive
    steady = np.broadcast_to(gust[:, None, None], (2, *grid.shape)).copy()
    pub_tpl.publish(template_to_msg(DriftTemplate(grid, steady, valid_from_s=switch_s)))
    wait_for(lambda: (pub.publish(command_to_msg(trim())) or True) and clock[-1] > switch_s + 3.0, 60,
             "the flight past the wind switch\n" + sim.output(), poll=spin)
    t = np.array([o.stamp_s for o in odoms])
    v = np.array([o.velocity[:2] for o in odoms])
    flying = np.flatnonzero(np.linalg.norm(np.array([o.position[:2] for o in odoms]) - [100.0, 100.0], axis=1) > 0)
    assert flying.size and t[flying[0]] > 3.5  # seconds on the launcher before the take-off
    jumps = np.flatnonzero(np.linalg.norm(np.diff(v, axis=0), axis=1) > 3.0) + 1
    assert jumps.size == 1, f"one wind step expected, ground-velocity jumps at {t[jumps]}"
    k = jumps[0]
    # the jump straddles the template's stamp (the simulated time is a float sum of steps: 1 us slack); a jump
    # between later samples is a late switch (before the fix: by the time on the launcher)
    assert t[k - 1] - 1e-6 <= switch_s <= t[k] + 1e-6, f"wind switched between {t[k - 1]:.2f} and " \
        f"{t[k]:.2f} s, template at {switch_s} s"
    np.testing.assert_allclose(v[k] - v[k - 1], gust, atol=0.5)  # the step is the wind's, not the airframe's


@pytest.mark.dds
def test_simulator_lockstep_waits_for_the_controller_and_hands_a_silent_one_to_the_failsafe(launch,
                                                                                           rclpy_context) -> None:
    """max_command_lag_s: the clock stops max_command_lag_s past the last command; silence for command_timeout_s of
    wall time hands the vehicle to its own failsafe loiter (a circle inside the map), never to the stale command.

    The lockstep runs at 3x; the minute of failsafe loiter (the simulator flying on its own) at 10x.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from drift_forecast.codec import occupancy_to_msg
    from hpf_common.grid import GridSpec
    from hpf_common.workspace import OccupancyMap
    from hpf_controller.codec import command_to_msg, odometry_from_msg
    from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand
    from nav_msgs.msg import OccupancyGrid, Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    # command_timeout_s (silent) leaves the checks of the held clock below 0.75 of it, after the clock has run on to
    # the lag: on a loaded machine running on 1.2 s of sim time at 3x can take most of a second of wall time
    lag, silent = 0.2, 2.0
    node = Node("lockstep_test", context=rclpy_context)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    grid = GridSpec.square((0.0, 0.0), 10.0, (100, 100))  # an open 1 km square
    node.create_publisher(OccupancyGrid, "map", latched).publish(
        occupancy_to_msg(OccupancyMap(grid, np.zeros(grid.shape, dtype=np.int8))))
    sim = launch([str(VENV_BIN / "simulator_node"), "--ros-args", "-p", "use_sim_time:=true",
                  "-p", "real_time_factor:=3.0", "-p", "start_x_m:=300.0", "-p", "start_y_m:=500.0",
                  "-p", "start_z_m:=50.0", "-p", f"max_command_lag_s:={lag}", "-p", f"command_timeout_s:={silent}"],
                 name="simulator")
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    spin = lambda: ex.spin_once(timeout_sec=0.02)  # noqa: E731
    clock, statuses, odom_msgs = [], [], []
    # /clock kept 10 deep: a reader behind (at 10x) drops the oldest, so the clock it heard is never more than
    # 10 periods (0.2 s of sim time) behind the simulator's once it has caught up with those
    node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec + 1e-9 * m.clock.nanosec), 10)
    node.create_subscription(DiagnosticArray, "uav/sim_status", lambda m: statuses.append(
        {kv.key: kv.value for kv in m.status[0].values}), 50)
    # kept as messages, decoded at the end: at 10x this node must keep up with 500 odometry messages a wall second
    node.create_subscription(Odometry, "uav/odom", odom_msgs.append, 200)
    pub = node.create_publisher(JointState, "uav/cmd", 10)
    params = AsyncParameterClient(node, "simulator_node")
    wait_for(lambda: len(clock) > 5 and pub.get_subscription_count() > 0 and params.services_are_ready(), 30,
             "the simulator's clock\n" + sim.output(), poll=spin)

    def real_time_factor(value: float) -> None:
        future = params.set_parameters([Parameter("real_time_factor", value=value)])
        wait_for(future.done, 20, f"real_time_factor {value}\n" + sim.output(), poll=spin)
        assert all(r.successful for r in future.result().results)

    def command() -> float:
        # stamped 1 s of sim time (1/3 s of wall time) ahead of the clock received, so that the lag is still
        # ahead of the free-running simulation when the command arrives, even on a loaded machine
        stamp = clock[-1] + 1.0
        pub.publish(command_to_msg(ControlCommand(stamp_s=stamp, names=FIXED_WING_CONTROLS,
                                                  values=np.array([3.0, 0.05, 0.0]), rates=np.zeros(3))))
        return stamp

    def held_after(stamp: float) -> float:
        """The clock once it has run on up to the lag (one period short at most) and then 0.5 s of wall time more
        (at 3x that would run 1.5 s further): silent, but for less than 0.75 command_timeout_s since the command."""
        sent = time.monotonic()
        wait_for(lambda: clock[-1] >= stamp + lag - 0.02 - 1e-6, 0.75 * silent,
                 f"the clock to run on to the lag past {stamp}", poll=spin)
        end = min(time.monotonic() + 0.5, sent + 0.75 * silent)
        while time.monotonic() < end:
            spin()
        return clock[-1]

    stamp = command()
    held = held_after(stamp)
    assert held <= stamp + lag + 1e-6, (stamp, held)  # at 3x, 0.5 s of wall time would have run 1.5 s
    assert held >= stamp + lag - 0.02 - 1e-6, (stamp, held)  # and it ran on up to the lag (one period short at most)
    wait_for(lambda: clock[-1] > stamp + 1.0, 10 * silent, "the failsafe to take the silent controller's vehicle",
             poll=spin)
    wait_for(lambda: statuses and statuses[-1].get("failsafe") == "True", 10, "failsafe in the status", poll=spin)
    assert int(statuses[-1]["lockstep_waits"]) > 0 and int(statuses[-1]["failsafes"]) == 1
    assert "failsafe loiter, radius" in sim.output(), sim.output()[-2000:]
    # the loiter circles inside the map: 60 s of sim time (6 s of wall time at 10x) stays inside, clear of the edge
    t_loss = clock[-1]
    real_time_factor(10.0)
    wait_for(lambda: clock[-1] > t_loss + 60.0, 60, "a minute of failsafe loiter", poll=spin)
    real_time_factor(3.0)
    odoms = [odometry_from_msg(m) for m in odom_msgs]
    flown = np.array([o.position[:2] for o in odoms if o.stamp_s >= t_loss])
    assert flown.shape[0] > 1000 and flown.min() >= 30.0 and flown.max() <= 970.0, (flown.min(), flown.max())
    banks = np.array([o.stamp_s for o in odoms])
    assert np.all(np.diff(banks) > 0)
    # a command again: the failsafe ends and the lockstep resumes (the clock heard is this node's at 3x again first)
    t_slow = clock[-1]
    wait_for(lambda: clock[-1] > t_slow + 1.0, 10, "a second of sim time at 3x", poll=spin)
    stamp = command()
    held = held_after(stamp)
    assert stamp + lag - 0.02 - 1e-6 <= held <= stamp + lag + 1e-6, (stamp, held)  # back in step
    assert "failsafe loiter ended" in sim.output()
    node.destroy_node()


@pytest.mark.dds
def test_controller_holds_on_an_orbit_for_a_template_window_and_leaves_at_the_hold_point(launch, rclpy_context) -> None:
    """A guidance stamped at a template window still to open is a planned wait: an orbit, left at the hold point.

    The forecast has two (still-air) templates, from 0 and from 40 s; the guidance is stamped 40 s. The same
    guidance stamped 40 s ahead WITHOUT a window opening (a vehicle ahead of its planned pass times) is tracked
    at once: checked first. The simulator starts at 3x; once the hold has begun, the lap and the flight on to the
    target run at 10x (in lockstep with the controller: max_command_lag_s, so a slow controller slows the clock
    instead of flying stale commands). The start is 360 m from the target: the flight after the hold need not be
    longer to show that the vehicle goes on to the target.
    """
    from drift_forecast.codec import template_to_msg
    from hpf_common.ros.qos import qos
    from hpf_common.template import DriftTemplate
    from hpf_planner.codec import guidance_to_msg
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    ctl = launch([str(VENV_BIN / "controller_node"), "--ros-args", "-p", "use_sim_time:=true",
                  "-p", "target_altitude_m:=50.0", "-p", "hold_radius_m:=80.0", "-p", "timeout_s:=1.5",
                  "-p", "planner_timeout_s:=0.0"],
                 name="controller")
    node, spin, odoms, clock, statuses = _listener(rclpy_context, "hold_dds_test")
    logs = lambda: (f"\n--- statuses: {[s[1] for s in statuses[-4:]]}\n--- simulator:\n{sim.output()[-2000:]}"  # noqa
                    f"\n--- controller:\n{ctl.output()[-3000:]}")
    field = _radial_field()
    stamp = 40.0
    pub = node.create_publisher(type(guidance_to_msg(field)), "hpf/guidance", qos("hpf/guidance"))
    pub_tpl = node.create_publisher(type(guidance_to_msg(field)), "drift/templates", qos("drift/templates"))
    wait_for(lambda: node.count_subscribers("hpf/guidance") >= 1 and node.count_subscribers("drift/templates") >= 1,
             30, "the controller", poll=spin)
    pub_tpl.publish(template_to_msg(DriftTemplate.zeros(field.grid, valid_from_s=0.0)))
    # the planned wait is on the wire before the simulator starts (as in a mission): the policy begins at sim 40 s
    pub.publish(guidance_to_msg(field, stamp))
    # on the launcher until the controller's first command; in lockstep with it (as the scenarios run)
    sim = launch([str(VENV_BIN / "simulator_node"), "--ros-args", "-p", "use_sim_time:=true",
                  "-p", "real_time_factor:=3.0", "-p", "start_x_m:=400.0", "-p", "start_y_m:=300.0",
                  "-p", "start_z_m:=50.0", "-p", "start_heading_rad:=0.0", "-p", "hold_until_command:=true",
                  "-p", "max_command_lag_s:=0.1"], name="simulator")
    wait_for(lambda: len(clock) > 5 and len(odoms) > 5, 30, "the simulator's clock and odometry" + logs(), poll=spin)
    params = AsyncParameterClient(node, "simulator_node")
    wait_for(params.services_are_ready, 20, "the simulator's parameter services" + logs(), poll=spin)
    # only the template from 0 s: no window opens before the stamp, so no hold (the vehicle tracks at once)
    wait_for(lambda: any("tracking" in s[1] for s in statuses), 20, "tracking without a window" + logs(), poll=spin)
    assert not any("holding" in s[1] for s in statuses)
    # now the window at 40 s: the same stamp is a planned wait; a new guidance message (a replan) starts the hold
    pub_tpl.publish(template_to_msg(DriftTemplate.zeros(field.grid, valid_from_s=stamp)))
    stamp = 40.0 + 1e-3
    pub.publish(guidance_to_msg(field, stamp))
    wait_for(lambda: any("holding for the policy" in s[1] for s in statuses), 20, "the hold" + logs(), poll=spin)
    hold = next(s for s in statuses if "holding for the policy" in s[1])
    assert "left at (" in hold[1], hold[1]
    fix = np.array([float(hold[2]["hold_fix_x"]), float(hold[2]["hold_fix_y"])])
    at_start = min(odoms, key=lambda o: abs(o.stamp_s - hold[0])).position[:2]
    assert np.hypot(*(fix - at_start)) < 15.0, (fix, at_start)  # the fix is where the vehicle was
    radius = float(hold[2]["hold_radius_m"])
    centre = np.array([float(hold[2]["hold_centre_x"]), float(hold[2]["hold_centre_y"])])
    assert 40.0 <= radius <= 80.0 and abs(np.hypot(*(centre - fix)) - radius) < 1e-6  # an orbit through the fix
    assert float(hold[2]["hold_until_s"]) == pytest.approx(stamp, abs=0.01)  # 40 s (or its re-publication)
    lap = 2 * np.pi * radius / 15.0
    future = params.set_parameters([Parameter("real_time_factor", value=10.0)])  # the lap and the rest at 10x
    wait_for(future.done, 20, "real_time_factor 10" + logs(), poll=spin)
    assert all(r.successful for r in future.result().results)
    wait_for(lambda: any("tracking" in s[1] for s in statuses if s[0] > hold[0]), 120,
             "the hold to end" + logs(), poll=spin)
    left = next(s for s in statuses if s[0] > hold[0] and "tracking" in s[1])
    # left on the pass through the hold point nearest the stamp: within half a lap of it (and the odometry's period)
    assert stamp - 0.5 * lap - 1.0 <= left[0] <= stamp + 0.5 * lap + 1.0, (left[0], stamp, lap)
    during = np.array([o.position[:2] for o in odoms if hold[0] <= o.stamp_s <= left[0]])
    r = np.hypot(*(during - centre).T)
    assert during.shape[0] > 50 and r.max() < radius + 40.0, r.max()  # on the orbit, not drifting off
    # the status can arrive before the odometry of the same instant
    wait_for(lambda: odoms[-1].stamp_s >= left[0], 10, "odometry past the exit" + logs(), poll=spin)
    at_exit = next(o for o in odoms if o.stamp_s >= left[0]).position[:2]
    assert np.hypot(*(at_exit - fix)) < max(0.3 * radius, 15.0) + 5.0, (at_exit, fix)
    dist = lambda: float(np.hypot(*(odoms[-1].position[:2] - TARGET)))  # noqa: E731
    wait_for(lambda: dist() < 40.0, 90, "the vehicle to reach the target after the hold" + logs(), poll=spin)
    assert sim.alive() and ctl.alive()
    node.destroy_node()
