"""The device choice: auto takes CUDA only where torch sees a GPU and spconv has CUDA kernels;
an explicit cuda that cannot be had is a clear error. The probes are replaced, so every branch
runs on any machine (the real thing on a GPU: test/compute/test_cuda.py)."""

from __future__ import annotations

import sys

import pytest
import torch

from dadt_ros.compute import device as device_module
from dadt_ros.compute.device import (
    DeviceError,
    DeviceProbe,
    check_device,
    choose_device,
    current_device,
    probe_devices,
    spconv_cuda_support,
)
from dadt_ros.compute.options import ComputeOptions, apply_compute_options, current_options
from dadt_ros.train.distributed import rank_device


def probe(gpus=("NVIDIA RTX A2000", "NVIDIA RTX A2000"), spconv_cuda=True, torch_cuda="12.6"):
    return DeviceProbe(
        torch_version="2.13.0",
        torch_cuda=torch_cuda,
        cuda_available=bool(gpus),
        gpus=tuple(gpus),
        spconv_cuda=spconv_cuda,
        spconv_note="spconv-cu126 2.3.8, CUDA build"
        if spconv_cuda
        else "spconv 2.3.8, CPU-only build",
    )


CPU_BUILD = probe(gpus=(), spconv_cuda=False, torch_cuda=None)


def test_auto_takes_the_first_gpu_only_with_spconvs_cuda_build():
    choice = choose_device("auto", probe())
    assert choice.device == "cuda:0" and choice.cuda and choice.requested == "auto"
    assert "RTX A2000" in choice.reason and "CUDA build" in choice.reason
    assert choice.probe["gpus"] == ("NVIDIA RTX A2000", "NVIDIA RTX A2000")

    cpu_spconv = choose_device("auto", probe(spconv_cuda=False))
    assert cpu_spconv.device == "cpu" and not cpu_spconv.cuda
    assert "CPU-only build" in cpu_spconv.reason and "README.md" in cpu_spconv.reason

    no_torch_cuda = choose_device("auto", CPU_BUILD)
    assert no_torch_cuda.device == "cpu" and "CPU build" in no_torch_cuda.reason

    no_gpu = choose_device("auto", probe(gpus=()))
    assert no_gpu.device == "cpu" and "sees no usable GPU" in no_gpu.reason


def test_explicit_cuda_is_honoured_or_a_clear_error():
    assert choose_device("cuda", probe()).device == "cuda:0"
    second = choose_device("cuda:1", probe())
    assert second.device == "cuda:1" and second.reason.startswith("cuda:1 requested")
    with pytest.raises(DeviceError, match="CPU build"):
        choose_device("cuda", CPU_BUILD)
    with pytest.raises(DeviceError, match="sees no usable GPU"):
        choose_device("cuda:0", probe(gpus=()))
    with pytest.raises(DeviceError, match=r"has 2 GPU\(s\): cuda:0..cuda:1"):
        choose_device("cuda:2", probe())
    with pytest.raises(DeviceError, match="no CUDA kernels"):
        choose_device("cuda", probe(spconv_cuda=False))


def test_cpu_never_probes(monkeypatch):
    def fail() -> DeviceProbe:
        raise AssertionError("cpu needs no probe")

    monkeypatch.setattr(device_module, "probe_devices", fail)
    choice = choose_device("cpu")
    assert (choice.device, choice.reason) == ("cpu", "cpu requested")
    assert choice.torch_device == torch.device("cpu")


@pytest.mark.parametrize("bad", ["gpu", "cuda:", "cuda:-1", "cuda:x", "cuda0", "", " ", "mps", 0])
def test_bad_strings_are_refused(bad):
    with pytest.raises(DeviceError, match="auto, cpu, cuda or cuda:N"):
        choose_device(bad, probe())
    with pytest.raises(ValueError):
        ComputeOptions(device=bad)


def test_spelling_is_normalised():
    assert check_device(" CUDA:1 ") == "cuda:1" and check_device("Auto") == "auto"
    assert choose_device("CPU").device == "cpu"


def test_probe_reads_torch_and_spconv(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda i: f"GPU {i}")
    monkeypatch.setattr(device_module, "spconv_cuda_support", lambda: (True, "spconv-cu126"))
    found = probe_devices()
    assert found.cuda_available and found.gpus == ("GPU 0", "GPU 1") and found.spconv_cuda
    assert choose_device("auto").device == "cuda:0"
    assert choose_device("cuda:1").reason.startswith("cuda:1 requested: GPU GPU 1")

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert probe_devices().gpus == () and choose_device("auto").device == "cpu"


def test_spconv_build_is_read_from_the_installed_module(monkeypatch):
    has_cuda, note = spconv_cuda_support()
    import spconv.cppconstants

    assert has_cuda == (not spconv.cppconstants.CPU_ONLY_BUILD)
    assert "spconv" in note and ("CPU-only build" in note or "CUDA build" in note)
    # a spconv that does not import (absent, or a CUDA build without its driver)
    monkeypatch.setitem(sys.modules, "spconv.cppconstants", None)
    has_cuda, note = spconv_cuda_support()
    assert not has_cuda and "does not import" in note


def test_apply_records_the_choice_and_refuses_before_changing_anything(monkeypatch):
    monkeypatch.setattr(device_module, "probe_devices", lambda: probe())
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda including_emulation=True: False)
    threads = torch.get_num_threads()
    line = apply_compute_options(ComputeOptions(device="cuda:1", threads=threads), threads)
    assert current_device().device == "cuda:1" and current_options().device == "cuda:1"
    assert "device cuda:1 (cuda:1 requested" in line
    assert "fp32 chosen (auto: the GPU lacks native bf16" in line

    monkeypatch.setattr(device_module, "probe_devices", lambda: CPU_BUILD)
    with pytest.raises(DeviceError, match="CPU build"):
        apply_compute_options(ComputeOptions(device="cuda", threads=threads), threads)
    assert current_device().device == "cuda:1"  # unchanged by the refused options


def test_auto_precision_on_a_gpu_is_bf16_only_where_it_is_native(monkeypatch):
    from dadt_ros.compute.precision import choose_precision

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    native = {"value": True}
    monkeypatch.setattr(
        torch.cuda,
        "is_bf16_supported",
        lambda including_emulation=True: native["value"] or including_emulation,
    )
    assert choose_precision("auto", "cuda:0").precision == "bf16"
    native["value"] = False  # e.g. a Turing GPU: bf16 only emulated
    slow = choose_precision("auto", "cuda:0")
    assert slow.precision == "fp32" and "lacks native bf16" in slow.reason


def test_the_library_stays_on_the_cpu_until_an_option_is_applied():
    device_module.set_current_device(None)
    assert current_device().device == "cpu" and "no device option" in current_device().reason


def test_torchrun_ranks_take_one_gpu_each(monkeypatch):
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert rank_device("cpu", 4, 3) == torch.device("cpu")
    assert rank_device("cuda:1", 1, 0) == torch.device("cuda:1")
    assert rank_device("cuda:0", 2, 1) == torch.device("cuda:1")
    with pytest.raises(ValueError, match="each rank takes cuda:LOCAL_RANK"):
        rank_device("cuda:1", 2, 0)
    with pytest.raises(ValueError, match=r"has 2 GPU\(s\)"):
        rank_device("cuda:0", 3, 2)
