"""Reader throughput: KITTI 0005 frames through KittiDataset (full scan and camera-FOV crop),
CRC-32C, and decoding a synthetic Waymo frame with a full-size TOP range image.

Run: ``.venv/bin/python -m benchmarks.readers [--repeat N]``. Needs ../shared/data for KITTI
(extracted once into the project cache, as the tests do).
"""

from __future__ import annotations

import os
import tarfile
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

from benchmarks import harness
from dadt_ros.data.kitti import KittiDataset
from dadt_ros.data.waymo import (
    LaserCalibration,
    encode_range_image,
    read_waymo_frames,
    write_records,
)
from dadt_ros.data.waymo.crc32c import crc32c
from dadt_ros.data.waymo.proto import encode
from dadt_ros.data.waymo.schema import FRAME
from dadt_ros.paths import cache_dir, shared_data_dir


def kitti_0005_root() -> Path | None:
    out = cache_dir() / "kitti_0005"
    archive = shared_data_dir() / "kitti_0005" / "kitti_0005_train.tar.xz"
    if not (out / ".extracted").exists():
        if not archive.exists():
            return None
        out.mkdir(parents=True, exist_ok=True)
        with tarfile.open(archive) as tar:
            tar.extractall(out, filter="data")
        (out / ".extracted").touch()
    roots = [p.parent for p in out.rglob("training") if (p / "velodyne").is_dir()]
    return roots[0] if roots else None


def time_frames(dataset: KittiDataset, repeat: int) -> np.ndarray:
    times = []
    for _ in range(repeat):
        for i in range(len(dataset)):
            times += harness.time_calls(partial(dataset.__getitem__, i), 1, warmup=0)
    return np.asarray(times)


def report(name: str, seconds: np.ndarray) -> None:
    ms = seconds * 1e3
    print(
        f"{name:34s} {1.0 / seconds.mean():7.1f} frames/s   "
        f"p50 {harness.percentile(ms, 50):6.2f} ms  p90 {harness.percentile(ms, 90):6.2f} ms  "
        f"max {ms.max():6.2f} ms  (n={len(ms)})"
    )


def bench_kitti(repeat: int) -> None:
    root = kitti_0005_root()
    if root is None:
        print("KITTI 0005 not found in shared data: skipped")
        return
    for fov_only in (False, True):
        dataset = KittiDataset(root, fov_only=fov_only)
        dataset[0]  # warm the page cache
        report(f"KittiDataset 0005 fov_only={fov_only}", time_frames(dataset, repeat))


def bench_crc() -> None:
    for size in (4 << 10, 64 << 10, 1 << 20, 16 << 20):
        data = os.urandom(size)
        best = min(harness.time_calls(partial(crc32c, data), 3, warmup=0))
        print(
            f"crc32c {size >> 10:6d} KiB                 {size / best / 1e6:7.1f} MB/s   {best * 1e3:8.2f} ms"
        )


def bench_waymo(repeat: int) -> None:
    # TOP LiDAR range images are 64 x 2650 (Sun et al., CVPR 2020, table 1: 64 beams, 2650 cols).
    height, width = 64, 2650
    rng = np.random.default_rng(0)
    image = np.zeros((height, width, 4), dtype=np.float32)
    image[..., 0] = rng.uniform(2, 75, (height, width)) * (rng.random((height, width)) > 0.1)
    image[..., 1] = rng.exponential(0.2, (height, width))
    extrinsic = np.eye(4)
    extrinsic[:3, 3] = [1.43, 0.0, 2.184]
    calib = LaserCalibration(1, extrinsic, beam_inclinations=np.linspace(-0.31, 0.04, height))
    frame = {
        "context": {"name": "bench", "laser_calibrations": [calib.to_message()]},
        "timestamp_micros": 1,
        "lasers": [
            {"name": 1, "ri_return1": {"range_image_compressed": encode_range_image(image)}}
        ],
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.tfrecord"
        payload = encode(frame, FRAME)
        write_records(path, [payload] * repeat)
        times, start = [], time.perf_counter()
        for _ in read_waymo_frames(path):
            now = time.perf_counter()
            times.append(now - start)
            start = now
    print(f"(Waymo record: {len(payload) / 1e6:.2f} MB, {int((image[..., 0] > 0).sum())} points)")
    report("Waymo frame 64x2650 range image", np.asarray(times))


def main(argv: list[str] | None = None) -> int:
    parser = harness.parser(__doc__, json_option=False)
    parser.add_argument("--repeat", type=int, default=1, help="passes over the KITTI frames")
    args = parser.parse_args(argv)
    print(harness.cpu_line())
    bench_kitti(args.repeat)
    bench_crc()
    bench_waymo(max(5, args.repeat * 5))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
