import numpy as np
import pytest

from dadt_ros.data.pointfiles import (
    PointFileError,
    read_kitti_bin,
    read_nuscenes_bin,
    write_kitti_bin,
)


def test_kitti_bin_round_trip(tmp_path):
    pts = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)
    write_kitti_bin(tmp_path / "a" / "x.bin", pts)
    assert np.array_equal(read_kitti_bin(tmp_path / "a" / "x.bin"), pts)


def test_truncated_file_is_rejected(tmp_path):
    (tmp_path / "bad.bin").write_bytes(b"\0" * 20)
    with pytest.raises(PointFileError, match="not a whole number"):
        read_kitti_bin(tmp_path / "bad.bin")


def test_real_nuscenes_frame_has_32_rings(nuscenes_frame):
    points, ring = read_nuscenes_bin(nuscenes_frame)
    assert points.shape[1] == 4 and points[:, 3].min() >= 0 and points[:, 3].max() <= 1
    assert set(np.unique(ring)) <= set(range(32)) and len(np.unique(ring)) == 32
