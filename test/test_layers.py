"""The package's import graph against the layers docs/architecture.md draws.

The layer table is read from the document itself, so the two cannot drift apart: every package
and top-level module of ``dadt_ros`` must be in it, a module imports only its own layer or lower
ones, neither modules nor packages import in a loop, only ``nodes``, ``bringup`` and
``commands/_ros_entry.py`` import rclpy, and nothing imports the checkout's ``research/`` tree but
the optional hook of ``commands/experiment.py``. Imports inside functions count too: a lazy import
is still a dependency, and the loops this test guards against were lazy ones. So does a
``"dadt_ros.x.y:function"`` string, as the adaptation manager names the tuner its worker imports,
and a string naming a module of research/. A module run as a child process (``-m``) is no import.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable
from pathlib import Path

import pytest

import dadt_ros
from dadt_ros.paths import REPO_DIR

PACKAGE_ROOT = Path(dadt_ros.__file__).resolve().parent
ARCHITECTURE = REPO_DIR / "docs" / "architecture.md"
RESEARCH_ROOT = REPO_DIR / "research"
#: Where rclpy may be imported: these packages, or exactly these modules.
ROS_IMPORTERS = ("dadt_ros.nodes", "dadt_ros.bringup", "dadt_ros.commands._ros_entry")
#: The one module that may reach into research/ (by name, where the tree exists).
RESEARCH_HOOK = "dadt_ros.commands.experiment"
#: Deliberate loops, each through one import inside a function: (importer, imported) -> why.
#: Every entry must still exist (a stale one fails), so the list only ever names real edges.
ALLOWED_EDGES: dict[tuple[str, str], str] = {}

#: ``"module:function"``, the form of a name that is imported at run time (``importlib``).
MODULE_STRING = re.compile(r"(?:dadt_ros|research)(?:\.\w+)+:\w+")
#: A module of research/ named in a string, as the hook of ``dadt experiment`` names it.
RESEARCH_STRING = re.compile(r"research(?:\.\w+)+")


def read_layers(text: str) -> dict[str, int]:
    """Package (first name under ``dadt_ros``) -> layer number, from the table of the
    document's "Layers" section: rows ``| <n> <name> | `pkg/`, `module` | ... |``."""
    section = text.split("\n## Layers", 1)[1].split("\n## ", 1)[0]
    layers: dict[str, int] = {}
    for line in section.splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if len(cells) < 2 or not re.match(r"\d+ ", cells[0]):
            continue
        number = int(cells[0].split()[0])
        for name in re.findall(r"`([^`]+)`", cells[1]):
            package = name.rstrip("/").removesuffix(".py")
            assert package not in layers, f"{package} is in two layers of the table"
            layers[package] = number
    return layers


LAYERS = read_layers(ARCHITECTURE.read_text(encoding="utf-8"))


def module_name(path: Path, root: Path = PACKAGE_ROOT) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_of(module: str) -> str:
    """``dadt_ros.data.kitti`` -> ``dadt_ros.data``; the root stays the root."""
    return ".".join(module.split(".")[:2])


def layer_of(module: str, layers: dict[str, int] = LAYERS) -> int | None:
    """The layer of ``module``'s package, or None when the table does not name it."""
    parts = module.split(".")
    return layers.get(parts[1]) if len(parts) > 1 else None


def imported_names(path: Path, root: Path, known: set[str] | None = None) -> set[str]:
    """Every dotted name ``path`` imports, at module level or in functions, and every string
    constant that names a module of this package or of research/. ``from pkg import x`` gives
    ``pkg.x`` when that is one of the ``known`` modules, else ``pkg`` (both without ``known``):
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
                if known is None:
                    names.update((base, submodule))
                else:
                    names.add(submodule if submodule in known else base)
        elif (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and (MODULE_STRING.fullmatch(node.value) or RESEARCH_STRING.fullmatch(node.value))
        ):
            names.add(node.value.partition(":")[0])
    return names


def imported_modules(path: Path, known: set[str], root: Path = PACKAGE_ROOT) -> set[str]:
    """dadt_ros modules ``path`` imports (see :func:`imported_names`)."""
    this = module_name(path, root)
    names = imported_names(path, root, known)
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


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The module graph collapsed onto packages (the package root, imported for its version
    only, left out)."""
    packages: dict[str, set[str]] = {}
    for module, targets in graph.items():
        source = package_of(module)
        if source == "dadt_ros":
            continue
        edges = packages.setdefault(source, set())
        edges.update(package_of(t) for t in targets if package_of(t) not in (source, "dadt_ros"))
    return packages


def unplaced(graph: dict[str, set[str]], layers: dict[str, int] = LAYERS) -> list[str]:
    """Packages and top-level modules that the table leaves out."""
    packages = {package_of(module) for module in graph} - {"dadt_ros"}
    return sorted(p for p in packages if layer_of(p, layers) is None)


def upward_imports(graph: dict[str, set[str]], layers: dict[str, int] = LAYERS) -> list[str]:
    found = []
    for module, targets in graph.items():
        own = layer_of(module, layers)
        for target in targets:
            theirs = layer_of(target, layers)
            # The package root only holds the version; everything may import it.
            if own is not None and theirs is not None and theirs > own:
                found.append(f"{module} (layer {own}) imports {target} (layer {theirs})")
    return sorted(found)


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan), each sorted."""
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


def importers_of(
    prefix: str, allowed: Iterable[str], root: Path = PACKAGE_ROOT
) -> dict[str, list[str]]:
    """Modules outside ``allowed`` (packages or modules) that import ``prefix`` or a name
    under it: module -> the names."""
    allowed = tuple(allowed)
    found: dict[str, list[str]] = {}
    for path in sorted(root.rglob("*.py")):
        module = module_name(path, root)
        if any(module == a or module.startswith(a + ".") for a in allowed):
            continue
        hits = sorted(
            n for n in imported_names(path, root) if n == prefix or n.startswith(prefix + ".")
        )
        if hits:
            found[module] = hits
    return found


def dangling_imports(tree: Path, package: Path = PACKAGE_ROOT) -> dict[str, list[str]]:
    """Modules of ``tree`` that import a module of ``package`` that does not exist: file ->
    the names."""
    known = {module_name(p, package) for p in package.rglob("*.py")}
    prefix = package.name + "."
    missing = {}
    for path in sorted(tree.rglob("*.py")):
        names = imported_names(path, tree, known)
        absent = sorted(n for n in names if n.startswith(prefix) and n not in known)
        if absent:
            missing[str(path.relative_to(tree.parent))] = absent
    return missing


# ------------------------------------------------------------------------------ the package


def test_the_table_places_every_package():
    assert LAYERS, f"no layer table found in {ARCHITECTURE}"
    assert unplaced(import_graph()) == [], "add these to the layer table of architecture.md"
    named = {f"dadt_ros.{name}" for name in LAYERS}
    assert named <= {package_of(m) for m in import_graph()}, "the table names a package no more"


def test_no_module_imports_a_layer_above_its_own():
    assert upward_imports(import_graph()) == []


def test_no_import_loops_between_modules():
    graph = import_graph()
    stale = [edge for edge in ALLOWED_EDGES if edge[1] not in graph.get(edge[0], set())]
    assert stale == [], "ALLOWED_EDGES names imports that no longer exist"
    for importer, imported in ALLOWED_EDGES:
        graph[importer] = graph[importer] - {imported}
    assert import_cycles(graph) == []


def test_no_import_loops_between_packages():
    graph = import_graph()
    for importer, imported in ALLOWED_EDGES:
        graph[importer] = graph[importer] - {imported}
    assert import_cycles(package_graph(graph)) == []


def test_only_the_ros_layers_import_rclpy():
    assert importers_of("rclpy", ROS_IMPORTERS) == {}


def test_the_package_never_imports_the_research_tree():
    assert importers_of("research", [RESEARCH_HOOK]) == {}


@pytest.mark.skipif(not RESEARCH_ROOT.is_dir(), reason="no research/ tree in this checkout")
def test_the_research_tree_imports_the_package_as_a_user_would():
    """research/ may import any module of dadt_ros (it sits above every layer), and every
    module it names exists (a module moved in dadt_ros must be moved in research/ too)."""
    assert dangling_imports(RESEARCH_ROOT) == {}


# ----------------------------------------------------------------------- the checks checked

SMALL_TABLE = """# Architecture

## Layers

| layer | packages | what |
| --- | --- | --- |
| 0 core | `core_a`, `core_b`, `sensors` | |
| 1 nodes | `nodes/` | |
| 2 entry points | `commands/`, `cli` | |

## Next
"""


def test_the_table_is_read_from_the_document():
    assert read_layers(SMALL_TABLE) == {
        "core_a": 0,
        "core_b": 0,
        "sensors": 0,
        "nodes": 1,
        "commands": 2,
        "cli": 2,
    }
    assert layer_of("dadt_ros.nodes.node", read_layers(SMALL_TABLE)) == 1
    assert layer_of("dadt_ros", read_layers(SMALL_TABLE)) is None


def test_the_checks_see_loops_upward_imports_and_strays(tmp_path):
    """Each check finds what it is for in a small package laid out like this one."""
    root = tmp_path / "dadt_ros"
    files = {
        "__init__.py": "",
        "core_a.py": "from dadt_ros import core_b\n",
        "core_b.py": "def f():\n    from .core_a import thing\n",
        "sensors.py": "TABLE = 'dadt_ros.data.frames:read'\nTAG = 'dadt_ros.nodes'\n",
        "data/__init__.py": "",
        "data/frames.py": "import rclpy\n",
        "nodes/__init__.py": "",
        "nodes/node.py": "def main():\n    from dadt_ros.commands.tool import run\n",
        "commands/__init__.py": "",
        "commands/tool.py": "from dadt_ros.nodes import node\nHOOK = 'research.command'\n",
    }
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    layers = read_layers(SMALL_TABLE)
    graph = import_graph(root)
    assert graph["dadt_ros.sensors"] == {"dadt_ros.data.frames"}
    assert unplaced(graph, layers) == ["dadt_ros.data"]
    assert import_cycles(graph) == [
        ["dadt_ros.commands.tool", "dadt_ros.nodes.node"],
        ["dadt_ros.core_a", "dadt_ros.core_b"],
    ]
    assert import_cycles(package_graph(graph)) == [
        ["dadt_ros.commands", "dadt_ros.nodes"],
        ["dadt_ros.core_a", "dadt_ros.core_b"],
    ]
    assert upward_imports(graph, layers) == [
        "dadt_ros.nodes.node (layer 1) imports dadt_ros.commands.tool (layer 2)"
    ]
    assert importers_of("rclpy", ["dadt_ros.nodes"], root) == {"dadt_ros.data.frames": ["rclpy"]}
    assert importers_of("research", [], root) == {"dadt_ros.commands.tool": ["research.command"]}
    assert importers_of("research", ["dadt_ros.commands.tool"], root) == {}
    research = tmp_path / "research"
    research.mkdir()
    (research / "study.py").write_text(
        "from dadt_ros.core_a import x\nfrom dadt_ros.gone import y\nfrom dadt_ros import nodes\n"
    )
    assert dangling_imports(research, root) == {"research/study.py": ["dadt_ros.gone"]}


@pytest.mark.parametrize(
    ("module", "layer"),
    [
        ("dadt_ros.boxes", 0),
        ("dadt_ros.sensors", 0),
        ("dadt_ros.data.bags", 1),
        ("dadt_ros.sim.cache", 1),
        ("dadt_ros.eval.runner", 2),
        ("dadt_ros.dadt.tuner", 3),
        ("dadt_ros.runtime.adaptation.manager", 4),
        ("dadt_ros.nodes.replay", 5),
        ("dadt_ros.bringup.graph", 6),
        ("dadt_ros.commands.replay", 7),
        ("dadt_ros.cli", 7),
    ],
)
def test_layers_follow_the_document(module, layer):
    assert layer_of(module) == layer
