"""The manager's file helpers: durable JSON, the published checkpoint's bytes, the log's tail."""

import hashlib
import json

from dadt_ros.runtime.adaptation.files import (
    checkpoint_problem,
    file_sha256,
    link_or_copy,
    log_tail,
    write_json,
)


def test_write_json_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "state.json"
    write_json(path, {"run": 1})
    write_json(path, {"run": 2})
    assert json.loads(path.read_text()) == {"run": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


def test_a_checkpoint_is_published_only_with_the_bytes_the_worker_reported(tmp_path):
    path = tmp_path / "adapt-0001.pt"
    assert "missing" in checkpoint_problem(path, "ab")
    path.write_bytes(b"weights")
    digest = hashlib.sha256(b"weights").hexdigest()
    assert file_sha256(path) == digest
    assert checkpoint_problem(path, digest) is None
    assert "did not report" in checkpoint_problem(path, None)
    path.write_bytes(b"weights, half-")
    assert "changed or half-written" in checkpoint_problem(path, digest)


def test_link_or_copy_and_the_log_tail(tmp_path):
    source = tmp_path / "frame.npz"
    source.write_bytes(b"points")
    link_or_copy(source, tmp_path / "copy.npz")
    assert (tmp_path / "copy.npz").read_bytes() == b"points"
    log = tmp_path / "worker.log"
    assert log_tail(log) == "(no worker log)"
    log.write_text("")
    assert log_tail(log) == "(empty worker log)"
    log.write_text("one\ntwo\nthree\nfour\n")
    assert log_tail(log) == "two | three | four"
