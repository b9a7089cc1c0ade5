"""The tuner puts teacher and student on the device its options name, and says so."""

from __future__ import annotations

import pytest
import torch

from dadt_ros.dadt.options import BY_NAME, FinetuneOptions, OptionError, node_parameters
from dadt_ros.dadt.teacher import frozen_teacher, teacher_engine_wanted
from dadt_ros.dadt.tuner import FinetuneConfig, finetune
from dadt_ros.models.checkpoint import save_checkpoint
from dadt_ros.models.detector import build_detector
from dadt_ros.sim import simulate
from dadt_ros.train.synthetic import tiny_model_config


def test_device_is_one_option_on_the_cli_and_the_node():
    option = BY_NAME["device"]
    assert option.cli == "--device" and option.node and option.default == "auto"
    assert node_parameters()["device"].default == "auto"
    assert FinetuneOptions(device="cuda:3").device == "cuda:3"  # checked for form, not presence
    with pytest.raises(OptionError, match="auto, cpu, cuda or cuda:N"):
        FinetuneOptions(device="gpu")


def test_the_onnx_teacher_is_cpu_only():
    model = build_detector(tiny_model_config("pillars")).to("meta")  # stands in for a GPU
    assert not teacher_engine_wanted(model, "onnxruntime")
    assert not teacher_engine_wanted(model, "auto")
    assert frozen_teacher(build_detector(tiny_model_config("pillars")), "torch").engine is None


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    torch.manual_seed(0)
    config = {"model": tiny_model_config(), "train": {}}
    path = tmp_path_factory.mktemp("pre") / "pre.pt"
    save_checkpoint(
        path, build_detector(config["model"]), config=config, sensor="vlp16", data_summary={}
    )
    return path


def test_the_run_logs_its_device_and_refuses_a_missing_gpu(pretrained, tmp_path):
    frames = list(simulate("hdl32", 3, seed=2, frames_per_scene=3))
    logged: list[str] = []
    config = FinetuneConfig(method="vanilla", steps=1, batch_size=1, validations=1, device="cpu")
    result = finetune(pretrained, frames, config, tmp_path / "a", progress=False, log=logged.append)
    assert "device cpu (cpu requested)" in logged and result.checkpoint.is_file()
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device cuda requested, but torch"):
            finetune(pretrained, frames, FinetuneConfig(device="cuda"), tmp_path / "b")
