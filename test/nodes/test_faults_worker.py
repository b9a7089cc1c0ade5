"""The adaptation node's training worker killed with SIGKILL mid-run: the node stays up, the run
is counted failed, every acknowledged frame stays buffered, nothing is published, and the next
run starts normally."""

from __future__ import annotations

import os
import signal
import time

import pytest

pytest.importorskip("rclpy")

from adaptation_data import sensor_frames, tiny_checkpoint
from dadt_interfaces.msg import ModelUpdate
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import collecting, ros_process, tool_command
from std_msgs.msg import String
from test_adaptation_node import (
    STATUS,
    _alive,
    acknowledged,
    adaptation_argv,
    call,
    diagnostics_of,
    wait_for_subscribers,
    wait_status,
)

from dadt_ros.data.bags import write_bag
from dadt_ros.nodes.qos import model_update_qos
from dadt_ros.runtime.frame_buffer import FrameBuffer


def test_worker_killed_mid_run_fails_the_run_and_the_node_carries_on(ros_domain, tmp_path):
    checkpoint = tiny_checkpoint(tmp_path / "v0.pt")
    buffer_dir = tmp_path / "buffer"
    bag = write_bag(tmp_path / "stream.mcap", sensor_frames(8, seed=5)).path
    argv = adaptation_argv(checkpoint, buffer_dir, "train_every_n:=0", "steps:=100000")
    topics = {STATUS: String, "/diagnostics": DiagnosticArray}
    with collecting(topics) as collector:
        updates = []
        collector.node.create_subscription(
            ModelUpdate, "/model_update", updates.append, model_update_qos()
        )
        with ros_process(
            argv, ready="ready:", ready_timeout=60, stop_signal=signal.SIGTERM
        ) as node:
            wait_for_subscribers(collector, {"/points": 1, "/labels": 1})
            with ros_process(
                tool_command("replay", str(bag), "--wait-subscribers", "1"), ready="replaying"
            ) as player:
                player.wait(60)
            wait_status(collector, lambda s: s["acknowledged"] == 8, 60)
            assert call(collector, "/dadt_adaptation/adapt").success
            status = wait_status(collector, lambda s: s["state"] == "running" and s.get("pid"), 30)
            worker = status["pid"]
            time.sleep(2.0)  # into the run: the worker has imported torch and read its frames
            os.kill(worker, signal.SIGKILL)
            status = wait_status(
                collector, lambda s: s["state"] == "idle" and s["runs"]["failed"] == 1, 30
            )
            assert "worker killed by SIGKILL" in status["last_metrics"]["reason"]
            assert status["buffer_size"] == 8 and status["model_version"] == "base"
            collector.wait_until(
                lambda c: diagnostics_of(c, "dadt_adaptation").get("runs_failed") == "1", 10
            )
            assert node.proc.poll() is None
            # The next run starts normally (and is stopped with the node: interrupted).
            assert call(collector, "/dadt_adaptation/adapt").success
            status = wait_status(
                collector, lambda s: s["state"] == "running" and s["run"] == "adapt-0002", 30
            )
            time.sleep(0.5)
        assert not updates, "a failed run published a model update"
    assert not _alive(worker)
    output = node.output()
    assert "adapt-0001 failed" in output and "adapt-0002 interrupted" in output
    acks = acknowledged(output)
    assert len(acks) == 8 and sorted(FrameBuffer(buffer_dir).stamps()) == sorted(acks.values())
    published = buffer_dir / "adaptation" / "published"
    assert not list(published.iterdir())
