"""KITTI readers: calibration, labels, conversions, difficulty, FOV, dataset, real frames."""

from __future__ import annotations

import json
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from dadt_ros.boxes import count_points_in_boxes, wrap_angle
from dadt_ros.data.kitti import (
    DEFAULT_IMAGE_SIZE,
    FRAME_PERIOD_NS,
    KittiCalib,
    KittiDataset,
    KittiFormatError,
    boxes_to_kitti_camera,
    camera_to_lidar_boxes,
    fov_mask,
    kitti_difficulty,
    read_calib,
    read_label,
    read_png_size,
    read_tracking_labels,
    read_velodyne,
    write_calib,
    write_label,
)
from dadt_ros.data.pointfiles import write_kitti_bin

# The calibration of KITTI object frame 000000 (kitti_object_sample), so tests without the
# shared data still use a real geometry.
_P2 = [7.070493e02, 0, 6.040814e02, 4.575831e01, 0, 7.070493e02, 1.805066e02, -3.454157e-01]
_P2 += [0, 0, 1, 4.981016e-03]
_R0 = [0.9999128, 0.01009263, -0.008511932, -0.01012729, 0.9999406, -0.004037671]
_R0 += [0.008470675, 0.004123522, 0.9999556]
_TR = [0.006927964, -0.9999722, -0.002757829, -0.02457729, -0.001162982, 0.002749836]
_TR += [-0.9999955, -0.06127237, 0.9999753, 0.006931141, -0.001143899, -0.3321029]


def _calib() -> KittiCalib:
    p2 = np.reshape(_P2, (3, 4))
    return KittiCalib(
        P0=p2,
        P1=p2,
        P2=p2,
        P3=p2,
        R0_rect=np.reshape(_R0, (3, 3)),
        Tr_velo_to_cam=np.reshape(_TR, (3, 4)),
    )


PED_LINE = "Pedestrian 0.00 0 -0.20 712.40 143.00 810.73 307.92 1.89 0.48 1.20 1.84 1.47 8.41 0.01"
DONTCARE_LINE = "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10"


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# --- calibration -------------------------------------------------------------------------


def test_calib_round_trip_and_inverse(tmp_path: Path) -> None:
    write_calib(tmp_path / "c.txt", _calib())
    calib = read_calib(tmp_path / "c.txt")
    np.testing.assert_allclose(calib.P2, _calib().P2)
    assert calib.Tr_imu_to_velo is None
    pts = np.random.default_rng(0).uniform(-30, 30, (50, 3))
    np.testing.assert_allclose(calib.cam_to_lidar(calib.lidar_to_cam(pts)), pts, atol=1e-9)
    # LiDAR x (forward) is camera z (depth), LiDAR y (left) is camera -x.
    cam = calib.lidar_to_cam(np.array([[10.0, 0.0, 0.0], [10.0, 2.0, 0.0]]))
    assert cam[0, 2] == pytest.approx(10.0 - 0.33, abs=0.05)
    assert cam[1, 0] < cam[0, 0] - 1.9


def test_project_to_image_principal_point() -> None:
    calib = _calib()
    uv = calib.project_to_image(np.array([[0.0, 0.0, 50.0]]))
    # On the optical axis only P2's principal point and last column act: u = (cx z + p03) / (z + p23).
    depth = 50.0 + 4.981016e-03
    expected = [(604.0814 * 50 + 45.75831) / depth, (180.5066 * 50 - 0.3454157) / depth]
    np.testing.assert_allclose(uv[0], expected, rtol=1e-9)


def test_calib_reads_tracking_key_spelling(tmp_path: Path) -> None:
    p = " ".join(map(str, _P2))
    text = (
        "".join(f"P{i}: {p}\n" for i in range(4))
        + "R_rect "
        + " ".join(map(str, _R0))
        + "\n"
        + "Tr_velo_cam "
        + " ".join(map(str, _TR))
        + "\n"
        + "Tr_imu_velo "
        + " ".join(map(str, _TR))
        + "\n"
    )
    calib = read_calib(_write(tmp_path / "t.txt", text))
    np.testing.assert_allclose(calib.R0_rect, np.reshape(_R0, (3, 3)))
    assert calib.Tr_imu_to_velo is not None


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda lines: lines[:-1], "missing calibration key(s) Tr_velo_to_cam"),
        (lambda lines: [*lines[:2], "P2: 1 2 3", *lines[3:]], ":3: P2 needs 12 values, found 3"),
        (
            lambda lines: [*lines[:4], "R0_rect: 1 0 0 0 x 0 0 0 1", *lines[5:]],
            ":5: R0_rect has a non-numeric",
        ),
        (lambda lines: [*lines, lines[0]], "P0 given twice"),
    ],
)
def test_corrupt_calib_raises_with_line(tmp_path: Path, edit, message: str) -> None:
    write_calib(tmp_path / "good.txt", _calib())
    lines = (tmp_path / "good.txt").read_text().splitlines()
    bad = _write(tmp_path / "bad.txt", "\n".join(edit(lines)) + "\n")
    with pytest.raises(KittiFormatError, match=r"bad.txt") as info:
        read_calib(bad)
    assert message in str(info.value)


# --- labels ------------------------------------------------------------------------------


def test_read_label_columns_and_score(tmp_path: Path) -> None:
    labels = read_label(_write(tmp_path / "l.txt", f"{PED_LINE}\n\n{DONTCARE_LINE}\n"))
    assert list(labels.names) == ["Pedestrian", "DontCare"]
    np.testing.assert_allclose(labels.bbox[0], [712.40, 143.00, 810.73, 307.92])
    np.testing.assert_allclose(labels.dimensions[0], [1.89, 0.48, 1.20])
    np.testing.assert_allclose(labels.location[0], [1.84, 1.47, 8.41])
    assert labels.rotation_y[0] == pytest.approx(0.01) and labels.alpha[0] == pytest.approx(-0.2)
    assert labels.occluded.dtype == np.int64 and labels.score is None
    scored = read_label(_write(tmp_path / "s.txt", f"{PED_LINE} 0.75\n"))
    np.testing.assert_allclose(scored.score, [0.75])


def test_empty_label_file_has_no_objects(tmp_path: Path) -> None:
    labels = read_label(_write(tmp_path / "e.txt", "\n"))
    assert len(labels) == 0 and labels.bbox.shape == (0, 4)
    assert camera_to_lidar_boxes(labels, _calib()).shape == (0, 7)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (f"{PED_LINE}\nCar 0 0 1 2 3\n", "l.txt:2: 6 columns, expected 15 or 16"),
        (PED_LINE.replace("8.41", "eight"), "l.txt:1: non-numeric value"),
        (PED_LINE.replace("8.41", "nan"), "l.txt:1: non-finite"),
        (f"{PED_LINE}\n{PED_LINE} 0.5\n", "some lines have a score column"),
    ],
)
def test_corrupt_label_raises_with_line(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(KittiFormatError) as info:
        read_label(_write(tmp_path / "l.txt", text))
    assert message in str(info.value)


def test_label_write_read_round_trip(tmp_path: Path) -> None:
    original = read_label(_write(tmp_path / "a.txt", f"{PED_LINE} 0.5\n{DONTCARE_LINE} 0.1\n"))
    write_label(tmp_path / "b.txt", original)
    again = read_label(tmp_path / "b.txt")
    assert list(again.names) == list(original.names)
    for name in (
        "truncated",
        "occluded",
        "alpha",
        "bbox",
        "dimensions",
        "location",
        "rotation_y",
        "score",
    ):
        np.testing.assert_allclose(getattr(again, name), getattr(original, name), atol=1e-6)


def test_tracking_labels_group_by_frame(tmp_path: Path) -> None:
    text = (
        "0 -1 DontCare -1 -1 -10 219.31 188.49 245.50 218.56 -1000 -1000 -1000 -10 -1 -1 -1\n"
        "0 0 Van 0 0 -1.79 296.74 161.75 455.23 292.37 2.0 1.82 4.43 -4.55 1.86 13.41 -2.12\n"
        "2 0 Van 0 0 -1.80 294.0 160.0 452.0 290.0 2.0 1.82 4.43 -4.50 1.86 13.6 -2.12\n"
        "2 3 Cyclist 0 1 -1.9 737.6 161.5 931.1 374.0 1.74 0.82 1.79 1.64 1.68 5.78 -1.68\n"
    )
    by_frame = read_tracking_labels(_write(tmp_path / "0000.txt", text))
    assert sorted(by_frame) == [0, 2]
    assert list(by_frame[0].names) == ["DontCare", "Van"]
    assert list(by_frame[2].track_ids) == [0, 3]
    np.testing.assert_allclose(by_frame[2].location[1], [1.64, 1.68, 5.78])
    with pytest.raises(KittiFormatError, match=r"0001.txt:1: frame and track_id must be integers"):
        read_tracking_labels(_write(tmp_path / "0001.txt", "x" + text[1:]))
    with pytest.raises(KittiFormatError, match=r"0002.txt:1: 16 columns, expected 17 or 18"):
        read_tracking_labels(_write(tmp_path / "0002.txt", PED_LINE + " 1\n"))


# --- conversions -------------------------------------------------------------------------


def test_camera_to_lidar_box_convention(tmp_path: Path) -> None:
    calib = _calib()
    labels = read_label(_write(tmp_path / "l.txt", f"{PED_LINE}\n{DONTCARE_LINE}\n"))
    boxes = camera_to_lidar_boxes(labels, calib)
    ped = boxes[0]
    np.testing.assert_allclose(ped[3:6], [1.20, 0.48, 1.89])  # dx = l, dy = w, dz = h
    assert ped[6] == pytest.approx(-0.01 - np.pi / 2)
    bottom = calib.cam_to_lidar(labels.location[:1])[0]
    np.testing.assert_allclose(ped[:3], bottom + [0, 0, 1.89 / 2])
    assert ped[0] == pytest.approx(8.73, abs=0.02) and ped[1] == pytest.approx(-1.86, abs=0.02)
    np.testing.assert_array_equal(boxes[1, 3:6], 0.0)  # DontCare placeholder: no volume


def test_boxes_to_kitti_camera_round_trip_random() -> None:
    rng = np.random.default_rng(1)
    n = 40
    boxes = np.column_stack(
        [
            rng.uniform(3, 60, n),
            rng.uniform(-15, 15, n),
            rng.uniform(-2, 1, n),
            rng.uniform(0.5, 10, n),
            rng.uniform(0.4, 3, n),
            rng.uniform(1, 3.5, n),
            rng.uniform(-np.pi, np.pi, n),
        ]
    )
    calib = _calib()
    labels = boxes_to_kitti_camera(boxes, calib, ["Car"] * n, scores=np.linspace(0, 1, n))
    back = camera_to_lidar_boxes(labels, calib)
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(back[:, 6] - boxes[:, 6]), 0.0, atol=1e-9)
    width, height = DEFAULT_IMAGE_SIZE
    assert np.all(labels.bbox[:, 0] >= 0) and np.all(labels.bbox[:, 2] <= width - 1)
    assert np.all(labels.bbox[:, 1] >= 0) and np.all(labels.bbox[:, 3] <= height - 1)
    assert np.all(labels.bbox[:, 2] >= labels.bbox[:, 0])
    np.testing.assert_array_equal(labels.occluded, -1)
    with pytest.raises(ValueError, match="2 names for 40 boxes"):
        boxes_to_kitti_camera(boxes, calib, ["Car", "Car"])


def test_box_behind_camera_gets_empty_image_box() -> None:
    labels = boxes_to_kitti_camera(np.array([[-20.0, 0, 0, 4, 2, 1.5, 0]]), _calib(), ["Car"])
    np.testing.assert_array_equal(labels.bbox, 0.0)


def _iou_2d(a: np.ndarray, b: np.ndarray) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_round_trip_on_real_labels_matches_annotated_2d_boxes(kitti_sample: Path) -> None:
    training = kitti_sample / "training"
    for frame in ("000000", "000001", "000002"):
        calib = read_calib(training / "calib" / f"{frame}.txt")
        labels = read_label(training / "label_2" / f"{frame}.txt")
        keep = labels.names != "DontCare"
        again = boxes_to_kitti_camera(labels.to_lidar_boxes(calib), calib, labels.names)
        np.testing.assert_allclose(again.location[keep], labels.location[keep], atol=1e-9)
        np.testing.assert_allclose(again.dimensions[keep], labels.dimensions[keep], atol=1e-9)
        np.testing.assert_allclose(
            wrap_angle(again.rotation_y - labels.rotation_y)[keep], 0.0, atol=1e-9
        )
        # KITTI's alpha was computed the same way (2 decimals in the file).
        np.testing.assert_allclose(wrap_angle(again.alpha - labels.alpha)[keep], 0.0, atol=0.02)
        for i in np.flatnonzero(keep):
            assert _iou_2d(again.bbox[i], labels.bbox[i]) > 0.85, (frame, labels.names[i])


# --- difficulty --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("height", "occluded", "truncated", "expected"),
    [
        (40.0, 0, 0.15, 0),
        (39.9, 0, 0.0, 1),
        (60.0, 1, 0.0, 1),
        (60.0, 0, 0.16, 1),
        (25.0, 1, 0.30, 1),
        (60.0, 0, 0.31, 2),
        (60.0, 2, 0.50, 2),
        (24.9, 0, 0.0, -1),
        (60.0, 3, 0.0, -1),
        (60.0, 0, 0.51, -1),
    ],
)
def test_kitti_difficulty_rules(
    height: float, occluded: int, truncated: float, expected: int
) -> None:
    bbox = np.array([[100.0, 100.0, 150.0, 100.0 + height]])
    assert kitti_difficulty(bbox, [occluded], [truncated], ["Car"])[0] == expected


def test_dontcare_is_never_scored() -> None:
    bbox = np.array([[0.0, 0.0, 100.0, 100.0]])
    assert kitti_difficulty(bbox, [-1], [-1.0], ["DontCare"])[0] == -1


# --- field of view -----------------------------------------------------------------------


def test_fov_mask_keeps_points_seen_by_camera_2() -> None:
    calib = _calib()
    points = np.array(
        [
            [20.0, 0.0, 0.0, 0.5],  # straight ahead
            [-20.0, 0.0, 0.0, 0.5],  # behind
            [5.0, 20.0, 0.0, 0.5],  # far left, outside the ~81 deg horizontal FOV
            [20.0, -5.0, -1.0, 0.5],  # ahead, right, a little down
            [3.0, 0.0, 8.0, 0.5],  # above the image
        ]
    )
    np.testing.assert_array_equal(fov_mask(points, calib), [True, False, False, True, False])
    # A narrower image drops the point on the right.
    assert not fov_mask(points, calib, (700, 375))[3]


def test_png_size_from_header(tmp_path: Path) -> None:
    png = tmp_path / "a.png"
    png.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", 13)
        + b"IHDR"
        + struct.pack(">II", 1224, 370)
        + b"\x08\x02\x00\x00\x00"
    )
    assert read_png_size(png) == (1224, 370)
    (tmp_path / "b.png").write_bytes(b"GIF89a" + bytes(30))
    with pytest.raises(KittiFormatError, match=r"b.png: not a PNG"):
        read_png_size(tmp_path / "b.png")


# --- dataset on a synthetic root ---------------------------------------------------------


def _synthetic_root(tmp_path: Path, n_frames: int = 3) -> Path:
    """Frames with a pedestrian-sized box full of points ahead of the car."""
    root = tmp_path / "kitti"
    training = root / "training"
    rng = np.random.default_rng(2)
    calib = _calib()
    for i in range(n_frames):
        fid = f"{i:06d}"
        box = np.array([[8.7, -1.9, -0.65, 1.2, 0.5, 1.9, -1.58]])
        inside = box[0, :3] + rng.uniform(-0.2, 0.2, (50, 3))
        behind = rng.uniform(-30, -5, (200, 3))
        points = np.concatenate([inside, behind])
        write_kitti_bin(
            training / "velodyne" / f"{fid}.bin",
            np.column_stack([points, rng.uniform(0, 1, len(points))]),
        )
        write_calib(training / "calib" / f"{fid}.txt", calib)
        labels = boxes_to_kitti_camera(box, calib, ["Pedestrian"])
        labels.truncated[:] = 0.0
        labels.occluded[:] = 0
        write_label(training / "label_2" / f"{fid}.txt", labels)
    return root


def test_dataset_synthetic_root(tmp_path: Path) -> None:
    root = _synthetic_root(tmp_path)
    ds = KittiDataset(root)
    assert len(ds) == 3 and ds.frame_ids == ["000000", "000001", "000002"]
    frame = ds[1]
    assert frame.frame_id == "000001" and frame.points.dtype == np.float32
    assert frame.points.shape == (250, 4)
    assert list(frame.names) == ["Pedestrian"] and frame.num_points.tolist() == [50]
    assert frame.stamp_ns == FRAME_PERIOD_NS
    assert frame.meta["source"] == "kitti" and frame.meta["image_size"] == DEFAULT_IMAGE_SIZE
    assert frame.meta["bbox2d"].shape == (1, 4) and frame.meta["alpha"].shape == (1,)
    assert isinstance(frame.meta["calib"], KittiCalib)
    assert frame.difficulty.tolist() == [0]
    assert ds[-1].frame_id == "000002"
    with pytest.raises(IndexError):
        ds[3]
    cropped = KittiDataset(root, fov_only=True)[1]
    assert cropped.points.shape == (50, 4) and cropped.num_points.tolist() == [50]


def test_dataset_split_unlabelled_sim_meta_and_stamps(tmp_path: Path) -> None:
    root = _synthetic_root(tmp_path)
    training = root / "training"
    _write(root / "ImageSets" / "val.txt", "000002\n000000\n")
    (training / "label_2" / "000002.txt").unlink()  # an unlabelled (testing-like) frame
    _write(
        training / "sim_meta" / "000000.json",
        json.dumps({"difficulty": [2], "num_points": [50], "occlusion": [0.1], "sensor": "sim64"}),
    )
    _write(root / "timestamps.txt", "2011-09-26 13:02:25.964389445\n2011-09-26 13:02:26.07\n12.5\n")
    png = training / "image_2" / "000000.png"
    png.parent.mkdir()
    png.write_bytes(
        b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", 1238, 374)
    )
    ds = KittiDataset(root, split="val")
    assert ds.frame_ids == ["000002", "000000"]
    unlabelled = ds[0]
    assert unlabelled.boxes.shape == (0, 7) and len(unlabelled.names) == 0
    assert unlabelled.stamp_ns == 12_500_000_000
    simulated = ds[1]
    assert simulated.difficulty.tolist() == [2] and simulated.meta["sensor"] == "sim64"
    assert simulated.meta["image_size"] == (1238, 374)
    assert simulated.stamp_ns == 1317042145 * 10**9 + 964389445


def test_dataset_rejects_bad_input(tmp_path: Path) -> None:
    root = _synthetic_root(tmp_path)
    training = root / "training"
    with pytest.raises(FileNotFoundError, match="split file"):
        KittiDataset(root, split="train")
    _write(root / "ImageSets" / "train.txt", "000000\n000009\n")
    with pytest.raises(KittiFormatError, match=r"without a velodyne scan, e.g. 000009"):
        KittiDataset(root, split="train")
    with pytest.raises(FileNotFoundError, match="not a KITTI"):
        KittiDataset(tmp_path / "nowhere")
    (training / "velodyne" / "000001.bin").write_bytes(bytes(17))
    with pytest.raises(KittiFormatError, match=r"000001.bin: 17 bytes is not a multiple of 16"):
        KittiDataset(root)[1]
    _write(training / "sim_meta" / "000000.json", json.dumps({"difficulty": [0, 1]}))
    with pytest.raises(KittiFormatError, match=r"000000.json: 'difficulty' must be a list of 1"):
        KittiDataset(root)[0]
    _write(training / "sim_meta" / "000002.json", "{not json")
    with pytest.raises(KittiFormatError, match=r"000002.json: not valid JSON"):
        KittiDataset(root)[2]


def test_read_velodyne_shape(tmp_path: Path) -> None:
    write_kitti_bin(tmp_path / "a.bin", np.ones((7, 4)))
    assert read_velodyne(tmp_path / "a.bin").shape == (7, 4)


# --- real data ---------------------------------------------------------------------------


def test_sample_pedestrian_holds_377_points(kitti_sample: Path) -> None:
    frame = KittiDataset(kitti_sample)[0]
    assert list(frame.names) == ["Pedestrian"]
    assert abs(int(frame.num_points[0]) - 377) <= 0.02 * 377
    assert frame.difficulty.tolist() == [0]
    classes = Counter(n for f in KittiDataset(kitti_sample) for n in f.names)
    assert {"Truck", "Misc", "DontCare", "Car", "Cyclist", "Pedestrian"} <= set(classes)


def test_kitti_0005_all_frames(kitti_0005: Path) -> None:
    ds = KittiDataset(kitti_0005, split="train")
    assert len(ds) == 132
    classes: Counter = Counter()
    for i in range(len(ds)):
        frame = ds[i]
        classes.update(frame.names)
        real = frame.names != "DontCare"
        assert np.all(frame.num_points[real] >= 1), frame.frame_id
        assert frame.points.shape[1] == 4 and 90_000 < len(frame.points) < 130_000
        assert float(frame.points[:, 3].min()) >= 0.0 and float(frame.points[:, 3].max()) <= 1.0
        assert frame.stamp_ns == int(frame.frame_id) * FRAME_PERIOD_NS
    assert classes == {"Car": 85, "Van": 248, "Cyclist": 132, "Pedestrian": 6, "DontCare": 348}


def test_kitti_0005_fov_crop_keeps_labelled_points(kitti_0005: Path) -> None:
    full, cropped = KittiDataset(kitti_0005), KittiDataset(kitti_0005, fov_only=True)
    for i in (0, 60, 120):
        a, b = full[i], cropped[i]
        assert 0.1 * len(a.points) < len(b.points) < 0.3 * len(a.points)
        assert np.all(b.num_points <= a.num_points)
        real = b.names != "DontCare"
        assert np.all(b.num_points[real] >= 1)
        # Fast count in the reader equals the plain count.
        np.testing.assert_array_equal(a.num_points, count_points_in_boxes(a.points, a.boxes))


def test_simulated_rings_are_read_and_cropped_with_the_points(tmp_path):
    from dadt_ros.data.kitti import KittiDataset, KittiFormatError
    from dadt_ros.sim import simulate
    from dadt_ros.sim.kitti_writer import write_kitti

    frames = list(simulate("vlp16", 1, seed=3))
    write_kitti(frames, tmp_path)
    full = KittiDataset(tmp_path)[0]
    assert full.ring is not None and np.array_equal(full.ring, frames[0].ring)
    front = KittiDataset(tmp_path, fov_only=True)[0]
    assert len(front.ring) == len(front.points) < len(full.points)
    ring_file = next((tmp_path / "training" / "sim_ring").glob("*.bin"))
    ring_file.write_bytes(ring_file.read_bytes()[:-1])
    with pytest.raises(KittiFormatError, match="ring values"):
        KittiDataset(tmp_path)[0]
