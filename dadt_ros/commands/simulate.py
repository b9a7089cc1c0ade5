"""``dadt simulate``: write simulated labelled LiDAR frames in the KITTI object layout."""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

from dadt_ros.sensors import PROFILES


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt simulate`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "simulate",
        help="simulate labelled LiDAR frames of a sensor into a KITTI-layout directory",
        description="Ray-cast procedural street scenes with a real sensor's beam pattern and "
        "write velodyne/label_2/calib/sim_meta files in the KITTI object layout (docs/simulator.md).",
    )
    parser.add_argument("--sensor", required=True, choices=sorted(PROFILES), help="sensor profile")
    parser.add_argument("--frames", type=int, required=True, help="number of frames to write")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument(
        "--out", type=Path, required=True, help="output root (gets training/, ImageSets/)"
    )
    parser.add_argument(
        "--location",
        default="kitti",
        help="object size domain: kitti, us, or a number (0 = kitti, 1 = us; default: kitti)",
    )
    parser.add_argument(
        "--frames-per-scene", type=int, default=10, help="frames before a new scene (default: 10)"
    )
    parser.add_argument(
        "--fov", type=float, default=None, help="crop to this horizontal field of view, degrees"
    )
    parser.add_argument("--split", default="train", help="ImageSets split name (default: train)")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt simulate``: simulate the frames and write them in the KITTI layout; exit code 0."""
    from tqdm import tqdm

    from dadt_ros.sim import simulate
    from dadt_ros.sim.kitti_writer import KittiWriter

    frames = simulate(
        args.sensor,
        args.frames,
        args.seed,
        location_shift=args.location,
        frames_per_scene=args.frames_per_scene,
        fov_deg=args.fov,
    )
    classes: Counter[str] = Counter()
    points = 0
    start = time.perf_counter()
    with KittiWriter(args.out, args.split) as writer:
        for frame in tqdm(frames, total=args.frames, unit="frame", desc=f"simulate {args.sensor}"):
            writer.write(frame)
            points += len(frame.points)
            classes.update(str(n) for n in frame.names)
    elapsed = max(time.perf_counter() - start, 1e-9)
    count = len(writer.written)
    print(f"wrote {count} {args.sensor} frames to {args.out}")
    print(f"frames/s: {count / elapsed:.2f}")
    print(f"mean points/frame: {points / max(count, 1):.0f}")
    print(
        "objects: " + (", ".join(f"{name} {classes[name]}" for name in sorted(classes)) or "none")
    )
    return 0
