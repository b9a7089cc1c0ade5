"""The inference node in its own process: a detection per cloud with the cloud's stamp, hot swaps
between frames, refused updates and clouds counted while it keeps serving, services, signals."""

from __future__ import annotations

import array
import hashlib
import io
import signal
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

import torch
from dadt_interfaces.msg import ModelUpdate
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import Collector, collecting, node_command, ros_process, scaled
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger
from vision_msgs.msg import Detection3DArray
from visualization_msgs.msg import Marker, MarkerArray

from dadt_ros.nodes.qos import model_update_qos
from dadt_ros.nodes.ros_cloud import cloud_to_msg, stamp_to_ns
from dadt_ros.paths import REPO_DIR
from dadt_ros.pointcloud import xyzi_to_cloud_fields
from dadt_ros.train.synthetic import save_tiny_checkpoint, synthetic_frames, tiny_model_config

TOPICS = {
    "/detections": Detection3DArray,
    "/markers": MarkerArray,
    "/diagnostics": DiagnosticArray,
}
DETECTIONS = "/detections"
PARAMS_FILE = REPO_DIR / "config" / "inference_node.yaml"
WARMUP_NS = 1_000_000_000
START_NS = 1_800_000_000_000_000_000
PERIOD_S = 0.2


def tiny_checkpoint(path: Path, seed: int, version: str, config: dict | None = None, edit=None):
    return save_tiny_checkpoint(path, seed, version=version, config=config, edit=edit)


@pytest.fixture
def checkpoint_v1(tmp_path: Path) -> Path:
    return tiny_checkpoint(tmp_path / "v1.pt", seed=1, version="v1")


def node_argv(checkpoint: Path, *params: str) -> list[str]:
    """The node with the shipped params file, reliable clouds and every box kept."""
    overrides = ["qos:=reliable", "score_threshold:=0.0", f"checkpoint:={checkpoint}", *params]
    args = ["--ros-args", "--params-file", str(PARAMS_FILE)]
    for override in overrides:
        args += ["-p", override]
    return node_command("inference_node", *args)


POINTS = synthetic_frames(1, seed=4, x_range=(3, 23), y_range=(-10, 10))[0].points


def cloud(stamp_ns: int, points: np.ndarray = POINTS, frame_id: str = "lidar") -> PointCloud2:
    return cloud_to_msg(xyzi_to_cloud_fields(points, frame_id=frame_id, stamp_ns=stamp_ns))


def stamps_of(collector: Collector, topic: str = DETECTIONS) -> list[int]:
    if not topic.endswith("markers"):
        return [stamp_to_ns(m.msg.header.stamp) for m in collector.messages(topic)]
    return [stamp_to_ns(m.msg.markers[0].header.stamp) for m in collector.messages(topic)]


class CloudSource:
    """Publishes clouds from the collector's node every ``period_s``, each once the previous
    one's detections are back: the node's one-cloud slot then never has to skip one, however
    slow this machine is. With ``period_s=0`` the node is busy nearly all the time.
    """

    def __init__(
        self,
        collector: Collector,
        period_s: float = PERIOD_S,
        points: str = "/points",
        detections: str = DETECTIONS,
        start_ns: int = START_NS,
    ) -> None:
        self.collector = collector
        self.period_s = period_s
        self.publisher = collector.node.create_publisher(PointCloud2, points, 10)
        self.detections = detections
        self.start_ns = start_ns
        self.sent: list[int] = []
        self.retries = 0

    def warm_up(self, timeout: float = 15.0) -> None:
        """Until one detection comes back: the whole path is matched (volatile clouds sent
        earlier are lost). :attr:`retries` counts the clouds sent after the first: one of those
        may overtake a late first one in the node's slot (a skip)."""
        deadline = time.monotonic() + scaled(timeout)
        self.retries = -1
        while time.monotonic() < deadline:
            self.retries += 1
            self.publisher.publish(cloud(WARMUP_NS + self.retries))
            if self.collector.wait_until(lambda c: len(c.messages(self.detections)) > 0, 3.0):
                return
        raise AssertionError("no detections within the warm-up")

    def publish(self, msg: PointCloud2) -> int:
        if self.sent:
            last = self.sent[-1]
            assert self.collector.wait_until(
                lambda c: last in stamps_of(c, self.detections), 10.0
            ), f"no detections for cloud {last}"
        stamp = stamp_to_ns(msg.header.stamp)
        self.publisher.publish(msg)
        self.sent.append(stamp)
        time.sleep(self.period_s)
        return stamp

    def stream(self, count: int) -> list[int]:
        start = self.start_ns + len(self.sent) * 100_000_000
        return [self.publish(cloud(start + i * 100_000_000)) for i in range(count)]

    def wait_all(self, timeout: float = 10.0) -> list[int]:
        """Detection stamps of the streamed clouds once each has one (or after ``timeout``)."""
        wanted = set(self.sent)
        self.collector.wait_until(lambda c: wanted <= set(stamps_of(c, self.detections)), timeout)
        return [s for s in stamps_of(self.collector, self.detections) if s >= self.start_ns]


def diagnostics(collector: Collector) -> dict[str, str]:
    messages = collector.messages("/diagnostics")
    if not messages:
        return {}
    return {kv.key: kv.value for kv in messages[-1].msg.status[0].values}


def wait_diagnostics(collector: Collector, predicate, timeout: float = 6.0) -> dict[str, str]:
    collector.wait_until(lambda c: predicate(diagnostics(c)), timeout)
    values = diagnostics(collector)
    assert predicate(values), f"diagnostics never matched: {values}"
    return values


def update_msg(data: bytes, version: str, sha256: str | None = None) -> ModelUpdate:
    msg = ModelUpdate(
        version=version, sha256=hashlib.sha256(data).hexdigest() if sha256 is None else sha256
    )
    msg.weights = array.array("B", data)  # the field's own type: no per-byte check
    return msg


def call(
    collector: Collector, service: str, timeout: float = 15.0, node: str = "/dadt_inference"
) -> Trigger.Response:
    client = collector.node.create_client(Trigger, f"{node}/{service}")
    assert client.wait_for_service(timeout_sec=timeout), f"no service {service}"
    future = client.call_async(Trigger.Request())
    deadline = time.monotonic() + scaled(timeout)
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert future.done(), f"{service} did not answer within {timeout} s"
    return future.result()


def box_arrays(msg: Detection3DArray) -> np.ndarray:
    return np.array(
        [
            [d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.size.x, d.bbox.size.y]
            for d in msg.detections
        ]
    ).reshape(-1, 4)


# ---------------------------------------------------------------------------------------------


def test_every_cloud_gets_detections_with_its_stamp_and_markers(ros_domain, checkpoint_v1):
    with collecting(TOPICS) as collector:
        with ros_process(node_argv(checkpoint_v1), ready="ready: serving v1"):
            source = CloudSource(collector)
            source.warm_up()
            sent = source.stream(8)
            assert source.wait_all() == sent
            assert collector.wait_until(lambda c: set(sent) <= set(stamps_of(c, "/markers")), 5)
            values = wait_diagnostics(collector, lambda v: int(v.get("processed", 0)) >= 9)
    for received in collector.messages(DETECTIONS):
        msg = received.msg
        assert msg.header.frame_id == "lidar" and len(msg.detections) > 0
        for det in msg.detections:
            assert det.header.stamp == msg.header.stamp
            size, pose = det.bbox.size, det.bbox.center
            assert min(size.x, size.y, size.z) > 0
            quat = [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
            assert np.isfinite([pose.position.x, pose.position.y, pose.position.z, *quat]).all()
            assert np.isclose(np.linalg.norm(quat), 1.0)
            hypothesis = det.results[0].hypothesis
            assert hypothesis.class_id in ("Car", "Pedestrian", "Cyclist")
            assert 0.0 <= hypothesis.score <= 1.0
    markers = collector.messages("/markers")[-1].msg.markers
    assert markers[0].action == Marker.DELETEALL and len(markers) == 1 + 3 * len(msg.detections)
    assert values["model_version"] == "v1" and int(values["skipped"]) <= source.retries
    assert float(values["latency_p95_ms"]) >= float(values["latency_p50_ms"]) > 0


def test_hot_swap_mid_stream_loses_no_frame(ros_domain, tmp_path, checkpoint_v1):
    update = tiny_checkpoint(tmp_path / "v2.pt", seed=2, version="v2").read_bytes()
    with collecting(TOPICS) as collector:
        updates = collector.node.create_publisher(ModelUpdate, "/model_update", model_update_qos())
        with ros_process(node_argv(checkpoint_v1), ready="ready: serving v1") as node:
            # Back to back: whenever the swap lands, a frame is running or waiting.
            source = CloudSource(collector, period_s=0.0)
            source.warm_up()
            sent = source.stream(5)
            updates.publish(update_msg(update, "v2"))
            deadline = time.monotonic() + scaled(10)
            while "swapped model v1 -> v2" not in node.output() and time.monotonic() < deadline:
                sent += source.stream(1)
            after = source.stream(10)
            sent += after
            assert source.wait_all() == sent
            node.wait_for_line(r"first frame on model v2: [\d.]+ ms after the last frame of v1", 5)
            values = wait_diagnostics(collector, lambda v: v.get("model_version") == "v2")
    assert values["updates_accepted"] == "1" and values["updates_refused"] == "0"
    assert int(values["skipped"]) <= source.retries and len(values["swap_gaps_ms"].split(",")) == 1
    # Every cloud holds the same points: each frame ran wholly on v1 or on v2, v1 first.
    by_stamp = {
        stamp_to_ns(m.msg.header.stamp): box_arrays(m.msg) for m in collector.messages(DETECTIONS)
    }
    results = [by_stamp[s] for s in sent]
    first, last = results[0], results[-1]
    assert first.shape != last.shape or not np.allclose(first, last)
    kinds = ["v1" if r.shape == first.shape and np.allclose(r, first) else "v2" for r in results]
    assert all(
        r.shape == last.shape and np.allclose(r, last)
        for r, k in zip(results, kinds, strict=True)
        if k == "v2"
    )
    switch = kinds.index("v2")  # clouds 3 and 4 may still be waiting when the update comes
    assert 3 <= switch <= len(sent) - len(after)
    assert kinds == ["v1"] * switch + ["v2"] * (len(sent) - switch)


class PickleBomb:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _serialised(payload) -> bytes:
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def test_bad_updates_are_refused_and_the_model_keeps_serving(ros_domain, tmp_path, checkpoint_v1):
    good = tiny_checkpoint(tmp_path / "v2.pt", seed=2, version="v2")
    data = good.read_bytes()
    payload = torch.load(good, weights_only=True)
    key = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][key] += 1.0
    narrow = tiny_model_config()
    narrow["head"]["shared_channels"] = 16
    marker = tmp_path / "code_ran"
    bad = {
        "truncated": update_msg(data[: len(data) // 2], "bad-truncated"),
        "wrong-sha": update_msg(data, "bad-sha", sha256="0" * 64),
        "pickle": update_msg(_serialised({"state_dict": PickleBomb(marker)}), "bad-pickle"),
        "tampered": update_msg(_serialised(payload), "bad-tampered"),
        "architecture": update_msg(
            tiny_checkpoint(tmp_path / "n.pt", 3, "bad-arch", narrow).read_bytes(), "bad-arch"
        ),
        "uri": ModelUpdate(version="bad-uri", uri="https://example.com/v2.pt"),
        "nan": update_msg(
            tiny_checkpoint(
                tmp_path / "nan.pt", 3, "bad-nan", edit=lambda m: next(m.parameters()).fill_(np.nan)
            ).read_bytes(),
            "bad-nan",
        ),
    }
    with collecting(TOPICS) as collector:
        updates = collector.node.create_publisher(ModelUpdate, "/model_update", model_update_qos())
        with ros_process(node_argv(checkpoint_v1), ready="ready: serving v1") as node:
            source = CloudSource(collector)
            source.warm_up()
            for msg in bad.values():
                updates.publish(msg)
                node.wait_for_line(rf"refused model update '{msg.version}'.*still serving v1", 10)
                source.stream(1)
            sent = source.stream(2)
            assert set(sent) <= set(source.wait_all())
            values = wait_diagnostics(collector, lambda v: v.get("updates_refused") == "7")
    assert not marker.exists()
    assert values["model_version"] == "v1" and values["updates_accepted"] == "0"
    assert {k: v for k, v in values.items() if k.startswith("updates_refused/")} == {
        "updates_refused/unreadable": "2",
        "updates_refused/file_sha256": "1",
        "updates_refused/weights_sha256": "1",
        "updates_refused/architecture": "1",
        "updates_refused/non_finite_weights": "1",
        "updates_refused/uri": "1",
    }
    assert len(source.wait_all()) == len(source.sent)  # served every cloud throughout


def _malformed_clouds() -> dict[str, PointCloud2]:
    stamp = START_NS - 1000
    short = cloud(stamp)
    short.data = short.data[:-5]
    no_x = cloud(stamp)
    no_x.fields[0].name = "a"
    bad_type = cloud(stamp)
    bad_type.fields[1].datatype = 42
    empty = cloud(stamp, POINTS[:0])
    huge = cloud(stamp, POINTS[:1])
    huge.width, huge.row_step = 5_000_000, 16 * 5_000_000  # header only: rejected unread
    all_nan = cloud(stamp, np.full((50, 4), np.nan, dtype=np.float32))
    return {
        "malformed/length": short,
        "malformed/no-x": no_x,
        "malformed/datatype": bad_type,
        "empty": empty,
        "too_many_points": huge,
        "non_finite": all_nan,
    }


def test_malformed_clouds_are_rejected_and_counted(ros_domain, checkpoint_v1):
    with collecting(TOPICS) as collector:
        with ros_process(node_argv(checkpoint_v1), ready="ready: serving v1") as node:
            source = CloudSource(collector)
            source.warm_up()
            for msg in _malformed_clouds().values():
                source.publisher.publish(msg)
            partly_nan = POINTS.copy()
            partly_nan[:7, 0] = np.nan
            sent = [source.publish(cloud(START_NS, partly_nan))]
            sent += source.stream(2)
            assert source.wait_all() == sent
            values = wait_diagnostics(collector, lambda v: v.get("rejected") == "6")
            assert "rejected cloud (malformed" in node.output()
    assert {k: v for k, v in values.items() if k.startswith("rejected/")} == {
        "rejected/malformed": "3",
        "rejected/empty": "1",
        "rejected/too_many_points": "1",
        "rejected/non_finite": "1",
    }
    assert values["dropped_points"] == "7" and values["inference_errors"] == "0"
    assert {m.msg.header.frame_id for m in collector.messages(DETECTIONS)} == {"lidar"}


def test_services_reload_and_rollback_then_sigterm_exits_0(ros_domain, tmp_path, checkpoint_v1):
    update = tiny_checkpoint(tmp_path / "v2.pt", seed=2, version="v2").read_bytes()
    with collecting(TOPICS) as collector:
        updates = collector.node.create_publisher(ModelUpdate, "/model_update", model_update_qos())
        with ros_process(
            node_argv(checkpoint_v1), ready="ready: serving v1", stop_signal=signal.SIGTERM
        ) as node:
            nothing = call(collector, "rollback")
            assert not nothing.success and "no previous model" in nothing.message
            by_uri = ModelUpdate(version="v2", uri=(tmp_path / "v2.pt").as_uri())
            by_uri.sha256 = hashlib.sha256(update).hexdigest()
            updates.publish(by_uri)
            node.wait_for_line("swapped model v1 -> v2", 10)
            reload = call(collector, "reload")
            assert reload.success and reload.message.endswith("v2 -> v1"), reload.message
            rollback = call(collector, "rollback")
            assert rollback.success and rollback.message == "rolled back v1 -> v2"
            # model_version was v2 before the reload too: wait for the diagnostics after all three
            values = wait_diagnostics(
                collector, lambda v: v.get("model_version") == "v2" and v.get("swaps") == "3"
            )
            source = CloudSource(collector)
            source.warm_up()
    assert values["updates_accepted"] == "2"  # the update, then the reload


def test_z_shift_shows_the_model_the_cloud_from_another_height(ros_domain, checkpoint_v1):
    from dadt_ros.beams.mounting import HeightShiftedModel
    from dadt_ros.models import load_checkpoint

    model, _ = load_checkpoint(checkpoint_v1)
    with torch.no_grad():
        expected = HeightShiftedModel(model, 0.5).predict([POINTS.copy()], 0.0)[0]
        plain = model.predict([POINTS.copy()], 0.0)[0]
    assert len(expected.boxes) and (
        len(expected.boxes) != len(plain.boxes)
        or not np.allclose(
            np.sort(expected.boxes[:, 2]), np.sort(plain.boxes[:, 2]) - 0.5, atol=1e-3
        )
    )  # the model itself saw a different cloud, not only boxes moved
    with collecting(TOPICS) as collector:
        with ros_process(node_argv(checkpoint_v1, "z_shift:=0.5"), ready="ready: serving v1"):
            source = CloudSource(collector)
            source.warm_up()
            (stamp,) = source.stream(1)
            source.wait_all()
    msg = next(
        m.msg for m in collector.messages(DETECTIONS) if stamp_to_ns(m.msg.header.stamp) == stamp
    )
    got = np.array(
        [
            [d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.center.position.z]
            for d in msg.detections
        ]
    )
    order = np.lexsort(expected.boxes[:, :2].T[::-1])
    np.testing.assert_allclose(
        got[np.lexsort(got[:, :2].T[::-1])], expected.boxes[order, :3], atol=0.02
    )


def test_bad_parameters_exit_1_with_a_clear_error(ros_domain, checkpoint_v1, tmp_path):
    with ros_process(node_argv(checkpoint_v1, "intensity_mode:=raw"), expect_code=1) as node:
        assert node.wait(20) == 1
    assert "parameter intensity_mode is 'raw'" in node.output()
    with ros_process(node_argv(tmp_path / "missing.pt"), expect_code=1) as node:
        assert node.wait(20) == 1
    assert "missing.pt" in node.output()


def test_two_namespaced_nodes_share_a_graph_each_answering_its_own_clouds(
    ros_domain, checkpoint_v1
):
    """__ns puts every relative name (topics, services) under the namespace; -r moves one."""
    topics = {
        "/robot1/detections": Detection3DArray,
        "/robot2/detections": Detection3DArray,
        DETECTIONS: Detection3DArray,
    }
    robot1 = [*node_argv(checkpoint_v1), "-r", "__ns:=/robot1"]
    robot2 = [*node_argv(checkpoint_v1), "-r", "__ns:=/robot2", "-r", "points:=front/points"]
    with (
        collecting(topics) as collector,
        ros_process(robot1, ready="ready: serving v1") as first,
        ros_process(robot2, ready="ready: serving v1") as second,
    ):
        one = CloudSource(collector, points="/robot1/points", detections="/robot1/detections")
        two = CloudSource(
            collector,
            points="/robot2/front/points",
            detections="/robot2/detections",
            start_ns=START_NS + 50_000_000,  # stamps neither source shares
        )
        one.warm_up()
        two.warm_up()
        for _ in range(4):
            one.stream(1)
            two.stream(1)
        assert one.wait_all() == one.sent and two.wait_all() == two.sent
        assert call(collector, "reload", node="/robot2/dadt_inference").success
    assert "/robot1/points (reliable) -> /robot1/detections" in first.output()
    assert "/robot2/front/points (reliable) -> /robot2/detections" in second.output()
    mine = {s for s in stamps_of(collector, "/robot1/detections") if s >= START_NS}
    theirs = {s for s in stamps_of(collector, "/robot2/detections") if s >= START_NS}
    assert mine == set(one.sent) and theirs == set(two.sent) and not mine & theirs
    assert collector.messages(DETECTIONS) == []  # nothing left on the global name


def last_status(collector: Collector):
    messages = collector.messages("/diagnostics")
    return messages[-1].msg.status[0] if messages else None


def wait_status(collector: Collector, predicate, timeout: float = 8.0):
    """The newest detector status once ``predicate(status)`` holds for it."""
    collector.wait_until(lambda c: (s := last_status(c)) is not None and predicate(s), timeout)
    status = last_status(collector)
    assert status is not None and predicate(status), f"diagnostics never matched: {status}"
    return status


def test_diagnostics_warn_on_stale_input_low_rate_latency_and_refused_updates(
    ros_domain, checkpoint_v1
):
    from diagnostic_msgs.msg import DiagnosticStatus

    params = ("expected_rate_hz:=50.0", "latency_budget_ms:=0.001")
    with collecting(TOPICS) as collector:
        updates = collector.node.create_publisher(ModelUpdate, "/model_update", model_update_qos())
        with ros_process(node_argv(checkpoint_v1, *params), ready="ready: serving v1") as node:
            status = wait_status(collector, lambda s: "no cloud for" in s.message)
            assert status.level == DiagnosticStatus.WARN
            assert status.name == "dadt_inference: detector"
            assert status.hardware_id == "/dadt_inference"
            keys = {kv.key for kv in status.values}
            assert {"model_version", "latency_p95_ms", "swaps", "updates_refused"} <= keys
            source = CloudSource(collector, period_s=0.05)
            source.warm_up()
            source.stream(3)
            status = wait_status(collector, lambda s: "p95 latency" in s.message)
            assert status.level == DiagnosticStatus.WARN
            # 5 clouds in a 5 s window (or fewer): under 50 Hz.
            status = wait_status(collector, lambda s: "below expected_rate_hz 50" in s.message)
            updates.publish(update_msg(b"not a checkpoint", "bad-bytes"))
            node.wait_for_line(r"refused model update 'bad-bytes'", 10)
            status = wait_status(collector, lambda s: "refused model update" in s.message)
            assert "'bad-bytes' (unreadable)" in status.message
            assert status.level == DiagnosticStatus.WARN
