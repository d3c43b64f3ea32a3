"""Map and forecast publishers on a ROS 2 Jazzy install.

    ros2 launch drift_forecast forecast.launch.py
    ros2 launch drift_forecast forecast.launch.py map:=/path/map.yaml params:=/path/forecast_node.yaml
    ros2 launch drift_forecast forecast.launch.py source:="['bag:/path/to/bag']" mode:=live

The arguments ``source`` and ``mode`` override the parameter file when given.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    share = get_package_share_directory("drift_forecast")
    params = LaunchConfiguration("params").perform(context) or os.path.join(share, "config", "forecast_node.yaml")
    overrides = {}
    source = LaunchConfiguration("source").perform(context)
    if source:
        import yaml

        overrides["source"] = [str(s) for s in yaml.safe_load(source)] if source.startswith("[") else [source]
        overrides["template_times_s"] = [float(t) for t in yaml.safe_load(
            LaunchConfiguration("template_times_s").perform(context) or "[]")]
    mode = LaunchConfiguration("mode").perform(context)
    if mode:
        overrides["mode"] = mode
    use_sim_time = LaunchConfiguration("use_sim_time").perform(context).lower() == "true"
    return [
        Node(package="drift_forecast", executable="map_node", name="map_node", output="screen",
             parameters=[os.path.join(share, "config", "map_node.yaml"),
                         {"yaml_filename": LaunchConfiguration("map").perform(context), "use_sim_time": use_sim_time}]),
        Node(package="drift_forecast", executable="forecast_node", name="forecast_node", output="screen",
             parameters=[params, overrides, {"use_sim_time": use_sim_time}]),
    ]


def generate_launch_description():
    demo_map = os.path.join(get_package_share_directory("drift_forecast"), "config", "maps", "demo.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("map", default_value=demo_map, description="nav2 map YAML"),
        DeclareLaunchArgument("params", default_value="", description="forecast_node parameter file"),
        DeclareLaunchArgument("source", default_value="", description="override: SPEC, [SPEC, ...] or bag:PATH"),
        DeclareLaunchArgument("template_times_s", default_value="", description="override: [T1, T2, ...] s"),
        DeclareLaunchArgument("mode", default_value="", description="override: latched | live"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="follow /clock"),
        OpaqueFunction(function=_nodes),
    ])
