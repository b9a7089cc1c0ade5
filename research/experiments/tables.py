"""What the experiments' tables are made of: the metrics a target shows, per-seed values of
stored cells, mean ± std texts, gaps, the sentence saying where DADT wins, and the frames sweep
of ``table1`` and ``real``. Each experiment's own table is in its module under
:mod:`research.experiments.studies`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from research.experiments.cells import CellSpec
from research.experiments.protocol import Protocol, Target
from research.experiments.registry import Cells
from research.experiments.report import (
    Gap,
    Section,
    aggregate,
    compare,
    gap_stats,
    stat_json,
)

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


def sweep(
    section: Section,
    protocol: Protocol,
    cells: Cells,
    name: str,
    specs: list[CellSpec],
    out_dir: Path,
    counts: Sequence[int],
    variants: tuple[str, str] = ("vanilla", "dadt"),
    tag: str = "",
) -> None:
    """Frames-sweep tables (primary, secondary, per class) and the AP-vs-frames plot of the
    ``variants`` pair (baseline, DADT); ``tag`` tells a second pair's tables, plot and JSON
    apart from the first's."""
    from research.figures import FigureError, plot_ap_vs_frames

    target = protocol.target(name)
    metrics = target_metrics(target)

    def group(frames: int, variant: str) -> list[CellSpec]:
        return [
            s for s in specs if s.target == name and s.frames == frames and s.variant == variant
        ]

    rows, second, per_class, gaps, data = [], [], [], {}, {}
    for frames in counts:
        base, dadt = group(frames, variants[0]), group(frames, variants[1])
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
    title = f"{name}, {tag}" if tag else name
    slug = f"{name}_{tag.replace(' ', '_')}" if tag else name
    section.table(f"{title}: {METRIC_NAMES[metrics.primary]}, mean ± std over seeds", header, rows)
    if metrics.secondary:
        head2 = ["frames"]
        for metric in metrics.secondary:
            short = METRIC_NAMES[metric].split(" (")[0]
            head2 += [f"vanilla {short}", f"DADT {short}", "gap"]
        section.table(f"{title}: other metrics", head2, second)
    if metrics.per_class:
        head3 = ["frames", "method"] + [
            f"{prefix} {c}" for prefix in metrics.per_class for c in target.classes
        ]
        section.table(f"{title}: per class", head3, per_class)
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
        for label, variant in (("vanilla", variants[0]), ("DADT", variants[1]))
    }
    series = {k: {f: v for f, v in s.items() if v} for k, s in series.items()}
    series = {k: s for k, s in series.items() if s}
    if series:
        path = out_dir / f"ap_vs_frames_{slug}.png"
        try:
            bar = values[metrics.primary].mean if direct else None
            plot_ap_vs_frames(
                series,
                path,
                f"{title}: {METRIC_NAMES[metrics.primary]}",
                ylabel=metrics.primary,
                reference=None if bar is None else ("direct transfer", bar),
            )
            section.add(f"![AP vs frames on {name}]({path.name})")
        except FigureError as error:
            section.add(f"(no AP-vs-frames plot: {error})")
    section.data[slug] = {**data, "direct": data_direct}


def per_class_texts(members: list[CellSpec], cells: Cells, name: str, target: Target) -> list[str]:
    """Per-class primary-metric texts of a row (empty for a metric without classes)."""
    metrics = target_metrics(target)
    if not metrics.per_class:
        return []
    return [stat_text(members, cells, name, f"{metrics.per_class[0]}/{c}") for c in target.classes]


def row_data(
    members: list[CellSpec], vanilla: list[CellSpec], cells: Cells, name: str, metric: str
) -> dict[str, Any]:
    """A variant row's JSON: its statistic and its gap to vanilla over paired seeds."""
    return {
        "stat": stat_json(aggregate(by_seed(members, cells, name, metric).values())),
        "vs_vanilla": gap_stats(
            by_seed(vanilla, cells, name, metric), by_seed(members, cells, name, metric)
        ),
    }
