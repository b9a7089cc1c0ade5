"""``dadt train``: train a detector on a KITTI-layout directory (single process or torchrun)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dadt_ros.compute.options import add_compute_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train a detector on labelled KITTI-layout data",
        description=(
            "Train a detector from a model config on a KITTI-layout directory. Writes log.csv, "
            "checkpoints/epoch_NNN.pt, model_last.pt and train_state.pt under --out. For several "
            "processes launch with torchrun, e.g. `torchrun --nproc-per-node 2 -m dadt_ros.cli "
            "train ...` (gloo on CPU, nccl on GPU)."
        ),
    )
    parser.add_argument(
        "--config", default="second_small", help="config name in config/models/ or a YAML path"
    )
    parser.add_argument(
        "--data", required=True, type=Path, help="KITTI-layout root (holding training/)"
    )
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--epochs", type=int, help="override train.epochs")
    parser.add_argument("--batch-size", type=int, help="override train.batch_size")
    parser.add_argument("--lr", type=float, help="override train.lr (one-cycle peak)")
    parser.add_argument("--seed", type=int, help="override train.seed")
    parser.add_argument("--workers", type=int, help="data loader worker processes")
    parser.add_argument(
        "--split", help="train on the ids in DATA/ImageSets/SPLIT.txt (default: every scan)"
    )
    parser.add_argument(
        "--fov-only",
        action="store_true",
        help="keep only points in camera 2's view (KITTI labels nothing outside it)",
    )
    parser.add_argument("--sensor", help="sensor profile name stored in the checkpoint")
    add_compute_arguments(parser, serving=False)
    parser.add_argument("--resume", action="store_true", help="continue from OUT/train_state.pt")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from dadt_ros.compute.device import current_device
    from dadt_ros.data.kitti import KittiDataset
    from dadt_ros.models import build_detector, load_config
    from dadt_ros.train import (
        AugmentConfig,
        DetectionDataset,
        TrainConfig,
        Trainer,
        seed_everything,
    )
    from dadt_ros.train.distributed import cleanup_distributed, init_distributed

    if not args.data.is_dir():
        raise FileNotFoundError(f"data root {args.data} is not a directory")
    config = load_config(args.config)
    train_config = TrainConfig.from_dict(
        config["train"],
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        num_workers=args.workers,
    )
    frames = KittiDataset(args.data, split=args.split, fov_only=args.fov_only)
    if len(frames) == 0:
        raise ValueError(f"no labelled frames under {args.data}")
    info = init_distributed(device=current_device().device)  # --device, applied by dadt_ros.cli
    try:
        seed_everything(train_config.seed)
        model = build_detector(config["model"])
        augment = (
            None if train_config.augment is None else AugmentConfig.from_dict(train_config.augment)
        )
        dataset = DetectionDataset(
            frames,
            model.voxel_grid.point_range,
            model.class_names,
            augment=augment,
            fov_deg=train_config.fov_deg,
            min_points=train_config.min_points,
            seed=train_config.seed,
        )
        sensor = args.sensor or str(frames[0].meta.get("sensor", "unknown"))
        trainer = Trainer(
            model,
            dataset,
            train_config,
            args.out,
            full_config={"model": config["model"], "train": asdict(train_config)},
            sensor=sensor,
            dist_info=info,
            progress=not args.no_progress,
        )
        if args.resume and trainer.resume() and info.is_main:
            print(f"resumed after epoch {trainer.epoch}")
        history = trainer.fit()
        if info.is_main:
            last = history[-1]["loss"] if history else float("nan")
            print(
                f"trained {trainer.epoch} epochs on {len(dataset)} frames; last epoch loss {last:.4f}"
            )
            print(f"model: {args.out / 'model_last.pt'}")
    finally:
        cleanup_distributed()
    return 0
