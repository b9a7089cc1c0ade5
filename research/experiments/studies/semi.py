"""``semi``: Paper Table V: 3 % labels plus ST3D-style pseudo labels."""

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
)

SEMI_ROWS = {
    "vanilla_labelled": "vanilla, labelled frames only",
    "dadt_labelled": "DADT, labelled frames only",
    "vanilla_pseudo": "vanilla, labelled + pseudo-labelled (SS)",
    "dadt_pseudo": "DADT, labelled + pseudo-labelled (SS)",
}


def semi_specs(protocol: Protocol) -> dict[str, list[CellSpec]]:
    target, n = protocol.semi_target, protocol.semi_labelled
    rows: dict[str, list[CellSpec]] = {k: [] for k in SEMI_ROWS}
    for seed in protocol.seeds:
        for method in ("vanilla", "dadt"):
            first = variant_spec(
                "semi",
                target,
                f"{method}_labelled",
                n,
                seed,
                base=method,
                pool="semi",
                keep_checkpoint=True,
                label=SEMI_ROWS[f"{method}_labelled"],
            )
            # Stage 2 starts again from the source model; the stage-1 model only labels.
            second = variant_spec(
                "semi",
                target,
                f"{method}_pseudo",
                n,
                seed,
                base=method,
                pool="semi",
                pseudo_from=first.key,
                label=SEMI_ROWS[f"{method}_pseudo"],
            )
            rows[f"{method}_labelled"].append(first)
            rows[f"{method}_pseudo"].append(second)
    return rows


def plan(protocol: Protocol) -> list[CellSpec]:
    rows = semi_specs(protocol)
    return [spec for key in SEMI_ROWS for spec in rows[key]]


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("semi", "Table V: semi-supervised (3 % labelled + pseudo labels)")
    rows_specs = semi_specs(protocol)
    section.cells = present(plan(protocol), cells)
    name = protocol.semi_target
    target = protocol.target(name)
    section.add(
        f"Of a {protocol.semi_pool_frames}-frame {name} pool (seed {protocol.semi_pool_seed}), "
        f"{protocol.semi_labelled} frames are labelled; the model finetuned on them labels the "
        f"other {protocol.semi_pool_frames - protocol.semi_labelled} at score >= "
        f"{protocol.pseudo_score}; a second finetune from the source model uses both (same "
        "method, validation on labelled frames only). Evaluated on the target's held-out set."
    )
    header = [
        "row",
        *[f"3D mod {c}" for c in target.classes],
        "mean",
        "pseudo boxes",
        "pseudo-label 3D mod AP (vs truth)",
    ]
    rows = []
    for key, label in SEMI_ROWS.items():
        members = rows_specs[key]
        done = present(members, cells)
        pseudo = [c["pseudo"] for c in done if c.get("pseudo")]
        boxes = aggregate(sum(p["boxes"].values()) for p in pseudo)
        quality = aggregate(
            sum(v for v in p["kitti_3d_mod"].values() if v is not None)
            / max(1, sum(v is not None for v in p["kitti_3d_mod"].values()))
            for p in pseudo
        )
        rows.append(
            [
                label,
                *[stat_text(members, cells, name, f"kitti_3d_mod/{c}") for c in target.classes],
                stat_text(members, cells, name, "kitti_3d_mod_map"),
                boxes.text(0) if pseudo else "-",
                quality.text() if pseudo else "-",
            ]
        )
        section.data[key] = stat_json(
            aggregate(by_seed(members, cells, name, "kitti_3d_mod_map").values())
        )
    section.table("Semi-supervised, mean ± std over seeds", header, rows)
    gaps = {
        "DADT - vanilla (SS)": gap_cells(
            rows_specs["vanilla_pseudo"], rows_specs["dadt_pseudo"], cells, name, "kitti_3d_mod_map"
        ),
        "DADT - vanilla (labelled only)": gap_cells(
            rows_specs["vanilla_labelled"],
            rows_specs["dadt_labelled"],
            cells,
            name,
            "kitti_3d_mod_map",
        ),
        "DADT: SS - labelled only": gap_cells(
            rows_specs["dadt_labelled"], rows_specs["dadt_pseudo"], cells, name, "kitti_3d_mod_map"
        ),
    }
    section.table(
        "Gaps (mAP moderate)",
        ("comparison", "gap", "gap > seeds' std?", "wins (paired seeds)"),
        [[k, g.text(), g.verdict(), g.wins_text()] for k, g in gaps.items()],
    )
    section.data["gaps"] = {k: g.__dict__ for k, g in gaps.items()}
    section.add(honesty("The first term of each difference", gaps))
    return section


EXPERIMENT = register(Experiment("semi", 70, plan, report_section))
