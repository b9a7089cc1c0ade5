"""End-to-end latency of the inference node: a cloud published in this process at 10 Hz, its
detections received back in this process, the node running in another; and the swap gap.

    .venv/bin/python -m benchmarks.inference_node [--frames 100] [--rate 10] [--threads 1]
        [--frame FILE.bin] [--qos sensor_data]

The cloud is KITTI drive 0005 frame 000000 when the test cache holds it (test/conftest.py
extracts it), else 120k synthetic points. The model is the shipped checkpoint when present, else
a randomly initialised ``config/models/second_small.yaml`` (random weights: the head's initial
bias puts many peaks near the threshold, a pessimistic decode). Halfway through, a model update
(another checkpoint of the same architecture) is published; the swap gap is the time between the
last detections of the old model and the first of the new one, next to the usual frame interval.
"""

from __future__ import annotations

import argparse
import array
import hashlib
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks import harness
from dadt_ros.paths import REPO_DIR, cache_dir

KITTI_FRAME = cache_dir() / "kitti_0005" / "training" / "velodyne" / "000000.bin"
START_NS = 1_900_000_000_000_000_000


def ros_environment() -> None:
    """Localhost-only DDS on a domain of this run's own, shared memory for the big clouds."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(150, 229)))
    os.environ.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
        FASTRTPS_DEFAULT_PROFILES_FILE=str(REPO_DIR / "config" / "fastdds_shm.xml"),
        PYTHONUNBUFFERED="1",
    )


def load_points(frame: Path | None) -> tuple[np.ndarray, str]:
    from dadt_ros.data.pointfiles import read_kitti_bin

    path = frame or KITTI_FRAME
    if path.is_file():
        return read_kitti_bin(path), str(path)
    rng = np.random.default_rng(0)
    points = np.column_stack(
        [rng.uniform(0, 60, 120_000), rng.uniform(-30, 30, 120_000), rng.normal(-1.5, 0.5, 120_000)]
    )
    points = np.column_stack([points, rng.uniform(0, 1, 120_000)]).astype(np.float32)
    return points, "synthetic 120k points"


def checkpoints(folder: Path) -> tuple[Path, Path, str]:
    """(served, update, what): the shipped model and a copy of it, or two random second_small."""
    import torch

    from dadt_ros.models import build_detector, load_config, save_checkpoint
    from dadt_ros.models.pretrained import default_checkpoint_path

    try:
        shipped = default_checkpoint_path()
        return shipped, shipped, f"shipped {shipped.name} (update: the same file again)"
    except FileNotFoundError:
        pass
    config = load_config("second_small")
    paths = []
    for seed in (1, 2):
        torch.manual_seed(seed)
        path = folder / f"second_small_{seed}.pt"
        save_checkpoint(
            path,
            build_detector(config["model"]),
            config=config,
            sensor="random",
            data_summary={},
            extra={"version": f"random-{seed}"},
        )
        paths.append(path)
    return paths[0], paths[1], "second_small, random weights (no shipped checkpoint)"


class NodeProcess:
    def __init__(self, argv: list[str]) -> None:
        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO_DIR
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if match := re.search(pattern, line):
                    return match
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise RuntimeError(f"node never printed {pattern!r}:\n" + "\n".join(self.lines))


def percentiles(values_s: list[float]) -> str:
    if not values_s:
        return "no samples"
    return harness.format_ms(values_s, ("p50", "p95", "max"))


def run(args: argparse.Namespace) -> int:
    ros_environment()
    points, source = load_points(args.frame)
    with tempfile.TemporaryDirectory(prefix="dadt_bench_node_") as folder:
        served, update, model_text = checkpoints(Path(folder))
        model_alone = bare_predict(served, points, args.threads)
        return measure(args, points, source, served, update, model_text, model_alone)


def bare_predict(checkpoint: Path, points: np.ndarray, threads: int, repeats: int = 10) -> str:
    """``Detector.predict`` alone, in this process: the floor of the node's latency."""
    import torch

    from dadt_ros.compute.threads import inference_threads
    from dadt_ros.models.serving import load_for_serving

    torch.set_num_threads(threads or inference_threads())  # as the node picks them
    model, _, plan = load_for_serving(checkpoint)
    print(f"serving here: {plan.summary()}")
    return percentiles(harness.time_calls(lambda: model.predict([points], 0.3), repeats))


def measure(
    args: argparse.Namespace,
    points: np.ndarray,
    source: str,
    served: Path,
    update: Path,
    model_text: str,
    model_alone: str,
) -> int:
    import rclpy
    from dadt_interfaces.msg import ModelUpdate
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import PointCloud2
    from vision_msgs.msg import Detection3DArray

    from dadt_ros.nodes.qos import cloud_qos, detections_qos, model_update_qos
    from dadt_ros.nodes.ros_cloud import cloud_to_msg, ns_to_stamp, stamp_to_ns
    from dadt_ros.pointcloud import xyzi_to_cloud_fields

    print(f"cloud: {source} ({len(points)} points); model: {model_text}")
    print(f"{args.frames} clouds at {args.rate} Hz, {args.qos} QoS, threads {args.threads}")

    node = NodeProcess(
        [sys.executable, "-m", "dadt_ros.nodes.inference_node", "--ros-args"]
        + ["-p", f"checkpoint:={served}", "-p", f"qos:={args.qos}"]
        + ["-p", f"threads:={args.threads}"]
    )
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    bench = rclpy.create_node("bench_inference_node", context=context)
    received: dict[int, float] = {}
    diagnostics: list[dict[str, str]] = []
    bench.create_subscription(
        Detection3DArray,
        "/detections",
        lambda msg: received.setdefault(stamp_to_ns(msg.header.stamp), time.perf_counter()),
        detections_qos(),
    )
    bench.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda msg: diagnostics.append({kv.key: kv.value for kv in msg.status[0].values}),
        10,
    )
    clouds = bench.create_publisher(PointCloud2, "/points", cloud_qos(args.qos))
    updates = bench.create_publisher(ModelUpdate, "/model_update", model_update_qos())
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(bench)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    msg = cloud_to_msg(xyzi_to_cloud_fields(points, frame_id="velodyne"))
    try:
        node.wait_for("ready: serving", 120)
        for attempt in range(30):  # until the whole path is matched
            msg.header.stamp = ns_to_stamp(attempt + 1)
            clouds.publish(msg)
            time.sleep(1.0)
            if received:
                break
        published: dict[int, float] = {}
        period = 1.0 / args.rate
        start = time.perf_counter()
        for index in range(args.frames):
            time.sleep(max(0.0, start + index * period - time.perf_counter()))
            stamp = START_NS + index * 100_000_000
            msg.header.stamp = ns_to_stamp(stamp)
            published[stamp] = time.perf_counter()
            clouds.publish(msg)
            if index == args.frames // 2:
                data = update.read_bytes()
                update_msg = ModelUpdate(
                    version="benchmark-update", sha256=hashlib.sha256(data).hexdigest()
                )
                update_msg.weights = array.array("B", data)  # the field's type: no per-byte check
                updates.publish(update_msg)
                swap_index = index
        time.sleep(2.0)
        node.wait_for("first frame on model benchmark-update", 10)
        time.sleep(1.5)  # one more diagnostics message
    finally:
        node.proc.send_signal(signal.SIGINT)
        code = node.proc.wait(20)
        stop.set()
        spinner.join(2)
        executor.shutdown(1.0)
        bench.destroy_node()
        rclpy.try_shutdown(context=context)

    latencies = [received[s] - t for s, t in published.items() if s in received]
    arrivals = sorted(received[s] for s in published if s in received)
    gaps = np.diff(arrivals)
    swap_stamp_at = published[START_NS + swap_index * 100_000_000]
    around = [g for t, g in zip(arrivals[1:], gaps, strict=True) if 0 <= t - swap_stamp_at < 5.0]
    last = diagnostics[-1] if diagnostics else {}
    validated = node.wait_for(r"validated in (\d+) ms", 1).group(1)
    print(harness.cpu_line())
    print(f"received {len(latencies)} of {len(published)} (node: skipped {last.get('skipped')})")
    print(f"end to end (publish -> detections here)  {percentiles(latencies)}")
    print(f"model alone (predict in one process)    {model_alone}")
    print(
        f"in the node (callback -> published)     p50 {last.get('latency_p50_ms')} ms  "
        f"p95 {last.get('latency_p95_ms')} ms"
    )
    print(
        f"detections interval                     median {1e3 * harness.percentile(gaps, 50):7.1f} ms"
    )
    print(
        f"swap: validated in {validated} ms off the worker; gap in the node "
        f"{last.get('swap_gaps_ms')} ms; longest interval after the update "
        f"{1e3 * max(around, default=float('nan')):.1f} ms"
    )
    print(f"node exit code {code}")
    return 0 if code == 0 else 1


def main() -> int:
    parser = harness.parser(__doc__, json_option=False)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--rate", type=float, default=10.0)
    parser.add_argument("--threads", type=int, default=0, help="threads of the node (0: auto)")
    parser.add_argument("--frame", type=Path, default=None, help="a KITTI .bin cloud")
    parser.add_argument("--qos", choices=("sensor_data", "reliable"), default="sensor_data")
    return run(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())
