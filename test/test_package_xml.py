"""package.xml declares every ROS package the code imports (dadt_ros/ and the launch file) and
every other non-standard-library import under a rosdep key that rosdistro defines
(test/rosdistro_keys.yaml keeps the names); the few without one are pinned in requirements.txt
and named in package.xml."""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

from dadt_ros.paths import REPO_DIR

#: top-level import -> rosdep key, for Python packages that are not ROS packages
PYTHON_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "sklearn": "python3-sklearn",
    "yaml": "python3-yaml",
    "tqdm": "python3-tqdm",
    "matplotlib": "python3-matplotlib",
    "shapely": "python3-shapely",
    "apsw": "python3-rosbags-pip",  # rosbags requires apsw: its key brings it
    "rosbags": "python3-rosbags-pip",
    "onnxruntime": "python3-onnxruntime-pip",
}
#: top-level import -> its PyPI distribution, for packages without a usable rosdep key: pinned in
#: requirements.txt and named in package.xml's "pip-requirements:" note
PIP_REQUIREMENTS = {"torch": "torch", "spconv": "spconv", "onnx": "onnx"}
# ROS packages imported only where a ROS install has them (no wheels here): import name ->
# the package that provides the module.
ROS_WITHOUT_INDEX = {"launch": "launch", "launch_ros": "launch_ros", "tf2_ros": "tf2_ros_py"}
ROSDISTRO_KEYS = yaml.safe_load((Path(__file__).parent / "rosdistro_keys.yaml").read_text())


def declared(manifest: Path = REPO_DIR / "package.xml") -> set[str]:
    root = ET.parse(manifest).getroot()
    kinds = ("depend", "exec_depend", "build_depend", "buildtool_depend", "test_depend")
    return {e.text.strip() for kind in kinds for e in root.iter(kind) if e.text}


def top_level_imports(paths: list[Path], root: Path = REPO_DIR) -> dict[str, str]:
    """Top-level module name -> one file importing it (absolute imports only)."""
    found: dict[str, str] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.partition(".")[0], str(path.relative_to(root)))
    return found


def ros_packages() -> dict[str, str]:
    """Import name -> ROS package, for the ROS packages known here: the ament index of this
    prefix, the checkout's interfaces and :data:`ROS_WITHOUT_INDEX`."""
    index = Path(sys.prefix) / "share" / "ament_index" / "resource_index" / "packages"
    known = {p.name for p in index.iterdir()} if index.is_dir() else set()
    known |= {p.name for p in (REPO_DIR / "interfaces").iterdir() if (p / "package.xml").is_file()}
    return {name: name for name in known} | ROS_WITHOUT_INDEX


def code_files() -> list[Path]:
    return sorted((REPO_DIR / "dadt_ros").rglob("*.py")) + sorted(
        (REPO_DIR / "launch").glob("*.launch.py")
    )


def undeclared(imports: dict[str, str], deps: set[str], ros: dict[str, str]) -> list[str]:
    problems = []
    for name, where in sorted(imports.items()):
        if name in sys.stdlib_module_names or name in ("dadt_ros", "__future__"):
            continue
        if name in PIP_REQUIREMENTS:
            continue  # checked against requirements.txt and package.xml's note below
        key = ros.get(name) or PYTHON_KEYS.get(name)
        if key is None:
            problems.append(f"{name} ({where}): neither a ROS package nor in PYTHON_KEYS")
        elif key not in deps:
            problems.append(f"{name} ({where}): package.xml lacks <exec_depend>{key}")
    return problems


def test_every_import_is_declared():
    assert undeclared(top_level_imports(code_files()), declared(), ros_packages()) == []


def test_every_key_is_one_rosdistro_defines():
    """What `rosdep install --from-paths` resolves: a Jazzy package, a rosdep key, or a package
    of this repository; never an end-of-life alias or a name rosdistro lacks."""
    defined = set(ROSDISTRO_KEYS["rosdep_python"]) | set(ROSDISTRO_KEYS["jazzy_packages"])
    own = {p.name for p in (REPO_DIR / "interfaces").iterdir() if (p / "package.xml").is_file()}
    for manifest in [REPO_DIR / "package.xml", *sorted(REPO_DIR.glob("interfaces/*/package.xml"))]:
        unresolvable = sorted(declared(manifest) - defined - own)
        assert unresolvable == [], f"{manifest}: keys rosdistro does not define: {unresolvable}"
    bad = set(ROSDISTRO_KEYS["eol_aliases"]) | set(ROSDISTRO_KEYS["undefined"])
    assert not bad & defined, "a name is both defined and not"


def test_pip_requirements_are_pinned_and_noted_in_package_xml():
    pinned = {
        line.split("==")[0].strip().lower()
        for line in (REPO_DIR / "requirements.txt").read_text().splitlines()
        if "==" in line and not line.lstrip().startswith("#")
    }
    note = (REPO_DIR / "package.xml").read_text().split("pip-requirements:", 1)[1]
    noted = note.split("\n", 1)[0].split()
    assert sorted(noted) == sorted(PIP_REQUIREMENTS.values())
    for distribution in PIP_REQUIREMENTS.values():
        assert distribution in pinned, f"{distribution} is not pinned in requirements.txt"


def test_the_check_sees_undeclared_imports(tmp_path):
    module = tmp_path / "x.py"
    module.write_text("import os\nfrom tf2_ros import Buffer\nimport numpy\nimport left_pad\n")
    imports = top_level_imports([module], tmp_path)
    assert undeclared(imports, {"python3-numpy"}, {"tf2_ros": "tf2_ros_py"}) == [
        "left_pad (x.py): neither a ROS package nor in PYTHON_KEYS",
        "tf2_ros (x.py): package.xml lacks <exec_depend>tf2_ros_py",
    ]
