"""How a ROS 2 workspace finds this repository's packages, fast (no build).

colcon's crawl (colcon-recursive-crawl) and rosdep's (catkin_pkg's ``find_packages``) both stop
at the first ``package.xml`` on a path, and both follow symlinks: in ``ws/src/dadt_ros`` they see
dadt_ros alone. ``scripts/link_interfaces.sh`` links the interface packages into ``src/`` beside
the checkout, leaving out a bundled subset (vision_msgs, tf2_msgs) that an underlay on
``AMENT_PREFIX_PATH`` already has. The subsets' CMakeLists build nothing where an underlay has the
package (and remove their own earlier install from the prefix), so a link made before the real
package was installed shadows nothing either."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from dadt_ros.paths import REPO_DIR

VENV_BIN = Path(sys.executable).parent
COLCON = shutil.which("colcon", path=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}")
CMAKE = shutil.which("cmake", path=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}")
ALL = {"dadt_ros", "dadt_interfaces", "vision_msgs", "tf2_msgs"}
SUBSETS = ("vision_msgs", "tf2_msgs")


def fake_underlay(root: Path, *packages: str, maintainer: str = "the real one") -> Path:
    """A prefix holding what an installed ROS package leaves for these checks: its manifest in
    ``share/<package>`` and its ament index marker."""
    for package in packages:
        (root / "share" / package).mkdir(parents=True, exist_ok=True)
        (root / "share" / package / "package.xml").write_text(
            f'<package format="3"><name>{package}</name>'
            f'<maintainer email="x@example.com">{maintainer}</maintainer></package>'
        )
        index = root / "share" / "ament_index" / "resource_index" / "packages"
        index.mkdir(parents=True, exist_ok=True)
        (index / package).touch()
    return root


@pytest.fixture
def workspace(tmp_path: Path) -> Path:
    """``ws/src/dadt_ros``: this checkout, reached through a symlink as a user's clone would be."""
    (tmp_path / "ws" / "src").mkdir(parents=True)
    (tmp_path / "ws" / "src" / "dadt_ros").symlink_to(REPO_DIR, target_is_directory=True)
    return tmp_path / "ws"


def link_interfaces(ws: Path, ament_prefix_path: str = "") -> str:
    done = subprocess.run(
        ["bash", str(ws / "src" / "dadt_ros" / "scripts" / "link_interfaces.sh")],
        env={**os.environ, "AMENT_PREFIX_PATH": ament_prefix_path},
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def rosdep_view(src: Path) -> tuple[set[str], set[str]]:
    """What ``rosdep install --from-paths src --ignore-src`` sees: the source packages it finds,
    and the dependencies of theirs it could not resolve (neither found there nor a key
    rosdistro defines, as test/rosdistro_keys.yaml keeps them)."""
    packages = pytest.importorskip("catkin_pkg.packages")
    found = packages.find_packages(str(src)).values()
    names = {package.name for package in found}
    keys = yaml.safe_load((Path(__file__).parent / "rosdistro_keys.yaml").read_text())
    defined = set(keys["rosdep_python"]) | set(keys["jazzy_packages"])
    wanted: set[str] = set()
    for package in found:
        for kind in ("build", "buildtool", "exec", "test", "build_export"):
            wanted |= {d.name for d in getattr(package, f"{kind}_depends")}
    return names, wanted - names - defined


def rosdep_finds(src: Path) -> set[str]:
    """The packages rosdep finds in ``src``, asserting it resolves all their dependencies."""
    names, unresolved = rosdep_view(src)
    assert unresolved == set(), f"rosdep cannot resolve {sorted(unresolved)}"
    return names


def colcon_finds(ws: Path, *args: str) -> set[str]:
    """``colcon list`` in ``ws``, as a user runs it (no base paths: the default is ``.``)."""
    if COLCON is None:
        pytest.skip("colcon not installed")
    done = subprocess.run(
        [COLCON, "--log-base", os.devnull, "list", "--names-only", *args],
        cwd=ws,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return set(done.stdout.split())


def test_a_workspace_crawl_stops_at_the_package_root(workspace: Path):
    # what issue 22 found: rosdep fails on dadt_interfaces, colcon builds dadt_ros alone
    assert rosdep_view(workspace / "src") == ({"dadt_ros"}, {"dadt_interfaces"})
    assert colcon_finds(workspace) == {"dadt_ros"}


def test_the_links_make_a_plain_crawl_find_every_package(workspace: Path):
    link_interfaces(workspace)
    assert rosdep_finds(workspace / "src") == ALL
    assert colcon_finds(workspace) == ALL
    # relative links through the checkout's entry, so the workspace can move
    for package in ALL - {"dadt_ros"}:
        assert os.readlink(workspace / "src" / package) == f"dadt_ros/interfaces/{package}"
    # idempotent
    assert link_interfaces(workspace) == ""
    assert colcon_finds(workspace) == ALL


def test_a_subset_an_underlay_has_is_not_linked_and_its_old_link_goes(
    workspace: Path, tmp_path: Path
):
    link_interfaces(workspace)
    underlay = fake_underlay(tmp_path / "opt_ros", *SUBSETS)
    said = link_interfaces(workspace, f"{tmp_path / 'empty'}:{underlay}")
    assert "removed the link" in said
    for package in SUBSETS:
        assert not os.path.lexists(workspace / "src" / package)
    assert rosdep_finds(workspace / "src") == {"dadt_ros", "dadt_interfaces"}
    assert colcon_finds(workspace) == {"dadt_ros", "dadt_interfaces"}
    # once the underlay is gone (not sourced), the subsets come back
    link_interfaces(workspace)
    assert colcon_finds(workspace) == ALL


def test_the_workspace_own_install_is_not_an_underlay(workspace: Path):
    own = fake_underlay(workspace / "install" / "vision_msgs", "vision_msgs")
    link_interfaces(workspace, str(own))
    assert os.path.islink(workspace / "src" / "vision_msgs")


def test_an_entry_that_is_not_its_link_is_left_alone(workspace: Path):
    (workspace / "src" / "vision_msgs").mkdir()
    said = link_interfaces(workspace)
    assert "left as it is" in said
    assert not os.path.islink(workspace / "src" / "vision_msgs")


def test_the_documented_base_paths_still_find_every_package(workspace: Path):
    assert colcon_finds(workspace, "--base-paths", "src", "src/*/interfaces") == ALL
    assert rosdep_finds(workspace / "src" / "dadt_ros" / "interfaces") == ALL - {"dadt_ros"}


def test_in_the_checkout_colcon_defaults_finds_every_package(workspace: Path):
    # colcon_defaults.yaml, read from the directory colcon runs in, names "." and "interfaces"
    assert colcon_finds(workspace / "src" / "dadt_ros") == ALL


# ------------------------------------------------------------------- the subsets step aside


def configure(package: str, build: Path, prefix: Path, ament_prefix_path: str) -> str:
    """``cmake`` configure and install of ``interfaces/<package>`` against this venv's ament."""
    if CMAKE is None or not (Path(sys.prefix) / "share" / "ament_cmake").is_dir():
        pytest.skip("cmake or ament_cmake (the venv's ROS wheels) not installed")
    env = {
        **os.environ,
        "PATH": f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}",
        "CMAKE_PREFIX_PATH": sys.prefix,
        "AMENT_PREFIX_PATH": ament_prefix_path,
    }
    env.pop("PYTHONPATH", None)
    done = subprocess.run(
        [
            CMAKE,
            "-S",
            str(REPO_DIR / "interfaces" / package),
            "-B",
            str(build),
            f"-DCMAKE_INSTALL_PREFIX={prefix}",
            f"-DPython3_EXECUTABLE={sys.executable}",
            "-DBUILD_TESTING=OFF",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def install(build: Path) -> str:
    assert CMAKE is not None
    done = subprocess.run(
        [CMAKE, "--install", str(build)], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def earlier_subset_install(prefix: Path, package: str) -> None:
    """What an earlier build of the bundled subset left in ``prefix``."""
    (prefix / "share" / package).mkdir(parents=True)
    shutil.copy(REPO_DIR / "interfaces" / package / "package.xml", prefix / "share" / package)
    index = prefix / "share" / "ament_index" / "resource_index"
    for resource in ("packages", "rosidl_interfaces"):
        (index / resource).mkdir(parents=True, exist_ok=True)
        (index / resource / package).touch()
    (prefix / "lib" / "python3.12" / "site-packages" / package).mkdir(parents=True)
    (prefix / "lib" / f"lib{package}__rosidl_generator_c.so").touch()


@pytest.mark.parametrize("package", SUBSETS)
def test_a_subset_builds_nothing_and_removes_its_old_install_where_an_underlay_has_it(
    package: str, tmp_path: Path
):
    underlay = fake_underlay(tmp_path / "opt_ros", package)
    own = tmp_path / "install" / package
    earlier_subset_install(own, package)
    said = configure(package, tmp_path / "build", own, f"{own}:{underlay}")
    assert f"using the installed {package} in {underlay}; building none" in said
    assert "rosidl_generator_c" not in (tmp_path / "build" / "Makefile").read_text()
    assert "removed the earlier install" in install(tmp_path / "build")
    # nothing of the subset is left to shadow the underlay's package
    left = [p.relative_to(own) for p in own.rglob("*") if package in p.name]
    assert left == []
    assert (underlay / "share" / package / "package.xml").is_file()


@pytest.mark.parametrize("package", SUBSETS)
def test_another_copy_of_the_package_in_the_prefix_is_never_removed(package: str, tmp_path: Path):
    underlay = fake_underlay(tmp_path / "opt_ros", package)
    own = fake_underlay(tmp_path / "usr_local", package)
    configure(package, tmp_path / "build", own, f"{underlay}:{own}")
    assert "removed" not in install(tmp_path / "build")
    assert (own / "share" / package / "package.xml").is_file()


@pytest.mark.parametrize("package", SUBSETS)
def test_its_own_earlier_install_does_not_make_a_subset_step_aside(package: str, tmp_path: Path):
    # scripts/setup_env.sh installs the subsets into the venv, which is on AMENT_PREFIX_PATH:
    # configured for that same prefix (configure writes nothing there), it generates the messages.
    said = configure(package, tmp_path / "build", Path(sys.prefix), sys.prefix)
    assert "building none" not in said
    assert f"{package}__rosidl_generator_c" in (tmp_path / "build" / "Makefile").read_text()


def test_the_tf2_msgs_subset_has_jazzys_tfmessage_fields():
    # rosbags' Jazzy typestore holds the definitions of Jazzy's tf2_msgs (geometry2 0.36)
    typesys = pytest.importorskip("rosbags.typesys")
    jazzy = typesys.get_typestore(typesys.Stores.ROS2_JAZZY).fielddefs["tf2_msgs/msg/TFMessage"]
    ours = typesys.get_types_from_msg(
        (REPO_DIR / "interfaces" / "tf2_msgs" / "msg" / "TFMessage.msg").read_text(),
        "tf2_msgs/msg/TFMessage",
    )["tf2_msgs/msg/TFMessage"]
    assert ours == jazzy
