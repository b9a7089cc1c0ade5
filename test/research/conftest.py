"""Fixtures shared by the research tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


def _as_test_split(root: Path, first_id: int) -> Path:
    """``root``'s frames renumbered from ``first_id`` and listed in ``ImageSets/test.txt``,
    as the shared test archive holds frames 132-153 beside the train archive's 0-131."""
    training = root / "training"
    ids = sorted(p.stem for p in (training / "velodyne").glob("*.bin"))
    for folder in training.iterdir():
        for path in sorted(folder.iterdir()):
            new = f"{first_id + ids.index(path.stem):06d}{path.suffix}"
            path.rename(folder / new)
    (root / "ImageSets").mkdir(exist_ok=True)
    (root / "ImageSets" / "test.txt").write_text(
        "\n".join(f"{first_id + i:06d}" for i in range(len(ids))) + "\n"
    )
    return root


@pytest.fixture(scope="session")
def as_test_split() -> Callable[[Path, int], Path]:
    """The function that turns a simulated drive into a stand-in for the shared test split."""
    return _as_test_split
