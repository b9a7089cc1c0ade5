import json

import pytest

from dadt_ros.cli import main
from dadt_ros.models import load_checkpoint
from dadt_ros.sim import simulate
from dadt_ros.sim.kitti_writer import write_kitti
from dadt_ros.train.synthetic import save_tiny_checkpoint


@pytest.fixture(scope="module")
def hdl32_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("hdl32")
    write_kitti(list(simulate("hdl32", 4, seed=8, frames_per_scene=2)), root)
    return root


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


def _finetune(root, init, out, *extra):
    argv = ["finetune", "--init", str(init), "--data", str(root), "--frames", "4", "--steps", "2"]
    return main([*argv, "--batch-size", "2", "--out", str(out), "--no-progress", *extra])


def test_finetune_writes_a_loadable_checkpoint_and_reports_the_teacher_shift(
    hdl32_root, tiny, tmp_path, capsys
):
    out = tmp_path / "tuned.pt"
    assert _finetune(hdl32_root, tiny, out, "--method", "vanilla") == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["checkpoint"] == str(out) and result["teacher_z_shift"] == 0.0
    _model, meta = load_checkpoint(out)
    assert meta.extra["method"] == "vanilla"
    # the teacher moved from the given 2.0 m to the VLP-16 source's 1.8 m, or from the estimate
    align = ["--method", "dadt", "--teacher-height", "align", "--source-sensor", "vlp16"]
    assert _finetune(hdl32_root, tiny, out, *align, "--target-mount-height", "2.0") == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])[
        "teacher_z_shift"
    ] == pytest.approx(0.2)
    assert _finetune(hdl32_root, tiny, out, *align) == 0
    shift = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["teacher_z_shift"]
    assert shift == pytest.approx(1.84 - 1.8, abs=0.06)  # the simulated HDL-32E sits 1.84 m up


def test_teacher_height_without_a_known_source_sensor_is_one_clear_error(
    hdl32_root, tiny, tmp_path, capsys
):
    # the tiny model's sensor has no profile: PLBG falls back to even beams, the height cannot
    assert (
        _finetune(
            hdl32_root,
            tiny,
            tmp_path / "t.pt",
            "--method",
            "dadt",
            "--teacher-height",
            "align",
            "--source-beams",
            "16",
        )
        == 1
    )
    assert "needs the source sensor's mounting height" in capsys.readouterr().err
    # the default, auto, then leaves the teacher where it is instead
    assert _finetune(hdl32_root, tiny, tmp_path / "t.pt", "--source-beams", "16") == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["teacher_z_shift"] == 0.0
    with pytest.raises(SystemExit):
        _finetune(hdl32_root, tiny, tmp_path / "t.pt", "--target-mount-height", "-1")
    assert "--target-mount-height" in capsys.readouterr().err


def test_real_kitti_is_trained_inside_the_camera_view_unless_told_otherwise(
    hdl32_root, tiny, tmp_path, capsys
):
    import shutil

    real = tmp_path / "real"
    shutil.copytree(hdl32_root, real)
    shutil.rmtree(real / "training" / "sim_meta")  # calibration and no simulator metadata
    assert _finetune(real, tiny, tmp_path / "t.pt", "--method", "vanilla") == 0
    out = capsys.readouterr()
    assert json.loads(out.out.strip().splitlines()[-1])["camera_view"] is True
    assert "inside camera 2's view" in out.err
    assert (
        _finetune(real, tiny, tmp_path / "t.pt", "--method", "vanilla", "--camera-view", "off") == 0
    )
    out = capsys.readouterr()
    assert json.loads(out.out.strip().splitlines()[-1])["camera_view"] is False
    assert "camera 2" not in out.err
    # simulated data keeps the whole cloud by default, and the head is the checkpoint's
    assert _finetune(hdl32_root, tiny, tmp_path / "t.pt", "--method", "vanilla") == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["camera_view"] is False and result["fresh_classes"] == []


def test_the_gate_writes_the_starting_model_when_no_checkpoint_beats_it(
    hdl32_root, tiny, tmp_path, capsys, monkeypatch
):
    import hashlib

    from dadt_ros.dadt import tuner

    scores = iter([50.0, 10.0, 12.0, 11.0, 9.0, 8.0])  # the start first, then the checkpoints
    monkeypatch.setattr(tuner, "validation_score", lambda *args: next(scores))
    out = tmp_path / "tuned.pt"
    assert _finetune(hdl32_root, tiny, out, "--method", "vanilla") == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out.strip().splitlines()[-1])
    assert result["kept"] == "start" and result["start_val_score"] == 50.0
    assert result["start_is_init"] is True
    assert "writing the starting model" in captured.err

    def digest(path):
        return hashlib.sha256(path.read_bytes()).hexdigest()

    assert digest(out) == digest(tiny)
    scores = iter([50.0, 10.0, 12.0, 11.0, 9.0, 8.0])
    assert _finetune(hdl32_root, tiny, out, "--method", "vanilla", "--no-gate") == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["kept"] in ("best", "last") and digest(out) != digest(tiny)
    # a better finetune is written as usual
    scores = iter([5.0, 10.0, 12.0, 11.0, 9.0, 8.0])
    assert _finetune(hdl32_root, tiny, out, "--method", "vanilla") == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["kept"] != "start" and result["start_val_score"] == 5.0
    # a new head starts as another detector: its start is no model to hand back
    scores = iter([50.0, 10.0, 12.0, 11.0, 9.0, 8.0])
    assert _finetune(hdl32_root, tiny, out, "--method", "vanilla", "--head", "new") == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["kept"] != "start" and result["start_is_init"] is False
