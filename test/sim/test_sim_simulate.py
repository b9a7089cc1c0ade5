import numpy as np
import pytest

from dadt_ros.boxes import count_points_in_boxes
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.sim import SensorError, SimulatorError, get_profile, simulate
from dadt_ros.sim.labels import difficulty_levels, occlusion_levels


@pytest.fixture(scope="module")
def hdl64_frames() -> list[LabelledFrame]:
    return list(simulate("hdl64", 3, seed=11, frames_per_scene=2))


def test_frames_are_labelled_frames_with_every_field(hdl64_frames):
    for i, frame in enumerate(hdl64_frames):
        assert isinstance(frame, LabelledFrame)
        assert frame.points.dtype == np.float32 and frame.points.shape[1] == 4
        assert frame.points[:, 3].min() >= 0.0 and frame.points[:, 3].max() <= 1.0
        assert (
            len(frame.ring) == len(frame.points) and frame.ring.min() >= 0 and frame.ring.max() < 64
        )
        assert frame.stamp_ns == i * 100_000_000  # one 10 Hz revolution per frame
        assert frame.meta["sensor"] == "hdl64" and frame.meta["seed"] == 11
        n = len(frame.boxes)
        assert n > 0 and set(frame.names) <= {"Car", "Pedestrian", "Cyclist"}
        for field in (frame.difficulty, frame.num_points, frame.occlusion, frame.truncation):
            assert len(field) == n
        assert np.all(frame.truncation == 0)  # full revolution
        assert set(np.unique(frame.occlusion)) <= {0, 1, 2, 3}


def test_hdl64_frame_has_kitti_like_point_count(hdl64_frames):
    counts = [len(f.points) for f in hdl64_frames]
    assert 90_000 < np.mean(counts) < 130_000  # real KITTI scans: 98k..124k (shared README)


def test_stored_num_points_match_points_in_boxes(hdl64_frames):
    for frame in hdl64_frames:
        assert np.array_equal(count_points_in_boxes(frame.points, frame.boxes), frame.num_points)
        assert np.all(frame.difficulty[frame.num_points < 5] == -1)


def test_determinism_by_seed():
    a = list(simulate("vlp16", 2, seed=3))
    b = list(simulate("vlp16", 2, seed=3))
    c = list(simulate("vlp16", 2, seed=4))
    for fa, fb in zip(a, b, strict=True):
        assert np.array_equal(fa.points, fb.points)
        assert np.array_equal(fa.boxes, fb.boxes)
        assert np.array_equal(fa.difficulty, fb.difficulty)
    assert not np.array_equal(a[0].points[:1000], c[0].points[:1000])


def test_objects_move_between_frames_of_a_scene():
    first, second = simulate("vlp16", 2, seed=5, frames_per_scene=2)
    assert first.meta["scene_index"] == second.meta["scene_index"]
    assert len(first.boxes) and not np.array_equal(first.boxes, second.boxes)


def test_pandar40_samples_objects_more_sparsely_than_hdl64():
    # Same seed and mounting height: the very same scene, only the sensor differs.
    dense = next(iter(simulate("hdl64", 1, seed=2, mount_height=1.73)))
    sparse = next(iter(simulate("pandar40", 1, seed=2, mount_height=1.73)))
    shared = [
        i
        for i, box in enumerate(dense.boxes)
        if np.any(np.all(np.isclose(sparse.boxes, box), axis=1))
    ]
    assert len(shared) > 5
    match = [
        int(np.flatnonzero(np.all(np.isclose(sparse.boxes, dense.boxes[i]), axis=1))[0])
        for i in shared
    ]
    assert sparse.num_points[match].sum() < 0.8 * dense.num_points[shared].sum()
    assert len(sparse.points) < len(dense.points)


def test_mount_height_moves_ground_z():
    low = next(iter(simulate("hdl32", 1, seed=1, mount_height=1.2)))
    high = next(iter(simulate("hdl32", 1, seed=1, mount_height=2.4)))
    assert np.percentile(high.points[:, 2], 20) < np.percentile(low.points[:, 2], 20) - 0.9


def test_fov_crop_truncates_and_drops_points():
    frame = next(iter(simulate("hdl64", 1, seed=4, fov_deg=90.0)))
    azimuth = np.degrees(np.arctan2(frame.points[:, 1], frame.points[:, 0]))
    assert np.abs(azimuth).max() <= 45.0 + 1e-3
    assert np.all((frame.truncation >= 0) & (frame.truncation < 1))
    assert np.all(frame.boxes[:, 0] > -5.0)  # nothing behind the sensor survives the crop
    assert np.all(frame.difficulty[frame.truncation > 0.5] == -1)


def test_bad_arguments_raise_one_clear_error():
    with pytest.raises(SimulatorError, match="frames"):
        simulate("hdl64", -1, 0)
    with pytest.raises(SimulatorError, match="frames_per_scene"):
        simulate("hdl64", 1, 0, frames_per_scene=0)
    with pytest.raises(SimulatorError, match="fov_deg"):
        simulate("hdl64", 1, 0, fov_deg=0.0)
    with pytest.raises(SimulatorError, match="mount_height"):
        simulate("hdl64", 1, 0, mount_height=9.0)
    with pytest.raises(SensorError, match="unknown sensor"):
        simulate("lidar9000", 1, 0)


def test_profile_object_is_accepted():
    frame = next(iter(simulate(get_profile("vlp16"), 1, seed=0)))
    assert frame.meta["sensor"] == "vlp16"


def test_occlusion_levels_from_blocked_fraction():
    visible = np.array([100, 80, 40, 5, 0, 0])
    alone = np.array([100, 100, 100, 100, 100, 0])
    assert occlusion_levels(visible, alone).tolist() == [0, 1, 2, 3, 3, 3]


def test_difficulty_rule():
    points = np.array([200, 200, 30, 30, 6, 4, 200])
    distance = np.array([10.0, 40.0, 20.0, 70.0, 20.0, 5.0, 10.0])
    occlusion = np.array([0, 0, 1, 0, 3, 0, 0])
    truncation = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.6])
    assert difficulty_levels(points, distance, occlusion, truncation).tolist() == [
        0,
        1,
        1,
        2,
        2,
        -1,
        -1,
    ]
