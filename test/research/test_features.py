import numpy as np
import pytest
import torch

from dadt_ros.dadt.losses import (
    BevGeometry,
    ObjectFeatures,
    context_similarity_loss,
    pool_object_features,
)
from dadt_ros.data.frame import LabelledFrame
from dadt_ros.data.kitti import KittiDataset
from dadt_ros.models.detector import build_detector
from dadt_ros.train.synthetic import synthetic_frames, tiny_model_config
from research.features import (
    FeatureError,
    class_context_similarity,
    context_similarity_map,
    low_beam_points,
    object_features,
)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_detector(tiny_model_config())


@pytest.fixture(scope="module")
def frames():
    return synthetic_frames(2, seed=3, x_range=(3, 23), y_range=(-10, 10))


@pytest.fixture(scope="module")
def full(model, frames):
    return object_features(model, frames)


def test_object_features_has_one_row_per_target_object(model, frames):
    model.train()
    feats = object_features(model, frames)
    expected = sum(len(f.boxes) for f in frames)  # 2 cars, 1 pedestrian, 1 cyclist per frame
    assert feats.features.shape == (expected, model.bev_channels)
    assert feats.features.dtype == np.float32 and np.all(np.isfinite(feats.features))
    names = np.concatenate([f.names for f in frames])
    assert [feats.class_names[c] for c in feats.class_index] == list(names)
    assert feats.frame_index.tolist() == [0] * 4 + [1] * 4
    boxes = np.concatenate([f.boxes for f in frames])
    assert np.allclose(feats.distance, np.hypot(boxes[:, 0], boxes[:, 1]))
    assert model.training  # the caller's mode is restored


def test_object_features_respects_classes_and_max_frames(model, frames, full):
    cars = object_features(model, frames, classes=("Car",), max_frames=1)
    assert len(cars) == 2 and cars.class_index.tolist() == [0, 0]
    assert cars.frame_index.tolist() == [0, 0]
    assert np.allclose(full.of_class("Car").features[:2], cars.features, atol=1e-5)


def test_object_features_skips_boxes_off_the_bev_grid(model, frames):
    frame = frames[0]
    far = np.array([[80.0, 0.0, -1.0, 4.0, 1.7, 1.5, 0.0]])
    shifted = LabelledFrame(
        frame.frame_id,
        frame.points,
        np.vstack([frame.boxes, far]),
        np.append(frame.names, "Car"),
    )
    assert len(object_features(model, [shifted])) == len(frame.boxes)


def test_points_fn_feeds_the_model(model, frames, full):
    seen = []

    def ground_only(frame):
        seen.append(frame.frame_id)
        return frame.points[frame.points[:, 2] < -1.5]

    ground = object_features(model, frames, points_fn=ground_only)
    assert seen == [f.frame_id for f in frames]
    assert not np.allclose(full.features, ground.features)


def test_no_objects_gives_an_empty_set(model, frames):
    empty = LabelledFrame("empty", frames[0].points)
    feats = object_features(model, [empty])
    assert feats.features.shape == (0, model.bev_channels)


def test_bad_classes_raise(model, frames, full):
    with pytest.raises(FeatureError, match="classes is empty"):
        object_features(model, frames, classes=())
    with pytest.raises(FeatureError, match="not in"):
        full.of_class("Tram")


def test_context_similarity_map_is_on_the_bev_grid(model, frames):
    sim = context_similarity_map(model, frames[0], "Car")
    assert sim.shape == (model.bev_grid.height, model.bev_grid.width)
    assert np.all(np.isfinite(sim)) and sim.std() > 0


def test_context_similarity_map_without_the_class_raises(model, frames):
    only_car = frames[0].select(frames[0].names == "Car")
    with pytest.raises(FeatureError, match="no 'Cyclist' object"):
        context_similarity_map(model, only_car, "Cyclist")


GEOMETRY = BevGeometry(x_min=0.0, y_min=-10.0, cell_x=1.0, cell_y=1.0)  # 20 x 20 cells


def _hand_made_bev():
    """Noise everywhere, and a distinct feature vector on the cells of one box."""
    g = torch.Generator().manual_seed(0)
    bev = 0.1 * torch.randn(8, 20, 20, generator=g)
    box = torch.tensor([[12.0, 3.0, 0.0, 4.0, 2.0, 1.5, 0.0]])  # x 10..14, y 2..4
    bev[:, 12:14, 10:14] += torch.tensor([2.0, -1.0, 1.5, 0, 0, 0.5, -2.0, 1.0])[:, None, None]
    return bev, box


def test_context_similarity_peaks_on_the_object():
    bev, box = _hand_made_bev()
    sim = class_context_similarity(bev, box, GEOMETRY)
    assert sim.shape == (20, 20)
    row, col = np.unravel_index(np.argmax(sim), sim.shape)
    assert 12 <= row < 14 and 10 <= col < 14  # row along y: y = -10 + row


def test_context_similarity_is_the_factor_of_the_loss():
    """L_c against a zero teacher is mean((F * sim)^2): the map is the loss's attention."""
    bev, box = _hand_made_bev()
    sim = class_context_similarity(bev, box, GEOMETRY)
    student = pool_object_features(bev[None], [box], [torch.tensor([0])], GEOMETRY)
    teacher = ObjectFeatures(
        torch.zeros_like(student.features), student.batch_index, student.class_index
    )
    loss = context_similarity_loss(torch.zeros_like(bev[None]), bev[None], teacher, student)
    expected = np.mean((bev.numpy() * sim[None]) ** 2)
    assert loss.item() == pytest.approx(expected, rel=1e-5)


def test_context_similarity_rejects_bad_shapes():
    bev, box = _hand_made_bev()
    with pytest.raises(FeatureError, match="bev must be"):
        class_context_similarity(bev[0], box, GEOMETRY)
    with pytest.raises(FeatureError, match="no boxes"):
        class_context_similarity(bev, box[:0], GEOMETRY)


def test_low_beam_points_feed_fewer_beams(model, kitti_sample):
    frame = KittiDataset(kitti_sample)[0]  # one pedestrian in front of the 64-beam HDL-64E
    sixteen = low_beam_points(16)(frame)
    assert 0.15 < len(sixteen) / len(frame.points) < 0.35
    full = object_features(model, [frame], classes=("Pedestrian",))
    low = object_features(model, [frame], classes=("Pedestrian",), points_fn=low_beam_points(16))
    assert len(full) == len(low) == 1
    assert not np.allclose(full.features, low.features)
