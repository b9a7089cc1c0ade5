"""``real_folds``: real KITTI 0005 cross-validated over time, with what a user gets from
``dadt finetune`` (the pre-trained head kept, the tuner's own rules): direct transfer, vanilla
and DADT, Car 3D and BEV AP R40 moderate, mean ± std over folds and seeds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from research.experiments.cells import CellSpec, variant_spec
from research.experiments.plans import direct_spec
from research.experiments.protocol import WHOLE_PART, Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section, aggregate, compare, stat_json
from research.experiments.tables import value

METRICS = {"3D": "kitti_3d_mod/Car", "BEV": "kitti_bev_mod/Car"}
CEILING = "ceiling_3d_mod/Car"
ROWS = {"direct": "direct transfer", "vanilla_keep": "vanilla", "dadt_keep": "DADT"}
#: The paper's relative gain of DADT over vanilla on KITTI (SECOND, 38.91 -> 42.24 3D AP).
PAPER_GAIN = 42.24 / 38.91 - 1
CAR_TARGET = 70.0
#: Seeds behind a gain before it counts (the paper's gains are means over runs).
MIN_SEEDS = 3


def plan(protocol: Protocol) -> list[CellSpec]:
    """Direct transfer once per fold; vanilla and DADT per seed and fold, seeds outermost so an
    interrupted run has whole seeds."""
    folds = [t.name for t in protocol.fold_targets()]
    specs = [direct_spec(protocol, "real_folds", name) for name in folds]
    for seed in protocol.seeds:
        for name in folds:
            specs += [
                variant_spec("real_folds", name, variant, WHOLE_PART, seed, label=ROWS[variant])
                for variant in ("vanilla_keep", "dadt_keep")
            ]
    return specs


def values_of(
    specs: list[CellSpec], cells: Cells, variant: str, metric: str
) -> dict[str, float | None]:
    """``fold/seed -> value`` of one row's cells (direct transfer: one per fold)."""
    wanted = "direct_source" if variant == "direct" else variant
    return {
        f"{s.target}/s{s.seed}": value(cells.get(s.key), s.target, metric)
        for s in specs
        if s.variant == wanted and s.key in cells
    }


def per_fold(values: dict[str, float | None], fold: str) -> dict[str, float | None]:
    return {k: v for k, v in values.items() if k.startswith(f"{fold}/")}


def by_fold_mean(values: dict[str, float | None], folds: list[str]) -> dict[str, float | None]:
    """The mean over seeds of each fold (direct transfer has one value a fold)."""
    return {f: aggregate(per_fold(values, f).values()).mean for f in folds}


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section(
        "real_folds", "Real KITTI 0005, cross-validated: Car AP with the pre-trained head kept"
    )
    specs = plan(protocol)
    section.cells = [cells[s.key] for s in specs if s.key in cells]
    folds = [t.name for t in protocol.fold_targets()]
    if not folds:
        section.add("No fold targets in this protocol.")
        return section
    first = protocol.target(folds[0])
    section.add(
        f"{first.folds} folds by time: the frames whose labels hold a Car and the other frames "
        f"are each cut into {first.folds} runs of consecutive frames; fold k is scored on the "
        f"k-th run of both and finetuned on every frame more than {first.guard} frames away "
        "from a scored one (neighbouring scans at 10 Hz show nearly the same scene). Both "
        "methods keep the shipped model's head and train with `dadt finetune`'s own rules "
        "(checkpoint rule auto, camera view, DADT's teacher at the source sensor's height); "
        f"{protocol.steps} optimiser steps of batch {protocol.batch_size}. Vans are ignored for "
        "Car in training and scoring (KITTI's rule)."
    )
    rows = []
    for fold in folds:
        counts = info.get(fold, {}).get("class_counts", {})
        cars = counts.get("evaluation", {}).get("Car", "?")
        train_cars = counts.get("pool", {}).get("Car", "?")
        row: list[Any] = [fold, f"{train_cars} / {cars}"]
        ceiling = values_of(specs, cells, "direct", CEILING)
        row.append(aggregate(per_fold(ceiling, fold).values()).text(1))
        for variant in ROWS:
            for metric in METRICS.values():
                stat = aggregate(per_fold(values_of(specs, cells, variant, metric), fold).values())
                row.append(stat.text(1))
        rows.append(row)
    header = ["fold", "Cars finetune / scored", "ceiling 3D"]
    header += [f"{label} {m}" for label in ROWS.values() for m in METRICS]
    section.table("Car AP R40 moderate per fold (mean ± std over seeds)", header, rows)

    summary: list[list[Any]] = []
    data: dict[str, Any] = {}
    for name, metric in METRICS.items():
        rows_values = {v: values_of(specs, cells, v, metric) for v in ROWS}
        direct = by_fold_mean(rows_values["direct"], folds)
        line: list[Any] = [name]
        data[name] = {}
        for variant in ROWS:
            stat = aggregate(rows_values[variant].values())
            line.append(f"{stat.text(1)} (n={stat.n})")
            data[name][variant] = stat_json(stat)
        gap = compare(rows_values["vanilla_keep"], rows_values["dadt_keep"])
        base = aggregate(rows_values["vanilla_keep"].values()).mean
        relative = None if gap.value is None or not base else gap.value / base
        line += [
            gap.text(1),
            "n/a" if relative is None else f"{relative:+.1%}",
            gap.wins_text(),
        ]
        for variant in ("vanilla_keep", "dadt_keep"):
            over = compare(direct, by_fold_mean(rows_values[variant], folds))
            line.append(f"{over.text(1)} ({over.wins_text()} folds)")
        summary.append(line)
        data[name]["gap"] = {
            "dadt_minus_vanilla": gap.value,
            "relative": relative,
            "paired_wins": gap.wins,
            "pairs": gap.pairs,
            "exceeds_std": gap.exceeds,
        }
    section.table(
        "Over every fold and seed (mean ± std); DADT - vanilla paired by fold and seed",
        [
            "Car AP",
            *ROWS.values(),
            "DADT - vanilla",
            "relative",
            "DADT wins",
            "vanilla - direct",
            "DADT - direct",
        ],
        summary,
    )
    pooled_result = pooled_rows(protocol, specs, cells, folds)
    if pooled_result is not None:
        pooled, errors = pooled_result
        rows = []
        for variant, label in ROWS.items():
            cells_text = [
                f"{stat.text(1)} (n={stat.n})"
                for stat in (
                    aggregate(pooled[variant].get(metric, {}).values())
                    for metric in METRICS.values()
                )
            ]
            rows.append([label, *cells_text])
        for metric_name, metric in METRICS.items():
            gap = compare(
                pooled["vanilla_keep"].get(metric, {}), pooled["dadt_keep"].get(metric, {})
            )
            base = aggregate(pooled["vanilla_keep"].get(metric, {}).values()).mean
            data[metric_name]["pooled"] = {
                v: stat_json(aggregate(pooled[v].get(metric, {}).values())) for v in ROWS
            }
            data[metric_name]["pooled"]["gap"] = {
                "dadt_minus_vanilla": gap.value,
                "relative": None if gap.value is None or not base else gap.value / base,
                "paired_wins": gap.wins,
                "pairs": gap.pairs,
            }
        section.table(
            "Pooled over the folds (every frame scored by the model that did not train on it; "
            "all the drive's Cars behind each number): Car AP R40 moderate, mean ± std over seeds",
            ["row", *METRICS],
            rows,
        )
        if errors:
            error_table(section, errors)
            data["box_errors"] = errors
    section.add(verdict(data))
    section.data["real_folds"] = data
    return section


def pooled_rows(
    protocol: Protocol, specs: list[CellSpec], cells: Cells, folds: list[str]
) -> tuple[dict[str, dict[str, dict[int, float | None]]], dict[str, dict]] | None:
    """``row -> metric -> seed -> pooled value`` for every seed whose cells of that row cover
    every fold, and per row the box error breakdown of Car over every such seed's pooled
    detections; None where the frames are not on this machine (the report is rebuilt anyway)."""
    from dadt_ros.data.loading import labels_only
    from dadt_ros.eval.box_errors import box_error_breakdown
    from research.experiments.scoring import pooled_predictions, pooled_score
    from research.experiments.targets import load_target

    try:
        labels = {
            name: [labels_only(f) for f in load_target(protocol, name, progress=False).evaluation]
            for name in folds
        }
    except FileNotFoundError:
        return None
    fov = protocol.eval_in_camera_view
    scores: dict[str, dict[str, dict[int, float | None]]] = {v: {} for v in ROWS}
    errors: dict[str, dict] = {}
    for variant in ROWS:
        wanted = "direct_source" if variant == "direct" else variant
        every_seed: list = []
        for seed in protocol.seeds:
            members = [s for s in specs if s.variant == wanted and s.seed == seed]
            stored = [cells.get(s.key) for s in members]
            if len(members) != len(folds) or any(c is None for c in stored):
                continue
            evals = [c["eval"][s.target] for s, c in zip(members, stored, strict=True) if c]
            if any("detections" not in e for e in evals):
                continue
            parts = [(labels[s.target], e) for s, e in zip(members, evals, strict=True)]
            summary = pooled_score(parts, ("Car",), fov)
            for metric in METRICS.values():
                scores[variant].setdefault(metric, {})[seed] = summary.get(metric)
            every_seed += parts
        if every_seed:
            frames, detections = pooled_predictions(every_seed)
            errors[variant] = box_error_breakdown(frames, detections, "Car", fov_only=fov)
    return scores, errors


def error_table(section: Section, errors: dict[str, dict]) -> None:
    """Where the Car AP goes, per row (:mod:`dadt_ros.eval.box_errors`)."""
    keys = ("longitudinal_m", "lateral_m", "z_m", "length_m", "width_m", "yaw_deg")
    rows = []
    for variant, result in errors.items():
        e, un = result["errors"], result["unmatched"]
        medians = [f"{e[k]['median_abs']:.2f}" if e["pairs"] else "n/a" for k in keys]
        oracle = result["oracle_ap_moderate"]
        rows.append(
            [
                ROWS[variant],
                f"{e['pairs']} / {result['ground_truth']}",
                *medians,
                f"{un['count']} ({un['above_median_found_score']})",
                *(f"{oracle[k]['3d']:.1f}" for k in oracle),
            ]
        )
    first = next(iter(errors.values()))["oracle_ap_moderate"]
    section.table(
        "Where the Car AP goes (pooled detections, every seed): boxes found within 2 m, median "
        "absolute errors of those (m, deg; longitudinal/lateral in the true box's frame), "
        "detections that matched no Car (outranking the median found box), and the 3D AP "
        "moderate with each component of the found boxes taken from the ground truth",
        [
            "row",
            "found / Cars",
            *(k.removesuffix("_m").removesuffix("_deg") for k in keys),
            "unmatched",
            *(k if k == "as detected" else f"{k} fixed" for k in first),
        ],
        rows,
    )


def verdict(data: dict[str, Any]) -> str:
    """The targets of a real-data adaptation, met or not, in one paragraph: on the pooled
    numbers where they are there, else on the per-fold ones."""
    numbers = data["3D"].get("pooled", data["3D"])
    gap = numbers["gap"]
    dadt = numbers["dadt_keep"]["mean"]
    vanilla = numbers["vanilla_keep"]["mean"]
    direct = numbers["direct"]["mean"]
    if None in (dadt, vanilla, direct) or gap["relative"] is None:
        return "Targets: not all rows have results yet."
    seeds = numbers["dadt_keep"].get("n", 0) if "pooled" in data["3D"] else None
    met = gap["relative"] >= PAPER_GAIN
    if met and seeds is not None and seeds < MIN_SEEDS:
        met_text = f"ahead on {seeds} seed(s), **not established** (it needs >= {MIN_SEEDS})"
    else:
        met_text = "met" if met else "**missed**"
    parts = [
        f"DADT over vanilla: {gap['relative']:+.1%} of Car 3D AP (target: at least the paper's "
        f"{PAPER_GAIN:+.1%}) — {met_text}",
        f"both above direct transfer: {'yes' if min(dadt, vanilla) > direct else '**no**'}",
        f"Car 3D AP >= {CAR_TARGET:.0f}: "
        f"{'met' if max(dadt, vanilla) >= CAR_TARGET else '**missed**'} "
        f"(best row {max(dadt, vanilla):.1f})",
    ]
    return "Targets: " + "; ".join(parts) + "."


EXPERIMENT = register(Experiment("real_folds", 25, plan, report_section, skip_without_data=True))
