import numpy as np
import pytest

from dadt_ros.boxes import points_in_boxes
from dadt_ros.models.nms import bev_iou_matrix
from dadt_ros.train.augment import GroundTruthSampler, azimuth_mask, flip_y, rotate_z, scale
from dadt_ros.train.synthetic import synthetic_frames


@pytest.fixture(scope="module")
def frame():
    return synthetic_frames(1, seed=5, counts={"Car": 3, "Pedestrian": 2, "Cyclist": 2})[0]


def _membership(points, boxes):
    return points_in_boxes(points, boxes)


@pytest.mark.parametrize(
    "transform",
    [
        lambda p, b: flip_y(p, b),
        lambda p, b: rotate_z(p, b, 0.7),
        lambda p, b: rotate_z(p, b, -2.5),
        lambda p, b: scale(p, b, 1.04),
    ],
    ids=["flip", "rotate+", "rotate-", "scale"],
)
def test_transforms_keep_points_inside_their_boxes(frame, transform):
    # Synthetic points lie exactly on box faces; grow the boxes so rounding cannot flip them.
    boxes = frame.boxes.copy()
    boxes[:, 3:6] *= 1.02
    before = _membership(frame.points, boxes)
    points, (moved, empty) = transform(frame.points, [boxes, np.zeros((0, 7))])
    after = _membership(points, moved)
    assert before.sum() > 100
    np.testing.assert_array_equal(before, after)
    assert empty.shape == (0, 7)
    assert not np.shares_memory(points, frame.points)


def test_flip_and_rotation_move_headings_consistently():
    box = np.array([[10.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.3]])
    _, (flipped,) = flip_y(np.zeros((0, 4), np.float32), [box])
    np.testing.assert_allclose(flipped[0, [0, 1, 6]], [10.0, -2.0, -0.3])
    _, (turned,) = rotate_z(np.zeros((0, 4), np.float32), [box], np.pi / 2)
    np.testing.assert_allclose(turned[0, [0, 1, 6]], [-2.0, 10.0, 0.3 + np.pi / 2], atol=1e-9)


def test_azimuth_mask_keeps_the_forward_wedge():
    points = np.array([[10, 0, 0, 0], [10, 11, 0, 0], [-5, 0, 0, 0], [1, -0.8, 0, 0]], np.float32)
    assert azimuth_mask(points, 90).tolist() == [True, False, False, True]


def test_ground_truth_sampler_pastes_without_overlap():
    frames = synthetic_frames(6, seed=2)
    sampler = GroundTruthSampler.from_frames(frames, ("Car", "Pedestrian", "Cyclist"), [6, 3, 3])
    assert len(sampler) == 6 * 4
    target = frames[0]
    labels = np.array([["Car", "Pedestrian", "Cyclist"].index(n) for n in target.names])
    van = np.array([[30.0, 0.0, -0.6, 5.0, 2.0, 2.2, 0.0]])
    points, boxes, new_labels = sampler.paste(
        target.points, target.boxes, labels, van, np.random.default_rng(0)
    )
    assert len(boxes) > len(target.boxes)
    assert np.bincount(new_labels, minlength=3).tolist() <= [6, 3, 3]
    pasted = boxes[len(target.boxes) :]
    iou = bev_iou_matrix(pasted, np.concatenate([boxes, van]))
    iou[:, len(target.boxes) : len(boxes)] -= np.eye(len(pasted))  # each pasted box with itself
    assert np.abs(iou).max() < 1e-9
    # every pasted object brought its points along
    counts = points_in_boxes(points, pasted).sum(axis=0)
    assert (counts >= sampler.min_points).all()


def test_pasting_removes_the_scene_points_inside_a_pasted_box():
    # OpenPCDet's gt-sampling rule: a pasted box holds its own points only, none of the scene's.
    frames = synthetic_frames(4, seed=3)
    sampler = GroundTruthSampler.from_frames(
        frames[1:], ("Car", "Pedestrian", "Cyclist"), [8, 0, 0]
    )
    target = frames[0]
    labels = np.array([["Car", "Pedestrian", "Cyclist"].index(n) for n in target.names])
    # clutter everywhere, so that every pasted box lands on scene points
    rng = np.random.default_rng(0)
    high = np.abs(np.stack([o.box[:3] for o in sampler.objects[0]])).max(axis=0) + 3
    clutter = rng.uniform(-high, high, size=(20000, 3)).astype(np.float32)
    scene = np.concatenate(
        [target.points, np.hstack([clutter, np.zeros((len(clutter), 1), np.float32)])]
    )
    before = points_in_boxes(scene, np.stack([o.box for o in sampler.objects[0]])).sum()
    assert before > 0
    points, boxes, _ = sampler.paste(
        scene, target.boxes, labels, np.zeros((0, 7)), np.random.default_rng(1)
    )
    pasted = boxes[len(target.boxes) :]
    assert len(pasted)
    own = {tuple(np.round(o.box, 5)): len(o.points) for pool in sampler.objects for o in pool}
    inside = points_in_boxes(points, pasted).sum(axis=0)
    assert inside.tolist() == [own[tuple(np.round(b, 5))] for b in pasted]
