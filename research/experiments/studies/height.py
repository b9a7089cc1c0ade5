"""``height``: DADT with its teacher's cloud moved to the source sensor's mounting height (not in
the paper: the source model's largest gap to sim_waymo is the 0.58 m higher sensor)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.plans import direct_spec
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section, aggregate, stat_json
from research.experiments.tables import (
    METRIC_NAMES,
    gap_cells,
    honesty,
    present,
    row_data,
    stat_text,
    target_metrics,
    value,
)

HEIGHT_ROWS = (  # variant, label
    ("vanilla", "vanilla"),
    ("dadt", "DADT (teacher at the target sensor's height, as in the paper)"),
    ("dadt_height", "DADT, teacher moved to the source sensor's height"),
)


def height_settings(protocol: Protocol) -> list[tuple[str, int]]:
    """(target, frames) of the teacher-height study, most telling first: every target at the
    smallest count, then the larger ones (the real target only at its own counts)."""
    out = []
    for frames in sorted(protocol.height_frames):
        for name in protocol.height_targets:
            target = protocol.target(name)
            counts = target.frame_counts if target.kind == "real" else (frames,)
            out += [(name, n) for n in counts if (name, n) not in out]
    return out


def height_direct_specs(protocol: Protocol, name: str) -> list[CellSpec]:
    """The source model on ``name`` as it is (table1's / real's cell) and with every cloud
    moved to its own sensor's height (the shift estimated from the pool frames)."""
    seed = protocol.seeds[0]
    shifted = CellSpec(
        "height",
        name,
        "direct_height",
        0,
        seed,
        None,
        (name,),
        teacher_height="align",
        label="source model, clouds moved to its sensor's height",
    )
    return [direct_spec(protocol, "height", name), shifted]


def plan(protocol: Protocol) -> list[CellSpec]:
    """DADT with the teacher's cloud shifted to the source sensor's mounting height, against
    table1's (and real's) vanilla and DADT cells on the same frames; and the source model with
    and without the same shift."""
    direct = [s for name in protocol.height_targets for s in height_direct_specs(protocol, name)]
    return direct + [
        variant_spec("height", name, variant, frames, seed, label=label)
        for name, frames in height_settings(protocol)
        for seed in protocol.seeds
        for variant, label in HEIGHT_ROWS
    ]


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("height", "Teacher height: DADT's teacher seen from the source's mounting")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    section.add(
        "Not an experiment of the paper. DADT's teacher is meant to see the target scene as the "
        "source sensor would; PLBG gives it the source's beams, and here its cloud is also "
        "shifted in z so the road lies as far below it as below the source sensor (the target "
        "sensor's height estimated from the finetune frames, `dadt_ros.beams.mounting`; the "
        "source's from its profile, Pandar40 1.6 m). The student still sees the original cloud. "
        "Vanilla and DADT rows are table1's and real's cells on the same frames."
    )
    rows, gaps = [], {}
    for name, frames in height_settings(protocol):
        target = protocol.target(name)
        metrics = target_metrics(target)
        groups = {
            v: [s for s in specs if s.target == name and s.frames == frames and s.variant == v]
            for v, _ in HEIGHT_ROWS
        }
        shifts = [
            cells[s.key]["finetune"].get("teacher_z_shift")
            for s in groups["dadt_height"]
            if s.key in cells and cells[s.key].get("finetune")
        ]
        shift = aggregate(v for v in shifts if v is not None)
        data: dict[str, Any] = {"teacher_z_shift": stat_json(shift)}
        for variant, label in HEIGHT_ROWS:
            members = groups[variant]
            vs_vanilla = gap_cells(groups["vanilla"], members, cells, name, metrics.primary)
            vs_dadt = gap_cells(groups["dadt"], members, cells, name, metrics.primary)
            if variant == "dadt_height":
                gaps[f"{name} {frames} frames"] = vs_vanilla
            rows.append(
                [
                    f"{name}, {frames}",
                    label,
                    METRIC_NAMES[metrics.primary],
                    stat_text(members, cells, name, metrics.primary),
                    "-"
                    if variant == "vanilla"
                    else f"{vs_vanilla.text()} ({vs_vanilla.verdict()})",
                    "-" if variant == "vanilla" else vs_vanilla.wins_text(),
                    vs_dadt.text() if variant == "dadt_height" else "-",
                    f"{shift.text()} m"
                    if variant == "dadt_height" and shift.mean is not None
                    else "-",
                ]
            )
            data[variant] = row_data(members, groups["vanilla"], cells, name, metrics.primary)
        section.data[f"{name}/{frames}"] = data
    header = [
        "target, frames",
        "row",
        "metric",
        "mean ± std",
        "vs vanilla (> std?)",
        "wins vs vanilla (paired seeds)",
        "vs DADT",
        "teacher z shift",
    ]
    section.table("DADT by teacher height, mean ± std over seeds", header, rows)
    section.add(honesty("DADT with the teacher at the source's height", gaps))
    direct_rows = []
    for name in protocol.height_targets:
        metrics = target_metrics(protocol.target(name))
        plain, shifted = height_direct_specs(protocol, name)
        cell = cells.get(shifted.key)
        shift = None if cell is None else cell.get("eval_z_shift")
        direct_rows.append(
            [
                name,
                METRIC_NAMES[metrics.primary],
                stat_text([plain], cells, name, metrics.primary),
                stat_text([shifted], cells, name, metrics.primary),
                "-" if shift is None else f"{shift:+.3f} m",
            ]
        )
        section.data[f"{name}/direct"] = {
            "as_is": value(cells.get(plain.key), name, metrics.primary),
            "height_aligned": value(cell, name, metrics.primary),
            "z_shift": shift,
        }
    section.table(
        "The source model without finetuning, as is and with the clouds moved to its sensor's "
        "height",
        ["target", "metric", "as is", "height aligned", "shift"],
        direct_rows,
    )
    return section


EXPERIMENT = register(Experiment("height", 50, plan, report_section))
