"""``lambdas``: DADT with lambda_o = lambda_c below the paper's 1 (not in the paper: do the
regularisers outweigh L_det at this project's feature scale and budget?), and lambda chosen on
validation."""

from __future__ import annotations

from pathlib import Path

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section, aggregate, compare, gap_stats, stat_json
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
    value,
)

LAMBDA_ROWS = (  # variant, label, lambda_o = lambda_c
    ("vanilla", "vanilla", 0.0),
    ("dadt", "DADT, lambda 1 (paper)", 1.0),
    ("dadt_lambda_0.3", "DADT, lambda 0.3", 0.3),
    ("dadt_lambda_0.1", "DADT, lambda 0.1", 0.1),
)


def plan(protocol: Protocol) -> list[CellSpec]:
    """DADT with smaller lambda_o = lambda_c: do the regularisers outweigh L_det here?"""
    target, frames = protocol.lambda_target, protocol.lambda_frames
    return [
        variant_spec("lambdas", target, variant, frames, seed, label=label)
        for seed in protocol.seeds
        for variant, label, _ in LAMBDA_ROWS
    ]


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("lambdas", "Regulariser weight: DADT with lambda_o = lambda_c < 1")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    name, target = protocol.lambda_target, protocol.target(protocol.lambda_target)
    metrics = target_metrics(target)
    section.add(
        f"{name}, {protocol.lambda_frames} frames, {METRIC_NAMES[metrics.primary]}; the "
        "lambda-1 and vanilla rows are table1's cells. Not an experiment of the paper, which "
        "sets both lambdas to 1 by a grid search on its own features: L_o is an unnormalised "
        "L2 distance, so its size follows the BEV features' scale."
    )
    groups = {v: [s for s in specs if s.variant == v] for v, *_ in LAMBDA_ROWS}
    rows, gaps = [], {}
    for variant, label, _ in LAMBDA_ROWS:
        members = groups[variant]
        per_class = per_class_texts(members, cells, name, target)
        vs_vanilla = gap_cells(groups["vanilla"], members, cells, name, metrics.primary)
        if variant != "vanilla":
            gaps[label] = vs_vanilla
        rows.append(
            [
                label,
                *per_class,
                stat_text(members, cells, name, metrics.primary),
                f"{vs_vanilla.text()} ({vs_vanilla.verdict()})" if variant != "vanilla" else "-",
            ]
        )
        section.data[variant] = row_data(members, groups["vanilla"], cells, name, metrics.primary)
    header = [
        "row",
        *[f"{metrics.per_class[0]} {c}" for c in target.classes if metrics.per_class],
        "mean",
        "vs vanilla (> std?)",
    ]
    chosen = lambda_by_validation(groups, cells)
    if chosen:
        scores = {
            seed: value(cells.get(s.key), name, metrics.primary) for seed, s in chosen.items()
        }
        vs_vanilla = compare(by_seed(groups["vanilla"], cells, name, metrics.primary), scores)
        gaps[VALIDATION_LAMBDA_LABEL] = vs_vanilla
        picks = ", ".join(f"seed {seed}: {LAMBDA_OF[s.variant]:g}" for seed, s in chosen.items())
        rows.append(
            [
                f"{VALIDATION_LAMBDA_LABEL} ({picks})",
                *[
                    aggregate(
                        value(cells.get(s.key), name, f"{metrics.per_class[0]}/{c}")
                        for s in chosen.values()
                    ).text()
                    for c in target.classes
                    if metrics.per_class
                ],
                aggregate(scores.values()).text(),
                f"{vs_vanilla.text()} ({vs_vanilla.verdict()})",
            ]
        )
        section.data["lambda_by_validation"] = {
            "chosen": {str(seed): LAMBDA_OF[s.variant] for seed, s in chosen.items()},
            "stat": stat_json(aggregate(scores.values())),
            "vs_vanilla": gap_stats(
                by_seed(groups["vanilla"], cells, name, metrics.primary), scores
            ),
        }
    section.table("DADT by regulariser weight, mean ± std over seeds", header, rows)
    section.add(
        "The last row picks, for each seed, the lambda whose finetune scored best on its own "
        "validation part (frames held out of the finetune sample, never the evaluation frames). "
        "Taking the best of the rows above by their evaluation scores would be optimistic."
    )
    section.add(honesty("Each DADT row", gaps))
    return section


VALIDATION_LAMBDA_LABEL = "DADT, lambda chosen on validation"


LAMBDA_OF = {variant: weight for variant, _, weight in LAMBDA_ROWS}


def lambda_by_validation(groups: dict[str, list[CellSpec]], cells: Cells) -> dict[int, CellSpec]:
    """Per seed, the DADT cell (any lambda) with the best validation score; only seeds where
    every DADT lambda has finished, so a pending cell cannot change a pick later."""
    dadt = [v for v, _, weight in LAMBDA_ROWS if weight > 0]
    seeds = sorted({s.seed for v in dadt for s in groups[v]})
    chosen = {}
    for seed in seeds:
        candidates = [s for v in dadt for s in groups[v] if s.seed == seed]
        if not all(s.key in cells and cells[s.key].get("finetune") for s in candidates):
            continue
        chosen[seed] = max(candidates, key=lambda s: cells[s.key]["finetune"]["val_score"])
    return chosen


EXPERIMENT = register(Experiment("lambdas", 40, plan, report_section))
