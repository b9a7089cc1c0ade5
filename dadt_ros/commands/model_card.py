"""``dadt model-card``: score a pre-trained checkpoint on every domain and write its card."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt model-card`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "model-card",
        help="write the model card of a pre-trained checkpoint (source and direct-transfer AP)",
        description=(
            "Evaluate --ckpt on held-out source frames and, without finetuning, on the simulated "
            "HDL-64E and Waymo-64 targets and the real KITTI 0005 frames; write a markdown card "
            "(and the metrics as JSON beside it)."
        ),
    )
    parser.add_argument("--ckpt", type=Path, required=True)
    parser.add_argument("--summary", type=Path, required=True, help="summary.json of dadt pretrain")
    parser.add_argument("--out", type=Path, required=True, help="markdown file to write")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt model-card``: write the card of ``--ckpt`` and print it; exit code 0."""
    from dadt_ros.model_card import write_card

    write_card(args.summary, args.ckpt, args.out)
    print(args.out.read_text())
    return 0
