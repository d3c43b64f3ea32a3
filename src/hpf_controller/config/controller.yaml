# controller_node parameters (every one declared by the node, with its default). Floats keep a decimal point:
# rclpy rejects an integer for a double parameter.
controller_node:
  ros__parameters:
    model: fixed_wing  # fixed_wing (eq. 5) | spherical (eq. 22)
    rate_hz: 50.0  # command rate, Hz (node time) [1.0, 1000.0]
    cruise_speed_mps: 15.0  # ground speed along the guidance, m/s [0.1, 100.0]
    target_altitude_m: 50.0  # altitude to climb to and hold, m [-10000.0, 100000.0]
    hold_altitude: true  # add the altitude-hold rate (False: level flight demand only)
    altitude_gain_per_s: 0.3  # k_h of the altitude hold, 1/s [0.0001, 100.0]
    max_climb_rate_mps: 2.5  # largest climb/sink demand, m/s [0.01, 100.0]
    gain_lambda: [0.0]  # diagonal K_lambda (3 values; [0] = the model's defaults)
    gain_u: [0.0]  # diagonal K_u (one per control; [0] = defaults)
    rate_limit: [0.0]  # K of eq. 17 per control, units/s ([0] = defaults)
    law: stabilised  # stabilised | paper (eq. 15 exactly)
    wind_compensation: true  # aim the air velocity through the wind triangle (False: the paper's law)
    min_air_speed_mps: 0.0  # air demand floor with wind compensation, m/s (0 = from the model) [0.0, 100.0]
    max_air_speed_mps: 0.0  # air demand ceiling with wind compensation, m/s (0 = 1.5 cruise) [0.0, 200.0]
    timeout_s: 0.5  # odometry older than this (or guidance lost) -> loiter, s [0.01, 60.0]
    planner_timeout_s: 0.75  # hpf/heartbeat older than this (steady time) -> failsafe loiter, s (0 = publisher count only) [0.0, 60.0]
    heartbeat_period_s: 0.1  # uav/controller_heartbeat period, s of steady time [0.01, 10.0]
    failsafe_margin_m: 30.0  # the failsafe loiter's circle keeps this from obstacles and the map edge, m [0.0, 10000.0]
    guidance_max_age_s: 0.0  # also loiter when the last guidance message is older, s (0 = off) [0.0, 1000000.0]
    loiter_bank_rad: 0.35  # loiter bank (positive = right turn), rad [-1.5, 1.5]
    loiter_airspeed_mps: 15.0  # loiter airspeed, m/s [0.1, 100.0]
    hold_for_window: true  # orbit until a guidance stamped in the future (a planned wait) becomes active
    hold_radius_m: 80.0  # radius of the hold orbit, m [5.0, 100000.0]
    hold_clockwise: false  # hold orbit direction (False: counter-clockwise)
    max_hold_s: 600.0  # a guidance stamped further ahead than this is tracked at once (clock mismatch), s [0.0, 10000000.0]
    frame_id: map  # world frame
    use_sim_time: true  # follow the simulator's /clock
