"""What the bridge is on the MAVLink side: the link's configuration and the bridge node's parameters.

ROS-free. :class:`LinkConfig` says where (a pymavlink connection string) and who (our
ids and the peer's) the link is, and whether it signs; :class:`BridgeConfig` is the
node's parameters, validated once, with each mode's defaults (:data:`MODE_DEFAULTS`), from
which it makes the link's, the gcs telemetry's and the offboard command loss's
configurations.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from hpf_controller import frames

from .gcs import TelemetryConfig
from .loss import LossConfig
from .messages import mavlink
from .signing import SigningConfig

__all__ = ["MODES", "MODE_DEFAULTS", "BridgeConfig", "LinkConfig"]

_CONNECTION_PREFIXES = ("udpin:", "udpout:", "udpbcast:", "udp:", "tcp:", "tcpin:", "/dev/", "COM")


@dataclass(frozen=True)
class LinkConfig:
    """Where and who the bridge is on the MAVLink side.

    Parameters
    ----------
    connection : str
        A pymavlink connection string: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``,
        ``tcp:HOST:PORT``, ``tcpin:HOST:PORT`` or a serial device ``/dev/ttyACM0``
        with an optional baud rate as ``/dev/ttyACM0:921600`` or ``/dev/ttyACM0,921600``.
    source_system, source_component : int
        Our system id (1..255) and component id (0..255).
    target_system, target_component : int
        The peer's ids; 0 accepts any (the first heartbeat's ids are then reported).
        Messages from other systems are counted and dropped.
    link_timeout_s : float
        The link is down when no heartbeat from the peer came for this long (> 0).
    poll_s : float
        The receive thread's blocking timeout (0.001..0.5 s); also the scheduling
        granularity of the periodic producers.
    signing : SigningConfig, optional
        MAVLink 2 signing: every frame sent signed, every frame received that is not
        validly signed dropped (:class:`~hpf_controller.mavlink.signing.FrameSigning`).
        None: no signing, everything accepted.
    """

    connection: str
    source_system: int = 1
    source_component: int = 1
    target_system: int = 0
    target_component: int = 0
    link_timeout_s: float = 3.0
    poll_s: float = 0.01
    signing: SigningConfig | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.connection, str) or not self.connection.startswith(_CONNECTION_PREFIXES):
            raise ValueError(
                f"connection must be a pymavlink connection string (udpin:/udpout:/tcp:/tcpin:HOST:PORT or a "
                f"serial device), got {self.connection!r}"
            )
        if self.connection.startswith(("udp", "tcp")):
            host_port = self.connection.split(":", 1)[1]
            host, _, port = host_port.rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ValueError(f"connection {self.connection!r} needs HOST:PORT with a port in 1..65535")
        if not 1 <= int(self.source_system) <= 255:
            raise ValueError(f"source_system must be in 1..255, got {self.source_system}")
        for name in ("source_component", "target_system", "target_component"):
            if not 0 <= int(getattr(self, name)) <= 255:
                raise ValueError(f"{name} must be in 0..255, got {getattr(self, name)}")
        if not (math.isfinite(self.link_timeout_s) and self.link_timeout_s > 0.0):
            raise ValueError(f"link_timeout_s must be > 0, got {self.link_timeout_s}")
        if not 0.001 <= self.poll_s <= 0.5:
            raise ValueError(f"poll_s must be in [0.001, 0.5] s, got {self.poll_s}")


MODES = ("gcs", "offboard")
#: Per mode: connection, our (system, component), the peer's (system, component); 0 = any.
MODE_DEFAULTS: dict[str, tuple[str, int, int, int, int]] = {
    # The bridge IS the vehicle (system 1, autopilot component); any ground station may talk to it.
    "gcs": ("udpout:127.0.0.1:14550", 1, mavlink.MAV_COMP_ID_AUTOPILOT1, 0, 0),
    # A companion computer on the autopilot's system, talking to PX4's autopilot component (as MAVROS).
    "offboard": ("udpin:0.0.0.0:14540", 1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, 1, mavlink.MAV_COMP_ID_AUTOPILOT1),
}


@dataclass(frozen=True)
class BridgeConfig:
    """The bridge node's parameters, validated (``ValueError`` naming the bad one).

    Empty ``connection`` and negative ids mean the mode's default (:data:`MODE_DEFAULTS`).
    Rates in Hz, times in s, the home point in degrees and m AMSL, thrust in N. An empty
    ``signing_key_file`` is signing off; otherwise it is the absolute path of a key file
    (:mod:`hpf_controller.mavlink.signing`), read by :meth:`link`.
    """

    mode: str = "gcs"
    connection: str = ""
    system_id: int = -1
    component_id: int = -1
    target_system: int = -1
    target_component: int = -1
    heartbeat_rate_hz: float = 1.0
    telemetry_rate_hz: float = 10.0
    setpoint_rate_hz: float = 20.0
    home_latitude_deg: float = 47.397742
    home_longitude_deg: float = 8.545594
    home_altitude_m: float = 488.0
    max_thrust_n: float = 15.0
    link_timeout_s: float = 3.0
    cmd_timeout_s: float = 0.5
    odom_timeout_s: float = 1.0
    command_timeout_s: float = 3.0
    cmd_loss_timeout_s: float = 1.0
    cmd_loss_action: str = "hold"
    cmd_loss_loiter_radius_m: float = 0.0
    resume_offboard: bool = True
    signing_key_file: str = ""
    signing_link_id: int = 1

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        for name in ("heartbeat_rate_hz", "telemetry_rate_hz"):
            if not (math.isfinite(getattr(self, name)) and 0.1 <= getattr(self, name) <= 100.0):
                raise ValueError(f"{name} must be in [0.1, 100] Hz, got {getattr(self, name)}")
        # PX4 leaves OFFBOARD when setpoints come slower than 2 Hz; keep a margin of 5.
        if not (math.isfinite(self.setpoint_rate_hz) and 10.0 <= self.setpoint_rate_hz <= 100.0):
            raise ValueError(f"setpoint_rate_hz must be in [10, 100] Hz, got {self.setpoint_rate_hz}")
        for name in ("link_timeout_s", "cmd_timeout_s", "odom_timeout_s", "command_timeout_s"):
            if not (math.isfinite(getattr(self, name)) and 0.0 < getattr(self, name) <= 60.0):
                raise ValueError(f"{name} must be in (0, 60] s, got {getattr(self, name)}")
        # The setpoints stop first (never fly on a stale command), then the loss action follows.
        if not self.cmd_timeout_s <= self.cmd_loss_timeout_s:
            raise ValueError(f"cmd_loss_timeout_s must be >= cmd_timeout_s ({self.cmd_timeout_s} s), got "
                             f"{self.cmd_loss_timeout_s}")
        self.loss()  # validates the loss action
        self.telemetry()  # validates the home point and thrust
        if not isinstance(self.signing_key_file, str) or (
                self.signing_key_file and not os.path.isabs(self.signing_key_file)):
            raise ValueError(f"signing_key_file must be '' (signing off) or an absolute path, got "
                             f"{self.signing_key_file!r}")
        if not 0 <= int(self.signing_link_id) <= 255:
            raise ValueError(f"signing_link_id must be in 0..255, got {self.signing_link_id}")
        self._link(None)  # validates the connection and ids (the key file is read by link(), once)

    def signing(self) -> SigningConfig | None:
        """MAVLink 2 signing: the key file read and checked now (``ValueError`` with the reason); None when off."""
        if not self.signing_key_file:
            return None
        return SigningConfig.from_file(self.signing_key_file, self.signing_link_id)

    def link(self) -> LinkConfig:
        """The link configuration with the mode's defaults filled in and the signing key, if any, read."""
        return self._link(self.signing())

    def _link(self, signing: SigningConfig | None) -> LinkConfig:
        conn, sys_id, comp_id, tsys, tcomp = MODE_DEFAULTS[self.mode]
        return LinkConfig(
            connection=self.connection or conn,
            source_system=sys_id if self.system_id < 0 else self.system_id,
            source_component=comp_id if self.component_id < 0 else self.component_id,
            target_system=tsys if self.target_system < 0 else self.target_system,
            target_component=tcomp if self.target_component < 0 else self.target_component,
            link_timeout_s=self.link_timeout_s,
            signing=signing,
        )

    def loss(self) -> LossConfig:
        """The offboard-mode command-loss configuration."""
        return LossConfig(timeout_s=self.cmd_loss_timeout_s, action=self.cmd_loss_action,
                          loiter_radius_m=self.cmd_loss_loiter_radius_m, resume_offboard=self.resume_offboard)

    def telemetry(self) -> TelemetryConfig:
        """The gcs-mode telemetry configuration."""
        home = frames.LocalTangentPlane(self.home_latitude_deg, self.home_longitude_deg, self.home_altitude_m)
        return TelemetryConfig(home, max_thrust_n=self.max_thrust_n, odom_timeout_s=self.odom_timeout_s)
