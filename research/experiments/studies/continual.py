"""``continual``: Paper Table IV: A = sim_waymo with EMA, then B = sim_kitti."""

from __future__ import annotations

from pathlib import Path

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section, aggregate, stat_json
from research.experiments.tables import (
    by_seed,
    gap_cells,
    honesty,
    present,
    stat_text,
    target_metrics,
)


def continual_specs(protocol: Protocol) -> dict[str, list[CellSpec]]:
    """Rows of the continual table, each a list over seeds (dependencies come first)."""
    a, b, frames = protocol.continual_a, protocol.continual_b, protocol.continual_frames
    ema = protocol.continual_ema
    both = (b, a)
    rows: dict[str, list[CellSpec]] = {k: [] for k in CONTINUAL_ROWS}
    rows["direct"].append(
        CellSpec(
            "continual",
            b,
            "direct_source",
            0,
            protocol.seeds[0],
            None,
            both,
            label="direct transfer (source model)",
        )
    )
    for seed in protocol.seeds:
        for method in ("vanilla", "dadt"):
            first = variant_spec(
                "continual",
                a,
                f"{method}_ema",
                frames,
                seed,
                base=method,
                ema_decay=ema,
                eval_targets=both,
                keep_checkpoint=True,
                label=f"{method} on A (EMA)",
            )
            second = variant_spec(
                "continual",
                b,
                f"{method}_a_then_b",
                frames,
                seed,
                base=method,
                ema_decay=ema,
                head="keep",
                init=first.key,
                eval_targets=both,
                label=f"{method} A->B (EMA)",
            )
            rows[f"{method}_a"].append(first)
            rows[f"{method}_ab"].append(second)
        rows["vanilla_b"].append(
            variant_spec("continual", b, "vanilla", frames, seed, label="vanilla on B")
        )
    return rows


CONTINUAL_ROWS = {
    "direct": "direct transfer: source model on B, no finetuning",
    "vanilla_a": "A only: vanilla on A (EMA), no B training",
    "dadt_a": "A only: DADT on A (EMA), no B training",
    "vanilla_b": "vanilla on B (from the source model)",
    "vanilla_ab": "vanilla A->B (EMA), control",
    "dadt_ab": "DADT A->B (EMA)",
}


def plan(protocol: Protocol) -> list[CellSpec]:
    rows = continual_specs(protocol)
    return [
        *rows["direct"],
        *rows["vanilla_a"],
        *rows["dadt_a"],
        *rows["vanilla_b"],
        *rows["vanilla_ab"],
        *rows["dadt_ab"],
    ]


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("continual", "Table IV: continual finetuning A -> B")
    rows_specs = continual_specs(protocol)
    section.cells = present(plan(protocol), cells)
    a, b = protocol.continual_a, protocol.continual_b
    a_metric = target_metrics(protocol.target(a)).primary
    steps_kept = protocol.continual_ema**protocol.steps
    warm = min(protocol.continual_ema, (1 + protocol.steps) / (10 + protocol.steps))
    section.add(
        f"A = {a}, B = {b}, {protocol.continual_frames} frames each; EMA decay "
        f"{protocol.continual_ema} in both stages; the B stage of A->B keeps A's head. Columns "
        f"for B: Car 3D AP R40 per difficulty and the class mean; for A: {a_metric} (forgetting)."
        f" Note: the tuner's EMA warms up (decay min({protocol.continual_ema}, (1 + t) / "
        f"(10 + t)) at step t), so by step {protocol.steps} its decay is {warm:.3f}: it follows "
        "the last few dozen steps, and in the B stage it does not keep A's weights (the "
        f"forgetting column). Without the warm-up it would still hold {100 * steps_kept:.0f} % "
        "of its starting weights and barely learn B: at this step budget neither is the "
        "paper's slow EMA."
    )
    header = [
        "row",
        "B Car easy",
        "B Car moderate",
        "B Car hard",
        "B mAP moderate",
        f"A {a_metric}",
    ]
    rows = []
    for key, label in CONTINUAL_ROWS.items():
        members = rows_specs[key]
        rows.append(
            [label]
            + [stat_text(members, cells, b, f"kitti_3d_{d}/Car") for d in ("easy", "mod", "hard")]
            + [stat_text(members, cells, b, "kitti_3d_mod_map")]
            + [stat_text(members, cells, a, a_metric) if a in members[0].eval_targets else "-"]
        )
        section.data[key] = {
            "B_kitti_3d_mod_map": stat_json(
                aggregate(by_seed(members, cells, b, "kitti_3d_mod_map").values())
            ),
            "A_" + a_metric: stat_json(aggregate(by_seed(members, cells, a, a_metric).values())),
        }
    section.table("Continual finetuning, mean ± std over seeds", header, rows)
    gaps = {
        "vs vanilla on B": gap_cells(
            rows_specs["vanilla_b"], rows_specs["dadt_ab"], cells, b, "kitti_3d_mod_map"
        ),
        "vs vanilla A->B": gap_cells(
            rows_specs["vanilla_ab"], rows_specs["dadt_ab"], cells, b, "kitti_3d_mod_map"
        ),
    }
    section.table(
        "DADT A->B against the baselines on B (mAP moderate)",
        ("comparison", "gap", "gap > seeds' std?", "DADT wins (paired seeds)"),
        [[k, g.text(), g.verdict(), g.wins_text()] for k, g in gaps.items()],
    )
    section.data["gaps"] = {k: g.__dict__ for k, g in gaps.items()}
    section.add(honesty("DADT A->B", gaps))
    return section


EXPERIMENT = register(Experiment("continual", 60, plan, report_section))
