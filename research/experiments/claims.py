"""Claim files that let several worker processes share one results folder, cell by cell.

A worker creates ``<folder>/<key>.claim`` (exclusively) before computing a cell and removes it
after; another worker skips a cell whose claim names a live process. A claim left by a process
that died is taken over. Liveness is checked by pid, so the workers must share one machine.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


class Claims:
    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.claim"

    @contextlib.contextmanager
    def hold(self, key: str) -> Iterator[bool]:
        """Yields True while this process holds ``key``'s claim, False if a live one does."""
        path = self.path(key)
        if not self._create(path):
            owner = _owner(path)
            if owner is not None and _alive(owner):
                yield False
                return
            if _owner(path) == owner:  # still the dead owner's claim: take it over
                path.unlink(missing_ok=True)
            if not self._create(path):
                yield False
                return
        try:
            yield True
        finally:
            path.unlink(missing_ok=True)

    @staticmethod
    def _create(path: Path) -> bool:
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w") as handle:
            handle.write(f"{os.getpid()}\n")
        return True


def _owner(path: Path) -> int | None:
    try:
        return int(path.read_text().strip() or -1)
    except (OSError, ValueError):
        return None


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True
