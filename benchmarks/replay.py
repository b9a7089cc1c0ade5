"""Replay speed: latency from ``dadt replay`` publishing a cloud to a subscriber in another
process receiving it (p50/p95 ms, 10 Hz as recorded), and the highest rate sustained with
``--rate 0``, for both QoS choices, through the shared-memory profile.

Frames are the first 50 KITTI 0005 scans (~120k points, 1.9 MB per cloud) when the data is
extracted under ``.cache/kitti_0005`` (the test fixtures do that), else synthetic 120k-point
frames. Latency is the subscriber's callback time minus the DDS source timestamp the publisher
stamped at ``publish()`` (one host, one clock).

Run: ``.venv/bin/python -m benchmarks.replay [--json OUT.json]``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks import harness
from dadt_ros.data.bags import write_bag
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.paths import REPO_DIR, cache_dir

NUM_FRAMES = 50
FAST_FRAMES = 200  # --rate 0 runs loop the bag up to this many clouds

os.environ.update(
    ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
    ROS_DOMAIN_ID=os.environ.get("DADT_BENCH_DOMAIN", str(200 + os.getpid() % 30)),
    RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
    FASTRTPS_DEFAULT_PROFILES_FILE=str(REPO_DIR / "config" / "fastdds_shm.xml"),
    PYTHONUNBUFFERED="1",
)


def load_frames() -> tuple[list[LabelledFrame], str]:
    root = cache_dir() / "kitti_0005"
    if (root / "training" / "velodyne").is_dir():
        from dadt_ros.data.kitti import KittiDataset

        dataset = KittiDataset(root)
        frames = [dataset[i] for i in range(min(NUM_FRAMES, len(dataset)))]
        for i, frame in enumerate(frames):
            frame.stamp_ns = (i + 1) * 100_000_000  # 10 Hz, as the sensor records
        return frames, f"KITTI 0005 ({root})"
    rng = np.random.default_rng(0)
    frames = [
        LabelledFrame(
            str(i),
            rng.normal(0, 20, (120_000, 4)).astype(np.float32),
            stamp_ns=(i + 1) * 100_000_000,
        )
        for i in range(NUM_FRAMES)
    ]
    return frames, "synthetic 120k points"


class Receiver:
    """An rclpy subscriber to /points (raw bytes) spun in a thread, noting latencies."""

    def __init__(self, qos_name: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import PointCloud2

        reliability = (
            ReliabilityPolicy.RELIABLE if qos_name == "reliable" else ReliabilityPolicy.BEST_EFFORT
        )
        self.latencies_ms: list[float] = []
        self.receive_times: list[float] = []
        self.sizes: list[int] = []
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("bench_receiver", context=self.context)
        self.node.create_subscription(
            PointCloud2,
            "/points",
            self._on_cloud,
            QoSProfile(depth=10, reliability=reliability),
            raw=True,
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_cloud(self, data: bytes, info: dict) -> None:
        now = time.time_ns()
        self.latencies_ms.append((now - info["source_timestamp"]) / 1e6)
        self.receive_times.append(time.monotonic())
        self.sizes.append(len(data))

    def close(self) -> None:
        import rclpy

        self.stop.set()
        self.thread.join(5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def replay(bag: Path, qos: str, *extra: str) -> tuple[int, float]:
    """Run the replay node to the end; (clouds published, its wall seconds)."""
    command = [
        sys.executable,
        "-m",
        "dadt_ros.commands.replay",
        str(bag),
        "--topics",
        "/points",
        "--qos",
        qos,
        "--wait-subscribers",
        "1",
        "--wait-timeout",
        "30",
        *extra,
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    match = re.search(r"\((\d+) clouds\) in ([\d.]+) s", done.stdout)
    if done.returncode or not match:
        raise RuntimeError(f"replay failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    return int(match.group(1)), float(match.group(2))


def measure(bag: Path, qos: str, *extra: str) -> dict:
    receiver = Receiver(qos)
    try:
        published, wall_s = replay(bag, qos, *extra)
        deadline = time.monotonic() + 2.0
        while len(receiver.latencies_ms) < published and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        receiver.close()
    latencies = np.array(receiver.latencies_ms)
    times = receiver.receive_times
    span = times[-1] - times[0] if len(times) > 1 else float("nan")
    return {
        "published": published,
        "received": len(latencies),
        "publish_hz": published / wall_s if wall_s else float("nan"),
        "receive_hz": (len(times) - 1) / span if len(times) > 1 else float("nan"),
        "p50": harness.percentile(latencies, 50),
        "p95": harness.percentile(latencies, 95),
        "mb": float(np.mean(receiver.sizes)) / 1e6 if receiver.sizes else float("nan"),
    }


def decode_ms(bag: Path) -> float:
    """p50 of rclpy deserialisation + cloud_to_xyzi, what a consumer does next (in-process)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from dadt_ros.data.bags import read_raw_messages
    from dadt_ros.pointcloud import cloud_to_xyzi

    samples = []
    for message in read_raw_messages(bag, ["/points"]):
        with harness.Stopwatch() as watch:
            cloud_to_xyzi(deserialize_message(message.data, PointCloud2))
        samples.append(watch.seconds * 1e3)
    return harness.percentile(samples, 50)


def main(argv: list[str] | None = None) -> int:
    args = harness.parser(__doc__).parse_args(argv)
    frames, source = load_frames()
    result: dict[str, object] = {"frames": len(frames), "source": source}
    with tempfile.TemporaryDirectory() as tmp:
        bag = write_bag(Path(tmp) / "bench.mcap", frames).path
        points = np.mean([len(f.points) for f in frames])
        print(f"frames: {len(frames)} x {points:.0f} points from {source}")
        print(harness.cpu_line())
        print(
            f"{'run':34s} {'sent':>5s} {'got':>5s} {'MB':>5s} {'pub Hz':>7s} {'recv Hz':>8s} "
            f"{'p50 ms':>7s} {'p95 ms':>7s}"
        )
        runs = [
            ("10 Hz (--rate 1), sensor_data", "sensor_data", ()),
            ("10 Hz (--rate 1), reliable", "reliable", ()),
            (
                "max (--rate 0), sensor_data",
                "sensor_data",
                ("--rate", "0", "--loop", "--max-frames", str(FAST_FRAMES)),
            ),
            (
                "max (--rate 0), reliable",
                "reliable",
                ("--rate", "0", "--loop", "--max-frames", str(FAST_FRAMES)),
            ),
        ]
        for name, qos, extra in runs:
            result[name] = r = measure(bag, qos, *extra)
            print(
                f"{name:34s} {r['published']:5d} {r['received']:5d} {r['mb']:5.2f} "
                f"{r['publish_hz']:7.1f} {r['receive_hz']:8.1f} {r['p50']:7.2f} {r['p95']:7.2f}"
            )
        result["decode_p50_ms"] = decode = decode_ms(bag)
        print(f"decode after receipt (deserialize + cloud_to_xyzi), p50: {decode:.2f} ms")
    harness.write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
