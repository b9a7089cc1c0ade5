"""``ablation``: Paper Table III: PLBG, L_o and L_c switched off one at a time."""

from __future__ import annotations

from pathlib import Path

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section, aggregate
from research.experiments.tables import (
    METRIC_NAMES,
    by_seed,
    gap_cells,
    honesty,
    per_class_texts,
    present,
    row_data,
    stat_text,
    target_metrics,
)

ABLATION_ROWS = (  # variant, label, PLBG, L_o, L_c
    ("dadt", "full DADT", True, True, True),
    ("even_plbg", "even PLBG (paper's beam rule)", True, True, True),
    ("no_lc", "no L_c", True, True, False),
    ("no_lo", "no L_o", True, False, True),
    ("no_plbg", "no PLBG", False, True, True),
    ("vanilla", "vanilla", False, False, False),
)


def plan(protocol: Protocol) -> list[CellSpec]:
    target, frames = protocol.ablation_target, protocol.ablation_frames
    return [
        variant_spec("ablation", target, variant, frames, seed, label=label)
        for seed in protocol.seeds
        for variant, label, *_ in ABLATION_ROWS
    ]


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    from research.figures import FigureError, plot_ablation

    section = Section("ablation", "Table III: ablation of PLBG, L_o and L_c")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    name, target = protocol.ablation_target, protocol.target(protocol.ablation_target)
    metrics = target_metrics(target)
    section.add(f"{name}, {protocol.ablation_frames} frames, {METRIC_NAMES[metrics.primary]}.")
    groups = {v: [s for s in specs if s.variant == v] for v, *_ in ABLATION_ROWS}
    rows, bars, gaps = [], [], {}
    yes = {True: "✓", False: "✗"}
    for variant, label, plbg, lo, lc in ABLATION_ROWS:
        members = groups[variant]
        per_class = per_class_texts(members, cells, name, target)
        vs_full = gap_cells(groups["dadt"], members, cells, name, metrics.primary)
        vs_vanilla = gap_cells(groups["vanilla"], members, cells, name, metrics.primary)
        if variant != "vanilla":
            gaps[label] = vs_vanilla
        rows.append(
            [
                label,
                yes[plbg],
                yes[lo],
                yes[lc],
                *per_class,
                stat_text(members, cells, name, metrics.primary),
                vs_full.text() if variant != "dadt" else "-",
                f"{vs_vanilla.text()} ({vs_vanilla.verdict()})" if variant != "vanilla" else "-",
            ]
        )
        stat = aggregate(by_seed(members, cells, name, metrics.primary).values())
        if stat.mean is not None:
            bars.append((label, stat.mean, stat.std))
        section.data[variant] = row_data(members, groups["vanilla"], cells, name, metrics.primary)
    header = [
        "row",
        "PLBG",
        "L_o",
        "L_c",
        *[f"{metrics.per_class[0]} {c}" for c in target.classes if metrics.per_class],
        "mean",
        "vs full",
        "vs vanilla (> std?)",
    ]
    section.table("Ablation, mean ± std over seeds", header, rows)
    section.add(honesty("Each DADT variant", gaps))
    if bars:
        try:
            plot_ablation(
                bars, out_dir / "ablation.png", f"Ablation on {name}", xlabel=metrics.primary
            )
            section.add("![ablation](ablation.png)")
        except FigureError as error:
            section.add(f"(no ablation plot: {error})")
    return section


EXPERIMENT = register(Experiment("ablation", 30, plan, report_section))
