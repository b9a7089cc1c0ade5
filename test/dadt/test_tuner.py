import copy
import json

import numpy as np
import pytest
import torch

from dadt_ros.dadt.tuner import (
    FinetuneConfig,
    finetune,
    source_elevations,
    split_frames,
    teacher_masks,
)
from dadt_ros.models.checkpoint import load_checkpoint, save_checkpoint
from dadt_ros.models.detector import build_detector
from dadt_ros.sim import simulate
from dadt_ros.train.dataset import DetectionDataset, collate
from dadt_ros.train.synthetic import TINY_POINT_RANGE, tiny_model_config


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    torch.manual_seed(0)
    config = {"model": tiny_model_config(), "train": {"augment": {"flip_y": True}}}
    path = tmp_path_factory.mktemp("pre") / "pre.pt"
    save_checkpoint(
        path, build_detector(config["model"]), config=config, sensor="vlp16", data_summary={}
    )
    return path


@pytest.fixture(scope="module")
def target_frames():
    # A real rotating-sensor pattern with rings, so PLBG has beams to drop.
    return list(simulate("hdl32", 6, seed=2, frames_per_scene=3))


def test_teacher_mask_rides_through_augmentation_into_the_batch(target_frames):
    config = FinetuneConfig(method="dadt", source_beams=16)
    masked, _ = teacher_masks(target_frames[:2], config)
    kept = masked[0].points[:, 4].mean()
    assert 0.35 < kept < 0.65  # 32 -> 16 beams keeps about half
    ds = DetectionDataset(masked, point_range=tuple(TINY_POINT_RANGE), augment=None)
    batch = collate([ds[0], ds[1]])
    assert batch["points"].shape[1] == 5 and batch["teacher_points"].shape[1] == 5
    assert 0 < len(batch["teacher_points"]) < len(batch["points"])
    # the teacher's points are a subset of the student's, in the same frames
    s = {tuple(r) for r in batch["points"].numpy().round(4).tolist()}
    assert all(tuple(r) in s for r in batch["teacher_points"].numpy().round(4).tolist()[:200])


def test_split_is_seeded_and_disjoint(target_frames):
    a_train, a_val = split_frames(target_frames, 0.34, seed=1)
    b_train, b_val = split_frames(target_frames, 0.34, seed=1)
    assert [f.frame_id for f in a_val] == [f.frame_id for f in b_val] and len(a_val) == 2
    assert not {f.frame_id for f in a_train} & {f.frame_id for f in a_val}
    with pytest.raises(ValueError):
        split_frames(target_frames[:1], 0.5, seed=0)


@pytest.mark.parametrize("method", ["vanilla", "dadt"])
def test_finetune_runs_keeps_teacher_frozen_and_writes_a_loadable_checkpoint(
    pretrained, target_frames, tmp_path, method
):
    model, meta = load_checkpoint(pretrained)
    before = copy.deepcopy(model.backbone.state_dict())
    config = FinetuneConfig(
        method=method, steps=3, batch_size=2, source_beams=16, validations=1, seed=3
    )
    result = finetune((model, meta), target_frames, config, tmp_path, progress=False)
    tuned, tuned_meta = load_checkpoint(result.checkpoint)
    assert tuned_meta.extra["method"] == method and result.history
    # the caller's model (and so the teacher copy) is untouched
    for key, value in model.backbone.state_dict().items():
        assert torch.equal(value, before[key])
    moved = any(
        not torch.equal(v, before[k])
        for k, v in tuned.backbone.state_dict().items()
        if v.is_floating_point()
    )
    assert moved
    log = (tmp_path / "trainer" / "log.csv").read_text()
    assert ("loss_o" in log) == (method == "dadt")
    assert np.isfinite(result.val_score)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="method"):
        FinetuneConfig(method="magic")


def test_ema_run_validates_the_average_and_moves_off_the_start(pretrained, target_frames, tmp_path):
    model, meta = load_checkpoint(pretrained)
    config = FinetuneConfig(
        method="vanilla", steps=3, batch_size=2, validations=1, ema_decay=0.999, seed=1
    )
    result = finetune((model, meta), target_frames, config, tmp_path, progress=False)
    tuned, _ = load_checkpoint(result.checkpoint)
    # With warm-up the average follows the first steps instead of staying at the start.
    start = model.backbone.state_dict()
    assert any(
        not torch.equal(v, start[k])
        for k, v in tuned.backbone.state_dict().items()
        if v.is_floating_point()
    )
    assert not list((tmp_path / "trainer").glob("checkpoints/*.pt"))  # only best.pt is written


def test_match_plbg_uses_the_source_sensors_elevations(target_frames):
    from dadt_ros.sim.profiles import PROFILES

    match = FinetuneConfig(method="dadt", plbg_select="match")
    assert source_elevations(match, "vlp16") == PROFILES["vlp16"].elevations_deg
    assert source_elevations(FinetuneConfig(method="dadt", source_sensor="pandar40"), "vlp16") == (
        PROFILES["pandar40"].elevations_deg
    )
    assert source_elevations(FinetuneConfig(method="dadt", plbg_select="even"), "vlp16") is None
    # auto (the default): match for a known profile, even beams for any other sensor
    assert (
        source_elevations(FinetuneConfig(method="dadt"), "hdl32")
        == PROFILES["hdl32"].elevations_deg
    )
    assert source_elevations(FinetuneConfig(method="dadt"), "some_lidar") is None
    with pytest.raises(ValueError, match="elevation table"):
        source_elevations(FinetuneConfig(method="dadt", plbg_select="match"), "some_lidar")
    with pytest.raises(ValueError, match="plbg_select"):
        FinetuneConfig(plbg_select="random")
    # hdl32 (1.33 deg apart) matched to a VLP-16 (2 deg apart over -15..15): beams nearest the
    # 16 source elevations, fewer points than the original, more than 16 even beams of 32 would
    # not guarantee: every kept point lies on a matched ring.
    masked, _ = teacher_masks(target_frames[:1], match, PROFILES["vlp16"].elevations_deg)
    kept = masked[0].points[:, 4] > 0
    rings = np.unique(target_frames[0].ring[kept])
    assert 10 <= len(rings) <= 16 and 0.2 < kept.mean() < 0.7


def test_teacher_height_align_shifts_only_the_teachers_cloud(pretrained, target_frames, tmp_path):
    from dadt_ros.dadt.tuner import teacher_z_shift
    from dadt_ros.sim.profiles import PROFILES

    frames = target_frames[:2]
    off = FinetuneConfig(method="dadt", teacher_height="off")
    assert teacher_z_shift(off, frames, "vlp16") == 0.0
    assert (
        teacher_z_shift(FinetuneConfig(method="vanilla", teacher_height="align"), frames, "vlp16")
        == 0.0
    )
    given = FinetuneConfig(method="dadt", teacher_height="align", target_mount_height=2.0)
    assert teacher_z_shift(given, frames, "vlp16") == pytest.approx(
        2.0 - PROFILES["vlp16"].mount_height
    )
    # estimated: the simulated HDL-32E sits 1.84 m up, the VLP-16 source 1.8 m
    estimated = teacher_z_shift(
        FinetuneConfig(method="dadt", teacher_height="align"), frames, "vlp16"
    )
    assert estimated == pytest.approx(1.84 - 1.8, abs=0.06)
    with pytest.raises(ValueError, match="mounting height"):
        teacher_z_shift(FinetuneConfig(method="dadt", teacher_height="align"), frames, "some_lidar")
    # auto: align where it can, else leave the teacher alone
    auto = FinetuneConfig(method="dadt", teacher_height="auto")
    assert teacher_z_shift(auto, frames, "vlp16") == pytest.approx(estimated)
    assert teacher_z_shift(auto, frames, "some_lidar") == 0.0
    roadless = [f.select(np.ones(len(f.boxes), dtype=bool)) for f in frames]
    for f in roadless:
        f.points = f.points[f.points[:, 2] > 0.0]  # nothing below the sensor
    assert teacher_z_shift(auto, roadless, "vlp16") == 0.0
    with pytest.raises(ValueError, match="road"):
        teacher_z_shift(FinetuneConfig(method="dadt", teacher_height="align"), roadless, "vlp16")
    with pytest.raises(ValueError, match="teacher_height"):
        FinetuneConfig(teacher_height="up")
    with pytest.raises(ValueError, match="target_mount_height"):
        FinetuneConfig(target_mount_height=-1.0)

    masked, _ = teacher_masks(frames, FinetuneConfig(method="dadt", source_beams=16))
    point_range = tuple(TINY_POINT_RANGE)
    plain = DetectionDataset(masked, point_range=point_range, augment=None)[0]
    moved = DetectionDataset(masked, point_range=point_range, augment=None, teacher_z_shift=0.3)[0]
    np.testing.assert_array_equal(moved["points"], plain["points"])  # the student's view
    lo, hi = point_range[2], point_range[5]
    still_inside = plain["teacher_points"][:, 2] + 0.3 < hi
    np.testing.assert_allclose(
        moved["teacher_points"][:, 2], plain["teacher_points"][still_inside, 2] + 0.3, atol=1e-6
    )
    assert (moved["teacher_points"][:, 2] >= lo).all()

    model, meta = load_checkpoint(pretrained)
    config = FinetuneConfig(
        method="dadt",
        teacher_height="align",
        target_mount_height=2.3,
        steps=2,
        batch_size=2,
        validations=1,
    )
    result = finetune((model, meta), target_frames, config, tmp_path, progress=False)
    assert result.teacher_z_shift == pytest.approx(0.5)
    assert json.loads((tmp_path / "result.json").read_text())["teacher_z_shift"] == pytest.approx(
        0.5
    )


# --- EMA of the weights (issue 20: the seed spread) -------------------------------------------


def test_ema_decay_warms_up_then_holds_the_given_decay():
    from dadt_ros.dadt.tuner import ema_decay_at

    assert ema_decay_at(0.99, 1) == pytest.approx(2 / 11)  # the first update: 9/11 new weights
    assert ema_decay_at(0.99, 90) == pytest.approx(91 / 100)
    assert ema_decay_at(0.99, 10_000) == 0.99  # past the warm-up the decay is the given one
    assert all(ema_decay_at(0.999, s) <= ema_decay_at(0.999, s + 1) for s in range(1, 500))


def test_update_ema_averages_floats_and_copies_integer_buffers():
    from dadt_ros.dadt.tuner import update_ema

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    average = copy.deepcopy(model)
    start = {k: v.clone() for k, v in average.state_dict().items()}
    with torch.no_grad():
        model[0].weight.add_(1.0)
        model[1].running_mean.fill_(4.0)
        model[1].num_batches_tracked.fill_(7)
    update_ema(average, model, decay=0.75)
    state = average.state_dict()
    expected = 0.75 * start["0.weight"] + 0.25 * model.state_dict()["0.weight"]
    assert torch.allclose(state["0.weight"], expected)
    assert torch.allclose(state["1.running_mean"], torch.full((2,), 0.25 * 4.0))
    assert int(state["1.num_batches_tracked"]) == 7
    # twice with decay d leaves d**2 of the start: (1 - d**2) of a constant target
    update_ema(average, model, decay=0.75)
    assert torch.allclose(
        average.state_dict()["1.running_mean"], torch.full((2,), (1 - 0.75**2) * 4.0)
    )


def test_validation_and_the_kept_checkpoint_see_the_ema_weights(
    pretrained, target_frames, tmp_path, monkeypatch
):
    from dadt_ros.dadt import tuner

    scored: list[tuple[torch.nn.Module, dict]] = []
    real_score = tuner.validation_score

    def recording(model, frames, metric):
        state = {k: v.clone() for k, v in model.state_dict().items()}
        scored.append((model, state))
        return real_score(model, frames, metric)

    monkeypatch.setattr(tuner, "validation_score", recording)
    model, meta = load_checkpoint(pretrained)
    config = FinetuneConfig(
        method="vanilla",
        steps=4,
        batch_size=2,
        validations=2,
        ema_decay=0.99,
        checkpoint_rule="last",
        seed=3,
    )
    result = finetune((model, meta), target_frames, config, tmp_path, progress=False)
    student = scored[0][0]  # the start score is the student before training
    candidates = scored[1:]
    assert len(candidates) == len(result.history) >= 1
    assert all(m is not student for m, _ in candidates)  # every validation scores the average
    assert len({id(m) for m, _ in candidates}) == 1
    kept, _ = load_checkpoint(result.checkpoint)
    last = candidates[-1][1]
    for key, tensor in kept.state_dict().items():
        assert torch.equal(tensor, last[key]), key  # the checkpoint holds the scored average
    assert any(
        not torch.equal(student.state_dict()[k], v)
        for k, v in last.items()
        if v.is_floating_point()
    )  # and the average is not the raw student's weights


def test_without_ema_validation_scores_the_student(
    pretrained, target_frames, tmp_path, monkeypatch
):
    from dadt_ros.dadt import tuner

    seen = []
    real_score = tuner.validation_score
    monkeypatch.setattr(
        tuner,
        "validation_score",
        lambda model, frames, metric: seen.append(model) or real_score(model, frames, metric),
    )
    model, meta = load_checkpoint(pretrained)
    config = FinetuneConfig(method="vanilla", steps=2, batch_size=2, validations=1, seed=3)
    finetune((model, meta), target_frames, config, tmp_path, progress=False)
    assert len(seen) >= 2 and all(m is seen[0] for m in seen)


# --- copy-paste from the finetuning frames (issue 20, section 4) -------------------------------


def test_copy_paste_replaces_the_pretraining_sampler_with_the_finetunes_own():
    from dadt_ros.dadt.tuner import copy_paste_augment

    source = {"flip_y": True, "gt_sampling": {"Car": 8, "Pedestrian": 4}}
    assert copy_paste_augment(source, 0, ("Car", "Cyclist")) == {"flip_y": True}
    assert copy_paste_augment(source, 6, ("Car", "Cyclist")) == {
        "flip_y": True,
        "gt_sampling": {"Car": 6, "Cyclist": 6},
    }
    assert source["gt_sampling"] == {"Car": 8, "Pedestrian": 4}  # the checkpoint's is untouched


def test_copy_paste_samples_objects_of_the_finetuning_frames(
    pretrained, target_frames, tmp_path, monkeypatch
):
    from dadt_ros.dadt import tuner

    made = []

    class Recording(DetectionDataset):
        def __post_init__(self):
            super().__post_init__()
            made.append(self)

    monkeypatch.setattr(tuner, "DetectionDataset", Recording)
    model, meta = load_checkpoint(pretrained)
    for copy_paste in (0, 4):
        config = FinetuneConfig(
            method="vanilla", steps=1, batch_size=2, validations=1, copy_paste=copy_paste, seed=0
        )
        finetune((model, meta), target_frames, config, tmp_path / str(copy_paste), progress=False)
    off, on = made
    assert off.sampler is None
    assert on.sampler is not None and len(on.sampler) > 0
    assert on.sampler.per_class == [4] * len(model.class_names)
    # every sampled object is a labelled box of a frame the run trains on (not a validation one)
    train_boxes = np.concatenate([f.boxes for f in on.frames])
    for pool in on.sampler.objects:
        for obj in pool:
            assert np.isclose(train_boxes, obj.box).all(axis=1).any()
