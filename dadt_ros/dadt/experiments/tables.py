"""The paper's experiments: the plan of each (:mod:`.plans`) and the tables it reports.

* ``table1``: AP vs labelled frames, vanilla vs DADT, on ``sim_kitti`` and ``sim_waymo``
  (paper Tables I, II).
* ``real``: the same on real KITTI 0005, Car only, with the devkit's ceiling.
* ``ablation``: PLBG, L_o and L_c switched off one at a time at 96 frames (Table III).
* ``lambdas``: DADT with lambda_o = lambda_c below the paper's 1 (not in the paper: it tests
  whether the regularisers outweigh L_det at this project's feature scale and budget).
* ``height``: DADT with its teacher's cloud moved to the source sensor's mounting height (not in
  the paper: the source model's largest gap to sim_waymo is the 0.58 m higher sensor).
* ``continual``: A = sim_waymo with EMA, then B = sim_kitti (Table IV).
* ``semi``: 3 % labels plus ST3D-style pseudo labels (Table V).
* ``figures``: the models behind Figs. 1, 3-5 (the plots are made by :mod:`.figure_run`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dadt_ros.dadt.experiments.cells import CellSpec
from dadt_ros.dadt.experiments.plans import (
    ABLATION_ROWS,
    CONTINUAL_ROWS,
    HEIGHT_ROWS,
    LAMBDA_ROWS,
    SEMI_ROWS,
    continual_specs,
    height_direct_specs,
    height_settings,
    plan_ablation,
    plan_continual,
    plan_figures,
    plan_height,
    plan_lambdas,
    plan_real,
    plan_semi,
    plan_table1,
    semi_specs,
    table1_targets,
)
from dadt_ros.dadt.experiments.protocol import VAL_FRACTION, Protocol, Target
from dadt_ros.dadt.experiments.report import (
    Gap,
    Section,
    aggregate,
    compare,
    gap_stats,
    stat_json,
)

Cells = dict[str, dict[str, Any]]
METRIC_NAMES = {
    "kitti_3d_mod_map": "KITTI 3D AP R40 moderate (mean over classes)",
    "kitti_bev_mod_map": "KITTI BEV AP R40 moderate (mean over classes)",
    "waymo_ap_l1_mean": "Waymo L1 AP (mean over classes)",
    "waymo_aph_l1_mean": "Waymo L1 APH (mean over classes)",
    "kitti_3d_mod/Car": "Car 3D AP R40 moderate",
    "kitti_bev_mod/Car": "Car BEV AP R40 moderate",
}


@dataclass(frozen=True)
class Metrics:
    """What a target's tables show: the main number, others, per-class prefixes, ceilings."""

    primary: str
    secondary: tuple[str, ...]
    per_class: tuple[str, ...]
    ceilings: tuple[str, ...] = ()


def target_metrics(target: Target) -> Metrics:
    if target.kind == "real":
        return Metrics(
            "kitti_3d_mod/Car",
            ("kitti_bev_mod/Car",),
            (),
            ("ceiling_3d_mod/Car", "ceiling_bev_mod/Car"),
        )
    if target.metrics[0] == "waymo":
        return Metrics(
            "waymo_ap_l1_mean",
            ("waymo_aph_l1_mean", "kitti_3d_mod_map"),
            ("waymo_ap_l1", "waymo_aph_l1"),
        )
    return Metrics("kitti_3d_mod_map", ("kitti_bev_mod_map",), ("kitti_3d_mod",))


def value(cell: dict[str, Any] | None, target: str, metric: str) -> float | None:
    if cell is None or target not in cell.get("eval", {}):
        return None
    return cell["eval"][target]["summary"].get(metric)


def by_seed(specs: Sequence[CellSpec], cells: Cells, target: str, metric: str) -> dict:
    return {s.seed: value(cells.get(s.key), target, metric) for s in specs if s.key in cells}


def present(specs: Sequence[CellSpec], cells: Cells) -> list[dict[str, Any]]:
    return [cells[s.key] for s in specs if s.key in cells]


def stat_text(specs: Sequence[CellSpec], cells: Cells, target: str, metric: str) -> str:
    stat = aggregate(by_seed(specs, cells, target, metric).values())
    done = sum(s.key in cells for s in specs)
    if done < len(specs):
        return f"{stat.text()} ({done}/{len(specs)} seeds)" if done else "pending"
    return stat.text()


def gap_cells(
    base: Sequence[CellSpec], other: Sequence[CellSpec], cells: Cells, target: str, metric: str
) -> Gap:
    return compare(by_seed(base, cells, target, metric), by_seed(other, cells, target, metric))


def honesty(label: str, gaps: dict[str, Gap]) -> str:
    """One sentence saying where ``label`` beats the baseline and where it does not."""
    known = {k: g for k, g in gaps.items() if g.value is not None}
    if not known:
        return f"{label}: no finished pairs yet."
    better = [k for k, g in known.items() if g.value > 0]
    worse = [k for k, g in known.items() if g.value <= 0]
    clear = [k for k, g in known.items() if g.exceeds and g.value > 0]
    parts = [f"{label} has the higher mean at {', '.join(better) or 'no setting'}"]
    if worse:
        parts.append(f"it does **not** beat the baseline at {', '.join(worse)}")
    if any(g.exceeds is not None for g in known.values()):
        parts.append(
            f"the gain exceeds the seeds' std at {', '.join(clear) or 'no setting'}"
            + ("" if clear else " (so no gain is established by these runs)")
        )
    return "; ".join(parts) + "."


def _sweep(
    section: Section,
    protocol: Protocol,
    cells: Cells,
    name: str,
    specs: list[CellSpec],
    out_dir: Path,
    counts: Sequence[int],
) -> None:
    """Frames-sweep tables (primary, secondary, per class) and the AP-vs-frames plot."""
    from dadt_ros.dadt.figures import FigureError, plot_ap_vs_frames

    target = protocol.target(name)
    metrics = target_metrics(target)

    def group(frames: int, variant: str) -> list[CellSpec]:
        return [
            s for s in specs if s.target == name and s.frames == frames and s.variant == variant
        ]

    rows, second, per_class, gaps, data = [], [], [], {}, {}
    for frames in counts:
        base, dadt = group(frames, "vanilla"), group(frames, "dadt")
        gap = gap_cells(base, dadt, cells, name, metrics.primary)
        gaps[f"{frames} frames"] = gap
        row = [
            frames,
            stat_text(base, cells, name, metrics.primary),
            stat_text(dadt, cells, name, metrics.primary),
            gap.text(),
            gap.verdict(),
            gap.wins_text(),
        ]
        for ceiling in metrics.ceilings:
            row.append(aggregate(by_seed(base + dadt, cells, name, ceiling).values()).text())
        rows.append(row)
        extra = [frames]
        for metric in metrics.secondary:
            g = gap_cells(base, dadt, cells, name, metric)
            extra += [
                stat_text(base, cells, name, metric),
                stat_text(dadt, cells, name, metric),
                g.text(),
            ]
        second.append(extra)
        for variant, members in (("vanilla", base), ("DADT", dadt)):
            per_class.append(
                [frames, variant]
                + [
                    stat_text(members, cells, name, f"{prefix}/{c}")
                    for prefix in metrics.per_class
                    for c in target.classes
                ]
            )
        data[frames] = {
            variant: {
                m: stat_json(aggregate(by_seed(members, cells, name, m).values()))
                for m in (metrics.primary, *metrics.secondary, *metrics.ceilings)
            }
            for variant, members in (("vanilla", base), ("dadt", dadt))
        }
        data[frames]["gap"] = gap_stats(
            by_seed(base, cells, name, metrics.primary), by_seed(dadt, cells, name, metrics.primary)
        )
    header = [
        "frames",
        "vanilla",
        "DADT",
        "gap (DADT - vanilla)",
        "gap > seeds' std?",
        "DADT wins (paired seeds)",
    ]
    header += [
        f"oracle ceiling ({c.split('/')[0].removeprefix('ceiling_')})" for c in metrics.ceilings
    ]
    section.table(f"{name}: {METRIC_NAMES[metrics.primary]}, mean ± std over seeds", header, rows)
    if metrics.secondary:
        head2 = ["frames"]
        for metric in metrics.secondary:
            short = METRIC_NAMES[metric].split(" (")[0]
            head2 += [f"vanilla {short}", f"DADT {short}", "gap"]
        section.table(f"{name}: other metrics", head2, second)
    if metrics.per_class:
        head3 = ["frames", "method"] + [
            f"{prefix} {c}" for prefix in metrics.per_class for c in target.classes
        ]
        section.table(f"{name}: per class", head3, per_class)
    section.add(honesty("DADT", gaps))
    direct = [s for s in specs if s.target == name and s.variant == "direct_source"]
    if direct:
        values = {
            m: aggregate(by_seed(direct, cells, name, m).values())
            for m in (metrics.primary, *metrics.secondary)
        }
        shown = "; ".join(f"{METRIC_NAMES[m]} {v.text()}" for m, v in values.items())
        section.add(f"Direct transfer on {name} (the source model, no finetuning): {shown}.")
        data_direct = {m: stat_json(v) for m, v in values.items()}
    else:
        data_direct = None
    series = {
        label: {
            f: [
                v
                for v in by_seed(group(f, variant), cells, name, metrics.primary).values()
                if v is not None
            ]
            for f in counts
        }
        for label, variant in (("vanilla", "vanilla"), ("DADT", "dadt"))
    }
    series = {k: {f: v for f, v in s.items() if v} for k, s in series.items()}
    series = {k: s for k, s in series.items() if s}
    if series:
        path = out_dir / f"ap_vs_frames_{name}.png"
        try:
            plot_ap_vs_frames(
                series, path, f"{name}: {METRIC_NAMES[metrics.primary]}", ylabel=metrics.primary
            )
            section.add(f"![AP vs frames on {name}]({path.name})")
        except FigureError as error:
            section.add(f"(no AP-vs-frames plot: {error})")
    section.data[name] = {**data, "direct": data_direct}


def section_table1(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("table1", "Table I/II: AP vs labelled target frames (vanilla vs DADT)")
    specs = plan_table1(protocol)
    section.cells = present(specs, cells)
    section.add(
        "Paper Tables I (Waymo) and II (KITTI): each row finetunes the source model on N frames "
        "sampled from the target's pool (one sample per seed, the same for both methods; the "
        f"tuner validates on {VAL_FRACTION:.0%} of them) and evaluates on the held-out frames."
    )
    for name in table1_targets(protocol):
        _sweep(section, protocol, cells, name, specs, out_dir, protocol.target(name).frame_counts)
    return section


def section_real(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("real", "Real KITTI 0005: Car AP vs labelled frames (vanilla vs DADT)")
    specs = plan_real(protocol)
    section.cells = present(specs, cells)
    name = specs[0].target
    counts = info.get(name, {}).get("class_counts", {})
    if counts:
        rows = [[part, ", ".join(f"{k} {v}" for k, v in c.items())] for part, c in counts.items()]
        section.table("Objects per part (label files)", ("part", "objects"), rows)
    section.add(
        "Split by time in blocks of 11 frames (even blocks finetune, odd blocks evaluate); Cars "
        "enter the view only from frame 109, so both parts hold few Cars. KITTI's devkit caps "
        "AP R40 at (N-1)/40 for N <= 40 ground truths: the oracle ceiling column is the AP of "
        "the ground truth itself on the evaluation part. Vans are ignored for Car in training "
        "and in scoring."
    )
    _sweep(section, protocol, cells, name, specs, out_dir, protocol.target(name).frame_counts)
    cars = [c["train"]["frames_with_car"] for c in section.cells if c.get("train")]
    if cars:
        section.add(
            f"Finetune samples hold {min(cars)}-{max(cars)} frames with a Car "
            f"({sum(c == 0 for c in cars)} cells had none)."
        )
    return section


def _per_class(members: list[CellSpec], cells: Cells, name: str, target: Target) -> list[str]:
    """Per-class primary-metric texts of a row (empty for a metric without classes)."""
    metrics = target_metrics(target)
    if not metrics.per_class:
        return []
    return [stat_text(members, cells, name, f"{metrics.per_class[0]}/{c}") for c in target.classes]


def _row_data(
    members: list[CellSpec], vanilla: list[CellSpec], cells: Cells, name: str, metric: str
) -> dict[str, Any]:
    """A variant row's JSON: its statistic and its gap to vanilla over paired seeds."""
    return {
        "stat": stat_json(aggregate(by_seed(members, cells, name, metric).values())),
        "vs_vanilla": gap_stats(
            by_seed(vanilla, cells, name, metric), by_seed(members, cells, name, metric)
        ),
    }


def section_ablation(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    from dadt_ros.dadt.figures import FigureError, plot_ablation

    section = Section("ablation", "Table III: ablation of PLBG, L_o and L_c")
    specs = plan_ablation(protocol)
    section.cells = present(specs, cells)
    name, target = protocol.ablation_target, protocol.target(protocol.ablation_target)
    metrics = target_metrics(target)
    section.add(f"{name}, {protocol.ablation_frames} frames, {METRIC_NAMES[metrics.primary]}.")
    groups = {v: [s for s in specs if s.variant == v] for v, *_ in ABLATION_ROWS}
    rows, bars, gaps = [], [], {}
    yes = {True: "✓", False: "✗"}
    for variant, label, plbg, lo, lc in ABLATION_ROWS:
        members = groups[variant]
        per_class = _per_class(members, cells, name, target)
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
        section.data[variant] = _row_data(members, groups["vanilla"], cells, name, metrics.primary)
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


def section_lambdas(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("lambdas", "Regulariser weight: DADT with lambda_o = lambda_c < 1")
    specs = plan_lambdas(protocol)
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
        per_class = _per_class(members, cells, name, target)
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
        section.data[variant] = _row_data(members, groups["vanilla"], cells, name, metrics.primary)
    header = [
        "row",
        *[f"{metrics.per_class[0]} {c}" for c in target.classes if metrics.per_class],
        "mean",
        "vs vanilla (> std?)",
    ]
    chosen = lambda_by_validation(groups, cells)
    if chosen:
        scores = {seed: value(cells.get(s.key), name, metrics.primary) for seed, s in chosen.items()}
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
            "vs_vanilla": gap_stats(by_seed(groups["vanilla"], cells, name, metrics.primary), scores),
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


def lambda_by_validation(
    groups: dict[str, list[CellSpec]], cells: Cells
) -> dict[int, CellSpec]:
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


def section_height(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("height", "Teacher height: DADT's teacher seen from the source's mounting")
    specs = plan_height(protocol)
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
                    "-" if variant == "vanilla" else f"{vs_vanilla.text()} ({vs_vanilla.verdict()})",
                    "-" if variant == "vanilla" else vs_vanilla.wins_text(),
                    vs_dadt.text() if variant == "dadt_height" else "-",
                    f"{shift.text()} m" if variant == "dadt_height" and shift.mean is not None else "-",
                ]
            )
            data[variant] = _row_data(members, groups["vanilla"], cells, name, metrics.primary)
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


def section_continual(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("continual", "Table IV: continual finetuning A -> B")
    rows_specs = continual_specs(protocol)
    section.cells = present(plan_continual(protocol), cells)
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


def section_semi(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("semi", "Table V: semi-supervised (3 % labelled + pseudo labels)")
    rows_specs = semi_specs(protocol)
    section.cells = present(plan_semi(protocol), cells)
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


@dataclass(frozen=True)
class Experiment:
    name: str
    plan: Callable[[Protocol], list[CellSpec]]
    section: Callable[[Protocol, Cells, Path, dict], Section] | None


EXPERIMENTS: dict[str, Experiment] = {
    "table1": Experiment("table1", plan_table1, section_table1),
    "real": Experiment("real", plan_real, section_real),
    "ablation": Experiment("ablation", plan_ablation, section_ablation),
    "lambdas": Experiment("lambdas", plan_lambdas, section_lambdas),
    "height": Experiment("height", plan_height, section_height),
    "continual": Experiment("continual", plan_continual, section_continual),
    "semi": Experiment("semi", plan_semi, section_semi),
    "figures": Experiment("figures", plan_figures, None),
}
