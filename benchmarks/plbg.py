"""PLBG speed and accuracy on a real ~120k-point KITTI HDL-64E frame, 64 -> 32 beams.

    .venv/bin/python -m benchmarks.plbg [--runs 20] [--file scan.bin]

Times ``pseudo_low_beam`` end to end (beam fit + assignment + selection) for both clustering
methods, with and without the geometry correction, and with a model fitted beforehand (what a
stream of scans from one sensor can reuse). Prints wall min / p50 / p95 ms and CPU p50 ms
(single thread, so equal to wall on an idle machine), the beams found, the kept
share and, for a KITTI raw frame, the share of points on their true laser row (from the file
order, :func:`dadt_ros.beams.kitti_scan_rows`). Without the real data it falls back to a
synthetic 64-beam scan (accuracy then against its known rows).
"""

from __future__ import annotations

import os

# Pin BLAS/OpenMP pools to one thread before numpy loads: the number is per core.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks import harness  # noqa: E402
from dadt_ros.beams import (  # noqa: E402
    PLBGResult,
    fit_beam_model,
    kitti_scan_rows,
    pseudo_low_beam,
    ring_agreement,
)
from dadt_ros.data.pointfiles import read_kitti_bin  # noqa: E402
from dadt_ros.paths import cache_dir, shared_data_dir  # noqa: E402

TARGET_MS = 30.0


def real_frame() -> Path | None:
    """KITTI 0005 frame 0 if the tests extracted it, else the plain KITTI object sample."""
    extracted = sorted((cache_dir() / "kitti_0005").rglob("velodyne/000000.bin"))
    sample = shared_data_dir() / "kitti_object_sample" / "training" / "velodyne" / "000000.bin"
    return extracted[0] if extracted else (sample if sample.exists() else None)


def synthetic_frame(columns: int = 1900, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 64-laser scan 1.73 m above flat ground (+2 .. -24.8 deg), some nearer returns."""
    rng = np.random.default_rng(seed)
    elevation = np.radians(np.r_[np.linspace(2.0, -8.3, 32), np.linspace(-8.8, -24.8, 32)])
    rows = np.repeat(np.arange(64), columns)
    el = elevation[rows]
    az = np.tile(np.linspace(-np.pi, np.pi, columns, endpoint=False), 64)
    far = np.where(el < -0.01, 1.73 / np.maximum(-np.sin(el), 1e-9), rng.uniform(5, 60, el.shape))
    distance = np.where(rng.random(el.shape) < 0.3, rng.uniform(3.0, 1.0 + far), far)
    xyz = distance[:, None] * np.stack(
        [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1
    )
    return np.column_stack([xyz, rng.random(len(el))]).astype(np.float32), rows


def bench(run: Callable[[], PLBGResult], runs: int) -> tuple[np.ndarray, np.ndarray, PLBGResult]:
    """Wall and CPU milliseconds per run (CPU time is what a busy shared machine distorts least)."""
    results, cpu = [run()], []  # warm-up: imports, first-touch allocations

    def timed_run() -> None:
        start_cpu = time.process_time()
        results[0] = run()
        cpu.append(time.process_time() - start_cpu)

    wall = harness.time_calls(timed_run, runs, warmup=0)
    return np.asarray(wall) * 1e3, np.asarray(cpu) * 1e3, results[0]


def main(argv: list[str] | None = None) -> int:
    parser = harness.parser(__doc__, json_option=False)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--file", type=Path, default=None, help="KITTI .bin (default: real data)")
    args = parser.parse_args(argv)
    path = args.file or real_frame()
    if path is not None:
        points = read_kitti_bin(path)
        rows = kitti_scan_rows(points)
        print(f"frame: {path} ({len(points)} points, KITTI HDL-64E)")
    else:
        points, rows = synthetic_frame()
        print(f"frame: synthetic 64-beam scan ({len(points)} points; real data not found)")
    print(harness.cpu_line())
    valid = (rows >= 0) & (rows < 64)
    model = fit_beam_model(points)
    cases: list[tuple[str, dict[str, Any]]] = [
        ("histogram, geometry auto (default)", dict(method="histogram")),
        ("kmeans (sklearn), geometry auto", dict(method="kmeans")),
        # Without the correction the beam count is overestimated (76 on KITTI 0005): give it.
        ("histogram, geometry none, 64 given", dict(geometry="none", num_beams=64)),
        (
            "kmeans, geometry none, 64 given = paper",
            dict(method="kmeans", geometry="none", num_beams=64),
        ),
        ("histogram, reused model (assign only)", dict(model=model)),
    ]
    print(
        f"{'PLBG 64 -> 32, ' + str(args.runs) + ' runs':44s}"
        f" {'min ms':>7s} {'p50 ms':>7s} {'p95 ms':>7s} {'cpu p50':>7s} "
        f"{'beams':>5s} {'kept':>6s} {'on row':>7s}"
    )
    for name, options in cases:
        ms, cpu, result = bench(partial(pseudo_low_beam, points, 32, **options), args.runs)
        p50, p95 = harness.percentile(ms, 50), harness.percentile(ms, 95)
        on_row = ring_agreement(result.assignment.labels, rows, valid)
        print(
            f"{name:44s} {ms.min():7.1f} {p50:7.1f} {p95:7.1f} {harness.percentile(cpu, 50):7.1f} "
            f"{result.beams_found:5d} "
            f"{result.mask.mean():6.1%} {on_row:7.2%}"
        )
    print(f"target: <= {TARGET_MS:.0f} ms p50 for the default")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
