"""simulator_node: the vehicle (eq. 5, or eq. 22) flown in the forecast wind, as a ROS 2 node.

ROS glue around :class:`~hpf_controller.vehicle_sim.VehicleSim` (the launcher, pacing, the deterministic
lockstep's steps, the vehicle-side failsafe on command loss: see that module and docs/vehicle.md). Subscribes
``uav/cmd`` (held between commands), ``uav/controller_heartbeat``, ``drift/templates`` (the truth wind, plus the
forecast error), ``map`` (obstacles for event detection) and ``map_3d`` (3-D voxels: ``ground`` and
``obstacle`` events over the terrain, in place of the 2-D map's). Publishes ``uav/odom`` every ``odom_period_s`` of
simulated time, ``uav/trajectory`` (the flown path, 1 Hz), ``uav/sim_status`` (diagnostics: events and the final
state) and, with ``use_sim_time``, ``/clock``: the simulator IS the clock source, so its own stepping runs on a
steady wall timer (``TICK_S``) scaled by ``real_time_factor``, never on the ``/clock`` it publishes.
"""

from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from drift_forecast.codec import heartbeat_from_msg
from hpf_common.ros.node import ManagedNode, core_property, run_node
from hpf_common.ros.params import declare_parameters
from hpf_common.ros.qos import lockstep_qos, qos
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from .codec import TrailPath, command_from_msg, odometry_to_cdr, seconds_to_stamp, status_msg
from .parameters import options_from_values, simulator_from_values, vehicle_from_values
from .reporting import ros_say
from .simulation import MAX_STEP_S
from .state import VehicleOdometry
from .vehicle_sim import LAUNCH_WAIT_S, TICK_S, VehicleSim, VehicleSimConfig
from .world_inputs import WorldInputs

#: Deterministic lockstep: samples a reliable writer keeps for readers outside the barrier (a recorder).

PARAMS = {  # name: (default, description, range)
    "model": ("fixed_wing", "fixed_wing (eq. 5) | spherical (eq. 22)", None),
    "start_x_m": (0.0, "start x, m (ENU, map)", None),
    "start_y_m": (0.0, "start y, m", None),
    "start_z_m": (50.0, "start altitude, m", None),
    "start_heading_rad": (0.0, "start heading, rad (ENU, from +x counter-clockwise)", (-7.0, 7.0)),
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
    "clock_period_s": (0.1, "lockstep: sim time between /clock messages, s (each uav/odom carries its step's time; "
                            "0 = a /clock with every uav/odom); free-running: a /clock with every uav/odom",
                       (0.0, 10.0)),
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
                          "planner's inflation_radius_m)", (0.0, 1e4)),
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


class SimulatorNode(WorldInputs, ManagedNode):
    """Steps the plant on a steady timer; publishes odometry, clock, trajectory and status (a managed node).

    ``configure`` places the vehicle (``start_*``, ``hold_until_command``, ``launch_*`` as the parameters say
    then: ``hpf-mission`` sets the take-off heading along the plan before it configures the simulator);
    ``activate`` starts the clock and the physics.
    """

    sim, epoch, bad_inputs = map(core_property, ("sim", "epoch", "bad_inputs"))

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("simulator_node", **kwargs)
        self.values = declare_parameters(self, PARAMS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.start_managed()

    def configure_node(self) -> None:
        """Validate the parameters, place the vehicle, make the core, the topics and the timers."""
        v = self.values
        self.sim_clock = bool(self.get_parameter("use_sim_time").value)
        config = options_from_values(VehicleSimConfig, v)
        self.core = VehicleSim(simulator_from_values(v), config, epoch_s=0.0 if self.sim_clock else time.time(),
                               odom_readers=lambda: self.count_subscribers("uav/odom"), publish=self._publish_state,
                               say=ros_say(self.get_logger()), report=self._publish_status)
        # lockstep runs as fast as the controller answers: a reader that is not in the barrier (a recorder) falls
        # behind, and a reliable writer that keeps 10 samples drops the ones it has not acknowledged
        self.pub_odom = self.create_publisher(Odometry, "uav/odom",
                                              lockstep_qos("uav/odom") if config.lockstep else qos("uav/odom"))
        self.pub_traj = self.create_publisher(Path, "uav/trajectory", qos("uav/trajectory"))
        self._trail_msg: TrailPath | None = None
        self._last_clock_s: float | None = None
        self.pub_status = self.create_publisher(DiagnosticArray, "uav/sim_status", qos("uav/sim_status"))
        self.pub_clock = (self.create_publisher(ClockMsg, "/clock",
                                                lockstep_qos("/clock") if config.lockstep else qos("/clock"))
                          if self.sim_clock else None)
        self.create_subscription(JointState, "uav/cmd", self._on_cmd, qos("uav/cmd"), raw=True)  # bytes: cdr
        self.create_subscription(DiagnosticStatus, "uav/controller_heartbeat", self._on_controller_beat,
                                 qos("uav/controller_heartbeat"))
        self.subscribe_world()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(TICK_S, self.core.tick, clock=steady)
        self.create_timer(1.0, self._publish_slow, clock=steady)
        self.get_logger().info(f"simulating {v['model']} from ({v['start_x_m']}, {v['start_y_m']}, {v['start_z_m']}) "
                               f"heading {v['start_heading_rad']:.2f} rad, real_time_factor {v['real_time_factor']}, "
                               f"sim clock {'on' if self.sim_clock else 'off'}"
                               + (", holding until the first command" if self.core.holding else ""))

    def activate_node(self) -> None:
        """The clock starts now: wall time spent inactive is not owed to the simulation."""
        self.core.activate()

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        values = dict(self.values)
        values.update({p.name: p.value for p in params if p.name in PARAMS})
        try:
            vehicle_from_values(values)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = values  # real_time_factor applies at once; the vehicle's parameters at restart
        if self.lifecycle_state in ("inactive", "active"):
            self.core.config = options_from_values(VehicleSimConfig, values)
        return SetParametersResult(successful=True)

    def _reject(self, what: str, exc: Exception) -> None:
        self.get_logger().error(f"rejected {what}: {exc}", throttle_duration_sec=5.0)
        self.core.reject(f"rejected {what}: {exc}")

    def _on_controller_beat(self, msg: DiagnosticStatus) -> None:
        try:
            beat = heartbeat_from_msg(msg)
        except ValueError as exc:
            self._reject("controller heartbeat", exc)
            return
        self.core.on_controller_beat(beat)

    def _on_cmd(self, msg: bytes) -> None:
        try:
            self.core.on_command(command_from_msg(msg, self.core.sim.model.control_names))
        except ValueError as exc:
            self._reject("uav/cmd", exc)

    def _publish_state(self, odom: VehicleOdometry) -> None:
        if self.pub_clock is not None and (not self.core.config.lockstep or self._clock_due(odom.stamp_s)):
            self.pub_clock.publish(ClockMsg(clock=seconds_to_stamp(odom.stamp_s)))
        self.pub_odom.publish(odometry_to_cdr(odom, frame_id=self.values["frame_id"]))

    def _clock_due(self, stamp_s: float) -> bool:
        """Lockstep: whether this step's /clock goes out (every ``clock_period_s`` of sim time, the first at once).

        Every node's clock subscription runs a callback per /clock message: one each 20 ms step was a fifth of a
        lockstep run. In the lockstep the nodes decide on the odometry's stamps, not on their clocks.
        """
        period = float(self.values["clock_period_s"])
        if self._last_clock_s is not None and stamp_s - self._last_clock_s < period - 1e-9:
            return False
        self._last_clock_s = stamp_s
        return True

    def _publish_slow(self) -> None:
        pts, stamps = self.core.trajectory()
        if self._trail_msg is None or self._trail_msg.frame_id != self.values["frame_id"]:
            self._trail_msg = TrailPath(self.values["frame_id"])
        self.pub_traj.publish(self._trail_msg.update(pts, stamps))
        self.core.report_progress()

    def _publish_status(self, message: str, level: int, values: dict[str, object]) -> None:
        self.pub_status.publish(status_msg(self.core.stamp_s, "simulator", level, message, values))


def main(args: list[str] | None = None) -> None:
    """Run the simulator until Ctrl-C."""
    run_node(SimulatorNode, args, name="simulator_node")


if __name__ == "__main__":
    main()
