"""Fuzz at scale: ``--count`` malformed PointCloud2 messages interleaved with real clouds into the
inference node (in its own process). The malformed kinds are those the node tests send
(test/nodes/test_inference_node.py): data cut short, a lying height or row_step, fields past
the point step, unknown datatypes, zero counts, no x, duplicate names, no points, all points
non-finite, and a header claiming more points than ``max_points``. Each kind's parameters are
drawn at random (``--seed``).

    .venv/bin/python -m benchmarks.fuzz [--count 10000] [--real-every 8] [--checkpoint M.pt]
        [--json OUT.json]

The results: crashes (the node must stay up and exit 0 on SIGINT), each malformed message
counted under the reason its kind must give (the node's ``rejected/<reason>`` diagnostics
against what was sent), every real cloud answered with detections of its stamp, and clouds the
node never received (lost in DDS, not the node's to count). Flow control: each real cloud is
answered only after the node has taken every message sent before it off its subscription queue
(one queue, in order), so with fewer than that queue's depth of 10 messages between two answers
none is overwritten in DDS; at full speed the queue does overflow on a busy machine, and those
losses are invisible to the node (measured: 30 of 300 at 2 ms spacing with 20 malformed per real
cloud). The real cloud is KITTI 0005 frame
000000 when the cache holds it, else synthetic points; the model is a small random detector
unless ``--checkpoint`` names one (the decoder is under test, not the model). Exit code 0 when
every check holds.
"""

from __future__ import annotations

import argparse
import copy
import os
import random
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import harness
from dadt_ros.paths import cache_dir, config_dir

KITTI_FRAME = cache_dir() / "kitti_0005" / "training" / "velodyne" / "000000.bin"
DETECTIONS = "/dadt/detections"
MAX_POINTS = 2_000_000  # the node's default max_points
#: History depth of the node's reliable cloud subscription (dadt_ros.nodes.qos.cloud_qos).
NODE_QUEUE = 10
START_NS = 1_600_000_000_000_000_000
#: kind -> the inference node's rejection reason for it.
KINDS: dict[str, str] = {
    "short_data": "malformed",
    "lying_height": "malformed",
    "small_row_step": "malformed",
    "field_past_point_step": "malformed",
    "small_point_step": "malformed",
    "unknown_datatype": "malformed",
    "zero_count": "malformed",
    "no_x": "malformed",
    "duplicate_field": "malformed",
    "no_points": "empty",
    "all_non_finite": "non_finite",
    "too_many_points": "too_many_points",
}


def real_points() -> tuple[np.ndarray, str]:
    if KITTI_FRAME.is_file():
        from dadt_ros.data.pointfiles import read_kitti_bin

        return read_kitti_bin(KITTI_FRAME), f"KITTI {KITTI_FRAME.name}"
    from dadt_ros.train.synthetic import synthetic_frames

    return synthetic_frames(1, seed=4)[0].points, "synthetic"


def malformed(kind: str, rng: np.random.Generator, stamp_ns: int) -> Any:
    """One message of ``kind``, built from a valid random cloud and then broken."""
    from dadt_ros.nodes.ros_cloud import cloud_to_msg
    from dadt_ros.pointcloud import xyzi_to_cloud_fields

    count = int(rng.integers(1, 2000))
    points = rng.uniform(-30, 30, size=(count, 4)).astype(np.float32)
    if kind == "no_points":
        points = points[:0]
    if kind == "all_non_finite":
        points[:, int(rng.integers(0, 3))] = rng.choice([np.nan, np.inf, -np.inf])
    msg = cloud_to_msg(xyzi_to_cloud_fields(points, frame_id="lidar", stamp_ns=stamp_ns))
    field = msg.fields[int(rng.integers(0, len(msg.fields)))]
    if kind == "short_data":
        msg.data = msg.data[: int(rng.integers(0, len(msg.data)))]
    elif kind == "lying_height":
        msg.height = int(rng.integers(2, 50))
    elif kind == "small_row_step":
        msg.row_step = int(rng.integers(0, msg.row_step))
    elif kind == "field_past_point_step":
        field.offset = int(rng.integers(msg.point_step - 3, 10 * msg.point_step))
    elif kind == "small_point_step":
        msg.point_step = int(rng.integers(1, 12))  # x, y, z alone need 12 bytes
    elif kind == "unknown_datatype":
        field.datatype = int(rng.choice([0, *range(9, 256)]))
    elif kind == "zero_count":
        field.count = 0
    elif kind == "no_x":
        msg.fields[0].name = str(rng.choice(["X", "a", "", "x "]))
    elif kind == "duplicate_field":
        msg.fields.append(copy.deepcopy(msg.fields[int(rng.integers(0, 3))]))
    elif kind == "too_many_points":  # a header only: the node refuses it unread
        msg.width = int(rng.integers(MAX_POINTS + 1, 50 * MAX_POINTS))
        msg.row_step = msg.width * msg.point_step
    return msg


class Probe:
    """The in-process side: publishes clouds, collects detections and diagnostics."""

    def __init__(self, node: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import PointCloud2
        from vision_msgs.msg import Detection3DArray

        from dadt_ros.nodes.qos import cloud_qos, detections_qos
        from dadt_ros.nodes.ros_cloud import stamp_to_ns

        self._stamp_to_ns = stamp_to_ns
        self.answered: set[int] = set()
        self.diagnostics: dict[str, str] = {}
        self.diagnostics_seen = 0
        self._changed = threading.Condition()
        self.clouds = node.create_publisher(PointCloud2, "/points", cloud_qos("reliable", 1000))
        node.create_subscription(
            Detection3DArray, DETECTIONS, self._on_detections, detections_qos()
        )
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    def _on_detections(self, msg: Any) -> None:
        with self._changed:
            self.answered.add(self._stamp_to_ns(msg.header.stamp))
            self._changed.notify_all()

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name.startswith("dadt_inference"):
                with self._changed:
                    self.diagnostics = {kv.key: kv.value for kv in status.values}
                    self.diagnostics_seen += 1
                    self._changed.notify_all()

    def wait(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(min(remaining, 0.1))
        return True


def run(args: argparse.Namespace, folder: Path) -> dict[str, Any]:
    from rclpy.executors import SingleThreadedExecutor

    from dadt_ros.bringup.graph import INFERENCE, missing_endpoints
    from dadt_ros.bringup.processes import Child, network_env, node_argv
    from dadt_ros.nodes.lifecycle import ros_node
    from dadt_ros.nodes.ros_cloud import cloud_to_msg, ns_to_stamp
    from dadt_ros.pointcloud import xyzi_to_cloud_fields

    env = network_env()
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(150, 229)))
    os.environ.update({k: v for k, v in env.items() if k not in os.environ})
    checkpoint = args.checkpoint
    if checkpoint is None:
        from dadt_ros.train.synthetic import save_tiny_checkpoint

        checkpoint = save_tiny_checkpoint(folder / "fuzz.pt", 1, version="fuzz")
    points, source = real_points()
    real = cloud_to_msg(xyzi_to_cloud_fields(points, frame_id="lidar"))
    rng = np.random.default_rng(args.seed)
    kinds = list(KINDS)
    overrides = {"checkpoint": checkpoint, "qos": "reliable", "score_threshold": 0.0}
    overrides["max_points"] = MAX_POINTS
    argv = node_argv("inference_node", [config_dir() / "inference_node.yaml"], overrides)
    node_proc = Child("inference", argv, env, folder / "inference.log")
    sent: Counter[str] = Counter()
    real_sent: list[int] = []
    unanswered: list[int] = []
    started = time.monotonic()
    with ros_node("dadt_fuzz") as node:
        probe = Probe(node)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            deadline = time.monotonic() + 180
            while missing_endpoints(node, INFERENCE):
                if node_proc.code is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the node did not start:\n{node_proc.tail()}")
                time.sleep(0.1)
            warm = 0
            while not probe.answered:  # until the path is matched (volatile clouds)
                warm += 1
                real.header.stamp = ns_to_stamp(warm)
                probe.clouds.publish(real)
                probe.wait(lambda: bool(probe.answered), 3.0)
                if warm > 60:
                    raise RuntimeError("no detections for the warm-up clouds")
            stamp = START_NS
            for index in range(args.count):
                stamp += 1
                kind = kinds[int(rng.integers(0, len(kinds)))]
                probe.clouds.publish(malformed(kind, rng, stamp))
                sent[kind] += 1
                time.sleep(args.pause_ms / 1e3)
                if (index + 1) % args.real_every == 0 or index + 1 == args.count:
                    stamp += 1
                    real.header.stamp = ns_to_stamp(stamp)
                    probe.clouds.publish(real)
                    real_sent.append(stamp)
                    if not probe.wait(lambda s=stamp: s in probe.answered, args.answer_timeout):
                        unanswered.append(stamp)
                if node_proc.code is not None:
                    break
            seen = probe.diagnostics_seen

            def rejected() -> int:
                return int(probe.diagnostics.get("rejected", 0))

            # Diagnostics sent after the last message (rejections are counted on arrival).
            probe.wait(lambda: probe.diagnostics_seen > seen + 1 and rejected() >= index + 1, 10)
            values = dict(probe.diagnostics)
        finally:
            alive = node_proc.code is None
            code = node_proc.stop()
            executor.shutdown(timeout_sec=1.0)
            spinner.join(2.0)
    wall_s = time.monotonic() - started
    expected: Counter[str] = Counter()
    for kind, n in sent.items():
        expected[KINDS[kind]] += n
    counted = {
        key.split("/", 1)[1]: int(v) for key, v in values.items() if key.startswith("rejected/")
    }
    # Warm-up clouds are valid: every rejection the node counted is one of the malformed.
    lost_in_transport = sum(sent.values()) - sum(counted.values())
    mismatched = {
        reason: {"sent": n, "counted": counted.get(reason, 0)}
        for reason, n in expected.items()
        if counted.get(reason, 0) != n
    }
    result = {
        "cloud": f"{source} ({len(points)} points)",
        "malformed_sent": sum(sent.values()),
        "sent_by_kind": dict(sorted(sent.items())),
        "expected_by_reason": dict(sorted(expected.items())),
        "counted_by_reason": dict(sorted(counted.items())),
        "mismatched_reasons": mismatched,
        "real_sent": len(real_sent),
        "real_unanswered": len(unanswered),
        "received_by_node": int(values.get("received", 0)),
        "lost_in_transport": lost_in_transport,
        "inference_errors": int(values.get("inference_errors", 0)),
        "alive_at_end": alive,
        "exit_code": code,
        "wall_s": round(wall_s, 1),
        "latency_p50_ms": values.get("latency_p50_ms"),
        "latency_p95_ms": values.get("latency_p95_ms"),
    }
    result["crashes"] = int(not alive or code != 0)
    result["ok"] = (
        result["crashes"] == 0
        and not unanswered
        and not mismatched
        and lost_in_transport == 0
        and result["inference_errors"] == 0
    )
    return result


def main() -> int:
    parser = harness.parser(__doc__)
    parser.add_argument("--count", type=int, default=10_000, help="malformed messages")
    parser.add_argument(
        "--real-every",
        type=int,
        default=8,
        help=f"a real cloud after every N malformed (1..{NODE_QUEUE - 1}, see above)",
    )
    parser.add_argument("--checkpoint", type=Path, help="model to serve (default: small random)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pause-ms", type=float, default=2.0, help="between malformed messages")
    parser.add_argument("--answer-timeout", type=float, default=60.0, help="s per real cloud")
    args = parser.parse_args()
    if args.count < 1 or not 1 <= args.real_every < NODE_QUEUE:
        parser.error(f"--count must be >= 1 and --real-every in 1..{NODE_QUEUE - 1}")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory(prefix="dadt_fuzz_") as folder:
        result = run(args, Path(folder))
    for key, value in result.items():
        print(f"{key:20s} {value}")
    harness.write_json(args.json, result)
    print("PASS" if result["ok"] else "FAIL")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
