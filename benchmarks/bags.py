"""Bag speed: frames/s writing and reading 20 real KITTI 0005 frames (or 120k-point synthetic
frames when the data is absent), MCAP and sqlite3.

Run: ``.venv/bin/python -m benchmarks.bags [--repeats 5] [--json OUT.json]``.
"""

from __future__ import annotations

import tarfile
import tempfile
from pathlib import Path

import numpy as np

from benchmarks import harness
from dadt_ros.data.bags import bag_info, read_bag, write_bag
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.pointfiles import read_kitti_bin
from dadt_ros.paths import cache_dir, shared_data_dir

NUM_FRAMES = 20


def kitti_velodyne_dir() -> Path | None:
    """The extracted KITTI 0005 scans, extracting the shared archive once (as the tests do)."""
    out = cache_dir() / "kitti_0005"
    if not (out / ".extracted").exists():
        archive = shared_data_dir() / "kitti_0005" / "kitti_0005_train.tar.xz"
        if not archive.exists():
            return None
        out.mkdir(parents=True, exist_ok=True)
        with tarfile.open(archive) as tar:
            tar.extractall(out, filter="data")
        (out / ".extracted").touch()
    return next((p for p in out.rglob("velodyne") if p.parent.name == "training"), None)


def load_frames() -> tuple[list[LabelledFrame], str]:
    rng = np.random.default_rng(0)
    velodyne = kitti_velodyne_dir()
    if velodyne is not None:
        scans = [read_kitti_bin(p) for p in sorted(velodyne.glob("*.bin"))[:NUM_FRAMES]]
        source = f"KITTI 0005 {velodyne}"
    else:
        scans = [rng.normal(0, 20, (120_000, 4)).astype(np.float32) for _ in range(NUM_FRAMES)]
        source = "synthetic 120k points"
    frames = []
    for i, points in enumerate(scans):
        boxes = np.column_stack(
            [rng.uniform(-40, 40, (8, 3)), rng.uniform(1, 5, (8, 3)), rng.uniform(-3, 3, 8)]
        )
        frames.append(
            LabelledFrame(f"{i:06d}", points, boxes, ["Car"] * 8, stamp_ns=i * 100_000_000)
        )
    return frames, source


def main(argv: list[str] | None = None) -> int:
    parser = harness.parser(__doc__)
    parser.add_argument("--repeats", type=int, default=5, help="writes and reads per format")
    args = parser.parse_args(argv)
    frames, source = load_frames()
    num_points = np.mean([len(f.points) for f in frames])
    print(harness.cpu_line())
    print(f"{len(frames)} frames from {source}, {num_points:.0f} points/frame on average")
    print(f"{'case':24s} {'p50 s':>8s} {'frames/s':>9s} {'MB/s':>7s}")
    result: dict[str, object] = {"frames": len(frames), "source": source}
    with tempfile.TemporaryDirectory() as scratch:
        for suffix in (".mcap", ".db3"):
            bag = Path(scratch) / f"bench{suffix}"
            write_times, read_times = [], []
            for _ in range(args.repeats):
                with harness.Stopwatch() as write:
                    write_bag(bag, frames, overwrite=True)
                with harness.Stopwatch() as read:
                    count = sum(1 for _ in read_bag(bag))
                write_times.append(write.seconds)
                read_times.append(read.seconds)
                assert count == len(frames)
            megabytes = bag.stat().st_size / 1e6
            with harness.Stopwatch() as info:
                bag_info(bag)
            for what, times in (("write", write_times), ("read", read_times)):
                p50 = harness.percentile(times, 50)
                print(
                    f"{what + ' ' + suffix:24s} {p50:8.3f} {len(frames) / p50:9.1f} {megabytes / p50:7.0f}"
                )
            print(f"{'info ' + suffix:24s} {info.seconds:8.4f}   (bag {megabytes:.1f} MB)")
            result[suffix[1:]] = {
                "megabytes": megabytes,
                "write_ms": harness.summary_ms(write_times),
                "read_ms": harness.summary_ms(read_times),
                "info_ms": info.seconds * 1e3,
            }
    harness.write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
