"""The shared real-data archives: each extracted once, the test split beside the train frames."""

from __future__ import annotations

import tarfile
from pathlib import Path

import pytest

from dadt_ros.data.shared_data import SharedDataMissing, kitti_0005_root, kitti_0005_test_root


def _archive(path: Path, ids: list[str], split: str) -> None:
    """A tiny KITTI-layout tar.xz: an ImageSets list and one (empty) velodyne file per id."""
    tree = path.parent / "tree"
    (tree / "training" / "velodyne").mkdir(parents=True)
    (tree / "ImageSets").mkdir()
    (tree / "ImageSets" / f"{split}.txt").write_text("\n".join(ids) + "\n")
    for frame in ids:
        (tree / "training" / "velodyne" / f"{frame}.bin").write_bytes(b"")
    with tarfile.open(path, "w:xz") as tar:
        for child in ("ImageSets", "training"):
            tar.add(tree / child, arcname=child)


def test_the_test_split_extracts_apart_from_the_train_frames(tmp_path, monkeypatch):
    shared = tmp_path / "shared" / "kitti_0005"
    shared.mkdir(parents=True)
    _archive(shared / "kitti_0005_train.tar.xz", ["000000", "000001"], "train")
    (tmp_path / "t2").mkdir()
    _archive(tmp_path / "t2" / "x.tar.xz", ["000132"], "test")
    (tmp_path / "t2" / "x.tar.xz").rename(shared / "kitti_0005_test.tar.xz")
    monkeypatch.setenv("DADT_SHARED_DATA", str(tmp_path / "shared"))
    monkeypatch.setenv("DADT_CACHE", str(tmp_path / "cache"))
    train, test = kitti_0005_root(), kitti_0005_test_root()
    assert train != test
    assert sorted(p.stem for p in (test / "training" / "velodyne").iterdir()) == ["000132"]
    assert (test / "ImageSets" / "test.txt").read_text().split() == ["000132"]
    assert len(list((train / "training" / "velodyne").iterdir())) == 2
    assert kitti_0005_test_root() == test  # extracted once, found again


def test_a_missing_test_archive_says_where_it_was_looked_for(tmp_path, monkeypatch):
    monkeypatch.setenv("DADT_SHARED_DATA", str(tmp_path))
    monkeypatch.setenv("DADT_CACHE", str(tmp_path / "cache"))
    with pytest.raises(SharedDataMissing, match="kitti_0005_test.tar.xz"):
        kitti_0005_test_root()


def test_the_shared_test_split_is_frames_132_to_153(kitti_0005_test):
    ids = (kitti_0005_test / "ImageSets" / "test.txt").read_text().split()
    assert ids == [f"{i:06d}" for i in range(132, 154)]
