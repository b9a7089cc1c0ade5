"""A ROS 2 workspace holding this repository: after ``scripts/link_interfaces.sh`` a plain
``colcon build`` builds dadt_interfaces and dadt_ros, and after ``source install/setup.bash`` the
messages import, the console scripts that ``ros2 run dadt_ros ...`` starts resolve, and the
installed package finds its files through the ament index (not the source tree). The venv is the
underlay and has vision_msgs (scripts/setup_env.sh built it): the bundled subset is not linked, and
a link left from before builds nothing, so vision_msgs comes from the underlay
(test/test_workspace_discovery.py tests the discovery rules fast)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dadt_ros.paths import REPO_DIR

VENV_BIN = Path(sys.executable).parent
COLCON = shutil.which("colcon", path=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}")
SCALE = float(os.environ.get("DADT_TEST_TIMEOUT_SCALE", "3"))

pytestmark = pytest.mark.skipif(
    COLCON is None or shutil.which("cmake") is None, reason="colcon or cmake not installed"
)


def copy_checkout(target: Path) -> None:
    """The files git would clone (tracked and new, not ignored), or the tree less build output."""
    listed = subprocess.run(
        ["git", "-C", str(REPO_DIR), "ls-files", "-co", "--exclude-standard", "-z"],
        capture_output=True,
        check=False,
    )
    if listed.returncode == 0:
        for name in filter(None, listed.stdout.decode().split("\0")):
            source = REPO_DIR / name
            if source.is_file():
                (target / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(source, target / name)
        return
    skip = shutil.ignore_patterns(
        ".venv", ".git", ".cache", "build", "install", "log", "__pycache__"
    )
    shutil.copytree(REPO_DIR, target, ignore=skip, dirs_exist_ok=True)


def build_env() -> dict[str, str]:
    """This venv's ROS wheels as the underlay (what scripts/setup_env.sh builds against)."""
    env = dict(os.environ)
    prefix = sys.prefix
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    for name in ("CMAKE_PREFIX_PATH", "AMENT_PREFIX_PATH"):
        env[name] = os.pathsep.join(filter(None, [prefix, env.get(name, "")]))
    env.pop("PYTHONPATH", None)  # the build must not see the checkout under test
    env["MAKEFLAGS"] = "-j1"
    return env


def colcon(ws: Path, *args: str, timeout: float) -> str:
    done = subprocess.run(
        [COLCON, *args],
        cwd=ws,
        env=build_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert done.returncode == 0, f"colcon {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def sourced(ws: Path, command: str, timeout: float = 120) -> str:
    """Run ``command`` in bash after ``source install/setup.bash``, away from the checkout."""
    done = subprocess.run(
        ["bash", "-c", f"source {ws}/install/setup.bash && {command}"],
        cwd=ws.parent,
        env={**build_env(), "DADT_CACHE": str(ws / "cache")},
        capture_output=True,
        text=True,
        timeout=timeout * SCALE,
        check=False,
    )
    assert done.returncode == 0, f"{command} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


INSTALLED_CHECK = """
import dadt_interfaces.msg, vision_msgs.msg, dadt_ros
from dadt_ros.data.ros_types import typestore
from dadt_ros.paths import cache_dir, config_dir, in_checkout, share_dir
ws = {ws!r}
for module in (dadt_ros, dadt_interfaces.msg):
    assert module.__file__.startswith(ws + "/install/"), module.__file__
# the bundled vision_msgs stepped aside: the underlay's is imported and indexed
import sys
from ament_index_python import get_package_prefix
assert vision_msgs.msg.__file__.startswith(sys.prefix + "/"), vision_msgs.msg.__file__
assert get_package_prefix("vision_msgs") == sys.prefix, get_package_prefix("vision_msgs")
assert not in_checkout()
assert str(share_dir()) == ws + "/install/dadt_ros/share/dadt_ros", share_dir()
for name in ("inference_node.yaml", "adaptation_node.yaml", "fastdds_shm.xml"):
    assert (config_dir() / name).is_file(), name
assert (share_dir() / "launch" / "dadt.launch.py").is_file()
assert (share_dir() / "rviz" / "dadt.rviz").is_file()
assert "dadt_interfaces/msg/ModelUpdate" in typestore().types  # .msg from share/
assert str(cache_dir()) == ws + "/cache"
from importlib.metadata import distribution
installed = distribution("dadt_ros")  # the first on sys.path: the workspace's
assert str(installed.locate_file("")).startswith(ws + "/install/"), installed.locate_file("")
scripts = [e for e in installed.entry_points if e.group == "console_scripts"]
for entry in scripts:
    entry.load()
print(" ".join(sorted(e.name for e in scripts)))
"""


def test_workspace_build_installs_messages_nodes_and_files(tmp_path):
    ws = tmp_path / "ws"
    copy_checkout(ws / "src" / "dadt_ros")
    linked = subprocess.run(
        ["bash", str(ws / "src" / "dadt_ros" / "scripts" / "link_interfaces.sh")],
        env=build_env(),
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert "vision_msgs: installed in" in linked.stdout, linked.stdout
    # a link made before the underlay had vision_msgs: colcon builds it, and it builds nothing
    (ws / "src" / "vision_msgs").symlink_to("dadt_ros/interfaces/vision_msgs")
    listed = colcon(ws, "list", "--names-only", timeout=60).split()
    assert set(listed) == {"dadt_ros", "dadt_interfaces", "vision_msgs"}, listed
    colcon(
        ws,
        "build",
        "--parallel-workers",
        "1",
        "--cmake-args",
        "-DBUILD_TESTING=OFF",
        f"-DPython3_EXECUTABLE={sys.executable}",
        f"-DPYTHON_EXECUTABLE={sys.executable}",
        timeout=600 * SCALE,
    )
    check = ws / "check_installed.py"
    check.write_text(INSTALLED_CHECK.format(ws=str(ws)))
    scripts = sourced(ws, f"python {check}").split()
    expected = {"adaptation_node", "dadt", "inference_node", "record", "replay"}
    assert expected <= set(scripts), scripts
    # What `ros2 run dadt_ros NAME` executes: lib/dadt_ros/NAME in the package's prefix.
    lib = ws / "install" / "dadt_ros" / "lib" / "dadt_ros"
    for name in expected:
        assert os.access(lib / name, os.X_OK), f"{lib / name} is not executable"
    assert "dadt_ros" in sourced(ws, f"{lib / 'dadt'} --version")
    assert "--start-offset" in sourced(ws, f"{lib / 'replay'} --help")
