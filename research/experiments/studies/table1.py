"""``table1``: Paper Tables I (Waymo) and II (KITTI): AP vs labelled target frames, vanilla vs
DADT, on the simulated targets."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.plans import direct_spec, figure_models, table1_targets
from research.experiments.protocol import VAL_FRACTION, Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section
from research.experiments.tables import (
    present,
    sweep,
)


def plan(protocol: Protocol) -> list[CellSpec]:
    kept = {s.key for s in figure_models(protocol).values()}
    specs = [direct_spec(protocol, "table1", name) for name in table1_targets(protocol)]
    for name in table1_targets(protocol):
        for frames in protocol.target(name).frame_counts:
            for seed in protocol.seeds:
                for variant in ("vanilla", "dadt"):
                    spec = variant_spec("table1", name, variant, frames, seed, label=variant)
                    specs.append(replace(spec, keep_checkpoint=spec.key in kept))
    return specs


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("table1", "Table I/II: AP vs labelled target frames (vanilla vs DADT)")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    section.add(
        "Paper Tables I (Waymo) and II (KITTI): each row finetunes the source model on N frames "
        "sampled from the target's pool (one sample per seed, the same for both methods; the "
        f"tuner validates on {VAL_FRACTION:.0%} of them) and evaluates on the held-out frames."
    )
    for name in table1_targets(protocol):
        sweep(section, protocol, cells, name, specs, out_dir, protocol.target(name).frame_counts)
    return section


EXPERIMENT = register(Experiment("table1", 10, plan, report_section))
