"""``dadt render``: bird's-eye-view PNGs of a bag's frames, with label boxes and detections."""

from __future__ import annotations

import argparse
from pathlib import Path

from dadt_ros.commands._argtypes import positive_float, positive_int


def register(subparsers: argparse._SubParsersAction) -> None:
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
        default="/detections",
        help="detection topic, drawn when present (default: /detections)",
    )
    parser.add_argument("--max-frames", type=positive_int, metavar="K", help="draw at most K")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    from dadt_ros.data.bags import read_bag, read_detections
    from dadt_ros.render import render_bev

    detections = read_detections(args.bag, args.detections_topic)
    frames = read_bag(args.bag, points_topic=args.points_topic, labels_topic=args.labels_topic)
    written = with_detections = 0
    for index, frame in enumerate(frames):
        if index % args.every:
            continue
        if args.max_frames is not None and written >= args.max_frames:
            break
        det = detections.get(frame.stamp_ns)
        with_detections += det is not None
        title = (
            f"{args.bag.name}  frame {index}  t={frame.stamp_ns / 1e9:.3f} s  "
            f"{len(frame.boxes)} labels" + (f", {len(det)} detections" if det is not None else "")
        )
        render_bev(
            frame.points,
            path=args.out / f"frame_{index:06d}.png",
            gt_boxes=frame.boxes,
            gt_names=frame.names,
            det=det,
            title=title,
            range_m=args.range_m,
            colour_by=args.colour_by,
        )
        written += 1
    print(f"wrote {written} PNGs ({with_detections} with detections) to {args.out}")
    return 0
