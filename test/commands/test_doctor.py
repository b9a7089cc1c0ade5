from __future__ import annotations

import json

from dadt_ros import cli
from dadt_ros.compute import precision


def test_doctor_reports_the_machine_and_the_choices_as_json(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("DADT_CACHE", str(tmp_path))
    try:
        assert cli.main(["doctor", "--json", "--seconds", "0", "--backend", "torch"]) == 0
    finally:
        precision.set_precision_override("auto")
    result = json.loads(capsys.readouterr().out)
    assert set(result["cpu"]) >= {"capability", "avx512_bf16", "amx_tile", "native_bf16"}
    expected = "bf16" if result["cpu"]["native_bf16"] else "fp32"
    assert result["precision"]["chosen"] == expected
    assert result["serving"]["backend"] == "torch"
    assert result["latency"]["frames"] >= 1 and result["latency"]["p50_ms"] > 0
    assert result["frame_points"] > 50_000
    assert result["threads"]["adaptation_worker_default"] >= 1
    # the device auto chose here and why, beside what the machine offers
    gpu, device = result["gpu"], result["device"]
    assert set(gpu) >= {"torch_cuda", "gpus", "spconv_cuda", "spconv_note"}
    assert device["requested"] == "auto" and device["reason"].startswith("auto: ")
    assert device["chosen"] == ("cuda:0" if gpu["gpus"] and gpu["spconv_cuda"] else "cpu")
    assert result["serving"]["device"] == device["chosen"]


def test_doctor_precision_override_is_reported(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("DADT_CACHE", str(tmp_path))
    try:
        code = cli.main(
            ["doctor", "--seconds", "0", "--backend", "torch", "--precision", "bf16"]
            + ["--device", "cpu"]
        )
    finally:
        precision.set_precision_override("auto")
    assert code == 0
    out = capsys.readouterr()
    assert "precision: bf16" in out.out
    assert "\ndevice: cpu (cpu requested)\n" in out.out and "\ngpu: torch is " in out.out
    assert "bf16 requested" in out.err  # the one line saying what was applied
