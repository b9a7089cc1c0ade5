"""``--device`` reaches every command that runs a model: resolved by ``dadt_ros.cli`` before the
command's handler runs (which then finds it in ``current_device()``), refused with one clear line
where it cannot be had. The GPU is a stand-in probe, so this runs on any machine."""

from __future__ import annotations

import importlib

import pytest

from dadt_ros import cli
from dadt_ros.compute import device as device_module
from dadt_ros.compute.device import DeviceProbe, current_device

COMMANDS = {
    "detect": ["--data", "data", "--out", "pred"],
    "eval": ["--data", "data"],
    "finetune": ["--data", "data", "--out", "out.pt"],
    "train": ["--data", "data", "--out", "run"],
    "doctor": [],
}

TWO_GPUS = DeviceProbe("2.13.0", "12.6", True, ("GPU A", "GPU B"), True, "spconv-cu126 2.3.8")
NO_GPU = DeviceProbe("2.13.0+cpu", None, False, (), False, "spconv 2.3.8, CPU-only build")


@pytest.fixture
def seen(monkeypatch):
    """Each command's handler replaced by one that records what it would run with."""
    calls: list[dict] = []
    for name in COMMANDS:
        module = importlib.import_module(f"dadt_ros.commands.{name}")

        def record(args, name=name):
            calls.append({"command": name, "args": args, "device": current_device()})
            return 0

        monkeypatch.setattr(module, "handler", record)
    return calls


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_the_flag_reaches_the_command(command, seen, monkeypatch, capsys):
    monkeypatch.setattr(device_module, "probe_devices", lambda: TWO_GPUS)
    assert cli.main([command, *COMMANDS[command], "--device", "cuda:1"]) == 0
    (call,) = seen
    assert call["command"] == command and call["args"].device == "cuda:1"
    assert call["device"].device == "cuda:1" and "GPU B" in call["device"].reason
    assert "device cuda:1 (cuda:1 requested: GPU GPU B" in capsys.readouterr().err


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_auto_is_the_default_and_follows_the_machine(command, seen, monkeypatch):
    monkeypatch.setattr(device_module, "probe_devices", lambda: NO_GPU)
    assert cli.main([command, *COMMANDS[command]]) == 0
    assert seen[0]["args"].device == "auto" and seen[0]["device"].device == "cpu"
    monkeypatch.setattr(device_module, "probe_devices", lambda: TWO_GPUS)
    assert cli.main([command, *COMMANDS[command]]) == 0
    assert seen[1]["device"].device == "cuda:0"


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_cuda_without_a_gpu_is_one_clear_error(command, seen, monkeypatch, capsys):
    monkeypatch.setattr(device_module, "probe_devices", lambda: NO_GPU)
    assert cli.main([command, *COMMANDS[command], "--device", "cuda"]) == 1
    assert not seen  # refused before the command ran
    err = capsys.readouterr().err
    assert f"dadt {command}: error: device cuda requested, but torch" in err
    assert "README.md" in err and "Traceback" not in err


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_bad_device_is_an_argument_error(command, seen, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([command, *COMMANDS[command], "--device", "gpu0"])
    assert exit_info.value.code == 2 and not seen
    assert "--device" in capsys.readouterr().err


def test_finetune_hands_the_device_to_the_tuner(seen, monkeypatch):
    from dadt_ros.dadt.options import from_arguments
    from dadt_ros.dadt.tuner import FinetuneConfig

    monkeypatch.setattr(device_module, "probe_devices", lambda: TWO_GPUS)
    assert cli.main(["finetune", *COMMANDS["finetune"], "--device", "cuda"]) == 0
    config = FinetuneConfig(**from_arguments(seen[0]["args"]), fov_deg=None)
    assert config.device == "cuda"
