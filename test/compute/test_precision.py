"""The precision follows what the CPU can do natively, and an explicit choice wins."""

from __future__ import annotations

import pytest

from dadt_ros.compute import precision
from dadt_ros.compute.cpu import CpuFeatures, probe_cpu
from dadt_ros.models import build_detector
from dadt_ros.train.synthetic import tiny_model_config

AVX2 = CpuFeatures("AMD EPYC", 2, "AVX2", avx512_bf16=False, amx_tile=False, onednn_max_isa=None)
AMX = CpuFeatures("Xeon", 2, "AVX512", avx512_bf16=True, amx_tile=True, onednn_max_isa=None)
AVX512_BF16 = CpuFeatures(
    "Xeon", 2, "AVX512", avx512_bf16=True, amx_tile=False, onednn_max_isa=None
)


@pytest.fixture(autouse=True)
def no_override():
    precision.set_precision_override("auto")
    yield
    precision.set_precision_override("auto")


def test_native_bf16_needs_the_hardware_and_both_kernel_libraries():
    assert AMX.native_bf16 and AVX512_BF16.native_bf16
    assert not AVX2.native_bf16
    # ATEN_CPU_CAPABILITY=avx2 on an AMX machine: ATen's bf16 kernels are emulated.
    assert not CpuFeatures("Xeon", 2, "AVX2", True, True, None).native_bf16
    # ONEDNN_MAX_CPU_ISA=AVX2: oneDNN's convolutions lose bf16.
    assert not CpuFeatures("Xeon", 2, "AVX512", True, True, "AVX2").native_bf16
    assert CpuFeatures("Xeon", 2, "AVX512", True, True, "avx512_core_amx").native_bf16


def test_auto_picks_fp32_without_native_bf16_and_bf16_with_amx():
    slow = precision.choose_precision("auto", "cpu", AVX2)
    assert slow.precision == "fp32" and "lacks native bf16" in slow.reason
    fast = precision.choose_precision("auto", "cpu", AMX)
    assert fast.precision == "bf16" and "AMX" in fast.reason
    assert precision.choose_precision("auto", "cpu", AVX512_BF16).reason.endswith("AVX-512 BF16)")


def test_an_explicit_preference_and_the_process_override_win():
    assert precision.choose_precision("fp32", "cpu", AMX).precision == "fp32"
    emulated = precision.choose_precision("bf16", "cpu", AVX2)
    assert emulated.precision == "bf16" and "emulated" in emulated.reason
    precision.set_precision_override("fp32")
    assert precision.choose_precision("bf16", "cpu", AMX).precision == "fp32"
    precision.set_precision_override("bf16")
    assert precision.choose_precision("fp32", "cpu", AVX2).precision == "bf16"
    with pytest.raises(ValueError, match="precision must be one of"):
        precision.set_precision_override("fp16")


def test_config_preference_reads_old_bf16_flags_as_auto_or_fp32():
    assert precision.config_preference({}) == "auto"
    assert precision.config_preference({"bf16": True}) == "auto"
    assert precision.config_preference({"bf16": False}) == "fp32"
    assert precision.config_preference({"precision": "bf16", "bf16": False}) == "bf16"
    with pytest.raises(ValueError):
        precision.config_preference({"precision": "int4"})


@pytest.mark.parametrize(("features", "bf16"), [(AVX2, False), (AMX, True)])
def test_a_detector_built_from_a_config_follows_the_cpu(monkeypatch, features, bf16):
    monkeypatch.setattr(precision, "probe_cpu", lambda: features)
    config = tiny_model_config("pillars")
    config["runtime"] = {"bf16": True, "channels_last": True}  # as the shipped checkpoint says
    model = build_detector(config)
    assert model.bf16 is bf16 and model.backbone.bf16 is bf16
    precision.set_precision_override("fp32")
    assert build_detector(config).bf16 is False


def test_the_probe_sees_this_machine():
    features = probe_cpu()
    assert features.cores >= 1 and features.capability
    assert isinstance(features.as_dict()["native_bf16"], bool)
