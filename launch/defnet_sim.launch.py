"""The DeFNet graph on the simulated cell, for full ROS 2 installs (the launch system is not on PyPI;
here, ``python -m defnet_ros.bringup`` starts the same nodes with the same parameters).

    ros2 launch defnet_ros defnet_sim.launch.py [model_dir:=/path/to/model] [grid:=9]

Every node reads share/defnet_ros/config/nodes.yaml; all but sim_cloth (which publishes /clock)
run on simulated time.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    params = os.path.join(get_package_share_directory("defnet_ros"), "config", "nodes.yaml")
    model_dir = ParameterValue(LaunchConfiguration("model_dir"), value_type=str)
    grid = ParameterValue(LaunchConfiguration("grid"), value_type=int)
    sim_time = {"use_sim_time": True}

    def node(name, *overrides):
        return Node(package="defnet_ros", executable=name, name=name, output="screen",
                    parameters=[params, *overrides])

    return LaunchDescription([
        DeclareLaunchArgument("model_dir", default_value="",
                              description="model folder for fpm_planner and fam_proposer ('': models/default)"),
        DeclareLaunchArgument("grid", default_value="0", description="towel vertices per side (0: sim.yaml's)"),
        node("sim_cloth", {"grid": grid}),
        node("kinect_ingest", sim_time),
        node("fpm_planner", sim_time, {"model_dir": model_dir}),
        node("fam_proposer", sim_time, {"model_dir": model_dir}),
        node("ur5_driver", sim_time),
        node("iim_coordinator", sim_time),
    ])
