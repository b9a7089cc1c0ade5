"""``real``: The table1 sweep on real KITTI 0005, Car only, next to the devkit's R40 ceiling."""

from __future__ import annotations

from pathlib import Path

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.plans import direct_spec
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section
from research.experiments.tables import (
    present,
    sweep,
)


def plan(protocol: Protocol) -> list[CellSpec]:
    name = next(t.name for t in protocol.targets if t.kind == "real")
    return [direct_spec(protocol, "real", name)] + [
        variant_spec("real", name, variant, frames, seed, label=variant)
        for frames in protocol.target(name).frame_counts
        for seed in protocol.seeds
        for variant in ("vanilla", "dadt")
    ]


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("real", "Real KITTI 0005: Car AP vs labelled frames (vanilla vs DADT)")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    name = specs[0].target
    counts = info.get(name, {}).get("class_counts", {})
    if counts:
        rows = [[part, ", ".join(f"{k} {v}" for k, v in c.items())] for part, c in counts.items()]
        section.table("Objects per part (label files)", ("part", "objects"), rows)
    section.add(
        "Split by time in blocks of 11 frames (even blocks finetune, odd blocks evaluate); Cars "
        "enter the view only from frame 109, so both parts hold few Cars. KITTI's devkit caps "
        "AP R40 at (N-1)/40 for N <= 40 ground truths: the oracle ceiling column is the AP of "
        "the ground truth itself on the evaluation part. Vans are ignored for Car in training "
        "and in scoring."
    )
    sweep(section, protocol, cells, name, specs, out_dir, protocol.target(name).frame_counts)
    cars = [c["train"]["frames_with_car"] for c in section.cells if c.get("train")]
    if cars:
        section.add(
            f"Finetune samples hold {min(cars)}-{max(cars)} frames with a Car "
            f"({sum(c == 0 for c in cars)} cells had none)."
        )
    return section


EXPERIMENT = register(Experiment("real", 20, plan, report_section, skip_without_data=True))
