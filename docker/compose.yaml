# One service per node on one DDS domain: how hpf-nav spreads over several machines.
# Every container runs the same image; Fast DDS discovers peers on the host network.
# Put services on other hosts by running this file there with the same ROS_DOMAIN_ID.
x-node: &node
  image: hpf-nav:jazzy
  build:
    context: ..
    dockerfile: docker/Dockerfile
  network_mode: host
  ipc: host
  environment:
    ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
    SCENARIO: "${SCENARIO:-ccw_vortex}"

services:
  map:
    <<: *node
    command: ["bash", "-c", "exec ros2 run drift_forecast map_node --ros-args --params-file \"$$(ros2 pkg prefix hpf_bringup)/share/hpf_bringup/config/scenarios/$$SCENARIO.yaml\""]
  forecast:
    <<: *node
    command: ["bash", "-c", "exec ros2 run drift_forecast forecast_node --ros-args --params-file \"$$(ros2 pkg prefix hpf_bringup)/share/hpf_bringup/config/scenarios/$$SCENARIO.yaml\""]
  planner:
    <<: *node
    command: ["bash", "-c", "exec ros2 run hpf_planner planner_node --ros-args --params-file \"$$(ros2 pkg prefix hpf_bringup)/share/hpf_bringup/config/scenarios/$$SCENARIO.yaml\""]
  controller:
    <<: *node
    command: ["bash", "-c", "exec ros2 run hpf_controller controller_node --ros-args --params-file \"$$(ros2 pkg prefix hpf_bringup)/share/hpf_bringup/config/scenarios/$$SCENARIO.yaml\""]
  simulator:
    <<: *node
    command: ["bash", "-c", "exec ros2 run hpf_controller simulator_node --ros-args --params-file \"$$(ros2 pkg prefix hpf_bringup)/share/hpf_bringup/config/scenarios/$$SCENARIO.yaml\""]
  mavlink:
    <<: *node
    profiles: ["mavlink"]
    # MAVLink 2 signing (docs/mavlink.md): mount the key file (mode 0600) and set MAVLINK_SIGNING_KEY_FILE to its
    # path in the container, e.g. volumes: ["./mavlink.key:/run/secrets/mavlink.key:ro"]
    environment:  # the anchor's, plus the key (a service's mapping replaces a merged one)
      ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
      SCENARIO: "${SCENARIO:-ccw_vortex}"
      MAVLINK_SIGNING_KEY_FILE: "${MAVLINK_SIGNING_KEY_FILE:-}"
    command: ["bash", "-c", "exec ros2 run hpf_controller mavlink_bridge_node --ros-args --params-file \"$$(ros2 pkg prefix hpf_bringup)/share/hpf_bringup/config/scenarios/$$SCENARIO.yaml\" -p mode:=gcs $${MAVLINK_SIGNING_KEY_FILE:+-p signing_key_file:=$$MAVLINK_SIGNING_KEY_FILE}"]
  mission:
    <<: *node
    # the supervisor only: sends the goal, records the bag, writes summary and figures
    command: ["bash", "-c", "exec hpf-mission --attach --scenario \"$$SCENARIO\" --out /tmp/hpf-out"]
    volumes:
      - ./out:/tmp/hpf-out
