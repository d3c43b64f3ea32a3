"""simulator_node: the vehicle (eq. 5, or eq. 22) flown in the forecast wind, as a ROS 2 node.

Subscribes ``uav/cmd`` (held between commands), ``drift/templates`` (the wind, switching at
their stamps by the ``drift_forecast.timeline.Forecast`` rule, the first before the first stamp:
a :class:`~hpf_controller.simulation.WindModel`), ``map`` (obstacles for event detection). Publishes ``uav/odom`` every
``odom_period_s`` of simulated time, ``uav/trajectory`` (the flown path, 1 Hz), ``uav/sim_status``
(diagnostics: events and the final state) and, with ``use_sim_time``, ``/clock``: the simulator
IS the clock source, so its own stepping runs on a steady wall timer scaled by
``real_time_factor`` (0 = as fast as the timer allows), never on the ``/clock`` it publishes.
Obstacle entry and ground contact end the flight (the state freezes, reported as final); stall
and leaving the workspace are reported and the flight goes on. See docs/vehicle.md.

Deterministic lockstep (``lockstep: true``): the simulated time advances one odometry period only
when the controller's command ANSWERING the current odometry (stamped with its stamp) is in; the
controller (``controller_node lockstep``) answers only once the planner has acknowledged the step
(``planner_node lockstep``: sim time stays frozen while a plan the vehicle waits for is computed).
Nothing then depends on wall time: the same scenario gives the same flight, as fast as the nodes
answer (``real_time_factor`` 0) or paced at most at ``real_time_factor``. The clock stays at 0 on
the launcher. An unanswered odometry is re-sent every ``LOCKSTEP_RESEND_S`` of wall time (a reader
that matched late).

Vehicle-side failsafe (as an autopilot's offboard loss, PX4's ``COM_OF_LOSS_T`` and its loss action):
when ``uav/cmd`` stops for ``command_timeout_s`` (1 s) the simulator's own "autopilot" flies a
wind-compensated loiter inside the map and out of ``failsafe_margin_m`` of obstacles
(:class:`~hpf_controller.failsafe.FailsafeLoiter`, in the truth wind it flies in), centred near where
the commands stopped; it never flies on stale commands. The timeout is of simulated time while the
simulation runs free, of wall time while it waits for commands (``max_command_lag_s`` or the strict
lockstep, where sim time stands still): in the strict lockstep only once the controller's heartbeat
(``uav/controller_heartbeat``) has gone silent too, so a controller that waits for a slow plan keeps the
clock frozen. In the failsafe the simulation runs at ``real_time_factor`` (at most 1 in the strict
lockstep); the first command ends it (the strict lockstep then waits for the answer to the current
odometry again).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from drift_forecast.codec import HEARTBEAT_QOS, heartbeat_from_msg, occupancy_from_msg, template_from_msg
from drift_forecast.liveness import Liveness
from drift_forecast.ros_node import ManagedNode, run_node
from hpf_planner.workspace import Workspace
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, PointCloud2

from .codec import command_from_msg, declare_parameters, odometry_to_msg, path_to_msg, seconds_to_stamp, status_msg
from .control_law import loiter_controls
from .failsafe import FailsafeLoiter, peak_wind_mps
from .models import FixedWingModel, FixedWingParams, SphericalModel
from .simulation import MAX_STEP_S, ForecastError, Simulator, WindModel

LATCHED_1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TEMPLATES_QOS = QoSProfile(depth=32, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
RELIABLE_1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
TERMINAL = ("obstacle", "ground")
TICK_S = 0.01  # wall period of the stepping timer
#: Longest wait on the launcher for launch_min_subscribers after the first command, wall s.
LAUNCH_WAIT_S = 10.0
#: Deterministic lockstep: an odometry not answered within this many wall seconds is published again.
LOCKSTEP_RESEND_S = 0.25
#: Deterministic lockstep: samples a reliable writer keeps for readers outside the barrier (a recorder).
LOCKSTEP_DEPTH = 2000

PARAMS = {  # name: (default, description, range)
    "model": ("fixed_wing", "fixed_wing (eq. 5) | spherical (eq. 22)", None),
    "start_x": (0.0, "start x, m (ENU, map)", None),
    "start_y": (0.0, "start y, m", None),
    "start_z": (50.0, "start altitude, m", None),
    "start_heading": (0.0, "start heading, rad (ENU, from +x counter-clockwise)", (-7.0, 7.0)),
    "initial_airspeed_mps": (15.0, "start airspeed (level trim), m/s", (0.1, 100.0)),
    "mass_kg": (2.5, "M, kg", (0.01, 1000.0)),
    "wing_area_m2": (0.55, "S, m^2", (1e-3, 100.0)),
    "cl0": (0.1, "C_L0", (-1.0, 2.0)),
    "cl_alpha_per_rad": (5.0, "C_La, 1/rad", (0.1, 20.0)),
    "cd0": (0.03, "C_D0", (0.0, 1.0)),
    "induced_drag_k": (0.05, "k in C_D = C_D0 + k C_L^2", (0.0, 1.0)),
    "max_thrust_n": (15.0, "T+, N", (0.01, 1e4)),
    "alpha_min_rad": (-0.15, "eps-, rad", (-1.0, 0.0)),
    "alpha_max_rad": (0.25, "eps+, rad", (0.0, 1.0)),
    "max_bank_rad": (0.7, "|sigma| bound, rad", (0.01, 1.5)),
    "stall_speed_mps": (8.0, "stall below this airspeed, m/s", (0.1, 100.0)),
    "dt_s": (MAX_STEP_S, "RK4 step, s", (1e-4, MAX_STEP_S)),
    "odom_period_s": (0.02, "uav/odom period in sim time, s (50 Hz)", (MAX_STEP_S, 1.0)),
    "real_time_factor": (1.0, "sim seconds per wall second (0 = as fast as possible)", (0.0, 1000.0)),
    "hold_until_command": (False, "hold the vehicle at its start pose (the clock runs, at real time at most) "
                           "until the first uav/cmd", None),
    "launch_min_subscribers": (0, "with hold_until_command: also wait until uav/odom has this many matched "
                               f"subscribers (a recorder that must not miss the take-off; at most "
                               f"{LAUNCH_WAIT_S:g} s of wall time after the first command)", (0, 100)),
    "launch_min_templates": (0, "with hold_until_command: also wait until this many drift templates are in (the "
                             "truth wind: a simulator that takes off before its latched forecast arrives flies calm "
                             "air while the controller compensates the forecast; same wait cap)", (0, 1000)),
    "max_command_lag_s": (0.0, "lockstep: never run more than this far (sim time) past the last uav/cmd's stamp, "
                          "s (0 = free-running); a controller silent for command_timeout_s of wall time hands the "
                          "vehicle to the failsafe loiter", (0.0, 60.0)),
    "command_timeout_s": (1.0, "vehicle-side failsafe (PX4's COM_OF_LOSS_T): no uav/cmd for this long -> the "
                          "simulator's own wind-compensated loiter, s (sim time running free, wall time while "
                          "waiting for commands; 0 = off: hold the last command)", (0.0, 60.0)),
    "lockstep_command_timeout_s": (3.0, "the same in the strict lockstep, s of wall time (sim time stands still while "
                                   "it waits: the vehicle flies nothing on stale commands, and a starved controller "
                                   "must not change a deterministic flight)", (0.0, 60.0)),
    "failsafe_margin_m": (30.0, "the failsafe loiter's circle keeps this far from obstacles and the map edge, m (the "
                          "planner's inflation_radius)", (0.0, 1e4)),
    "lockstep": (False, "deterministic lockstep: advance one odom_period_s only on the controller's command that "
                 "answers the current odometry (the clock is frozen until then; max_command_lag_s is not used)",
                 None),
    "ground_altitude_m": (0.0, "ground height, m", None),
    "forecast_error_seed": (0, "seed of the forecast error", (0, 2**31 - 1)),
    "forecast_error_speed_scale": (0.0, "relative wind speed error (sigma)", (0.0, 5.0)),
    "forecast_error_direction_rad": (0.0, "wind direction error (sigma), rad", (0.0, 3.2)),
    "forecast_error_bias_mps": (0.0, "wind bias per axis (sigma), m/s", (0.0, 100.0)),
    "forecast_error_gust_mps": (0.0, "rms of the gust field, m/s", (0.0, 100.0)),
    "forecast_error_gust_wavelength_m": (200.0, "gust wavelength, m", (1.0, 1e6)),
    "trajectory_max_points": (5000, "points kept in uav/trajectory", (2, 1000000)),
    "frame_id": ("map", "world frame", None),
}


def build(v: dict) -> tuple[FixedWingModel | SphericalModel, ForecastError]:
    """Model and forecast error from parameter values (the core validates; ValueError names the value)."""
    lag, period = v["max_command_lag_s"], v["odom_period_s"]
    if 0 < lag < 2 * period:
        # the controller's sim-time timer must be able to fire inside the lag, or every command stalls the clock
        raise ValueError(f"max_command_lag_s must be 0 (off) or >= 2 odom_period_s ({2 * period:g} s), and at least "
                         f"the controller's period plus one odometry period; got {lag:g}")
    if v["model"] == "spherical":
        model: FixedWingModel | SphericalModel = SphericalModel()
    elif v["model"] == "fixed_wing":
        model = FixedWingModel(FixedWingParams(
            mass_kg=v["mass_kg"], wing_area_m2=v["wing_area_m2"], cl0=v["cl0"], cl_alpha_per_rad=v["cl_alpha_per_rad"],
            cd0=v["cd0"], induced_drag_k=v["induced_drag_k"], thrust_bounds_n=(0.0, v["max_thrust_n"]),
            alpha_bounds_rad=(v["alpha_min_rad"], v["alpha_max_rad"]), bank_bounds_rad=(-v["max_bank_rad"],
                                                                                        v["max_bank_rad"]),
            stall_speed_mps=v["stall_speed_mps"], cruise_airspeed_mps=v["initial_airspeed_mps"]))  # start above stall
    else:
        raise ValueError(f"model must be fixed_wing or spherical, got {v['model']!r}")
    model.trim(v["initial_airspeed_mps"])  # raises if the start cannot trim
    error = ForecastError(seed=v["forecast_error_seed"], speed_scale_sigma=v["forecast_error_speed_scale"],
                          direction_sigma_rad=v["forecast_error_direction_rad"],
                          bias_sigma_mps=v["forecast_error_bias_mps"], gust_sigma_mps=v["forecast_error_gust_mps"],
                          gust_wavelength_m=v["forecast_error_gust_wavelength_m"])
    return model, error


class SimulatorNode(ManagedNode):
    """Steps the plant on a steady timer; publishes odometry, clock, trajectory and status (a managed node).

    ``configure`` places the vehicle (``start_*``, ``hold_until_command``, ``launch_*`` as the parameters say
    then: ``hpf-mission`` sets the take-off heading along the plan before it configures the simulator);
    ``activate`` starts the clock and the physics.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("simulator_node", **kwargs)
        self.values = declare_parameters(self, PARAMS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.start_managed()

    def configure_node(self) -> None:
        """Validate the parameters, place the vehicle, make the topics and the timers."""
        self.model, error = build(self.values)
        v = self.values
        trim = self.model.trim(v["initial_airspeed_mps"])
        lam = trim.lam.copy()
        lam[self.model.heading_index] = v["start_heading"]
        self.sim = Simulator(self.model, np.array([v["start_x"], v["start_y"], v["start_z"]]), lam, trim.u,
                             wind=WindModel(error=error), ground_altitude_m=v["ground_altitude_m"], dt_s=v["dt_s"])
        self.sim_clock = bool(self.get_parameter("use_sim_time").value)
        self.epoch = 0.0 if self.sim_clock else time.time()  # stamps = epoch + simulated time
        self.trail: list[tuple[float, np.ndarray]] = [(self.sim.t, self.sim.position.copy())]
        self.terminated: str | None = None
        self.bad_inputs = 0
        # on the launcher: until the first command the clock runs (the controller's timers need it) but the
        # vehicle does not move, so a controller that connects late does not find it flown off unguided
        self.holding = bool(v["hold_until_command"])
        self.first_cmd_wall: float | None = None  # when the first command came while on the launcher (wall)
        # lockstep (max_command_lag_s > 0): the stamp of the last command and when it arrived (wall)
        self.last_cmd_stamp: float | None = None
        self.last_cmd_wall = -np.inf
        self.lockstep_waits = 0  # ticks on which the simulation waited for the controller
        # vehicle-side failsafe: the loiter flown while commands are lost, when the last command came (sim, wall)
        self.failsafe: FailsafeLoiter | None = None
        self.failsafe_u: np.ndarray | None = None  # the constant-bank fallback where no orbit fits
        self.failsafes = 0
        self.failsafe_debt = 0.0  # sim seconds owed to the failsafe loiter's pace
        self.last_cmd_sim = -np.inf
        self.loss_timeout_s = v["lockstep_command_timeout_s"] if v["lockstep"] else v["command_timeout_s"]
        self.controller = Liveness(self.loss_timeout_s or 1.0)
        self.strict = bool(v["lockstep"])  # deterministic lockstep
        self.answered = False  # strict: the command for the current odometry is in (and applied)
        self.ready = not (self.strict and self.holding)  # strict: the first odometry may go out
        self.started_wall = time.monotonic()
        self.last_publish_wall = -np.inf
        # lockstep runs as fast as the controller answers: a reader that is not in the barrier (a recorder) falls
        # behind, and a reliable writer that keeps 10 samples drops the ones it has not acknowledged
        deep = QoSProfile(depth=LOCKSTEP_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_odom = self.create_publisher(Odometry, "uav/odom", deep if self.strict else RELIABLE_10)
        self.pub_traj = self.create_publisher(Path, "uav/trajectory", RELIABLE_1)
        self.pub_status = self.create_publisher(DiagnosticArray, "uav/sim_status", RELIABLE_10)
        self.pub_clock = (self.create_publisher(ClockMsg, "/clock", deep if self.strict else RELIABLE_10)
                          if self.sim_clock else None)
        self.create_subscription(JointState, "uav/cmd", self._on_cmd, RELIABLE_10)
        self.create_subscription(DiagnosticStatus, "uav/controller_heartbeat", self._on_controller_beat, HEARTBEAT_QOS)
        self.create_subscription(PointCloud2, "drift/templates", self._on_template, TEMPLATES_QOS)
        self.create_subscription(OccupancyGrid, "map", self._on_map, LATCHED_1)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.last_wall = time.monotonic()
        self.debt = 0.0
        self.create_timer(TICK_S, self._on_tick, clock=steady)
        self.create_timer(1.0, self._publish_slow, clock=steady)
        self.get_logger().info(f"simulating {v['model']} from ({v['start_x']}, {v['start_y']}, {v['start_z']}) "
                               f"heading {v['start_heading']:.2f} rad, real_time_factor {v['real_time_factor']}, "
                               f"sim clock {'on' if self.sim_clock else 'off'}"
                               + (", holding until the first command" if self.holding else ""))

    def activate_node(self) -> None:
        """The clock starts now: wall time spent inactive is not owed to the simulation."""
        self.last_wall = self.started_wall = time.monotonic()
        self.debt = 0.0

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        values = dict(self.values)
        values.update({p.name: p.value for p in params if p.name in PARAMS})
        try:
            build(values)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = values  # real_time_factor applies at once; the vehicle's parameters at restart
        return SetParametersResult(successful=True)

    def _reject(self, what: str, exc: Exception) -> None:
        self.bad_inputs += 1
        self.get_logger().error(f"rejected {what}: {exc}", throttle_duration_sec=5.0)
        self._publish_status(f"rejected {what}: {exc}", 1)

    def _on_controller_beat(self, msg: DiagnosticStatus) -> None:
        try:
            beat = heartbeat_from_msg(msg)
        except ValueError as exc:
            self._reject("controller heartbeat", exc)
            return
        if beat.node == "controller_node":
            self.controller.beat(beat, time.monotonic())

    def _end_failsafe(self) -> None:
        if self.failsafe is not None or self.failsafe_u is not None:
            self.failsafe = self.failsafe_u = None
            self.get_logger().info("commands again: failsafe loiter ended")
            self._publish_status("commands again: failsafe loiter ended", 0)

    def _on_cmd(self, msg: JointState) -> None:
        try:
            cmd = command_from_msg(msg, self.model.control_names)
            if self.strict:
                self._on_lockstep_cmd(cmd)
                return
            self._end_failsafe()
            self.sim.set_controls(cmd.values, cmd.rates)
            self.last_cmd_stamp, self.last_cmd_wall, self.last_cmd_sim = cmd.stamp_s, time.monotonic(), self.sim.t
            if self.holding:
                self._release_from_launcher()
        except ValueError as exc:
            self._reject("uav/cmd", exc)

    def _on_lockstep_cmd(self, cmd: Any) -> None:
        """Strict lockstep: the command for the current odometry applies and the next step runs (others are late)."""
        if self.failsafe is not None or self.failsafe_u is not None:  # the controller is back: wait for its answer
            self.last_cmd_wall = time.monotonic()
            self._end_failsafe()
            self.answered = False
            self._publish_state()
            return
        if not self.ready or self.terminated or abs(cmd.stamp_s - (self.epoch + self.sim.t)) > 1e-6 or self.answered:
            return  # before the first odometry, an answer to an earlier (re-sent) odometry, or a second answer
        self.sim.set_controls(cmd.values, cmd.rates)
        self.last_cmd_stamp, self.last_cmd_wall = cmd.stamp_s, time.monotonic()
        self.answered = True
        if self.holding:
            self.holding = False
            self.get_logger().info("first command at t=0: released")
        self._lockstep_step()

    def _launch_ready(self, since_wall: float, anyway: str) -> bool:
        """Whether uav/odom has launch_min_subscribers readers and launch_min_templates templates are in.

        True as well once LAUNCH_WAIT_S of wall time have passed since ``since_wall`` (with a warning ending
        ``anyway``). In the strict lockstep nothing is published before: the first odometry must carry the wind
        the simulation flies in (its ground velocity is air plus wind), and every reader must get it.
        """
        want, have = int(self.values["launch_min_subscribers"]), self.count_subscribers("uav/odom")
        want_wind, have_wind = int(self.values["launch_min_templates"]), len(self.sim.wind.templates)
        if have >= want and have_wind >= want_wind:
            return True
        waited = time.monotonic() - since_wall
        missing = f"{have} of {want} uav/odom subscribers and {have_wind} of {want_wind} drift templates"
        if waited < LAUNCH_WAIT_S:
            self.get_logger().info(f"on the launcher: {missing}", throttle_duration_sec=1.0)
            return False
        self.get_logger().warning(f"on the launcher {waited:.1f} s with {missing}: {anyway}")
        return True

    def _lockstep_step(self) -> None:
        """Advance one odometry period if the current odometry is answered, the launcher left and the pace allows."""
        if not self.answered or self.holding or self.terminated:
            return
        rtf = self.values["real_time_factor"]
        if rtf > 0 and self.debt < self.values["odom_period_s"]:
            return  # paced: the wall timer steps it once the debt allows
        self.debt = max(self.debt - self.values["odom_period_s"], 0.0)
        self.answered = False
        events = self.sim.advance(self.values["odom_period_s"])
        self._publish_state()
        self._report_events(events)

    def _release_from_launcher(self) -> None:
        """Leave the launcher on a command, once uav/odom has launch_min_subscribers subscribers (or after a wait)."""
        if self.first_cmd_wall is None:
            self.first_cmd_wall = time.monotonic()
        if not self._launch_ready(self.first_cmd_wall, "taking off anyway"):
            return
        self.holding = False
        self.get_logger().info(f"first command at t={self.epoch + self.sim.t:.2f} s: released")

    def _on_template(self, msg: PointCloud2) -> None:
        try:
            template = template_from_msg(msg, frame_id=self.values["frame_id"])
            if template.valid_from_s is not None and self.epoch:  # stamps = epoch + simulated time
                template = replace(template, valid_from_s=template.valid_from_s - self.epoch)
            self.sim.wind.add(template)
        except ValueError as exc:
            self._reject("drift template", exc)

    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            occ = occupancy_from_msg(msg, frame_id=self.values["frame_id"])
            self.sim.workspace = Workspace(occ.grid, occ.obstacle_mask())
        except ValueError as exc:
            self._reject("map", exc)

    def _on_tick(self) -> None:
        now = time.monotonic()
        elapsed, self.last_wall = now - self.last_wall, now
        if self.terminated:
            return
        period, rtf = self.values["odom_period_s"], self.values["real_time_factor"]
        if self.strict:
            self.debt = min(self.debt + elapsed * rtf, 5 * period) if rtf > 0 else 0.0
            if not self.ready:
                if not self._launch_ready(self.started_wall, "starting anyway"):
                    return
                self.ready = True
            if self.answered:
                self._lockstep_step()
            elif self._commands_lost_wall(now, strict=True):
                self._fly_failsafe(elapsed * (min(rtf, 1.0) if rtf > 0 else 1.0))
            elif now - self.last_publish_wall > LOCKSTEP_RESEND_S:
                self._publish_state()  # the same stamp again: a reader that matched late gets it
            return
        if self.holding:  # on the launcher at most at real time: process start-up costs the flight little sim time
            rtf = min(rtf, 1.0) if rtf > 0 else 1.0
        self.debt = min(self.debt + elapsed * rtf, 50 * period)  # a stalled process does not catch up forever
        deadline = now + 0.8 * TICK_S
        while (self.debt >= period if rtf > 0 else time.monotonic() < deadline) and not self.terminated:
            if self.holding:  # the clock advances, the vehicle stays at its start pose
                self.sim.t += period  # the simulated time is the clock's: the wind switches at the stamps
                self.debt = max(self.debt - period, 0.0)
                self._publish_state()
                continue
            if self._waiting_for_command(now):
                if self._commands_lost_wall(now, strict=False):
                    self._fly_failsafe(self.debt)
                    self.debt = 0.0
                    break
                self.debt = min(self.debt, period)  # no burst of held controls once the command arrives
                self.lockstep_waits += 1
                break
            timeout = self.values["command_timeout_s"]
            if timeout > 0 and self.values["max_command_lag_s"] <= 0 and self.last_cmd_stamp is not None \
                    and self.sim.t - self.last_cmd_sim > timeout:
                self._fly_failsafe(period)  # no command for command_timeout_s of sim time: never fly on stale ones
                self.debt = max(self.debt - period, 0.0)
                continue
            events = self.sim.advance(period)
            self.debt = max(self.debt - period, 0.0)
            self._publish_state()
            self._report_events(events)

    def _report_events(self, events: list) -> None:
        for ev in events:
            final = ev.kind in TERMINAL
            self.terminated = ev.kind if final else None
            self.get_logger().warning(f"t={ev.time_s:.2f} s: {ev.kind}: {ev.detail}"
                                      + ("; flight ended" if final else ""))
            self._publish_status(f"{ev.kind}: {ev.detail}", 2 if final else 1)

    def _waiting_for_command(self, now: float) -> bool:
        """Lockstep: whether the next step would run more than max_command_lag_s past the last command.

        A starved controller then slows the simulation down instead of flying the vehicle on stale
        controls (PX4 SITL's lockstep does the same); one silent for command_timeout_s of wall time hands the
        vehicle to the failsafe loiter (:meth:`_commands_lost_wall`).
        """
        lag = self.values["max_command_lag_s"]
        if lag <= 0 or self.last_cmd_stamp is None:
            return False
        return self.epoch + self.sim.t + self.values["odom_period_s"] > self.last_cmd_stamp + lag + 1e-9

    def _commands_lost_wall(self, now: float, *, strict: bool) -> bool:
        """While sim time waits for commands: none for command_timeout_s of wall time (strict: nor a heartbeat)."""
        timeout = self.values["lockstep_command_timeout_s" if strict else "command_timeout_s"]
        if timeout <= 0 or self.holding or self.terminated or not np.isfinite(self.last_cmd_wall):
            return False
        if now - self.last_cmd_wall <= timeout:
            return False
        return not (strict and self.controller.alive(now))

    def _fly_failsafe(self, seconds: float) -> None:
        """Fly ``seconds`` (whole odometry periods, the rest carried as debt) on the vehicle's own failsafe loiter."""
        period = self.values["odom_period_s"]
        if self.failsafe is None and self.failsafe_u is None:
            self._engage_failsafe()
        self.failsafe_debt = min(self.failsafe_debt + seconds, 50 * period)
        steps = int(self.failsafe_debt / period + 1e-9)
        self.failsafe_debt -= steps * period
        for _ in range(steps):
            if self.terminated:
                return
            if self.failsafe is not None:
                pos = self.sim.position
                step = self.failsafe.step(pos, self.sim.lam, self.sim.u, self.sim.wind.truth(self.sim.t, pos), period)
                self.sim.set_controls(step.u, step.u_dot)
            elif self.failsafe_u is not None:
                self.sim.set_controls(self.failsafe_u)
            events = self.sim.advance(period)
            self._publish_state()
            self._report_events(events)

    def _engage_failsafe(self) -> None:
        """Choose the loiter at the current position (the truth wind's peak sizes it); a constant bank if none fits."""
        self.failsafes += 1
        s, v = self.sim, self.values
        vel = s.ground_velocity
        heading = float(np.arctan2(vel[1], vel[0]))
        where = f"at ({s.position[0]:.0f}, {s.position[1]:.0f}) m, t={s.t:.2f} s"
        try:
            if s.workspace is None:
                raise ValueError("no map yet")
            self.failsafe = FailsafeLoiter.choose(
                self.model, s.workspace, s.position, heading, margin_m=v["failsafe_margin_m"],
                max_wind_mps=min(peak_wind_mps(s.wind), 0.95 * v["initial_airspeed_mps"]),
                airspeed_mps=v["initial_airspeed_mps"], wind=s.wind if s.wind.templates else None, time_s=s.t)
            o = self.failsafe.orbit
            text = (f"uav/cmd lost for {self.loss_timeout_s:g} s {where}: failsafe loiter, radius "
                    f"{o.radius_m:.0f} m about ({o.centre[0]:.0f}, {o.centre[1]:.0f})")
        except ValueError as exc:
            self.failsafe_u = loiter_controls(self.model, v["initial_airspeed_mps"], 0.35)
            text = f"uav/cmd lost for {self.loss_timeout_s:g} s {where}: constant-bank loiter ({exc})"
        self.get_logger().warning(text)
        self._publish_status(text, 1)

    def _publish_state(self) -> None:
        self.last_publish_wall = time.monotonic()
        stamp = self.epoch + self.sim.t
        if self.pub_clock is not None:
            self.pub_clock.publish(ClockMsg(clock=seconds_to_stamp(stamp)))
        odom = replace(self.sim.odometry(), stamp_s=stamp)
        self.pub_odom.publish(odometry_to_msg(odom, frame_id=self.values["frame_id"]))
        if not self.trail or np.linalg.norm(self.sim.position - self.trail[-1][1]) > 1.0:
            self.trail.append((self.sim.t, self.sim.position.copy()))
            del self.trail[: max(len(self.trail) - self.values["trajectory_max_points"], 0)]

    def _publish_slow(self) -> None:
        pts = np.array([p for _, p in self.trail])
        stamps = np.array([self.epoch + t for t, _ in self.trail])
        self.pub_traj.publish(path_to_msg(pts, stamps, self.values["frame_id"]))
        if self.terminated:
            self._publish_status(f"flight ended: {self.terminated}", 2)
        else:
            self._publish_status("flying", 0)

    def _publish_status(self, message: str, level: int) -> None:
        s = self.sim
        values = {"sim_time_s": f"{s.t:.3f}", "x": f"{s.position[0]:.2f}", "y": f"{s.position[1]:.2f}",
                  "z": f"{s.position[2]:.2f}", "airspeed_mps": f"{s.lam[0]:.3f}", "terminated": self.terminated or "",
                  "events": "; ".join(f"{e.time_s:.2f} {e.kind}" for e in s.events), "bad_inputs": self.bad_inputs,
                  "saturated_commands": s.saturated_commands, "wind_templates": len(s.wind.templates),
                  "lockstep_waits": self.lockstep_waits, "lockstep": self.strict,
                  "failsafe": self.failsafe is not None or self.failsafe_u is not None, "failsafes": self.failsafes}
        self.pub_status.publish(status_msg(self.epoch + s.t, "simulator", level, message, values))


def main(args: list[str] | None = None) -> None:
    """Run the simulator until Ctrl-C."""
    run_node(SimulatorNode, args, name="simulator_node")


if __name__ == "__main__":
    main()
