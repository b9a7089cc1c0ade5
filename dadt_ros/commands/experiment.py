"""``dadt experiment``: the paper's experiments, which live in the checkout's ``research/`` tree.

The experiments, their studies, reports and figures are not part of the installed package: they
import :mod:`dadt_ros` as any user would (``research/experiments/command.py`` holds this
command's parser and handler). From a checkout the command is that module's; where ``research``
cannot be imported (an installed package) ``dadt experiment`` says so and exits 1. The tree is
loaded by name at run time, so no ``dadt_ros`` module imports the layer above it.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType

from dadt_ros.paths import REPO_DIR, in_checkout

#: The module of ``research/`` that defines the command.
RESEARCH_COMMAND = "research.experiments.command"


def research_command() -> ModuleType | None:
    """The research tree's command module, or None where there is no research tree.

    Run from the checkout root (``python -m dadt_ros.cli``, tests) the tree is on the import
    path already; the ``dadt`` console script of an editable install finds it beside
    ``dadt_ros/`` (:func:`dadt_ros.paths.in_checkout`).
    """
    research_here = in_checkout() and (REPO_DIR / "research" / "__init__.py").is_file()
    if research_here and str(REPO_DIR) not in sys.path:
        sys.path.append(str(REPO_DIR))  # after site-packages: never shadows a package
    try:
        return importlib.import_module(RESEARCH_COMMAND)
    except ModuleNotFoundError as exc:
        if exc.name is not None and (
            exc.name == "research" or RESEARCH_COMMAND.startswith(exc.name + ".")
        ):
            return None
        raise  # the tree is there but something it needs is not: show what


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt experiment``: the research tree's parser, or one that explains its absence."""
    command = research_command()
    if command is not None:
        command.register(subparsers)
        return
    parser = subparsers.add_parser(
        "experiment",
        help="reproduce the paper's experiments (needs a checkout: research/)",
        description="The paper's experiments live in the research/ tree of a dadt_ros checkout, "
        "which is not installed with the package.",
    )
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """Without the research tree: a clear error (``dadt experiment: error: ...``, exit 1)."""
    raise ValueError(
        "the experiments are not installed with dadt_ros: run `dadt experiment` from a checkout "
        f"of the repository (its research/ tree; {RESEARCH_COMMAND} is not importable here)"
    )
