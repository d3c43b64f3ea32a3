"""The MAVLink side of the bridge (ROS-free: numpy, pymavlink, stdlib).

Link
    :class:`MavlinkLink` -- a pymavlink connection served by one worker thread: receive,
    periodic producers, the peer's heartbeat (link up / down), every dropped frame counted,
    commands with their COMMAND_ACK (:class:`CommandResult`); :class:`LinkStatus` its
    counters; :class:`LinkConfig` where and who it is; :func:`open_connection`.
Signing (MAVLink 2)
    :class:`SigningConfig` (key and link id), :class:`FrameSigning` (sign every frame
    sent, drop and name every received frame that is unsigned, wrongly signed or
    replayed), :func:`load_key_file` (the key file and its checks), :func:`write_key_file`,
    :func:`key_from_passphrase` (MAVProxy's derivation).
Messages
    :data:`mavlink` (pymavlink's MAVLink 2 common dialect), :func:`encode_vehicle`,
    :func:`attitude_target_from_command`, :func:`decode_attitude_target`,
    :func:`autopilot_mode`, :func:`companion_heartbeat`, :func:`result_name` and the PX4
    mode numbers.
Mode ``gcs`` (the bridge is the vehicle)
    :class:`GcsTelemetry`, :class:`TelemetryConfig`, :func:`gcs_replies`.
Mode ``offboard`` (the bridge is a companion computer)
    :class:`SetpointStream`, :class:`AutopilotOdometry`, :class:`GeodeticFix`; when
    ``uav/cmd`` stops :class:`CommandLoss`, :class:`LossConfig`, :class:`HoldRequest`,
    :class:`ResumeRequest`, :func:`command_hold`.
The bridge node's parameters and logic
    :class:`BridgeConfig`, :data:`MODES`, :data:`MODE_DEFAULTS`, :func:`config_change`;
    :class:`BridgeCore` (what the node does, less the ROS messages) and its :class:`BridgeStatus`.

Frames follow MAVROS (see :mod:`hpf_controller.frames` and ``docs/mavlink.md``). Importing
this package changes no environment variable; :func:`open_connection` selects MAVLink 2
for the connections it opens. ``python -m hpf_controller.mavlink KEY_FILE`` writes a
signing key file from a passphrase.
"""

from .bridge import BridgeCore, BridgeStatus, config_change
from .commands import CommandResult
from .config import MODE_DEFAULTS, MODES, BridgeConfig, LinkConfig
from .gcs import GcsTelemetry, TelemetryConfig, gcs_replies
from .link import LinkStatus, MavlinkLink, open_connection
from .loss import LOSS_ACTIONS, RESUME_AFTER_S, CommandLoss, HoldRequest, LossConfig, ResumeRequest, command_hold
from .messages import (
    ATTITUDE_ONLY_TYPE_MASK,
    PX4_CUSTOM_MAIN_MODE_AUTO,
    PX4_CUSTOM_MAIN_MODE_OFFBOARD,
    PX4_CUSTOM_SUB_MODE_AUTO_LOITER,
    PX4_OFFBOARD_MODE_PARAMS,
    SIM_SENSORS,
    attitude_target_from_command,
    autopilot_mode,
    companion_heartbeat,
    decode_attitude_target,
    encode_vehicle,
    mavlink,
    result_name,
)
from .offboard import AutopilotOdometry, GeodeticFix, SetpointStream
from .signing import FrameSigning, SigningConfig, key_from_passphrase, load_key_file, write_key_file

__all__ = [
    "ATTITUDE_ONLY_TYPE_MASK",
    "LOSS_ACTIONS",
    "MODES",
    "MODE_DEFAULTS",
    "PX4_CUSTOM_MAIN_MODE_AUTO",
    "PX4_CUSTOM_MAIN_MODE_OFFBOARD",
    "PX4_CUSTOM_SUB_MODE_AUTO_LOITER",
    "PX4_OFFBOARD_MODE_PARAMS",
    "RESUME_AFTER_S",
    "SIM_SENSORS",
    "AutopilotOdometry",
    "BridgeConfig",
    "BridgeCore",
    "BridgeStatus",
    "CommandLoss",
    "CommandResult",
    "FrameSigning",
    "GcsTelemetry",
    "GeodeticFix",
    "HoldRequest",
    "LinkConfig",
    "LinkStatus",
    "LossConfig",
    "MavlinkLink",
    "ResumeRequest",
    "SetpointStream",
    "SigningConfig",
    "TelemetryConfig",
    "attitude_target_from_command",
    "autopilot_mode",
    "command_hold",
    "companion_heartbeat",
    "config_change",
    "decode_attitude_target",
    "encode_vehicle",
    "gcs_replies",
    "key_from_passphrase",
    "load_key_file",
    "mavlink",
    "open_connection",
    "result_name",
    "write_key_file",
]
