"""The detector's rate while the adaptation node trains on the same cores, and one adaptation cycle.

    .venv/bin/python -m benchmarks.adaptation [--config second_small] [--frames 12] [--steps 10]
        [--rate 10] [--seconds 15] [--method dadt] [--worker-threads 1] [--worker-nice 10]
        [--json OUT.json]

Starts the inference node and the adaptation node (separate processes, as ``dadt bringup``) with
a randomly initialised ``--config`` model, the adaptation buffer pre-filled with ``--frames``
simulated HDL-64 frames. Simulated clouds are published at ``--rate`` Hz (best effort, as a
driver would) throughout: first ``--seconds`` with the adaptation node idle, then while one run
(``~/adapt``) trains. Prints, per phase, the detector's frames/s, clouds it skipped, and the
cloud-to-detections latency (p50/p95, measured here from the stamp), then the cycle time from the
request to the ModelUpdate arriving here and to the detector serving it.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

from benchmarks import harness
from dadt_ros.paths import REPO_DIR


def parse_args() -> argparse.Namespace:
    parser = harness.parser(__doc__)
    parser.add_argument("--config", default="second_small", help="model config (config/models)")
    parser.add_argument("--frames", type=int, default=12, help="labelled frames buffered")
    parser.add_argument("--steps", type=int, default=10, help="optimiser steps of the run")
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--rate", type=float, default=10.0, help="cloud rate, Hz")
    parser.add_argument("--seconds", type=float, default=15.0, help="length of the idle phase")
    parser.add_argument("--method", default="dadt", choices=("dadt", "vanilla"))
    parser.add_argument("--worker-threads", type=int, default=0, help="0: auto")
    parser.add_argument("--worker-nice", type=int, default=10)
    parser.add_argument("--timeout", type=float, default=1800.0, help="longest wait for the run")
    return parser.parse_args()


class Stream:
    """Publishes clouds at a fixed rate and times the detections that come back."""

    def __init__(self, node, clouds: list, rate: float) -> None:
        from sensor_msgs.msg import PointCloud2
        from vision_msgs.msg import Detection3DArray

        from dadt_ros.nodes.qos import cloud_qos, detections_qos

        self.clouds, self.period = clouds, 1.0 / rate
        self.publisher = node.create_publisher(PointCloud2, "/points", cloud_qos("sensor_data"))
        node.create_subscription(
            Detection3DArray, "/detections", self._on_detections, detections_qos()
        )
        self.latencies: list[tuple[float, float]] = []  # (monotonic time, seconds)
        self._lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._publish, daemon=True)

    def _publish(self) -> None:
        from dadt_ros.nodes.ros_cloud import ns_to_stamp

        index = 0
        next_at = time.monotonic()
        while not self.stop.is_set():
            msg = self.clouds[index % len(self.clouds)]
            msg.header.stamp = ns_to_stamp(time.time_ns())
            self.publisher.publish(msg)
            index += 1
            next_at += self.period
            self.stop.wait(max(0.0, next_at - time.monotonic()))

    def _on_detections(self, msg) -> None:
        from dadt_ros.nodes.ros_cloud import stamp_to_ns

        latency = (time.time_ns() - stamp_to_ns(msg.header.stamp)) / 1e9
        with self._lock:
            self.latencies.append((time.monotonic(), latency))

    def window(self, start: float, end: float) -> list[float]:
        with self._lock:
            return [lat for at, lat in self.latencies if start <= at < end]


def phase(seconds: float, stream: Stream, start: float, counts: tuple) -> dict:
    """Frames/s, skipped clouds and latency (ms) of the detector over one phase."""
    (processed0, skipped0), (processed1, skipped1) = counts
    return {
        "seconds": seconds,
        "frames_per_s": (processed1 - processed0) / seconds,
        "skipped": skipped1 - skipped0,
        "latency_ms": harness.summary_ms(stream.window(start, start + seconds)),
    }


def phase_line(name: str, result: dict) -> str:
    latency = result["latency_ms"]
    return (
        f"{name:22s} {result['seconds']:6.1f} s  {result['frames_per_s']:6.2f} frames/s  "
        f"skipped {result['skipped']:4d}  latency p50 {latency['p50']:7.1f} ms  "
        f"p95 {latency['p95']:7.1f} ms"
    )


def main() -> int:
    args = parse_args()
    import torch

    from dadt_ros.bringup.graph import ADAPTATION, INFERENCE, Monitor, missing_endpoints
    from dadt_ros.bringup.processes import Child, network_env
    from dadt_ros.models import build_detector, load_config, save_checkpoint
    from dadt_ros.nodes.lifecycle import ros_node
    from dadt_ros.nodes.ros_cloud import cloud_to_msg
    from dadt_ros.pointcloud import xyzi_to_cloud_fields
    from dadt_ros.runtime.adaptation import AdaptationBuffer, with_ring_column
    from dadt_ros.sim import simulate

    work = Path(tempfile.mkdtemp(prefix="dadt_bench_adapt_"))
    config = load_config(args.config)
    torch.manual_seed(0)
    checkpoint = work / "base.pt"
    save_checkpoint(
        checkpoint,
        build_detector(config["model"]),
        config=config,
        sensor="random",
        data_summary={},
    )
    frames = list(simulate("hdl64", args.frames, seed=3))
    buffer = AdaptationBuffer(work / "buffer", capacity=1000)
    for index, frame in enumerate(frames):
        frame.stamp_ns = (index + 1) * 100_000_000
        buffer.add(with_ring_column(frame))
    clouds = [
        cloud_to_msg(xyzi_to_cloud_fields(f.points, f.ring, frame_id="velodyne", stamp_ns=0))
        for f in frames
    ]

    os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 60))
    env = network_env()
    os.environ.update({k: v for k, v in env.items() if k not in os.environ})

    def node_argv(module: str, params: dict) -> list[str]:
        argv = [sys.executable, "-m", f"dadt_ros.nodes.{module}", "--ros-args"]
        argv += ["--params-file", str(REPO_DIR / "config" / f"{module}.yaml")]
        for key, value in params.items():
            argv += ["-p", f"{key}:={value}"]
        return argv

    inference = Child(
        "inference",
        node_argv("inference_node", {"checkpoint": checkpoint}),
        env,
        work / "inference.log",
    )
    adaptation = Child(
        "adaptation",
        node_argv(
            "adaptation_node",
            {
                "checkpoint": checkpoint,
                "buffer_dir": work / "buffer",
                "train_every_n": 0,
                "steps": args.steps,
                "batch_size": args.batch_size,
                "validations": 1,
                "method": args.method,
                "worker_threads": args.worker_threads,
                "worker_nice": args.worker_nice,
            },
        ),
        env,
        work / "adaptation.log",
    )
    stop = threading.Event()
    try:
        with ros_node("bench_adaptation") as node:
            from rclpy.executors import MultiThreadedExecutor

            monitor = Monitor(node)
            for child, wanted in ((inference, INFERENCE), (adaptation, ADAPTATION)):
                ready = lambda w=wanted: not missing_endpoints(node, w)  # noqa: E731
                if not monitor.wait_for_graph(ready, 300, stop, lambda c=child: c.code is None):
                    raise RuntimeError(f"{child.name} did not start:\n{child.tail()}")
            stream = Stream(node, clouds, args.rate)
            executor = MultiThreadedExecutor(num_threads=2, context=node.context)
            executor.add_node(node)
            threading.Thread(target=executor.spin, daemon=True).start()
            stream.thread.start()

            def counts() -> tuple[int, int]:
                values = monitor.values("dadt_inference")
                return int(values.get("processed", 0)), int(values.get("skipped", 0))

            time.sleep(5.0)  # warm-up: first frames, allocator, discovery
            monitor.wait_fresh("diagnostics", 2, stop)
            idle_start, idle_counts = time.monotonic(), counts()
            time.sleep(args.seconds)
            monitor.wait_fresh("diagnostics", 2, stop)
            idle_seconds = time.monotonic() - idle_start
            idle = phase(idle_seconds, stream, idle_start, (idle_counts, counts()))

            requested = time.monotonic()
            train_counts = counts()
            ok, message = monitor.request_adaptation(30.0)
            if not ok:
                raise RuntimeError(f"~/adapt refused: {message}")
            if not monitor.wait_until(
                lambda: (
                    bool(monitor.updates)
                    or (
                        monitor.status.get("state") == "idle"
                        and sum(monitor.status.get("runs", {}).values()) > 0
                    )
                ),
                args.timeout,
                stop,
            ):
                raise RuntimeError("the run did not end in time")
            published = time.monotonic()
            training = phase(published - requested, stream, requested, (train_counts, counts()))
            served = None
            if monitor.updates:
                version = monitor.updates[-1].version
                if monitor.wait_until(
                    lambda: monitor.values("dadt_inference").get("model_version") == version,
                    60,
                    stop,
                ):
                    served = time.monotonic()
            stream.stop.set()
            last = monitor.status.get("last_run") or {}
            executor.shutdown(timeout_sec=1.0)
    finally:
        adaptation.stop()
        inference.stop()

    print(
        f"model {args.config} (random weights), {args.frames} buffered HDL-64 frames, clouds "
        f"at {args.rate:g} Hz; run: {args.method}, {args.steps} steps of {args.batch_size}, "
        f"worker {args.worker_threads} thread(s) at nice +{args.worker_nice}"
    )
    print(harness.cpu_line())
    print(phase_line("adaptation idle", idle))
    print(phase_line("adaptation training", training))
    outcome = f"{last.get('status')} ({last.get('reason')})"
    print(
        f"adaptation cycle: {published - requested:.1f} s from ~/adapt to the end of the run "
        f"(its ModelUpdate here when accepted); worker run {last.get('seconds', float('nan')):.1f} s; outcome {outcome}"
    )
    if served is not None:
        print(
            f"  detector serving it {served - requested:.1f} s after the request "
            f"(diagnostics come once a second)"
        )
    print(f"logs: {work}")
    harness.write_json(
        args.json,
        {
            "idle": idle,
            "training": training,
            "cycle_s": published - requested,
            "served_s": None if served is None else served - requested,
            "last_run": last,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
