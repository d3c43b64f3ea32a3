# simulator_node parameters (every one declared by the node, with its default). Floats keep a decimal point:
# rclpy rejects an integer for a double parameter.
simulator_node:
  ros__parameters:
    model: fixed_wing  # fixed_wing (eq. 5) | spherical (eq. 22)
    start_x_m: 0.0  # start x, m (ENU, map)
    start_y_m: 0.0  # start y, m
    start_z_m: 50.0  # start altitude, m
    start_heading_rad: 0.0  # start heading, rad (ENU, from +x counter-clockwise) [-7.0, 7.0]
    initial_airspeed_mps: 15.0  # start airspeed (level trim), m/s [0.1, 100.0]
    mass_kg: 2.5  # M, kg [0.01, 1000.0]
    wing_area_m2: 0.55  # S, m^2 [0.001, 100.0]
    cl0: 0.1  # C_L0 [-1.0, 2.0]
    cl_alpha_per_rad: 5.0  # C_La, 1/rad [0.1, 20.0]
    cd0: 0.03  # C_D0 [0.0, 1.0]
    induced_drag_k: 0.05  # k in C_D = C_D0 + k C_L^2 [0.0, 1.0]
    max_thrust_n: 15.0  # T+, N [0.01, 10000.0]
    alpha_min_rad: -0.15  # eps-, rad [-1.0, 0.0]
    alpha_max_rad: 0.25  # eps+, rad [0.0, 1.0]
    max_bank_rad: 0.7  # |sigma| bound, rad [0.01, 1.5]
    stall_speed_mps: 8.0  # stall below this airspeed, m/s [0.1, 100.0]
    dt_s: 0.01  # RK4 step, s [0.0001, 0.01]
    odom_period_s: 0.02  # uav/odom period in sim time, s (50 Hz) [0.01, 1.0]
    real_time_factor: 1.0  # sim seconds per wall second (0 = as fast as possible) [0.0, 1000.0]
    command_timeout_s: 1.0  # vehicle-side failsafe (COM_OF_LOSS_T): no uav/cmd this long -> own loiter, s (0 = off) [0.0, 60.0]
    failsafe_margin_m: 30.0  # the failsafe loiter's circle keeps this from obstacles and the map edge, m [0.0, 10000.0]
    ground_altitude_m: 0.0  # ground height, m
    forecast_error_seed: 0  # seed of the forecast error [0, 2147483647]
    forecast_error_speed_scale: 0.0  # relative wind speed error (sigma) [0.0, 5.0]
    forecast_error_direction_rad: 0.0  # wind direction error (sigma), rad [0.0, 3.2]
    forecast_error_bias_mps: 0.0  # wind bias per axis (sigma), m/s [0.0, 100.0]
    forecast_error_gust_mps: 0.0  # rms of the gust field, m/s [0.0, 100.0]
    forecast_error_gust_wavelength_m: 200.0  # gust wavelength, m [1.0, 1000000.0]
    trajectory_max_points: 5000  # points kept in uav/trajectory [2, 1000000]
    frame_id: map  # world frame
    use_sim_time: true  # the simulator publishes /clock (it is the clock source)
