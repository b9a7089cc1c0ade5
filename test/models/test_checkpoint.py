import os
import zipfile

import pytest
import torch

from dadt_ros.models import (
    CheckpointError,
    build_detector,
    load_checkpoint,
    pretrained,
    save_checkpoint,
)
from dadt_ros.models.checkpoint import read_checkpoint
from dadt_ros.train.synthetic import synthetic_frames, tiny_model_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _save(path, model=None, config=None, **kwargs):
    config = config or {"model": tiny_model_config("pillars"), "train": {"epochs": 1}}
    model = model or build_detector(config["model"])
    kwargs.setdefault("sensor", "kitti-hdl64")
    kwargs.setdefault("data_summary", {"num_frames": 2, "objects": {"Car": 4}})
    return model, save_checkpoint(path, model, config=config, **kwargs)


def test_round_trip_restores_weights_meta_and_predictions(tmp_path):
    torch.manual_seed(1)
    model, sha = _save(tmp_path / "a.pt", extra={"epoch": 3, "teacher_norm": torch.ones(2)})
    loaded, meta = load_checkpoint(tmp_path / "a.pt")
    assert meta.sensor == "kitti-hdl64" and meta.weights_sha256 == sha
    assert meta.class_names == ("Car", "Pedestrian", "Cyclist")
    assert meta.data_summary == {"num_frames": 2, "objects": {"Car": 4}}
    assert meta.config["train"] == {"epochs": 1} and meta.extra["epoch"] == 3
    for key, value in model.state_dict().items():
        assert torch.equal(value, loaded.state_dict()[key]), key
    points = [synthetic_frames(1, seed=0, x_range=(3, 23), y_range=(-10, 10))[0].points]
    model.eval()
    a, b = model.predict(points, 0.0)[0], loaded.predict(points, 0.0)[0]
    assert len(a) == len(b) and torch.allclose(torch.tensor(a.boxes), torch.tensor(b.boxes))


def test_tampered_weights_fail_the_sha256(tmp_path):
    _save(tmp_path / "a.pt")
    payload = torch.load(tmp_path / "a.pt", weights_only=True)
    key = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][key] += 0.01
    torch.save(payload, tmp_path / "b.pt")
    with pytest.raises(CheckpointError, match=r"sha256 .* does not match") as caught:
        load_checkpoint(tmp_path / "b.pt")
    assert caught.value.reason == "weights_sha256"


def test_non_finite_weights_are_refused(tmp_path):
    model = build_detector(tiny_model_config("pillars"))
    with torch.no_grad():
        next(model.parameters())[0].fill_(float("nan"))
    _save(tmp_path / "nan.pt", model=model)
    with pytest.raises(CheckpointError, match="non-finite weights") as caught:
        load_checkpoint(tmp_path / "nan.pt")
    assert caught.value.reason == "non_finite_weights"


def test_architecture_mismatch_is_refused(tmp_path):
    _save(tmp_path / "a.pt")
    payload = torch.load(tmp_path / "a.pt", weights_only=True)
    payload["config"]["model"]["head"]["shared_channels"] = 16  # weights are for 32
    torch.save(payload, tmp_path / "b.pt")
    with pytest.raises(CheckpointError, match=r"do not fit the architecture: .*shape mismatch"):
        load_checkpoint(tmp_path / "b.pt")
    del payload["state_dict"]["dense_head.shared.0.weight"]
    payload["config"]["model"]["head"]["shared_channels"] = 32
    from dadt_ros.models.checkpoint import weights_sha256

    payload["weights_sha256"] = weights_sha256(payload["state_dict"])
    torch.save(payload, tmp_path / "c.pt")
    with pytest.raises(CheckpointError, match=r"missing 1 .*dense_head.shared.0.weight") as caught:
        load_checkpoint(tmp_path / "c.pt")
    assert caught.value.reason == "malformed"


class _Exploit:
    """Unpickling this would run a shell command that creates a file."""

    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


def test_malicious_pickle_is_refused_without_running_code(tmp_path):
    marker = tmp_path / "pwned"
    _, _ = _save(tmp_path / "good.pt")
    payload = torch.load(tmp_path / "good.pt", weights_only=True)
    payload["extra"] = {"hook": _Exploit(str(marker))}
    torch.save(payload, tmp_path / "evil.pt")
    assert zipfile.is_zipfile(tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="refused to unpickle") as caught:
        load_checkpoint(tmp_path / "evil.pt")
    assert caught.value.reason == "unreadable"
    assert not marker.exists()
    # Sanity check that the payload really is armed: a full unpickle runs it.
    torch.load(tmp_path / "evil.pt", weights_only=False)
    assert marker.exists()


def test_garbage_and_foreign_files_are_clear_errors(tmp_path):
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable weights-only checkpoint"):
        read_checkpoint(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=r"not a dadt_ros.checkpoint/1 file"):
        read_checkpoint(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        read_checkpoint(tmp_path / "absent.pt")


def test_save_refuses_values_weights_only_loading_could_not_restore(tmp_path):
    with pytest.raises(CheckpointError, match=r"data_summary.when: datetime cannot be stored"):
        import datetime

        _save(tmp_path / "a.pt", data_summary={"when": datetime.datetime.now()})
    with pytest.raises(CheckpointError, match="'model' section"):
        save_checkpoint(
            tmp_path / "b.pt",
            build_detector(tiny_model_config("pillars")),
            config={"train": {}},
            sensor="x",
            data_summary={},
        )


def test_missing_shipped_checkpoint_says_how_to_make_it(monkeypatch):
    monkeypatch.setattr(pretrained, "SHIPPED_CHECKPOINT", "no_such_model.pt")
    with pytest.raises(
        FileNotFoundError, match=r"shipped model .*no_such_model.pt is missing.*dadt pretrain"
    ):
        pretrained.default_checkpoint_path()
