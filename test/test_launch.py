"""launch/dadt.launch.py and rviz/dadt.rviz: what they name exists (executables, parameter
files, arguments, topics); where launch_ros imports, the launch description is built and its
arguments declared."""

from __future__ import annotations

import ast
import importlib.util

import pytest
import yaml

from dadt_ros.cli import build_parser
from dadt_ros.paths import REPO_DIR

LAUNCH_FILE = REPO_DIR / "launch" / "dadt.launch.py"
RVIZ_FILE = REPO_DIR / "rviz" / "dadt.rviz"


def load_launch_module():
    spec = importlib.util.spec_from_file_location("dadt_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # the launch API is imported only when generating
    return module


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


def test_every_executable_parameter_file_and_argument_exists():
    launch = load_launch_module()
    scripts = console_scripts()
    for executable, params in launch.NODES.items():
        assert executable in scripts, f"{executable} is no console script of setup.py"
        assert (REPO_DIR / "config" / params).is_file(), params
    assert launch.REPLAY_EXECUTABLE in scripts
    assert (REPO_DIR / "rviz" / launch.RVIZ_CONFIG).is_file()
    assert set(launch.ARGUMENTS) == {"namespace", "use_sim_time", "bag", "rviz"}
    # Every LaunchConfiguration("x") the description reads is a declared argument.
    used = {
        node.args[0].value
        for node in ast.walk(ast.parse(LAUNCH_FILE.read_text()))
        if isinstance(node, ast.Call)
        and getattr(node.func, "id", "") in ("LaunchConfiguration", "LaunchConfigurationNotEquals")
    }
    assert used <= set(launch.ARGUMENTS), used - set(launch.ARGUMENTS)
    # The replay options it passes are dadt replay's.
    replay = build_parser()._subparsers._group_actions[0].choices["replay"]
    options = {s for action in replay._actions for s in action.option_strings}
    assert {"--clock", "--remap"} <= options
    assert {"launch", "rviz", "config"} <= installed_data_dirs()


def test_remaps_put_the_bag_topics_under_the_namespace():
    launch = load_launch_module()
    args = launch.remap_arguments("/robot1")
    pairs = ["".join(arg) for arg in args[1::2]]
    assert args[::2] == ["--remap"] * len(launch.BAG_TOPICS)
    assert pairs == [f"{t}:=/robot1{t}" for t in launch.BAG_TOPICS]


def test_rviz_shows_the_cloud_and_the_markers_the_inference_node_uses():
    config = yaml.safe_load(RVIZ_FILE.read_text())
    displays = {d["Class"]: d for d in config["Visualization Manager"]["Displays"]}
    node = yaml.safe_load((REPO_DIR / "config" / "inference_node.yaml").read_text())
    params = node["/**"]["ros__parameters"]

    def resolved(name: str) -> str:  # a relative default resolves in the root namespace
        return name if name.startswith("/") else f"/{name}"

    cloud = displays["rviz_default_plugins/PointCloud2"]["Topic"]["Value"]
    markers = displays["rviz_default_plugins/MarkerArray"]["Topic"]["Value"]
    assert cloud == resolved(params.get("input_topic", "points"))
    assert markers == resolved(params.get("markers_topic", "markers"))
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"]


def test_the_launch_description_builds():
    pytest.importorskip("launch_ros", reason="ROS 2 launch (launch_ros) is not installed here")
    from launch import LaunchDescription

    description = load_launch_module().generate_launch_description()
    assert isinstance(description, LaunchDescription)
    declared = {a.name for a in description.get_launch_arguments()}
    assert declared == {"namespace", "use_sim_time", "bag", "rviz"}
