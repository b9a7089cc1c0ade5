"""``real_test``: the real protocol (issue 20). Finetune on all 132 shared KITTI 0005 train
frames with what a user gets from ``dadt finetune`` (head kept, the tuner's rules and steps),
score only on the test split (frames 132-153, never trained, validated or chosen on): Car,
Pedestrian and Cyclist AP R40 moderate, 3D and BEV, in camera 2's view; per method the mean and
std over seeds, the paired DADT - vanilla gap per seed, and a bootstrap interval over the test
frames of the mean gap (:mod:`dadt_ros.eval.bootstrap`)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from research.experiments.cells import CellSpec, atomic_write_json, variant_spec
from research.experiments.plans import direct_spec
from research.experiments.protocol import Protocol
from research.experiments.registry import Cells, Experiment, register
from research.experiments.report import Section, aggregate, compare, stat_json
from research.experiments.tables import value

CLASSES = ("Car", "Pedestrian", "Cyclist")
BOXES = {"3D": "kitti_3d_mod", "BEV": "kitti_bev_mod"}
#: The methods compared, in the order they run (a run cut short has whole methods): the
#: candidates of issue 20 (EMA of the weights; DADT at lambda 0.3), then copy-paste.
ROWS = {
    "vanilla_ema": "vanilla + EMA",
    "dadt_l03_ema": "DADT (lambda 0.3) + EMA",
}
#: The pair whose gap is tested: (baseline, candidate).
PAIR = ("vanilla_ema", "dadt_l03_ema")
#: The paper's relative gain of DADT over vanilla on KITTI (SECOND, 38.91 -> 42.24 3D AP).
PAPER_GAIN = 42.24 / 38.91 - 1
BOOTSTRAP_FILE = "real_test_bootstrap.json"


def target_name(protocol: Protocol) -> str:
    return next(t.name for t in protocol.targets if t.test_split)


def plan(protocol: Protocol) -> list[CellSpec]:
    """Direct transfer once; each method on every seed, methods outermost (the budget of a
    2-core machine buys one method's seeds at a time), each with ``dadt finetune``'s steps."""
    name = target_name(protocol)
    frames = protocol.target(name).frame_counts[0]
    specs = [direct_spec(protocol, "real_test", name)]
    for variant, label in ROWS.items():
        specs += [
            variant_spec(
                "real_test",
                name,
                variant,
                frames,
                seed,
                label=label,
                steps=protocol.real_test_steps,
            )
            for seed in protocol.seeds
        ]
    return specs


def metric_key(box: str, cls: str) -> str:
    return f"{BOXES[box]}/{cls}"


def per_seed(specs: list[CellSpec], cells: Cells, variant: str, key: str) -> dict[int, Any]:
    """``seed -> value`` of one method's stored cells."""
    return {
        s.seed: value(cells.get(s.key), s.target, key)
        for s in specs
        if s.variant == variant and s.key in cells
    }


def report_section(protocol: Protocol, cells: Cells, out_dir: Path, info: dict) -> Section:
    section = Section("real_test", "The real protocol: KITTI 0005 test split (frames 132-153)")
    specs = plan(protocol)
    section.cells = [cells[s.key] for s in specs if s.key in cells]
    name = target_name(protocol)
    counts = info.get(name, {}).get("class_counts", {})
    pool = counts.get("pool", {})
    scored = counts.get("evaluation", {})
    section.add(
        "Every shared KITTI 0005 train frame (0-131) finetunes, as `dadt finetune --data <them>` "
        f"does by default: the pre-trained head kept, {protocol.real_test_steps} optimiser steps "
        f"of batch {protocol.batch_size}, a seeded fifth of the frames validating to choose the "
        "checkpoint, inside camera 2's view. The scores are on the test split only, which "
        "nothing trains, validates or chooses on. Objects (label files): finetune "
        + (", ".join(f"{k} {v}" for k, v in pool.items()) or "?")
        + "; scored "
        + (", ".join(f"{k} {v}" for k, v in scored.items()) or "?")
        + ". AP R40 moderate; Vans are ignored for Car (KITTI's rule). Rows: "
        + "; ".join(f"{label} (`{v}`)" for v, label in ROWS.items())
        + " (EMA: the average of the weights, decay 0.99 warmed up, validated and kept)."
    )
    header = ["row", "seed"] + [f"{c} {b}" for c in CLASSES for b in BOXES]
    rows: list[list[Any]] = []
    direct = next((cells[s.key] for s in specs if s.method is None and s.key in cells), None)
    if direct is not None:
        rows.append(
            ["direct transfer", "-"]
            + [_fmt(value(direct, name, metric_key(b, c))) for c in CLASSES for b in BOXES]
        )
    data: dict[str, Any] = {"rows": {}, "gap": {}}
    for variant, label in ROWS.items():
        seeds = sorted(s.seed for s in specs if s.variant == variant and s.key in cells)
        for seed in seeds:
            cell = cells[next(s.key for s in specs if s.variant == variant and s.seed == seed)]
            wall = cell.get("wall_seconds")
            rows.append(
                [label, f"{seed} ({wall / 60:.0f} min)" if wall else seed]
                + [_fmt(value(cell, name, metric_key(b, c))) for c in CLASSES for b in BOXES]
            )
        stats = {
            f"{c} {b}": aggregate(per_seed(specs, cells, variant, metric_key(b, c)).values())
            for c in CLASSES
            for b in BOXES
        }
        if seeds:
            n = next(iter(stats.values())).n
            rows.append(
                [f"**{label}**", f"mean ± std (n={n})"] + [s.text(1) for s in stats.values()]
            )
        data["rows"][variant] = {k: stat_json(s) for k, s in stats.items()}
    section.table(
        "AP R40 moderate on the test split, camera view (per seed; wall time of the cell)",
        header,
        rows,
    )

    base, cand = PAIR
    gap_rows = []
    for c in CLASSES:
        for b in BOXES:
            key = metric_key(b, c)
            gap = compare(per_seed(specs, cells, base, key), per_seed(specs, cells, cand, key))
            per = {
                seed: (
                    None
                    if v is None or per_seed(specs, cells, base, key).get(seed) is None
                    else v - per_seed(specs, cells, base, key)[seed]
                )
                for seed, v in per_seed(specs, cells, cand, key).items()
            }
            gap_rows.append(
                [
                    f"{c} {b}",
                    ", ".join(f"s{s}: {_fmt(v, signed=True)}" for s, v in sorted(per.items()))
                    or "n/a",
                    gap.text(1),
                    gap.wins_text(),
                ]
            )
            data["gap"][f"{c} {b}"] = {
                "per_seed": per,
                "mean": gap.value,
                "wins": gap.wins,
                "pairs": gap.pairs,
            }
    intervals = bootstrap(protocol, specs, cells, out_dir)
    for row in gap_rows:
        interval = intervals.get(row[0]) if intervals else None
        row.append(interval.text(1) if interval else "n/a")
        if interval:
            data["gap"][row[0]]["interval"] = interval.to_json()
    section.table(
        f"{ROWS[cand]} - {ROWS[base]}, paired by seed (the same train/validation split), with "
        f"the {protocol.bootstrap_resamples}-resample bootstrap 95% interval over the test "
        "frames of the mean gap",
        ["AP", "per seed", "mean gap", "wins", "95% interval (test frames)"],
        gap_rows,
    )
    section.add(verdict(data, intervals))
    section.data["real_test"] = data
    return section


def _fmt(v: float | None, signed: bool = False) -> str:
    if v is None:
        return "n/a"
    return f"{v:+.1f}" if signed else f"{v:.1f}"


def bootstrap(
    protocol: Protocol, specs: list[CellSpec], cells: Cells, out_dir: Path
) -> dict[str, Any] | None:
    """The bootstrap intervals of the pair's mean gap over the seeds both methods have, from
    the cells' stored detections; kept in ``BOOTSTRAP_FILE`` under the cells' ids (the report
    is rebuilt often and the resamples take minutes). None: no paired seed yet, or the test
    frames are not on this machine."""
    import numpy as np

    from dadt_ros.data.frame import Detections
    from dadt_ros.data.loading import labels_only
    from dadt_ros.eval.bootstrap import Interval, kitti_gap_intervals
    from research.experiments.targets import load_target

    base, cand = PAIR
    # the finished cells of the pair only, so that every lookup below is of a stored cell
    by: dict[tuple[str, int], dict[str, Any]] = {}
    for spec in specs:
        cell = cells.get(spec.key)
        if spec.variant in PAIR and cell is not None:
            by[(spec.variant, spec.seed)] = cell
    seeds = [s for s in protocol.seeds if by.get((base, s)) and by.get((cand, s))]
    if not seeds:
        return None
    name = target_name(protocol)
    ids = [by[(v, s)]["spec_id"] for s in seeds for v in PAIR]
    identity = hashlib.sha256(json.dumps([ids, protocol.bootstrap_resamples]).encode()).hexdigest()[
        :16
    ]
    path = out_dir / BOOTSTRAP_FILE
    stored = json.loads(path.read_text()) if path.is_file() else {}
    if stored.get("id") != identity:
        try:
            frames = [
                labels_only(f) for f in load_target(protocol, name, progress=False).evaluation
            ]
        except FileNotFoundError:
            return None

        def runs(variant: str) -> list[list[Detections]]:
            out = []
            for seed in seeds:
                stored_dets = by[(variant, seed)]["eval"][name]["detections"]
                out.append(
                    [
                        Detections(
                            np.asarray(stored_dets[f.frame_id]["boxes"], dtype=float).reshape(
                                -1, 7
                            ),
                            stored_dets[f.frame_id]["names"],
                            stored_dets[f.frame_id]["scores"],
                        )
                        for f in frames
                    ]
                )
            return out

        intervals = kitti_gap_intervals(
            frames,
            runs(base),
            runs(cand),
            CLASSES,
            fov_only=protocol.eval_in_camera_view,
            resamples=protocol.bootstrap_resamples,
        )
        stored = {
            "id": identity,
            "seeds": seeds,
            "intervals": {k: v.to_json() for k, v in intervals.items()},
        }
        atomic_write_json(path, stored)
    out = {}
    for key, interval in stored["intervals"].items():
        box, cls = key.split("/")
        out[f"{cls} {box.upper()}"] = Interval(**interval)
    return out


def verdict(data: dict[str, Any], intervals: dict[str, Any] | None) -> str:
    """Whether the candidate's gain over the baseline is established, in words."""
    base, cand = PAIR
    car = data["gap"].get("Car 3D", {})
    mean = car.get("mean")
    if mean is None:
        return "Verdict: the pair has no paired seed yet."
    baseline = data["rows"][base]["Car 3D"]["mean"]
    relative = mean / baseline if baseline else None
    interval = intervals.get("Car 3D") if intervals else None
    if interval is None:
        established = "its interval over the test frames is not computed (no test frames here)"
    elif interval.above_zero:
        established = f"**established**: its 95% interval {interval.text(1)} lies above 0"
    elif interval.below_zero:
        established = (
            f"the opposite is established: its 95% interval {interval.text(1)} lies below 0"
        )
    else:
        established = f"**not established**: its 95% interval {interval.text(1)} includes 0"
    seeds = car.get("pairs", 0)
    rel = "n/a" if relative is None else f"{relative:+.1%}"
    return (
        f"Verdict: {ROWS[cand]} - {ROWS[base]} on Car 3D AP = {mean:+.1f} points ({rel}; "
        f"the paper's gain {PAPER_GAIN:+.1%}) over {seeds} paired seed(s); the gain is "
        f"{established}. The interval covers which test frames were labelled, given these "
        "seeds; the seeds' own spread is in the table above."
    )


EXPERIMENT = register(Experiment("real_test", 5, plan, report_section, skip_without_data=True))
