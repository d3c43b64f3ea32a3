# The paper's figure 11: the same vortex turning clockwise; the path goes round the north-west side.
# Workspace: 1 km square (5 m cells), wind in m/s, the velocity of the air mass
# (the direction it moves TOWARD), ENU. Vehicle: small fixed-wing, 15 m/s airspeed.
/**:
  ros__parameters:
    use_sim_time: true
hpf_mission:
  ros__parameters:
    description: "The paper's figure 11: the same vortex turning clockwise; the path goes round the north-west side."
    goal: [900.0, 900.0]
    time_limit_s: 400.0
    target_radius_m: 25.0
map_node:
  ros__parameters:
    yaml_filename: "$(find-pkg-share drift_forecast)/config/maps/demo.yaml"
forecast_node:
  ros__parameters:
    source: ["vortex:direction=cw,strength=7"]
    template_times_s: [0.0]
    mode: latched
    grid_from_map: true
planner_node:
  ros__parameters:
    utility: paper
    drift_weight: 1.0
    breakaway_mode: time-aware
    cruise_airspeed_mps: 15.0
    target_radius_m: 25.0
    # clearance margin: the fixed-wing's still-air turn radius (15 m/s, 0.7 rad bank: 27 m) and a cell
    inflation_radius_m: 30.0
controller_node:
  ros__parameters:
    cruise_speed_mps: 15.0
    target_altitude_m: 100.0
    wind_compensation: true
    # sim-time timeout: 0.5 s of wall time at the simulator's real_time_factor of 3
    timeout_s: 1.5
    # keep 1.5x the 8 m/s stall speed when the wind triangle asks for less airspeed
    min_air_speed_mps: 12.0
simulator_node:
  ros__parameters:
    start_x_m: 100.0
    start_y_m: 100.0
    start_z_m: 100.0
    start_heading_rad: 0.785
    real_time_factor: 3.0
    # lockstep: at most 0.1 s (5 controller periods) past the last command; a starved controller slows the
    # simulation down instead of the vehicle flying on stale controls
    max_command_lag_s: 0.1
