"""The adaptation node's Adapt action: a goal runs DADT on the buffered frames and reports step,
loss and validation AP as feedback, then the outcome with its metrics; a goal sent while a run
goes is rejected; a second goal is cancelled mid-run and ends as interrupted."""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from adaptation_data import sensor_frames, tiny_checkpoint
from ros_harness import collecting, namespaced_node, ros_process, scaled
from std_msgs.msg import String

from dadt_ros.runtime.adaptation import AdaptationBuffer, with_ring_column

# Names of this test's own: another checkout's test on the same ROS_DOMAIN_ID cannot answer.
NS = f"/adapt_action_test_{os.getpid()}"
ACTION = f"{NS}/dadt_adaptation/adapt"
STATUS = f"{NS}/dadt_adaptation/status"


def wait_future(future, timeout: float):
    deadline = time.monotonic() + scaled(timeout)
    while not future.done():
        assert time.monotonic() < deadline, f"no answer within {timeout} s"
        time.sleep(0.05)
    return future.result()


def test_a_goal_reports_feedback_and_a_second_one_is_cancelled(ros_domain, tmp_path: Path):
    from action_msgs.msg import GoalStatus
    from dadt_interfaces.action import Adapt
    from rclpy.action import ActionClient

    checkpoint = tiny_checkpoint(tmp_path / "v0.pt")
    buffer = AdaptationBuffer(tmp_path / "buffer", 100)
    for frame in sensor_frames(8):
        buffer.add(with_ring_column(frame))
    params = [
        f"checkpoint:={checkpoint}",
        f"buffer_dir:={tmp_path / 'buffer'}",
        "train_every_n:=0",
        # 6 frames to train in batches of 2: 3 steps an epoch, a validation every 2 epochs, so
        # validations come mid-run (steps 6, 12, 18) and the last one at step 24.
        "steps:=24",
        "batch_size:=2",
        "validations:=4",
        "val_fraction:=0.25",
        "source_beams:=32",
        "worker_nice:=0",
    ]
    with (
        collecting({STATUS: String}) as collector,
        ros_process(
            namespaced_node("adaptation_node", NS, *params), ready="ready:", ready_timeout=60
        ),
    ):
        client = ActionClient(collector.node, Adapt, ACTION)
        assert client.wait_for_server(timeout_sec=scaled(20)), "no Adapt action server"

        feedback: list = []
        handle = wait_future(
            client.send_goal_async(
                Adapt.Goal(), feedback_callback=lambda f: feedback.append(f.feedback)
            ),
            20,
        )
        assert handle.accepted
        # A second goal while the first one's run goes: refused, like the Trigger.
        assert not wait_future(client.send_goal_async(Adapt.Goal()), 20).accepted
        response = wait_future(handle.get_result_async(), 240)
        result = response.result
        assert response.status == GoalStatus.STATUS_SUCCEEDED, result
        assert result.status in (Adapt.Result.ACCEPTED, Adapt.Result.REJECTED)
        assert result.version == "adapt-0001" and result.steps == 24
        assert (result.train_frames, result.val_frames) == (6, 2)
        assert math.isfinite(result.val_ap) and math.isfinite(result.base_ap)
        assert json.loads(result.metrics_json)["val_ap"] == pytest.approx(result.val_ap)

        assert feedback, "no feedback during the run"
        steps = [f.step for f in feedback]
        assert steps == sorted(steps) and steps[-1] > 0 and {f.steps for f in feedback} == {24}
        assert any(math.isfinite(f.loss) and f.loss > 0 for f in feedback)
        assert any(math.isfinite(f.val_ap) for f in feedback), "no validation AP in feedback"

        # The second goal: cancelled once its trainer has made a step.
        feedback.clear()
        handle = wait_future(
            client.send_goal_async(
                Adapt.Goal(), feedback_callback=lambda f: feedback.append(f.feedback)
            ),
            20,
        )
        assert handle.accepted
        deadline = time.monotonic() + scaled(120)
        while not any(f.step >= 1 for f in feedback):
            assert time.monotonic() < deadline, "the second run never made a step"
            time.sleep(0.05)
        assert wait_future(handle.cancel_goal_async(), 20).goals_canceling
        response = wait_future(handle.get_result_async(), 60)
        assert response.status == GoalStatus.STATUS_CANCELED
        assert response.result.status == Adapt.Result.INTERRUPTED
        assert response.result.reason == "cancelled" and response.result.version == "adapt-0002"
        assert response.result.steps < 24

        def counted(c) -> bool:
            messages = c.messages(STATUS)
            return bool(messages) and json.loads(messages[-1].msg.data)["runs"]["interrupted"] == 1

        assert collector.wait_until(counted, 10)
        client.destroy()
