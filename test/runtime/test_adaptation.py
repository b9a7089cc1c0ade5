"""The adaptation manager without ROS: the validation gate, held-out frames, the buffer snapshot,
and whole runs in a worker process with the stand-in tuners of ``fake_tuners.py``."""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.models import build_detector, load_checkpoint, save_checkpoint
from dadt_ros.runtime.adaptation import (
    STATE_FILE,
    AdaptationBuffer,
    AdaptationConfig,
    AdaptationError,
    AdaptationManager,
    RunOutcome,
    is_held_out,
    label_problem,
    read_frames,
    read_training_log,
    validation_gate,
    with_ring_column,
)
from dadt_ros.train.synthetic import synthetic_frames, tiny_model_config

HERE = str(Path(__file__).resolve().parent)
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


def labelled(count: int, start: int = 0) -> list[LabelledFrame]:
    frames = synthetic_frames(
        count, seed=start, ground_points=300, x_range=(3, 23), y_range=(-9, 9)
    )
    for index, frame in enumerate(frames):
        frame.stamp_ns = (start + index + 1) * 100_000_000
        frame.ring = np.arange(len(frame.points)) % 32
    return frames


def filled_buffer(directory: Path, count: int, capacity: int = 100) -> AdaptationBuffer:
    buffer = AdaptationBuffer(directory, capacity)
    for frame in labelled(count):
        buffer.add(with_ring_column(frame))
    return buffer


def manager(buffer, base, tuner: str, **overrides) -> tuple[AdaptationManager, list[RunOutcome]]:
    finished: list[RunOutcome] = []
    config = AdaptationConfig(**{"steps": 4, "worker_nice": 0, **overrides})
    adapt = AdaptationManager(
        buffer,
        base,
        config,
        tuner=f"fake_tuners:{tuner}",
        scorer="fake_tuners:base_score",
        python_path=[HERE],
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


# ------------------------------------------------------------------------ pure pieces


def test_gate_accepts_within_tolerance_and_rejects_worse_or_unvalidated():
    assert validation_gate(55.0, 50.0, 1.0, 10).accepted
    assert validation_gate(49.5, 50.0, 1.0, 10).accepted  # within the tolerance
    worse = validation_gate(48.0, 50.0, 1.0, 10)
    assert not worse.accepted and "worse by more than 1" in worse.reason
    assert not validation_gate(float("nan"), 0.0, 1.0, 10).accepted
    empty = validation_gate(90.0, 0.0, 1.0, 0)
    assert not empty.accepted and "no labelled objects" in empty.reason


def test_held_out_frames_are_spread_evenly_and_never_change():
    fraction = 0.2
    held = np.array([is_held_out(seq, fraction) for seq in range(2000)])
    assert abs(held.mean() - fraction) < 0.005
    for window in (10, 20, 50):  # any stretch of frames holds about its share, +-2
        counts = np.convolve(held, np.ones(window), mode="valid")
        assert np.abs(counts - fraction * window).max() <= 2
    assert [is_held_out(seq, fraction) for seq in range(50)] == list(held[:50])


def test_config_refuses_bad_values_with_one_clear_error():
    with pytest.raises(AdaptationError, match="method 'sgd'"):
        AdaptationConfig(method="sgd")
    with pytest.raises(AdaptationError, match="val_fraction"):
        AdaptationConfig(val_fraction=1.0)
    with pytest.raises(AdaptationError, match="min_frames"):
        AdaptationConfig(min_frames=1)
    with pytest.raises(AdaptationError, match="plbg_select 'random'"):
        AdaptationConfig(plbg_select="random")
    assert AdaptationConfig(plbg_select="even").finetune_options()["plbg_select"] == "even"
    with pytest.raises(AdaptationError, match="teacher_height 'up'"):
        AdaptationConfig(teacher_height="up")
    with pytest.raises(AdaptationError, match="target_mount_height"):
        AdaptationConfig(target_mount_height=-1.0)
    options = AdaptationConfig(teacher_height="align").finetune_options()
    assert options["teacher_height"] == "align" and options["target_mount_height"] is None
    assert (
        AdaptationConfig(target_mount_height=2.1).finetune_options()["target_mount_height"] == 2.1
    )


def test_finetune_options_are_accepted_by_the_tuner():
    from dadt_ros.dadt.tuner import FinetuneConfig

    FinetuneConfig(**AdaptationConfig(teacher_height="align").finetune_options())  # accepted


@pytest.mark.parametrize(
    ("box", "name", "frame", "problem"),
    [
        ([1, 2, 0, 4, 2, 1.5, 0], "Car", "lidar", None),
        ([np.nan, 2, 0, 4, 2, 1.5, 0], "Car", "lidar", "non_finite_box"),
        ([1, 2, 0, 4, -2, 1.5, 0], "Car", "lidar", "non_positive_size"),
        ([1, 2, 0, 0, 0, 0, 0], "DontCare", "lidar", None),  # KITTI's 2D-only regions
        ([1, 2, 0, 0, 0, 0, 0], "Van", "lidar", "non_positive_size"),
        ([1, 2, 0, 4, 2, 1.5, 0], " ", "lidar", "empty_class"),
        ([1, 2, 0, 4, 2, 1.5, 0], "Car", "", "unknown_frame"),
    ],
)
def test_label_problems_are_named(box, name, frame, problem):
    assert label_problem(np.array([box], dtype=float), [name], frame) == problem


def test_rings_survive_the_buffer(tmp_path):
    frame = labelled(1)[0]
    AdaptationBuffer(tmp_path).add(with_ring_column(frame))
    (back,) = read_frames(tmp_path)
    assert back.points.shape[1] == 4
    np.testing.assert_array_equal(back.points, frame.points)
    np.testing.assert_array_equal(back.ring, frame.ring)


def test_snapshot_splits_by_sequence_and_outlives_eviction(tmp_path):
    buffer = filled_buffer(tmp_path / "buffer", 10, capacity=10)
    n_train, n_val = buffer.snapshot(tmp_path / "snap", 0.2)
    assert (n_train, n_val) == (8, 2)
    held = [s for s, seq in zip(buffer.stamps(), range(10), strict=True) if is_held_out(seq, 0.2)]
    for frame in labelled(10, start=10):  # evicts every frame of the snapshot
        buffer.add(with_ring_column(frame))
    val = read_frames(tmp_path / "snap" / "val")
    assert [f.stamp_ns for f in val] == held
    assert len(read_frames(tmp_path / "snap" / "train")) == 8


def test_training_log_skips_a_torn_row_and_flags_bad_norms(tmp_path):
    log = tmp_path / "trainer" / "log.csv"
    log.parent.mkdir()
    log.write_text(
        "kind,epoch,step,grad_norm\nstep,1,1,2.5\nstep,1,2,nan\nepoch,1,2,9e9\nstep,1,3,"
    )
    found = read_training_log(tmp_path, 1e6)
    assert found.steps == 2 and found.max_grad_norm == 2.5
    assert found.exploded is not None and found.exploded[0] == 2


# ------------------------------------------------------------------- runs in a worker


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
    adapt, finished = manager(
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
