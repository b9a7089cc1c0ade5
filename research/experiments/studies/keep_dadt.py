"""``keep_dadt``: DADT's own settings when the head is kept. At the kept head's rate (2e-4)
``table1_keep`` found DADT's Car 3D AP below vanilla's on both simulated targets while its BEV
AP kept up, so the loss is in the boxes' height and size more than in finding the cars. Two
candidate causes, each one row:

- the teacher's cloud moved to the source sensor's mounting height (``teacher_height auto``):
  the student is pulled towards features of a cloud 0.1-0.6 m off its own;
- lambda_o = lambda_c = 1 holding the student's BEV features to the source's where the target
  needs them to move.

Measured on the simulated targets only, at the ``lambdas`` study's frame count; the vanilla and
default-DADT rows are ``table1_keep``'s cells."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.plans import table1_targets
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section
from research.experiments.tables import (
    METRIC_NAMES,
    gap_cells,
    honesty,
    present,
    row_data,
    stat_text,
    target_metrics,
)

#: variant, what it changes (its row reads "DADT, <that>"), options over ``dadt_keep``'s, and
#: whether it runs on every target (else only on the lambdas study's target). The teacher and
#: lambda-0.3 rows run on both: the teacher's shift is 0.13 m on sim_kitti and 0.58 m on
#: sim_waymo, where DADT's Car 3D AP trails most.
ROWS: tuple[tuple[str, str, dict[str, Any], bool], ...] = (
    ("dadt_keep", "defaults (lambda 1, teacher auto)", {}, True),
    ("dadt_keep_teacher_off", "teacher at the target's height", {"teacher_height": "off"}, True),
    ("dadt_keep_lambda0.3", "lambda 0.3", {"lambda_o": 0.3, "lambda_c": 0.3}, True),
    ("dadt_keep_lambda0.1", "lambda 0.1", {"lambda_o": 0.1, "lambda_c": 0.1}, False),
)
CAR_BOX_METRICS = ("kitti_3d_mod/Car", "kitti_bev_mod/Car")


def targets_of(protocol: Protocol, everywhere: bool) -> list[str]:
    return list(table1_targets(protocol)) if everywhere else [protocol.lambda_target]


def plan(protocol: Protocol) -> list[CellSpec]:
    """Per seed and target, vanilla and each DADT row that runs there."""
    frames, specs = protocol.lambda_frames, []
    for seed in protocol.seeds:
        for name in table1_targets(protocol):
            specs.append(variant_spec("keep_dadt", name, "vanilla_keep", frames, seed))
            for variant, label, options, everywhere in ROWS:
                if name in targets_of(protocol, everywhere):
                    specs.append(
                        variant_spec(
                            "keep_dadt",
                            name,
                            variant,
                            frames,
                            seed,
                            base="dadt_keep",
                            label=f"DADT, {label}",
                            **options,
                        )
                    )
    return specs


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("keep_dadt", "DADT's settings with the head kept")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    section.add(
        f"{protocol.lambda_frames} frames, the head kept and the tuner's other rules. The "
        "vanilla and default-DADT rows are `table1_keep`'s cells. Car 3D and BEV are KITTI "
        "moderate AP R40 on both targets: where 3D falls and BEV does not, the boxes' height "
        "and size are off, not the cars missed."
    )
    for name in table1_targets(protocol):
        target = protocol.target(name)
        metrics = target_metrics(target)
        here = [s for s in specs if s.target == name]
        vanilla = [s for s in here if s.variant == "vanilla_keep"]
        header = ["row", "mean", "Car 3D", "Car BEV", "vs vanilla (> std?)"]
        rows = [
            ["vanilla", stat_text(vanilla, cells, name, metrics.primary)]
            + [stat_text(vanilla, cells, name, m) for m in CAR_BOX_METRICS]
            + ["-"]
        ]
        gaps, data = {}, {}
        for variant, label, _, _ in ROWS:
            members = [s for s in here if s.variant == variant]
            if not members:
                continue
            gap = gap_cells(vanilla, members, cells, name, metrics.primary)
            gaps[label] = gap
            data[variant] = row_data(members, vanilla, cells, name, metrics.primary)
            rows.append(
                [f"DADT, {label}", stat_text(members, cells, name, metrics.primary)]
                + [stat_text(members, cells, name, m) for m in CAR_BOX_METRICS]
                + [f"{gap.text()} ({gap.verdict()})"]
            )
        section.data[name] = data
        section.table(f"{name}: {METRIC_NAMES[metrics.primary]}", header, rows)
        section.add(honesty(f"On {name}, DADT", gaps))
    return section


EXPERIMENT = register(Experiment("keep_dadt", 18, plan, report_section))
