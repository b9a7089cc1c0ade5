"""The frozen teacher: ONNX Runtime's BEV encoder gives the features PyTorch's does, and the
teacher never leaves eval mode or trains."""

from __future__ import annotations

import copy

import pytest
import torch

from dadt_ros.compute.onnx_dense import onnxruntime_available
from dadt_ros.dadt.teacher import frozen_teacher, teacher_engine_wanted
from dadt_ros.models import build_detector, points_to_batch
from dadt_ros.train.synthetic import synthetic_frames, tiny_model_config


@pytest.fixture
def model():
    torch.manual_seed(0)
    return build_detector(tiny_model_config("second"))


@pytest.fixture
def batch():
    return points_to_batch([f.points for f in synthetic_frames(2, seed=1)])


@pytest.mark.skipif(not onnxruntime_available(), reason="onnxruntime not installed")
def test_onnxruntime_teacher_matches_the_pytorch_one(model, batch):
    fast = frozen_teacher(model, backend="onnxruntime")
    plain = frozen_teacher(model, backend="torch")
    assert fast.engine is not None and plain.engine is None
    with torch.no_grad():
        # One canvas for both: spconv's CPU kernels are not bitwise repeatable with >1 thread.
        canvas = plain.backbone.encoder_3d(batch)
        ours = fast.engine(canvas)["features"]
        theirs = plain.backbone.bev_encoder(canvas)
        assert fast(batch).shape == theirs.shape
    torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-4)
    assert copy.deepcopy(fast).engine is None  # copies fall back to PyTorch


def test_teacher_is_frozen_and_stays_in_eval_mode(model, batch):
    teacher = frozen_teacher(model, backend="torch")
    teacher.train()
    assert not teacher.training and not teacher.backbone.training
    assert not any(p.requires_grad for p in teacher.parameters())
    before = {k: v.clone() for k, v in teacher.state_dict().items()}
    with torch.no_grad():
        model.backbone.bev_encoder.blocks[0][0].weight.add_(1.0)  # the student moves
        teacher(batch)
    for key, value in teacher.state_dict().items():
        torch.testing.assert_close(value, before[key])


def test_auto_uses_onnxruntime_only_for_fp32_on_cpu(model, monkeypatch):
    monkeypatch.setattr("dadt_ros.dadt.teacher.onnxruntime_available", lambda: True)
    assert teacher_engine_wanted(model, "auto") is (not model.bf16)
    assert teacher_engine_wanted(model, "torch") is False
    assert teacher_engine_wanted(model, "onnxruntime") is True
    monkeypatch.setattr("dadt_ros.dadt.teacher.onnxruntime_available", lambda: False)
    assert teacher_engine_wanted(model, "onnxruntime") is False
