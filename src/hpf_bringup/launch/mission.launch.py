"""Launch an hpf-nav mission on a ROS 2 Jazzy install.

Equivalent to ``hpf-mission --processes``: the same five nodes (plus the MAVLink bridge
with ``mavlink:=true``), each with the scenario's parameter file, on sim time, and the
mission supervisor (``hpf-mission --attach``) that sends the goal, records the bag and
writes the summary and figures.

    ros2 launch hpf_bringup mission.launch.py scenario:=ccw_vortex
    ros2 launch hpf_bringup mission.launch.py scenario:=/path/to/my_scenario.yaml out:=/tmp/run
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterFile

#: (package, executable) of every node, in start order: the same list as hpf_bringup.scenario.NODES.
NODES = (
    ("drift_forecast", "map_node"),
    ("drift_forecast", "forecast_node"),
    ("hpf_planner", "planner_node"),
    ("hpf_controller", "controller_node"),
    ("hpf_controller", "simulator_node"),
)


def _scenario_file(context):
    name = LaunchConfiguration("scenario").perform(context)
    if name.endswith((".yaml", ".yml")) or os.sep in name:
        return name
    return os.path.join(get_package_share_directory("hpf_bringup"), "config", "scenarios", name + ".yaml")


def _nodes(context):
    params = ParameterFile(_scenario_file(context), allow_substs=True)
    actions = [
        Node(package=pkg, executable=exe, name=exe, parameters=[params], output="screen", emulate_tty=True)
        for pkg, exe in NODES
    ]
    actions.append(
        Node(package="hpf_controller", executable="mavlink_bridge_node", name="mavlink_bridge_node",
             parameters=[params, {"mode": "gcs"}], output="screen",
             condition=IfCondition(LaunchConfiguration("mavlink")))
    )
    actions.append(
        ExecuteProcess(
            cmd=["hpf-mission", "--attach", "--scenario", _scenario_file(context),
                 "--out", LaunchConfiguration("out").perform(context)],
            output="screen",
        )
    )
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value="ccw_vortex", description="built-in name or a YAML file"),
        DeclareLaunchArgument("out", default_value="out", description="output folder of the supervisor"),
        DeclareLaunchArgument("mavlink", default_value="false", description="also run the MAVLink bridge (gcs)"),
        OpaqueFunction(function=_nodes),
    ])
