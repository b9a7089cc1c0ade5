"""The real thing on a CUDA GPU: a SECOND-style detector (spconv's CUDA kernels) serves on the GPU
with the CPU's maps, a DADT finetune trains teacher and student there, and ``dadt doctor`` times
it. Marked ``cuda``; where torch sees no GPU or spconv is its CPU build every test skips, saying
which (``pytest -m cuda -rs`` shows the reason)."""

from __future__ import annotations

import json

import pytest
import torch

from dadt_ros.compute.device import DeviceChoice, choose_device
from dadt_ros.models import build_detector, points_to_batch, serving
from dadt_ros.train.synthetic import synthetic_frames, tiny_model_config

pytestmark = pytest.mark.cuda


@pytest.fixture(scope="module")
def gpu() -> DeviceChoice:
    choice = choose_device("auto")
    if not choice.cuda:
        pytest.skip(f"no CUDA device for the models here: {choice.reason}")
    return choice


@pytest.fixture
def exact_fp32():
    """fp32 without TF32, so GPU and CPU maps can be compared closely."""
    from dadt_ros.compute import precision

    saved = (torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32)
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    precision.set_precision_override("fp32")
    yield
    torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = saved


def test_a_sparse_detector_serves_on_the_gpu_with_the_cpus_maps(gpu, exact_fp32):
    torch.manual_seed(0)
    detector = build_detector(tiny_model_config("second")).eval()
    clouds = [frame.points for frame in synthetic_frames(2, seed=3)]
    with torch.no_grad():
        expected = detector.head(detector.extract_bev(points_to_batch(clouds)))
    plan = serving.prepare_for_inference(detector, threads=1, device=gpu.device)
    assert detector.device == gpu.torch_device and detector.dense_engine is None
    assert plan.backend == "torch" and plan.device == gpu.device
    with torch.no_grad():
        maps = detector.head(detector.extract_bev(points_to_batch(clouds, gpu.device)))
    for name, value in expected.items():
        torch.testing.assert_close(maps[name].float().cpu(), value, atol=2e-3, rtol=2e-3)
    for detections in detector.predict(clouds):
        assert torch.isfinite(torch.as_tensor(detections.boxes)).all()


def test_auto_precision_on_the_gpu_is_bf16_exactly_where_it_is_native(gpu):
    detector = build_detector(tiny_model_config("second")).to(gpu.device)
    native = torch.cuda.is_bf16_supported(including_emulation=False)
    assert detector.bf16 == native, detector.precision.reason
    points = synthetic_frames(1, seed=1)[0].points
    assert len(detector.predict([points])) == 1  # runs in that precision


def test_a_dadt_finetune_trains_teacher_and_student_on_the_gpu(gpu, tmp_path):
    from dadt_ros.dadt.tuner import FinetuneConfig, finetune
    from dadt_ros.models.checkpoint import load_checkpoint, save_checkpoint
    from dadt_ros.sim import simulate

    torch.manual_seed(0)
    config = {"model": tiny_model_config("second"), "train": {}}
    init = tmp_path / "pre.pt"
    save_checkpoint(
        init, build_detector(config["model"]), config=config, sensor="vlp16", data_summary={}
    )
    frames = list(simulate("hdl32", 4, seed=2, frames_per_scene=2))
    logged: list[str] = []
    tuning = FinetuneConfig(
        method="dadt", steps=2, batch_size=2, source_beams=16, validations=1, device="cuda"
    )
    result = finetune(init, frames, tuning, tmp_path / "run", progress=False, log=logged.append)
    assert f"device {gpu.device} (cuda requested: GPU {gpu.probe['gpus'][0]}" in logged[0]
    assert result.history and result.steps_per_s > 0
    tuned, _ = load_checkpoint(result.checkpoint)
    assert all(
        torch.isfinite(v).all() for v in tuned.state_dict().values() if v.is_floating_point()
    )


def test_doctor_reports_and_times_the_gpu(gpu, capsys, tmp_path, monkeypatch):
    from dadt_ros import cli

    monkeypatch.setenv("DADT_CACHE", str(tmp_path))
    assert cli.main(["doctor", "--json", "--seconds", "2", "--device", "cuda"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["device"]["chosen"] == gpu.device and result["gpu"]["spconv_cuda"]
    assert result["serving"]["device"] == gpu.device and result["serving"]["backend"] == "torch"
    assert result["latency"]["p50_ms"] > 0
