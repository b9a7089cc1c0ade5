"""``figures``: the models behind Figs. 1, 3-5 (seed-0 table1 cells, kept on disk) and, once
they exist, the plots themselves (:mod:`research.experiments.figure_run`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from research.experiments.cells import CellRunner, CellSpec
from research.experiments.figure_run import FIGURES_FILE, make_figures, section_figures
from research.experiments.plans import figure_models
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section


def plan(protocol: Protocol) -> list[CellSpec]:
    return list(figure_models(protocol).values())


def report_section(
    protocol: Protocol, cells: Cells, out_dir: Path, info: dict[str, Any]
) -> Section:
    """The figures made so far (``figures.json``), not the cells: the plots hold the results."""
    path = out_dir / FIGURES_FILE
    figures = json.loads(path.read_text()) if path.is_file() else None
    return section_figures(protocol, out_dir, figures or None)


def draw(runner: CellRunner, protocol: Protocol, out_dir: Path, force: bool) -> None:
    make_figures(runner, protocol, out_dir, force)


EXPERIMENT = register(Experiment("figures", 80, plan, report_section, after_cells=draw))
