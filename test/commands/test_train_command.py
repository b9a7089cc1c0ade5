import argparse
import sys
import types

import pytest
import yaml

from dadt_ros.commands import train
from dadt_ros.models import load_checkpoint
from dadt_ros.train.synthetic import synthetic_frames, tiny_model_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def run_train(argv: list[str]) -> int:
    """Only this command's parser, so the test does not depend on every other command."""
    parser = argparse.ArgumentParser()
    train.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["train", *argv])
    return args.func(args)


@pytest.fixture
def tiny_config(tmp_path):
    path = tmp_path / "tiny.yaml"
    config = {"model": tiny_model_config("pillars"), "train": {"batch_size": 2, "lr": 0.01}}
    path.write_text(yaml.safe_dump(config))
    return path


@pytest.fixture
def fake_kitti(monkeypatch):
    """Stands in for dadt_ros.data.kitti: synthetic frames, recording how it was called."""
    calls = []

    class KittiDataset(list):
        def __init__(self, root, split=None, fov_only=False):
            calls.append({"root": root, "split": split, "fov_only": fov_only})
            super().__init__(synthetic_frames(4, seed=0, x_range=(3, 23), y_range=(-10, 10)))

    module = types.ModuleType("dadt_ros.data.kitti")
    module.KittiDataset = KittiDataset
    monkeypatch.setitem(sys.modules, "dadt_ros.data.kitti", module)
    return calls


def test_train_writes_a_loadable_checkpoint_and_resumes(tmp_path, tiny_config, fake_kitti, capsys):
    out = tmp_path / "run"
    args = ["--config", str(tiny_config), "--data", str(tmp_path), "--out", str(out)]
    args += ["--epochs", "2", "--no-progress", "--split", "train", "--sensor", "sim-vlp16"]
    assert run_train(args) == 0
    assert fake_kitti[0]["split"] == "train" and fake_kitti[0]["fov_only"] is False
    assert "trained 2 epochs on 4 frames" in capsys.readouterr().out
    _model, meta = load_checkpoint(out / "model_last.pt")
    assert meta.sensor == "sim-vlp16" and meta.config["train"]["epochs"] == 2
    assert meta.data_summary["objects"] == {"Car": 8, "Cyclist": 4, "Pedestrian": 4}
    assert run_train(args + ["--resume"]) == 0
    assert "resumed after epoch 2" in capsys.readouterr().out


def test_train_bad_input_is_a_clear_error(tmp_path, tiny_config, fake_kitti):
    out = str(tmp_path / "o")
    with pytest.raises(FileNotFoundError, match="absent is not a directory"):
        run_train(["--config", str(tiny_config), "--data", str(tmp_path / "absent"), "--out", out])
    with pytest.raises(FileNotFoundError, match="no config 'no_such_model'"):
        run_train(["--config", "no_such_model", "--data", str(tmp_path), "--out", out])
    with pytest.raises(ValueError, match="must be positive"):
        run_train(
            ["--config", str(tiny_config), "--data", str(tmp_path), "--out", out, "--epochs", "0"]
        )


def test_train_on_real_kitti_sample_frames(tmp_path, tiny_config, kitti_sample, capsys):
    pytest.importorskip("dadt_ros.data.kitti")
    out = tmp_path / "run"
    args = ["--config", str(tiny_config), "--data", str(kitti_sample), "--out", str(out)]
    assert run_train(args + ["--epochs", "1", "--fov-only", "--no-progress"]) == 0
    _, meta = load_checkpoint(out / "model_last.pt")
    assert meta.data_summary["num_frames"] == 3
    assert {"Car", "Pedestrian", "Cyclist"} <= set(meta.data_summary["objects"])
