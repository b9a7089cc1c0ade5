"""Scores before and after adaptation on named held-out frames: the same score as the gate's
validation, one per model, and a clear error when no held-out frame has labels."""

from __future__ import annotations

import numpy as np
import pytest

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.eval.before_after import HeldOut, held_out_scores
from dadt_ros.sim import simulate
from dadt_ros.train.synthetic import save_tiny_checkpoint


def unlabelled(frame: LabelledFrame) -> LabelledFrame:
    return frame.select(np.zeros(len(frame.boxes), dtype=bool))


def test_held_out_frames_are_named_and_scored_per_model(tmp_path):
    pytest.importorskip("torch")
    from dadt_ros.dadt.tuner import validation_score
    from dadt_ros.models.checkpoint import load_checkpoint

    frames = list(simulate("hdl64", 3, seed=4))
    frames[1] = unlabelled(frames[1])
    held_out = HeldOut(frames, "frames for the test")
    assert held_out.names == [f.frame_id for f in frames]
    assert held_out.labelled().names == [frames[0].frame_id, frames[2].frame_id]
    before = save_tiny_checkpoint(tmp_path / "a.pt", 3, version="a")
    after = save_tiny_checkpoint(tmp_path / "b.pt", 4, version="b")
    scores = held_out_scores([("before", "a", before), ("after", "b", after)], held_out, "kitti")
    assert [(s.label, s.version, s.checkpoint) for s in scores] == [
        ("before", "a", before),
        ("after", "b", after),
    ]
    model, _ = load_checkpoint(before)
    assert scores[0].score == validation_score(model, held_out.labelled().frames, "kitti")


def test_no_labelled_held_out_frame_is_a_clear_error(tmp_path):
    frames = [unlabelled(f) for f in simulate("hdl64", 1, seed=4)]
    with pytest.raises(ValueError, match="no labelled held-out frames of the bag"):
        held_out_scores([], HeldOut(frames, "held-out frames of the bag"), "kitti")
