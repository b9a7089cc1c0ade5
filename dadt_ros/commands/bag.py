"""``dadt bag``: inspect ROS 2 bags of labelled frames and make them from KITTI, the simulator or
Waymo (``/points`` PointCloud2 + ``/labels`` Detection3DArray, see :mod:`dadt_ros.data.bags`)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable
from pathlib import Path

from dadt_ros.data.frame import LabelledFrame


def frame_range(text: str) -> slice:
    """``A:B`` (either side may be empty, Python slice rules) as a slice."""
    start, sep, stop = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return slice(int(start) if start else None, int(stop) if stop else None)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected A:B (e.g. 0:100 or 20:), got {text!r}"
        ) from None


def _output_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, required=True, help="bag to write: X.mcap, X.db3 or a directory"
    )
    parser.add_argument(
        "--storage", choices=("mcap", "sqlite3"), help="storage of a directory bag (default: mcap)"
    )
    parser.add_argument(
        "--frame-id", default="velodyne", help="TF frame of the headers (default: velodyne)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag at --out")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt bag`` and its subcommands (``info``, ``from-kitti``, ``from-sim``,
    ``from-waymo``) to ``subparsers``."""
    parser = subparsers.add_parser(
        "bag",
        help="inspect ROS 2 bags and convert datasets to them",
        description="Inspect ROS 2 bags of labelled frames (/points PointCloud2 + /labels "
        "Detection3DArray) and make them from KITTI, the simulator or Waymo.",
    )
    sub = parser.add_subparsers(dest="bag_command", metavar="SUBCOMMAND", required=True)

    info = sub.add_parser("info", help="topics, counts, duration and rate of a bag")
    info.add_argument("bag", type=Path, help="X.mcap, X.db3 or a rosbag2 directory")
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    info.set_defaults(func=info_handler)

    kitti = sub.add_parser("from-kitti", help="convert a KITTI object-layout root to a bag")
    kitti.add_argument("root", type=Path, help="directory holding training/velodyne")
    kitti.add_argument(
        "--frames", type=frame_range, default=slice(None), help="A:B, frame positions"
    )
    kitti.add_argument(
        "--fov-only", action="store_true", help="keep only points in camera 2's view"
    )
    _output_options(kitti)
    kitti.set_defaults(func=from_kitti_handler)

    sim = sub.add_parser("from-sim", help="write simulated labelled frames to a bag")
    sim.add_argument("--sensor", required=True, help="simulated sensor profile name")
    sim.add_argument("--frames", type=int, required=True, help="number of frames")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    sim.add_argument(
        "--location", default="kitti", help="object-size location shift: kitti, us or a number"
    )
    sim.add_argument(
        "--fov", type=float, help="crop points and labels to this horizontal view (degrees)"
    )
    _output_options(sim)
    sim.set_defaults(func=from_sim_handler)

    waymo = sub.add_parser("from-waymo", help="convert a Waymo Open Dataset tfrecord to a bag")
    waymo.add_argument("file", type=Path, help="segment .tfrecord")
    _output_options(waymo)
    waymo.set_defaults(func=from_waymo_handler)


def format_info(info: dict) -> str:
    """The human-readable ``dadt bag info`` report of :func:`dadt_ros.data.bags.bag_info`'s dict."""
    rate = f"{info['rate_hz']:.2f} Hz" if info["rate_hz"] else "n/a"
    lines = [
        f"bag:       {info['path']} ({info['storage'] or 'unknown storage'})",
        f"messages:  {info['messages']} over {info['duration_s']:.3f} s, clouds at {rate}",
        f"{'topic':24s} {'type':40s} {'count':>7s} {'rate Hz':>8s}",
    ]
    for name, topic in info["topics"].items():
        topic_rate = f"{topic['rate_hz']:.2f}" if topic["rate_hz"] else "-"
        lines.append(f"{name:24s} {topic['type'] or '?':40s} {topic['count']:7d} {topic_rate:>8s}")
    return "\n".join(lines)


def info_handler(args: argparse.Namespace) -> int:
    """``dadt bag info``: print a bag's topics, counts and rates (``--json``: the dict)."""
    from dadt_ros.data.bags import bag_info

    info = bag_info(args.bag)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def _write(
    args: argparse.Namespace, frames: Iterable[LabelledFrame], total: int | None, what: str
) -> int:
    from tqdm import tqdm

    from dadt_ros.data.bags import write_bag

    # delay: no bar flashes up when write_bag refuses at once (e.g. --out exists).
    progress = tqdm(frames, total=total, desc=what, unit="frame", delay=0.5)
    summary = write_bag(
        args.out, progress, storage=args.storage, frame_id=args.frame_id, overwrite=args.overwrite
    )
    print(
        f"wrote {summary.num_frames} frames, {summary.num_boxes} boxes, "
        f"{summary.duration_s:.1f} s to {summary.path} ({summary.storage})"
    )
    return 0


def from_kitti_handler(args: argparse.Namespace) -> int:
    """``dadt bag from-kitti``: write the selected frames of a KITTI-layout root to a bag."""
    from dadt_ros.data.kitti import KittiDataset

    dataset = KittiDataset(args.root, fov_only=args.fov_only)
    indices = range(len(dataset))[args.frames]
    if not indices:
        raise ValueError(f"--frames selects none of the {len(dataset)} frames in {args.root}")
    return _write(args, (dataset[i] for i in indices), len(indices), "kitti")


def from_sim_handler(args: argparse.Namespace) -> int:
    """``dadt bag from-sim``: simulate ``--frames`` frames of a sensor and write them to a bag."""
    from dadt_ros.sim import simulate

    if args.frames < 1:
        raise ValueError(f"--frames must be at least 1, got {args.frames}")
    frames = simulate(
        args.sensor, args.frames, args.seed, location_shift=args.location, fov_deg=args.fov
    )
    return _write(args, frames, args.frames, f"sim {args.sensor}")


def from_waymo_handler(args: argparse.Namespace) -> int:
    """``dadt bag from-waymo``: write the frames of a Waymo v1 ``.tfrecord`` to a bag."""
    from dadt_ros.data.waymo import read_waymo_frames

    return _write(args, read_waymo_frames(args.file), None, "waymo")
