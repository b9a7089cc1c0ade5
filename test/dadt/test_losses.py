import math

import pytest
import torch

from dadt_ros.dadt.losses import (
    BevGeometry,
    ObjectFeatures,
    box_cell_weights,
    context_similarity_loss,
    object_similarity_loss,
    pool_object_features,
)

GRID = BevGeometry(x_min=0.0, y_min=-2.0, cell_x=1.0, cell_y=1.0)  # 4 x 4 cells: x 0..4, y -2..2


def test_box_cell_weights_average_the_cells_inside_the_box():
    box = torch.tensor([[1.0, -1.0, 0.0, 2.0, 2.0, 1.0, 0.0]])  # covers x 0..2, y -2..0
    w = box_cell_weights(box, 4, 4, GRID).reshape(4, 4)
    expected = torch.zeros(4, 4)
    expected[0:2, 0:2] = 0.25
    assert torch.allclose(w, expected)


def test_rotated_box_selects_rotated_footprint():
    # 3 m x 1 m box along y (yaw 90 deg) centred in cell (iy=2, ix=2): covers column 2, rows 1..3.
    box = torch.tensor([[2.5, 0.5, 0.0, 3.0, 1.0, 1.0, math.pi / 2]])
    w = box_cell_weights(box, 4, 4, GRID).reshape(4, 4)
    assert torch.nonzero(w).tolist() == [[1, 2], [2, 2], [3, 2]]


def test_box_smaller_than_a_cell_takes_the_cell_under_its_centre():
    box = torch.tensor([[3.2, 1.7, 0.0, 0.3, 0.3, 1.7, 0.0]])  # no cell centre inside
    w = box_cell_weights(box, 4, 4, GRID).reshape(4, 4)
    assert w[3, 3] == 1.0 and w.sum() == 1.0


def test_pool_object_features_reads_the_map_at_the_boxes():
    bev = torch.arange(2 * 2 * 4 * 4, dtype=torch.float32).reshape(2, 2, 4, 4)
    boxes = [torch.tensor([[0.5, -1.5, 0, 0.5, 0.5, 1, 0.0]]), torch.zeros(0, 7)]
    feats = pool_object_features(bev, boxes, [torch.tensor([2]), torch.zeros(0)], GRID)
    assert feats.features.tolist() == [[0.0, 16.0]]
    assert feats.batch_index.tolist() == [0] and feats.class_index.tolist() == [2]


def _objects(features, classes, frames=None):
    n = len(classes)
    return ObjectFeatures(
        torch.as_tensor(features, dtype=torch.float32),
        torch.as_tensor(frames if frames is not None else [0] * n),
        torch.as_tensor(classes),
    )


def test_object_loss_is_per_class_normalised():
    student = _objects([[0, 0], [0, 0], [0, 0]], [0, 0, 1])
    teacher = _objects([[1, 0], [0, 3], [4, 0]], [0, 0, 1])
    # class 0: mean(1, 3) = 2; class 1: 4.
    assert object_similarity_loss(teacher, student).item() == pytest.approx(6.0)


def test_object_loss_zero_without_objects_and_for_equal_features():
    empty = _objects(torch.zeros(0, 2), [])
    assert object_similarity_loss(empty, empty).item() == 0.0
    same = _objects([[1.0, 2.0]], [1])
    assert object_similarity_loss(same, same).item() == 0.0


def test_context_loss_matches_the_equations_by_hand():
    torch.manual_seed(0)
    f_s, f_t = torch.randn(1, 3, 2, 2), torch.randn(1, 3, 2, 2)
    z_s, z_t = torch.randn(2, 3), torch.randn(2, 3)
    student, teacher = _objects(z_s, [0, 0]), _objects(z_t, [0, 0])
    got = context_similarity_loss(f_t, f_s, teacher, student, scaled=False)
    fs, ft = f_s[0].reshape(3, 4), f_t[0].reshape(3, 4)
    sim_s = torch.stack([z @ fs for z in z_s]).mean(0)
    sim_t = torch.stack([z @ fs for z in z_t]).mean(0)  # teacher query, student grid (eq. 5)
    expected = ((ft * sim_t - fs * sim_s) ** 2).mean()
    assert got.item() == pytest.approx(expected.item(), rel=1e-5)
    scaled = context_similarity_loss(f_t, f_s, teacher, student, scaled=True)
    assert scaled.item() == pytest.approx(expected.item() / 3, rel=1e-5)


def test_context_loss_sums_classes_and_averages_frames():
    torch.manual_seed(1)
    f_s, f_t = torch.randn(2, 4, 3, 3), torch.randn(2, 4, 3, 3)
    z_s, z_t = torch.randn(3, 4), torch.randn(3, 4)
    both = context_similarity_loss(
        f_t, f_s, _objects(z_t, [0, 1, 0], [0, 0, 1]), _objects(z_s, [0, 1, 0], [0, 0, 1])
    )
    parts = [
        context_similarity_loss(
            f_t[i : i + 1], f_s[i : i + 1], _objects(z_t[k], [c]), _objects(z_s[k], [c])
        )
        for i, k, c in [(0, [0], 0), (0, [1], 1), (1, [2], 0)]
    ]
    assert both.item() == pytest.approx((parts[0] + parts[1] + parts[2]).item() / 2, rel=1e-5)


def test_gradients_reach_the_student_only_and_vanish_at_agreement():
    f_s = torch.randn(1, 4, 3, 3, requires_grad=True)
    f_t = f_s.detach().clone()
    boxes = [torch.tensor([[1.5, -0.5, 0, 2, 2, 1, 0.3]])]
    cls = [torch.tensor([0])]
    zs = pool_object_features(f_s, boxes, cls, GRID)
    zt = pool_object_features(f_t, boxes, cls, GRID)
    loss = context_similarity_loss(f_t, f_s, zt, zs) + object_similarity_loss(zt, zs)
    assert loss.item() == pytest.approx(0.0, abs=1e-7)
    f_t2 = f_t + 1.0
    zt2 = pool_object_features(f_t2, boxes, cls, GRID)
    loss2 = context_similarity_loss(f_t2, f_s, zt2, zs) + object_similarity_loss(zt2, zs)
    loss2.backward()
    assert f_s.grad is not None and f_s.grad.abs().sum() > 0
    assert not f_t2.requires_grad


def _direct_context_loss(f_t, f_s, teacher, student):
    """Eqs. 3-5 written out with full (C, H*W) products, as the paper states them."""
    channels = f_s.shape[1]
    loss, frames = 0.0, torch.unique(student.batch_index)
    for b in frames:
        fs, ft = f_s[b].reshape(channels, -1), f_t[b].reshape(channels, -1)
        for c in torch.unique(student.class_index[student.batch_index == b]):
            rows = (student.batch_index == b) & (student.class_index == c)
            sim_s = student.features[rows].mean(0) @ fs / math.sqrt(channels)
            sim_t = teacher.features[rows].mean(0) @ fs / math.sqrt(channels)
            loss = loss + ((ft * sim_t - fs * sim_s) ** 2).mean()
    return loss / len(frames)


@pytest.mark.parametrize("offset", [1.0, 1e-4])
def test_context_loss_value_and_gradient_equal_the_direct_form(offset):
    # offset 1e-4: teacher and student nearly agree, where an expanded square in float32
    # would cancel; the loss must still be exact.
    torch.manual_seed(2)
    f_s = torch.randn(2, 16, 8, 8, dtype=torch.float64)
    f_t = f_s + offset * torch.randn_like(f_s)
    z_s = torch.randn(5, 16, dtype=torch.float64)
    z_t = z_s + offset * torch.randn_like(z_s)
    # the same float32-rounded inputs for both, so only the arithmetic differs
    f_s, f_t, z_s, z_t = (v.float().double() for v in (f_s, f_t, z_s, z_t))
    batch, cls = [0, 0, 1, 1, 1], [0, 1, 0, 0, 2]
    grads = []
    # ours on float32 maps against the direct form in float64
    for fn, dtype in (
        (context_similarity_loss, torch.float32),
        (_direct_context_loss, torch.float64),
    ):
        leaf = f_s.clone().to(dtype).requires_grad_(True)
        zs = _objects(z_s, cls, batch)
        zs.features = zs.features.to(dtype).requires_grad_(True)
        teacher = _objects(z_t, cls, batch)
        teacher.features = teacher.features.to(dtype)
        loss = fn(f_t.to(dtype), leaf, teacher, zs)
        loss.backward()
        grads.append((loss.item(), leaf.grad.clone(), zs.features.grad.clone()))
    (got, g_map, g_obj), (want, w_map, w_obj) = grads
    assert got == pytest.approx(want, rel=1e-4)
    for got_grad, want_grad in ((g_map, w_map), (g_obj, w_obj)):
        scale = want_grad.abs().max().item()
        torch.testing.assert_close(got_grad.double(), want_grad, rtol=1e-3, atol=1e-4 * scale)
