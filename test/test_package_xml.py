"""package.xml declares every ROS package the code imports (dadt_ros/ and the launch file), and
every other non-standard-library import under its rosdep key, PyPI-only ones as "-pip" keys."""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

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
    "apsw": "python3-apsw",
    "torch": "python3-pytorch-pip",
    "spconv": "python3-spconv-pip",
    "rosbags": "python3-rosbags-pip",
    "onnx": "python3-onnx-pip",
    "onnxruntime": "python3-onnxruntime-pip",
}
PIP_ONLY = {
    "torch",
    "spconv",
    "rosbags",
    "onnx",
    "onnxruntime",
}  # not packaged for Ubuntu in usable versions
#: ROS packages the launch file uses that this machine cannot install (no ament index entry)
# ROS packages imported only where a ROS install has them (no wheels here).
ROS_WITHOUT_INDEX = {"launch", "launch_ros", "tf2_ros"}


def declared() -> set[str]:
    root = ET.parse(REPO_DIR / "package.xml").getroot()
    kinds = ("depend", "exec_depend", "build_depend", "test_depend")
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


def ros_packages() -> set[str]:
    """ROS packages known here: the ament index of this prefix and the checkout's interfaces."""
    index = Path(sys.prefix) / "share" / "ament_index" / "resource_index" / "packages"
    known = {p.name for p in index.iterdir()} if index.is_dir() else set()
    known |= {p.name for p in (REPO_DIR / "interfaces").iterdir() if (p / "package.xml").is_file()}
    return known | ROS_WITHOUT_INDEX


def code_files() -> list[Path]:
    return sorted((REPO_DIR / "dadt_ros").rglob("*.py")) + sorted(
        (REPO_DIR / "launch").glob("*.launch.py")
    )


def undeclared(imports: dict[str, str], deps: set[str], ros: set[str]) -> list[str]:
    problems = []
    for name, where in sorted(imports.items()):
        if name in sys.stdlib_module_names or name in ("dadt_ros", "__future__"):
            continue
        key = name if name in ros else PYTHON_KEYS.get(name)
        if key is None:
            problems.append(f"{name} ({where}): neither a ROS package nor in PYTHON_KEYS")
        elif key not in deps:
            problems.append(f"{name} ({where}): package.xml lacks <exec_depend>{key}")
    return problems


def test_every_import_is_declared():
    assert undeclared(top_level_imports(code_files()), declared(), ros_packages()) == []


def test_pip_only_packages_use_pip_keys():
    deps = declared()
    for name in PIP_ONLY:
        assert PYTHON_KEYS[name].endswith("-pip") and PYTHON_KEYS[name] in deps


def test_the_check_sees_undeclared_imports(tmp_path):
    module = tmp_path / "x.py"
    module.write_text("import os\nfrom tf2_ros import Buffer\nimport numpy\nimport left_pad\n")
    imports = top_level_imports([module], tmp_path)
    assert undeclared(imports, {"python3-numpy"}, {"tf2_ros"}) == [
        "left_pad (x.py): neither a ROS package nor in PYTHON_KEYS",
        "tf2_ros (x.py): package.xml lacks <exec_depend>tf2_ros",
    ]
