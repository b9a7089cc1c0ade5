"""Experiments found by name, as model components are (:mod:`dadt_ros.models.registry`).

An experiment is a module under :mod:`research.experiments.studies` that registers one
:class:`Experiment`: which cells it runs (``plan``), the report section it builds from the stored
cells (``report_section``), and optional hooks. Its ``position`` orders ``all`` and the report.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from research.experiments.cells import CellRunner, CellSpec
    from research.experiments.protocol import Protocol
    from research.experiments.report import Section

Cells = dict[str, dict[str, Any]]
"""Stored cells by key, as :class:`~research.experiments.cells.CellStore` returns them."""


@dataclass(frozen=True)
class Experiment:
    """``after_cells(runner, protocol, out_dir, force)``: run by one worker once every cell of
    the plan is there (the figures are drawn so). ``skip_without_data``: in a run of several
    experiments, missing input data (:class:`FileNotFoundError`) skips this one instead of
    ending the run (real KITTI is not on every machine)."""

    name: str
    position: int
    plan: Callable[[Protocol], list[CellSpec]]
    report_section: Callable[[Protocol, Cells, Path, dict[str, Any]], Section]
    after_cells: Callable[[CellRunner, Protocol, Path, bool], None] | None = None
    skip_without_data: bool = False


_EXPERIMENTS: dict[str, Experiment] = {}


def register(experiment: Experiment) -> Experiment:
    """Add ``experiment``; a name or a position used twice is a :class:`ValueError`."""
    if experiment.name in _EXPERIMENTS:
        raise ValueError(f"experiment {experiment.name!r} is registered twice")
    taken = {e.position: e.name for e in _EXPERIMENTS.values()}
    if experiment.position in taken:
        raise ValueError(
            f"experiments {taken[experiment.position]!r} and {experiment.name!r} share position "
            f"{experiment.position}"
        )
    _EXPERIMENTS[experiment.name] = experiment
    return experiment


def experiments() -> dict[str, Experiment]:
    """Every registered experiment by name, in their order. Importing
    :mod:`research.experiments.studies` registers the project's own, as importing the model
    components registers theirs: this module imports none of them, so it has no import loop."""
    return dict(sorted(_EXPERIMENTS.items(), key=lambda item: item[1].position))


def get(name: str) -> Experiment:
    """The experiment called ``name``; :class:`ValueError` naming the known ones otherwise."""
    known = experiments()
    if name not in known:
        raise ValueError(f"unknown experiment {name!r}; choose from {list(known)}")
    return known[name]
