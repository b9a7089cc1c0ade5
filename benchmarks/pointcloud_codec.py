"""PointCloud2 codec speed: a 120k-point x, y, z, intensity float32 cloud, numpy vs a struct loop.

Targets: decode (``cloud_to_xyzi``) <= 1 ms, encode (``xyzi_to_cloud_fields``) <= 2 ms.
Run: ``.venv/bin/python -m benchmarks.pointcloud_codec [--json OUT.json]``.
"""

from __future__ import annotations

import struct

import numpy as np

from benchmarks import harness
from dadt_ros.pointcloud import (
    PointCloud2Data,
    cloud_to_array,
    cloud_to_xyzi,
    xyzi_to_cloud_fields,
)

NUM_POINTS = 120_000


def naive_decode(cloud: PointCloud2Data) -> np.ndarray:
    """The baseline: unpack each point's four floats with struct."""
    offsets = {f.name: f.offset for f in cloud.fields}
    fmt = "<f" if not cloud.is_bigendian else ">f"
    rows = []
    for index in range(cloud.width * cloud.height):
        base = index * cloud.point_step
        x = struct.unpack_from(fmt, cloud.data, base + offsets["x"])[0]
        y = struct.unpack_from(fmt, cloud.data, base + offsets["y"])[0]
        z = struct.unpack_from(fmt, cloud.data, base + offsets["z"])[0]
        if x != x or y != y or z != z:  # NaN check, as the numpy path drops them too
            continue
        rows.append((x, y, z, struct.unpack_from(fmt, cloud.data, base + offsets["intensity"])[0]))
    return np.array(rows, dtype=np.float32)


def naive_encode(points: np.ndarray) -> bytes:
    out = bytearray(16 * len(points))
    for index, (x, y, z, intensity) in enumerate(points.tolist()):
        struct.pack_into("<ffff", out, 16 * index, x, y, z, intensity)
    return bytes(out)


def main(argv: list[str] | None = None) -> int:
    args = harness.parser(__doc__).parse_args(argv)
    rng = np.random.default_rng(0)
    points = rng.normal(scale=20.0, size=(NUM_POINTS, 4)).astype(np.float32)
    ring = rng.integers(0, 64, NUM_POINTS)
    cloud = xyzi_to_cloud_fields(points)
    cloud_ring = xyzi_to_cloud_fields(points, ring)
    assert np.array_equal(naive_decode(cloud), cloud_to_xyzi(cloud)[0])
    assert naive_encode(points) == cloud.data

    cases = [
        ("decode cloud_to_xyzi", lambda: cloud_to_xyzi(cloud), 300),
        ("decode cloud_to_xyzi +ring (step 20)", lambda: cloud_to_xyzi(cloud_ring), 300),
        ("decode cloud_to_array (view)", lambda: cloud_to_array(cloud), 300),
        ("encode xyzi_to_cloud_fields", lambda: xyzi_to_cloud_fields(points), 300),
        ("encode xyzi_to_cloud_fields +ring", lambda: xyzi_to_cloud_fields(points, ring), 300),
        ("baseline decode struct loop", lambda: naive_decode(cloud), 5),
        ("baseline encode struct loop", lambda: naive_encode(points), 5),
    ]
    print(harness.cpu_line())
    print(f"{NUM_POINTS} points, x/y/z/intensity float32")
    print(f"{'case':40s} {'p50 ms':>9s} {'p95 ms':>9s}")
    result = {}
    for name, fn, repeats in cases:
        result[name] = summary = harness.summary_ms(harness.time_calls(fn, repeats))
        print(f"{name:40s} {summary['p50']:9.3f} {summary['p95']:9.3f}")
    harness.write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
