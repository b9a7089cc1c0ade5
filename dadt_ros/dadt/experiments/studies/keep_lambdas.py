"""``keep_lambdas``: DADT's regulariser weights when the head is kept. At the kept head's rate
(2e-4) vanilla forgets little, and ``table1_keep`` found DADT's Car AP below vanilla's on
sim_kitti: lambda_o = lambda_c = 1 may hold the student's BEV features to the source's where the
target needs them to move. Smaller weights pull less. Measured on the simulated target only, at
the ``lambdas`` study's frame count; the vanilla and lambda-1 rows are ``table1_keep``'s cells."""

from __future__ import annotations

from pathlib import Path

from dadt_ros.dadt.experiments.cells import CellSpec, variant_spec
from dadt_ros.dadt.experiments.plans import direct_spec
from dadt_ros.dadt.experiments.protocol import Protocol
from dadt_ros.dadt.experiments.registry import Cells, Experiment, register
from dadt_ros.dadt.experiments.report import Section
from dadt_ros.dadt.experiments.tables import (
    METRIC_NAMES,
    gap_cells,
    honesty,
    per_class_texts,
    present,
    row_data,
    stat_text,
    target_metrics,
)

LAMBDAS = (1.0, 0.3, 0.1)  # lambda_o = lambda_c; 1 is the paper's and the tuner's default


def variant_name(lam: float) -> str:
    """At lambda 1, ``table1_keep``'s own variant (its cells shared)."""
    return "dadt_keep" if lam == 1.0 else f"dadt_keep_lambda{lam:g}"


def plan(protocol: Protocol) -> list[CellSpec]:
    """Direct transfer, then per seed vanilla and DADT at each weight."""
    target, frames = protocol.lambda_target, protocol.lambda_frames
    specs = [direct_spec(protocol, "keep_lambdas", target)]
    for seed in protocol.seeds:
        specs.append(variant_spec("keep_lambdas", target, "vanilla_keep", frames, seed))
        for lam in LAMBDAS:
            specs.append(
                variant_spec(
                    "keep_lambdas",
                    target,
                    variant_name(lam),
                    frames,
                    seed,
                    base="dadt_keep",
                    lambda_o=lam,
                    lambda_c=lam,
                    label=f"DADT, lambda {lam:g}",
                )
            )
    return specs


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("keep_lambdas", "Regulariser weight of DADT with the head kept")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    name, target = protocol.lambda_target, protocol.target(protocol.lambda_target)
    metrics = target_metrics(target)
    section.add(
        f"{name}, {protocol.lambda_frames} frames, {METRIC_NAMES[metrics.primary]}, the head "
        "kept and the tuner's other rules; lambda_o = lambda_c. The vanilla and lambda-1 rows "
        "are `table1_keep`'s cells."
    )
    direct = [s for s in specs if s.method is None]
    vanilla = [s for s in specs if s.variant == "vanilla_keep"]
    rows = [
        ["direct transfer", *per_class_texts(direct, cells, name, target)]
        + [stat_text(direct, cells, name, metrics.primary), "-"],
        ["vanilla", *per_class_texts(vanilla, cells, name, target)]
        + [stat_text(vanilla, cells, name, metrics.primary), "-"],
    ]
    gaps = {}
    for lam in LAMBDAS:
        members = [s for s in specs if s.variant == variant_name(lam)]
        gap = gap_cells(vanilla, members, cells, name, metrics.primary)
        gaps[f"lambda {lam:g}"] = gap
        section.data[variant_name(lam)] = {
            "lambda": lam,
            **row_data(members, vanilla, cells, name, metrics.primary),
        }
        rows.append(
            [
                f"DADT, lambda {lam:g}",
                *per_class_texts(members, cells, name, target),
                stat_text(members, cells, name, metrics.primary),
                f"{gap.text()} ({gap.verdict()})",
            ]
        )
    header = [
        "row",
        *[f"{metrics.per_class[0]} {c}" for c in target.classes if metrics.per_class],
        "mean",
        "vs vanilla (> std?)",
    ]
    section.table("DADT with the head kept, by regulariser weight", header, rows)
    section.add(honesty("DADT", gaps))
    return section


EXPERIMENT = register(Experiment("keep_lambdas", 18, plan, report_section))
