"""Both DADT nodes with the shipped parameter files, optionally a bag and RViz.

    ros2 launch dadt_ros dadt.launch.py [namespace:=/robot1] [use_sim_time:=true]
        [bag:=drive.mcap] [rviz:=true] [input_topic:=/lidar/front/points]
        [params_file:=mine.yaml] [checkpoint:=tuned.pt] [log_level:=debug] [target_frame:=odom]

A bag is played with ``ros2 bag play BAG --clock --remap /points:=... /labels:=...`` where
rosbag2 is installed, else with ``dadt replay`` (``ros2 run dadt_ros replay``) and the same
arguments; its /points go to the nodes' input topic and /labels into their namespace. Give
``use_sim_time:=true`` with a bag so the nodes follow its /clock.

Everything the launch does is decided by :func:`launch_plan` from the argument values as
strings (plain Python, checked by test/test_launch.py on machines without ROS 2 launch); the
launch API is imported inside :func:`generate_launch_description` only, where an
``OpaqueFunction`` turns the plan into actions. RViz gets a copy of ``rviz/dadt.rviz`` whose
topics are the namespace's and whose fixed frame is the detections' (``target_frame``).
"""

# No ``from __future__ import annotations``: launch loads this file as a module it does not
# register in sys.modules, where dataclasses cannot resolve string annotations.
import importlib.util
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

PACKAGE = "dadt_ros"
#: executable -> its parameter file under the package share's config/
NODES = {"inference_node": "inference_node.yaml", "adaptation_node": "adaptation_node.yaml"}
#: name -> (default, description)
ARGUMENTS = {
    "namespace": ("", "namespace of both nodes and of the bag's topics (e.g. /robot1)"),
    "use_sim_time": ("false", "nodes follow /clock (true when playing a bag)"),
    "bag": ("", "bag to play (X.mcap, X.db3 or a rosbag2 directory); empty: none"),
    "rviz": ("false", "start RViz with rviz/dadt.rviz, its topics in the namespace"),
    "input_topic": (
        "points",
        "cloud topic both nodes read (relative: in the namespace); a bag's /points go there",
    ),
    "params_file": ("", "parameter file read after the shipped ones (its values win); empty: none"),
    "checkpoint": ("", "checkpoint both nodes start from; empty: the parameter files' choice"),
    "log_level": ("info", "log level of both nodes: debug, info, warn, error or fatal"),
    "target_frame": (
        "",
        "the inference node's target_frame and RViz's fixed frame; empty: the parameter "
        "files' (else the clouds' own frame)",
    ),
}
REPLAY_EXECUTABLE = "replay"  # the dadt_ros console script, when rosbag2 is missing
BAG_TOPICS = ("/points", "/labels")  # the topics of the bags made here (dadt bag ...)
NODE_TOPICS = {"/points": "points", "/labels": "labels"}  # bag topic -> the nodes' name
MARKERS_TOPIC = "markers"  # the inference node's (relative)
RVIZ_CONFIG = "dadt.rviz"
DEFAULT_FIXED_FRAME = "velodyne"  # the clouds' frame in the bags made here
LOG_LEVELS = ("debug", "info", "warn", "error", "fatal")
TRUE, FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


class LaunchArgumentError(ValueError):
    """An argument value the launch cannot use."""


@dataclass
class NodeSpec:
    """One ``launch_ros`` Node."""

    executable: str
    package: str = PACKAGE
    namespace: str = ""
    parameters: list[Any] = field(default_factory=list)
    arguments: list[str] = field(default_factory=list)
    remappings: list[tuple[str, str]] = field(default_factory=list)


@dataclass
class LaunchPlan:
    """What the launch starts: nodes, a ``ros2 bag play`` command, an RViz config's text."""

    nodes: list[NodeSpec]
    bag_command: list[str] | None = None
    rviz_config: str | None = None


def rosbag2_available() -> bool:
    """Whether ``ros2 bag`` can play here (the ros2 CLI with its rosbag2 verb)."""
    return shutil.which("ros2") is not None and importlib.util.find_spec("ros2bag") is not None


def flag(values: dict[str, str], name: str) -> bool:
    """A true/false argument (launch passes every value as a string)."""
    text = values[name].strip().lower()
    if text not in TRUE + FALSE:
        raise LaunchArgumentError(f"{name}:={values[name]!r}: expected true or false")
    return text in TRUE


def resolve_name(name: str, namespace: str) -> str:
    """The absolute topic name a relative ``name`` gets in ``namespace`` (an absolute one stays)."""
    if name.startswith("/"):
        return "/" + name.strip("/")
    parts = [p for p in (namespace.strip("/"), name.strip("/")) if p]
    return "/" + "/".join(parts)


def node_topic(values: dict[str, str], bag_topic: str) -> str:
    """The absolute name the nodes read ``bag_topic``'s data on."""
    name = values["input_topic"] if bag_topic == "/points" else NODE_TOPICS[bag_topic]
    return resolve_name(name, values["namespace"])


def bag_remaps(values: dict[str, str]) -> list[str]:
    """``/points:=<input topic> /labels:=<namespace>/labels``: the bag onto the nodes' topics."""
    return [f"{topic}:={node_topic(values, topic)}" for topic in BAG_TOPICS]


def bag_arguments(values: dict[str, str]) -> list[str]:
    """The arguments after ``ros2 bag play`` (and of ``dadt replay``): the bag first, because
    ``--clock`` takes an optional rate; one ``--remap`` with every rule, because a second
    ``--remap`` would replace the first."""
    return [values["bag"], "--clock", "--remap", *bag_remaps(values)]


def parameter_files(values: dict[str, str], share: str, config: str) -> list[str]:
    """The shipped parameter file of a node, then ``params_file`` (read later: its values win)."""
    files = [str(Path(share) / "config" / config)]
    if values["params_file"]:
        files.append(str(Path(values["params_file"]).expanduser()))
    return files


def file_parameter(paths: list[str], node_name: str, name: str) -> Any:
    """The value ``paths`` (later wins) give parameter ``name`` of ``node_name``, else None."""
    found = None
    for path in paths:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
        for key in ("/**", node_name, f"/{node_name}"):
            params = (data.get(key) or {}).get("ros__parameters") or {}
            if name in params:
                found = params[name]
    return found


def rviz_config(template: str, values: dict[str, str], fixed_frame: str) -> str:
    """``template`` (rviz/dadt.rviz) with the cloud and marker topics in the namespace and
    ``fixed_frame`` as the fixed frame."""
    config = yaml.safe_load(template)
    manager = config["Visualization Manager"]
    topics = {
        "rviz_default_plugins/PointCloud2": node_topic(values, "/points"),
        "rviz_default_plugins/MarkerArray": resolve_name(MARKERS_TOPIC, values["namespace"]),
    }
    for display in manager["Displays"]:
        if display["Class"] in topics:
            display["Topic"]["Value"] = topics[display["Class"]]
    manager["Global Options"]["Fixed Frame"] = fixed_frame
    header = f"# Made by dadt.launch.py from {RVIZ_CONFIG} for namespace {values['namespace']!r}\n"
    return header + yaml.safe_dump(config, sort_keys=False)


def launch_plan(
    values: dict[str, str], share: str, *, rosbag2: bool, rviz_template: str | None = None
) -> LaunchPlan:
    """What to start for argument ``values`` (every name of :data:`ARGUMENTS`, as strings),
    with the package's files under ``share``. ``rosbag2``: play with ``ros2 bag``, else with
    the replay script."""
    values = {**{name: default for name, (default, _) in ARGUMENTS.items()}, **values}
    use_sim_time = flag(values, "use_sim_time")
    level = values["log_level"].strip().lower()
    if level not in LOG_LEVELS:
        raise LaunchArgumentError(f"log_level:={values['log_level']!r}: one of {LOG_LEVELS}")
    overrides: dict[str, Any] = {"use_sim_time": use_sim_time}
    if values["checkpoint"]:
        overrides["checkpoint"] = str(Path(values["checkpoint"]).expanduser())
    remappings = []
    if values["input_topic"] != NODE_TOPICS["/points"]:
        remappings.append((NODE_TOPICS["/points"], values["input_topic"]))
    nodes = []
    for executable, config in NODES.items():
        own = dict(overrides)
        if executable == "inference_node" and values["target_frame"]:
            own["target_frame"] = values["target_frame"]
        nodes.append(
            NodeSpec(
                executable,
                namespace=values["namespace"],
                parameters=[*parameter_files(values, share, config), own],
                arguments=["--ros-args", "--log-level", level],
                remappings=list(remappings),
            )
        )
    plan = LaunchPlan(nodes)
    if values["bag"]:
        if rosbag2:
            plan.bag_command = ["ros2", "bag", "play", *bag_arguments(values)]
        else:
            nodes.append(NodeSpec(REPLAY_EXECUTABLE, arguments=bag_arguments(values)))
    if flag(values, "rviz"):
        template = rviz_template
        if template is None:
            template = (Path(share) / "rviz" / RVIZ_CONFIG).read_text(encoding="utf-8")
        frame = values["target_frame"] or file_parameter(
            parameter_files(values, share, NODES["inference_node"]),
            "dadt_inference",
            "target_frame",
        )
        plan.rviz_config = rviz_config(template, values, frame or DEFAULT_FIXED_FRAME)
    return plan


def _actions(context: Any) -> list[Any]:
    """The plan for this launch's argument values, as launch actions."""
    from ament_index_python.packages import get_package_share_directory
    from launch.actions import ExecuteProcess
    from launch_ros.actions import Node

    values = {
        name: context.launch_configurations.get(name, d) for name, (d, _) in ARGUMENTS.items()
    }
    plan = launch_plan(values, get_package_share_directory(PACKAGE), rosbag2=rosbag2_available())
    actions: list[Any] = [
        Node(
            package=spec.package,
            executable=spec.executable,
            namespace=spec.namespace,
            parameters=spec.parameters,
            arguments=spec.arguments,
            remappings=spec.remappings,
            output="screen",
        )
        for spec in plan.nodes
    ]
    if plan.bag_command is not None:
        actions.append(ExecuteProcess(cmd=plan.bag_command, output="screen"))
    if plan.rviz_config is not None:
        with tempfile.NamedTemporaryFile(
            "w", prefix="dadt_", suffix=".rviz", delete=False, encoding="utf-8"
        ) as config:
            config.write(plan.rviz_config)
        actions.append(
            Node(
                package="rviz2",
                executable="rviz2",
                arguments=["-d", config.name],
                parameters=[{"use_sim_time": flag(values, "use_sim_time")}],
            )
        )
    return actions


def generate_launch_description() -> Any:
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    from launch import LaunchDescription

    actions: list[Any] = [
        DeclareLaunchArgument(name, default_value=default, description=description)
        for name, (default, description) in ARGUMENTS.items()
    ]
    actions.append(OpaqueFunction(function=_actions))
    return LaunchDescription(actions)
