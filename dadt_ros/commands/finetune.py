"""``dadt finetune``: adapt a pre-trained detector to labelled target frames (vanilla or DADT).

The finetuning options are :mod:`dadt_ros.dadt.options`' (one argument each); this module adds
only what a command needs around them: the data, the frames, the output.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from dadt_ros.dadt.options import add_arguments, from_arguments

if TYPE_CHECKING:
    from dadt_ros.dadt.tuner import FinetuneResult


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt finetune`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "finetune",
        help="finetune a pre-trained detector on ~100 labelled target frames (vanilla or DADT)",
        description=(
            "Finetune --init on frames of a KITTI-layout root (real or simulated). Both methods "
            "keep the pre-trained backbone and, by default, its head (--head new starts a new "
            "one, as the paper); dadt adds a frozen teacher backbone fed the target cloud "
            "resampled to the source sensor's beams (PLBG) and the BEV object (L_o) and context "
            "(L_c) similarity losses. A seeded part of the frames is held out to choose the "
            "checkpoint written to --out (the last one when fewer than 5 frames validate). Real "
            "KITTI is trained and validated inside camera 2's view unless --camera-view off."
        ),
    )
    parser.add_argument("--init", type=Path, help="pre-trained checkpoint (default: shipped model)")
    parser.add_argument("--data", type=Path, required=True, help="KITTI-layout root")
    picked = parser.add_mutually_exclusive_group()
    picked.add_argument("--frames", type=int, help="sample this many frames uniformly (seeded)")
    picked.add_argument("--split", help="use the ids in DATA/ImageSets/SPLIT.txt")
    add_arguments(parser)
    parser.add_argument(
        "--fov-only",
        dest="camera_view",
        action="store_const",
        const="on",
        help="the same as --camera-view on",
    )
    parser.add_argument("--out", type=Path, required=True, help="output checkpoint (.pt)")
    parser.add_argument(
        "--no-gate",
        dest="gate",
        action="store_false",
        help="write the finetuned checkpoint even when the starting model scores higher on the "
        "validation frames (by default --init is written then: a finetune never leaves you "
        "worse off on the frames that validate it)",
    )
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt finetune``: finetune ``--init`` on the target frames and write the checkpoint
    and its logs under ``--out``; exit code 0."""
    import shutil

    import numpy as np

    from dadt_ros.dadt.tuner import FinetuneConfig, finetune
    from dadt_ros.data.kitti import KittiDataset
    from dadt_ros.models.pretrained import default_checkpoint_path

    # KITTI labels only the camera's view; camera_view crops the points there, not fov_deg.
    # precision and threads are applied by dadt_ros.cli before this runs.
    config = FinetuneConfig(**from_arguments(args), fov_deg=None)
    init = args.init or default_checkpoint_path()
    dataset = KittiDataset(args.data, split=args.split)
    indices = np.arange(len(dataset))
    if args.frames is not None:
        if not 2 <= args.frames <= len(dataset):
            raise ValueError(f"--frames must be in 2..{len(dataset)}, got {args.frames}")
        indices = np.sort(
            np.random.default_rng(args.seed).choice(len(dataset), args.frames, replace=False)
        )
    frames = [dataset[int(i)] for i in indices]
    work = args.out.with_suffix("") if args.out.suffix else args.out
    result = finetune(
        init,
        frames,
        config,
        Path(f"{work}.work"),
        progress=not args.no_progress,
        log=lambda message: print(f"dadt finetune: {message}", file=sys.stderr),
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    written = result.checkpoint
    if args.gate and start_wins(result):
        written = Path(init)
        result.kept = "start"
        print(
            f"dadt finetune: the starting model scores {result.start_val_score:.2f} on the "
            f"validation frames, the best finetuned checkpoint {result.val_score:.2f}: writing "
            "the starting model (--no-gate writes the finetuned one)",
            file=sys.stderr,
        )
    shutil.copyfile(written, args.out)
    print(
        json.dumps(
            {
                "checkpoint": str(args.out),
                **{k: v for k, v in result.to_json().items() if k not in ("checkpoint", "history")},
            }
        )
    )
    return 0


def start_wins(result: FinetuneResult) -> bool:
    """Whether the model the run started from is the better one to hand back: it scored
    higher on the validation frames, and it is the same detector (its own head and
    classes: a new head or other classes would not be what was asked for)."""
    if result.start_val_score is None or not result.start_is_init:
        return False
    return result.start_val_score > result.val_score  # a tie keeps the finetune, as the node does
