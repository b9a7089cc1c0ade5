"""The research tree stays out of the installed package: setup.py does not install it, package.xml
does not pull its dependencies, and `dadt experiment` explains itself where it is missing."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import setuptools

import dadt_ros.cli as cli
from dadt_ros.commands import experiment as experiment_command
from dadt_ros.paths import REPO_DIR

#: top-level import -> the requirement that pins it, where the two names differ
DISTRIBUTIONS = {"sklearn": "scikit-learn", "yaml": "PyYAML", "umap": "umap-learn"}


def installed_packages(monkeypatch) -> list[str]:
    """The ``packages`` setup.py hands setuptools (setup.py run with ``setup`` recording them)."""
    seen: dict[str, object] = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: seen.update(kwargs))
    monkeypatch.chdir(REPO_DIR)
    source = (REPO_DIR / "setup.py").read_text(encoding="utf-8")
    exec(compile(source, "setup.py", "exec"), {"__name__": "__main__"})
    return list(seen["packages"])


def test_setup_installs_dadt_ros_and_not_the_research_tree(monkeypatch):
    packages = installed_packages(monkeypatch)
    assert "dadt_ros" in packages and "dadt_ros.dadt" in packages
    assert not [p for p in packages if not p.startswith("dadt_ros")]
    assert "dadt_ros.dadt.experiments" not in packages


def test_package_xml_does_not_pull_the_research_dependencies():
    text = (REPO_DIR / "package.xml").read_text(encoding="utf-8")
    assert "umap" not in text


def _pins(path: Path) -> dict[str, str]:
    """Distribution (lower case) -> the version ``path`` pins it to."""
    lines = path.read_text(encoding="utf-8").splitlines()
    pairs = (line.split("==", 1) for line in lines if "==" in line and not line.startswith("#"))
    return {name.strip().lower(): version.strip() for name, version in pairs}


def _pinned(path: Path) -> set[str]:
    return set(_pins(path))


def test_research_requirements_pin_what_the_package_pins_alike():
    """matplotlib is both the package's (dadt render) and the figures': one version."""
    package, research = (
        _pins(REPO_DIR / "requirements.txt"),
        _pins(REPO_DIR / "research/requirements.txt"),
    )
    assert "umap-learn" in research and "umap-learn" not in package
    assert {name: research[name] for name in research.keys() & package.keys()} == {
        name: package[name] for name in research.keys() & package.keys()
    }


def test_every_third_party_import_of_research_is_pinned():
    pinned = _pinned(REPO_DIR / "requirements.txt") | _pinned(
        REPO_DIR / "research/requirements.txt"
    )
    missing = {}
    for path in sorted((REPO_DIR / "research").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            else:
                continue
            for name in (n.partition(".")[0] for n in names):
                if name in sys.stdlib_module_names or name in ("dadt_ros", "research"):
                    continue
                if DISTRIBUTIONS.get(name, name).lower() not in pinned:
                    missing[name] = str(path.relative_to(REPO_DIR))
    assert missing == {}


def test_experiment_from_a_checkout_is_the_research_command(capsys):
    assert experiment_command.research_command() is not None
    parser = cli.build_parser()
    args = parser.parse_args(["experiment", "table1", "--out", "x", "--quick"])
    assert args.func.__module__ == "research.experiments.command"


def test_experiment_without_the_research_tree_is_one_clear_error(monkeypatch, capsys):
    monkeypatch.setattr(experiment_command, "RESEARCH_COMMAND", "no_research_here.command")
    assert experiment_command.research_command() is None
    assert cli.main(["experiment", "table1", "--out", "x"]) == 1
    error = capsys.readouterr().err
    assert error.startswith("dadt experiment: error: the experiments are not installed")
    assert "from a checkout" in error
