"""``dadt plbg``: Pseudo Low-Beam Generation, keep a subset of a scan's beams (evenly spaced, or
those nearest a source sensor's elevation table)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from dadt_ros.commands.beams import add_beam_options


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt plbg`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "plbg",
        help="pseudo low-beam copy of a LiDAR scan (e.g. 64 -> 32 beams)",
        description="Find a scan's beams (clustering of the inclination, DADT eq. 1), keep "
        "--beams of them evenly spaced in inclination (or, with --match SENSOR, the beams "
        "nearest that sensor profile's elevations), optionally every n-th point in azimuth, "
        "and write the kept points as a KITTI float32 .bin.",
    )
    parser.add_argument("file", type=Path, help="KITTI .bin or nuScenes .pcd.bin point file")
    from dadt_ros.sensors import PROFILES

    keep = parser.add_mutually_exclusive_group(required=True)
    keep.add_argument("--beams", type=int, help="number of beams to keep, evenly spaced")
    keep.add_argument(
        "--match",
        choices=sorted(PROFILES),
        help="keep the beams nearest this sensor profile's elevations (what DADT's teacher sees)",
    )
    parser.add_argument("--out", type=Path, required=True, help="output KITTI .bin file")
    parser.add_argument(
        "--source-beams",
        type=int,
        default=None,
        help="beams of the source sensor (default: estimate them)",
    )
    parser.add_argument(
        "--azimuth-stride",
        type=int,
        default=1,
        help="also keep only every n-th point of each beam in azimuth (default: 1, all)",
    )
    add_beam_options(parser)
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt plbg``: write the pseudo low-beam copy of a scan and print what was kept."""
    from dadt_ros.beams import pseudo_low_beam
    from dadt_ros.beams.scanfile import read_scan
    from dadt_ros.data.pointfiles import write_kitti_bin
    from dadt_ros.sensors import PROFILES

    points, _, _ = read_scan(args.file, args.format)
    start = time.perf_counter()
    elevations = PROFILES[args.match].elevations_deg if args.match else None
    result = pseudo_low_beam(
        points,
        args.beams,
        source_elevations_deg=elevations,
        num_beams=args.source_beams,
        azimuth_stride=args.azimuth_stride,
        method=args.method,
        geometry=args.geometry,
        min_range=args.min_range,
    )
    elapsed = time.perf_counter() - start
    write_kitti_bin(args.out, result.points)
    summary = {
        "file": str(args.file),
        "out": str(args.out),
        "points": len(points),
        "points_kept": len(result.points),
        "beams_found": result.beams_found,
        "beams_kept": result.beams_kept,
        "kept_beams": [int(b) for b in result.kept_beams],
        "azimuth_stride": args.azimuth_stride,
        "matched_to": args.match,
        "seconds": round(elapsed, 4),
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    print(
        f"{args.file}: kept {len(result.points)} of {len(points)} points "
        f"({len(result.points) / max(len(points), 1):.1%}), {result.beams_kept} of "
        f"{result.beams_found} beams, in {elapsed * 1e3:.0f} ms -> {args.out}"
    )
    return 0
