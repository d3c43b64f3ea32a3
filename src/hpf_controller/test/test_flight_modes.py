"""The controller's flight modes (hpf_controller.flight_modes), without ROS: each decision on a clock the test sets.

Tracking with fresh inputs; the failsafe loiter at ``timeout_s`` of stale odometry, when the planner's heartbeat is
older than its timeout, and for guidance the live planner does not vouch for; a restarted planner's predecessor's
guidance dropped; the hold orbit of a planned wait and its release at the fix; the deterministic lockstep answering
only the step the planner acknowledged. Times are node time (``now_s``) and steady time (``wall_s``); here both are
the test's clock.
"""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.liveness import Beat
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_controller.flight_modes import FlightConfig, FlightModes
from hpf_controller.parameters import controller_from_values, options_from_values
from hpf_controller.planner_link import PlannerLink
from hpf_controller.state import VehicleOdometry, attitude_quaternion

TARGET = np.array([700.0, 500.0])
TICK_S = 0.02  # 1 / rate_hz
#: controller_node's defaults for the law and the loiter
VALUES = {"model": "fixed_wing", "cruise_speed_mps": 15.0, "target_altitude_m": 50.0, "hold_altitude": True,
          "altitude_gain_per_s": 0.3, "max_climb_rate_mps": 2.5, "max_flight_path_angle_rad": 0.26,
          "gain_lambda": [0.0], "gain_u": [0.0],
          "rate_limit": [0.0], "law": "stabilised", "wind_compensation": True, "min_air_speed_mps": 0.0,
          "max_air_speed_mps": 0.0, "speed_reference": "ground", "loiter_airspeed_mps": 15.0, "loiter_bank_rad": 0.35}


def _field(stamp_s: float | None = None) -> GuidanceField:
    """A 1 km square, free, every direction toward TARGET; stamped ``stamp_s``."""
    grid = GridSpec.square((0.0, 0.0), 20.0, (50, 50))
    x, y = grid.cell_centres()
    d = np.stack([TARGET[0] - x, TARGET[1] - y])
    r = np.linalg.norm(d, axis=0)
    return GuidanceField(grid, r / r.max(), d / np.maximum(r, 1e-9), valid_from_s=stamp_s)


def _odom(t: float, pos=(300.0, 300.0), heading: float = 0.0) -> VehicleOdometry:
    v = 15.0 * np.array([np.cos(heading), np.sin(heading), 0.0])
    return VehicleOdometry(t, np.array([*pos, 50.0]), v, attitude_quaternion(heading, 0.0, 0.0), np.zeros(3))


class Rig:
    """A FlightModes on the test's clock, its log lines and diagnostics recorded."""

    def __init__(self, *, planner_timeout_s: float = 0.0, lockstep: bool = False, **options: object) -> None:
        self.t = 100.0
        self.publishers = 1
        self.lines: list[tuple[int, str]] = []
        self.reports: list[tuple[str, int, dict]] = []
        self.core = FlightModes(controller_from_values(VALUES), FlightConfig(**options),  # type: ignore[arg-type]
                                lockstep=lockstep, planner_timeout_s=planner_timeout_s, wall_s=self.t,
                                guidance_publishers=lambda: self.publishers,
                                say=lambda level, text: self.lines.append((level, text)),
                                report=lambda message, level, values: self.reports.append((message, level, values)))
        self.seq = 0

    def said(self, fragment: str) -> list[str]:
        return [text for _, text in self.lines if fragment in text]

    def guidance(self, digest: str = "g1", stamp_s: float | None = None) -> None:
        self.core.on_guidance(_field(stamp_s), digest, self.t, self.t)

    def beat(self, instance: str = "A", vouch: str | None = None) -> None:
        """A planner heartbeat now, vouching for ``vouch`` (None: the guidance held)."""
        self.seq += 1
        output = self.core.guidance_id if vouch is None else vouch
        assert self.core.on_planner_beat(Beat("planner_node", instance, output, self.seq), self.t)

    def tick(self, *, odom: bool = True, beat: str | None = None) -> str:
        """Advance one tick (odometry stamped now, a heartbeat if asked), run the rate timer; the mode after."""
        self.t = round(self.t + TICK_S, 9)
        if odom:
            self.core.on_odometry(_odom(self.t, (300.0 + 15.0 * (self.t - 100.0), 300.0)), self.t)
        if beat is not None:
            self.beat(beat)
        cmd = self.core.tick(self.t, self.t)
        assert cmd is not None and cmd.stamp_s == self.t
        return self.core.mode

    def until_loiter(self, *, odom: bool, limit_s: float) -> float:
        """Tick until the mode is loiter; the time of that tick."""
        for _ in range(int(limit_s / TICK_S)):
            if self.tick(odom=odom) == "loiter":
                return self.t
        pytest.fail(f"no loiter within {limit_s} s: {self.lines}")


def test_fresh_guidance_and_odometry_track_toward_the_target() -> None:
    rig = Rig()
    rig.guidance()
    modes = [rig.tick() for _ in range(100)]
    assert set(modes) == {"tracking"}
    assert rig.said("guidance and odometry fresh: tracking") == ["guidance and odometry fresh: tracking"]  # once
    message, level, values = rig.reports[-1]
    assert (message, level, values["mode"]) == ("guidance and odometry fresh: tracking", 0, "tracking")
    model = rig.core.ctl.model
    u = rig.core.u
    assert np.all(u >= model.lower) and np.all(u <= model.upper)
    # the target lies 34 degrees left of the eastward track: a left turn is a negative bank (positive = right)
    assert u[2] < -0.05


def test_stale_odometry_loiters_at_timeout_s_and_resumes() -> None:
    rig = Rig(timeout_s=0.5)
    rig.guidance()
    for _ in range(50):
        rig.tick()
    last = rig.t
    detected = rig.until_loiter(odom=False, limit_s=5.0)
    assert 0.5 < detected - last <= 0.5 + TICK_S + 1e-9
    assert rig.core.reason == "failsafe loiter: odometry stale"
    np.testing.assert_allclose(rig.core.u, rig.core.loiter_u)  # without fresh odometry: the constant-bank loiter
    assert rig.core.failsafe is None
    for _ in range(20):
        assert rig.tick(odom=False) == "loiter"
    assert len(rig.said("failsafe loiter: odometry stale")) == 1  # said once
    assert rig.reports[-1][1] == 1  # WARN
    assert rig.tick() == "tracking"


def test_guidance_publisher_loss_loiters_on_a_known_state_circle() -> None:
    rig = Rig()
    rig.guidance()
    rig.core.set_workspace(Workspace(_field().grid, np.zeros(_field().grid.shape, bool)))
    rig.tick()
    rig.publishers = 0
    assert rig.tick() == "loiter" and rig.core.reason == "failsafe loiter: guidance lost (no publisher)"
    # the vehicle's state is known: the wind-compensated circle inside the map, chosen once for the episode
    orbit = rig.core.failsafe
    assert orbit is not None and rig.said("failsafe loiter: radius")
    assert 0.0 < orbit.orbit.centre[0] < 1000.0 and 0.0 < orbit.orbit.centre[1] < 1000.0
    for _ in range(10):
        rig.tick()
    assert rig.core.failsafe is orbit and len(rig.said("failsafe loiter: radius")) == 1
    rig.publishers = 1
    assert rig.tick() == "tracking" and rig.core.failsafe is None


def test_guidance_older_than_guidance_max_age_s_loiters() -> None:
    rig = Rig(guidance_max_age_s=1.0)
    rig.guidance()
    received = rig.t
    detected = rig.until_loiter(odom=True, limit_s=5.0)
    assert rig.core.reason == "failsafe loiter: guidance stale"
    assert 1.0 < detected - received <= 1.0 + TICK_S + 1e-9


def test_planner_beat_older_than_planner_timeout_s_loiters() -> None:
    rig = Rig(planner_timeout_s=0.75)
    rig.guidance()
    assert rig.tick() == "loiter" and rig.core.reason == "failsafe loiter: no planner heartbeat"
    for k in range(50):
        rig.tick(beat="A" if k % 5 == 0 else None)
    assert rig.core.mode == "tracking"
    assert rig.core.planner is not None
    last_beat = rig.core.planner.last_s
    detected = rig.until_loiter(odom=True, limit_s=5.0)
    assert 0.75 < detected - last_beat <= 0.75 + TICK_S + 1e-9
    assert rig.core.reason == "failsafe loiter: planner lost (no heartbeat for 0.75 s)"
    assert rig.said("failsafe loiter: planner lost") == ["failsafe loiter: planner lost (no heartbeat for 0.75 s)"]
    # the same instance back, still vouching for the guidance held: followed again
    assert rig.tick(beat="A") == "tracking"
    assert rig.said("planner heartbeat back (instance A)")


def test_check_planner_commands_the_failsafe_at_once_between_ticks() -> None:
    rig = Rig(planner_timeout_s=0.75)
    rig.guidance()
    rig.tick(beat="A")
    rig.t += 0.8  # no tick for 0.8 s: the steady check notices the silence (a late check keeps its verdict first)
    assert rig.core.check_planner(rig.t, rig.t) is None and rig.core.mode == "tracking"
    rig.t += 0.04
    cmd = rig.core.check_planner(rig.t, rig.t)
    assert cmd is not None and cmd.stamp_s == rig.t and rig.core.mode == "loiter"
    assert rig.core.check_planner(rig.t, rig.t) is None  # loitering already: nothing more to send


def test_guidance_of_a_previous_planner_instance_is_dropped_on_a_restart() -> None:
    rig = Rig(planner_timeout_s=0.75)
    rig.guidance("gA")
    for k in range(50):
        rig.tick(beat="A" if k % 5 == 0 else None)
    assert rig.core.mode == "tracking"
    rig.until_loiter(odom=True, limit_s=5.0)
    rig.beat("B", "")  # a restarted planner, before it has planned
    assert rig.core.guidance is None and rig.core.guidance_id == ""
    assert rig.said("planner restarted (instance B)")
    for _ in range(10):
        assert rig.tick() == "loiter"
    assert rig.core.reason == "failsafe loiter: no guidance"
    rig.guidance("gB")  # B's own guidance, received after B was first heard: followed before B's beats name it
    assert rig.tick() == "tracking"


def test_guidance_the_live_planner_does_not_vouch_for_is_not_followed() -> None:
    rig = Rig(planner_timeout_s=0.75)
    rig.guidance("old")  # held from before the planner was first heard
    rig.t += TICK_S
    rig.beat("A", vouch="new")
    assert rig.tick() == "loiter"
    assert rig.core.reason == "failsafe loiter: guidance not vouched for by the live planner (instance A)"
    rig.beat("A", vouch="old")
    assert rig.tick() == "tracking"


def test_a_late_check_keeps_the_last_verdict() -> None:
    link = PlannerLink(0.75, wall_s=0.0)
    assert link.lost(0.0, None, -np.inf) == "no planner heartbeat"
    assert link.beat(Beat("planner_node", "A", "g", 1), 0.1) == "appeared"
    assert link.beat(Beat("mission", "M", "", 1), 0.1) is None  # not the planner's
    assert link.lost(0.2, "g", 0.0) == ""
    assert link.lost(2.0, "g", 0.0) == ""  # the check itself ran 1.8 s late: no evidence of a silence
    assert link.lost(2.02, "g", 0.0) == "planner lost (no heartbeat for 0.75 s)"
    assert link.lost(4.0, "g", 0.0) == "planner lost (no heartbeat for 0.75 s)"  # late again: keeps the loss
    assert PlannerLink(0.0, 0.0).lost(100.0, "g", 0.0) == ""  # no heartbeat check


def _hold_rig() -> Rig:
    rig = Rig()
    grid = _field().grid
    rig.core.add_template(DriftTemplate.zeros(grid, valid_from_s=0.0))
    rig.core.add_template(DriftTemplate.zeros(grid, valid_from_s=40.0))  # a window opening at 40 s
    return rig


def _step(rig: Rig, t: float, pos, heading: float) -> str:
    rig.t = t
    rig.core.on_odometry(_odom(t, pos, heading), t)
    rig.core.tick(t, t)
    return rig.core.mode


def test_hold_orbit_for_a_planned_wait_then_release_at_the_fix() -> None:
    rig = _hold_rig()
    rig.core.on_odometry(_odom(5.0), 5.0)
    rig.core.on_guidance(_field(40.0), "g1", 5.0, 5.0)
    assert _step(rig, 5.0, (300.0, 300.0), 0.0) == "hold"
    orbit = rig.core.hold
    assert orbit is not None and orbit.fix is not None and np.allclose(orbit.fix, [300.0, 300.0])
    assert orbit.radius_m == pytest.approx(80.0)
    message, level, values = rig.reports[-1]
    assert message.startswith("holding for the policy active at 40.0 s: counter-clockwise orbit of 80 m")
    assert level == 0 and values["hold_until_s"] == 40.0 and values["hold_radius_m"] == pytest.approx(80.0)
    assert (values["hold_fix_x"], values["hold_fix_y"]) == (300.0, 300.0)
    rig.core.on_guidance(_field(40.4), "g2", 6.0, 6.0)  # re-planned as the window opens: the same orbit
    assert rig.core.hold is orbit
    assert _step(rig, 20.0, (380.0, 380.0), 1.5) == "hold"  # away from the fix
    assert _step(rig, 35.0, (301.0, 300.0), 0.05) == "tracking"  # at the fix, heading as it came, within half a lap
    assert rig.core.held and rig.said("guidance and odometry fresh: tracking")
    assert _step(rig, 36.0, (380.0, 380.0), 1.5) == "tracking"  # released for this policy


def test_no_hold_without_a_window_or_beyond_max_hold_s() -> None:
    rig = Rig()
    rig.core.add_template(DriftTemplate.zeros(_field().grid, valid_from_s=0.0))
    rig.core.on_guidance(_field(40.0), "g1", 5.0, 5.0)  # stamped ahead, no window opens before it
    assert _step(rig, 5.0, (300.0, 300.0), 0.0) == "tracking" and rig.core.hold is None
    rig.core.add_template(DriftTemplate.zeros(_field().grid, valid_from_s=700.0))
    rig.core.on_guidance(_field(700.0), "g2", 6.0, 6.0)  # a clock mismatch: tracked, never held
    assert _step(rig, 6.0, (300.0, 300.0), 0.0) == "tracking"
    assert rig.said("over max_hold_s 600): tracking it now")
    assert _step(rig, 150.0, (300.0, 300.0), 0.0) == "tracking" and rig.core.hold is None


def _lockstep_rig() -> Rig:
    rig = Rig(lockstep=True, planner_timeout_s=3.0)
    rig.beat("A", "g1")
    rig.guidance("g1")
    rig.core.on_odometry(_odom(1.0), rig.t)
    return rig


def test_lockstep_answers_the_current_step_once_the_planner_acknowledged_it() -> None:
    rig = _lockstep_rig()
    core = rig.core
    assert core.tick(rig.t, rig.t) is None  # no rate timer in the lockstep
    assert core.lockstep_answer(rig.t) is None  # not acknowledged yet
    assert core.on_planner_ack((0.98, 1.0, "g1", 0)) and core.lockstep_answer(rig.t) is None  # next tick not after t
    assert core.on_planner_ack((1.0, 1.02, "g0", 0)) and core.lockstep_answer(rig.t) is None  # another guidance
    assert not core.on_planner_ack((0.5, 1.02, "g1", 0))  # an older acknowledgement is ignored
    assert core.on_planner_ack((1.0, 1.02, "g1", 1)) and core.lockstep_answer(rig.t) is None  # a template not in yet
    core.add_template(DriftTemplate.zeros(_field().grid, valid_from_s=0.0))
    cmd = core.lockstep_answer(rig.t)
    assert cmd is not None and cmd.stamp_s == 1.0 and core.mode == "tracking"
    assert core.lockstep_answer(rig.t) is cmd  # a re-sent odometry: the same answer, no second step
    core.on_odometry(_odom(1.02, (300.3, 300.0)), rig.t)
    assert core.lockstep_answer(rig.t) is None  # the next step waits for its own acknowledgement


def test_lockstep_answers_with_the_failsafe_when_the_planner_is_lost() -> None:
    rig = _lockstep_rig()
    last_beat, cmd = rig.t, None
    while cmd is None and rig.t < last_beat + 10.0:  # the steady timer's checks, every 0.05 s, no acknowledgement
        rig.t = round(rig.t + 0.05, 9)
        cmd = rig.core.check_planner(rig.t, rig.t)
    assert 3.0 < rig.t - last_beat <= 3.05 + 1e-9  # lockstep_planner_timeout_s
    assert cmd is not None and cmd.stamp_s == 1.0  # the answer to the waiting odometry, stamped with its stamp
    assert rig.core.mode == "loiter" and rig.core.reason.startswith("failsafe loiter: planner lost")
    assert rig.core.lockstep_answer(rig.t) is cmd


def test_controller_from_values_validates() -> None:
    with pytest.raises(ValueError, match="law"):
        controller_from_values({**VALUES, "law": "pid"})
    assert controller_from_values({**VALUES, "hold_altitude": False}).config.target_altitude_m is None
    assert options_from_values(FlightConfig, {**VALUES, "timeout_s": 0.2, "rate_hz": 50.0, "guidance_max_age_s": 0.0,
                                     "failsafe_margin_m": 30.0, "hold_for_window": True, "hold_radius_m": 80.0,
                                     "hold_clockwise": False, "max_hold_s": 600.0}).timeout_s == 0.2


def test_default_say_is_logging(caplog: pytest.LogCaptureFixture) -> None:
    core = FlightModes(controller_from_values(VALUES), FlightConfig())
    core.on_odometry(_odom(1.0), 1.0)
    with caplog.at_level(logging.WARNING, logger="hpf_controller.flight_modes"):
        core.tick(1.0, 1.0)
    assert "failsafe loiter: no guidance" in caplog.text


def test_cores_import_without_ros() -> None:
    code = ("import sys\n"
            "for name in ('rclpy', 'nav_msgs', 'sensor_msgs', 'diagnostic_msgs', 'rosgraph_msgs'):\n"
            "    sys.modules[name] = None\n"
            "import hpf_controller.flight_modes, hpf_controller.planner_link, hpf_controller.vehicle_sim, "
            "hpf_controller.reporting, hpf_controller.parameters\nprint('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
