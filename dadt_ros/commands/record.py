"""``dadt record``: write ROS 2 topics to a bag (the replacement for ``ros2 bag record`` where no
ROS 2 CLI is installed)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dadt_ros.commands._argtypes import non_negative_float


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The record options (shared by ``dadt record`` and ``python -m dadt_ros.commands.record``)."""
    parser.add_argument(
        "--out", type=Path, required=True, help="bag to write: X.mcap, X.db3 or a directory"
    )
    parser.add_argument(
        "--topics", nargs="+", required=True, metavar="TOPIC", help="topics to record"
    )
    parser.add_argument(
        "--duration",
        type=non_negative_float,
        default=0.0,
        metavar="S",
        help="stop after S seconds (default: 0, until SIGINT/SIGTERM)",
    )
    parser.add_argument(
        "--qos",
        choices=("auto", "sensor_data", "reliable"),
        default="auto",
        help="subscription QoS; auto matches the publishers found (default: auto)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag at --out")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt record`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "record",
        help="record ROS 2 topics to a bag",
        description="Subscribe to the given topics as they appear (types from the ROS graph) and "
        "write their messages, as received, to a bag. Stops on SIGINT/SIGTERM or after "
        "--duration, closing the bag cleanly, and prints messages per topic.",
    )
    add_arguments(parser)
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    """``dadt record``: record the topics to a bag until stopped (``ros_args``: the ROS
    arguments of the console script); exit code 0."""
    from dadt_ros.nodes.recorder import RecordOptions, run_record

    options = RecordOptions(
        out=args.out,
        topics=args.topics,
        duration=args.duration,
        qos=args.qos,
        overwrite=args.overwrite,
    )
    return run_record(options, ros_args)


def main(args: list[str] | None = None) -> int:
    """``python -m dadt_ros.commands.record --out BAG --topics ... [--ros-args ...]``."""
    from dadt_ros.commands._ros_entry import ros_entry_point

    return ros_entry_point("record", add_arguments, handler, args)


if __name__ == "__main__":
    sys.exit(main())
