import numpy as np
import pytest

from dadt_ros.boxes import CLASS_NAMES
from dadt_ros.data.frame import Detections
from dadt_ros.data.kitti import (
    KittiCalib,
    KittiDataset,
    KittiLabels,
    boxes_to_kitti_camera,
    camera_to_lidar_boxes,
    fov_mask,
    write_calib,
    write_label,
)
from dadt_ros.data.loading import load_frames
from dadt_ros.data.pointfiles import write_kitti_bin
from dadt_ros.eval import EvaluationError
from dadt_ros.eval.camera_view import in_camera_view, prepare_points, restrict_to_camera_view
from dadt_ros.eval.image_boxes import image_boxes
from dadt_ros.eval.kitti_results import detections_to_kitti
from dadt_ros.eval.predictions import evaluate_predictions, gt_oracle_ceiling, oracle_detections
from dadt_ros.eval.runner import evaluate_model, predict_frames
from dadt_ros.models import load_checkpoint
from dadt_ros.sim.kitti_writer import calib_matrices
from dadt_ros.train.synthetic import save_tiny_checkpoint, synthetic_frames

N_FRAMES = 4
CALIB = KittiCalib(**calib_matrices())


def _dontcare(rect):
    return KittiLabels(
        names=np.array(["DontCare"], dtype=object),
        truncated=np.array([-1.0]),
        occluded=np.array([-1]),
        alpha=np.array([-10.0]),
        bbox=np.array([rect], dtype=float),
        dimensions=np.array([[-1.0, -1.0, -1.0]]),
        location=np.array([[-1000.0, -1000.0, -1000.0]]),
        rotation_y=np.array([-10.0]),
    )


def _concat(a, b):
    fields = ("names", "truncated", "occluded", "alpha", "bbox", "dimensions", "location")
    joined = {f: np.concatenate([getattr(a, f), getattr(b, f)]) for f in fields}
    return KittiLabels(**joined, rotation_y=np.concatenate([a.rotation_y, b.rotation_y]))


def write_synthetic_kitti(root, count=N_FRAMES, seed=0):
    """A KITTI object-layout root of synthetic frames (Car, Pedestrian, Cyclist, a Van, a
    DontCare), written with the reader's own writers; objects also outside the camera's view."""
    frames = synthetic_frames(
        count,
        seed=seed,
        counts={"Car": 3, "Pedestrian": 1, "Cyclist": 1, "Van": 1},
        x_range=(3, 23),
        y_range=(-10, 10),
    )
    for frame in frames:
        training = root / "training"
        write_kitti_bin(training / "velodyne" / f"{frame.frame_id}.bin", frame.points)
        write_calib(training / "calib" / f"{frame.frame_id}.txt", CALIB)
        labels = boxes_to_kitti_camera(frame.boxes, CALIB, frame.names)
        labels.truncated[:] = 0.0
        labels.occluded[:] = 0
        write_label(
            training / "label_2" / f"{frame.frame_id}.txt",
            _concat(labels, _dontcare([600.0, 150.0, 700.0, 200.0])),
        )
    return root


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory):
    return write_synthetic_kitti(tmp_path_factory.mktemp("kitti"))


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


class GroundTruthModel:
    """Returns each frame's ground truth (every box, also out of view), frame by frame in order,
    and records the clouds it was given."""

    class_names = CLASS_NAMES

    def __init__(self, frames):
        self.queue = [oracle_detections(f) for f in frames]
        self.clouds = []

    def predict(self, points_list, score_threshold=None):
        self.clouds.extend(points_list)
        out, self.queue = self.queue[: len(points_list)], self.queue[len(points_list) :]
        return out


def _scored(frames, cls, level):
    """Scored ground truth of ``cls`` at ``level`` in the camera's view, counted by hand."""
    total = 0
    for f in frames:
        visible = in_camera_view(f.boxes, f.meta["calib"], f.meta["image_size"])
        diff = f.difficulty
        total += int(((f.names == cls) & visible & (diff >= 0) & (diff <= level)).sum())
    return total


def test_ground_truth_model_scores_exactly_the_oracle_ceiling(kitti_root):
    frames = list(load_frames(kitti_root))
    for metric in ("kitti", "waymo"):
        model = GroundTruthModel(frames)
        result = evaluate_model(model, frames, metric, fov_only=True, batch_size=3, progress=False)
        assert result["frames"] == N_FRAMES and result["fov_only"]
        assert result["classes"] == result["ceiling"]
        # The model saw only points in view, every frame once.
        assert len(model.clouds) == N_FRAMES and not model.queue
        for cloud, frame in zip(model.clouds, frames, strict=True):
            assert fov_mask(cloud, CALIB).all()
            assert 0 < len(cloud) < len(frame.points)
    ceiling = gt_oracle_ceiling(frames, "kitti", fov_only=True)
    for level, name in enumerate(("easy", "moderate", "hard")):
        n = _scored(frames, "Car", level)
        assert 1 < n <= 40
        # The devkit's R40 cap for small sets: N thresholds, slot 0 unused.
        assert ceiling["Car"]["3d_r40"][name] == pytest.approx((n - 1) / 40 * 100)
    assert gt_oracle_ceiling(frames, "waymo", fov_only=True)["Car"]["ap_l1"] == pytest.approx(100.0)


def test_out_of_view_ground_truth_counts_only_without_fov_only(kitti_root):
    frames = list(load_frames(kitti_root))
    assert any(not in_camera_view(f.boxes, CALIB).all() for f in frames)  # the setup has some
    in_view = predict_frames(GroundTruthModel(frames), frames, fov_only=True, progress=False)
    full = predict_frames(GroundTruthModel(frames), frames, fov_only=False, progress=False)
    assert sum(map(len, in_view)) < sum(map(len, full))
    # In-view detections against all ground truth: the out-of-view boxes become misses.
    strict = evaluate_predictions(frames, in_view, "waymo", fov_only=False)
    assert strict["classes"]["Car"]["ap_l1"] < 100.0
    assert evaluate_predictions(frames, in_view, "waymo", fov_only=True)["classes"]["Car"][
        "ap_l1"
    ] == pytest.approx(100.0)


def test_fov_only_crops_points_and_drops_detections_out_of_view(kitti_root):
    frame = load_frames(kitti_root)[0]
    behind = [-10.0, 0.0, -0.9, 4.0, 1.7, 1.5, 0.0]
    ahead = [15.0, 0.0, -0.9, 4.0, 1.7, 1.5, 0.0]
    beside = [5.0, 5.2, -0.9, 4.0, 1.7, 1.5, 0.0]  # centre out of the image, a corner in it

    class Fixed:
        def predict(self, points_list, score_threshold=None):
            boxes = np.array([behind, ahead, beside])
            return [Detections(boxes, ["Car"] * 3, [0.9, 0.8, 0.7]) for _ in points_list]

    (kept,) = predict_frames(Fixed(), [frame], fov_only=True, progress=False)
    assert kept.boxes.tolist() == [ahead, beside]
    (everything,) = predict_frames(Fixed(), [frame], fov_only=False, progress=False)
    assert len(everything) == 3
    points = prepare_points(frame.points, fov_only=True, calib=CALIB)
    assert len(points) < len(frame.points) and (points[:, 0] > 0).all()
    assert prepare_points(frame.points, fov_only=False, calib=None) is frame.points
    with pytest.raises(ValueError, match="needs a camera calibration"):
        prepare_points(frame.points, fov_only=True, calib=None)


def test_restrict_to_camera_view_keeps_dontcare_and_aligned_meta(kitti_root):
    frame = next(f for f in load_frames(kitti_root) if not in_camera_view(f.boxes, CALIB).all())
    view = restrict_to_camera_view(frame)
    assert 0 < len(view.boxes) < len(frame.boxes)
    assert "DontCare" in list(view.names)
    assert len(view.meta["bbox2d"]) == len(view.names) == len(view.difficulty)
    dc = list(view.names).index("DontCare")
    assert view.meta["bbox2d"][dc].tolist() == [600.0, 150.0, 700.0, 200.0]


def test_detections_to_kitti_round_trips_and_carries_the_evaluators_2d_box(kitti_root):
    frame = load_frames(kitti_root)[1]
    det = oracle_detections(frame)
    det.scores[:] = np.linspace(0.2, 0.9, len(det))
    labels = detections_to_kitti(det, frame)
    assert (labels.truncated == -1).all() and (labels.occluded == -1).all()
    np.testing.assert_allclose(labels.score, det.scores)
    np.testing.assert_allclose(labels.bbox, image_boxes(det.boxes, CALIB, frame.meta["image_size"]))
    back = camera_to_lidar_boxes(labels, CALIB)
    np.testing.assert_allclose(back[:, :6], det.boxes[:, :6], atol=1e-9)
    np.testing.assert_allclose(np.cos(back[:, 6] - det.boxes[:, 6]), 1.0, atol=1e-12)


def test_tiny_detector_runs_over_the_frames(kitti_root, tiny_checkpoint):
    model, _ = load_checkpoint(tiny_checkpoint)
    frames = load_frames(kitti_root)
    dets = predict_frames(model, frames, score_threshold=0.0, batch_size=2, progress=False)
    assert len(dets) == N_FRAMES
    assert all(isinstance(d, Detections) and len(d) > 0 for d in dets)
    assert set(np.concatenate([d.names for d in dets])) <= set(CLASS_NAMES)
    # Same clouds, one at a time: batching changes nothing.
    single = predict_frames(model, frames[:2], score_threshold=0.0, progress=False)
    for a, b in zip(single, dets[:2], strict=True):
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-2)


def test_unknown_metric_and_missing_calib_are_clear_errors(kitti_root):
    frames = load_frames(kitti_root)
    dets = [Detections() for _ in frames]
    with pytest.raises(EvaluationError, match="unknown metric 'coco'"):
        evaluate_predictions(frames, dets, "coco")
    frame = frames[0]
    frame.meta.pop("calib")
    with pytest.raises(ValueError, match="has no camera calibration"):
        predict_frames(GroundTruthModel([frame]), [frame], fov_only=True, progress=False)


def test_real_kitti_0005_three_frames(kitti_0005, tiny_checkpoint):
    model, _ = load_checkpoint(tiny_checkpoint)
    frames = load_frames(kitti_0005, frame_range=slice(108, 111))
    result = evaluate_model(
        model, frames, "kitti", fov_only=True, score_threshold=0.0, progress=False
    )
    assert result["frames"] == 3 and result["seconds"] > 0
    gt = [KittiDataset(kitti_0005)[i] for i in range(108, 111)]
    n_car = _scored(gt, "Car", 1)
    assert n_car > 0
    assert result["ceiling"]["Car"]["3d_r40"]["moderate"] == pytest.approx((n_car - 1) / 40 * 100)
    for cls in result["classes"].values():
        for levels in cls.values():
            assert all(v is None or 0.0 <= v <= 100.0 for v in levels.values())
