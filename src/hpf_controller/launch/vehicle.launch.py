"""The simulated vehicle: simulator_node (clock source) + controller_node, on a ROS 2 Jazzy install.

    ros2 launch hpf_controller vehicle.launch.py
    ros2 launch hpf_controller vehicle.launch.py use_sim_time:=false real_time_factor:=1.0
    ros2 launch hpf_controller vehicle.launch.py start_x_m:=150.0 start_y_m:=150.0 start_heading_rad:=0.8

Parameters come from config/simulator.yaml and config/controller.yaml; the arguments override them.
With use_sim_time (default) the simulator publishes /clock and the controller follows it.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

_SIM_ARGS = ("start_x_m", "start_y_m", "start_z_m", "start_heading_rad", "real_time_factor")


def _nodes(context):
    share = get_package_share_directory("hpf_controller")
    use_sim_time = LaunchConfiguration("use_sim_time").perform(context).lower() == "true"
    sim_overrides = {"use_sim_time": use_sim_time}
    for name in _SIM_ARGS:
        value = LaunchConfiguration(name).perform(context)
        if value:
            sim_overrides[name] = float(value)
    model = LaunchConfiguration("model").perform(context)
    if model:
        sim_overrides["model"] = model
    ctl_overrides = {"use_sim_time": use_sim_time, **({"model": model} if model else {})}
    return [
        Node(package="hpf_controller", executable="simulator_node", name="simulator_node", output="screen",
             parameters=[os.path.join(share, "config", "simulator.yaml"), sim_overrides]),
        Node(package="hpf_controller", executable="controller_node", name="controller_node", output="screen",
             parameters=[os.path.join(share, "config", "controller.yaml"), ctl_overrides]),
    ]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("use_sim_time", default_value="true", description="simulator publishes /clock"),
        DeclareLaunchArgument("model", default_value="", description="fixed_wing | spherical (default: YAML)"),
        *[DeclareLaunchArgument(n, default_value="", description=f"simulator {n} (default: YAML)") for n in _SIM_ARGS],
        OpaqueFunction(function=_nodes),
    ])
