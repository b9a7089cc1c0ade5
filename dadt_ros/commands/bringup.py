"""``dadt bringup``: detector, adaptation and a bag replay as separate ROS 2 processes, then a
summary (frames processed and skipped, model swaps, AP before and after adaptation)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dadt_ros.commands._argtypes import non_negative_float, positive_float


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt bringup`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "bringup",
        help="run the detector, the adaptation node and a bag replay together",
        description="Start the inference node, the adaptation node and a replay of BAG as "
        "separate processes (and the recorder with --record/--render), wait for the replay and "
        "for the adaptation run it caused (one is requested at the end if none ran), stop "
        "everything with SIGINT (Ctrl-C does the same early), and print a summary: frames "
        "processed and skipped, model updates and swap times, and the AP of the base model and "
        "of the last published one on the held-out frames.",
    )
    parser.add_argument(
        "--bag",
        type=Path,
        help="bag with /points and /labels (default: the sample under bags/, else a simulated "
        "60-frame HDL-64 bag made once in the cache)",
    )
    parser.add_argument(
        "--test-bag",
        type=Path,
        metavar="BAG",
        help="labelled frames no node receives: the base and the adapted model are also scored "
        "on them, the honest test of the adaptation (e.g. a later stretch of the same drive)",
    )
    parser.add_argument(
        "--rate",
        type=non_negative_float,
        default=1.0,
        help="replay speed factor; 0 = as fast as possible (default: 1)",
    )
    parser.add_argument(
        "--no-adapt",
        dest="adapt",
        action="store_false",
        help="run the detector only (no adaptation node)",
    )
    parser.add_argument(
        "--record", type=Path, metavar="OUT.mcap", help="record clouds, labels and detections"
    )
    parser.add_argument(
        "--render",
        type=Path,
        metavar="DIR",
        help="draw bird's-eye-view PNGs of the run (labels and detections) into DIR",
    )
    parser.add_argument(
        "--params",
        type=Path,
        metavar="FILE",
        help="ROS 2 parameters file for both nodes (sections dadt_inference, dadt_adaptation or "
        "/**), applied after the shipped config/*.yaml",
    )
    parser.add_argument(
        "--checkpoint", type=Path, help="initial model of both nodes (default: the shipped one)"
    )
    parser.add_argument(
        "--work-dir",
        type=Path,
        help="frame buffer, logs and downloaded models (default: a new <cache>/bringup/<time>)",
    )
    parser.add_argument(
        "--adapt-timeout",
        type=positive_float,
        default=1800.0,
        metavar="S",
        help="longest wait for the adaptation run after the replay (default: 1800)",
    )
    parser.add_argument(
        "--ready-timeout",
        type=positive_float,
        default=120.0,
        metavar="S",
        help="longest wait for each node to start (default: 120)",
    )
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt bringup``: check the given files, run the nodes and the replay, print the
    summary; exit code 0 when every child exited cleanly, else 1."""
    for name in ("params", "checkpoint", "bag", "test_bag"):
        path = getattr(args, name)
        if path is not None and not path.exists():
            raise FileNotFoundError(f"--{name.replace('_', '-')} {path} does not exist")
    if args.record is not None and args.record.exists():
        raise FileExistsError(f"--record {args.record} exists; choose a new file")
    from dadt_ros.bringup import BringupOptions, run_bringup

    options = BringupOptions(
        bag=args.bag,
        test_bag=args.test_bag,
        rate=args.rate,
        adapt=args.adapt,
        record=args.record,
        render=args.render,
        params=args.params,
        checkpoint=args.checkpoint,
        work_dir=args.work_dir,
        adapt_timeout=args.adapt_timeout,
        ready_timeout=args.ready_timeout,
    )
    return run_bringup(options)
