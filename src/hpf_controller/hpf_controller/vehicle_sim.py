"""The simulated vehicle's own logic, ROS-free: launcher, pacing, the lockstep's steps, the failsafe on command loss.

:class:`VehicleSim` is what ``simulator_node`` runs around a :class:`~hpf_controller.simulation.Simulator` (the
plant in the truth wind). In: commands, the controller's heartbeats, drift templates, the map, and a
:meth:`VehicleSim.tick` every ``TICK_S`` of wall time (its own steady clock). Out: each odometry to publish
(stamped epoch + simulated time), the flown trail, the status values; each event and change is said once. The
rules (docs/vehicle.md, docs/runtime.md, docs/reliability.md): ``real_time_factor`` pacing; the launcher hold
(``hold_until_command``, ``launch_min_*``, at most ``LAUNCH_WAIT_S``); ``max_command_lag_s``; the strict lockstep
(one odometry period per command answering the current odometry, re-sent every ``LOCKSTEP_RESEND_S``); the
vehicle-side failsafe (PX4's ``COM_OF_LOSS_T``: no command for ``command_timeout_s``, in the strict lockstep
``lockstep_command_timeout_s`` with the controller's heartbeat silent too, flies the vehicle's own
wind-compensated loiter, :class:`~hpf_controller.failsafe.FailsafeLoiter`, never stale commands); ``obstacle``
and ``ground`` end the flight (the state freezes).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from hpf_common.liveness import Beat, Liveness
from hpf_common.template import DriftTemplate
from hpf_common.workspace import VoxelMap, Workspace

from .control_law import loiter_controls
from .failsafe import FailsafeLoiter, peak_wind_mps
from .reporting import Report, Say, no_report
from .simulation import Event, Simulator
from .state import ControlCommand, VehicleOdometry

__all__ = ["LAUNCH_WAIT_S", "LOCKSTEP_RESEND_S", "TERMINAL", "TICK_S", "VehicleSim", "VehicleSimConfig"]

_LOG = logging.getLogger(__name__)

#: Events that end the flight.
TERMINAL = ("obstacle", "ground")
#: Wall period of the stepping tick, s.
TICK_S = 0.01
#: Longest wait on the launcher for launch_min_subscribers after the first command, wall s.
LAUNCH_WAIT_S = 10.0
#: Deterministic lockstep: an odometry not answered within this many wall seconds is published again.
LOCKSTEP_RESEND_S = 0.25
#: Wall seconds between two "on the launcher" lines.
_LAUNCHER_NOTE_S = 1.0


@dataclass(frozen=True)
class VehicleSimConfig:
    """The vehicle logic's options (``simulator_node`` parameters of the same names; units in the names).

    ``lockstep`` and ``hold_until_command`` are read when a :class:`VehicleSim` is made; the others on use.
    """

    odom_period_s: float = 0.02
    real_time_factor: float = 1.0
    initial_airspeed_mps: float = 15.0
    hold_until_command: bool = False
    launch_min_subscribers: int = 0
    launch_min_templates: int = 0
    max_command_lag_s: float = 0.0
    command_timeout_s: float = 1.0
    lockstep_command_timeout_s: float = 3.0
    failsafe_margin_m: float = 30.0
    lockstep: bool = False
    trajectory_max_points: int = 5000


class VehicleSim:
    """Steps a :class:`Simulator` on wall-clock ticks as the module docstring says.

    Parameters
    ----------
    sim : Simulator
        The plant at its start pose (:func:`~hpf_controller.parameters.simulator_from_values`).
    config : VehicleSimConfig
        The options (``config`` may be replaced later: a parameter change).
    epoch_s : float
        Stamps are ``epoch_s`` + simulated time (0 with sim time; wall time at start without).
    clock : callable
        Steady wall time, s.
    odom_readers : callable
        How many subscribers ``uav/odom`` has now (asked on the launcher only).
    publish : callable
        Publishes one odometry (and the clock at its stamp).
    say, report : callable
        Where the log lines and the diagnostics go (:mod:`hpf_controller.reporting`).
    """

    def __init__(self, sim: Simulator, config: VehicleSimConfig, *, epoch_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic, odom_readers: Callable[[], int] = lambda: 0,
                 publish: Callable[[VehicleOdometry], None] = lambda odom: None, say: Say = _LOG.log,
                 report: Report = no_report) -> None:
        self.sim, self.config, self.epoch = sim, config, float(epoch_s)
        self._clock, self._odom_readers, self._publish, self._say, self._report = clock, odom_readers, publish, say, \
            report
        self.trail: list[tuple[float, np.ndarray]] = [(sim.t, sim.position.copy())]
        self.terminated: str | None = None
        self.bad_inputs = 0
        # on the launcher: until the first command the clock runs (the controller's timers need it) but the
        # vehicle does not move, so a controller that connects late does not find it flown off unguided
        self.holding = bool(config.hold_until_command)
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
        self.loss_timeout_s = config.lockstep_command_timeout_s if config.lockstep else config.command_timeout_s
        self.controller = Liveness(self.loss_timeout_s or 1.0)
        self.strict = bool(config.lockstep)  # deterministic lockstep
        self.answered = False  # strict: the command for the current odometry is in (and applied)
        self.ready = not (self.strict and self.holding)  # strict: the first odometry may go out
        self.started_wall = self._clock()
        self.last_publish_wall = -np.inf
        self._launcher_note_wall = -np.inf
        self.last_wall = self._clock()
        self.debt = 0.0  # sim seconds owed to the wall clock's pace

    @property
    def stamp_s(self) -> float:
        """The stamp of the current state: epoch + simulated time, s."""
        return self.epoch + self.sim.t

    def activate(self) -> None:
        """The clock starts now: wall time spent before is not owed to the simulation."""
        self.last_wall = self.started_wall = self._clock()
        self.debt = 0.0

    # ---------------------------------------------------------------- inputs
    def on_controller_beat(self, beat: Beat) -> None:
        """A heartbeat; the controller's counts for the strict lockstep's loss rule."""
        if beat.node == "controller_node":
            self.controller.beat(beat, self._clock())

    def add_template(self, template: DriftTemplate) -> None:
        """A drift template of the truth wind (its stamp is taken relative to the epoch)."""
        if template.valid_from_s is not None and self.epoch:  # stamps = epoch + simulated time
            template = replace(template, valid_from_s=template.valid_from_s - self.epoch)
        self.sim.wind.add(template)

    def set_workspace(self, workspace: Workspace) -> None:
        """The map: obstacles and the workspace extent for the events, the failsafe loiter's geofence."""
        self.sim.workspace = workspace

    def set_voxels(self, voxels: VoxelMap) -> None:
        """The 3-D map (``map_3d``): the events over terrain (``ground``, ``obstacle``), in place of the 2-D map's."""
        self.sim.terrain = voxels

    def reject(self, message: str) -> None:
        """An input refused at the edge: counted (``bad_inputs``) and reported."""
        self.bad_inputs += 1
        self.report_status(message, 1)

    def on_command(self, cmd: ControlCommand) -> None:
        """A command (ValueError from :meth:`Simulator.set_controls` for one it cannot hold)."""
        if self.strict:
            self._on_lockstep_cmd(cmd)
            return
        self._end_failsafe()
        self.sim.set_controls(cmd.values, cmd.rates)
        self.last_cmd_stamp, self.last_cmd_wall, self.last_cmd_sim = cmd.stamp_s, self._clock(), self.sim.t
        if self.holding:
            self._release_from_launcher()

    def _end_failsafe(self) -> None:
        if self.failsafe is not None or self.failsafe_u is not None:
            self.failsafe = self.failsafe_u = None
            self._say(logging.INFO, "commands again: failsafe loiter ended")
            self.report_status("commands again: failsafe loiter ended", 0)

    def _on_lockstep_cmd(self, cmd: ControlCommand) -> None:
        """Strict lockstep: the command for the current odometry applies and the next step runs (others are late)."""
        if self.failsafe is not None or self.failsafe_u is not None:  # the controller is back: wait for its answer
            self.last_cmd_wall = self._clock()
            self._end_failsafe()
            self.answered = False
            self._publish_state()
            return
        if not self.ready or self.terminated or abs(cmd.stamp_s - (self.epoch + self.sim.t)) > 1e-6 or self.answered:
            return  # before the first odometry, an answer to an earlier (re-sent) odometry, or a second answer
        self.sim.set_controls(cmd.values, cmd.rates)
        self.last_cmd_stamp, self.last_cmd_wall = cmd.stamp_s, self._clock()
        self.answered = True
        if self.holding:
            self.holding = False
            self._say(logging.INFO, "first command at t=0: released")
        self._lockstep_step()

    def _launch_ready(self, since_wall: float, anyway: str) -> bool:
        """Whether uav/odom has launch_min_subscribers readers and launch_min_templates templates are in.

        True as well once LAUNCH_WAIT_S of wall time have passed since ``since_wall`` (with a warning ending
        ``anyway``). In the strict lockstep nothing is published before: the first odometry must carry the wind
        the simulation flies in (its ground velocity is air plus wind), and every reader must get it.
        """
        want, have = int(self.config.launch_min_subscribers), self._odom_readers()
        want_wind, have_wind = int(self.config.launch_min_templates), len(self.sim.wind.templates)
        if have >= want and have_wind >= want_wind:
            return True
        now = self._clock()
        waited = now - since_wall
        missing = f"{have} of {want} uav/odom subscribers and {have_wind} of {want_wind} drift templates"
        if waited < LAUNCH_WAIT_S:
            if now - self._launcher_note_wall >= _LAUNCHER_NOTE_S:
                self._launcher_note_wall = now
                self._say(logging.INFO, f"on the launcher: {missing}")
            return False
        self._say(logging.WARNING, f"on the launcher {waited:.1f} s with {missing}: {anyway}")
        return True

    def _lockstep_step(self) -> None:
        """Advance one odometry period if the current odometry is answered, the launcher left and the pace allows."""
        if not self.answered or self.holding or self.terminated:
            return
        period = self.config.odom_period_s
        if self.config.real_time_factor > 0 and self.debt < period:
            return  # paced: the wall tick steps it once the debt allows
        self.debt = max(self.debt - period, 0.0)
        self.answered = False
        events = self.sim.advance(period)
        self._publish_state()
        self._report_events(events)

    def _release_from_launcher(self) -> None:
        """Leave the launcher on a command, once uav/odom has launch_min_subscribers subscribers (or after a wait)."""
        if self.first_cmd_wall is None:
            self.first_cmd_wall = self._clock()
        if not self._launch_ready(self.first_cmd_wall, "taking off anyway"):
            return
        self.holding = False
        self._say(logging.INFO, f"first command at t={self.epoch + self.sim.t:.2f} s: released")

    # ---------------------------------------------------------------- stepping
    def tick(self) -> None:
        """One wall tick: advance the simulation as far as the pace, the launcher, the lockstep and the failsafe say."""
        now = self._clock()
        elapsed, self.last_wall = now - self.last_wall, now
        if self.terminated:
            return
        period, rtf = self.config.odom_period_s, self.config.real_time_factor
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
        while (self.debt >= period if rtf > 0 else self._clock() < deadline) and not self.terminated:
            if self.holding:  # the clock advances, the vehicle stays at its start pose
                self.sim.t += period  # the simulated time is the clock's: the wind switches at the stamps
                self.debt = max(self.debt - period, 0.0)
                self._publish_state()
                continue
            if self._waiting_for_command():
                if self._commands_lost_wall(now, strict=False):
                    self._fly_failsafe(self.debt)
                    self.debt = 0.0
                    break
                self.debt = min(self.debt, period)  # no burst of held controls once the command arrives
                self.lockstep_waits += 1
                break
            timeout = self.config.command_timeout_s
            if timeout > 0 and self.config.max_command_lag_s <= 0 and self.last_cmd_stamp is not None \
                    and self.sim.t - self.last_cmd_sim > timeout:
                self._fly_failsafe(period)  # no command for command_timeout_s of sim time: never fly on stale ones
                self.debt = max(self.debt - period, 0.0)
                continue
            events = self.sim.advance(period)
            self.debt = max(self.debt - period, 0.0)
            self._publish_state()
            self._report_events(events)

    def _report_events(self, events: list[Event]) -> None:
        for ev in events:
            final = ev.kind in TERMINAL
            self.terminated = ev.kind if final else None
            self._say(logging.WARNING, f"t={ev.time_s:.2f} s: {ev.kind}: {ev.detail}"
                      + ("; flight ended" if final else ""))
            self.report_status(f"{ev.kind}: {ev.detail}", 2 if final else 1)

    def _waiting_for_command(self) -> bool:
        """Lockstep: whether the next step would run more than max_command_lag_s past the last command.

        A starved controller then slows the simulation down instead of flying the vehicle on stale
        controls (PX4 SITL's lockstep does the same); one silent for command_timeout_s of wall time hands the
        vehicle to the failsafe loiter (:meth:`_commands_lost_wall`).
        """
        lag = self.config.max_command_lag_s
        if lag <= 0 or self.last_cmd_stamp is None:
            return False
        return self.epoch + self.sim.t + self.config.odom_period_s > self.last_cmd_stamp + lag + 1e-9

    def _commands_lost_wall(self, now: float, *, strict: bool) -> bool:
        """While sim time waits for commands: none for command_timeout_s of wall time (strict: nor a heartbeat)."""
        timeout = self.config.lockstep_command_timeout_s if strict else self.config.command_timeout_s
        if timeout <= 0 or self.holding or self.terminated or not np.isfinite(self.last_cmd_wall):
            return False
        if now - self.last_cmd_wall <= timeout:
            return False
        return not (strict and self.controller.alive(now))

    def _fly_failsafe(self, seconds: float) -> None:
        """Fly ``seconds`` (whole odometry periods, the rest carried as debt) on the vehicle's own failsafe loiter."""
        period = self.config.odom_period_s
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
        s, c = self.sim, self.config
        vel = s.ground_velocity
        heading = float(np.arctan2(vel[1], vel[0]))
        where = f"at ({s.position[0]:.0f}, {s.position[1]:.0f}) m, t={s.t:.2f} s"
        try:
            if s.workspace is None:
                raise ValueError("no map yet")
            self.failsafe = FailsafeLoiter.choose(
                s.model, s.workspace, s.position, heading, margin_m=c.failsafe_margin_m,
                max_wind_mps=min(peak_wind_mps(s.wind), 0.95 * c.initial_airspeed_mps),
                airspeed_mps=c.initial_airspeed_mps, wind=s.wind if s.wind.templates else None, time_s=s.t)
            o = self.failsafe.orbit
            text = (f"uav/cmd lost for {self.loss_timeout_s:g} s {where}: failsafe loiter, radius "
                    f"{o.radius_m:.0f} m about ({o.centre[0]:.0f}, {o.centre[1]:.0f})")
        except ValueError as exc:
            self.failsafe_u = loiter_controls(s.model, c.initial_airspeed_mps, 0.35)
            text = f"uav/cmd lost for {self.loss_timeout_s:g} s {where}: constant-bank loiter ({exc})"
        self._say(logging.WARNING, text)
        self.report_status(text, 1)

    # ---------------------------------------------------------------- outputs
    def _publish_state(self) -> None:
        self.last_publish_wall = self._clock()
        self._publish(self.sim.odometry(stamp_s=self.epoch + self.sim.t))
        if not self.trail or np.linalg.norm(self.sim.position - self.trail[-1][1]) > 1.0:
            self.trail.append((self.sim.t, self.sim.position.copy()))
            del self.trail[: max(len(self.trail) - self.config.trajectory_max_points, 0)]

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """The flown trail (points 1 m apart at most ``trajectory_max_points``): (points (n, 3), stamps (n,))."""
        return np.array([p for _, p in self.trail]), np.array([self.epoch + t for t, _ in self.trail])

    def report_progress(self) -> None:
        """The periodic diagnostic: flying, or how the flight ended."""
        if self.terminated:
            self.report_status(f"flight ended: {self.terminated}", 2)
        else:
            self.report_status("flying", 0)

    def status_values(self) -> dict[str, object]:
        """The diagnostic's values now: time, state, events, counters, the failsafe."""
        s = self.sim
        return {"sim_time_s": f"{s.t:.3f}", "x": f"{s.position[0]:.2f}", "y": f"{s.position[1]:.2f}",
                "z": f"{s.position[2]:.2f}", "airspeed_mps": f"{s.lam[0]:.3f}", "terminated": self.terminated or "",
                "events": "; ".join(f"{e.time_s:.2f} {e.kind}" for e in s.events), "bad_inputs": self.bad_inputs,
                "saturated_commands": s.saturated_commands, "wind_templates": len(s.wind.templates),
                "lockstep_waits": self.lockstep_waits, "lockstep": self.strict,
                "failsafe": self.failsafe is not None or self.failsafe_u is not None, "failsafes": self.failsafes}

    def report_status(self, message: str, level: int) -> None:
        """Report a diagnostic (level 0 OK, 1 WARN, 2 ERROR)."""
        self._report(message, level, self.status_values())
