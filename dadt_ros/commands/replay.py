"""``dadt replay``: publish a bag's messages on ROS 2 topics with their recorded timing (the
replacement for ``ros2 bag play`` where no ROS 2 CLI is installed)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dadt_ros.commands._argtypes import non_negative_float, positive_int


def topic_count(text: str) -> tuple[str, int]:
    """``TOPIC=N`` with N >= 1."""
    topic, sep, count = text.rpartition("=")
    if not sep or not topic:
        raise argparse.ArgumentTypeError(f"expected TOPIC=N, got {text!r}")
    return topic, positive_int(count)


def remap_rule(text: str) -> tuple[str, str]:
    """``FROM:=TO`` (the ROS remapping syntax), both sides non-empty."""
    source, sep, target = text.partition(":=")
    if not sep or not source or not target:
        raise argparse.ArgumentTypeError(f"expected FROM:=TO, got {text!r}")
    return source, target


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The replay options (shared by ``dadt replay`` and ``python -m dadt_ros.commands.replay``)."""
    parser.add_argument("bag", type=Path, help="X.mcap, X.db3 or a rosbag2 directory")
    parser.add_argument(
        "--rate",
        type=non_negative_float,
        default=1.0,
        help="speed factor on the recorded timing; 0 publishes as fast as possible (default: 1)",
    )
    parser.add_argument("--loop", action="store_true", help="start over at the end of the bag")
    parser.add_argument(
        "--topics", nargs="+", metavar="TOPIC", help="replay only these topics (default: all)"
    )
    parser.add_argument(
        "--clock",
        action="store_true",
        help="publish the bag time on /clock (rosgraph_msgs/Clock) for nodes with use_sim_time",
    )
    parser.add_argument(
        "--qos",
        choices=("bag", "sensor_data", "reliable"),
        default="bag",
        help="bag: each topic as its recorded publishers offered it (rosbag2's "
        "offered_qos_profiles, transient-local latching included; reliable where the bag has "
        "none); sensor_data: best effort, depth 5; reliable: depth --queue (default: bag)",
    )
    parser.add_argument(
        "--queue",
        type=positive_int,
        default=10,
        help="history depth of reliable publishers (the least for bag QoS; default: 10)",
    )
    parser.add_argument(
        "--remap",
        type=remap_rule,
        nargs="+",
        action="extend",
        metavar="FROM:=TO",
        help="publish bag topic FROM on TO; several rules after one --remap, as ros2 bag play "
        "takes them (a repeated --remap adds its rules)",
    )
    parser.add_argument(
        "--start-offset",
        type=non_negative_float,
        default=0.0,
        metavar="S",
        help="start S seconds after the bag's first message (every loop too; default: 0)",
    )
    parser.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="before publishing, wait until every replayed topic has N subscribers",
    )
    parser.add_argument(
        "--wait-topic",
        type=topic_count,
        action="append",
        metavar="TOPIC=N",
        help="before publishing, wait until TOPIC (its name after --remap) has N subscribers "
        "(repeatable; overrides --wait-subscribers for that topic)",
    )
    parser.add_argument(
        "--wait-timeout",
        type=non_negative_float,
        default=0.0,
        metavar="S",
        help="give up waiting for subscribers after S seconds (default: 0, wait forever)",
    )
    parser.add_argument(
        "--max-frames",
        type=positive_int,
        metavar="K",
        help="stop after K point clouds (all loops together) and the messages recorded at the "
        "same time as the K-th (its labels)",
    )
    parser.add_argument(
        "--summary-json",
        type=Path,
        metavar="FILE",
        help="also write what was replayed (messages per topic, clouds, passes) to FILE as JSON",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "replay",
        help="publish a bag on ROS 2 topics with its recorded timing",
        description="Publish a bag's messages (their recorded CDR bytes) on ROS 2 topics, timed "
        "as recorded and scaled by --rate. Stops at the end (or --max-frames), or on "
        "SIGINT/SIGTERM, and prints messages per topic.",
    )
    add_arguments(parser)
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    from dadt_ros.nodes.replay import ReplayOptions, run_replay

    options = ReplayOptions(
        bag=args.bag,
        rate=args.rate,
        loop=args.loop,
        topics=args.topics,
        clock=args.clock,
        qos=args.qos,
        queue=args.queue,
        wait_subscribers=args.wait_subscribers,
        wait_topics=dict(args.wait_topic or []),
        wait_timeout=args.wait_timeout,
        max_frames=args.max_frames,
        remap=dict(args.remap or []),
        start_offset=args.start_offset,
        summary_json=args.summary_json,
    )
    return run_replay(options, ros_args)


def main(args: list[str] | None = None) -> int:
    """``python -m dadt_ros.commands.replay BAG [options] [--ros-args ...]``."""
    from dadt_ros.commands._ros_entry import ros_entry_point

    return ros_entry_point("replay", add_arguments, handler, args)


if __name__ == "__main__":
    sys.exit(main())
