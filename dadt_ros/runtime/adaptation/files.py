"""The adaptation manager's files: their names, and the helpers that write them so a kill -9
leaves a readable state."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

STATE_FILE = "state.json"
JOB_FILE = "job.json"
OUTCOME_FILE = "outcome.json"
WORKER_LOG = "worker.log"


def file_sha256(path: Path) -> str:
    """The SHA-256 hex digest of the file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with path.open("rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_json(path: Path, value: Any) -> None:
    """Atomic and durable: a kill -9 leaves the old file or the new one."""
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", encoding="utf-8") as file:
        json.dump(value, file, indent=1)
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, path)


def link_or_copy(source: Path, target: Path) -> None:
    """Hard-link ``source`` to ``target``, or copy it where a hard link cannot be made."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)  # another filesystem, or one without hard links


def checkpoint_problem(path: Path, expected_sha256: str | None) -> str | None:
    """Why the worker's checkpoint must not be published (missing, or not the bytes the worker
    reported), or None."""
    if not path.is_file():
        return f"the worker's checkpoint {path.name} is missing"
    if not expected_sha256:
        return "the worker did not report its checkpoint's sha256"
    actual = file_sha256(path)
    if actual != expected_sha256:
        return (
            f"the worker's checkpoint has sha256 {actual[:12]}..., it reported "
            f"{expected_sha256[:12]}... (changed or half-written)"
        )
    return None


def log_tail(path: Path, lines: int = 3) -> str:
    """The last ``lines`` lines of a log on one line, or why there are none."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return "(no worker log)"
    return " | ".join(text[-lines:]) or "(empty worker log)"
