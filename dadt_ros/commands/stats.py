"""``dadt stats``: what the labelled objects of a KITTI-layout root look like to the LiDAR
(:mod:`dadt_ros.eval.object_stats`), to set a simulated root beside a real one."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dadt_ros.commands.detect import frame_range


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt stats`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "stats",
        help="points, sizes and intensity of the labelled objects of a KITTI-layout root",
        description="Measure, per class, the points inside each labelled box by range, the "
        "share of them in the box's upper part, their intensity and the boxes' sizes, and per "
        "frame the points above the road that belong to no labelled object. Run it on a real "
        "and a simulated root to compare them.",
    )
    parser.add_argument("--data", type=Path, required=True, help="KITTI object-layout root")
    parser.add_argument("--split", help="read ROOT/ImageSets/NAME.txt (default: every frame)")
    parser.add_argument("--frames", type=frame_range, metavar="A:B", help="frame positions A..B-1")
    parser.add_argument(
        "--fov-only",
        action="store_true",
        help="only points and boxes in camera 2's view (real KITTI labels only that view)",
    )
    parser.add_argument(
        "--classes",
        default="Car,Van,Pedestrian,Cyclist",
        help="comma-separated label names to measure (default: %(default)s)",
    )
    parser.add_argument(
        "--mount-height",
        type=float,
        metavar="M",
        help="the sensor's height above the road in metres (default: estimated from the "
        "frames' road points)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt stats``: measure the labelled objects of the root and print the statistics."""
    import dataclasses

    from dadt_ros.beams.mounting import estimate_mount_height
    from dadt_ros.data.loading import load_frames
    from dadt_ros.eval.camera_view import frame_camera, prepare_points, restrict_to_camera_view
    from dadt_ros.eval.object_stats import format_stats, object_stats

    classes = [c.strip() for c in args.classes.split(",") if c.strip()]
    if not classes:
        raise ValueError("--classes names no class")
    frames = list(
        load_frames(
            args.data, split=args.split, frame_range=args.frames, require_calib=args.fov_only
        )
    )
    if not frames:
        raise ValueError(f"{args.data}: no frames selected")
    height = args.mount_height
    if height is None:
        height = estimate_mount_height(f.points for f in frames)
    if args.fov_only:
        cropped = []
        for frame in frames:
            calib, size = frame_camera(frame)
            points = prepare_points(frame.points, fov_only=True, calib=calib, image_size=size)
            cropped.append(dataclasses.replace(restrict_to_camera_view(frame), points=points))
        frames = cropped
    result = object_stats(frames, classes, height)
    result["data"] = str(args.data)
    result["mount_height_m"] = height
    print(json.dumps(result) if args.json else format_stats(result, str(args.data)))
    return 0
