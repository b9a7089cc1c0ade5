"""Fault injection on the adaptation worker process: killed with SIGKILL mid-run, exiting
non-zero, or leaving a cut-short checkpoint. Each run must end "failed" with its reason, the
buffered frames must stay, nothing may be published, and the next run must start normally."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
import test_adaptation_manager
from adaptation_frames import filled_buffer
from test_adaptation_manager import WAIT_S, _wait_for, manager, run_once

base_checkpoint = test_adaptation_manager.base_checkpoint  # the fixture, shared


def _assert_nothing_published_and_recovers(adapt, finished, buffer, state_dir: Path, frames: int):
    assert len(buffer) == frames, "the failed run's frames must stay buffered"
    assert not list((state_dir / "published").iterdir()), "a failed run published a checkpoint"
    assert not list((state_dir / "runs").iterdir()), "the failed run's files were left behind"
    assert adapt.current()[1] is None and not adapt.running
    # The next run starts normally and is published.
    adapt.tuner = "fake_tuners:better"
    following = run_once(adapt, finished)
    assert following.status == "accepted", following.reason
    assert following.version == "adapt-0002"
    status = adapt.status()
    assert status["runs"]["failed"] == 1 and status["runs"]["accepted"] == 1
    assert status["model_version"] == "adapt-0002"


def test_worker_killed_mid_run_fails_the_run_and_the_next_one_runs(tmp_path, base_checkpoint):
    buffer = filled_buffer(tmp_path, 6)
    adapt, finished = manager(buffer, base_checkpoint, "slow")
    adapt.start("test")
    pid = _wait_for(lambda: adapt.status()["pid"])
    _wait_for(lambda: adapt.status()["progress"])  # training has begun (log.csv written)
    os.kill(pid, signal.SIGKILL)
    assert adapt.wait(WAIT_S), "the run did not end after its worker was killed"
    outcome = finished[-1]
    assert outcome.status == "failed"
    assert "worker killed by SIGKILL" in outcome.reason, outcome.reason
    assert outcome.checkpoint == "" and outcome.sha256 == ""
    _assert_nothing_published_and_recovers(adapt, finished, buffer, tmp_path / "adaptation", 6)


@pytest.mark.parametrize(
    ("tuner", "reason"),
    [
        ("exits_nonzero", "worker exited with code 7 and no result"),
        ("exits_nonzero_after_result", "worker exited with code 9 and no result"),
        ("truncates_checkpoint", "changed or half-written"),
    ],
)
def test_worker_exiting_badly_publishes_nothing(tmp_path, base_checkpoint, tuner, reason):
    buffer = filled_buffer(tmp_path, 6)
    adapt, finished = manager(buffer, base_checkpoint, tuner)
    outcome = run_once(adapt, finished)
    assert outcome.status == "failed" and reason in outcome.reason, outcome.reason
    _assert_nothing_published_and_recovers(adapt, finished, buffer, tmp_path / "adaptation", 6)
