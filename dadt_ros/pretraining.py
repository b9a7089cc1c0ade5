"""Source-domain pre-training: the stand-in for AD-PT's pre-trained backbone (whose weights
cannot be fetched here). A detector is trained on simulated frames of the paper's source sensor
(the 40-beam Pandar40 of ONCE), validated on held-out source frames each epoch, and described by
a model card.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from dadt_ros.sim.cache import SimRecipe, ensure_simulated


@dataclass
class PretrainPlan:
    """What ``dadt pretrain`` does: the model config, the simulated source domain, the
    frames, the training settings and where the run goes."""

    config: str = "second_small"
    sensor: str = "pandar40"
    location_shift: float = 0.5
    frames: int = 3000
    val_frames: int = 200
    seed: int = 0
    epochs: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    threads: int | None = None
    workers: int | None = 1  # one loader process overlaps reading frames with training


def label_counts(root: Path) -> dict[str, int]:
    """Objects per class name in a KITTI-layout root, from the label files alone (fast)."""
    counts: Counter = Counter()
    for path in sorted((Path(root) / "training" / "label_2").glob("*.txt")):
        counts.update(line.split(maxsplit=1)[0] for line in path.read_text().splitlines() if line)
    return dict(sorted(counts.items()))


def run_pretraining(
    plan: PretrainPlan, out_dir: str | Path, *, resume: bool = False, progress: bool = True
) -> dict[str, Any]:
    """Simulate (once) and train; returns the summary also written to ``out_dir/summary.json``."""
    import torch

    from dadt_ros.data.kitti import KittiDataset
    from dadt_ros.eval.runner import evaluate_model
    from dadt_ros.models import build_detector, load_config
    from dadt_ros.train import (
        AugmentConfig,
        DetectionDataset,
        TrainConfig,
        Trainer,
        seed_everything,
    )

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if plan.threads:
        torch.set_num_threads(plan.threads)
    train_root = ensure_simulated(
        SimRecipe(plan.sensor, plan.frames, plan.seed, plan.location_shift), progress=progress
    )
    # Validation scenes come from another seed: no scene is shared with training.
    val_root = ensure_simulated(
        SimRecipe(plan.sensor, plan.val_frames, plan.seed + 1000, plan.location_shift),
        progress=progress,
    )
    config = load_config(plan.config)
    train_config = TrainConfig.from_dict(
        config["train"],
        epochs=plan.epochs,
        batch_size=plan.batch_size,
        lr=plan.lr,
        seed=plan.seed,
        num_workers=plan.workers,
    )
    # Simulated source frames are labelled all around the car: train on the whole crop.
    train_config.fov_deg = None
    seed_everything(train_config.seed)
    model = build_detector(config["model"])
    dataset = DetectionDataset(
        KittiDataset(train_root),
        model.voxel_grid.point_range,
        model.class_names,
        augment=AugmentConfig.from_dict(train_config.augment) if train_config.augment else None,
        fov_deg=None,
        min_points=train_config.min_points,
        seed=train_config.seed,
    )
    val = [KittiDataset(val_root)[i] for i in range(plan.val_frames)]
    summary_info = {
        "num_frames": len(dataset),
        "objects": label_counts(train_root),
        "point_range": list(dataset.point_range),
        "sensor": plan.sensor,
        "location_shift": plan.location_shift,
    }
    trainer = Trainer(
        model,
        dataset,
        train_config,
        out_dir,
        full_config={"model": config["model"], "train": asdict(train_config)},
        sensor=plan.sensor,
        data_summary=summary_info,
        progress=progress,
    )
    curve: list[dict[str, Any]] = []

    def on_epoch_end(epoch: int, summary: dict[str, float]) -> None:
        result = evaluate_model(trainer.model, val, metric="kitti", progress=False)
        curve.append({"epoch": epoch, "loss": summary.get("loss"), "val": result["classes"]})
        (out_dir / "val_curve.json").write_text(json.dumps(curve, indent=2))

    trainer.on_epoch_end = on_epoch_end  # type: ignore[method-assign]
    if resume:
        trainer.resume()
    started = time.perf_counter()
    trainer.fit()
    summary = {
        "plan": asdict(plan),
        "epochs": trainer.epoch,
        "steps": trainer.step,
        "wall_seconds": time.perf_counter() - started,
        "train_root": str(train_root),
        "val_root": str(val_root),
        "data": summary_info,
        "val_curve": curve,
        "checkpoint": str(out_dir / "model_last.pt"),
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
