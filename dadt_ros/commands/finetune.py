"""``dadt finetune``: adapt a pre-trained detector to labelled target frames (vanilla or DADT)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dadt_ros.commands._argtypes import positive_float


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "finetune",
        help="finetune a pre-trained detector on ~100 labelled target frames (vanilla or DADT)",
        description=(
            "Finetune --init on frames of a KITTI-layout root (real or simulated). Both methods "
            "keep the pre-trained backbone and start a new head; dadt adds a frozen teacher "
            "backbone fed the target cloud resampled to the source sensor's beams (PLBG) and the BEV "
            "object (L_o) and context (L_c) similarity losses. A seeded part of the frames is "
            "held out to choose the checkpoint written to --out."
        ),
    )
    parser.add_argument("--init", type=Path, help="pre-trained checkpoint (default: shipped model)")
    parser.add_argument("--data", type=Path, required=True, help="KITTI-layout root")
    picked = parser.add_mutually_exclusive_group()
    picked.add_argument("--frames", type=int, help="sample this many frames uniformly (seeded)")
    picked.add_argument("--split", help="use the ids in DATA/ImageSets/SPLIT.txt")
    parser.add_argument("--method", choices=["vanilla", "dadt"], default="dadt")
    parser.add_argument(
        "--no-plbg", action="store_true", help="ablation: teacher sees the original cloud"
    )
    parser.add_argument("--no-lo", action="store_true", help="ablation: no object similarity loss")
    parser.add_argument("--no-lc", action="store_true", help="ablation: no context similarity loss")
    parser.add_argument(
        "--plbg-select",
        choices=["auto", "match", "even"],
        default="auto",
        help="PLBG beams: match keeps the target beams nearest the source sensor's elevations; "
        "even keeps --source-beams evenly spaced beams (the paper's rule); auto (default): "
        "match when the source sensor is a known profile, else even",
    )
    parser.add_argument(
        "--source-sensor",
        help="sensor profile whose elevations 'match' uses (default: the checkpoint's sensor)",
    )
    parser.add_argument(
        "--source-beams", type=int, default=40, help="beams of the source sensor (even PLBG)"
    )
    parser.add_argument(
        "--teacher-height",
        choices=["auto", "align", "off"],
        default="auto",
        help="align: shift the teacher's cloud so the road lies as far below it as below the "
        "source sensor (its profile's mounting height); off: leave it (the paper); auto "
        "(default): align where the source sensor has a profile and the frames show a road",
    )
    parser.add_argument(
        "--target-mount-height",
        type=positive_float,
        metavar="M",
        help="the target sensor's height above the road in metres for --teacher-height align "
        "(default: estimated from the frames' near-field road points)",
    )
    parser.add_argument("--lambda-c", type=float, default=1.0)
    parser.add_argument("--lambda-o", type=float, default=1.0)
    parser.add_argument("--steps", type=int, default=400, help="optimiser steps")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--val-fraction", type=float, default=0.2)
    parser.add_argument("--ema", type=float, help="EMA decay of the weights (e.g. 0.99)")
    parser.add_argument("--metric", choices=["kitti", "waymo"], default="kitti")
    parser.add_argument(
        "--fov-only",
        action="store_true",
        help="real KITTI: train and validate inside camera 2's view, where labels exist",
    )
    parser.add_argument("--threads", type=int, help="torch CPU threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="output checkpoint (.pt)")
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    import shutil

    import numpy as np
    import torch

    from dadt_ros.dadt.tuner import FinetuneConfig, finetune
    from dadt_ros.data.kitti import KittiDataset
    from dadt_ros.models.pretrained import default_checkpoint_path

    if args.threads:
        torch.set_num_threads(args.threads)
    init = args.init or default_checkpoint_path()
    dataset = KittiDataset(args.data, split=args.split, fov_only=args.fov_only)
    indices = np.arange(len(dataset))
    if args.frames is not None:
        if not 2 <= args.frames <= len(dataset):
            raise ValueError(f"--frames must be in 2..{len(dataset)}, got {args.frames}")
        indices = np.sort(
            np.random.default_rng(args.seed).choice(len(dataset), args.frames, replace=False)
        )
    frames = [dataset[int(i)] for i in indices]
    config = FinetuneConfig(
        method=args.method,
        plbg=not args.no_plbg,
        use_lo=not args.no_lo,
        use_lc=not args.no_lc,
        lambda_c=args.lambda_c,
        lambda_o=args.lambda_o,
        source_beams=args.source_beams,
        plbg_select=args.plbg_select,
        source_sensor=args.source_sensor,
        teacher_height=args.teacher_height,
        target_mount_height=args.target_mount_height,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        val_fraction=args.val_fraction,
        ema_decay=args.ema,
        metric=args.metric,
        seed=args.seed,
        # KITTI labels only the camera's view; --fov-only crops points there already.
        fov_deg=None,
    )
    work = args.out.with_suffix("") if args.out.suffix else args.out
    result = finetune(init, frames, config, Path(f"{work}.work"), progress=not args.no_progress)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(result.checkpoint, args.out)
    print(
        json.dumps(
            {
                "checkpoint": str(args.out),
                **{k: v for k, v in result.to_json().items() if k not in ("checkpoint", "history")},
            }
        )
    )
    return 0
