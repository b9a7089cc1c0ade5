"""Hostile and looping input streams into the nodes, each in its own process.

- Time goes backwards: a bag replayed with ``--loop`` (with and without ``use_sim_time`` and
  ``/clock``) into both nodes. The adaptation node buffers each frame once and counts the
  repeats; the inference node answers every cloud and its latency statistics stay sane.
- A hostile cloud stream into the inference node: 5 million points, zero points, a 1 kHz burst.
  Memory stays bounded, the newest cloud is answered, rejections and skips are counted, and p95
  latency is reported.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from adaptation_data import sensor_frames, tiny_checkpoint
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import collecting, ros_process, tool_command
from std_msgs.msg import String
from test_adaptation_node import (
    STATUS,
    acknowledged,
    adaptation_argv,
    diagnostics_of,
    inference_argv,
    wait_for_subscribers,
    wait_status,
)
from test_inference_node import POINTS, TOPICS, CloudSource, cloud, stamps_of

from dadt_ros.data.bags import write_bag
from dadt_ros.nodes.ros_cloud import stamp_to_ns
from dadt_ros.runtime.frame_buffer import FrameBuffer

START_HOSTILE = 1_700_000_000_000_000_000
BAG_FRAMES = 15  # 1.5 s at 10 Hz
PASSES = 3


@pytest.fixture(scope="module")
def looping_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("loop")
    return write_bag(folder / "loop.mcap", sensor_frames(BAG_FRAMES, seed=11)).path


@pytest.mark.parametrize("sim_time", [False, True], ids=["wall_time", "sim_time"])
def test_a_looping_bag_is_buffered_once_and_every_cloud_answered(
    ros_domain, tmp_path, looping_bag, sim_time
):
    checkpoint = tiny_checkpoint(tmp_path / "v0.pt")
    buffer_dir = tmp_path / "buffer"
    sim = ("use_sim_time:=true",) if sim_time else ()
    adaptation = adaptation_argv(checkpoint, buffer_dir, "train_every_n:=0", *sim)
    inference = inference_argv(checkpoint)
    if sim_time:
        inference += ["-p", "use_sim_time:=true"]
    total = BAG_FRAMES * PASSES
    replay = ["--loop", "--max-frames", str(total), "--wait-subscribers", "1"]
    replay += ["--wait-topic", "/points=2", "--wait-timeout", "60"]
    replay += ["--clock"] if sim_time else []
    topics = {STATUS: String, "/diagnostics": DiagnosticArray, **TOPICS}
    with (
        collecting(topics) as collector,
        ros_process(
            adaptation, ready="ready:", ready_timeout=60, stop_signal=signal.SIGTERM
        ) as adapt_node,
        ros_process(inference, ready="ready: serving", ready_timeout=60) as infer_node,
    ):
        wait_for_subscribers(collector, {"/points": 2, "/labels": 1})
        with ros_process(
            tool_command("replay", str(looping_bag), *replay), ready="replaying"
        ) as player:
            player.wait(60)
        status = wait_status(collector, lambda s: s["acknowledged"] + s["duplicates"] == total, 30)
        assert status["acknowledged"] == BAG_FRAMES, status
        assert status["duplicates"] == BAG_FRAMES * (PASSES - 1)
        assert status["buffer_size"] == BAG_FRAMES and status["buffer_quarantined"] == {}
        assert sum(status["matcher"][k] for k in ("expired_clouds", "expired_labels")) == 0

        def answered(values: dict) -> bool:
            done = int(values.get("processed", 0)) + int(values.get("skipped", 0))
            return done == total

        collector.wait_until(lambda c: answered(diagnostics_of(c, "dadt_inference")), 30)
        values = diagnostics_of(collector, "dadt_inference")
        assert answered(values), values
        assert int(values["inference_errors"]) == 0
        p50, p95 = float(values["latency_p50_ms"]), float(values["latency_p95_ms"])
        assert math.isfinite(p95) and 0 < p50 <= p95 < 60_000, values
        # The stamps went backwards twice; every detection carries its cloud's stamp.
        assert set(stamps_of(collector)) <= {f.stamp_ns for f in sensor_frames(BAG_FRAMES, 11)}
        assert adapt_node.proc.poll() is None and infer_node.proc.poll() is None
    assert len(acknowledged(adapt_node.output())) == BAG_FRAMES
    assert len(FrameBuffer(buffer_dir)) == BAG_FRAMES


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


BURST = 500  # clouds at 1 kHz


def test_hostile_clouds_are_counted_memory_stays_bounded_and_the_newest_is_served(
    ros_domain, tmp_path
):
    checkpoint = tiny_checkpoint(tmp_path / "v0.pt")
    rng = np.random.default_rng(0)
    huge_points = rng.uniform(-40, 40, size=(5_000_000, 4)).astype(np.float32)
    huge = cloud(START_HOSTILE, huge_points)  # 80 MB of real points, not a lying header
    del huge_points
    with (
        collecting(TOPICS) as collector,
        ros_process(inference_argv(checkpoint), ready="ready: serving", ready_timeout=60) as node,
    ):
        source = CloudSource(collector)
        source.warm_up()
        baseline = _rss_mb(node.proc.pid)
        rss = []
        for index in range(3):  # refused from the header, the payload never decoded
            source.publisher.publish(huge)
            wanted = str(index + 1)
            collector.wait_until(
                lambda c, n=wanted: (
                    diagnostics_of(c, "dadt_inference").get("rejected/too_many_points") == n
                ),
                60,
            )
            rss.append(_rss_mb(node.proc.pid))
        source.publisher.publish(cloud(START_HOSTILE + 1, POINTS[:0]))
        burst = [cloud(START_HOSTILE + 10 + i * 1_000_000) for i in range(BURST)]
        started = time.monotonic()
        for index, msg in enumerate(burst):
            source.publisher.publish(msg)
            pause = started + (index + 1) * 1e-3 - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        burst_s = time.monotonic() - started
        newest = stamp_to_ns(burst[-1].header.stamp)
        assert collector.wait_until(lambda c: newest in stamps_of(c), 30), "newest not served"
        values = {}

        def settled(c) -> bool:
            values.update(diagnostics_of(c, "dadt_inference"))
            return values.get("rejected/empty") == "1" and newest in stamps_of(c)

        assert collector.wait_until(settled, 30), values  # a loaded CI machine
        time.sleep(2 * 1.0)  # a fresh diagnostics message after the burst
        values = diagnostics_of(collector, "dadt_inference")
        rss.append(_rss_mb(node.proc.pid))
        assert node.proc.poll() is None
    processed, skipped = int(values["processed"]), int(values["skipped"])
    received, rejected = int(values["received"]), int(values["rejected"])
    answered = [s for s in stamps_of(collector) if s >= START_HOSTILE]
    print(
        f"hostile: burst of {BURST} in {burst_s:.2f} s; the node received {received} of "
        f"{source.retries + 1 + 3 + 1 + BURST} clouds (the rest dropped in DDS history), "
        f"answered {len(answered)} of the burst, skipped {skipped}, rejected {rejected}; "
        f"p50 {values['latency_p50_ms']} ms, p95 {values['latency_p95_ms']} ms; RSS "
        f"{baseline:.0f} MB, then " + ", ".join(f"{r:.0f}" for r in rss)
    )
    assert values["rejected/too_many_points"] == "3" and values["rejected/empty"] == "1"
    assert skipped >= 1, "a 1 kHz burst into a ~10 Hz detector must skip clouds, counted"
    assert answered[-1] == newest and len(answered) + skipped <= BURST
    # Every cloud the node received is accounted for.
    assert received == processed + skipped + rejected
    assert values["inference_errors"] == "0"
    assert math.isfinite(float(values["latency_p95_ms"]))
    # Bounded: a refused 80 MB cloud may leave one message's worth resident, not one each.
    assert rss[2] - rss[0] < 40 and rss[3] - rss[0] < 60, rss
    assert rss[3] - baseline < 300, f"resident memory grew {rss[3] - baseline:.0f} MB"
