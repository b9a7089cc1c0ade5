"""Both DADT nodes with the shipped parameter files, optionally a bag and RViz.

    ros2 launch dadt_ros dadt.launch.py [namespace:=/robot1] [use_sim_time:=true]
        [bag:=drive.mcap] [rviz:=true]

A bag is played with ``ros2 bag play --clock`` where rosbag2 is installed, else with
``dadt replay --clock`` (``ros2 run dadt_ros replay``); its /points and /labels go to the nodes'
namespace. Give ``use_sim_time:=true`` with a bag so the nodes follow its /clock.

The launch API is imported inside :func:`generate_launch_description` only, so the names below
can be checked on machines without ROS 2 launch (test/test_launch.py).
"""

from __future__ import annotations

import importlib.util
import shutil

PACKAGE = "dadt_ros"
#: executable -> its parameter file under the package share's config/
NODES = {"inference_node": "inference_node.yaml", "adaptation_node": "adaptation_node.yaml"}
#: name -> (default, description)
ARGUMENTS = {
    "namespace": ("", "namespace of both nodes and of the bag's topics (e.g. /robot1)"),
    "use_sim_time": ("false", "nodes follow /clock (true when playing a bag)"),
    "bag": ("", "bag to play (X.mcap, X.db3 or a rosbag2 directory); empty: none"),
    "rviz": ("false", "start RViz with rviz/dadt.rviz"),
}
REPLAY_EXECUTABLE = "replay"  # the dadt_ros console script, when rosbag2 is missing
BAG_TOPICS = ("/points", "/labels")  # published under the namespace
RVIZ_CONFIG = "dadt.rviz"


def rosbag2_available() -> bool:
    """Whether ``ros2 bag`` can play here (the ros2 CLI with its rosbag2 verb)."""
    return shutil.which("ros2") is not None and importlib.util.find_spec("ros2bag") is not None


def remap_arguments(namespace) -> list:
    """``--remap /points:=<namespace>/points ...``: bag topics into the nodes' namespace."""
    args: list = []
    for topic in BAG_TOPICS:
        args += ["--remap", [f"{topic}:=", namespace, topic]]
    return args


def generate_launch_description():
    from launch.actions import DeclareLaunchArgument, ExecuteProcess
    from launch.conditions import IfCondition, LaunchConfigurationNotEquals
    from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
    from launch_ros.actions import Node
    from launch_ros.substitutions import FindPackageShare

    from launch import LaunchDescription

    share = FindPackageShare(PACKAGE)
    namespace = LaunchConfiguration("namespace")
    use_sim_time = LaunchConfiguration("use_sim_time")
    bag = LaunchConfiguration("bag")
    actions: list = [
        DeclareLaunchArgument(name, default_value=default, description=description)
        for name, (default, description) in ARGUMENTS.items()
    ]
    for executable, params in NODES.items():
        actions.append(
            Node(
                package=PACKAGE,
                executable=executable,
                namespace=namespace,
                parameters=[
                    PathJoinSubstitution([share, "config", params]),
                    {"use_sim_time": use_sim_time},
                ],
                output="screen",
            )
        )
    has_bag = LaunchConfigurationNotEquals("bag", "")
    if rosbag2_available():
        actions.append(
            ExecuteProcess(
                cmd=["ros2", "bag", "play", "--clock", bag, *remap_arguments(namespace)],
                condition=has_bag,
                output="screen",
            )
        )
    else:
        actions.append(
            Node(
                package=PACKAGE,
                executable=REPLAY_EXECUTABLE,
                arguments=[bag, "--clock", *remap_arguments(namespace)],
                condition=has_bag,
                output="screen",
            )
        )
    actions.append(
        Node(
            package="rviz2",
            executable="rviz2",
            arguments=["-d", PathJoinSubstitution([share, "rviz", RVIZ_CONFIG])],
            parameters=[{"use_sim_time": use_sim_time}],
            condition=IfCondition(LaunchConfiguration("rviz")),
        )
    )
    return LaunchDescription(actions)
