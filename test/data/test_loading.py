import numpy as np
import pytest

from dadt_ros.data.kitti import KittiFormatError
from dadt_ros.data.loading import KittiFrames, labels_only, load_frames, parse_frame_range
from dadt_ros.sim.kitti_writer import write_kitti
from dadt_ros.train.synthetic import synthetic_frames


def write_root(root, count):
    write_kitti(synthetic_frames(count, seed=2, counts={"Car": 2}), root)
    return root


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory):
    return write_root(tmp_path_factory.mktemp("kitti"), 4)


def test_parse_frame_range():
    assert parse_frame_range("2:5") == slice(2, 5)
    assert parse_frame_range(":5") == slice(None, 5)
    assert parse_frame_range("3:") == slice(3, None)
    assert parse_frame_range("7") == slice(7, 8)
    for bad in ("5:2", "a:b", "-1:3", "", "3:3"):
        with pytest.raises(ValueError, match="frame range"):
            parse_frame_range(bad)


def test_load_frames_selects_and_refuses_bad_input(kitti_root, tmp_path):
    frames = load_frames(kitti_root, frame_range=slice(1, 3))
    assert isinstance(frames, KittiFrames)
    assert [f.frame_id for f in frames] == ["000001", "000002"]
    assert [f.frame_id for f in frames[1:]] == ["000002"]  # a slice stays lazy frames
    with pytest.raises(ValueError, match="no frames selected"):
        load_frames(kitti_root, frame_range=slice(10, 12))
    broken = write_root(tmp_path / "broken", 2)
    (broken / "training" / "calib" / "000001.txt").unlink()
    with pytest.raises(
        KittiFormatError, match=r"1 frame\(s\) have no calibration file, e.g. 000001"
    ):
        load_frames(broken)
    assert len(load_frames(broken, frame_range=slice(0, 1))) == 1
    with pytest.raises(FileNotFoundError, match="not a KITTI object-layout root"):
        load_frames(tmp_path)


def test_labels_only_drops_the_points_and_keeps_the_labels(kitti_root):
    frame = load_frames(kitti_root)[0]
    bare = labels_only(frame)
    assert len(frame.points) > 0 and bare.points.shape == (0, 4) and bare.ring is None
    np.testing.assert_array_equal(bare.boxes, frame.boxes)
    assert list(bare.names) == list(frame.names) and bare.meta["calib"] is frame.meta["calib"]


def test_waymo_record_without_points_is_refused(shared_data):
    record = shared_data / "waymo" / "val.tfrecord"
    with pytest.raises(ValueError, match="holds no LiDAR points"):
        list(load_frames(record))
    with pytest.raises(ValueError, match="no KITTI camera calibration"):
        load_frames(record, require_calib=True)
