"""``dadt beams``: find the beams of a LiDAR scan and, for nuScenes, score them against its rings."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from dadt_ros.beams.clustering import METHODS
from dadt_ros.beams.model import DEFAULT_MIN_RANGE
from dadt_ros.beams.scanfile import FORMATS


def add_beam_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``dadt beams`` and ``dadt plbg``."""
    parser.add_argument(
        "--format",
        choices=FORMATS,
        default=None,
        help="point file format (default: nuscenes for *.pcd.bin, kitti otherwise)",
    )
    parser.add_argument(
        "--method",
        choices=METHODS,
        default="histogram",
        help="1-D clustering: histogram (exact k-means on a 0.01 deg histogram, fast) or kmeans "
        "(scikit-learn KMeans, the paper's method); default: histogram",
    )
    parser.add_argument(
        "--geometry",
        choices=("auto", "none"),
        default="auto",
        help="auto: correct inclinations for laser block heights and the moving origin first; "
        "none: plain eq. 1 inclination (default: auto)",
    )
    parser.add_argument(
        "--min-range",
        type=float,
        default=DEFAULT_MIN_RANGE,
        help=f"ignore nearer points when fitting, metres (default: {DEFAULT_MIN_RANGE})",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt beams`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "beams",
        help="find the beams of a LiDAR scan by clustering point inclinations",
        description="Assign every point of a scan to a beam (clustering of its inclination, "
        "DADT eq. 1) and report the beams. For nuScenes files, whose 5th column is the true "
        "ring, also report how many points the clustering (made without the ring) puts on "
        "their ring.",
    )
    parser.add_argument("file", type=Path, help="KITTI .bin or nuScenes .pcd.bin point file")
    parser.add_argument(
        "--beams", type=int, default=None, help="number of beams (default: estimate it)"
    )
    add_beam_options(parser)
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt beams``: cluster a scan's points into beams and print them (and, for nuScenes
    files, the agreement with the true ring); exit code 0."""
    import numpy as np

    from dadt_ros.beams import assign_beams, ring_agreement
    from dadt_ros.beams.scanfile import read_scan

    points, ring, fmt = read_scan(args.file, args.format)
    start = time.perf_counter()
    assignment = assign_beams(
        points, args.beams, method=args.method, geometry=args.geometry, min_range=args.min_range
    )
    elapsed = time.perf_counter() - start
    summary = {
        "file": str(args.file),
        "format": fmt,
        "points": len(points),
        "beams_found": assignment.num_beams,
        "beam_counts": [int(c) for c in assignment.counts],
        "beam_inclinations_deg": [round(float(np.degrees(c)), 3) for c in assignment.centers],
        "method": args.method,
        "geometry": assignment.model.geometry.to_dict(),
        "seconds": round(elapsed, 4),
    }
    if ring is not None:
        far = np.linalg.norm(points[:, :3], axis=1) >= args.min_range
        summary["ring_agreement"] = round(ring_agreement(assignment.labels, ring, far), 5)
        summary["ring_agreement_all"] = round(ring_agreement(assignment.labels, ring), 5)
        summary["ring_agreement_min_range_m"] = args.min_range
    if args.json:
        print(json.dumps(summary))
        return 0
    counts = assignment.counts
    incl = summary["beam_inclinations_deg"]
    print(
        f"{args.file}: {len(points)} points, {assignment.num_beams} beams "
        f"({args.method}, geometry {args.geometry}) in {elapsed * 1e3:.0f} ms"
    )
    print(
        f"  inclination {incl[0]:.2f} .. {incl[-1]:.2f} deg; points per beam "
        f"min {counts.min()} / median {int(np.median(counts))} / max {counts.max()}"
    )
    print(f"  laser block apex heights: {summary['geometry']['block_heights_m']} m")
    if ring is not None:
        print(
            f"  ring agreement: {summary['ring_agreement']:.1%} of points >= {args.min_range} m, "
            f"{summary['ring_agreement_all']:.1%} of all"
        )
    return 0
