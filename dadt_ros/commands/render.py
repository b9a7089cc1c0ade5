"""``dadt render``: bird's-eye-view PNGs of a bag's frames, with label boxes and detections."""

from __future__ import annotations

import argparse
from pathlib import Path

from dadt_ros.commands._argtypes import positive_float, positive_int


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt render`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "render",
        help="draw bird's-eye-view PNGs of a bag's frames",
        description="Draw each frame of a bag from above: points coloured by height or "
        "intensity, label boxes (green) and detections (coloured by class, with scores) from "
        "a Detection3DArray topic with the clouds' stamps. Writes DIR/frame_NNNNNN.png.",
    )
    parser.add_argument("bag", type=Path, help="X.mcap, X.db3 or a rosbag2 directory")
    parser.add_argument("--out", type=Path, required=True, help="directory for the PNGs")
    parser.add_argument(
        "--every", type=positive_int, default=1, metavar="N", help="draw every N-th frame"
    )
    parser.add_argument(
        "--range",
        dest="range_m",
        type=positive_float,
        default=50.0,
        metavar="M",
        help="half-width of the view in metres (default: 50)",
    )
    parser.add_argument(
        "--colour-by", choices=("height", "intensity"), default="height", help="point colours"
    )
    parser.add_argument("--points-topic", default="/points", help="cloud topic (default: /points)")
    parser.add_argument("--labels-topic", default="/labels", help="label topic (default: /labels)")
    parser.add_argument(
        "--detections-topic",
        default="/dadt/detections",
        help="detection topic, drawn when present (default: /dadt/detections)",
    )
    parser.add_argument("--max-frames", type=positive_int, metavar="K", help="draw at most K")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt render``: draw the bag's frames as PNGs and say how many; exit code 0."""
    from dadt_ros.render import render_bag

    written, with_detections = render_bag(
        args.bag,
        args.out,
        every=args.every,
        range_m=args.range_m,
        colour_by=args.colour_by,
        points_topic=args.points_topic,
        labels_topic=args.labels_topic,
        detections_topic=args.detections_topic,
        max_frames=args.max_frames,
    )
    print(f"wrote {written} PNGs ({with_detections} with detections) to {args.out}")
    return 0
