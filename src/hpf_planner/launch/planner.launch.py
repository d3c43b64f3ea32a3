"""Launch the planner node alone with its parameter file (ROS 2 Jazzy install).

    ros2 launch hpf_planner planner.launch.py
    ros2 launch hpf_planner planner.launch.py params:=/path/to/planner.yaml use_sim_time:=true
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default = os.path.join(get_package_share_directory("hpf_planner"), "config", "planner.yaml")
    return LaunchDescription(
        [
            DeclareLaunchArgument("params", default_value=default, description="planner_node parameter YAML"),
            DeclareLaunchArgument("use_sim_time", default_value="false", description="follow /clock"),
            Node(
                package="hpf_planner",
                executable="planner_node",
                name="planner_node",
                parameters=[LaunchConfiguration("params"), {"use_sim_time": LaunchConfiguration("use_sim_time")}],
                output="screen",
                emulate_tty=True,
            ),
        ]
    )
