"""The controller node's failsafe at its documented bounds, in-process with a controlled node clock.

``controller_node`` loiters when the odometry is older than ``timeout_s`` (0.5 s), when the guidance is lost
(no publisher on ``hpf/guidance``) and, with ``guidance_max_age_s`` > 0, when the last guidance message is older
than that. Over DDS between processes (tests/test_vehicle_dds.py) the detection time also holds discovery and
scheduling delays of a loaded machine, so a bound tight enough to catch a detection 10 % late cannot be held
robustly there. Here the node's own decision runs on a clock the test sets: its ``_now`` is replaced, every tick
(``_on_tick``, what the node's timer calls every 1 / rate_hz) is called at a known time, the odometry and
guidance messages go through the node's own callbacks, and the guidance publisher is a real one of another node
in the same context (the graph query the node makes sees it come and go at once). Each test finds the first tick
that loiters and compares its time with the stamp of the last message (or the moment the publisher went): the
failsafe must come within one tick after the bound, never before it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

TIMEOUT_S = 0.5
RATE_HZ = 50.0
TICK_S = 1.0 / RATE_HZ
T0 = 100.0  # node clock at the start of each test, s


def _field():
    from hpf_common.grid import GridSpec
    from hpf_common.guidance import GuidanceField

    grid = GridSpec.square((0.0, 0.0), 20.0, (50, 50))
    x, y = grid.cell_centres()
    d = np.stack([700.0 - x, 500.0 - y])
    r = np.linalg.norm(d, axis=0)
    return GuidanceField(grid, r / r.max(), d / np.maximum(r, 1e-9))


class Rig:
    """A ControllerNode on a clock the test advances; a second node owns the guidance publisher."""

    def __init__(self, context, **params: float) -> None:
        from hpf_common.ros.qos import qos
        from hpf_controller.controller_node import ControllerNode
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import PointCloud2

        # a guidance publisher of the test's own, without a heartbeat: the publisher-count rule (planner_timeout_s 0);
        # the heartbeat rule is tested in tests/test_planner_liveness.py
        values = {"timeout_s": TIMEOUT_S, "rate_hz": RATE_HZ, "target_altitude_m": 50.0, "planner_timeout_s": 0.0}
        values.update(params)
        overrides = [Parameter(k, value=float(v)) for k, v in values.items()]
        self.node = ControllerNode(context=context, parameter_overrides=overrides)
        self.t = T0
        self.node._now = lambda: self.t  # type: ignore[method-assign]
        self.node._steady = lambda: self.t  # the heartbeat's steady clock: the same test clock
        self.seq = 0
        self.other = Node("failsafe_guidance_owner", context=context)
        self._msg_type = PointCloud2
        self._qos = qos("hpf/guidance")
        self.pub: Any = None
        self.modes: list[tuple[float, str, str]] = []

    def offer_guidance(self) -> None:
        """A publisher on hpf/guidance and one message through the node's callback, at the current time."""
        from hpf_planner.codec import guidance_to_msg

        if self.pub is None:
            self.pub = self.other.create_publisher(self._msg_type, "hpf/guidance", self._qos)
        self.node._on_guidance(guidance_to_msg(_field(), 0.0))

    def beat(self, instance: str, vouch: bool = True) -> None:
        """One planner heartbeat from ``instance``, vouching for the guidance held (or for nothing)."""
        from drift_forecast.codec import heartbeat_to_msg
        from hpf_common.liveness import Beat

        self.seq += 1
        output = self.node.guidance_id if vouch else ""
        self.node._on_planner_beat(heartbeat_to_msg(Beat("planner_node", instance, output, self.seq)))

    def drop_publisher(self) -> None:
        assert self.pub is not None
        self.other.destroy_publisher(self.pub)
        self.pub = None

    def odom(self) -> None:
        """Odometry stamped now (a level flight east at 15 m/s) through the node's callback."""
        from hpf_controller.codec import odometry_to_msg
        from hpf_controller.state import VehicleOdometry, attitude_quaternion

        odo = VehicleOdometry(self.t, np.array([100.0 + 15.0 * (self.t - T0), 100.0, 50.0]), np.array([15.0, 0.0, 0.0]),
                              attitude_quaternion(0.0, 0.0, 0.0), np.zeros(3))
        self.node._on_odom(odometry_to_msg(odo))

    def tick(self, with_odom: bool, beat: str | None = None) -> str:
        """Advance the clock by one tick, deliver odometry (and a heartbeat of ``beat``) if asked; the mode after."""
        self.t = round(self.t + TICK_S, 9)
        if with_odom:
            self.odom()
        if beat is not None:
            self.beat(beat)
        self.node._on_tick()
        if not self.modes or self.modes[-1][1] != self.node.mode:
            self.modes.append((self.t, self.node.mode, self.node.reason))
        return str(self.node.mode)

    def run_until_loiter(self, with_odom: bool, limit_s: float) -> tuple[float, str]:
        """Tick until the node loiters (at most ``limit_s``): (time of that tick, reason)."""
        end = self.t + limit_s
        while self.t < end:
            if self.tick(with_odom) == "loiter":
                return self.t, str(self.node.reason)
        pytest.fail(f"no loiter within {limit_s} s of node time; modes {self.modes}")

    def fly(self, seconds: float) -> None:
        """Tick with fresh odometry for ``seconds``; the node must track all along (after the first tick)."""
        for _ in range(int(round(seconds / TICK_S))):
            self.tick(with_odom=True)
        assert self.node.mode == "tracking", self.modes

    def close(self) -> None:
        self.node.destroy_node()
        self.other.destroy_node()


@pytest.fixture
def rig_factory(rclpy_context):
    made: list[Rig] = []

    def make(**params: float) -> Rig:
        rig = Rig(rclpy_context, **params)
        made.append(rig)
        return rig

    yield make
    for rig in made:
        rig.close()


def _within_one_tick_after(detected: float, reference: float, bound: float) -> None:
    late = detected - reference
    assert bound - 1e-9 <= late <= bound + TICK_S + 1e-9, f"failsafe {late:.3f} s after the reference, bound {bound}"


def test_stale_odometry_loiters_at_timeout_s(rig_factory) -> None:
    rig = rig_factory()
    rig.offer_guidance()
    rig.fly(2.0)
    last_odom = rig.t  # the stamp (and node-clock receive time) of the last odometry message
    detected, reason = rig.run_until_loiter(with_odom=False, limit_s=100 * TIMEOUT_S)
    assert reason == "failsafe loiter: odometry stale"
    _within_one_tick_after(detected, last_odom, TIMEOUT_S)
    # the loiter commands the trim loiter controls, and fresh odometry resumes tracking at once
    np.testing.assert_allclose(rig.node.u, rig.node.loiter_u)
    assert rig.tick(with_odom=True) == "tracking"


def test_guidance_publisher_loss_loiters_at_the_next_tick(rig_factory) -> None:
    # the node reads the publisher count on every tick: the loss is seen on the first tick after it, far inside
    # timeout_s (the documented bound); a detection delayed by 10 % of timeout_s fails here
    rig = rig_factory()
    rig.offer_guidance()
    rig.fly(2.0)
    rig.drop_publisher()
    lost_at = rig.t
    detected, reason = rig.run_until_loiter(with_odom=True, limit_s=10 * TIMEOUT_S)
    assert reason == "failsafe loiter: guidance lost (no publisher)"
    assert 0.0 < detected - lost_at <= TICK_S + 1e-9, detected - lost_at
    assert detected - lost_at <= TIMEOUT_S
    rig.offer_guidance()  # the planner back: tracking again
    assert rig.tick(with_odom=True) == "tracking"


def test_guidance_older_than_guidance_max_age_s_loiters(rig_factory) -> None:
    max_age = 1.2
    rig = rig_factory(guidance_max_age_s=max_age)
    rig.offer_guidance()
    last_guidance = rig.t  # its node-clock receive time
    rig.fly(1.0)  # younger than max_age: tracking
    detected, reason = rig.run_until_loiter(with_odom=True, limit_s=100 * max_age)
    assert reason == "failsafe loiter: guidance stale"
    _within_one_tick_after(detected, last_guidance, max_age)
    # a new guidance message (the publisher never went away) resumes tracking
    rig.offer_guidance()
    assert rig.tick(with_odom=True) == "tracking"


def test_guidance_max_age_zero_never_ages_the_guidance(rig_factory) -> None:
    rig = rig_factory()  # guidance_max_age_s = 0 (the default): a latched policy stays valid while published
    rig.offer_guidance()
    rig.fly(5.0)  # ten timeouts
    assert [m for _, m, _ in rig.modes] == ["tracking"], rig.modes


def test_no_failsafe_before_the_bound_with_fresh_inputs_at_any_phase(rig_factory) -> None:
    # odometry every 0.45 s (just under timeout_s), guidance fresh: never a loiter
    rig = rig_factory()
    rig.offer_guidance()
    rig.fly(0.5)
    every = int(math.floor(0.45 / TICK_S))
    for k in range(20 * every):
        rig.tick(with_odom=(k % every == 0))
    assert [m for _, m, _ in rig.modes] == ["tracking"], rig.modes


# ---------------------------------------------------------------- the planner's heartbeat (docs/reliability.md)
PLANNER_TIMEOUT_S = 0.75


def _beating(rig: Rig, instance: str, seconds: float) -> None:
    """Fly ``seconds`` with fresh odometry and a heartbeat every 0.1 s (every 5th tick); tracking all along."""
    for k in range(int(round(seconds / TICK_S))):
        rig.tick(with_odom=True, beat=instance if k % 5 == 0 else None)
    assert rig.node.mode == "tracking", rig.modes


def test_silent_planner_loiters_within_planner_timeout_s(rig_factory) -> None:
    # the publisher stays (a SIGKILLed process stays in the DDS graph for ~20 s): only the heartbeat tells
    rig = rig_factory(planner_timeout_s=PLANNER_TIMEOUT_S)
    rig.offer_guidance()
    assert rig.tick(with_odom=True) == "loiter" and "no planner heartbeat" in rig.node.reason  # none heard yet
    _beating(rig, "A", 2.0)
    last_beat = rig.node.planner.last_s
    detected, reason = rig.run_until_loiter(with_odom=True, limit_s=10 * PLANNER_TIMEOUT_S)
    assert reason.startswith("failsafe loiter: planner lost (no heartbeat for"), reason
    _within_one_tick_after(detected, last_beat, PLANNER_TIMEOUT_S)
    assert detected - last_beat <= 1.0  # PX4's COM_OF_LOSS_T
    # the same instance back (a link that came back): its guidance, which it still vouches for, is followed again
    assert rig.tick(with_odom=True, beat="A") == "tracking"


def test_guidance_of_a_lost_planner_is_never_followed_after_a_restart(rig_factory) -> None:
    rig = rig_factory(planner_timeout_s=PLANNER_TIMEOUT_S)
    rig.offer_guidance()
    _beating(rig, "A", 1.0)
    rig.run_until_loiter(with_odom=True, limit_s=10 * PLANNER_TIMEOUT_S)  # A is gone
    # B, a restarted planner, beats before it has planned: A's guidance is dropped, not followed
    for k in range(50):
        assert rig.tick(with_odom=True, beat="B" if k % 5 == 0 else None) == "loiter", rig.modes
    assert rig.node.guidance is None and rig.node.reason == "failsafe loiter: no guidance"
    # B's own guidance (received after B was first heard) is followed at once, before B's beats name it
    rig.offer_guidance()
    assert rig.tick(with_odom=True) == "tracking"


def test_guidance_the_live_planner_does_not_vouch_for_is_not_followed(rig_factory) -> None:
    # guidance held from before the planner was first heard (another publisher's, or a dead planner's latched
    # sample delivered late): followed only once a beat of the live instance names its digest
    rig = rig_factory(planner_timeout_s=PLANNER_TIMEOUT_S)
    rig.offer_guidance()
    rig.t += TICK_S
    rig.beat("A", vouch=False)
    assert rig.tick(with_odom=True) == "loiter" and "not vouched for" in rig.node.reason, rig.node.reason
    rig.beat("A", vouch=True)
    assert rig.tick(with_odom=True) == "tracking"


def test_a_check_that_ran_late_keeps_its_last_verdict(rig_factory) -> None:
    # the node's own executor stalled for 2 s (no tick, no callback): the beats queued meanwhile come after the first
    # tick; that tick keeps tracking (a silence nobody listened to is no evidence), the next one has the beat
    rig = rig_factory(planner_timeout_s=PLANNER_TIMEOUT_S)
    rig.offer_guidance()
    _beating(rig, "A", 1.0)
    rig.t += 2.0
    assert rig.tick(with_odom=True) == "tracking", rig.node.reason
    assert rig.tick(with_odom=True, beat="A") == "tracking"
    # ... and a check that ran late after a loss keeps the loss: it never flips back to the lost planner's guidance
    rig.run_until_loiter(with_odom=True, limit_s=10 * PLANNER_TIMEOUT_S)
    rig.t += 2.0
    assert rig.tick(with_odom=True) == "loiter"
