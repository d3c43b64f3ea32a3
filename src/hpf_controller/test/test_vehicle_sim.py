"""The simulated vehicle's own logic (hpf_controller.vehicle_sim), without ROS, on a wall clock the test sets.

The launcher hold and its release conditions, real_time_factor pacing, the vehicle-side failsafe after
command_timeout_s without commands and its end, the strict lockstep's one step per answering command (and its
re-sends, its wait on a controller whose heartbeat still beats), and the frozen state after an obstacle.
"""

from __future__ import annotations

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.liveness import Beat
from hpf_common.workspace import Workspace
from hpf_controller.models import FixedWingModel
from hpf_controller.parameters import simulator_from_values, vehicle_from_values
from hpf_controller.simulation import Simulator
from hpf_controller.state import FIXED_WING_CONTROLS, ControlCommand, VehicleOdometry
from hpf_controller.vehicle_sim import LAUNCH_WAIT_S, LOCKSTEP_RESEND_S, TICK_S, VehicleSim, VehicleSimConfig

START = np.array([300.0, 300.0, 50.0])
PERIOD_S = 0.02
GRID = GridSpec.square((0.0, 0.0), 20.0, (50, 50))  # 1 km square


class Rig:
    """A VehicleSim on the test's wall clock; what it publishes, says and reports is recorded."""

    def __init__(self, *, workspace: Workspace | None = None, **options: object) -> None:
        self.wall = 1000.0
        self.readers = 0
        self.odoms: list[VehicleOdometry] = []
        self.lines: list[str] = []
        self.reports: list[tuple[str, int, dict]] = []
        model = FixedWingModel()
        trim = model.trim(15.0)
        sim = Simulator(model, START, trim.lam, trim.u)  # heading east
        self.core = VehicleSim(sim, VehicleSimConfig(**options), clock=lambda: self.wall,  # type: ignore[arg-type]
                               odom_readers=lambda: self.readers, publish=self.odoms.append,
                               say=lambda level, text: self.lines.append(text),
                               report=lambda message, level, values: self.reports.append((message, level, values)))
        if workspace is not None:
            self.core.set_workspace(workspace)
        self.trim_u = trim.u

    def said(self, fragment: str) -> list[str]:
        return [line for line in self.lines if fragment in line]

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.wall = round(self.wall + TICK_S, 9)
            self.core.tick()

    def command(self, stamp_s: float | None = None, bank_rad: float = 0.0) -> None:
        u = self.trim_u.copy()
        u[2] = bank_rad
        stamp = self.core.stamp_s if stamp_s is None else stamp_s
        self.core.on_command(ControlCommand(stamp, FIXED_WING_CONTROLS, u, np.zeros(3)))


def _free() -> Workspace:
    return Workspace(GRID, np.zeros(GRID.shape, bool))


def test_real_time_factor_paces_the_simulation() -> None:
    for rtf, expect_s in ((1.0, 1.0), (3.0, 3.0)):
        rig = Rig(real_time_factor=rtf, command_timeout_s=0.0)
        rig.ticks(100)  # 1 s of wall time
        assert rig.core.sim.t == pytest.approx(expect_s, abs=PERIOD_S + 1e-9)
        assert len(rig.odoms) == pytest.approx(expect_s / PERIOD_S, abs=1)
        stamps = np.array([o.stamp_s for o in rig.odoms])
        assert np.allclose(np.diff(stamps), PERIOD_S)  # one odometry every odom_period_s of sim time


def test_launcher_holds_until_a_command_and_its_readers() -> None:
    rig = Rig(hold_until_command=True, launch_min_subscribers=2, real_time_factor=3.0)
    rig.ticks(100)
    # on the launcher the clock runs at real time at most (not 3x) and the vehicle stays at its start pose
    assert rig.core.holding and rig.core.sim.t == pytest.approx(1.0, abs=PERIOD_S + 1e-9)
    assert all(np.allclose(o.position, START) for o in rig.odoms)
    rig.readers = 1
    rig.command()
    assert rig.core.holding and rig.said("on the launcher: 1 of 2 uav/odom subscribers")
    rig.ticks(10)
    rig.readers = 2
    rig.command()
    assert not rig.core.holding and rig.said("s: released")
    n = len(rig.odoms)
    rig.ticks(100)  # 1 s of wall: 3 s of flight east at 15 m/s
    assert rig.odoms[-1].position[0] - rig.odoms[n].position[0] == pytest.approx(45.0, abs=2.0)


def test_launcher_takes_off_anyway_after_launch_wait_s() -> None:
    rig = Rig(hold_until_command=True, launch_min_subscribers=3)
    rig.command()
    first = rig.wall
    while rig.core.holding:
        rig.ticks(10)
        rig.command()
    assert LAUNCH_WAIT_S <= rig.wall - first <= LAUNCH_WAIT_S + 0.1 + 1e-9
    assert rig.said("on the launcher 10.0 s with 0 of 3 uav/odom subscribers") and rig.said("taking off anyway")
    assert len(rig.said("on the launcher: ")) == pytest.approx(LAUNCH_WAIT_S, abs=1)  # throttled to one a second


def test_vehicle_failsafe_after_command_timeout_s_and_resume() -> None:
    rig = Rig(workspace=_free(), command_timeout_s=1.0)
    rig.command(bank_rad=0.2)
    last = rig.core.sim.t
    while rig.core.failsafe is None:
        rig.ticks(1)
        assert rig.core.sim.t - last < 1.1
    # never on the stale command: the first step past command_timeout_s of sim time is the loiter's
    assert rig.core.failsafes == 1 and 1.0 < rig.core.sim.t - last <= 1.0 + PERIOD_S + 1e-9
    [line] = rig.said("uav/cmd lost for 1 s")
    assert "failsafe loiter, radius" in line
    message, level, values = rig.reports[-1]
    assert level == 1 and values["failsafe"] is True and values["failsafes"] == 1
    centre = rig.core.failsafe.orbit.centre
    radius = rig.core.failsafe.orbit.radius_m
    rig.ticks(3000)  # 30 s in the loiter: it stays on its circle inside the map, nowhere near the start's track
    distance = np.hypot(*(rig.core.sim.position[:2] - centre))
    assert abs(distance - radius) < 15.0
    rig.command(bank_rad=0.0)
    assert rig.core.failsafe is None and rig.said("commands again: failsafe loiter ended")
    assert rig.reports[-1][:2] == ("commands again: failsafe loiter ended", 0)
    np.testing.assert_allclose(rig.core.sim.u[2], 0.0)  # the command flies again


def test_constant_bank_failsafe_without_a_map() -> None:
    rig = Rig(command_timeout_s=0.5)
    rig.command()
    rig.ticks(80)
    assert rig.core.failsafe is None and rig.core.failsafe_u is not None
    assert rig.said("constant-bank loiter (no map yet)")
    assert rig.core.sim.u[2] == pytest.approx(0.35)


def test_command_lag_waits_then_hands_a_silent_controller_to_the_failsafe() -> None:
    rig = Rig(workspace=_free(), max_command_lag_s=0.1, command_timeout_s=1.0)
    rig.command()
    rig.ticks(50)
    assert rig.core.sim.t == pytest.approx(0.1, abs=1e-9)  # never more than max_command_lag_s past the command
    assert rig.core.lockstep_waits > 0 and rig.core.failsafe is None
    rig.ticks(60)  # silent for command_timeout_s of wall time
    assert rig.core.failsafes == 1 and rig.core.sim.t > 0.1


def test_strict_lockstep_steps_once_per_answering_command() -> None:
    rig = Rig(lockstep=True, real_time_factor=0.0)
    rig.ticks(1)
    assert [o.stamp_s for o in rig.odoms] == [0.0]  # the first odometry, at t = 0
    rig.command(stamp_s=0.5)  # answers no odometry: ignored
    rig.ticks(5)
    assert rig.core.sim.t == 0.0 and len(rig.odoms) == 1
    rig.ticks(int(LOCKSTEP_RESEND_S / TICK_S))
    assert [o.stamp_s for o in rig.odoms] == [0.0, 0.0]  # unanswered: the same odometry again
    rig.command(stamp_s=0.0)
    assert rig.core.sim.t == pytest.approx(PERIOD_S) and rig.odoms[-1].stamp_s == pytest.approx(PERIOD_S)
    rig.command(stamp_s=0.0)  # a second answer to the same step: no second step
    assert rig.core.sim.t == pytest.approx(PERIOD_S)
    for _ in range(10):
        rig.command()
    assert rig.core.sim.t == pytest.approx(11 * PERIOD_S)


def test_strict_lockstep_waits_for_a_beating_controller_and_flies_the_failsafe_for_a_silent_one() -> None:
    rig = Rig(workspace=_free(), lockstep=True, real_time_factor=0.0, lockstep_command_timeout_s=3.0)
    rig.ticks(1)
    rig.command(stamp_s=0.0)
    for k in range(500):  # 5 s of wall without an answer, the controller's heartbeat beating: the clock stays
        rig.ticks(1)
        if k % 10 == 0:
            rig.core.on_controller_beat(Beat("controller_node", "C", "tracking", k))
    assert rig.core.sim.t == pytest.approx(PERIOD_S) and rig.core.failsafes == 0
    rig.ticks(400)  # heartbeat silent too: the failsafe, at real time at most
    assert rig.core.failsafes == 1 and rig.core.sim.t > 0.5
    rig.command()  # the controller back: the failsafe ends, the next answer steps again
    assert rig.core.failsafe is None and not rig.core.answered
    t = rig.core.sim.t
    rig.command()
    assert rig.core.sim.t == pytest.approx(t + PERIOD_S)


def test_obstacle_ends_the_flight_and_freezes_the_state() -> None:
    occupied = np.zeros(GRID.shape, bool)
    x, _ = GRID.cell_centres()
    occupied[x > 400.0] = True
    rig = Rig(workspace=Workspace(GRID, occupied), command_timeout_s=0.0, real_time_factor=10.0)
    rig.ticks(200)
    assert rig.core.terminated == "obstacle" and rig.said("obstacle") and rig.said("; flight ended")
    frozen = rig.core.sim.position.copy()
    rig.ticks(50)
    np.testing.assert_array_equal(rig.core.sim.position, frozen)
    assert 400.0 <= frozen[0] <= 402.0
    rig.core.report_progress()
    assert rig.reports[-1][:2] == ("flight ended: obstacle", 2)


def test_templates_are_stamped_relative_to_the_epoch_and_inputs_counted() -> None:
    from hpf_common.template import DriftTemplate

    rig = Rig()
    rig.core.epoch = 1e9
    east = np.zeros((2, *GRID.shape))
    east[0] = 4.0
    rig.core.add_template(DriftTemplate.zeros(GRID, valid_from_s=1e9 - 60.0))
    rig.core.add_template(DriftTemplate(GRID, east, valid_from_s=1e9 + 5.0))
    assert np.allclose(rig.core.sim.wind.truth(4.9, START), 0.0)
    assert np.allclose(rig.core.sim.wind.truth(5.1, START), [4.0, 0.0, 0.0])
    rig.core.reject("rejected map: bad frame")
    assert rig.core.bad_inputs == 1 and rig.reports[-1][2]["bad_inputs"] == 1


def test_parameter_values_build_and_validate_the_vehicle() -> None:
    values = {"model": "fixed_wing", "start_x_m": 10.0, "start_y_m": 20.0, "start_z_m": 30.0, "start_heading_rad": 0.5,
              "initial_airspeed_mps": 15.0, "mass_kg": 2.5, "wing_area_m2": 0.55, "cl0": 0.1, "cl_alpha_per_rad": 5.0,
              "cd0": 0.03, "induced_drag_k": 0.05, "max_thrust_n": 15.0, "alpha_min_rad": -0.15,
              "alpha_max_rad": 0.25, "max_bank_rad": 0.7, "stall_speed_mps": 8.0, "dt_s": 0.01,
              "odom_period_s": 0.02, "max_command_lag_s": 0.0, "ground_altitude_m": 0.0, "forecast_error_seed": 0,
              "forecast_error_speed_scale": 0.0, "forecast_error_direction_rad": 0.0,
              "forecast_error_bias_mps": 0.0, "forecast_error_gust_mps": 0.0,
              "forecast_error_gust_wavelength_m": 200.0}
    sim = simulator_from_values(values)
    assert np.allclose(sim.position, [10.0, 20.0, 30.0]) and sim.lam[sim.model.heading_index] == 0.5
    with pytest.raises(ValueError, match="max_command_lag_s"):
        vehicle_from_values({**values, "max_command_lag_s": 0.03})
    with pytest.raises(ValueError, match="model"):
        vehicle_from_values({**values, "model": "quadrotor"})
    with pytest.raises(ValueError):
        vehicle_from_values({**values, "stall_speed_mps": 30.0})  # the start cannot trim above stall
