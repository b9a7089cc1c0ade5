"""A bounded buffer of labelled frames persisted on disk as they arrive.

Each frame is one ``.npz`` file written to a temporary name, fsynced and renamed into place, then
recorded by an fsynced line in ``index.jsonl``. A frame is *acknowledged* once :meth:`add`
returns: after a kill -9 and restart, :meth:`FrameBuffer.open` finds every acknowledged frame.

A write that fails (a full disk: ``ENOSPC``) raises the ``OSError`` and leaves nothing behind:
the frame's file is removed and the index is cut back to its last complete line, so the frames
acknowledged before, and those added after, stay readable.

On opening, what cannot be loaded is *quarantined*, moved to ``quarantine/`` and counted by
reason in :attr:`FrameBuffer.quarantined`: an index line that does not parse (a torn last line
after a crash mid-write, or a garbled one), a frame file that is missing, cut short or not an
archive of a frame, and a frame file no index line names. The index is then rewritten with the
frames that loaded, so a fault is counted once, not at every restart.
"""

from __future__ import annotations

import json
import os
import threading
import zipfile
from collections import Counter
from pathlib import Path
from typing import IO, Any

import numpy as np

from dadt_ros.data.frame import LabelledFrame

#: One line of the buffer's index: ``seq``, and for a stored frame ``file``, ``id``, ``stamp_ns``.
Entry = dict[str, Any]

QUARANTINE = "quarantine"
#: The arrays of a frame file (``np.savez`` names them ``<key>.npy`` in the archive).
FRAME_KEYS = ("points", "boxes", "names", "difficulty", "stamp_ns")
#: Why an entry was quarantined at opening.
QUARANTINE_REASONS = ("garbled_index_line", "missing_file", "unreadable_file", "unindexed_file")


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_frame_file(file: str | Path | IO[bytes], frame: LabelledFrame) -> None:
    """The bytes of one frame file (a module function, so fault-injection tests can replace
    it with one that fails as a full disk would)."""
    np.savez(
        file,
        points=frame.points,
        boxes=frame.boxes,
        names=np.asarray(frame.names, dtype=str),
        difficulty=np.asarray(frame.difficulty),  # what savez makes of it, typed
        stamp_ns=np.int64(frame.stamp_ns),
    )


def append_index_line(path: Path, line: str) -> None:
    """Append ``line`` to the index and fsync it. On failure, cut the index back to the size it
    had, so a partial line never glues itself to the next entry."""
    with open(path, "a", encoding="utf-8") as index:
        size = index.tell()
        try:
            index.write(line)
            index.flush()
            os.fsync(index.fileno())
        except OSError:
            index.truncate(size)
            raise


def _parse_entry(line: str) -> Entry | None:
    """An index line as a dict with an int ``seq`` (and, unless it records an eviction, a
    ``file`` name and an int ``stamp_ns``), or None when it is garbled."""
    try:
        entry = json.loads(line)
        entry["seq"] = int(entry["seq"])
        if not entry.get("evicted"):
            entry["stamp_ns"] = int(entry["stamp_ns"])
            if not isinstance(entry["file"], str) or "/" in entry["file"]:
                return None
    except (ValueError, KeyError, TypeError):
        return None
    return entry


def _frame_file_problem(path: Path) -> str | None:
    """``missing_file`` or ``unreadable_file`` when ``path`` is not a frame archive, else None.
    Reads the archive's directory only (a cut-short zip has none), not the arrays."""
    if not path.is_file():
        return "missing_file"
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
    except (OSError, zipfile.BadZipFile):
        return "unreadable_file"
    if not all(f"{key}.npy" in names for key in FRAME_KEYS):
        return "unreadable_file"
    return None


class FrameBuffer:
    """Keeps at most ``capacity`` frames; the oldest are evicted (and their files deleted)."""

    INDEX = "index.jsonl"

    def __init__(self, directory: str | Path, capacity: int = 500) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.capacity = capacity
        self.quarantined: Counter[str] = Counter()
        self._entries: list[Entry] = []
        self._next_seq = 0
        self._lock = threading.Lock()
        self._load_index()

    @classmethod
    def open(cls, directory: str | Path, capacity: int = 500) -> FrameBuffer:
        """The buffer in ``directory``, its index read (the frames a previous process left)."""
        return cls(directory, capacity)

    @property
    def recovered_bad(self) -> int:
        """Entries quarantined when the buffer was opened, all reasons together."""
        return sum(self.quarantined.values())

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)

    @property
    def total_added(self) -> int:
        """Frames ever acknowledged in this directory (a monotonic counter, survives restarts)."""
        with self._lock:
            return self._next_seq

    def stamps(self) -> list[int]:
        """The stamps of the buffered frames, oldest first."""
        with self._lock:
            return [e["stamp_ns"] for e in self._entries]

    def add(self, frame: LabelledFrame) -> int:
        """Persist ``frame``; returns its sequence number once it is safely on disk. Raises the
        ``OSError`` of a failed write (the frame is then not in the buffer, on disk or off)."""
        with self._lock:
            seq = self._next_seq
            name = f"{seq:08d}.npz"
            tmp, path = self.directory / f".{name}.tmp", self.directory / name
            entry = {
                "seq": seq,
                "file": name,
                "stamp_ns": int(frame.stamp_ns),
                "id": frame.frame_id,
            }
            try:
                with open(tmp, "wb") as fh:
                    write_frame_file(fh, frame)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, path)
                _fsync_dir(self.directory)
                append_index_line(self.directory / self.INDEX, json.dumps(entry) + "\n")
            except OSError:
                tmp.unlink(missing_ok=True)
                path.unlink(missing_ok=True)
                raise
            self._entries.append(entry)
            self._next_seq = seq + 1
            self._evict()
            return seq

    def frames(self) -> list[LabelledFrame]:
        """All buffered frames, oldest first (read from disk)."""
        with self._lock:
            entries = list(self._entries)
        return [self._read(e) for e in entries]

    def _read(self, entry: Entry) -> LabelledFrame:
        with np.load(self.directory / entry["file"], allow_pickle=False) as data:
            return LabelledFrame(
                frame_id=entry["id"],
                points=data["points"],
                boxes=data["boxes"],
                names=data["names"].astype(object),
                difficulty=data["difficulty"],
                stamp_ns=int(data["stamp_ns"]),
            )

    def _load_index(self) -> None:
        index = self.directory / self.INDEX
        for leftover in self.directory.glob(".*.tmp"):  # a write a crash cut short
            leftover.unlink(missing_ok=True)
        text = index.read_text(encoding="utf-8", errors="replace") if index.exists() else ""
        seen: dict[int, Entry] = {}
        garbled: list[str] = []
        lines = text.splitlines()
        for line in lines:
            entry = _parse_entry(line)
            if entry is None:
                garbled.append(line)
                continue
            seq = entry["seq"]
            self._next_seq = max(self._next_seq, seq + 1)
            if entry.get("evicted"):
                seen.pop(seq, None)
            else:
                seen[seq] = entry
        if garbled:
            self.quarantined["garbled_index_line"] += len(garbled)
        entries = []
        for seq in sorted(seen):
            entry = seen[seq]
            problem = _frame_file_problem(self.directory / entry["file"])
            if problem is None:
                entries.append(entry)
            else:
                self.quarantined[problem] += 1
                self._quarantine(self.directory / entry["file"])
        indexed = {entry["file"] for entry in entries}
        for orphan in sorted(self.directory.glob("*.npz")):
            if orphan.name not in indexed:  # renamed into place, but never acknowledged
                self.quarantined["unindexed_file"] += 1
                self._quarantine(orphan)
        for entry in entries[: -self.capacity]:  # the capacity was lowered
            (self.directory / entry["file"]).unlink(missing_ok=True)
        self._entries = entries[-self.capacity :]
        if garbled:
            quarantine = self.directory / QUARANTINE
            quarantine.mkdir(exist_ok=True)
            with open(quarantine / "index_lines.txt", "a", encoding="utf-8") as kept:
                kept.write("".join(line + "\n" for line in garbled))
        if index.exists() and (len(lines) != len(self._entries) or not text.endswith("\n")):
            self._rewrite_index()

    def _quarantine(self, path: Path) -> None:
        if not path.exists():
            return
        quarantine = self.directory / QUARANTINE
        quarantine.mkdir(exist_ok=True)
        os.replace(path, quarantine / path.name)

    def _rewrite_index(self) -> None:
        """The index holding just the loaded entries (atomically). A last ``evicted`` line
        keeps the sequence counter, so numbers are never reused."""
        lines = [json.dumps(entry) + "\n" for entry in self._entries]
        if self._next_seq and (not self._entries or self._entries[-1]["seq"] != self._next_seq - 1):
            lines.append(json.dumps({"seq": self._next_seq - 1, "evicted": True}) + "\n")
        tmp = self.directory / f".{self.INDEX}.tmp"
        with open(tmp, "w", encoding="utf-8") as out:
            out.write("".join(lines))
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, self.directory / self.INDEX)
        _fsync_dir(self.directory)

    def _evict(self) -> None:
        while len(self._entries) > self.capacity:
            old = self._entries[0]
            try:
                line = json.dumps({"seq": old["seq"], "evicted": True}) + "\n"
                append_index_line(self.directory / self.INDEX, line)
            except OSError:
                return  # kept over capacity for now (the new frame is safe); tried next add
            self._entries.pop(0)
            (self.directory / old["file"]).unlink(missing_ok=True)
