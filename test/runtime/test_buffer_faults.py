"""Fault injection on the persisted frame buffer: a full disk while a frame or its index line is
written, and a buffer found corrupt on restart (cut-short archive, garbled index line, missing
and unindexed files). Nothing acknowledged may be lost; what cannot be loaded is quarantined and
counted once."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest
from test_frame_buffer import _frame

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.runtime import frame_buffer
from dadt_ros.runtime.frame_buffer import QUARANTINE, FrameBuffer


def _disk_full(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _half_then_disk_full(file, frame: LabelledFrame) -> None:
    file.write(b"PK\x03\x04" + bytes(1000))  # the start of an archive, then the disk is full
    _disk_full()


def _index_lines(directory: Path) -> list[str]:
    return (directory / FrameBuffer.INDEX).read_text(encoding="utf-8").splitlines()


def test_disk_full_while_writing_a_frame_leaves_nothing_and_loses_nothing(tmp_path, monkeypatch):
    buffer = FrameBuffer(tmp_path, capacity=10)
    assert [buffer.add(_frame(i)) for i in range(3)] == [0, 1, 2]
    with monkeypatch.context() as patch:
        patch.setattr(frame_buffer, "write_frame_file", _half_then_disk_full)
        with pytest.raises(OSError) as raised:
            buffer.add(_frame(3))
    assert raised.value.errno == errno.ENOSPC
    assert len(buffer) == 3 and buffer.total_added == 3, "a failed frame was counted"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "00000000.npz",
        "00000001.npz",
        "00000002.npz",
        FrameBuffer.INDEX,
    ], "the failed write left a file behind"
    assert buffer.add(_frame(4)) == 3  # the disk has room again
    again = FrameBuffer(tmp_path, capacity=10)
    assert again.recovered_bad == 0
    assert [f.frame_id for f in again.frames()] == ["f0", "f1", "f2", "f4"]


def test_disk_full_while_writing_the_index_line_cuts_the_partial_line(tmp_path, monkeypatch):
    buffer = FrameBuffer(tmp_path, capacity=10)
    buffer.add(_frame(0))
    real_fsync = os.fsync

    def fsync(fd: int) -> None:  # the line reached the file, its fsync finds the disk full
        if os.readlink(f"/proc/self/fd/{fd}").endswith(FrameBuffer.INDEX):
            _disk_full()
        real_fsync(fd)

    with monkeypatch.context() as patch:
        patch.setattr(os, "fsync", fsync)
        with pytest.raises(OSError, match="No space left"):
            buffer.add(_frame(1))
    assert len(_index_lines(tmp_path)) == 1, "the partial index line was left in the file"
    assert not (tmp_path / "00000001.npz").exists()
    assert buffer.add(_frame(2)) == 1
    again = FrameBuffer(tmp_path, capacity=10)
    assert again.recovered_bad == 0, dict(again.quarantined)
    assert [f.frame_id for f in again.frames()] == ["f0", "f2"]


def test_disk_full_while_evicting_keeps_the_new_frame(tmp_path, monkeypatch):
    buffer = FrameBuffer(tmp_path, capacity=2)
    buffer.add(_frame(0))
    buffer.add(_frame(1))
    calls = []
    real_append = frame_buffer.append_index_line

    def append(path: Path, line: str) -> None:
        calls.append(line)
        if '"evicted"' in line:
            _disk_full()
        real_append(path, line)

    with monkeypatch.context() as patch:
        patch.setattr(frame_buffer, "append_index_line", append)
        assert buffer.add(_frame(2)) == 2  # acknowledged: its file and line are on disk
    assert len(buffer) == 3  # over capacity until an eviction can be written
    buffer.add(_frame(3))
    assert buffer.stamps() == [200_000_000, 300_000_000]
    assert FrameBuffer(tmp_path, capacity=2).stamps() == [200_000_000, 300_000_000]


def test_corrupt_buffer_on_restart_is_quarantined_and_counted_once(tmp_path):
    buffer = FrameBuffer(tmp_path, capacity=10)
    for i in range(6):
        buffer.add(_frame(i))
    cut = tmp_path / "00000001.npz"
    cut.write_bytes(cut.read_bytes()[:300])  # a cut-short archive
    (tmp_path / "00000002.npz").unlink()  # a missing file
    lines = _index_lines(tmp_path)
    lines[3] = '{"seq": 3, "file": "000\x00garbled'  # its file becomes unindexed
    (tmp_path / FrameBuffer.INDEX).write_text("\n".join(lines) + "\n", encoding="utf-8")
    (tmp_path / "00000099.npz").write_bytes(b"never acknowledged")
    (tmp_path / ".00000100.npz.tmp").write_bytes(b"a write cut short")

    again = FrameBuffer(tmp_path, capacity=10)
    assert dict(again.quarantined) == {
        "garbled_index_line": 1,
        "missing_file": 1,
        "unreadable_file": 1,
        "unindexed_file": 2,
    }
    assert [f.frame_id for f in again.frames()] == ["f0", "f4", "f5"]
    quarantine = tmp_path / QUARANTINE
    assert sorted(p.name for p in quarantine.iterdir()) == [
        "00000001.npz",
        "00000003.npz",
        "00000099.npz",
        "index_lines.txt",
    ]
    assert "garbled" in (quarantine / "index_lines.txt").read_text(encoding="utf-8")
    assert not list(tmp_path.glob(".*.tmp"))
    assert again.add(_frame(6)) == 6, "a sequence number was reused"

    # Counted once: the next opening finds a clean buffer with every frame kept.
    third = FrameBuffer(tmp_path, capacity=10)
    assert third.recovered_bad == 0
    assert [f.frame_id for f in third.frames()] == ["f0", "f4", "f5", "f6"]


def test_the_sequence_survives_an_index_rewritten_after_eviction(tmp_path):
    buffer = FrameBuffer(tmp_path, capacity=2)
    for i in range(5):
        buffer.add(_frame(i))
    reopened = FrameBuffer(tmp_path, capacity=2)  # rewrites the index: evictions dropped
    assert len(_index_lines(tmp_path)) == 2
    assert reopened.total_added == 5 and reopened.add(_frame(5)) == 5
    assert FrameBuffer(tmp_path, capacity=1).stamps() == [500_000_000]
    assert FrameBuffer(tmp_path, capacity=1).total_added == 6
