"""The real data beside the checkout (``../shared/data``): archives extracted once into the cache."""

from __future__ import annotations

import tarfile
from pathlib import Path

from dadt_ros.paths import cache_dir, shared_data_dir


class SharedDataMissing(FileNotFoundError):
    """The shared real data (or one of its files) is not on this machine."""


def extract_once(archive: Path, name: str) -> Path:
    """Extract ``archive`` into ``cache/name`` unless a previous extraction completed there."""
    out = cache_dir() / name
    done = out / ".extracted"
    if not done.exists():
        out.mkdir(parents=True, exist_ok=True)
        with tarfile.open(archive) as tar:
            tar.extractall(out, filter="data")
        done.touch()  # last: its presence means the extraction finished
    return out


def kitti_0005_root() -> Path:
    """Root (holding ``training/``) of the 132 labelled KITTI drive-0005 frames."""
    return _kitti_root("kitti_0005_train.tar.xz", "kitti_0005")


def kitti_0005_test_root() -> Path:
    """Root (holding ``training/`` and ``ImageSets/test.txt``) of KITTI drive 0005's test split,
    frames 132-153: only ever scored on, never trained, validated or chosen on (issue 20)."""
    return _kitti_root("kitti_0005_test.tar.xz", "kitti_0005_test")


def _kitti_root(archive_name: str, cache_name: str) -> Path:
    archive = shared_data_dir() / "kitti_0005" / archive_name
    if not archive.is_file():
        raise SharedDataMissing(
            f"{archive} not found (set DADT_SHARED_DATA or place ../shared/data)"
        )
    out = extract_once(archive, cache_name)
    for candidate in [out, *sorted(p.parent for p in out.rglob("training"))]:
        if (candidate / "training" / "velodyne").is_dir():
            return candidate
    raise SharedDataMissing(f"no training/velodyne inside {archive}")
