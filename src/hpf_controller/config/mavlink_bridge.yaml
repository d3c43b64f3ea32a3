# mavlink_bridge_node parameters (docs/mavlink.md). Empty connection / -1 ids = the mode's default.
mavlink_bridge_node:
  ros__parameters:
    mode: gcs                   # gcs: the bridge is the vehicle | offboard: the bridge is a companion computer
    connection: ""              # gcs: udpout:127.0.0.1:14550 (QGroundControl, MAVProxy); offboard: udpin:0.0.0.0:14540 (PX4 SITL)
    system_id: -1               # 1
    component_id: -1            # gcs 1 (MAV_COMP_ID_AUTOPILOT1); offboard 191 (MAV_COMP_ID_ONBOARD_COMPUTER)
    target_system: -1           # gcs 0 = any ground station; offboard 1
    target_component: -1        # gcs 0 = any; offboard 1 (the autopilot)
    heartbeat_rate_hz: 1.0
    telemetry_rate_hz: 10.0     # gcs: ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, SYS_STATUS
    setpoint_rate_hz: 20.0      # offboard: SET_ATTITUDE_TARGET (>= 10 Hz; PX4 leaves OFFBOARD below 2 Hz)
    home_latitude_deg: 47.397742   # map origin (PX4 SITL's default home, Zurich)
    home_longitude_deg: 8.545594
    home_altitude_m: 488.0         # m AMSL
    max_thrust_n: 15.0          # N = 100 % throttle / thrust 1.0 (the fixed-wing model's upper thrust bound)
    link_timeout_s: 3.0         # no peer HEARTBEAT for this long -> link down
    cmd_timeout_s: 0.5          # offboard: uav/cmd older than this -> setpoints stop (autopilot failsafe)
    odom_timeout_s: 1.0         # gcs: uav/odom older than this -> STANDBY, disarmed, no telemetry
    command_timeout_s: 3.0      # offboard: COMMAND_ACK deadline for mavlink/arm and mavlink/set_offboard
    cmd_loss_timeout_s: 1.0     # offboard: uav/cmd lost this long -> the loss action (PX4's COM_OF_LOSS_T is 1.0 s)
    cmd_loss_action: hold       # hold: MAV_CMD_DO_REPOSITION at the last position (hold there) | none: log only
    cmd_loss_loiter_radius_m: 0.0  # the hold's loiter radius, m (0 = the autopilot's default)
    resume_offboard: true       # commands back -> request OFFBOARD again (only if the loss action took the vehicle)
    signing_key_file: ""        # MAVLink 2 signing off; else the key file's absolute path (64 hex digits, chmod 600)
    signing_link_id: 1          # our link id in each signature, 0..255 (docs/mavlink.md, "Message signing")
