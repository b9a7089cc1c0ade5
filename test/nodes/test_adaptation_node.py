"""The adaptation node in its own process: a replayed labelled bag is buffered, a short DADT run
publishes a ModelUpdate that the inference node swaps in without skipping a frame; kill -9 loses
no acknowledged frame; malformed labels are counted while the node stays up."""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from adaptation_data import PERIOD_NS, START_NS, sensor_frames, tiny_checkpoint
from dadt_interfaces.msg import ModelUpdate
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import (
    Collector,
    collecting,
    node_command,
    ros_process,
    scaled,
    tool_command,
)
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from vision_msgs.msg import Detection3DArray

from dadt_ros.data.bags import write_bag
from dadt_ros.data.frame import Detections
from dadt_ros.models import load_checkpoint
from dadt_ros.nodes.qos import detections_qos
from dadt_ros.nodes.ros_cloud import cloud_to_msg, detections_to_ros, stamp_to_ns
from dadt_ros.paths import REPO_DIR
from dadt_ros.pointcloud import xyzi_to_cloud_fields
from dadt_ros.runtime.frame_buffer import FrameBuffer

STATUS = "/dadt_adaptation/status"
PARAMS = REPO_DIR / "config" / "adaptation_node.yaml"
INFERENCE_PARAMS = REPO_DIR / "config" / "inference_node.yaml"
ACK = re.compile(r"acknowledged frame seq=(\d+) stamp=(\d+)")


@pytest.fixture(scope="module")
def labelled_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("bag")
    return write_bag(folder / "labelled.mcap", sensor_frames(8)).path


@pytest.fixture
def checkpoint(tmp_path: Path) -> Path:
    return tiny_checkpoint(tmp_path / "v0.pt")


def adaptation_argv(checkpoint: Path, buffer_dir: Path, *params: str) -> list[str]:
    overrides = [
        f"checkpoint:={checkpoint}",
        f"buffer_dir:={buffer_dir}",
        "qos:=reliable",
        "steps:=4",
        "batch_size:=2",
        "validations:=1",
        "source_beams:=32",
        "worker_nice:=0",  # niceness is tested in test/runtime/adaptation/; here, speed on busy CI
        *params,
    ]
    args = ["--ros-args", "--params-file", str(PARAMS)]
    for override in overrides:
        args += ["-p", override]
    return node_command("adaptation_node", *args)


def inference_argv(checkpoint: Path) -> list[str]:
    args = ["--ros-args", "--params-file", str(INFERENCE_PARAMS)]
    for override in ("qos:=reliable", "score_threshold:=0.0", f"checkpoint:={checkpoint}"):
        args += ["-p", override]
    return node_command("inference_node", *args)


def last_status(collector: Collector) -> dict:
    messages = collector.messages(STATUS)
    return json.loads(messages[-1].msg.data) if messages else {}


def wait_status(collector: Collector, predicate, timeout: float) -> dict:
    collector.wait_until(lambda c: bool(last_status(c)) and predicate(last_status(c)), timeout)
    status = last_status(collector)
    assert status and predicate(status), f"status never matched: {status}"
    return status


def diagnostics_of(collector: Collector, name_prefix: str) -> dict[str, str]:
    for item in reversed(collector.messages("/diagnostics")):
        for status in item.msg.status:
            if status.name.startswith(name_prefix):
                return {kv.key: kv.value for kv in status.values}
    return {}


def call(collector: Collector, service: str, timeout: float = 15.0) -> Trigger.Response:
    client = collector.node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=timeout), f"no service {service}"
    future = client.call_async(Trigger.Request())
    deadline = time.monotonic() + scaled(timeout)
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert future.done(), f"{service} did not answer within {timeout} s"
    return future.result()


def acknowledged(output: str) -> dict[int, int]:
    """seq -> stamp of every frame the node acknowledged."""
    return {int(m.group(1)): int(m.group(2)) for m in ACK.finditer(output)}


def wait_for_subscribers(collector: Collector, counts: dict[str, int], timeout: float = 20.0):
    deadline = time.monotonic() + scaled(timeout)
    while time.monotonic() < deadline:
        if all(collector.node.count_subscribers(t) >= n for t, n in counts.items()):
            return
        time.sleep(0.05)
    raise AssertionError(f"subscribers never reached {counts}")


# ---------------------------------------------------------------------------------------------


def test_adaptation_cycle_publishes_an_update_that_the_detector_swaps_in(
    ros_domain, tmp_path, checkpoint, labelled_bag
):
    topics = {
        "/model_update": ModelUpdate,
        "/detections": Detection3DArray,
        "/diagnostics": DiagnosticArray,
        STATUS: String,
    }
    buffer_dir = tmp_path / "buffer"
    with (
        collecting(topics) as collector,
        ros_process(inference_argv(checkpoint), ready="ready: serving", ready_timeout=60),
        ros_process(
            # DADT's path through the node (teacher, PLBG), not the default vanilla one
            adaptation_argv(checkpoint, buffer_dir, "train_every_n:=6", "method:=dadt"),
            ready="ready:",
            ready_timeout=60,
        ) as adaptation,
    ):
        wait_for_subscribers(collector, {"/points": 2, "/labels": 1})
        with ros_process(
            tool_command(
                "replay",
                str(labelled_bag),
                "--rate",
                "5",
                "--wait-topic",
                "/points=2",
                "--wait-topic",
                "/labels=1",
            ),
            ready="replaying",
        ) as replay:
            assert replay.wait(60) == 0
        adaptation.wait_for_line(r"started adapt-0001 \(every_n\)", 30)

        # Clouds without labels across the swap, each sent once the previous one has its
        # detections: a frame skipped by the detector would be missing from them.
        publisher = collector.node.create_publisher(PointCloud2, "/points", 10)
        points = sensor_frames(1, seed=11)[0].points
        sent: list[int] = []
        swapped = False
        extra_after_swap = 3
        deadline = time.monotonic() + scaled(120)
        while extra_after_swap > 0 and time.monotonic() < deadline:
            stamp = START_NS + (100 + len(sent)) * PERIOD_NS
            publisher.publish(
                cloud_to_msg(xyzi_to_cloud_fields(points, frame_id="velodyne", stamp_ns=stamp))
            )
            sent.append(stamp)
            assert collector.wait_until(
                lambda c, s=stamp: (
                    s in {stamp_to_ns(m.msg.header.stamp) for m in c.messages("/detections")}
                ),
                20,
            ), f"no detections for cloud {stamp}"
            if not swapped:
                values = diagnostics_of(collector, "dadt_inference")
                swapped = values.get("model_version") == "adapt-0001" and bool(
                    values.get("swap_gaps_ms")
                )
            else:
                extra_after_swap -= 1
            time.sleep(0.1)
        assert swapped, f"never swapped; adaptation output:\n{adaptation.output()}"
        # A much later cloud makes every unlabelled one pending so far expire (stamp timeout).
        late = START_NS + (100 + len(sent) + 1000) * PERIOD_NS
        publisher.publish(
            cloud_to_msg(xyzi_to_cloud_fields(points, frame_id="velodyne", stamp_ns=late))
        )
        status = wait_status(
            collector,
            lambda s: s["runs"]["accepted"] == 1 and s["unmatched"]["clouds"] >= 1,
            10,
        )
        collector.wait_until(
            lambda c: int(diagnostics_of(c, "dadt_inference")["processed"]) >= len(sent), 5
        )
        inference = diagnostics_of(collector, "dadt_inference")
        updates = collector.messages("/model_update")

    acks = acknowledged(adaptation.output())
    assert len(acks) == 8 and status["buffer_size"] == 8
    assert status["model_version"] == "adapt-0001" and status["updates_published"] == 1
    assert status["unmatched"]["clouds"] >= 1  # the unlabelled clouds expired

    assert len(updates) == 1
    update = updates[0].msg
    data = bytes(update.weights)
    assert hashlib.sha256(data).hexdigest() == update.sha256
    assert (update.version, update.parent_version) == ("adapt-0001", "v0")
    metrics = json.loads(update.metrics_json)
    assert metrics["val_frames"] >= 1 and metrics["val_ap"] >= metrics["base_ap"] - 1.0
    (tmp_path / "update.pt").write_bytes(data)
    model, meta = load_checkpoint(tmp_path / "update.pt")
    assert meta.extra["version"] == "adapt-0001" and meta.extra["method"] == "dadt"
    assert list(model.class_names) == ["Car", "Pedestrian", "Cyclist"]

    assert inference["updates_accepted"] == "1" and inference["swaps"] == "1"
    assert int(inference["processed"]) >= len(sent)


def test_kill_9_mid_run_keeps_every_acknowledged_frame(ros_domain, tmp_path, checkpoint):
    buffer_dir = tmp_path / "buffer"
    frames = sensor_frames(12, seed=5)
    bag = write_bag(tmp_path / "stream.mcap", frames).path
    long_run = ("train_every_n:=5", "steps:=100000")
    with collecting({STATUS: String}) as collector:
        with ros_process(
            adaptation_argv(checkpoint, buffer_dir, *long_run),
            ready="ready:",
            ready_timeout=60,
            expect_code=None,  # it is killed
        ) as adaptation:
            wait_for_subscribers(collector, {"/points": 1, "/labels": 1})
            with ros_process(
                tool_command("replay", str(bag), "--rate", "0.4", "--wait-subscribers", "1"),
                ready="replaying",
                expect_code=None,
            ):
                status = wait_status(
                    collector, lambda s: s["state"] == "running" and s.get("pid"), 60
                )
                worker = status["pid"]
                adaptation.wait_for_line(r"acknowledged frame seq=7 ", 30)
                adaptation.proc.send_signal(signal.SIGKILL)  # frames still coming, mid-training
                adaptation.wait(10)
        acks = acknowledged(adaptation.output())
        assert len(acks) >= 8

    kept = FrameBuffer(buffer_dir).stamps()
    assert set(acks.values()) <= set(kept)
    deadline = time.monotonic() + scaled(15)
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(worker), "the training worker outlived the killed node"

    with (
        collecting({STATUS: String}) as collector,
        ros_process(
            adaptation_argv(checkpoint, buffer_dir, "train_every_n:=0"),
            ready=rf"ready: {len(kept)} frame\(s\) buffered",
            ready_timeout=60,
            stop_signal=signal.SIGTERM,
        ) as restarted,
    ):
        status = wait_status(collector, lambda s: s["buffer_size"] == len(kept), 15)
        assert status["runs"]["interrupted"] == 1 and status["state"] == "idle"
        assert status["frames_since_last_run"] == len(kept)  # the interrupted run's frames
        # A SIGTERM during a run: the node stops its worker and exits 0 (checked on leaving).
        assert call(collector, "/dadt_adaptation/adapt").success
        worker = wait_status(collector, lambda s: s["state"] == "running" and s.get("pid"), 30)
    assert "adapt-0001 was interrupted" in restarted.output()
    assert re.search(r"adapt-0002 interrupted after [\d.]+ s", restarted.output())
    assert not _alive(worker["pid"])
    state = json.loads((buffer_dir / "adaptation" / "state.json").read_text())
    assert state["counts"]["interrupted"] == 2 and state["running"] is None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie no longer runs
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_malformed_labels_are_rejected_and_counted(ros_domain, tmp_path, checkpoint):
    points = sensor_frames(1, seed=3)[0].points
    good_box = np.array([[8.0, 1.0, -0.9, 4.0, 1.8, 1.5, 0.3]])
    cases = [
        ("Car", good_box, "lidar", "lidar"),
        ("Car", np.where(np.eye(1, 7, 0, dtype=bool), np.nan, good_box), "lidar", "lidar"),
        ("Car", good_box * [1, 1, 1, 1, -1, 1, 1], "lidar", "lidar"),
        ("", good_box, "lidar", "lidar"),
        ("Car", good_box, "", "lidar"),
        ("Car", good_box, "map", "lidar"),  # another frame than the cloud's, and no TF
        ("Pedestrian", good_box, "lidar", "lidar"),
    ]
    with (
        collecting({STATUS: String}) as collector,
        ros_process(
            adaptation_argv(checkpoint, tmp_path / "buffer", "train_every_n:=0"),
            ready="ready:",
            ready_timeout=60,
        ) as adaptation,
    ):
        clouds = collector.node.create_publisher(PointCloud2, "/points", 10)
        labels = collector.node.create_publisher(Detection3DArray, "/labels", detections_qos())
        wait_for_subscribers(collector, {"/points": 1, "/labels": 1})
        for index, (name, boxes, label_frame, cloud_frame) in enumerate(cases):
            stamp = START_NS + index * PERIOD_NS
            detections = Detections(boxes, [name], [1.0])
            labels.publish(detections_to_ros(detections, stamp_ns=stamp, frame_id=label_frame))
            clouds.publish(
                cloud_to_msg(xyzi_to_cloud_fields(points, frame_id=cloud_frame, stamp_ns=stamp))
            )
            time.sleep(0.05)
        status = wait_status(
            collector,
            lambda s: s["acknowledged"] == 2 and sum(s["rejected_labels"].values()) == 5,
            20,
        )
        answer = call(collector, "/dadt_adaptation/adapt")
        assert adaptation.proc.poll() is None
    assert status["rejected_labels"] == {
        "non_finite_box": 1,
        "non_positive_size": 1,
        "empty_class": 1,
        "unknown_frame": 1,
        "no_transform": 1,
    }
    assert status["buffer_size"] == 2 and status["state"] == "idle"
    assert not answer.success and "2 frame(s) buffered, a run needs min_frames=5" in answer.message
