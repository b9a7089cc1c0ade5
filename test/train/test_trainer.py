import csv

import numpy as np
import pytest
import torch

from dadt_ros.models import build_detector, load_checkpoint
from dadt_ros.train import DetectionDataset, DetectionLoss, TrainConfig, Trainer
from dadt_ros.train.synthetic import TINY_POINT_RANGE, synthetic_frames, tiny_model_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")


FRAME_OPTIONS = {"x_range": (3, 23), "y_range": (-10, 10), "ground_points": 3000}


def _trainer(out_dir, frames, *, epochs, seed=0, init_seed=0, loss=None, lr=1e-2, **config):
    torch.manual_seed(init_seed)
    model_config = tiny_model_config("pillars")
    model = build_detector(model_config)
    dataset = DetectionDataset(frames, TINY_POINT_RANGE, augment=None, seed=seed)
    train_config = TrainConfig(epochs=epochs, batch_size=2, lr=lr, seed=seed, **config)
    return Trainer(
        model,
        dataset,
        train_config,
        out_dir,
        full_config={"model": model_config, "train": {"epochs": epochs}},
        sensor="synthetic",
        loss=loss,
        progress=False,
    )


@pytest.fixture(scope="module")
def frames():
    return synthetic_frames(4, seed=11, **FRAME_OPTIONS)


def test_loss_decreases_and_outputs_are_written(tmp_path, frames):
    trainer = _trainer(tmp_path, frames, epochs=4, keep_checkpoints=2)
    history = trainer.fit()
    assert len(history) == 4 and history[-1]["loss"] < 0.7 * history[0]["loss"]
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "epoch_003.pt",
        "epoch_004.pt",
    ]
    _model, meta = load_checkpoint(tmp_path / "model_last.pt")
    assert meta.extra["epoch"] == 4 and meta.sensor == "synthetic"
    assert meta.data_summary["num_frames"] == 4
    with (tmp_path / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["kind"] for r in rows].count("step") == 8 and [r["kind"] for r in rows].count(
        "epoch"
    ) == 4
    assert {"loss", "heatmap", "offset", "lr", "grad_norm"} <= set(rows[0])
    lrs = [float(r["lr"]) for r in rows if r["kind"] == "step"]
    assert max(lrs) > lrs[0] and lrs[-1] < max(lrs)  # one-cycle: up, then down


def test_resume_continues_exactly(tmp_path, frames):
    straight = _trainer(tmp_path / "a", frames, epochs=2)
    straight.fit()
    first = _trainer(tmp_path / "b", frames, epochs=2)
    first.config.epochs = 1  # stop after one epoch, as if interrupted
    first.fit()
    first.config.epochs = 2
    first.save_state(tmp_path / "b" / "train_state.pt")
    resumed = _trainer(
        tmp_path / "b", frames, epochs=2, init_seed=5
    )  # resume must override the init
    assert resumed.resume()
    assert resumed.epoch == 1 and resumed.step == 2
    resumed.fit()
    for (key, a), b in zip(
        straight.model.state_dict().items(), resumed.model.state_dict().values(), strict=True
    ):
        torch.testing.assert_close(a, b, msg=key)
    with pytest.raises(ValueError, match="LR schedule would not match"):
        _trainer(tmp_path / "b", frames, epochs=3).resume()


def test_overfitting_two_frames_finds_the_objects(tmp_path):
    frames = synthetic_frames(2, seed=1, **FRAME_OPTIONS)
    trainer = _trainer(tmp_path, frames, epochs=60, keep_checkpoints=1)
    trainer.fit()
    detections = trainer.model.predict([f.points for f in frames], score_threshold=0.3)
    for frame, found in zip(frames, detections, strict=True):
        # distance from every ground-truth box to every detection of the same class
        distance = np.hypot(
            *(frame.boxes[:, None, :2] - found.boxes[None, :, :2]).transpose(2, 0, 1)
        )
        distance[frame.names[:, None] != found.names[None, :]] = np.inf
        assert (distance.min(axis=1) < 0.5).all(), (frame.boxes, found)  # every object found
        assert (distance.min(axis=0) < 0.5).all(), (frame.boxes, found)  # nothing else
        assert len(found) == len(frame.boxes)


class _ExtraTermLoss(DetectionLoss):
    """What DADT does: the detection loss plus a term on the student's BEV map F."""

    def from_outputs(self, model, batch, out):
        loss, logs = super().from_outputs(model, batch, out)
        extra = 1e-3 * out["bev"].float().pow(2).mean()
        return loss + extra, {
            **logs,
            "loss": float((loss + extra).detach()),
            "bev_l2": float(extra.detach()),
        }


def test_custom_loss_strategy_is_used_and_logged(tmp_path, frames):
    trainer = _trainer(tmp_path, frames[:2], epochs=1, loss=_ExtraTermLoss())
    history = trainer.fit()
    assert history[0]["bev_l2"] > 0
    assert "bev_l2" in (tmp_path / "log.csv").read_text().splitlines()[0]


def test_bad_training_setups_are_clear_errors(tmp_path, frames):
    with pytest.raises(ValueError, match=r"unknown train options \['learning_rate'\]"):
        TrainConfig.from_dict({"learning_rate": 1.0})
    with pytest.raises(ValueError, match="must be positive"):
        TrainConfig.from_dict({"epochs": 0})
    with pytest.raises(ValueError, match="training set is empty"):
        _trainer(tmp_path, [], epochs=1)
    assert TrainConfig.from_dict({"epochs": 3}, epochs=5, lr=None).epochs == 5
