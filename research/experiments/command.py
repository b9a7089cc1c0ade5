"""``dadt experiment``: the paper's experiments as resumable cells, a markdown report and plots.

:mod:`dadt_ros.commands.experiment` hands ``register`` the ``dadt`` subparsers when this tree is
importable (a checkout); the parser and the handler are here, beside what they run.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from research.experiments import studies as _studies  # noqa: F401  (registers them all)
from research.experiments.registry import experiments

#: The registered experiments in order, and "all" (importing the registry needs no torch).
EXPERIMENT_NAMES = (*experiments(), "all")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt experiment`` (its parser, ``func=handler``) to the ``dadt`` subcommands."""
    parser = subparsers.add_parser(
        "experiment",
        help="reproduce the paper's experiments (vanilla vs DADT) into a report with plots",
        description=(
            "Run one experiment of the DADT paper (real_test: the real protocol, every KITTI 0005 "
            "train frame, scored on its test split; table1: AP vs frames on simulated KITTI/Waymo "
            "targets; real: real KITTI 0005; ablation; lambdas: smaller regulariser weights; "
            "height: the teacher moved to the source sensor's mounting height; continual; semi; "
            "figures; table1_keep and real_folds: the defaults (head kept) on the simulated "
            "targets and on real KITTI cross-validated; keep_lr and keep_dadt: the learning "
            "rate, and DADT's teacher height and weights, of a kept-head finetune; or all) as cells "
            "(target, method, frames, seed): each finetunes the source model and scores it on "
            "held-out frames, written to OUT/cells/ as it finishes. A second run skips finished "
            "cells. OUT/report.md, OUT/results.json and PNGs are rewritten after every "
            "experiment; 'report' only rebuilds them. See docs/results/README.md."
        ),
    )
    parser.add_argument("name", choices=(*EXPERIMENT_NAMES, "report"), help="experiment to run")
    parser.add_argument("--out", type=Path, required=True, help="results folder")
    parser.add_argument(
        "--init", type=Path, help="source checkpoint (default: the shipped model; quick: tiny)"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="minutes-long version: tiny frame counts, 1 seed, 3 steps, 4 evaluation frames",
    )
    parser.add_argument("--seeds", type=int, nargs="+", help="seeds (default 0 1 2; quick: 0)")
    parser.add_argument("--steps", type=int, help="optimiser steps per run (default 200; quick 3)")
    parser.add_argument("--batch-size", type=int, help="batch size (default 4; quick 2)")
    parser.add_argument(
        "--frame-counts",
        type=int,
        nargs="+",
        metavar="N",
        help="run only the finetunes on these frame counts (the report shows the rest pending; "
        "a later run without it computes just them)",
    )
    parser.add_argument("--force", action="store_true", help="recompute finished cells")
    parser.add_argument(
        "--keep-checkpoints",
        action="store_true",
        help="keep every cell's checkpoint under OUT/checkpoints (default: only those reused)",
    )
    parser.add_argument("--threads", type=int, help="torch CPU threads")
    parser.add_argument(
        "--worker",
        type=worker_arg,
        metavar="I/N",
        help="this is worker I (0-based) of N processes sharing OUT: each takes the next cell "
        "no other live worker holds; worker 0 draws the figures",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=handler)


def worker_arg(text: str) -> tuple[int, int]:
    """``I/N`` with 0 <= I < N."""
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N such as 0/2, got {text!r}") from None
    if not (count >= 1 and 0 <= index < count):
        raise argparse.ArgumentTypeError(f"need 0 <= I < N, got {text!r}")
    return index, count


def handler(args: argparse.Namespace) -> int:
    """Run the named experiment(s) into ``args.out`` (``report``: rebuild the report only)."""
    from research.experiments import protocol as protocols
    from research.experiments.runner import run_experiments, write_report

    if args.name == "report":
        print(write_report(args.out))
        return 0
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    make = protocols.quick_protocol if args.quick else protocols.full_protocol
    options = {}
    if args.seeds:
        options["seeds"] = tuple(args.seeds)
    if args.steps is not None:
        options["steps"] = args.steps
    if args.batch_size is not None:
        options["batch_size"] = args.batch_size
    protocol = make(**options)
    report, _ = run_experiments(
        [args.name],
        args.out,
        protocol,
        args.init,
        force=args.force,
        keep_checkpoints=args.keep_checkpoints,
        progress=not args.no_progress,
        command=_rebuild_command(args),
        worker=args.worker,
        frame_counts=args.frame_counts,
    )
    print(report)
    return 0


def _rebuild_command(args: argparse.Namespace) -> str:
    """The command line that makes these cells (recorded in each cell and the report)."""
    words = ["dadt", "experiment", args.name, "--out", str(args.out)]
    for flag in ("init", "steps", "batch_size", "threads"):
        value = getattr(args, flag)
        if value is not None:
            words += [f"--{flag.replace('_', '-')}", str(value)]
    if args.seeds:
        words += ["--seeds", *map(str, args.seeds)]
    if args.frame_counts:
        words += ["--frame-counts", *map(str, args.frame_counts)]
    for flag in ("quick", "force", "keep_checkpoints", "no_progress"):
        if getattr(args, flag):
            words.append(f"--{flag.replace('_', '-')}")
    return shlex.join(words)
