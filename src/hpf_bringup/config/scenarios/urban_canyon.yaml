# Issue 22, the second 3-D mission: a fixed-wing crosses sixteen flat-roofed blocks (60 m square, roofs 30-90 m,
# 40 m streets: terrain/urban.yaml) in a west-south-westerly channelled between them (wind file:
# scripts/make_urban_canyon_wind.py, a mass-consistent urban flow: 4.0-4.4 m/s along the east-west street canyons
# at 25-35 m, turned along the street; 1.5-1.7 m/s in the sheltered north-south streets and over the low roofs; 6 m/s
# toward 20 degrees north of east above 95 m). From the west end of the street canyon y = 300-340 m, 30 m up, to the
# north-east corner: the planner chooses between the canyon (the channelled tailwind along the path) and the roofs
# (the calm-air plan climbs over them to 65 m); it takes the canyon and turns north between the two 90 m towers
# (docs/three_d.md, "urban_canyon"). map_node publishes the voxels
# on map_3d, planner_node plans in 3-D with the launch pursuit of the path near the start and the controller's
# climb limit (the vertical conductance only: the slope envelope of the blocks would close the streets), the
# controller follows the 3-D guidance climb-limited (15 degrees, 2.5 m/s) and the simulator reports a building
# voxel as a crash.
# Workspace: 480 m square of 10 m columns, 12 layers of 10 m up to 120 m; wind in m/s, the velocity of the air
# mass (the direction it moves TOWARD), ENU. Vehicle: small fixed-wing, 15 m/s. In the deterministic lockstep (the
# same flight every run; --no-lockstep flies it free-running, paced by uav/cmd: max_command_lag_s).
/**:
  ros__parameters:
    use_sim_time: true
hpf_mission:
  ros__parameters:
    description: "Issue 22: a fixed-wing through a street canyon between blocks in a channelled wind, planned and flown in 3-D (map_3d, 3-D guidance, building crashes)."
    goal: [440.0, 420.0, 30.0]
    time_limit_s: 90.0
    target_radius_m: 25.0
map_node:
  ros__parameters:
    terrain_filename: "$(find-pkg-share drift_forecast)/config/maps/terrain/urban.yaml"
forecast_node:
  ros__parameters:
    source: ["$(find-pkg-share drift_forecast)/config/maps/terrain/urban_canyon_wind.npz"]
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
    climb_slope_envelope: false
controller_node:
  ros__parameters:
    cruise_speed_mps: 15.0
    wind_compensation: true
    max_flight_path_angle_rad: 0.26
    max_climb_rate_mps: 2.5
    # sim-time timeout: 0.5 s of wall time at the simulator's real_time_factor of 3
    timeout_s: 1.5
    # keep 1.5x the 8 m/s stall speed when the wind triangle asks for less airspeed
    min_air_speed_mps: 12.0
simulator_node:
  ros__parameters:
    start_x_m: 20.0
    start_y_m: 320.0
    start_z_m: 30.0
    start_heading_rad: 0.0
    real_time_factor: 3.0
    max_command_lag_s: 0.1
