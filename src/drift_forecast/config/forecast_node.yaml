# forecast_node parameters (ros2 run drift_forecast forecast_node --ros-args --params-file forecast_node.yaml).
# Drift vector = velocity of the air (or water) mass, the direction it moves TOWARD, m/s, ENU.
forecast_node:
  ros__parameters:
    # one SPEC per template (vortex:direction=ccw,strength=6 | double-gyre | uniform:u=3,v=0 | random:seed=7 | none),
    # or one .npz/.nc file holding a sequence, or bag:PATH (a rosbag2 bag from drift-bag record or ros2 bag record)
    source: ["vortex:direction=ccw,strength=6", "uniform:u=3.0,v=0.0"]
    template_times_s: [0.0, 120.0]    # s; one per template (files and bags carry their own times)
    time_reference: relative          # relative: T_i counts from the node's start | absolute: stamps = T_i
    frame_id: map
    mode: latched                     # latched: all templates at once (late joiners get all) | live: each at T_i
    # scenario grid (scenarios only; files and bags keep their own grid)
    grid_from_map: false              # true: take the grid from the map topic instead
    grid_origin_m: [0.0, 0.0]         # m, lower-left corner
    grid_resolution_m: 10.0           # m
    grid_size_m: [1000.0, 1000.0]     # m, width and height
    # bag replay in live mode: 1.0 = original relative timing, 0.0 = as fast as possible
    bag_rate: 1.0
    bag_topic: ""                     # "" = drift/templates (with or without a leading slash) or the only cloud topic
    # NetCDF reading (for .nc sources): level=850, lat0=47.0, lon0=8.0, fill_value=0, variables=u/v, absolute_time=false
    netcdf_options: ["level=925"]
