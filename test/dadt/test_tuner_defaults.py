"""The tuner's user-facing defaults (issue 12): the kept head, the last checkpoint of a tiny
validation part, early stopping and the wall-time budget, real KITTI inside the camera view."""

import shutil

import numpy as np
import pytest
import torch

from dadt_ros.dadt import tuner
from dadt_ros.dadt.student import per_class_keys, student_model
from dadt_ros.dadt.tuner import (
    FinetuneConfig,
    finetune,
    in_camera_view,
    keeps_last,
    uses_camera_view,
)
from dadt_ros.data.kitti import KittiDataset, is_real_kitti
from dadt_ros.models.checkpoint import load_checkpoint
from dadt_ros.sim import simulate
from dadt_ros.sim.kitti_writer import write_kitti
from dadt_ros.train.synthetic import save_tiny_checkpoint


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    torch.manual_seed(0)
    return load_checkpoint(save_tiny_checkpoint(tmp_path_factory.mktemp("pre") / "pre.pt"))


@pytest.fixture(scope="module")
def frames():
    return list(simulate("hdl32", 6, seed=2, frames_per_scene=3))


def _heatmap_rows(model):
    (key,) = [k for k in per_class_keys(model.dense_head) if k.endswith("weight")]
    return model.dense_head.state_dict()[key]


def test_head_keep_starts_from_the_pretrained_head_and_new_from_a_fresh_one(pretrained):
    model, _ = pretrained
    kept, fresh = student_model(model, FinetuneConfig())  # keep is the default
    assert fresh == [] and kept is not model
    for key, value in model.dense_head.state_dict().items():
        assert torch.equal(kept.dense_head.state_dict()[key], value)
    new, fresh = student_model(model, FinetuneConfig(head="new", seed=4))
    assert fresh == list(model.class_names)
    assert not torch.equal(_heatmap_rows(new), _heatmap_rows(model))
    for key, value in model.backbone.state_dict().items():
        assert torch.equal(new.backbone.state_dict()[key], value)


def test_head_keep_carries_the_rows_of_known_classes_and_starts_new_ones_fresh(pretrained):
    model, _ = pretrained
    config = FinetuneConfig(classes="Cyclist,Van,Car", seed=4)
    student, fresh = student_model(model, config)
    assert student.class_names == ("Cyclist", "Van", "Car") and fresh == ["Van"]
    rows, old = _heatmap_rows(student), _heatmap_rows(model)
    names = model.class_names
    assert torch.equal(rows[0], old[names.index("Cyclist")]) and torch.equal(
        rows[2], old[names.index("Car")]
    )
    new_head, _ = student_model(
        model, FinetuneConfig(classes="Cyclist,Van,Car", head="new", seed=4)
    )
    assert torch.equal(rows[1], _heatmap_rows(new_head)[1])  # Van: as a new head starts it
    assert not torch.equal(rows[0], _heatmap_rows(new_head)[0])
    shared = "shared.0.weight"
    assert torch.equal(
        student.dense_head.state_dict()[shared], model.dense_head.state_dict()[shared]
    )


def _scripted_scores(monkeypatch, scores):
    """``scores`` for the validations in order, after the starting model's (scored first, 0)."""
    left = iter([0.0, *scores])
    monkeypatch.setattr(tuner, "validation_score", lambda model, frames, metric: next(left))


def _small(**options):
    # of 4 frames 1 validates: 3 train, one step an epoch, one validation per epoch
    return FinetuneConfig(
        **{"method": "vanilla", "batch_size": 3, "steps": 3, "validations": 3, **options}
    )


@pytest.mark.parametrize(("rule", "kept_at"), [("auto", 2), ("best", 0)])
def test_a_tiny_validation_part_keeps_the_last_checkpoint(
    pretrained, frames, tmp_path, monkeypatch, rule, kept_at
):
    _scripted_scores(monkeypatch, [30.0, 10.0, 20.0])
    result = finetune(
        pretrained, frames[:4], _small(checkpoint_rule=rule), tmp_path, progress=False
    )
    steps = [h["step"] for h in result.history]
    assert len(steps) == 3 and result.kept == ("best" if rule == "best" else "last")
    assert result.best_step == steps[kept_at] and result.val_score == [30.0, 10.0, 20.0][kept_at]
    assert load_checkpoint(result.checkpoint)[1].extra["finetune_step"] == steps[kept_at]


def test_the_auto_rule_keeps_the_last_checkpoint_below_five_validation_frames():
    assert [keeps_last(FinetuneConfig(), n) for n in (1, 4, 5, 30)] == [True, True, False, False]
    assert keeps_last(FinetuneConfig(checkpoint_rule="last"), 30)
    assert not keeps_last(FinetuneConfig(checkpoint_rule="best"), 1)


def test_patience_stops_after_validations_without_a_better_score(
    pretrained, frames, tmp_path, monkeypatch
):
    _scripted_scores(monkeypatch, [10.0, 20.0, 15.0, 25.0])
    config = _small(patience=1, steps=4, validations=4, checkpoint_rule="best")
    result = finetune(pretrained, frames[:4], config, tmp_path, progress=False)
    assert result.stopped == "patience" and [h["val_score"] for h in result.history] == [
        10.0,
        20.0,
        15.0,
    ]
    assert result.best_step == result.history[1]["step"]


def test_the_time_budget_stops_the_run_and_still_validates_what_it_trained(
    pretrained, frames, tmp_path
):
    config = _small(time_budget_s=1e-6, steps=1000)
    result = finetune(pretrained, frames[:4], config, tmp_path, progress=False)
    assert result.stopped == "time_budget" and [h["step"] for h in result.history] == [1]
    assert result.checkpoint.is_file() and result.best_step == 1


def test_real_kitti_frames_train_inside_the_camera_view_by_default(frames, tmp_path):
    write_kitti(frames[:2], tmp_path / "sim")
    shutil.copytree(tmp_path / "sim", tmp_path / "real")
    shutil.rmtree(tmp_path / "real" / "training" / "sim_meta")  # what tells real KITTI apart
    simulated, real = list(KittiDataset(tmp_path / "sim")), list(KittiDataset(tmp_path / "real"))
    assert not any(map(is_real_kitti, simulated)) and all(map(is_real_kitti, real))
    auto = FinetuneConfig()
    assert uses_camera_view(auto, real) and not uses_camera_view(auto, simulated)
    assert not uses_camera_view(auto, frames)  # straight from the simulator: no calibration
    assert not uses_camera_view(FinetuneConfig(camera_view="off"), real)
    assert uses_camera_view(FinetuneConfig(camera_view="on"), simulated)
    cropped = in_camera_view(real)
    cropped_by_reader = list(KittiDataset(tmp_path / "real", fov_only=True))
    for mine, theirs, whole in zip(cropped, cropped_by_reader, real, strict=True):
        np.testing.assert_array_equal(mine.points, theirs.points)
        assert 0 < len(mine.points) < len(whole.points) and len(mine.boxes) == len(whole.boxes)
    with pytest.raises(ValueError, match="needs KITTI calibration"):
        in_camera_view(frames[:1])
