"""``dadt pretrain``: pre-train the source-domain detector on simulated source-sensor frames."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt pretrain`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "pretrain",
        help="pre-train a detector on simulated source-domain frames (Pandar40 by default)",
        description=(
            "Simulate the source domain once (cached under .cache/sim), train the detector of "
            "--config on it, validate on held-out source scenes after every epoch, and write "
            "model_last.pt, log.csv, val_curve.json and summary.json under --out."
        ),
    )
    parser.add_argument("--config", default="second_small", help="model config name or YAML path")
    parser.add_argument("--sensor", default="pandar40", help="source sensor profile")
    parser.add_argument("--location", type=float, default=0.5, help="simulator location shift")
    parser.add_argument("--frames", type=int, default=3000, help="source training frames")
    parser.add_argument("--val-frames", type=int, default=200, help="source validation frames")
    parser.add_argument("--epochs", type=int, help="override the config's train.epochs")
    parser.add_argument("--batch-size", type=int, help="override train.batch_size")
    parser.add_argument("--lr", type=float, help="override train.lr")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, help="torch CPU threads")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/train_state.pt")
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt pretrain``: simulate the source domain (once), train on it and write the
    model and its logs under ``--out``; exit code 0."""
    from dadt_ros.pretraining import PretrainPlan, run_pretraining

    for name in ("frames", "val_frames"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
    plan = PretrainPlan(
        config=args.config,
        sensor=args.sensor,
        location_shift=args.location,
        frames=args.frames,
        val_frames=args.val_frames,
        seed=args.seed,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        threads=args.threads,
    )
    summary = run_pretraining(plan, args.out, resume=args.resume, progress=not args.no_progress)
    last = summary["val_curve"][-1]["val"] if summary["val_curve"] else {}
    print(
        json.dumps(
            {
                "checkpoint": summary["checkpoint"],
                "epochs": summary["epochs"],
                "wall_seconds": round(summary["wall_seconds"], 1),
                "source_val": last,
            }
        )
    )
    return 0
