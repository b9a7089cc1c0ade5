"""Serving engines: the ONNX Runtime dense layers give the same maps and boxes as PyTorch, the
choice is measured once and cached, and an engine never outlives the weights it was built from."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch

from dadt_ros.compute.onnx_dense import onnxruntime_available
from dadt_ros.compute.precision import PrecisionChoice
from dadt_ros.models import build_detector, points_to_batch, serving
from dadt_ros.train.synthetic import synthetic_frames, tiny_model_config

needs_ort = pytest.mark.skipif(not onnxruntime_available(), reason="onnxruntime not installed")


@pytest.fixture
def detector():
    torch.manual_seed(0)
    model = build_detector(tiny_model_config("pillars")).eval()
    with torch.no_grad():  # a trained-looking head: scores spread across the threshold
        model.dense_head.branches["heatmap"][-1].bias.fill_(0.0)
    # fp32 on every CPU (auto takes bf16 where the CPU has it): the engines are compared in fp32
    model.set_precision(PrecisionChoice("fp32", "fp32 for the comparison"))
    return model


@pytest.fixture
def clouds():
    return [frame.points for frame in synthetic_frames(2, seed=3)]


@needs_ort
def test_onnxruntime_gives_the_same_maps_and_boxes(detector, clouds, tmp_path):
    reference = detector.predict(clouds)
    with torch.no_grad():
        canvas = detector.bev_canvas(points_to_batch(clouds))
        maps = detector.head(detector.backbone.bev_encoder(canvas))
    plan = serving.prepare_for_inference(detector, "onnxruntime", threads=1, cache=tmp_path / "c")
    assert plan.backend == "onnxruntime" and detector.dense_engine is not None
    served = detector.dense_engine(canvas)
    for name, value in maps.items():
        torch.testing.assert_close(served[name], value, atol=1e-4, rtol=1e-4)
    for ours, theirs in zip(detector.predict(clouds), reference, strict=True):
        assert len(ours) == len(theirs)
        np.testing.assert_allclose(ours.boxes, theirs.boxes, atol=1e-4)
        np.testing.assert_allclose(ours.scores, theirs.scores, atol=1e-5)


@needs_ort
def test_the_engine_is_dropped_when_the_weights_can_change(detector, tmp_path):
    serving.prepare_for_inference(detector, "onnxruntime", threads=1, cache=tmp_path / "c")
    assert copy.deepcopy(detector).dense_engine is None  # a copy (teacher, EMA) never shares it
    detector.train()
    assert detector.dense_engine is None
    serving.prepare_for_inference(detector, "onnxruntime", threads=1, cache=tmp_path / "c")
    detector.load_state_dict(detector.state_dict())
    assert detector.dense_engine is None
    serving.prepare_for_inference(detector, "onnxruntime", threads=1, cache=tmp_path / "c")
    detector.reset_head(seed=1)
    assert detector.dense_engine is None


def test_torch_backend_attaches_no_engine(detector, clouds, tmp_path):
    plan = serving.prepare_for_inference(detector, "torch", threads=1, cache=tmp_path / "c")
    assert plan.backend == "torch" and detector.dense_engine is None
    assert len(detector.predict(clouds)) == 2
    with pytest.raises(ValueError, match="backend must be one of"):
        serving.prepare_for_inference(detector, "tensorrt")


def test_auto_measures_once_then_reads_the_cache(detector, tmp_path, monkeypatch):
    cache = tmp_path / "plans.json"
    measured = []

    def fake_measure(model, threads, rounds=5):
        measured.append(threads)
        return {"torch-channels-last": 3.0, "torch-nchw": 2.0, "onnxruntime": 5.0}

    monkeypatch.setattr(serving, "measure_candidates", fake_measure)
    plan = serving.prepare_for_inference(detector, "auto", threads=1, cache=cache)
    assert (plan.backend, plan.channels_last) == ("torch", False)
    assert "torch-nchw 2 ms" in plan.reason and not detector.channels_last
    again = serving.prepare_for_inference(detector, "auto", threads=1, cache=cache)
    assert again == plan and measured == [1]
    serving.prepare_for_inference(detector, "auto", threads=2, cache=cache)  # another key
    assert measured == [1, 2]
    assert len(json.loads(cache.read_text())) == 2


def test_a_damaged_cache_is_measured_again(detector, tmp_path, monkeypatch):
    cache = tmp_path / "plans.json"
    cache.write_text("{not json")
    monkeypatch.setattr(serving, "measure_candidates", lambda *a, **k: {"torch-channels-last": 1.0})
    plan = serving.prepare_for_inference(detector, "auto", threads=1, cache=cache)
    assert plan.backend == "torch" and plan.channels_last
    assert json.loads(cache.read_text())  # rewritten whole


@needs_ort
def test_measured_candidates_cover_every_engine(detector):
    timings = serving.measure_candidates(detector, threads=1, rounds=1)
    assert set(timings) == {"torch-channels-last", "torch-nchw", "onnxruntime"}
    assert all(ms > 0 for ms in timings.values())
