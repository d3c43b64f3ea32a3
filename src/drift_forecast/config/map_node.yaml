# map_node parameters: a nav2 map_server-compatible publisher of nav_msgs/OccupancyGrid on `map`
# (reliable, transient local, depth 1). The launch file fills yaml_filename with the installed demo map;
# set an absolute path here when using the file on its own.
map_node:
  ros__parameters:
    yaml_filename: ""     # nav2 map YAML: image, resolution, origin [x, y, 0], negate, occupied_thresh, free_thresh, mode
    frame_id: map
    topic_name: map       # read only
    terrain_filename: ""  # 3-D terrain (height map YAML or voxel .npz) published on map_3d as voxels ("" = none)
    terrain_topic_name: map_3d  # read only
