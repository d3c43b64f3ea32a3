"""The controller's flight modes, ROS-free: tracking, the hold orbit of a planned wait, the failsafe loiter.

:class:`FlightModes` is what ``controller_node`` runs. In: odometry, guidance (and its digest), drift templates
(a :class:`~hpf_controller.simulation.WindModel`, by the ``hpf_common.timeline.Forecast`` rule), the map, the
planner's heartbeats and lockstep acknowledgements (:mod:`hpf_controller.planner_link`), each with the node time
and steady time it came. Out: the command, the mode (``start``, ``tracking``, ``hold``, ``loiter``), its reason,
the status values; each change is said once (docs/vehicle.md has the rules in full).

- Tracking: the hyper-state law (eq. 15-18) follows the guidance direction, interpolated at the vehicle: x-y with
  the altitude hold on a 2-D guidance, x, y, z on a 3-D one (``gz`` is the climb/descent demand; the fixed-wing's
  flight-path angle is limited, :func:`~hpf_controller.control_law.desired_velocity`).
- Failsafe loiter: odometry older than ``timeout_s``, no guidance, or guidance lost (no publisher on
  ``hpf/guidance``, the planner's heartbeat silent or not vouching for it, with ``guidance_max_age_s`` > 0 a
  message older than that). A wind-compensated circle inside the map while the vehicle's state is known
  (:class:`~hpf_controller.failsafe.FailsafeLoiter`, chosen once per episode), else a constant-bank turn.
- Hold: a guidance stamped more than ``HOLD_MIN_S`` ahead of the odometry, with a template window opening before
  the stamp, is a planned wait: an orbit through the point where it began (``hpf_controller.hold``), left there on
  the pass nearest the stamp; a re-plan within a lap keeps it; a stamp beyond ``max_hold_s`` is tracked at once.
- Deterministic lockstep: each odometry is answered once, stamped with its stamp, when the planner has
  acknowledged it and named the guidance held (with every template its plan used in), or at once with the
  failsafe when the planner is lost; a re-sent odometry gets the same answer.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.liveness import Beat, Liveness
from hpf_common.template import DriftTemplate
from hpf_common.workspace import VoxelMap, Workspace

from .control_law import HyperStateController, lambda_from_odometry, loiter_controls
from .failsafe import FailsafeLoiter, peak_wind_mps
from .hold import HOLD_MIN_S, HoldOrbit, hold_orbit
from .planner_link import LockstepAck, PlannerLink
from .reporting import Report, Say, no_report
from .simulation import WindModel
from .state import ControlCommand, VehicleOdometry

__all__ = ["FlightConfig", "FlightModes"]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class FlightConfig:
    """The flight modes' options (``controller_node`` parameters of the same names; units in the names)."""

    rate_hz: float = 50.0
    law: str = "stabilised"
    cruise_speed_mps: float = 15.0
    wind_compensation: bool = True
    timeout_s: float = 0.5
    guidance_max_age_s: float = 0.0
    loiter_bank_rad: float = 0.35
    loiter_airspeed_mps: float = 15.0
    failsafe_margin_m: float = 30.0
    hold_for_window: bool = True
    hold_radius_m: float = 80.0
    hold_clockwise: bool = False
    max_hold_s: float = 600.0


class FlightModes:
    """The controller's state machine: tracking, hold and failsafe loiter (see the module docstring).

    Parameters
    ----------
    controller : HyperStateController
        The law (its model must trim the loiter: :func:`~hpf_controller.parameters.controller_from_values`).
    config : FlightConfig
        The options; :meth:`reconfigure` replaces both.
    lockstep : bool
        Deterministic lockstep: commands answer odometry (:meth:`lockstep_answer`), not the rate timer.
    planner_timeout_s : float
        The planner counts as lost when its last heartbeat is older, s of steady time (0: no heartbeat check).
    wall_s : float
        Steady time now, s.
    guidance_publishers : callable
        How many publishers ``hpf/guidance`` has now (asked on each check outside the lockstep).
    say, report : callable
        Where the log lines and the diagnostics go (:mod:`hpf_controller.reporting`).
    """

    def __init__(self, controller: HyperStateController, config: FlightConfig, *, lockstep: bool = False,
                 planner_timeout_s: float = 0.0, wall_s: float = 0.0,
                 guidance_publishers: Callable[[], int] = lambda: 1, say: Say = _LOG.log,
                 report: Report = no_report) -> None:
        self.reconfigure(controller, config)
        self._guidance_publishers, self._say, self._report = guidance_publishers, say, report
        self.u = self.loiter_u.copy()
        self.odom: VehicleOdometry | None = None
        self.odom_rx = self.guidance_rx = -np.inf  # node time they came
        self.guidance: GuidanceField | None = None
        self.hold: HoldOrbit | None = None  # the orbit for the current guidance, once a hold began
        self.held = False  # the hold for the current guidance is over (released)
        self._hold_stamp: float | None = None  # the guidance stamp the hold state belongs to
        self.hold_note = ""  # last hold warning (said once per guidance)
        self.wind = WindModel()
        self.mode = "start"
        self.reason = "waiting for guidance and odometry"
        self.workspace: Workspace | None = None  # the failsafe loiter's geofence (else the guidance's free cells)
        self.voxels: VoxelMap | None = None  # the 3-D map: its layer at the vehicle's altitude fences the loiter
        self.failsafe: FailsafeLoiter | None = None  # the failsafe episode's orbit
        self._failsafe_note = ""
        # deterministic lockstep: the digest of the guidance held (what the planner's acknowledgement names); the
        # stamp answered last and its command (re-sent for a re-sent odometry)
        self.lockstep = bool(lockstep)
        self.guidance_id = ""
        self._answered: tuple[float, ControlCommand] | None = None
        # liveness (docs/reliability.md): the planner's heartbeat on the steady clock, and the guidance it vouches for
        self.link = PlannerLink(planner_timeout_s, wall_s)
        self.guidance_wall = -np.inf  # steady time the held guidance came in

    def reconfigure(self, controller: HyperStateController, config: FlightConfig) -> None:
        """New law and options (a parameter change); the loiter controls follow them."""
        self.ctl, self.config = controller, config
        self.loiter_u = loiter_controls(controller.model, config.loiter_airspeed_mps, config.loiter_bank_rad)

    # ---------------------------------------------------------------- inputs
    def on_guidance(self, field: GuidanceField, digest: str, now_s: float, wall_s: float) -> None:
        """A guidance message (``digest``: its identity) received at node time ``now_s``, steady ``wall_s``."""
        self.guidance, self.guidance_rx = field, now_s
        self.guidance_id, self.guidance_wall = digest, wall_s
        stamp = field.valid_from_s
        if stamp != self._hold_stamp and not self._same_wait(stamp):
            self.hold, self.held, self.hold_note = None, False, ""
        self._hold_stamp = stamp

    def on_odometry(self, odom: VehicleOdometry, now_s: float) -> None:
        """An odometry received at node time ``now_s``."""
        self.odom, self.odom_rx = odom, now_s

    def add_template(self, template: DriftTemplate) -> None:
        """A drift template of the forecast (ValueError from :meth:`WindModel.add`)."""
        self.wind.add(template)

    def set_workspace(self, workspace: Workspace) -> None:
        """The map: the failsafe loiter's geofence."""
        self.workspace = workspace

    def set_voxels(self, voxels: VoxelMap) -> None:
        """The 3-D map (``map_3d``): without a 2-D map, the failsafe loiter is fenced by its layer at the vehicle."""
        self.voxels = voxels

    def _fence(self) -> Workspace | None:
        """The failsafe loiter's geofence (None: none).

        The 2-D map, else the 3-D map's layer at the vehicle's altitude, else the free cells of a 2-D guidance.
        """
        if self.workspace is not None:
            return self.workspace
        if self.voxels is not None and self.odom is not None:
            g = self.voxels.grid
            k = int(np.clip((self.odom.position[2] - g.origin[2]) // g.spacing_m[2], 0, g.shape[0] - 1))
            return Workspace(GridSpec(g.origin[:2], g.spacing_m[:2], g.shape[1:]), np.asarray(self.voxels.occupied[k]))
        if self.guidance is not None and self.guidance.grid.ndim == 2:
            free = np.hypot(self.guidance.direction[0], self.guidance.direction[1]) > 0
            return Workspace(self.guidance.grid, ~free)
        return None

    def on_planner_ack(self, ack: LockstepAck | None) -> bool:
        """The planner's lockstep acknowledgement; True when it is the latest (then try :meth:`lockstep_answer`)."""
        return self.link.acknowledge(ack)

    def on_planner_beat(self, beat: Beat, wall_s: float) -> bool:
        """A heartbeat received at steady ``wall_s``; True when it is the planner's and counted."""
        event = self.link.beat(beat, wall_s)
        if event is None:
            return False
        if event == "restarted":
            # whatever the lost planner published is not this one's: never follow it again
            self.guidance, self.guidance_id, self.hold, self.held = None, "", None, False
            self._say(logging.WARNING, f"planner restarted (instance {beat.instance}): dropped the old planner's "
                                       "guidance, waiting for the new one's")
        elif event == "back":
            self._say(logging.INFO, f"planner heartbeat back (instance {beat.instance})")
        return True

    # ---------------------------------------------------------------- liveness and the lockstep
    @property
    def planner(self) -> Liveness | None:
        """The planner's heartbeat (None without a heartbeat check)."""
        return self.link.liveness

    def planner_lost(self, wall_s: float) -> str:
        """Why the planner or its guidance cannot be followed at steady ``wall_s`` ('' when they can)."""
        return self.link.lost(wall_s, self.guidance_id if self.guidance is not None else None, self.guidance_wall)

    def check_planner(self, now_s: float, wall_s: float) -> ControlCommand | None:
        """Steady-clock check: a lost planner is noticed within its timeout even while sim time stands still.

        Returns the command to send at once (the failsafe), or None.
        """
        lost = self.planner_lost(wall_s)
        if self.lockstep:  # the answer to the odometry waiting for a lost planner's acknowledgement is the failsafe
            if self.odom is not None and lost \
                    and (self._answered is None or abs(self._answered[0] - self.odom.stamp_s) > 1e-9):
                self._answered = (self.odom.stamp_s, self.control(float(self.odom.stamp_s), wall_s))
                return self._answered[1]
        elif lost and self.mode != "loiter" and self.odom is not None:
            return self.control(now_s, wall_s)  # at once, not at the next tick of a sim clock that may be running slow
        return None

    def lockstep_answer(self, wall_s: float) -> ControlCommand | None:
        """The command answering the current odometry, once the planner has acknowledged it and its guidance is held.

        The planner acknowledges every odometry stamped before its next tick; at a tick it acknowledges after
        its decisions (a breakaway switch, a re-plan: sim time stays frozen while a plan is computed) and names
        the guidance they published. So the command for each step is a function of the step's inputs only. A
        re-sent odometry gets the same command again; None while the answer must wait.
        """
        if self.odom is None:
            return None
        t = float(self.odom.stamp_s)
        if self._answered is not None and abs(self._answered[0] - t) <= 1e-9:
            return self._answered[1]  # a re-sent odometry: the same answer
        if self.planner_lost(wall_s):
            self._answered = (t, self.control(t, wall_s))  # the failsafe answers at once: no acknowledgement will come
            return self._answered[1]
        ack = self.link.ack
        if ack is None or self.guidance is None or not ack[1] > t + 1e-9 or ack[2] != self.guidance_id:
            return None
        if self.config.wind_compensation and len(self.wind.templates) < ack[3]:
            return None  # the forecast the plan was made with is not all in yet
        cmd = self.control(t, wall_s)
        self._answered = (t, cmd)
        return cmd

    # ---------------------------------------------------------------- the modes
    def stale(self, now_s: float, wall_s: float) -> str:
        """Why the inputs cannot be followed at node time ``now_s`` ('' when they are fresh)."""
        c = self.config
        if self.odom is None or now_s - self.odom_rx > c.timeout_s:
            return "odometry stale" if self.odom is not None else "no odometry"
        lost = self.planner_lost(wall_s)
        if lost:
            return lost
        if self.guidance is None:
            return "no guidance"
        if self._guidance_publishers() == 0:
            return "guidance lost (no publisher)"
        if c.guidance_max_age_s > 0 and now_s - self.guidance_rx > c.guidance_max_age_s:
            return "guidance stale"
        return ""

    def _same_wait(self, stamp: float | None) -> bool:
        """A new stamp within a lap of the one being held for: re-planned as the window opened, keep the orbit."""
        if self.hold is None or self.held or stamp is None or self._hold_stamp is None:
            return False
        return abs(stamp - self._hold_stamp) <= self.hold.period_s

    def _failsafe_loiter(self) -> FailsafeLoiter | None:
        """The failsafe episode's wind-compensated orbit inside the map (chosen once per episode), or None."""
        if self.failsafe is not None:
            return self.failsafe
        assert self.odom is not None
        c = self.config
        ws = self._fence()
        try:
            if ws is None:
                raise ValueError("no map and no guidance to fence it")
            self.failsafe = FailsafeLoiter.choose(
                self.ctl.model, ws, self.odom.position, self.track_heading(), margin_m=c.failsafe_margin_m,
                max_wind_mps=min(peak_wind_mps(self.wind), 0.95 * c.loiter_airspeed_mps),
                airspeed_mps=c.loiter_airspeed_mps, clockwise=c.hold_clockwise,
                wind=self.wind if self.wind.templates else None, time_s=float(self.odom.stamp_s))
        except ValueError as exc:
            note = f"no failsafe circle ({exc}): constant-bank loiter"
            if note != self._failsafe_note:
                self._failsafe_note = note
                self._say(logging.WARNING, note)
            return None
        o = self.failsafe.orbit
        self._say(logging.WARNING, f"failsafe loiter: radius {o.radius_m:.0f} m about ({o.centre[0]:.0f}, "
                                   f"{o.centre[1]:.0f}), {c.failsafe_margin_m:g} m clear of obstacles and the edge")
        return self.failsafe

    def track_heading(self) -> float:
        """Ground-track heading (ENU, rad); the body yaw while the vehicle barely moves (on the launcher)."""
        assert self.odom is not None
        vel = self.odom.velocity
        return float(np.arctan2(vel[1], vel[0])) if np.hypot(vel[0], vel[1]) > 1.0 else float(self.odom.yaw_rad)

    def _no_hold(self, note: str) -> float:
        """Track the current guidance now, without a hold (said once per guidance stamp)."""
        self.held = True
        if note != self.hold_note:
            self.hold_note = note
            self._say(logging.WARNING, note)
        return 0.0

    def hold_ahead(self) -> float:
        """Seconds until the guidance's policy becomes active when the vehicle should hold for it, else 0.

        Holds only for a planned wait: the stamp more than HOLD_MIN_S ahead of the odometry AND a drift
        template's window opening in between (a stamp ahead for another reason, e.g. a vehicle ahead of
        its planned pass times, is tracked at once). Needs odometry and guidance.
        """
        assert self.odom is not None and self.guidance is not None
        c = self.config
        start = self.guidance.valid_from_s
        if not c.hold_for_window or start is None or self.held:
            return 0.0
        now = self.odom.stamp_s
        ahead = float(start) - now
        if self.hold is None:
            if ahead <= HOLD_MIN_S:
                return 0.0
            if not self.wind.timeline.next_change_after(now) <= float(start) + HOLD_MIN_S:
                return 0.0  # no template window opens before the stamp: nothing to hold for (checked again next tick)
            if ahead > c.max_hold_s:
                return self._no_hold(f"guidance stamped {ahead:.0f} s ahead of the odometry (over max_hold_s"
                                     f" {c.max_hold_s:g}): tracking it now")
            if self.guidance.grid.ndim != 2:
                return self._no_hold("no hold orbit over a 3-D guidance field: tracking it now")
            try:
                self.hold = hold_orbit(self.guidance, self.odom.position, c.hold_radius_m,
                                       heading_rad=self.track_heading(), clockwise=c.hold_clockwise,
                                       speed_mps=c.cruise_speed_mps)
            except ValueError as exc:
                return self._no_hold(f"no hold orbit ({exc}): tracking the guidance now")
            return ahead
        if self.hold.release(self.odom.position, self.track_heading(), ahead):
            self.held = True
            return 0.0
        return max(ahead, 1e-3)  # past the stamp, still on the way round to the fix

    def tick(self, now_s: float, wall_s: float) -> ControlCommand | None:
        """The rate timer's step at node time ``now_s`` (None in the lockstep: there commands answer odometry)."""
        return None if self.lockstep else self.control(now_s, wall_s)

    def control(self, now_s: float, wall_s: float) -> ControlCommand:
        """One control step at ``now_s``: the mode for the inputs held, and its command stamped ``now_s``."""
        h = 1.0 / self.config.rate_hz
        stale = self.stale(now_s, wall_s) if not self.lockstep else (
            self.planner_lost(wall_s) or ("" if self.odom is not None and self.guidance is not None
                                          else "no guidance"))
        ahead = 0.0
        loiter = None
        if stale and (self.mode != "loiter" or f"failsafe loiter: {stale}" != self.reason):
            self.mode, self.reason = "loiter", f"failsafe loiter: {stale}"  # said before the circle is chosen
            self._say(logging.WARNING, self.reason)
            self.report_status(self.reason)
        if stale and self.odom is not None and "odometry" not in stale:  # the vehicle's state is known: a circle
            wind = self.wind.forecast(self.odom.stamp_s, self.odom.position)
            loiter = self._failsafe_loiter()
            if loiter is not None:
                lam = lambda_from_odometry(self.ctl.model, self.odom, wind)
                step = loiter.step(self.odom.position, lam, self.u, wind, h)
                self.u, u_dot = step.u, step.u_dot
        if stale and loiter is None:
            u_dot = (self.loiter_u - self.u) / h
            self.u = self.loiter_u.copy()
        elif not stale:
            self.failsafe, self._failsafe_note = None, ""
            assert self.odom is not None and self.guidance is not None
            pos = self.odom.position
            wind = self.wind.forecast(self.odom.stamp_s, pos)
            lam = lambda_from_odometry(self.ctl.model, self.odom, wind)
            ahead = self.hold_ahead()
            if ahead > 0:
                assert self.hold is not None
                direction = self.hold.direction(pos)
            else:
                direction = self.guidance.direction_at(pos)  # x-y, or x, y, z of a 3-D guidance
            step = self.ctl.step(pos, lam, self.u, direction, wind, h)
            self.u, u_dot = step.u, step.u_dot
        mode = "loiter" if stale else ("hold" if ahead > 0 else "tracking")
        if mode != self.mode or (stale and f"failsafe loiter: {stale}" != self.reason):
            if stale:
                text = f"failsafe loiter: {stale}"
                self._say(logging.WARNING, text)
            elif mode == "hold":
                text = self._hold_text()
                self._say(logging.INFO, text)
            else:
                text = "guidance and odometry fresh: tracking"
                self._say(logging.INFO, text)
            self.mode, self.reason = mode, text
            self.report_status(text)
        return ControlCommand(now_s, self.ctl.model.control_names, self.u, u_dot)

    def _hold_text(self) -> str:
        assert self.hold is not None and self.guidance is not None
        o = self.hold
        sense = "clockwise" if o.clockwise else "counter-clockwise"
        text = (f"holding for the policy active at {self.guidance.valid_from_s:.1f} s: {sense} orbit of"
                f" {o.radius_m:.0f} m about ({o.centre[0]:.0f}, {o.centre[1]:.0f})")
        text += (f", left at ({o.fix[0]:.0f}, {o.fix[1]:.0f})" if o.fix is not None else
                 ", centred on the hold point and left at the stamp (no orbit through it fits)")
        if o.reduced:
            text += f" (radius cut from {self.config.hold_radius_m:g} m to fit)"
        return text

    # ---------------------------------------------------------------- outputs
    def status_values(self) -> dict[str, object]:
        """The diagnostic's values now: mode, controls, law, wind, and the hold orbit while holding."""
        values: dict[str, object] = {
            "mode": self.mode, "u": np.array2string(self.u, precision=4), "law": self.config.law,
            "wind_compensation": self.config.wind_compensation, "wind_templates": len(self.wind.templates)}
        if self.mode == "hold" and self.hold is not None and self.guidance is not None:
            values.update(hold_until_s=self.guidance.valid_from_s, hold_radius_m=self.hold.radius_m,
                          hold_centre_x=float(self.hold.centre[0]), hold_centre_y=float(self.hold.centre[1]))
            if self.hold.fix is not None:
                values.update(hold_fix_x=float(self.hold.fix[0]), hold_fix_y=float(self.hold.fix[1]))
        return values

    def report_status(self, message: str, level: int | None = None) -> None:
        """Report a diagnostic (level None: WARN unless tracking or holding)."""
        lvl = (1 if self.mode not in ("tracking", "hold") else 0) if level is None else level
        self._report(message, lvl, self.status_values())
