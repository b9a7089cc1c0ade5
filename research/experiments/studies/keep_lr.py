"""``keep_lr``: the peak learning rate of a finetune that keeps the pre-trained head. At the
tuner's first default (2e-3, near the pre-training peak of 3e-3) ``table1_keep`` found sim_kitti's
Car AP doubled and its Pedestrian AP collapsed: forgetting. Lower rates move the weights less.
Measured on the simulated target only, at its smallest frame count, where forgetting is worst;
the default is chosen from this table, never from the real frames."""

from __future__ import annotations

from pathlib import Path

from research.experiments.cells import USER_DEFAULTS_HASHED_FROM, CellSpec, variant_spec
from research.experiments.plans import direct_spec
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section, aggregate
from research.experiments.tables import (
    METRIC_NAMES,
    by_seed,
    per_class_texts,
    present,
    stat_text,
    target_metrics,
    value,
)

TARGET = "sim_kitti"
LEARNING_RATES = (2e-3, 5e-4, 2e-4)
METHODS = (("vanilla_keep", "vanilla"), ("dadt_keep", "DADT"))


def variant_name(base: str, lr: float) -> str:
    """At the rate the first kept-head cells trained with, their own variant (cells shared)."""
    return base if lr == USER_DEFAULTS_HASHED_FROM["lr"] else f"{base}_lr{lr:g}"


def frames_of(protocol: Protocol) -> int:
    return protocol.target(TARGET).frame_counts[0]


def plan(protocol: Protocol) -> list[CellSpec]:
    """Direct transfer, then per seed each rate (highest first) for both methods."""
    frames = frames_of(protocol)
    specs = [direct_spec(protocol, "keep_lr", TARGET)]
    for seed in protocol.seeds:
        for lr in LEARNING_RATES:
            for base, label in METHODS:
                name = variant_name(base, lr)
                specs.append(
                    variant_spec(
                        "keep_lr", TARGET, name, frames, seed, base=base, lr=lr, label=label
                    )
                )
    return specs


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("keep_lr", "Learning rate of a finetune with the head kept")
    specs = plan(protocol)
    section.cells = present(specs, cells)
    target = protocol.target(TARGET)
    metrics = target_metrics(target)
    direct = [s for s in specs if s.method is None]
    bar = value(cells.get(direct[0].key), TARGET, metrics.primary)
    section.add(
        f"{TARGET}, {frames_of(protocol)} frames, {METRIC_NAMES[metrics.primary]}, the head "
        "kept and the tuner's other rules (`table1_keep`'s cells at 2e-3). The bar is direct "
        "transfer: a rate whose finetune scores below it leaves the user worse off."
    )
    header = [
        "row",
        "peak lr",
        *[f"{metrics.per_class[0]} {c}" for c in target.classes if metrics.per_class],
        "mean",
        *[METRIC_NAMES[m] for m in metrics.secondary],
        "vs direct",
    ]
    rows = [
        [
            "direct transfer",
            "-",
            *per_class_texts(direct, cells, TARGET, target),
            stat_text(direct, cells, TARGET, metrics.primary),
            *[stat_text(direct, cells, TARGET, m) for m in metrics.secondary],
            "-",
        ]
    ]
    for base, label in METHODS:
        for lr in LEARNING_RATES:
            members = [s for s in specs if s.variant == variant_name(base, lr)]
            mean = aggregate(by_seed(members, cells, TARGET, metrics.primary).values()).mean
            vs_direct = None if mean is None or bar is None else mean - bar
            section.data[variant_name(base, lr)] = {"lr": lr, "vs_direct": vs_direct}
            rows.append(
                [
                    label,
                    f"{lr:g}",
                    *per_class_texts(members, cells, TARGET, target),
                    stat_text(members, cells, TARGET, metrics.primary),
                    *[stat_text(members, cells, TARGET, m) for m in metrics.secondary],
                    "pending" if vs_direct is None else f"{vs_direct:+.2f}",
                ]
            )
    section.table("Finetunes with the head kept, by peak learning rate", header, rows)
    return section


EXPERIMENT = register(Experiment("keep_lr", 17, plan, report_section))
