"""The shipped model's card: its training data and schedule, and the domain gap it leaves.

Scores the checkpoint on held-out source frames and, by direct transfer (no finetuning), on the
target domains of the experiments: simulated HDL-64E (KITTI-like), simulated Waymo-64 and the
real KITTI 0005 frames. Every domain is scored inside camera 2's view, as the experiments
score: the model crops the front (x >= 0), and the simulator labels objects all around the
sensor, so an all-around score counts every object behind the car as a miss.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dadt_ros.sim.cache import SimRecipe, ensure_simulated


@dataclass(frozen=True)
class Domain:
    """A domain the card scores the checkpoint on: simulated by ``recipe``, or real."""

    name: str
    description: str
    recipe: SimRecipe | None  # None: the real KITTI 0005 frames
    metric: str = "kitti"


DOMAINS: tuple[Domain, ...] = (
    Domain(
        "source_val",
        "simulated Pandar40 (source), held-out scenes",
        SimRecipe("pandar40", 200, 1000, 0.5),
    ),
    Domain("sim_kitti", "simulated HDL-64E, KITTI-like sizes", SimRecipe("hdl64", 100, 12, 0.0)),
    Domain(
        "sim_waymo",
        "simulated Waymo 64-beam top LiDAR, US sizes",
        SimRecipe("waymo64", 100, 22, 1.0),
        "waymo",
    ),
    Domain("real_kitti", "real KITTI drive 0005, camera view", None),
)


def evaluate_domains(checkpoint: str | Path, progress: bool = True) -> dict[str, Any]:
    """Metrics of ``checkpoint`` per domain (KITTI AP R40; Waymo L1 as well on sim_waymo)."""
    from dadt_ros.data.kitti import KittiDataset
    from dadt_ros.data.shared_data import SharedDataMissing, kitti_0005_root
    from dadt_ros.eval.runner import evaluate_model
    from dadt_ros.models.checkpoint import load_checkpoint

    model, _ = load_checkpoint(checkpoint)
    results: dict[str, Any] = {}
    for domain in DOMAINS:
        if domain.recipe is None:
            try:
                root, fov = kitti_0005_root(), True
            except SharedDataMissing as exc:
                results[domain.name] = {"skipped": str(exc)}
                continue
        else:
            root, fov = ensure_simulated(domain.recipe, progress=progress), True
        frames = list(KittiDataset(root, fov_only=fov))
        metrics = ["kitti"] + (["waymo"] if domain.metric == "waymo" else [])
        results[domain.name] = {
            "description": domain.description,
            "frames": len(frames),
            **{
                m: evaluate_model(model, frames, metric=m, fov_only=fov, progress=progress)
                for m in metrics
            },
        }
    return results


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def card_markdown(summary: dict[str, Any], domains: dict[str, Any]) -> str:
    """Markdown of the model card from a pre-training summary and :func:`evaluate_domains`."""
    plan = summary["plan"]
    lines = [
        "# Shipped model: SECOND-small pre-trained on simulated Pandar40",
        "",
        "Stands in for the paper's AD-PT backbone pre-trained on ONCE (40-beam Pandar40), whose "
        "weights cannot be fetched here.",
        "",
        f"- config: `config/models/{plan['config']}.yaml`",
        f"- data: {summary['data']['num_frames']} simulated `{plan['sensor']}` frames, location "
        f"shift {plan['location_shift']}, seed {plan['seed']}; objects {summary['data']['objects']}",
        f"- schedule: {summary['epochs']} epochs, {summary['steps']} steps, AdamW one-cycle, "
        f"wall time {summary['wall_seconds'] / 60:.1f} min on 2 CPU cores (shared with other work)",
        f"- command: `dadt pretrain --frames {plan['frames']} --val-frames {plan['val_frames']} "
        f"--epochs {summary['epochs']} --threads 1`",
        "",
        "## Direct transfer (no finetuning): 3D AP R40 moderate (BEV in brackets)",
        "",
        "Scored inside camera 2's view in every domain (the model sees only the front; the "
        "simulator labels objects all around the sensor).",
        "",
        "| domain | frames | Car | Pedestrian | Cyclist |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, result in domains.items():
        if "skipped" in result:
            lines.append(f"| {name} | skipped: {result['skipped']} | | | |")
            continue
        cells = []
        for cls in ("Car", "Pedestrian", "Cyclist"):
            per = result["kitti"]["classes"].get(cls)
            if per is None:
                cells.append("-")
                continue
            cells.append(f"{_fmt(per['3d_r40']['moderate'])} ({_fmt(per['bev_r40']['moderate'])})")
        lines.append(
            f"| {name}: {result['description']} | {result['frames']} | " + " | ".join(cells) + " |"
        )
    waymo = domains.get("sim_waymo", {}).get("waymo")
    if waymo:
        lines += [
            "",
            "Waymo L1 on sim_waymo: "
            + ", ".join(
                f"{c} AP {_fmt(v['ap_l1'])} / APH {_fmt(v['aph_l1'])}"
                for c, v in waymo["classes"].items()
            ),
        ]
    ceiling = domains.get("real_kitti", {}).get("kitti", {}).get("ceiling", {})
    if ceiling.get("Car"):
        lines += [
            "",
            "Real KITTI 0005 has few scored Cars: the devkit's R40 caps AP at "
            f"{_fmt(ceiling['Car']['3d_r40']['moderate'])} (moderate) for perfect detections.",
        ]
    lines += ["", "Source validation after each epoch: `val_curve.json` of the pre-training run."]
    lines += ["", *mounting_note(plan["sensor"])]
    return "\n".join(lines) + "\n"


def mounting_note(sensor: str) -> list[str]:
    """How high the training sensor sat, and how to serve the model from another height."""
    from dadt_ros.sensors import PROFILES

    height = PROFILES[sensor].mount_height
    return [
        "## Mounting height",
        "",
        f"The model learnt the road {height:g} m below its sensor (the `{sensor}` profile). "
        "For a LiDAR mounted elsewhere, move each cloud up by the height difference before the "
        "model and its boxes back down: the inference node's `z_shift` parameter, or "
        "`dadt eval --z-shift M|auto` (auto estimates the data's height from its road points). "
        "`docs/results/session3.md` measures what that recovers on the simulated and real "
        "targets.",
    ]


def write_card(summary_path: str | Path, checkpoint: str | Path, out: str | Path) -> dict[str, Any]:
    """Score ``checkpoint`` on the card's domains, write the markdown card to ``out``
    (and the metrics per domain as JSON beside it); those metrics."""
    summary = json.loads(Path(summary_path).read_text())
    domains = evaluate_domains(checkpoint)
    Path(out).write_text(card_markdown(summary, domains))
    Path(out).with_suffix(".json").write_text(json.dumps(domains, indent=2))
    return domains
