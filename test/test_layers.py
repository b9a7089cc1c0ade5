"""The package's import graph: no module reaches a layer above its own, and no import loops.

Layers, lowest first, follow the package layout: the ROS-free core (every module not named
below), ``nodes`` (ROS glue), ``bringup`` (supervises processes made of nodes), ``commands``
(one module per ``dadt`` subcommand) and ``cli``. Imports inside functions count too: a lazy
import is still a dependency, and the loops this test guards against were lazy ones.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import dadt_ros

PACKAGE_ROOT = Path(dadt_ros.__file__).resolve().parent
LAYERS = ("core", "nodes", "bringup", "commands", "cli")  # lowest first
#: Deliberate loops, each through one import inside a function: (importer, imported) -> why.
#: Every entry must still exist (a stale one fails), so the list only ever names real edges.
ALLOWED_EDGES: dict[tuple[str, str], str] = {}


def module_name(path: Path, root: Path = PACKAGE_ROOT) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in LAYERS[1:]:
        return parts[1]
    return "core"


def imported_modules(path: Path, known: set[str], root: Path = PACKAGE_ROOT) -> set[str]:
    """dadt_ros modules ``path`` imports. ``from pkg import mod`` counts as ``pkg.mod`` alone:
    a package's ``__init__`` that gathers its modules' names is no dependency of theirs."""
    this = module_name(path, root)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                names.add(submodule if submodule in known else base)
    found = set()
    for name in names:
        while name and name not in known:
            name = name.rpartition(".")[0]
        if name and name != this:
            found.add(name)
    return found


def import_graph(root: Path = PACKAGE_ROOT) -> dict[str, set[str]]:
    paths = {module_name(p, root): p for p in root.rglob("*.py")}
    known = set(paths)
    return {name: imported_modules(path, known, root) for name, path in paths.items()}


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    return sorted(
        f"{module} ({layer_of(module)}) imports {target} ({layer_of(target)})"
        for module, targets in graph.items()
        for target in targets
        # The package root only holds the version; everything may import it.
        if target != "dadt_ros" and rank[layer_of(target)] > rank[layer_of(module)]
    )


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        for target in graph.get(module, ()):
            if target not in index:
                visit(target)
                low[module] = min(low[module], low[target])
            elif target in stack:
                low[module] = min(low[module], index[target])
        if low[module] == index[module]:
            component = []
            while True:
                top = stack.pop()
                component.append(top)
                if top == module:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return sorted(cycles)


def test_no_module_imports_a_layer_above_its_own():
    assert upward_imports(import_graph()) == []


def test_no_import_loops():
    graph = import_graph()
    stale = [edge for edge in ALLOWED_EDGES if edge[1] not in graph.get(edge[0], set())]
    assert stale == [], "ALLOWED_EDGES names imports that no longer exist"
    for importer, imported in ALLOWED_EDGES:
        graph[importer] = graph[importer] - {imported}
    assert import_cycles(graph) == []


def test_the_checks_see_loops_and_upward_imports(tmp_path):
    """Both checks find what they are for in a small package laid out like this one."""
    root = tmp_path / "dadt_ros"
    files = {
        "__init__.py": "",
        "core_a.py": "from dadt_ros import core_b\n",
        "core_b.py": "def f():\n    from .core_a import thing\n",
        "nodes/__init__.py": "",
        "nodes/node.py": "def main():\n    from dadt_ros.commands.tool import run\n",
        "commands/__init__.py": "",
        "commands/tool.py": "from dadt_ros.nodes import node\n",
    }
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    graph = import_graph(root)
    assert import_cycles(graph) == [
        ["dadt_ros.commands.tool", "dadt_ros.nodes.node"],
        ["dadt_ros.core_a", "dadt_ros.core_b"],
    ]
    assert upward_imports(graph) == [
        "dadt_ros.nodes.node (nodes) imports dadt_ros.commands.tool (commands)"
    ]


@pytest.mark.parametrize(
    ("module", "layer"),
    [
        ("dadt_ros.data.bags", "core"),
        ("dadt_ros.nodes.replay", "nodes"),
        ("dadt_ros.bringup.graph", "bringup"),
        ("dadt_ros.commands.replay", "commands"),
        ("dadt_ros.cli", "cli"),
    ],
)
def test_layers_follow_the_package_layout(module, layer):
    assert layer_of(module) == layer
