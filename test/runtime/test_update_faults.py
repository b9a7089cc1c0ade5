"""Model updates failing validation in the middle of a stream of frames: each is refused with
its reason while the inference worker keeps serving the current model, and rollback to the
previous model still works afterwards (the refusals leave both models in place)."""

from __future__ import annotations

import hashlib

import pytest
import test_model_holder
from test_model_holder import _nan_weights, _narrow_head, tiny_checkpoint

from dadt_ros.runtime.latest_slot import LatestSlot
from dadt_ros.runtime.model_holder import InferenceWorker, UpdateRefused

holder = test_model_holder.holder  # the fixture, shared: a holder serving v1


def test_refused_updates_mid_stream_keep_serving_and_rollback_still_works(tmp_path, holder):
    served: list[str] = []
    worker = InferenceWorker(
        holder, LatestSlot(), lambda model, frame: None, lambda frame, result, v: served.append(v)
    )
    good = tiny_checkpoint(tmp_path / "v2.pt", seed=2, version="v2").read_bytes()
    model, meta = holder.load_update(good)
    holder.swap(model, "v2", meta)
    worker.run_frame("frame")
    bad = {
        "unreadable": (good[: len(good) // 2], None),  # truncated in transit
        "architecture": (
            tiny_checkpoint(tmp_path / "n.pt", 3, config=_narrow_head()).read_bytes(),
            None,
        ),
        "non_finite_weights": (
            tiny_checkpoint(tmp_path / "nan.pt", 3, edit=_nan_weights).read_bytes(),
            None,
        ),
        "file_sha256": (good, hashlib.sha256(b"other bytes").hexdigest()),
    }
    for reason, (data, sha) in bad.items():
        with pytest.raises(UpdateRefused) as refused:
            holder.load_update(data, sha)
        assert refused.value.reason == reason, refused.value
        worker.run_frame("frame")  # the stream goes on between the updates
    assert served == ["v2"] * 5 and worker.errors == 0
    assert holder.refused == dict.fromkeys(bad, 1) and holder.accepted == 1
    assert (holder.current()[1], holder.previous_version) == ("v2", "v1")
    assert holder.rollback().version == "v1"
    worker.run_frame("frame")
    assert holder.rollback().version == "v2"
    worker.run_frame("frame")
    assert served[-2:] == ["v1", "v2"]
