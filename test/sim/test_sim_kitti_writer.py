import json

import numpy as np
import pytest

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.sim import simulate
from dadt_ros.sim.kitti_writer import KittiWriter, image_boxes, label_lines, write_kitti


def parse_label(text: str) -> list[dict]:
    """A tiny KITTI object label parser (object devkit readme column order)."""
    rows = []
    for line in text.splitlines():
        v = line.split()
        rows.append({
            "type": v[0], "truncated": float(v[1]), "occluded": int(v[2]), "alpha": float(v[3]),
            "bbox": [float(x) for x in v[4:8]], "hwl": [float(x) for x in v[8:11]],
            "xyz": [float(x) for x in v[11:14]], "ry": float(v[14]),
        })  # fmt: skip
    return rows


def kitti_row_to_lidar_box(row: dict) -> np.ndarray:
    """Invert the writer's convention: camera bottom centre -> LiDAR centre under the axis swap."""
    x_cam, y_cam, z_cam = row["xyz"]
    h, w, length = row["hwl"]
    return np.array([z_cam, -x_cam, -y_cam + h / 2, length, w, h, -row["ry"] - np.pi / 2])


def angle_diff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti_sim")
    frames = list(simulate("pandar40", 2, seed=6, frames_per_scene=1))
    return root, frames, write_kitti(frames, root)


def test_layout_and_split(written):
    root, _frames, ids = written
    assert ids == ["000000", "000001"]
    assert (root / "ImageSets" / "train.txt").read_text().split() == ids
    for sub, ext in (
        ("velodyne", "bin"),
        ("label_2", "txt"),
        ("calib", "txt"),
        ("sim_meta", "json"),
    ):
        assert sorted(p.name for p in (root / "training" / sub).iterdir()) == [
            f"{i}.{ext}" for i in ids
        ]


def test_label_round_trip(written):
    root, frames, ids = written
    for frame, frame_id in zip(frames, ids, strict=True):
        rows = parse_label((root / "training" / "label_2" / f"{frame_id}.txt").read_text())
        assert [r["type"] for r in rows] == list(frame.names)
        boxes = np.array([kitti_row_to_lidar_box(r) for r in rows])
        assert boxes[:, :6] == pytest.approx(frame.boxes[:, :6], abs=1e-5)
        assert angle_diff(boxes[:, 6], frame.boxes[:, 6]).max() < 1e-5
        assert [r["occluded"] for r in rows] == frame.occlusion.tolist()
        assert [r["truncated"] for r in rows] == pytest.approx(frame.truncation, abs=0.01)


def test_points_ring_calib_and_meta(written):
    root, frames, ids = written
    frame, frame_id = frames[1], ids[1]
    training = root / "training"
    points = np.fromfile(training / "velodyne" / f"{frame_id}.bin", dtype="<f4").reshape(-1, 4)
    assert np.array_equal(points, frame.points)
    ring = np.fromfile(training / "sim_ring" / f"{frame_id}.bin", dtype=np.uint8)
    assert np.array_equal(ring, frame.ring)
    calib = {}
    for line in (training / "calib" / f"{frame_id}.txt").read_text().splitlines():
        key, values = line.split(":")
        calib[key] = np.array(values.split(), dtype=float)
    assert set(calib) == {"P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"}
    velo_to_cam = calib["Tr_velo_to_cam"].reshape(3, 4)
    assert velo_to_cam @ [1.0, 2.0, 3.0, 1.0] == pytest.approx([-2.0, -3.0, 1.0])
    assert calib["R0_rect"].reshape(3, 3) == pytest.approx(np.eye(3))
    p2 = calib["P2"].reshape(3, 4)
    assert (p2[0, 0], p2[0, 2], p2[1, 2]) == pytest.approx((721.5377, 609.5593, 172.854))
    meta = json.loads((training / "sim_meta" / f"{frame_id}.json").read_text())
    assert meta["sensor"] == "pandar40" and meta["seed"] == 6
    assert meta["difficulty"] == frame.difficulty.tolist()
    assert meta["num_points"] == frame.num_points.tolist()
    assert meta["occlusion"] == frame.occlusion.tolist()


def hand_frame(boxes: list[list[float]]) -> LabelledFrame:
    return LabelledFrame(
        frame_id="hand", points=np.zeros((1, 4), dtype=np.float32), boxes=np.array(boxes),
        names=np.array(["Car"] * len(boxes), dtype=object), occlusion=np.zeros(len(boxes), dtype=int),
        truncation=np.zeros(len(boxes)),
    )  # fmt: skip


def test_kitti_convention_on_a_hand_made_box():
    # A car 10 m ahead, 1 m to the left, centre 0.9 m below the sensor, heading along +x.
    (line,) = label_lines(hand_frame([[10.0, 1.0, -0.9, 4.0, 1.6, 1.5, 0.0]]))
    row = parse_label(line)[0]
    assert row["hwl"] == pytest.approx([1.5, 1.6, 4.0])
    assert row["xyz"] == pytest.approx([-1.0, 1.65, 10.0])  # bottom centre, y down
    assert row["ry"] == pytest.approx(-np.pi / 2, abs=1e-4)  # facing away from the camera
    assert row["alpha"] == pytest.approx(-np.pi / 2 + np.arctan2(1.0, 10.0), abs=1e-4)


def test_image_boxes_in_front_and_behind():
    boxes = np.array([[10.0, 0.0, -0.9, 4.0, 1.6, 1.5, 0.0], [-10.0, 0.0, -0.9, 4.0, 1.6, 1.5, 0.0],
                      [1.0, 30.0, -0.9, 4.0, 1.6, 1.5, 0.0]])  # fmt: skip
    front, behind, aside = image_boxes(boxes)
    assert 0 < front[0] < front[2] < 1242 and 0 < front[1] < front[3] < 375
    assert front[0] < 609.5593 < front[2]  # straight ahead: spans the principal point
    assert behind.tolist() == [0.0] * 4
    assert aside.tolist() == [0.0] * 4  # in front but off the image


def test_second_writer_appends_to_the_split(tmp_path):
    frames = list(simulate("vlp16", 2, seed=1))
    write_kitti(frames[:1], tmp_path)
    with KittiWriter(tmp_path, start_index=1) as writer:
        writer.write(frames[1])
    assert (tmp_path / "ImageSets" / "train.txt").read_text().split() == ["000000", "000001"]


def test_project_kitti_reader_reads_simulated_files(written):
    kitti = pytest.importorskip("dadt_ros.data.kitti")
    root, frames, _ = written
    dataset = kitti.KittiDataset(root, split="train")
    for ours, theirs in zip(frames, dataset, strict=True):
        assert theirs.boxes[:, :6] == pytest.approx(ours.boxes[:, :6], abs=1e-5)
        assert angle_diff(theirs.boxes[:, 6], ours.boxes[:, 6]).max() < 1e-5
        assert theirs.difficulty.tolist() == ours.difficulty.tolist()
        # Labels are written to 1 um, so a point right on a face may flip sides.
        assert np.abs(theirs.num_points - ours.num_points).max() <= 1
