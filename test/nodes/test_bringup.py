"""``dadt bringup``: detector, adaptation and replay as separate processes end to end, with the
summary, the recording and the pictures; and a Ctrl-C that every child survives cleanly."""

from __future__ import annotations

import re
import signal
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from adaptation_data import sensor_frames, tiny_checkpoint
from ros_harness import RosProcess, dadt_command, ros_env

from dadt_ros.bringup.processes import network_env
from dadt_ros.cli import main
from dadt_ros.data.bags import read_detections, write_bag

FAST_ADAPTATION = """\
dadt_adaptation:
  ros__parameters:
    train_every_n: 6
    steps: 4
    batch_size: 2
    validations: 1
    source_beams: 32
    worker_nice: 0
"""


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bag") / "run.mcap", sensor_frames(8)).path


@pytest.fixture(scope="module")
def test_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Frames of another drive: the nodes never receive them."""
    frames = sensor_frames(3, seed=8)
    return write_bag(tmp_path_factory.mktemp("test_bag") / "test.mcap", frames).path


@pytest.fixture
def checkpoint(tmp_path: Path) -> Path:
    return tiny_checkpoint(tmp_path / "v0.pt")


def test_network_env_keeps_dds_on_this_host_unless_told_otherwise():
    env = network_env({"PATH": "/bin"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("config/fastdds_shm.xml")
    assert (
        network_env({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        == "SUBNET"
    )


def test_bad_options_give_one_clear_error(tmp_path, bag, capsys):
    assert main(["bringup", "--params", str(tmp_path / "nope.yaml")]) == 1
    assert f"--params {tmp_path / 'nope.yaml'} does not exist" in capsys.readouterr().err
    assert main(["bringup", "--bag", str(bag), "--record", str(bag)]) == 1
    assert "exists; choose a new file" in capsys.readouterr().err
    assert main(["bringup", "--test-bag", str(tmp_path / "nope.mcap")]) == 1
    assert f"--test-bag {tmp_path / 'nope.mcap'} does not exist" in capsys.readouterr().err
    unlabelled = write_bag(tmp_path / "x.mcap", sensor_frames(1), labels_topic="/other").path
    assert main(["bringup", "--bag", str(bag), "--test-bag", str(unlabelled)]) == 1
    assert "has no /labels topic" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bringup", "--adapt-timeout", "0"])
    assert "expected a number > 0" in capsys.readouterr().err


def test_bringup_adapts_swaps_and_reports(ros_domain, tmp_path, bag, test_bag, checkpoint):
    """The children's ROS log lines carry no message text here: readiness, swaps and counts
    must come from the graph, /diagnostics and the topics."""
    params = tmp_path / "params.yaml"
    params.write_text(FAST_ADAPTATION)
    record, renders = tmp_path / "out.mcap", tmp_path / "png"
    run = RosProcess(
        dadt_command(
            "bringup",
            "--bag",
            str(bag),
            "--rate",
            "0.5",
            "--checkpoint",
            str(checkpoint),
            "--params",
            str(params),
            "--record",
            str(record),
            "--render",
            str(renders),
            "--work-dir",
            str(tmp_path / "work"),
            "--test-bag",
            str(test_bag),
        ),
        ros_env(RCUTILS_CONSOLE_OUTPUT_FORMAT="[{severity}] [{name}]"),
    )
    code = run.wait(180)
    output = run.output()
    assert code == 0, output
    assert "exits: replay 0, adaptation 0, inference 0, recorder 0" in output
    processed = re.search(r"inference: (\d+) frames processed, (\d+) skipped", output)
    assert processed and int(processed.group(1)) + int(processed.group(2)) >= 7, output
    assert "model updates: 1 published, 1 applied, 0 refused" in output
    assert re.search(r"swap v0 -> adapt-0001: validated in \d+ ms", output), output
    assert "runs 1 accepted, 0 rejected" in output
    # Scored twice: on the gate's held-out frames, then on the test bag no node received.
    assert len(re.findall(r"before +[\d.]+ +\(base", output)) == 2, output
    assert len(re.findall(r"after +[\d.]+ +\(adapt-0001", output)) == 2, output
    assert re.search(r"[123] frames of the test bag, which no node received: \d{10,}", output), (
        output
    )
    assert f"8 PNGs in {renders}" in output and len(list(renders.glob("*.png"))) == 8
    assert read_detections(record), "the recording holds no detections"
    inference_log = (tmp_path / "work" / "logs" / "inference.log").read_text()
    assert "ready: serving" not in inference_log and "swapped model" not in inference_log


def test_ctrl_c_stops_every_child_cleanly(ros_domain, tmp_path, bag, checkpoint):
    run = RosProcess(
        dadt_command(
            "bringup",
            "--bag",
            str(bag),
            "--rate",
            "0.05",
            "--no-adapt",
            "--checkpoint",
            str(checkpoint),
            "--work-dir",
            str(tmp_path / "work"),
        )
    )
    try:
        run.wait_for_line(r"replaying .* at rate 0.05", 90)  # printed once the replay runs
        run.proc.send_signal(signal.SIGINT)
        code = run.wait(60)
    finally:
        run.kill()
    output = run.output()
    assert code == 0, output
    assert "bringup summary (interrupted)" in output
    assert "exits: replay 0, inference 0" in output
