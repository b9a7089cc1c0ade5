import numpy as np
import pytest
import torch

from dadt_ros.models.center_head import CenterHead
from dadt_ros.models.center_targets import build_targets, focal_loss, gaussian_radius
from dadt_ros.models.grid import VoxelGrid

pytestmark = pytest.mark.usefixtures("one_torch_thread")


GRID = VoxelGrid.from_config([0, -12.8, -3, 25.6, 12.8, 1], [0.32, 0.32, 4.0]).bev(1)
CLASSES = ("Car", "Pedestrian", "Cyclist")
BOXES = torch.tensor(
    [
        [
            [10.1, 2.3, -0.9, 4.0, 1.7, 1.5, 0.4],
            [5.0, -4.0, -0.8, 0.7, 0.6, 1.7, -2.0],
            [0, 0, 0, 0, 0, 0, 0],
        ]
    ]
)
LABELS = torch.tensor([[0, 1, -1]])


def _perfect_outputs(targets: dict) -> dict:
    """Head maps that hold exactly the targets: logit of the heatmap, regression at centres."""
    heat = targets["heatmap"].clamp(1e-6, 1 - 1e-6)
    out = {"heatmap": torch.log(heat / (1 - heat))}
    regression = torch.zeros(1, 8, GRID.height * GRID.width)
    for m in torch.nonzero(targets["positive"][0]).flatten():
        regression[0, :, targets["index"][0, m]] = targets["regression"][0, m]
    regression = regression.view(1, 8, GRID.height, GRID.width)
    out.update(
        offset=regression[:, 0:2],
        z=regression[:, 2:3],
        dims=regression[:, 3:6],
        rot=regression[:, 6:8],
    )
    return out


def test_targets_peak_at_centre_cells_and_pad_rows_are_ignored():
    targets = build_targets(GRID, 3, BOXES, LABELS)
    assert targets["heatmap"].shape == (1, 3, GRID.height, GRID.width)
    assert targets["positive"].tolist() == [[True, True, False]]
    col, row = np.floor(GRID.xy_to_cell(BOXES[0, 0, :2].numpy())).astype(int)
    assert targets["heatmap"][0, 0, row, col] == 1.0
    assert targets["index"][0, 0] == row * GRID.width + col
    assert (targets["heatmap"] == 1).sum() == 2  # one peak per object, none for the pad row
    assert targets["heatmap"][0, 2].max() == 0  # no cyclist
    reg = targets["regression"][0, 0]
    assert torch.all((reg[:2] >= 0) & (reg[:2] < 1))
    torch.testing.assert_close(reg[3:6].exp(), BOXES[0, 0, 3:6])
    torch.testing.assert_close(torch.atan2(reg[6], reg[7]), BOXES[0, 0, 6])


def test_gaussian_radius_grows_with_box_size():
    small = gaussian_radius(torch.tensor([2.0]), torch.tensor([2.0]), 0.1)
    large = gaussian_radius(torch.tensor([12.0]), torch.tensor([5.0]), 0.1)
    assert 0 < small < large


def test_decoding_perfect_maps_recovers_boxes():
    head = CenterHead(8, GRID, CLASSES, nms="rotated")
    targets = build_targets(GRID, 3, BOXES, LABELS)
    detections = head.decode(_perfect_outputs(targets), score_threshold=0.5)[0]
    assert sorted(detections.names.tolist()) == ["Car", "Pedestrian"]
    for name, box in (("Car", BOXES[0, 0]), ("Pedestrian", BOXES[0, 1])):
        found = detections.boxes[detections.names == name][0]
        np.testing.assert_allclose(found, box.numpy(), atol=1e-4)


def test_focal_loss_is_lower_for_the_right_heatmap():
    targets = build_targets(GRID, 3, BOXES, LABELS)
    good = _perfect_outputs(targets)["heatmap"]
    bad = torch.full_like(good, -2.19)
    weight = targets["heatmap_weight"]
    assert focal_loss(good, targets["heatmap"], weight) < 0.1 * focal_loss(
        bad, targets["heatmap"], weight
    )


def test_van_masks_only_the_car_heatmap_loss_over_its_footprint():
    van = torch.tensor([[[18.0, -6.0, -0.6, 5.0, 2.0, 2.2, 0.0]]])
    flags = torch.tensor([[[True, False, False]]])
    targets = build_targets(GRID, 3, BOXES, LABELS, van, flags)
    col, row = np.floor(GRID.xy_to_cell(np.array([18.0, -6.0]))).astype(int)
    weight = targets["heatmap_weight"][0]
    assert weight[0, row, col] == 0 and weight[1, row, col] == 1 and weight[2, row, col] == 1
    assert weight[0, row, col + 20] == 1  # beyond the van
    covered = (weight[0] == 0).sum().item()
    assert 5.0 * 2.0 / 0.32**2 <= covered <= 6.0 * 3.0 / 0.32**2


def test_ignore_region_never_masks_a_real_object():
    # A DontCare region right over the car: the car's own gaussian keeps full weight.
    region = BOXES[:, :1].clone()
    targets = build_targets(GRID, 3, BOXES, LABELS, region, torch.ones(1, 1, 3, dtype=torch.bool))
    positive = targets["heatmap"] > 0
    assert torch.all(targets["heatmap_weight"][positive] == 1)
    assert (targets["heatmap_weight"] == 0).any()


def test_head_rejects_unknown_nms_and_wrong_per_class_lists():
    from dadt_ros.models.registry import ModelConfigError

    with pytest.raises(ModelConfigError, match="nms must be"):
        CenterHead(8, GRID, CLASSES, nms="soft")
    with pytest.raises(ModelConfigError, match="nms_iou needs one value per class"):
        CenterHead(8, GRID, CLASSES, nms_iou=[0.1, 0.2])
