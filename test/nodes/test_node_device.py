"""Both nodes' ``device`` parameter (auto|cpu|cuda[:N]), in this process with the device probe
replaced, so every branch runs without a GPU: the same parameter on both (from the one options
table), resolved on configure, an unavailable or misspelt device failing configure with the
node left unconfigured, and the choice and its reason in the diagnostics values."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rclpy")

import rclpy
from rclpy.context import Context
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from dadt_ros.compute import device as device_module
from dadt_ros.compute.device import DeviceProbe, current_device
from dadt_ros.dadt.options import node_parameters
from dadt_ros.nodes import adaptation_parameters, inference_node
from dadt_ros.nodes.adaptation_node import AdaptationNode
from dadt_ros.nodes.diagnostics import adaptation_values
from dadt_ros.nodes.inference_node import InferenceNode
from dadt_ros.nodes.inputs import apply_node_compute
from dadt_ros.train.synthetic import save_tiny_checkpoint


def probe(gpus: tuple[str, ...], spconv_cuda: bool) -> DeviceProbe:
    return DeviceProbe(
        torch_version="2.8.0",
        torch_cuda="12.6" if gpus else None,
        cuda_available=bool(gpus),
        gpus=gpus,
        spconv_cuda=spconv_cuda,
        spconv_note="spconv-cu126 2.3.8, CUDA build"
        if spconv_cuda
        else "spconv 2.3.8, CPU-only build",
    )


#: A GPU torch sees, but spconv's CPU wheel: auto must stay on the CPU and say why.
GPU_WITHOUT_SPCONV_CUDA = probe(("NVIDIA RTX A2000",), spconv_cuda=False)
CPU_ONLY = probe((), spconv_cuda=False)


@pytest.fixture
def probed(monkeypatch):
    def use(found: DeviceProbe) -> None:
        monkeypatch.setattr(device_module, "probe_devices", lambda: found)

    return use


@pytest.fixture
def make_node(ros_domain, tmp_path: Path):
    checkpoint = save_tiny_checkpoint(tmp_path / "v1.pt", 1, version="v1")
    made = []
    context = Context()
    rclpy.init(context=context)

    def make(kind: type, device: str):
        overrides = [
            Parameter("autostart", value=False),
            Parameter("checkpoint", value=str(checkpoint)),
            Parameter("device", value=device),
        ]
        if kind is AdaptationNode:
            overrides.append(Parameter("buffer_dir", value=str(tmp_path / "buffer")))
        node = kind(context=context, parameter_overrides=overrides)
        made.append(node)
        return node

    try:
        yield make
    finally:
        for node in made:
            node.close()
            node.destroy_node()
        rclpy.shutdown(context=context)


def test_both_nodes_declare_the_one_device_option():
    default, descriptor = inference_node.PARAMETERS["device"]
    same = adaptation_parameters.PARAMETERS["device"]
    assert (default, descriptor.description) == (same[0], same[1].description)
    assert default == node_parameters()["device"].default == "auto"
    assert descriptor.read_only


def test_the_compute_line_names_the_device_and_its_reason(probed):
    probed(GPU_WITHOUT_SPCONV_CUDA)
    config = {"device": "auto", "precision": "auto", "backend": "auto", "threads": 1}
    choice, line = apply_node_compute(config, 1)
    assert choice.device == "cpu" and "CPU-only build" in choice.reason
    assert line.startswith(f"compute: device cpu ({choice.reason})")
    assert current_device() == choice


def test_inference_auto_without_spconv_cuda_serves_on_the_cpu_and_says_why(make_node, probed):
    probed(GPU_WITHOUT_SPCONV_CUDA)
    node = make_node(InferenceNode, "auto")
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    values = node.diagnostic_values()
    assert values["device"] == "cpu" and values["device_requested"] == "auto"
    assert "NVIDIA RTX A2000" in values["device_reason"]
    assert "CPU-only build" in values["device_reason"]


@pytest.mark.parametrize(
    ("device", "why"),
    [
        ("cuda", "torch 2.8.0 is a CPU build"),
        ("cuda:1", "this machine has 1 GPU(s)"),
        ("gpu", "device must be auto, cpu, cuda or cuda:N"),
    ],
)
def test_inference_a_device_it_cannot_have_fails_configure(make_node, probed, device, why):
    probed(CPU_ONLY if device != "cuda:1" else probe(("NVIDIA RTX A2000",), spconv_cuda=True))
    node = make_node(InferenceNode, device)
    before = current_device()
    assert node.trigger_configure() != TransitionCallbackReturn.SUCCESS
    assert why in node.transition_error, node.transition_error
    assert node.holder is None and node.device is None
    assert node.diagnostic_values()["model_version"] == ""  # unconfigured, no model
    assert current_device() == before  # refused before anything changed


def test_adaptation_resolves_its_device_on_configure_for_every_run(make_node, probed):
    probed(GPU_WITHOUT_SPCONV_CUDA)
    node = make_node(AdaptationNode, "auto")
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.runs.config.device == "cpu"  # what each run's job hands the trainer
    values = adaptation_values(node.status())
    assert values["device"] == "cpu" and values["device_requested"] == "auto"
    assert "CPU-only build" in values["device_reason"]


def test_adaptation_an_unavailable_cuda_fails_configure_with_the_reason(make_node, probed):
    probed(CPU_ONLY)
    node = make_node(AdaptationNode, "cuda")
    assert node.trigger_configure() != TransitionCallbackReturn.SUCCESS
    assert "torch 2.8.0 is a CPU build" in node.transition_error, node.transition_error
    assert node.manager is None and node.device is None
