"""Serving follows the device: a detector moves to it before its plan is made, and on a GPU the
plan is PyTorch (the ONNX Runtime installed is its CPU build). Runs on any machine; the real GPU
run is test/compute/test_cuda.py."""

from __future__ import annotations

import pytest
import torch

from dadt_ros.compute.device import DeviceChoice, set_current_device
from dadt_ros.models import build_detector, serving
from dadt_ros.train.synthetic import tiny_model_config


@pytest.fixture
def detector():
    torch.manual_seed(0)
    return build_detector(tiny_model_config("pillars")).eval()


def test_a_cpu_plan_says_where_it_runs(detector, tmp_path):
    plan = serving.prepare_for_inference(detector, "torch", threads=1, device="cpu")
    assert plan.device == "cpu" and detector.device == torch.device("cpu")
    assert plan.summary().startswith("torch fp32") and "1 threads" in plan.summary()
    # plans cached before the device field existed still read back
    old = {k: v for k, v in plan.as_dict().items() if k != "device"}
    assert serving.ServingPlan(**old).device == "cpu"


def test_the_process_device_is_the_default(detector, monkeypatch):
    moved = []
    monkeypatch.setattr(type(detector), "to", lambda self, target: moved.append(target) or self)
    set_current_device(DeviceChoice("cuda:0", "auto", "stand-in GPU"))
    # the stand-in .to() leaves the weights on the CPU, so the CPU plan follows
    serving.prepare_for_inference(detector, "torch", threads=1)
    assert moved == [torch.device("cuda:0")]
    moved.clear()
    serving.prepare_for_inference(detector, "torch", threads=1, device="cpu")
    assert moved == []  # already there: nothing moves, no engine is dropped


def test_a_gpu_plan_is_pytorch_and_refuses_onnxruntime(detector):
    for backend, why in (("auto", "auto"), ("torch", "requested")):
        plan = serving._decide_cuda(detector, backend, threads=2)
        assert plan.backend == "torch" and plan.reason.startswith(why)
        assert "ONNX Runtime here is CPU only" in plan.reason and plan.timings_ms == {}
    with pytest.raises(ValueError, match="onnxruntime runs on the CPU only"):
        serving._decide_cuda(detector, "onnxruntime", threads=2)
    on_gpu = serving.ServingPlan("torch", "bf16", False, 2, "auto", device="cuda:0")
    assert on_gpu.summary() == "torch bf16, NCHW on cuda:0: auto"
