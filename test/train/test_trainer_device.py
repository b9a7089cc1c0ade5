"""The trainer's device: explicit, else a torchrun rank's, else the process's ``--device``."""

from __future__ import annotations

import torch

from dadt_ros.compute.device import DeviceChoice, set_current_device
from dadt_ros.models import build_detector
from dadt_ros.train import DetectionDataset, TrainConfig, Trainer
from dadt_ros.train.distributed import DistInfo
from dadt_ros.train.synthetic import TINY_POINT_RANGE, synthetic_frames, tiny_model_config


def trainer(tmp_path, **kwargs) -> Trainer:
    frames = synthetic_frames(2, seed=0, x_range=(3, 23), y_range=(-10, 10), ground_points=500)
    dataset = DetectionDataset(frames, TINY_POINT_RANGE, augment=None)
    model = build_detector(tiny_model_config("pillars"))
    config = TrainConfig(epochs=1, batch_size=1)
    return Trainer(model, dataset, config, tmp_path, full_config={}, progress=False, **kwargs)


def test_the_device_comes_from_the_argument_the_rank_or_the_process(tmp_path):
    # "meta" stands in for a GPU: the weights really move there, without any kernels running.
    set_current_device(DeviceChoice("meta", "cuda", "stand-in"))
    assert trainer(tmp_path).device == torch.device("meta")
    assert next(trainer(tmp_path).model.parameters()).is_meta
    assert trainer(tmp_path, dist_info=DistInfo()).device == torch.device("cpu")
    assert trainer(tmp_path, device="cpu").device == torch.device("cpu")
    set_current_device(None)
    assert trainer(tmp_path).device == torch.device("cpu")
