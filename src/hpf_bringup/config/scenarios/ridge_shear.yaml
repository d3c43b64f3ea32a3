# Issue 22, the first 3-D mission: a fixed-wing crosses a north-south ridge (180 m, with an 80 m col) in a westerly
# whose speed grows with the height above the terrain (power law, alpha 0.3: 3 m/s at 10 m, 7 m/s at 160 m), so
# that the high route is the faster one (the paper utility's field climbs into it only weakly: docs/three_d.md;
# wind file: scripts/make_ridge_shear_wind.py). map_node publishes the terrain's voxels on map_3d, planner_node plans in
# 3-D (dimensions 3) for the controller's climb limit (max_flight_path_angle_rad: the vertical conductance on the
# terrain's slope envelope, docs/three_d.md) and publishes the 3-D guidance (gx, gy, gz), the controller follows it
# climb-limited (15 degrees, 2.5 m/s) and the simulator flies over the terrain (a ground voxel is a `ground` crash).
# Workspace: 960 m square of 20 m columns, 12 layers of 20 m up to 240 m; wind in m/s, the velocity of the air mass
# (the direction it moves TOWARD), ENU. Vehicle: small fixed-wing, 15 m/s airspeed. In the deterministic lockstep
# (the same flight every run; --no-lockstep flies it free-running at the simulator's real_time_factor).
/**:
  ros__parameters:
    use_sim_time: true
hpf_mission:
  ros__parameters:
    description: "Issue 22: a fixed-wing climbs over a ridge into a sheared westerly, planned and flown in 3-D (map_3d, 3-D guidance, terrain crashes)."
    goal: [860.0, 480.0, 130.0]
    time_limit_s: 200.0
    target_radius_m: 25.0
map_node:
  ros__parameters:
    terrain_filename: "$(find-pkg-share drift_forecast)/config/maps/terrain/ridge.yaml"
forecast_node:
  ros__parameters:
    source: ["$(find-pkg-share drift_forecast)/config/maps/terrain/ridge_shear_wind.npz"]
    template_times_s: [0.0]
    mode: latched
planner_node:
  ros__parameters:
    dimensions: 3
    utility: paper
    cruise_airspeed_mps: 15.0
    target_radius_m: 25.0
    # the controller's climb limit in the plan (docs/three_d.md, "Climb and descent limits")
    max_flight_path_angle_rad: 0.26
controller_node:
  ros__parameters:
    cruise_speed_mps: 15.0
    wind_compensation: true
    max_flight_path_angle_rad: 0.26
    max_climb_rate_mps: 2.5
    # sim-time timeout: 0.5 s of wall time at the simulator's real_time_factor of 2
    timeout_s: 1.0
    # keep 1.5x the 8 m/s stall speed when the wind triangle asks for less airspeed
    min_air_speed_mps: 12.0
simulator_node:
  ros__parameters:
    start_x_m: 100.0
    start_y_m: 480.0
    start_z_m: 70.0
    start_heading_rad: 0.0
    real_time_factor: 2.0
    max_command_lag_s: 0.1
