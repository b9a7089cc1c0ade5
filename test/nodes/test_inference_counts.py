"""The inference node's accounting, in this process: clouds refused with the shared reason names,
decoded clouds dropped without detections counted by reason (superseded in the one-cloud slot,
finished after deactivation), and all of it in the diagnostics values, whose keys are the ones
docs/ros_api.md lists."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from dadt_ros.data.frame import Detections  # noqa: E402
from dadt_ros.nodes import inputs  # noqa: E402
from dadt_ros.nodes.diagnostics import adaptation_values  # noqa: E402
from dadt_ros.nodes.inference_node import INACTIVE, SUPERSEDED, CloudFrame, InferenceNode  # noqa: E402
from dadt_ros.nodes.ros_cloud import cloud_to_msg  # noqa: E402
from dadt_ros.paths import REPO_DIR  # noqa: E402
from dadt_ros.pointcloud import xyzi_to_cloud_fields  # noqa: E402
from dadt_ros.runtime.latest_slot import LatestSlot  # noqa: E402
from dadt_ros.train.synthetic import save_tiny_checkpoint  # noqa: E402


@pytest.fixture
def node(ros_domain, tmp_path: Path):
    checkpoint = save_tiny_checkpoint(tmp_path / "v1.pt", 1, version="v1")
    context = Context()
    rclpy.init(context=context)
    overrides = [
        Parameter("autostart", value=False),
        Parameter("checkpoint", value=str(checkpoint)),
        Parameter("max_points", value=1000),
    ]
    node = InferenceNode(context=context, parameter_overrides=overrides)
    try:
        yield node
    finally:
        node.close()
        node.destroy_node()
        rclpy.shutdown(context=context)


def cloud(points: np.ndarray, stamp_ns: int = 1_000_000_000):
    return cloud_to_msg(xyzi_to_cloud_fields(points, stamp_ns=stamp_ns, frame_id="velodyne"))


def test_dropped_clouds_are_counted_by_reason_in_diagnostics(node):
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    values = node.diagnostic_values()
    assert values["dropped"] == "0" and values["dropped/superseded"] == "0"
    # The worker keeps its own slot: these two wait in one nobody takes, the second wins.
    node.slot = LatestSlot()
    frame = CloudFrame(Header(frame_id="velodyne"), np.zeros((1, 4), np.float32), 0.0)
    node.slot.put(frame)
    node.slot.put(frame)
    # A frame that finished after deactivation: no detections, counted.
    assert not node.active
    node._publish(frame, Detections(), "v1")
    values = node.diagnostic_values()
    assert values[f"dropped/{SUPERSEDED}"] == "1" and values[f"dropped/{INACTIVE}"] == "1"
    assert values["dropped"] == "2"


def test_bad_clouds_are_counted_under_the_shared_reason_names(node):
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    good = np.array([[5.0, 0.0, 0.0, 0.5], [6.0, 1.0, 0.0, 0.5]], np.float32)
    node._on_cloud(cloud(np.repeat(good, 600, axis=0)))  # 1200 > max_points
    node._on_cloud(cloud(np.zeros((0, 4), np.float32)))
    node._on_cloud(cloud(np.full((3, 4), np.nan, np.float32)))
    broken = cloud(good)
    broken.point_step = 3  # smaller than its fields
    node._on_cloud(broken)
    values = node.diagnostic_values()
    for reason in inputs.CLOUD_REJECTIONS:
        assert values[f"rejected/{reason}"] == "1", (reason, values)
    assert values["rejected"] == "4" and values["received"] == "4"


def documented_keys(section: str) -> set[str]:
    """The backquoted names of a node's "Keys:" list in docs/ros_api.md."""
    doc = (REPO_DIR / "docs" / "ros_api.md").read_text(encoding="utf-8")
    part = doc.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    keys = part.split("Keys:", 1)[1].split(".\n", 1)[0]
    return set(re.findall(r"`([^`]+)`", keys))


def reported_keys(values: dict[str, str]) -> set[str]:
    return {re.sub(r"/.*", "/<reason>", key) for key in values}


def test_the_documented_diagnostic_keys_are_the_reported_ones(node):
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node._on_cloud(cloud(np.zeros((0, 4), np.float32)))  # a reason key appears
    values = node.diagnostic_values()
    assert reported_keys(values) - {"updates_refused/<reason>", "tf_newest_fallbacks/<reason>"} <= (
        documented_keys("dadt_inference")
    )
    assert documented_keys("dadt_inference") <= reported_keys(values) | {
        "updates_refused/<reason>",
        "tf_newest_fallbacks/<reason>",
    }


def test_the_documented_adaptation_keys_are_the_reported_ones():
    status = {
        "state": "idle",
        "progress": None,
        "run": None,
        "model_version": "v0",
        "buffer_size": 0,
        "frames_total": 0,
        "frames_since_last_run": 0,
        "runs": {},
        "rejected_labels": {},
        "rejected_clouds": {"empty": 1},
        "rejected_frames": {"disk_full": 1},
        "buffer_quarantined": {},
        "unmatched": {"clouds": 0, "labels": 0},
        "updates_published": 0,
        "last_metrics": {},
    }
    assert reported_keys(adaptation_values(status)) == documented_keys("dadt_adaptation")
