#!/usr/bin/env bash
# Source ROS and the hpf-nav workspace, then run the given command (a node or hpf-mission).
set -e
# shellcheck disable=SC1091
source /opt/ros/jazzy/setup.bash
# shellcheck disable=SC1091
source /opt/hpf-nav/ros2_ws/install/setup.bash
exec "$@"
