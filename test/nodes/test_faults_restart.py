"""The inference node restarted (after a crash) while the adaptation node is up: it picks up the
newest published model from the transient-local update topic, and both nodes report the same
version."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from adaptation_data import sensor_frames, tiny_checkpoint
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import collecting, ros_process
from std_msgs.msg import String
from test_adaptation_node import (
    STATUS,
    adaptation_argv,
    inference_argv,
    wait_status,
)

from dadt_ros.runtime.adaptation import (
    AdaptationBuffer,
    AdaptationConfig,
    AdaptationManager,
    with_ring_column,
)

FAKE_TUNERS = Path(__file__).resolve().parents[1] / "runtime"  # fake_tuners.py


def _publish_one_model(checkpoint: Path, buffer_dir: Path) -> str:
    """An accepted run in the node's buffer directory, made in this process with a stand-in
    tuner: the adaptation node starts with a published model to announce."""
    buffer = AdaptationBuffer(buffer_dir)
    for frame in sensor_frames(6, seed=2):
        buffer.add(with_ring_column(frame))
    finished = []
    manager = AdaptationManager(
        buffer,
        checkpoint,
        AdaptationConfig(steps=4, worker_nice=0),
        tuner="fake_tuners:better",
        scorer="fake_tuners:base_score",
        python_path=[str(FAKE_TUNERS)],
        on_finished=finished.append,
        poll_s=0.05,
    )
    version = manager.start("test")
    assert manager.wait(120) and finished[-1].status == "accepted", finished
    return version


def test_restarted_inference_node_picks_up_the_newest_published_model(ros_domain, tmp_path):
    checkpoint = tiny_checkpoint(tmp_path / "v0.pt")
    buffer_dir = tmp_path / "buffer"
    version = _publish_one_model(checkpoint, buffer_dir)
    adaptation = adaptation_argv(checkpoint, buffer_dir, "train_every_n:=0")
    topics = {STATUS: String, "/diagnostics": DiagnosticArray}
    with (
        collecting(topics) as collector,
        ros_process(
            adaptation, ready="ready:", ready_timeout=60, stop_signal=signal.SIGTERM
        ) as adapt_node,
    ):
        adapt_node.wait_for_line(rf"published model update {version}", 30)
        assert wait_status(collector, lambda s: s["model_version"] == version, 30)
        for attempt, stop in enumerate((signal.SIGKILL, signal.SIGINT)):
            with ros_process(
                inference_argv(checkpoint),
                ready="ready: serving",
                ready_timeout=60,
                stop_signal=stop,
                expect_code=None if stop == signal.SIGKILL else 0,
            ) as infer_node:
                infer_node.wait_for_line(rf"swapped model .* -> {version}", 60)
                seen = len(collector.messages("/diagnostics"))  # this process's from here on
                assert collector.wait_until(lambda c, n=seen: bool(_inference_values(c, n)), 15)
                values = _inference_values(collector, seen)
                assert values["model_version"] == version, (attempt, values)
                assert values["updates_accepted"] == "1" and values["updates_refused"] == "0"
                status = wait_status(collector, lambda s: s["model_version"] == version, 10)
                assert status["updates_published"] == 1  # once, at start-up: latched since
        assert adapt_node.proc.poll() is None


def _inference_values(collector, after: int) -> dict[str, str]:
    """The newest inference diagnostics among the messages collected after the first ``after``."""
    for item in reversed(collector.messages("/diagnostics")[after:]):
        for status in item.msg.status:
            if status.name.startswith("dadt_inference"):
                return {kv.key: kv.value for kv in status.values}
    return {}
