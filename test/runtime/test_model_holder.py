"""ModelHolder: swaps and rollback between frames, and every way an update is refused."""

from __future__ import annotations

import hashlib
import io
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dadt_ros.compute.onnx_dense import onnxruntime_available
from dadt_ros.compute.options import ComputeOptions, set_current_options
from dadt_ros.models import CheckpointError
from dadt_ros.runtime.latest_slot import LatestSlot
from dadt_ros.runtime.model_holder import (
    InferenceWorker,
    ModelHolder,
    UpdateRefused,
    checkpoint_version,
    normalise_intensity,
)
from dadt_ros.train.synthetic import save_tiny_checkpoint, synthetic_frames, tiny_model_config


def tiny_checkpoint(path: Path, seed: int, version: str | None = None, config=None, edit=None):
    """A randomly initialised tiny detector saved at ``path``; ``edit(model)`` may change it."""
    return save_tiny_checkpoint(path, seed, version=version, config=config, edit=edit)


class PickleBomb:
    """Unpickling this would create ``marker``: a stand-in for code run from a checkpoint."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.fixture
def holder(tmp_path: Path) -> ModelHolder:
    return ModelHolder.from_checkpoint(tiny_checkpoint(tmp_path / "v1.pt", seed=1, version="v1"))


def test_valid_update_swaps_in_with_its_version_and_rollback_toggles(tmp_path, holder):
    first, version = holder.current()
    assert version == "v1" and holder.previous_version is None
    data = tiny_checkpoint(tmp_path / "v2.pt", seed=2, version="v2").read_bytes()
    model, meta = holder.load_update(data, hashlib.sha256(data).hexdigest())
    assert meta.extra["version"] == "v2" and holder.accepted == 1
    assert not torch.equal(
        next(iter(model.state_dict().values())), next(iter(first.state_dict().values()))
    )
    record = holder.swap(model, "v2", meta, validated_s=0.1)
    assert (record.version, record.previous_version, record.kind) == ("v2", "v1", "update")
    assert holder.current() == (model, "v2") and holder.previous_version == "v1"
    assert holder.rollback().version == "v1" and holder.current() == (first, "v1")
    assert holder.rollback().version == "v2"
    assert [r.kind for r in holder.swaps] == ["update", "rollback", "rollback"]


def test_rollback_without_previous_model_is_refused(holder):
    with pytest.raises(CheckpointError, match="no previous model"):
        holder.rollback()


def test_updated_model_predicts_like_its_checkpoint(tmp_path, holder):
    path = tiny_checkpoint(tmp_path / "v2.pt", seed=2, version="v2")
    model, _ = holder.load_update(path.read_bytes())
    reference, _ = ModelHolder.from_checkpoint(path).current()
    points = [synthetic_frames(1, x_range=(3, 23), y_range=(-10, 10))[0].points]
    a, b = model.predict(points, 0.0)[0], reference.predict(points, 0.0)[0]
    assert len(a) == len(b) > 0 and np.allclose(a.boxes, b.boxes)


def _tampered(path: Path) -> bytes:
    payload = torch.load(path, weights_only=True)
    key = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][key] += 0.5
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def _narrow_head() -> dict:
    config = tiny_model_config()
    config["head"]["shared_channels"] = 16
    return config


def _other_classes() -> dict:
    config = tiny_model_config()
    config["class_names"] = ["Car", "Pedestrian", "Truck"]
    return config


def _other_voxels() -> dict:
    config = tiny_model_config()
    config["voxel_size"] = [0.4, 0.4, 4.0]  # same weight shapes, different meaning
    return config


def _nan_weights(model) -> None:
    next(model.parameters()).fill_(float("nan"))


@pytest.mark.parametrize(
    ("make", "reason", "message"),
    [
        (lambda d, p: (d[: len(d) // 2], None), "unreadable", "not a readable"),
        (lambda d, p: (b"", None), "empty", "no checkpoint bytes"),
        (lambda d, p: (d, "0" * 64), "file_sha256", "tampered in transit"),
        (lambda d, p: (_tampered(p), None), "weights_sha256", "does not match the recorded"),
        (
            lambda d, p: (
                tiny_checkpoint(p.with_name("n.pt"), 3, config=_narrow_head()).read_bytes(),
                None,
            ),
            "architecture",
            "shape mismatch",
        ),
        (
            lambda d, p: (
                tiny_checkpoint(p.with_name("n.pt"), 3, config=_other_voxels()).read_bytes(),
                None,
            ),
            "architecture",
            "voxel_size",
        ),
        (
            lambda d, p: (
                tiny_checkpoint(p.with_name("n.pt"), 3, config=_other_classes()).read_bytes(),
                None,
            ),
            "class_names",
            "Truck",
        ),
        (
            lambda d, p: (
                tiny_checkpoint(p.with_name("n.pt"), 3, edit=_nan_weights).read_bytes(),
                None,
            ),
            "non_finite_weights",
            "non-finite",
        ),
    ],
    ids=["truncated", "empty", "file-sha", "tampered", "shapes", "voxels", "classes", "nan"],
)
def test_bad_updates_are_refused_by_reason_and_the_model_stays(
    tmp_path, holder, make, reason, message
):
    good = tiny_checkpoint(tmp_path / "v2.pt", seed=2, version="v2")
    data, sha = make(good.read_bytes(), good)
    before = holder.current()
    with pytest.raises(UpdateRefused, match=message) as info:
        holder.load_update(data, sha)
    assert info.value.reason == reason and isinstance(info.value, CheckpointError)
    assert holder.refused == {reason: 1} and holder.accepted == 0
    assert holder.current() == before


def test_pickled_code_is_refused_without_running(tmp_path, holder):
    marker = tmp_path / "code_ran"
    buffer = io.BytesIO()
    torch.save({"format": "dadt_ros.checkpoint/1", "state_dict": PickleBomb(marker)}, buffer)
    with pytest.raises(UpdateRefused, match="refused to unpickle") as info:
        holder.load_update(buffer.getvalue())
    assert info.value.reason == "unreadable" and not marker.exists()


def test_record_frame_measures_the_gap_across_a_swap(tmp_path, holder):
    model, _ = holder.current()
    assert holder.record_frame("v1", 10.0) is None
    assert holder.record_frame("v1", 10.1) is None
    record = holder.swap(model, "v2", None)
    assert record.gap_s is None
    assert holder.record_frame("v2", 10.25) is record
    assert record.gap_s == pytest.approx(0.15)
    assert holder.record_frame("v2", 10.35) is None and record.gap_s == pytest.approx(0.15)


def test_current_is_a_consistent_pair_while_swapping(holder):
    models = {"v1": holder.current()[0], "v2": object()}
    stop = threading.Event()
    mismatches = []

    def read() -> None:
        while not stop.is_set():
            model, version = holder.current()
            if models[version] is not model:
                mismatches.append(version)

    reader = threading.Thread(target=read)
    reader.start()
    for i in range(2000):
        holder.swap(models["v2" if i % 2 == 0 else "v1"], "v2" if i % 2 == 0 else "v1", None)
    stop.set()
    reader.join()
    assert not mismatches


def test_checkpoint_version_falls_back_to_name_and_sha(tmp_path):
    holder = ModelHolder.from_checkpoint(tiny_checkpoint(tmp_path / "plain.pt", seed=1))
    meta = holder.current_meta
    assert holder.current()[1] == checkpoint_version(meta, "plain.pt")
    assert holder.current()[1] == f"plain.pt#{meta.weights_sha256[:12]}"


@pytest.mark.parametrize(
    ("mode", "raw", "expected"),
    [
        ("unit", [0.0, 0.5, 1.0], [0.0, 0.5, 1.0]),
        ("byte", [0.0, 51.0, 255.0], [0.0, 0.2, 1.0]),
        ("tanh", [0.0, 1.0, 40.0], [0.0, np.tanh(1.0), 1.0]),
        ("unit", [np.nan, np.inf, 0.3], [0.0, 0.0, 0.3]),
    ],
)
def test_intensity_modes(mode, raw, expected):
    points = np.zeros((3, 4), dtype=np.float32)
    points[:, 3] = raw
    out = normalise_intensity(points, mode)
    assert out is points and np.allclose(points[:, 3], expected, atol=1e-6)


def test_unknown_intensity_mode_is_refused():
    with pytest.raises(ValueError, match="intensity mode 'raw'"):
        normalise_intensity(np.zeros((1, 4), dtype=np.float32), "raw")


class BlockingModel:
    """A fake model whose first prediction waits until released, to swap while it runs."""

    def __init__(self, name: str, block: bool = False) -> None:
        self.name = name
        self.started = threading.Event()
        self.release = threading.Event()
        if not block:
            self.release.set()

    def predict(self, frame):
        self.started.set()
        assert self.release.wait(10)
        if frame == "bad":
            raise ValueError("cannot infer on this frame")
        return f"{self.name}({frame})"


def test_worker_finishes_a_frame_on_its_model_when_a_swap_lands_mid_frame():
    old, new = BlockingModel("old", block=True), BlockingModel("new")
    holder = ModelHolder(old, "v1")
    slot = LatestSlot()
    published, new_models, errors = [], [], []
    worker = InferenceWorker(
        holder,
        slot,
        infer=lambda model, frame: model.predict(frame),
        publish=lambda frame, result, version: published.append((frame, result, version)),
        on_error=errors.append,
        on_new_model=new_models.append,
    )
    worker.start()

    def wait_for(condition) -> None:
        deadline = time.monotonic() + 10
        while not condition() and time.monotonic() < deadline:
            time.sleep(0.01)

    try:
        slot.put("f1")
        assert old.started.wait(10)
        holder.swap(new, "v2", None)  # while f1 runs on the old model
        slot.put("f2")
        old.release.set()
        wait_for(lambda: len(published) == 2)
        slot.put("bad")
        wait_for(lambda: worker.errors == 1)
        slot.put("f3")
        wait_for(lambda: len(published) == 3)
    finally:
        worker.stop()
    assert published == [("f1", "old(f1)", "v1"), ("f2", "new(f2)", "v2"), ("f3", "new(f3)", "v2")]
    assert [r.version for r in new_models] == ["v2"] and new_models[0].gap_s >= 0
    assert worker.errors == 1 and isinstance(errors[0], ValueError)
    assert worker.processed == 3 and slot.skipped == 0


@pytest.mark.skipif(not onnxruntime_available(), reason="onnxruntime not installed")
def test_the_model_kept_for_rollback_lets_go_of_its_engine_until_served_again(tmp_path):
    set_current_options(ComputeOptions(backend="onnxruntime"))
    try:
        holder = ModelHolder.from_checkpoint(tiny_checkpoint(tmp_path / "v1.pt", 1, "v1"))
        first, _ = holder.current()
        data = tiny_checkpoint(tmp_path / "v2.pt", seed=2, version="v2").read_bytes()
        second, meta = holder.load_update(data)
        assert first.dense_engine is not None and second.dense_engine is not None
        holder.swap(second, "v2", meta)
        assert first.dense_engine is None and second.dense_engine is not None
        holder.rollback()
        assert first.dense_engine is not None and second.dense_engine is None
        assert len(first.predict([synthetic_frames(1, seed=0)[0].points])) == 1
    finally:
        set_current_options(ComputeOptions())
