"""Simulator speed per sensor profile, single-threaded.

    .venv/bin/python -m benchmarks.simulator [--frames 20] [--sensors hdl64,pandar40] [--json OUT.json]

Prints per frame p50 / p90 milliseconds, frames/s (from the p50) and mean points per frame.
Frames run one scene every 5 frames, so scene generation is included at its usual share.
"""

from __future__ import annotations

import os

# Pin BLAS/OpenMP pools to one thread before numpy loads: the number is per core.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


import numpy as np  # noqa: E402

from benchmarks import harness  # noqa: E402
from dadt_ros.sim import PROFILES, simulate  # noqa: E402


def bench(sensor: str, frames: int, seed: int) -> tuple[np.ndarray, float]:
    times, points = [], []
    iterator = simulate(sensor, frames + 1, seed, frames_per_scene=5)
    next(iterator)  # warm-up: first-touch allocations and the ray grid
    while True:
        with harness.Stopwatch() as watch:
            frame = next(iterator, None)
        if frame is None:
            break
        times.append(watch.seconds)
        points.append(len(frame.points))
    return np.asarray(times) * 1e3, float(np.mean(points))


def main(argv: list[str] | None = None) -> int:
    parser = harness.parser(__doc__)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sensors", default=",".join(PROFILES))
    args = parser.parse_args(argv)
    print(harness.cpu_line())
    result = {}
    print(
        f"{'sensor':10s} {'rays':>7s} {'p50 ms':>8s} {'p90 ms':>8s} {'frames/s':>9s} {'points':>8s}"
    )
    for sensor in args.sensors.split(","):
        ms, points = bench(sensor, args.frames, args.seed)
        profile = PROFILES[sensor]
        p50, p90 = harness.percentile(ms, 50), harness.percentile(ms, 90)
        rays = profile.beams * profile.azimuth_steps
        print(f"{sensor:10s} {rays:7d} {p50:8.1f} {p90:8.1f} {1e3 / p50:9.1f} {points:8.0f}")
        result[sensor] = {"ms": harness.summary_ms(ms / 1e3), "points": points, "rays": rays}
    harness.write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
