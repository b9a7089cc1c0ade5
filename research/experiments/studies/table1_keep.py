"""``table1_keep``: Tables I/II again, with what a user gets from ``dadt finetune``: both
methods keep the source model's head and train with the tuner's own rules. The paper's rows
(a new head, :data:`~research.experiments.cells.PAPER_RULES`) are ``table1``'s."""

from __future__ import annotations

from pathlib import Path

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.plans import direct_spec, table1_targets
from research.experiments.protocol import VAL_FRACTION, Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section
from research.experiments.tables import present, sweep

PAIR = ("vanilla_keep", "dadt_keep")


def plan(protocol: Protocol) -> list[CellSpec]:
    """Direct transfer (table1's cells, copied) and both methods per frame count and seed,
    seeds outermost so an interrupted run has whole seeds."""
    names = table1_targets(protocol)
    specs = [direct_spec(protocol, "table1_keep", name) for name in names]
    for seed in protocol.seeds:
        for name in names:
            for frames in protocol.target(name).frame_counts:
                specs += [variant_spec("table1_keep", name, v, frames, seed, label=v) for v in PAIR]
    return specs


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("table1_keep", "Table I/II with the pre-trained head kept (the defaults)")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    section.add(
        "The same frames, seeds and held-out sets as Table I/II, finetuned as `dadt finetune` "
        "does by default: the source model's head kept, the checkpoint rule auto (the last "
        f"checkpoint when fewer than 5 frames validate), {VAL_FRACTION:.0%} of the frames "
        "validating, DADT's teacher at the source sensor's height where a road is seen. The "
        "bar is the direct-transfer row: a default that scores below it leaves the user worse "
        "off than not finetuning."
    )
    for name in table1_targets(protocol):
        counts = protocol.target(name).frame_counts
        sweep(section, protocol, cells, name, specs, out_dir, counts, PAIR, "head kept")
    return section


EXPERIMENT = register(Experiment("table1_keep", 15, plan, report_section))
