"""The run manager without ROS: whole runs in a worker process with the stand-in tuners of
``test/runtime/fake_tuners.py``, and the tuner and scorer it names by string."""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import time
from pathlib import Path

import pytest
import torch
from adaptation_frames import filled_buffer

from dadt_ros.models import build_detector, load_checkpoint, save_checkpoint
from dadt_ros.runtime.adaptation.config import AdaptationConfig, AdaptationError
from dadt_ros.runtime.adaptation.files import STATE_FILE
from dadt_ros.runtime.adaptation.held_out import AdaptationBuffer
from dadt_ros.runtime.adaptation.manager import SCORER, TUNER, AdaptationManager, RunOutcome
from dadt_ros.train.synthetic import tiny_model_config

FAKE_TUNERS = str(Path(__file__).resolve().parents[1])  # fake_tuners.py
WAIT_S = 60.0


@pytest.fixture(scope="module")
def base_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    config = tiny_model_config()
    path = tmp_path_factory.mktemp("base") / "base.pt"
    save_checkpoint(
        path, build_detector(config), config={"model": config}, sensor="synthetic", data_summary={}
    )
    return path


def manager(buffer, base, tuner: str, **overrides) -> tuple[AdaptationManager, list[RunOutcome]]:
    finished: list[RunOutcome] = []
    config = AdaptationConfig(**{"steps": 4, "worker_nice": 0, **overrides})
    adapt = AdaptationManager(
        buffer,
        base,
        config,
        tuner=f"fake_tuners:{tuner}",
        scorer="fake_tuners:base_score",
        python_path=[FAKE_TUNERS],
        on_finished=finished.append,
        poll_s=0.05,
    )
    return adapt, finished


def run_once(adapt: AdaptationManager, finished: list[RunOutcome]) -> RunOutcome:
    count = len(finished)
    adapt.start("test")
    assert adapt.wait(WAIT_S), "the run did not end"
    assert len(finished) == count + 1
    return finished[-1]


def test_the_default_tuner_and_scorer_name_real_functions():
    """The worker imports them by name; the names must resolve to what the docstring says."""
    from dadt_ros.dadt.tuner import finetune
    from dadt_ros.runtime.adaptation_worker import checkpoint_score

    resolved = []
    for name in (TUNER, SCORER):
        module, _, attribute = name.partition(":")
        resolved.append(getattr(importlib.import_module(module), attribute))
    assert resolved == [finetune, checkpoint_score]


def test_accepted_run_is_published_and_becomes_the_parent_of_the_next(tmp_path, base_checkpoint):
    buffer = filled_buffer(tmp_path / "buffer", 6)
    adapt, finished = manager(buffer, base_checkpoint, "better")
    assert adapt.due(every_n=6) and not adapt.due(every_n=7)
    first = run_once(adapt, finished)
    assert first.status == "accepted", first.reason
    assert (first.val_ap, first.base_ap) == (60.0, 50.0)
    assert (first.train_frames, first.val_frames) == (5, 1)
    published = Path(first.checkpoint)
    assert hashlib.sha256(published.read_bytes()).hexdigest() == first.sha256
    _, meta = load_checkpoint(published)
    assert meta.extra["version"] == "adapt-0001"
    assert meta.extra["parent_version"] == first.parent_version
    assert first.parent_version.startswith("base.pt#")
    assert adapt.frames_since_last_run() == 0 and not adapt.due(every_n=1)

    # A restarted manager (same directory) carries on from the published model; a worse run
    # is then rejected, and the published model stays.
    restarted, finished = manager(
        AdaptationBuffer(tmp_path / "buffer"), base_checkpoint, "worse", tolerance_ap=5.0
    )
    assert restarted.current() == (published, "adapt-0001")
    second = run_once(restarted, finished)
    assert second.status == "rejected" and "worse by more than 5" in second.reason
    assert second.parent_version == "adapt-0001" and second.checkpoint == ""
    assert restarted.current() == (published, "adapt-0001")
    status = restarted.status()
    assert status["runs"]["accepted"] == 1 and status["runs"]["rejected"] == 1
    assert status["state"] == "idle" and status["model_version"] == "adapt-0001"
    assert not list((tmp_path / "buffer" / "adaptation" / "runs").iterdir())


def test_the_base_score_the_tuner_measured_is_the_gates(tmp_path, base_checkpoint):
    """One score of the base per run: the tuner's own, on the frames the checkpoints were
    validated on (the injected scorer would say 50)."""
    adapt, finished = manager(filled_buffer(tmp_path, 6), base_checkpoint, "scores_its_start")
    outcome = run_once(adapt, finished)
    assert outcome.status == "accepted", outcome.reason
    assert (outcome.val_ap, outcome.base_ap) == (60.0, 45.0)


def test_non_finite_loss_is_a_diverged_run(tmp_path, base_checkpoint):
    adapt, finished = manager(filled_buffer(tmp_path, 6), base_checkpoint, "non_finite")
    outcome = run_once(adapt, finished)
    assert outcome.status == "diverged" and "non-finite loss" in outcome.reason
    assert adapt.current() == (base_checkpoint, None)
    assert not list((tmp_path / "adaptation" / "published").iterdir())


def test_exploding_gradients_stop_the_worker(tmp_path, base_checkpoint):
    adapt, finished = manager(filled_buffer(tmp_path, 6), base_checkpoint, "exploding")
    outcome = run_once(adapt, finished)
    assert outcome.status == "diverged", outcome.reason
    assert "grad_norm 3e+09 at step 1 exceeds max_grad_norm 1e+06" in outcome.reason
    assert outcome.seconds < 60  # stopped, not waited out (the fake sleeps 120 s)
    assert adapt.current() == (base_checkpoint, None)


def test_busy_too_few_frames_and_interrupted_runs(tmp_path, base_checkpoint):
    with pytest.raises(AdaptationError, match="3 frame\\(s\\) buffered, a run needs min_frames=5"):
        manager(filled_buffer(tmp_path / "few", 3), base_checkpoint, "slow")[0].start()
    adapt, finished = manager(filled_buffer(tmp_path / "buffer", 6), base_checkpoint, "slow")
    adapt.start("test")
    with pytest.raises(AdaptationError, match="adapt-0001 is still going"):
        adapt.start("again")
    adapt.close()
    assert finished and finished[-1].status == "interrupted"
    # The frames that started it count again, and the interruption is on record.
    assert adapt.frames_since_last_run() == 6
    state = json.loads((tmp_path / "buffer" / "adaptation" / STATE_FILE).read_text())
    assert state["running"] is None and state["counts"]["interrupted"] == 1
    assert state["next_run"] == 2


def test_a_run_found_running_at_start_up_counts_as_interrupted(tmp_path, base_checkpoint):
    buffer = filled_buffer(tmp_path, 6)
    state_dir = tmp_path / "adaptation"
    manager(buffer, base_checkpoint, "better")  # writes a fresh state
    state = json.loads((state_dir / STATE_FILE).read_text())
    state.update(running={"run": 1, "version": "adapt-0001"}, next_run=2, frames_at_last_run=6)
    (state_dir / STATE_FILE).write_text(json.dumps(state))
    (state_dir / "runs" / "adapt-0001").mkdir()
    adapt, _ = manager(buffer, base_checkpoint, "better")
    assert "adapt-0001 was interrupted" in " ".join(adapt.notes)
    assert adapt.status()["runs"]["interrupted"] == 1
    assert adapt.frames_since_last_run() == 6 and adapt.due(every_n=6)
    assert not (state_dir / "runs" / "adapt-0001").exists()


def test_worker_limits_its_threads_and_priority(tmp_path, base_checkpoint):
    """The job the worker gets carries the limits (checked on the file the manager writes)."""
    adapt, _finished = manager(
        filled_buffer(tmp_path, 6), base_checkpoint, "slow", worker_threads=1, worker_nice=7
    )
    adapt.start("test")
    job = json.loads((tmp_path / "adaptation" / "runs" / "adapt-0001" / "job.json").read_text())
    try:
        assert (job["threads"], job["nice"]) == (1, 7)
        pid = _wait_for(lambda: adapt.status()["pid"])
        environ = Path(f"/proc/{pid}/environ").read_bytes().decode().split("\0")
        assert "OMP_NUM_THREADS=1" in environ
        expected = min(19, os.getpriority(os.PRIO_PROCESS, 0) + 7)
        assert _wait_for(lambda: os.getpriority(os.PRIO_PROCESS, pid) == expected)
    finally:
        adapt.close()


def _wait_for(predicate, timeout: float = 20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"still false after {timeout} s")
