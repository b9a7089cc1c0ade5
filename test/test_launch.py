"""launch/dadt.launch.py and rviz/dadt.rviz: what they name exists (executables, parameter
files, arguments, topics); the plan for given argument values (nodes, parameters, remappings,
the bag command line parsed as ``ros2 bag play`` parses it, the RViz config in a namespace);
where launch_ros imports, the launch description is built and its arguments declared."""

from __future__ import annotations

import argparse
import ast
import importlib.util
from pathlib import Path
from types import ModuleType

import pytest
import yaml

from dadt_ros.cli import build_parser
from dadt_ros.paths import REPO_DIR

LAUNCH_FILE = REPO_DIR / "launch" / "dadt.launch.py"
RVIZ_FILE = REPO_DIR / "rviz" / "dadt.rviz"
SHARE = str(REPO_DIR)  # the checkout has the share's layout (config/, rviz/)
EXPECTED_ARGUMENTS = {
    "namespace",
    "use_sim_time",
    "bag",
    "rviz",
    "input_topic",
    "params_file",
    "checkpoint",
    "log_level",
    "target_frame",
}


def load_launch_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("dadt_launch", LAUNCH_FILE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    # As launch loads it: not registered in sys.modules; the launch API is imported only when
    # generating.
    spec.loader.exec_module(module)
    return module


LAUNCH = load_launch_module()


def console_scripts() -> set[str]:
    """Names of setup.py's console scripts (what ros2 run finds in lib/dadt_ros)."""
    tree = ast.parse((REPO_DIR / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    return {ast.literal_eval(e).split("=")[0].strip() for e in value.elts}
    raise AssertionError("setup.py declares no console_scripts")


def installed_data_dirs() -> set[str]:
    """The share/dadt_ros/... folders setup.py's data_files install into."""
    text = (REPO_DIR / "setup.py").read_text()
    return {part.split('"')[0] for part in text.split('f"share/{package_name}/')[1:]}


def positive_float(text: str) -> float:
    value = float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} is not positive")
    return value


def ros2_bag_play_parser() -> argparse.ArgumentParser:
    """The options of Jazzy's ``ros2 bag play`` that matter here, with the documented rules
    (written from its --help, not its code): the bag path is positional; ``--clock`` takes an
    optional positive rate (nargs='?', 40 Hz when given bare); ``--remap``/``-m`` and
    ``--topics`` take one or more values (nargs='+', a repeated option replaces the earlier
    values); ``--rate`` must be positive."""
    parser = argparse.ArgumentParser(prog="ros2 bag play", exit_on_error=False)
    parser.add_argument("bag_path")
    parser.add_argument("-s", "--storage", default="")
    parser.add_argument("-r", "--rate", type=positive_float, default=1.0)
    parser.add_argument("--topics", nargs="+", default=[])
    parser.add_argument("-l", "--loop", action="store_true")
    parser.add_argument("-m", "--remap", nargs="+", default=[])
    parser.add_argument("--clock", type=positive_float, nargs="?", const=40.0, default=0.0)
    parser.add_argument("-d", "--delay", type=positive_float, default=0.0)
    parser.add_argument("-p", "--start-paused", action="store_true")
    return parser


def parse_play(argv: list[str]) -> argparse.Namespace:
    assert argv[:3] == ["ros2", "bag", "play"], argv
    return ros2_bag_play_parser().parse_args(argv[3:])


def launch_values(argv: list[str]) -> dict[str, str]:
    """``ros2 launch dadt_ros dadt.launch.py name:=value ...`` as launch documents it: each
    ``name:=value`` (split at the first ``:=``) sets that launch configuration, every declared
    argument not given takes its default."""
    values = {name: default for name, (default, _) in LAUNCH.ARGUMENTS.items()}
    for item in argv:
        name, sep, value = item.partition(":=")
        assert sep and name, f"not a launch argument: {item!r}"
        values[name] = value
    return values


def plan(*argv: str, rosbag2: bool = True):
    return LAUNCH.launch_plan(launch_values(list(argv)), SHARE, rosbag2=rosbag2)


def test_every_executable_parameter_file_and_argument_exists():
    scripts = console_scripts()
    for executable, params in LAUNCH.NODES.items():
        assert executable in scripts, f"{executable} is no console script of setup.py"
        assert (REPO_DIR / "config" / params).is_file(), params
    assert LAUNCH.REPLAY_EXECUTABLE in scripts
    assert (REPO_DIR / "rviz" / LAUNCH.RVIZ_CONFIG).is_file()
    assert set(LAUNCH.ARGUMENTS) == EXPECTED_ARGUMENTS
    assert {"launch", "rviz", "config"} <= installed_data_dirs()


def test_the_old_bag_command_is_what_ros2_bag_play_refuses():
    # --clock before the bag takes the bag path as its rate; a second --remap drops the first.
    with pytest.raises((argparse.ArgumentError, SystemExit)):
        ros2_bag_play_parser().parse_args(
            ["--clock", "drive.mcap", "--remap", "/points:=/a", "--remap", "/labels:=/b"]
        )
    args = ros2_bag_play_parser().parse_args(
        ["drive.mcap", "--remap", "/points:=/a", "--remap", "/labels:=/b"]
    )
    assert args.remap == ["/labels:=/b"]


def test_the_bag_command_parses_as_ros2_bag_play_with_both_remaps():
    command = plan("bag:=drive.mcap", "namespace:=/robot1").bag_command
    args = parse_play(command)
    assert args.bag_path == "drive.mcap"
    assert args.clock == 40.0  # bare --clock: /clock at rosbag2's default rate
    assert args.remap == ["/points:=/robot1/points", "/labels:=/robot1/labels"]
    # The input topic moves the bag's clouds with it (relative: in the namespace).
    args = parse_play(plan("bag:=d.mcap", "namespace:=/r1", "input_topic:=lidar").bag_command)
    assert args.remap == ["/points:=/r1/lidar", "/labels:=/r1/labels"]
    args = parse_play(plan("bag:=d.mcap", "input_topic:=/lidar/top").bag_command)
    assert args.remap == ["/points:=/lidar/top", "/labels:=/labels"]
    assert plan("bag:=").bag_command is None


def test_without_rosbag2_the_replay_script_gets_the_same_arguments():
    launch_plan = plan("bag:=drive.mcap", "namespace:=/robot1", rosbag2=False)
    assert launch_plan.bag_command is None
    replay = [n for n in launch_plan.nodes if n.executable == LAUNCH.REPLAY_EXECUTABLE]
    assert len(replay) == 1
    parser = build_parser()
    args = parser.parse_args(["replay", *replay[0].arguments])
    assert str(args.bag) == "drive.mcap" and args.clock
    assert dict(args.remap) == {"/points": "/robot1/points", "/labels": "/robot1/labels"}


def test_node_parameters_remappings_and_log_level_follow_the_arguments(tmp_path: Path):
    override = tmp_path / "mine.yaml"
    override.write_text("/**:\n  ros__parameters:\n    score_threshold: 0.5\n")
    launch_plan = plan(
        "namespace:=/robot1",
        "use_sim_time:=true",
        "input_topic:=/lidar/top",
        f"params_file:={override}",
        "checkpoint:=/models/tuned.pt",
        "log_level:=DEBUG",
        "target_frame:=odom",
    )
    assert [n.executable for n in launch_plan.nodes] == list(LAUNCH.NODES)
    for node in launch_plan.nodes:
        *files, own = node.parameters
        assert files == [f"{SHARE}/config/{LAUNCH.NODES[node.executable]}", str(override)]
        assert own["use_sim_time"] is True and own["checkpoint"] == "/models/tuned.pt"
        assert node.namespace == "/robot1"
        assert node.remappings == [("points", "/lidar/top")]
        assert node.arguments == ["--ros-args", "--log-level", "debug"]
    inference, adaptation = launch_plan.nodes
    assert inference.parameters[-1]["target_frame"] == "odom"
    assert "target_frame" not in adaptation.parameters[-1]  # the adaptation node has none
    defaults = plan()
    for node in defaults.nodes:
        assert len(node.parameters) == 2 and node.parameters[-1] == {"use_sim_time": False}
        assert node.remappings == [] and node.namespace == ""
    with pytest.raises(LAUNCH.LaunchArgumentError, match="log_level"):
        plan("log_level:=loud")
    with pytest.raises(LAUNCH.LaunchArgumentError, match="use_sim_time"):
        plan("use_sim_time:=maybe")


def test_every_parameter_the_launch_sets_is_declared_by_its_node():
    pytest.importorskip("rclpy")
    from dadt_ros.nodes import adaptation_node, inference_node

    declared = {
        "inference_node": set(inference_node.PARAMETERS),
        "adaptation_node": set(adaptation_node.PARAMETERS),
    }
    launch_plan = plan("checkpoint:=x.pt", "target_frame:=odom")
    for node in launch_plan.nodes:
        own = set(node.parameters[-1]) - {"use_sim_time"}
        assert own <= declared[node.executable], own - declared[node.executable]
    assert {"checkpoint", "target_frame"} <= declared["inference_node"]


def test_rviz_in_a_namespace_shows_that_namespace_in_the_detections_frame():
    def generated(*argv: str) -> dict:
        text = plan("rviz:=true", *argv).rviz_config
        assert text is not None
        return yaml.safe_load(text)

    def topics(config: dict) -> dict[str, str]:
        displays = config["Visualization Manager"]["Displays"]
        return {d["Class"]: d["Topic"]["Value"] for d in displays if "Topic" in d}

    config = generated("namespace:=/robot1", "target_frame:=odom")
    assert topics(config) == {
        "rviz_default_plugins/PointCloud2": "/robot1/points",
        "rviz_default_plugins/MarkerArray": "/robot1/markers",
    }
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"] == "odom"
    config = generated("namespace:=robot2/", "input_topic:=lidar")
    assert topics(config)["rviz_default_plugins/PointCloud2"] == "/robot2/lidar"
    # No target_frame argument: the parameter files' (here: none set), else the bags' frame.
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"] == "velodyne"
    assert plan("rviz:=false").rviz_config is None


def test_rviz_fixed_frame_comes_from_the_params_file_override(tmp_path: Path):
    override = tmp_path / "mine.yaml"
    override.write_text("dadt_inference:\n  ros__parameters:\n    target_frame: map\n")
    text = plan("rviz:=true", f"params_file:={override}").rviz_config
    assert yaml.safe_load(text)["Visualization Manager"]["Global Options"]["Fixed Frame"] == "map"


def test_the_rviz_template_shows_the_topics_the_inference_node_uses():
    config = yaml.safe_load(RVIZ_FILE.read_text())
    displays = {d["Class"]: d for d in config["Visualization Manager"]["Displays"]}
    pytest.importorskip("rclpy")
    from dadt_ros.nodes import inference_node

    cloud = displays["rviz_default_plugins/PointCloud2"]["Topic"]["Value"]
    markers = displays["rviz_default_plugins/MarkerArray"]["Topic"]["Value"]
    assert cloud == "/" + inference_node.POINTS_TOPIC
    assert markers == "/" + inference_node.MARKERS_TOPIC == "/" + LAUNCH.MARKERS_TOPIC
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"]


def test_the_launch_description_builds():
    pytest.importorskip("launch_ros", reason="ROS 2 launch (launch_ros) is not installed here")
    from launch import LaunchDescription

    description = LAUNCH.generate_launch_description()
    assert isinstance(description, LaunchDescription)
    declared = {a.name for a in description.get_launch_arguments()}
    assert declared == EXPECTED_ARGUMENTS
